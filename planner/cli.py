"""The ``planner`` command: plan a motion, describe a robot, replay a saved plan.

Run ``planner --help`` (or ``python -m planner.cli --help``). This module only parses
arguments, calls the library and maps outcomes to exit codes:

* 0 — success (``plan``: the goal was reached);
* 1 — ``plan``: the goal was not reached (the plan file is written anyway and records why);
* 2 — bad input: a usage error or any :class:`planner.PlannerError` (unknown robot or frame,
  wrong number of joints, a goal that is not a rigid transform, unreadable file, missing
  optional extra, ...), or an OS error on a file the user named;
* 3 — an internal error (a bug: rerun with ``--debug`` for the traceback);
* 130 — interrupted (Ctrl-C).

Errors are one line on stderr, ``planner: error: <message>``, never a traceback.

Number lists (``--q0``, ``--goal``) may be written ``-0.1,0.5,...``, ``--q0=-0.1,0.5``, or
as separate words ``--q0 -0.1 0.5 ...``: before argparse sees them, the words after such an
option that look like numbers are joined into one ``--q0=...`` word (plain argparse would
take ``-0.1,0.5`` for an option). ``pi`` is understood (``pi/3``, ``-2pi/3``, ``0.5*pi``).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import re
import sys
import tempfile
import textwrap
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import planner
from planner.errors import InvalidConfigurationError, InvalidPoseError, PlannerError

__all__ = ["main", "build_parser", "join_number_words", "EXIT_OK", "EXIT_NOT_REACHED", "EXIT_BAD_INPUT"]

EXIT_OK = 0
EXIT_NOT_REACHED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERNAL = 3
EXIT_INTERRUPTED = 130

PROG = "planner"

_NUM = r"(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
#: One number: a decimal, nan/inf, or a multiple/fraction of pi (``pi/3``, ``-2pi/3``, ``0.5*pi``).
_NUMBER = rf"[+-]?(?:{_NUM}|nan|inf(?:inity)?|(?:{_NUM}\*?)?pi(?:/{_NUM})?)"
_NUMBER_RE = re.compile(_NUMBER, re.IGNORECASE)
_PI_RE = re.compile(rf"([+-]?)({_NUM})?\*?pi(?:/({_NUM}))?", re.IGNORECASE)

#: Options whose value is a list of numbers (the words after them are joined).
LIST_OPTIONS = ("--q0", "--goal")
#: Options whose value is one number (a negative value after them is kept as a value).
NUMBER_OPTIONS = (
    "--tau",
    "--beta",
    "--position-tolerance",
    "--rotation-tolerance",
    "--max-iterations",
    "--max-joint-step",
    "--path-tolerance",
    "--max-time",
    "--seed",
    "--fps",
    "--live-seconds",
)

_EPILOG = """\
exit codes:
  0    success (plan: the goal was reached)
  1    plan: the goal was not reached; the plan file is still written and records why
  2    bad input: usage error, unknown robot/frame/joint, wrong number of joints, a goal that
       is not a rigid transform, unreadable URDF or plan file, missing optional extra
  3    internal error (a bug; rerun with --debug to see the traceback)
  130  interrupted (Ctrl-C)

number lists (--q0, --goal) can be written -0.1,0.5,... or --q0=-0.1,0.5,... or as separate
words (--q0 -0.1 0.5 ...); pi is understood (pi/3, -pi/2, 2*pi/3).
goal: 7 numbers x,y,z,qw,qx,qy,qz (m; unit quaternion, real part first) or 16 numbers
(row-major 4x4 homogeneous matrix), in the robot's base frame.
plan files: .json, .csv or .npz, by suffix (see planner.io); written atomically.
"""


class UsageError(Exception):
    """A command-line usage error (exit code 2)."""


class _Parser(argparse.ArgumentParser):
    """ArgumentParser that raises :class:`UsageError` instead of printing usage and exiting."""

    def error(self, message: str) -> None:  # type: ignore[override]
        """Raise the error; :func:`main` prints it on one line."""
        raise UsageError(f"{message} (see '{self.prog} --help')")


# ---------------------------------------------------------------------------------- argv tricks
def join_number_words(argv: Sequence[str]) -> list[str]:
    """Join the number words after list and number options into ``--option=value`` words.

    ``["--q0", "-0.1,0.5", "0.2", "--out", "p.json"]`` becomes
    ``["--q0=-0.1,0.5,0.2", "--out", "p.json"]``; ``["--tau", "-1e-3"]`` becomes
    ``["--tau=-1e-3"]``. Words after ``--`` are left alone.

    Args:
        argv: the command-line words (without the program name).

    Returns:
        The rewritten words.
    """
    out: list[str] = []
    i = 0
    while i < len(argv):
        word = argv[i]
        if word == "--":
            out.extend(argv[i:])
            break
        if word in LIST_OPTIONS:
            j = i + 1
            while j < len(argv) and _is_number_list(argv[j]):
                j += 1
            if j > i + 1:
                out.append(f"{word}={','.join(w.strip() for w in argv[i + 1 : j])}")
                i = j
                continue
        elif word in NUMBER_OPTIONS and i + 1 < len(argv) and _NUMBER_RE.fullmatch(argv[i + 1].strip()):
            out.append(f"{word}={argv[i + 1].strip()}")
            i += 2
            continue
        out.append(word)
        i += 1
    return out


def _is_number_list(word: str) -> bool:
    """True for a word made of numbers separated by commas and/or spaces (brackets allowed)."""
    parts = [w for w in re.split(r"[\s,]+", word.strip().strip("[]()")) if w]
    return bool(parts) and all(_NUMBER_RE.fullmatch(w) for w in parts)


def _number(text: str) -> float:
    """One number word (``-0.5``, ``1e-3``, ``nan``, ``pi/3``, ``-2pi``) as a float."""
    text = text.strip()
    m = _PI_RE.fullmatch(text)
    if m:
        sign = -1.0 if m.group(1) == "-" else 1.0
        factor = float(m.group(2)) if m.group(2) else 1.0
        divisor = float(m.group(3)) if m.group(3) else 1.0
        return sign * factor * math.pi / divisor
    if not _NUMBER_RE.fullmatch(text):
        raise ValueError(f"{text!r} is not a number")
    return float(text)


def number_list(text: str) -> tuple[float, ...]:
    """Parse ``"-0.1, 0.5 pi/3"`` (commas and/or spaces, optional brackets) into floats."""
    words = [w for w in re.split(r"[\s,]+", text.strip().strip("[]()")) if w]
    if not words:
        raise argparse.ArgumentTypeError(f"{text!r} is not a list of numbers")
    try:
        return tuple(_number(w) for w in words)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{text!r} is not a list of numbers: {err}") from err


def _q0_value(text: str) -> str | tuple[float, ...]:
    keyword = text.strip().lower()
    if keyword in ("neutral", "random"):
        return keyword
    try:
        return number_list(text)
    except argparse.ArgumentTypeError as err:
        raise argparse.ArgumentTypeError(f"{err}; expected numbers (rad or m), 'neutral' or 'random'") from err


def _float_value(text: str) -> float:
    try:
        return _number(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from err


def _names(text: str) -> list[str]:
    names = [w for w in re.split(r"[\s,]+", text.strip()) if w]
    if not names:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of names")
    return names


def _locks(text: str) -> dict[str, float]:
    out = {}
    for item in (w for w in re.split(r"[\s,]+", text.strip()) if w):
        name, sep, value = item.partition("=")
        try:
            if not (sep and name):
                raise ValueError(item)
            out[name] = _number(value)
        except ValueError as err:
            raise argparse.ArgumentTypeError(f"{item!r} is not NAME=VALUE (e.g. head_pan=0.3)") from err
    return out


# ---------------------------------------------------------------------------------- the parser
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``planner`` command (subcommands plan, info, replay, robots)."""
    parser = _Parser(
        prog=PROG,
        description="ScLERP motion planning for URDF robot arms (screw-linear interpolation on Pinocchio).",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {planner.__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def add(name: str, help_text: str, description: str) -> argparse.ArgumentParser:
        p = sub.add_parser(
            name,
            help=help_text,
            description=textwrap.fill(description, width=90),
            epilog=_EPILOG,
            formatter_class=argparse.RawDescriptionHelpFormatter,
            allow_abbrev=False,
        )
        # Also accepted after the command; SUPPRESS keeps the top-level value when absent.
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        return p

    # plan
    p = add(
        "plan",
        "plan a joint path to a goal pose",
        "Plan a joint path that moves the tip from FK(q0) to the goal along the screw path, print the "
        "validation (desired vs obtained pose, errors) and write the plan.",
    )
    _robot_arguments(p)
    p.add_argument(
        "--q0",
        type=_q0_value,
        default="neutral",
        metavar="Q",
        help="start configuration: n numbers (rad or m, joint order of 'planner info'), 'neutral' "
        "(default: zeros clipped into the limits) or 'random' (see --seed)",
    )
    p.add_argument("--seed", type=_seed, default=0, help="seed of --q0 random, a whole number >= 0 (default 0)")
    goal = p.add_mutually_exclusive_group(required=True)
    goal.add_argument(
        "--goal",
        type=number_list,
        metavar="G",
        help="goal pose of the tip in the base frame: x,y,z,qw,qx,qy,qz or 16 numbers (row-major 4x4)",
    )
    goal.add_argument(
        "--goal-file", metavar="FILE", help="read the goal from a file (JSON or text; a saved .json plan works)"
    )
    p.add_argument("--out", "-o", metavar="FILE", help="write the plan to FILE (.json, .csv or .npz)")
    _plan_option_arguments(p)
    _view_arguments(p)
    p.set_defaults(func=_cmd_plan)

    # info
    p = add("info", "describe a robot: joints, limits, frames", "List the planned joints with their limits, "
            "the tip and base, the locked joints and the frames of a robot.")
    _robot_arguments(p)
    p.add_argument("--frames", action="store_true", help="list every Pinocchio frame with its type")
    p.set_defaults(func=_cmd_info)

    # replay
    p = add(
        "replay",
        "replay a saved plan (HTML, plots, live viewer)",
        "Replay a plan saved by 'planner plan --out': print its validation, write an HTML replay or "
        "plots, or show it in a live MeshCat viewer. The robot is rebuilt from the file's robot record.",
    )
    p.add_argument("plan_file", metavar="PLAN", help="a plan file (.json, .csv or .npz)")
    _view_arguments(p)
    p.set_defaults(func=_cmd_replay)

    # robots
    p = add("robots", "list the example robots", "List the robots of the installed example-robot-data "
            "package usable as --robot NAME (with their default tip frame).")
    p.set_defaults(func=_cmd_robots)

    _add_batch_command(add)
    return parser


def _robot_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("robot")
    g.add_argument(
        "--robot", required=True, metavar="NAME|URDF",
        help="an example robot name (see 'planner robots', e.g. baxter) or a path to a .urdf file",
    )
    g.add_argument("--tip", help="tip frame (a link); required with a URDF file (Baxter default: left_gripper)")
    g.add_argument("--base", help="base link the poses are expressed in (default: the URDF root)")
    g.add_argument("--joints", type=_names, metavar="A,B,C", help="plan only these chain joints; lock the others")
    g.add_argument("--lock", type=_locks, action="append", metavar="J=V,...", help="values (rad or m) of locked joints")
    g.add_argument(
        "--package-dir", action="append", metavar="DIR", help="folder package:// meshes resolve against (URDF only)"
    )


def _plan_option_arguments(p: argparse.ArgumentParser) -> None:
    opts = p.add_argument_group("planner options (default: the planner's own defaults)")
    opts.add_argument("--mode", choices=("default", "report"), help="step rule (default: 'default')")
    opts.add_argument("--tau", type=_float_value, help="report mode: ScLERP fraction per step τ in (0, 1]")
    opts.add_argument("--beta", type=_float_value, help="report mode: joint step gain β in (0, 1]")
    opts.add_argument("--position-tolerance", type=_float_value, metavar="M", help="position tolerance, m (eq. 8)")
    opts.add_argument("--rotation-tolerance", type=_float_value, metavar="PHI", help="rotation tolerance (eq. 9)")
    opts.add_argument("--max-iterations", type=int, metavar="N", help="iteration bound")
    opts.add_argument("--max-joint-step", type=_float_value, metavar="RAD", help="largest joint move per step")
    opts.add_argument(
        "--path-tolerance", type=_float_value, metavar="M", help="how far the tip may stray from the screw path, m"
    )
    opts.add_argument("--max-time", type=_float_value, metavar="S", help="wall-time bound of the loop, s")


def _view_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("visualization (optional extras: [viz] for MeshCat, [plot] for matplotlib)")
    g.add_argument("--html", metavar="FILE", help="write a self-contained MeshCat replay page (.html)")
    g.add_argument("--plot", metavar="OUT", help="write plots: a .png file stem or a folder")
    g.add_argument("--live", action="store_true", help="show the plan in a live MeshCat viewer (Ctrl-C to quit)")
    g.add_argument("--open", action="store_true", help="with --live: open the viewer in a browser")
    g.add_argument("--live-seconds", type=_float_value, metavar="S", help="with --live: stop after S s")
    g.add_argument("--fps", type=_float_value, default=30.0, help="replay frames per second (default 30)")


# ---------------------------------------------------------------------------------- commands
def _looks_like_urdf(text: str) -> bool:
    return text.lower().endswith((".urdf", ".xml")) or os.sep in text or "/" in text or Path(text).is_file()


@contextlib.contextmanager
def _native_stderr_captured(show: bool) -> Iterator[None]:
    """Catch what C++ libraries (urdfdom) print straight to file descriptor 2 while loading a URDF.

    Their lines would break the one-line error promise; the error that matters is raised as a
    RobotError anyway. With ``--debug`` (``show``) the captured text is printed afterwards.
    """
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real fd 2 (embedded use): nothing to do
        yield
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            if show:
                sink.seek(0)
                sys.stderr.write(sink.read().decode(errors="replace"))


def _load_robot(args: argparse.Namespace) -> Any:
    with _native_stderr_captured(show=args.debug):
        return _build_robot(args)


def _build_robot(args: argparse.Namespace) -> Any:
    from planner.robot import Robot

    locked: dict[str, float] = {}
    for item in args.lock or []:
        locked.update(item)
    if _looks_like_urdf(args.robot):
        if not args.tip:
            raise UsageError(f"--tip is required when --robot is a URDF file ({args.robot}){_link_hint(args.robot)}")
        return Robot.from_urdf(
            args.robot, tip=args.tip, base=args.base, joints=args.joints, package_dirs=args.package_dir,
            locked=locked or None,
        )
    if args.package_dir:
        raise UsageError("--package-dir applies to a URDF file only, not to an example robot")
    return Robot.from_example(args.robot, tip=args.tip, base=args.base, joints=args.joints, locked=locked or None)


def _link_hint(path: str) -> str:
    """``"; links are: ..."`` for a readable URDF, else nothing (the real load reports the error)."""
    try:
        from planner.robot import _load_urdf

        urdf = _load_urdf(Path(path))
    except PlannerError:
        return ""
    return "; links are: " + ", ".join(link.name for link in urdf.robot.links)


def _start_configuration(args: argparse.Namespace, robot: Any) -> np.ndarray:
    if args.q0 == "neutral":
        return robot.neutral()
    if args.q0 == "random":
        return robot.random_configuration(np.random.default_rng(args.seed), margin=0.05)
    try:
        return robot.check_configuration(args.q0)
    except InvalidConfigurationError as err:
        raise InvalidConfigurationError(f"--q0: {len(args.q0)} values given; {err}") from err


def _goal(args: argparse.Namespace) -> np.ndarray:
    from planner import io as pio

    if args.goal_file is not None:
        return pio.load_goal(args.goal_file)
    try:
        return pio.parse_goal(args.goal)
    except InvalidPoseError as err:
        raise InvalidPoseError(f"--goal: {err}") from err


def _plan_options(args: argparse.Namespace) -> dict[str, Any]:
    names = ("mode", "tau", "beta", "position_tolerance", "rotation_tolerance", "max_iterations", "max_joint_step",
             "path_tolerance", "max_time")
    return {name: getattr(args, name) for name in names if getattr(args, name) is not None}


def _cmd_plan(args: argparse.Namespace) -> int:
    from planner import io as pio
    from planner.plan import plan as run_plan

    if args.out is not None:
        pio.check_plan_path(args.out)  # fail before planning
    _check_visualization(args)
    goal = _goal(args)
    robot = _load_robot(args)
    q0 = _start_configuration(args, robot)
    result = run_plan(robot, q0, goal, **_plan_options(args))
    written = pio.save_plan(result, args.out, robot=robot) if args.out is not None else None
    _print_validation(result, robot)
    if written is not None:
        print(f"plan written to  : {written}")
    _visualize(args, result, robot)
    if not result.converged:
        where = f"; the plan was written to {written}" if written else ""
        _error(f"{_one_line(result.message)}{where}", kind=f"goal not reached ({result.status})")
        return EXIT_NOT_REACHED
    return EXIT_OK


def _cmd_replay(args: argparse.Namespace) -> int:
    from planner import io as pio

    _check_visualization(args)
    result, spec = pio.load_plan(args.plan_file)
    robot = pio.robot_from_spec(spec) if spec is not None else None
    if robot is None and (args.html or args.live):
        raise UsageError(f"plan file {args.plan_file} records no robot; it cannot be replayed in MeshCat")
    if robot is not None and tuple(robot.joint_names) != tuple(result.joint_names):
        raise UsageError(
            f"plan joints {list(result.joint_names)} differ from the rebuilt robot's {list(robot.joint_names)}"
        )
    _print_validation(result, robot)
    _visualize(args, result, robot)
    return EXIT_OK


def _seed(text: str) -> int:
    """Argparse type of --seed: a whole number >= 0."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number >= 0")
    return value


def _check_visualization(args: argparse.Namespace) -> None:
    """Reject bad --html / --plot / --fps before any planning or writing."""
    if not (math.isfinite(args.fps) and args.fps > 0):
        raise UsageError(f"--fps {args.fps!r}: expected a positive number of frames per second")
    if args.html or args.live:
        from planner import replay

        replay.check_extra()
        if args.html:
            replay.check_html_path(args.html)
    if args.plot:
        from planner import plot

        plot.check_extra()
        plot.output_paths(args.plot)


def _visualize(args: argparse.Namespace, result: Any, robot: Any) -> None:
    if args.html:
        from planner.replay import save_html

        replay = save_html(result, robot, args.html, fps=args.fps)
        print(f"replay written to: {replay.path} ({replay.frames} frames, {replay.size_bytes / 1e6:.1f} MB)")
    if args.plot:
        from planner.plot import save_plots

        for path in save_plots(result, robot, args.plot):
            print(f"plot written to  : {path}")
    if args.live:
        from planner.replay import show

        viewer = show(result, robot, open_browser=args.open, fps=args.fps)
        try:
            print(f"live viewer at   : {viewer.url} (Ctrl-C to quit)", flush=True)
            try:
                viewer.wait(timeout=args.live_seconds)
            except KeyboardInterrupt:
                pass
        finally:
            viewer.close()


def _cmd_info(args: argparse.Namespace) -> int:
    robot = _load_robot(args)
    from planner.io import robot_spec

    spec = robot_spec(robot)
    source = f"example '{spec['example']}'" if spec["example"] else "URDF"
    print(f"robot : {robot.name} ({source}) {robot.urdf_path}")
    print(f"chain : base '{robot.base}' -> tip '{robot.tip}', {robot.n} planned joints")
    print("joints (q order):")
    rows = [("#", "name", "type", "lower rad", "upper rad", "lower deg", "upper deg")]
    for i, (name, jtype, lo, hi) in enumerate(zip(robot.joint_names, robot.joint_types, robot.lower, robot.upper,
                                                  strict=True)):
        deg = (f"{math.degrees(lo):.2f}", f"{math.degrees(hi):.2f}") if jtype != "prismatic" else ("(m)", "(m)")
        rows.append((str(i + 1), name, jtype, f"{lo:.4f}", f"{hi:.4f}", *deg))
    print(_table(rows, indent=2))
    if robot.locked:
        print(f"locked joints ({len(robot.locked)}), rad or m:")
        print(textwrap.fill(", ".join(f"{k}={v:g}" for k, v in robot.locked.items()), width=100,
                            initial_indent="  ", subsequent_indent="  "))
    else:
        print("locked joints: none")
    q = robot.neutral()
    print("tip pose at q = neutral (base frame):")
    print(_matrix_lines(robot.fk(q), indent=2))
    if args.frames:
        print(f"frames ({len(robot.model.frames)}):")
        rows = [("name", "type")] + [(f.name, str(f.type).rsplit(".", 1)[-1]) for f in robot.model.frames]
        print(_table(rows, indent=2))
    else:
        links = _link_frames(robot)
        print(f"link frames ({len(links)}; usable as --tip / --base; --frames lists all {len(robot.frame_names)}):")
        print(textwrap.fill(", ".join(links), width=100, initial_indent="  ", subsequent_indent="  "))
    return EXIT_OK


def _link_frames(robot: Any) -> list[str]:
    import pinocchio as pin

    return [f.name for f in robot.model.frames if f.type == pin.FrameType.BODY]


def _cmd_robots(args: argparse.Namespace) -> int:
    from planner.robot import DEFAULT_TIPS, example_names

    names = example_names()
    print(f"example robots ({len(names)}); '*' marks those with a default tip (others need --tip):")
    rows = [(("*" if n in DEFAULT_TIPS else " ") + " " + n, DEFAULT_TIPS.get(n, "")) for n in names]
    print(_table(rows, indent=2))
    return EXIT_OK


# ---------------------------------------------------------------------------------- batch (issue 13)
_BATCH_EPILOG = """\
cases files (see planner.batch_files): numbers in rad or m, poses in the base frame
  .csv    header row; columns id (optional), q0 and goal, each a cell of numbers separated by
          spaces or commas (quoted: "0.1, 0.2"), or one number per cell: q0_0..q0_{n-1} and
          goal_0..goal_6 (x,y,z,qw,qx,qy,qz) or goal_0..goal_15 (row-major 4x4); '#' comments
  .jsonl  one object per line: {"id": "a1", "q0": [...], "goal": [7 or 16 numbers, or 4x4]}
  .npz    arrays q0 (k,n), goal (k,4,4) | (k,7) | (k,16), optional id (k,)
  A bad row is recorded with its error (status "error") and the others are planned.
results folder (--out DIR): manifest.json, results.csv (one row per case, appended as cases
finish), results.parquet (at the end, when pyarrow is installed), paths/part-*.npz (--keep-paths).
A killed batch loses at most the cases in flight; --resume finishes it without redoing cases.
load it in Python with planner.load_batch(DIR).

exit codes:
  0    every case reached its goal
  1    some cases did not reach it or raised (the table records why)
  2    bad input (unreadable cases file, a folder holding another batch, bad option, ...)
  3    internal error;  130 interrupted (the results so far are kept: --resume)
"""


def _positive_int(text: str) -> int:
    """Argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number >= 1")
    return value


def _add_batch_command(add: Any) -> None:
    p = add(
        "batch",
        "plan many cases (a cases file or random ones), in parallel on Dask if asked",
        "Plan every case of a cases file (or N random reachable cases: issue 5's protocol) with the same "
        "options, in this process, on N local worker processes or on a Dask cluster, and write a results "
        "table (and joint paths) that a killed batch can resume.",
    )
    p.epilog = _BATCH_EPILOG
    _robot_arguments(p)
    src = p.add_argument_group("cases (one of)")
    src.add_argument("cases", nargs="?", metavar="CASES", help="cases file: .csv, .jsonl or .npz (formats below)")
    src.add_argument("--random", type=_positive_int, metavar="N", help="N random reachable cases instead of a file")
    src.add_argument("--seed", type=_seed, default=0, help="seed of --random (default 0)")
    src.add_argument(
        "--margin",
        type=_float_value,
        default=0.05,
        help="--random: fraction of each joint range left out on each side (default 0.05)",
    )
    run = p.add_argument_group("running")
    where = run.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=_positive_int,
        default=1,
        help="1: plan in this process (default); N: a local Dask cluster of N worker processes",
    )
    where.add_argument("--scheduler", metavar="ADDR", help="plan on an existing Dask cluster (tcp://host:8786)")
    run.add_argument("--chunk-size", type=_positive_int, default=None, metavar="K", help="cases per Dask task (20)")
    run.add_argument("--dashboard", metavar="ADDR", help="with --workers: serve the Dask dashboard (needs bokeh)")
    run.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    out = p.add_argument_group("results")
    out.add_argument("--out", "-o", metavar="DIR", help="results folder (new or empty, or with --resume)")
    out.add_argument("--resume", action="store_true", help="finish the batch in --out, skipping finished cases")
    out.add_argument("--keep-paths", action="store_true", help="store every joint path (paths/part-*.npz)")
    out.add_argument(
        "--flush-seconds",
        type=_float_value,
        default=2.0,
        metavar="S",
        help="longest time finished cases wait before they are written with their paths (default 2)",
    )
    _plan_option_arguments(p)
    p.set_defaults(func=_cmd_batch)


def _cmd_batch(args: argparse.Namespace) -> int:
    from planner import batch, batch_files

    if (args.cases is None) == (args.random is None):
        raise UsageError("give a cases file or --random N (one of them)")
    if (args.resume or args.keep_paths) and args.out is None:
        raise UsageError(f"{'--resume' if args.resume else '--keep-paths'} needs --out DIR")
    if args.dashboard and args.workers == 1:
        raise UsageError("--dashboard needs --workers N (N > 1): the dashboard is the local cluster's")
    if not (math.isfinite(args.flush_seconds) and args.flush_seconds >= 0):
        raise UsageError(f"--flush-seconds {args.flush_seconds!r}: expected a number of seconds >= 0")
    robot = _load_robot(args)
    options = _plan_options(args)
    if args.random is not None:
        cases = batch.random_cases(robot, args.random, args.seed, margin=args.margin)
        source: dict[str, Any] = {"random": args.random, "seed": args.seed, "margin": args.margin, "stream": robot.name}
        described = f"{args.random} random (seed {args.seed}, margin {args.margin:g})"
    else:
        cases = batch_files.read_cases(args.cases)
        source = batch_files.cases_fingerprint(args.cases)
        described = f"{len(cases)} from {args.cases}"
    batch.check_options(robot, **options)  # before any folder is written or cluster started
    running: dict[str, Any] = {
        "workers": args.workers,
        "scheduler": args.scheduler,
        "progress": not args.quiet,
        "dashboard_address": args.dashboard,
    }
    if args.chunk_size is not None:
        running["chunk_size"] = args.chunk_size
    run = batch_files.run_batch(
        robot,
        cases,
        args.out,
        cases_source=source,
        resume=args.resume,
        keep_paths=args.keep_paths,
        flush_seconds=args.flush_seconds,
        **running,
        **options,
    )
    on = (
        f"on the Dask cluster at {args.scheduler}"
        if args.scheduler
        else (f"on {args.workers} local Dask workers" if args.workers > 1 else "in this process")
    )
    now = run.summary
    print(f"cases        : {described}")
    print(f"planned      : {now.cases} now {on}" + (f", {run.done_before} done before" if run.done_before else ""))
    if run.folder is not None:
        total = batch_files.load_batch(run.folder).summary()
        for path in run.written:
            print(f"written      : {path}{'/' if path.is_dir() else ''}")
    else:
        total = now
    print(f"statuses     : {', '.join(f'{k} {v}' for k, v in sorted(total.statuses.items())) or 'none'}")
    print(f"plan time    : median {1e3 * total.median_plan_time:.4g} ms")
    print(f"throughput   : {now.throughput:.4g} plans/s ({now.cases} plans in {now.wall_time:.3g} s)")
    for case_id, error in total.first_errors:
        print(f"error        : case {case_id}: {error}")
    not_reached = total.cases - total.converged
    if not_reached:
        where = f"; see {run.folder / 'results.csv'}" if run.folder is not None else ""
        _error(
            f"{not_reached} of {total.cases} cases did not reach the goal ({total.errors} raised){where}",
            kind="not all reached",
        )
        return EXIT_NOT_REACHED
    return EXIT_OK


# ---------------------------------------------------------------------------------- printing
def _fmt(v: float) -> str:
    v = float(v)
    if abs(v) < 5e-5:
        v = 0.0
    return f"{v:9.4f}"


def _matrix_lines(T: np.ndarray, indent: int = 0) -> str:
    return "\n".join(" " * indent + "".join(_fmt(v) for v in row) for row in np.asarray(T))


def _table(rows: Sequence[Sequence[str]], indent: int = 0) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = (" " * indent + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows)
    return "\n".join(line.rstrip() for line in lines)


def _print_validation(result: Any, robot: Any) -> None:
    """Print the validation as in the report's Section 4.2: desired vs obtained pose, errors, status."""
    desired = np.asarray(result.goal)
    if robot is not None:
        obtained = robot.fk(result.q_final)
        label = "Obtained pose FK(q_final)"
    else:
        obtained = np.asarray(result.poses[-1])
        label = "Obtained pose (recorded)"
    left = ["Desired pose (goal)"] + _matrix_lines(desired).splitlines()
    right = [label] + _matrix_lines(obtained).splitlines()
    width = max(len(s) for s in left) + 4
    for a, b in zip(left, right, strict=True):
        print(f"{a.ljust(width)}{b}")
    ptol = result.options.get("position_tolerance")
    rtol = result.options.get("rotation_tolerance")
    ptol_text = f"  (eq. 8; tolerance {ptol:g} m)" if isinstance(ptol, (int, float)) else "  (eq. 8)"
    rtol_text = f"  (eq. 9; tolerance {rtol:g})" if isinstance(rtol, (int, float)) else "  (eq. 9)"
    print(f"position error   : {result.position_error:.6g} m{ptol_text}")
    print(f"rotation error   : {result.rotation_error:.6g}{rtol_text}")
    print(f"status           : {result.status} - {_one_line(result.message)}")
    best = result.best_index
    if 0 <= best < result.iterations:
        print(
            f"closest to goal  : step {best} (position error {result.position_errors[best]:.6g} m, "
            f"rotation error {result.rotation_errors[best]:.6g})"
        )
    step = result.max_joint_step
    print(f"iterations       : {result.iterations}  (mode {result.mode}; largest joint step {step:.4g})")
    print(f"time             : {result.elapsed:.4g} s")


def _one_line(text: Any) -> str:
    return " ".join(str(text).split())


def _error(message: str, kind: str = "error") -> None:
    print(f"{PROG}: {kind}: {_one_line(message)}", file=sys.stderr)


# ---------------------------------------------------------------------------------- entry point
def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``planner`` command.

    Args:
        argv: the words after the program name; default ``sys.argv[1:]``.

    Returns:
        The exit code: 0 success, 1 goal not reached, 2 bad input, 3 internal error,
        130 interrupted (see the module docstring).
    """
    words = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in words[: words.index("--")] if "--" in words else "--debug" in words
    try:
        try:
            args = build_parser().parse_args(join_number_words(words))
        except SystemExit as stop:  # --help, --version
            return int(stop.code or 0) if isinstance(stop.code, (int, type(None))) else EXIT_BAD_INPUT
        logging.basicConfig(level=logging.DEBUG if args.debug else logging.WARNING, format="%(name)s: %(message)s")
        if not args.debug:  # yourdfpy logs parse errors that the RobotError then reports on one line
            logging.getLogger("yourdfpy").setLevel(logging.CRITICAL)
        return int(args.func(args))
    except KeyboardInterrupt:
        _error("interrupted")
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `planner robots | head`: the reader left; nothing to say
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except UsageError as err:
        _error(str(err))
        return EXIT_BAD_INPUT
    except (PlannerError, OSError, ValueError) as err:
        if debug:
            raise
        _error(str(err))
        return EXIT_BAD_INPUT
    except Exception as err:
        if debug:
            raise
        _error(f"{type(err).__name__}: {err} (a bug; rerun with --debug for the traceback)", kind="internal error")
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
