"""The ``planner`` command: plan a motion, describe a robot, replay a saved plan.

Run ``planner --help`` (or ``python -m planner.cli --help``). This module only parses
arguments, calls the library and maps outcomes to exit codes:

* 0 — success (``plan``: the goal was reached);
* 1 — ``plan``: the goal was not reached, or is ``unreachable`` (beyond the chain's reach);
  the plan file is written anyway and records why;
* 2 — bad input: a usage error or any :class:`planner.PlannerError` (unknown robot or frame,
  wrong number of joints, a goal that is not a rigid transform, unreadable file, missing
  optional extra, ...), or an OS error on a file the user named;
* 3 — an internal error (a bug: rerun with ``--debug`` for the traceback);
* 130 — interrupted (Ctrl-C), at any moment (see :mod:`planner._signals`);
* 143 — terminated (SIGTERM): temp files and the live viewer's server and folder are removed.

Errors are one line on stderr, ``planner: error: <message>``, never a traceback, at most
:data:`MAX_ERROR_CHARS` characters long. Python warnings (e.g. numpy's RuntimeWarnings) are
not printed (``--debug`` shows them).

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
import signal
import sys
import tempfile
import textwrap
import threading
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import planner
from planner import _signals
from planner.errors import InvalidConfigurationError, InvalidPoseError, PlannerError, shorten

__all__ = ["main", "build_parser", "join_number_words", "EXIT_OK", "EXIT_NOT_REACHED", "EXIT_BAD_INPUT"]

EXIT_OK = 0
EXIT_NOT_REACHED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERNAL = 3
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143

#: Longest error line printed, characters (a goal file of 10⁶ numbers gives a short line).
MAX_ERROR_CHARS = 4000

PROG = "planner"

_NUM = r"(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
#: One number: a decimal, nan/inf, or a multiple/fraction of pi (``pi/3``, ``-2pi/3``, ``0.5*pi``).
_NUMBER = rf"[+-]?(?:{_NUM}|nan|inf(?:inity)?|(?:{_NUM}\*?)?pi(?:/{_NUM})?)"
_NUMBER_RE = re.compile(_NUMBER, re.IGNORECASE)
_PI_RE = re.compile(rf"([+-]?)({_NUM})?\*?pi(?:/({_NUM}))?", re.IGNORECASE)

#: Options whose value is a list of numbers (the words after them are joined).
LIST_OPTIONS = ("--q0", "--goal", "--goal-q", "--q")
#: Options whose value is one number (a negative value after them is kept as a value).
NUMBER_OPTIONS = (
    "--samples",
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
# --- tasks and timing (issue 10): per-joint limit lists, and the timing numbers
LIST_OPTIONS += ("--max-velocity", "--max-acceleration")
NUMBER_OPTIONS += ("--velocity-scale", "--acceleration-scale", "--rate")

_EPILOG = """\
exit codes:
  0    success (plan: the goal was reached)
  1    plan: the goal was not reached (or is beyond the arm's reach: status 'unreachable');
       the plan file is still written and records why
  2    bad input: usage error, unknown robot/frame/joint, wrong number of joints, a goal that
       is not a rigid transform, unreadable URDF or plan file, missing optional extra
  3    internal error (a bug; rerun with --debug to see the traceback)
  130  interrupted (Ctrl-C)
  143  terminated (SIGTERM)

number lists (--q0, --goal, --goal-q, --q) can be written -0.1,0.5,... or --q0=-0.1,0.5,... or as separate
words (--q0 -0.1 0.5 ...); pi is understood (pi/3, -pi/2, 2*pi/3).
goal: 7 numbers x,y,z,qw,qx,qy,qz (m; unit quaternion, real part first) or 16 numbers
(row-major 4x4 homogeneous matrix), in the robot's base frame.
plan files: .json, .csv or .npz, by suffix (see planner.io); written atomically.
tasks: --goal repeated, or --waypoints FILE, plans one screw segment per pose, in order.
trajectories (--time, --trajectory): .csv, .json (ROS 2 JointTrajectory), .mcap / .db3 (rosbag2,
needs the [ros] extra); written atomically.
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
    """One number word (``-0.5``, ``1e-3``, ``nan``, ``pi/3``, ``-2pi``) as a float.

    Raises:
        ValueError: not a number, a division by zero (``pi/0``) or a result beyond the float range.
    """
    text = text.strip()
    m = _PI_RE.fullmatch(text)
    if m:
        sign = -1.0 if m.group(1) == "-" else 1.0
        factor = float(m.group(2)) if m.group(2) else 1.0
        divisor = float(m.group(3)) if m.group(3) else 1.0
        if divisor == 0.0:
            raise ValueError(f"{shorten(text)} divides by zero")
        value = sign * factor * math.pi / divisor
        if not math.isfinite(value):
            raise ValueError(f"{shorten(text)} is beyond the range of floating-point numbers")
        return value
    if not _NUMBER_RE.fullmatch(text):
        raise ValueError(f"{shorten(text)} is not a number")
    return float(text)


def number_list(text: str) -> tuple[float, ...]:
    """Parse ``"-0.1, 0.5 pi/3"`` (commas and/or spaces, optional brackets) into floats."""
    words = [w for w in re.split(r"[\s,]+", text.strip().strip("[]()")) if w]
    if not words:
        raise argparse.ArgumentTypeError(f"{shorten(text)} is not a list of numbers")
    try:
        return tuple(_number(w) for w in words)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{shorten(text)} is not a list of numbers: {err}") from err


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
        if not (sep and name):
            raise argparse.ArgumentTypeError(f"{shorten(item)} is not NAME=VALUE (e.g. head_pan=0.3)")
        try:
            out[name] = _number(value)
        except ValueError as err:
            raise argparse.ArgumentTypeError(f"{shorten(item)}: the value {err} (expected rad or m)") from err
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
        action="append",
        metavar="G",
        help="goal pose of the tip in the base frame: x,y,z,qw,qx,qy,qz or 16 numbers (row-major 4x4); "
        "repeat it for a task through several poses, in order",
    )
    goal.add_argument(
        "--goal-file", metavar="FILE", help="read the goal from a file (JSON or text; a saved .json plan works)"
    )
    goal.add_argument(
        "--goal-q",
        type=number_list,
        metavar="Q",
        help="plan to the tip pose FK(Q) of the configuration Q (n numbers, rad or m): a goal the arm can reach",
    )
    goal.add_argument(
        "--waypoints",
        metavar="FILE",
        help="a task: poses to go through in order, from a file (JSON list, or text with one pose a line: "
        "7 or 16 numbers)",
    )
    p.add_argument("--out", "-o", metavar="FILE", help="write the plan to FILE (.json, .csv or .npz)")
    _plan_option_arguments(p)
    p.add_argument(
        "--scene",
        metavar="FILE",
        help="world obstacles: a JSON scene file (boxes, spheres, cylinders, meshes; poses in the base frame; "
        "see planner.scene)",
    )
    _time_arguments(p, output=True)
    _view_arguments(p)
    p.set_defaults(func=_cmd_plan)

    # info
    p = add("info", "describe a robot: joints, limits, frames", "List the planned joints with their limits, "
            "the tip and base, the locked joints and the frames of a robot, and the tip pose at a "
            "configuration as the 7 numbers 'planner plan --goal' takes.")
    _robot_arguments(p)
    p.add_argument(
        "--q",
        type=_q0_value,
        default="neutral",
        metavar="Q",
        help="configuration whose tip pose is printed: n numbers (rad or m), 'neutral' (default) or 'random'",
    )
    p.add_argument("--seed", type=_seed, default=0, help="seed of --q random, a whole number >= 0 (default 0)")
    p.add_argument("--frames", action="store_true", help="list every Pinocchio frame with its type")
    p.add_argument("--collisions", action="store_true", help="summarize the collision model (geometries, pairs, SRDF)")
    p.set_defaults(func=_cmd_info)

    # srdf
    p = add(
        "srdf",
        "compute disabled collision pairs and write them as an SRDF",
        "Compute the link pairs not worth checking for collision, as MoveIt's setup assistant does "
        "(adjacent links, pairs in collision at the neutral configuration, in (almost) every sampled "
        "configuration or in none), over every joint of the URDF, and write them as an SRDF file "
        "(use it with --srdf FILE, or Robot.from_urdf(..., srdf=FILE)).",
    )
    _robot_arguments(p)
    p.add_argument("--out", "-o", metavar="FILE", required=True, help="the SRDF file to write (.srdf)")
    p.add_argument(
        "--samples",
        type=_samples,
        default=None,
        metavar="N",
        help="random configurations of the 'never in collision' test (default 1000; MoveIt: 10000)",
    )
    p.add_argument("--seed", type=_seed, default=0, help="seed of the sampling, a whole number >= 0 (default 0)")
    p.set_defaults(func=_cmd_srdf)

    # replay
    p = add(
        "replay",
        "replay a saved plan (HTML, plots, live viewer)",
        "Replay a plan saved by 'planner plan --out': print its validation, write an HTML replay or "
        "plots, or show it in a live MeshCat viewer. The robot is rebuilt from the file's robot record.",
    )
    p.add_argument("plan_file", metavar="PLAN", help="a plan file (.json, .csv or .npz)")
    p.add_argument(
        "--scene",
        metavar="FILE",
        help="scene JSON whose obstacles the replay and the clearance plot show (default: the scene the plan "
        "file records, if any)",
    )
    _time_arguments(p, output=False)
    _view_arguments(p)
    p.set_defaults(func=_cmd_replay)

    # robots
    p = add("robots", "list the example robots", "List the robots of the installed example-robot-data "
            "package usable as --robot NAME: which are arms, their default tip frame, and for an arm without "
            "one the link at the end of its longest chain (a --tip to try).")
    p.add_argument("--arms", action="store_true", help="list only the arms")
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
    g.add_argument(
        "--srdf",
        metavar="FILE",
        help="SRDF whose <disable_collisions> pairs are not checked (default: the example robot's own SRDF; "
        "for a URDF, pairs computed as 'planner srdf' does)",
    )


def _plan_option_arguments(p: argparse.ArgumentParser) -> None:
    """The planner options of plan and batch (planner.plan.PlanOptions, its ranges in the help)."""
    from planner.plan import COUNT_RANGES, OPTION_RANGES, PlanOptions

    d = PlanOptions()
    opts = p.add_argument_group("planner options (defaults: the planner's, shown here; report mode in brackets)")
    opts.add_argument("--mode", choices=("default", "report"), help="step rule (default: default)")
    low, high, _ = OPTION_RANGES["max_joint_step"]
    most = COUNT_RANGES["max_iterations"][1]
    for flag, kind, metavar, text in (
        ("--tau", _float_value, None, f"report mode: ScLERP fraction per step τ in (0, 1] ({d.tau:g})"),
        ("--beta", _float_value, None, f"report mode: joint step gain β in (0, 1] ({d.beta:g})"),
        ("--position-tolerance", _float_value, "M", f"position tolerance, m (eq. 8; default {d.position_tolerance:g} "
         "[0.01])"),
        ("--rotation-tolerance", _float_value, "PHI", "rotation tolerance (eq. 9 distance, at most √2; default "
         f"{d.rotation_tolerance:g} [0.01])"),
        ("--max-iterations", int, "N", f"iteration bound, 1 to {most} (default {d.max_iterations} [2000])"),
        ("--max-joint-step", _float_value, "RAD", f"largest joint move per step, rad or m, {low:g} to {high:.4g} "
         f"(default {d.max_joint_step:g})"),
        ("--path-tolerance", _float_value, "M", "how far the tip may stray from the screw path, m; inf: no limit "
         f"(default {d.path_tolerance:g})"),
        ("--max-time", _float_value, "S", "wall-time bound of the plan, s (default: none, inf)"),
        ("--collision-margin", _float_value, "M", "distance every checked pair of bodies keeps, m, at and between "
         f"the path's configurations (default {d.collision_margin:g})"),
    ):
        opts.add_argument(flag, type=kind, metavar=metavar, help=text)
    opts.add_argument(
        "--no-self-collision",
        dest="self_collision",
        action="store_false",
        default=None,
        help="do not check the robot against itself (default: checked when the URDF has collision geometry)",
    )


def _view_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("visualization (optional extras: [viz] for MeshCat, [plot] for matplotlib)")
    g.add_argument("--html", metavar="FILE", help="write a self-contained MeshCat replay page (.html)")
    g.add_argument("--plot", metavar="OUT", help="write plots: a .png file stem or a folder")
    g.add_argument("--live", action="store_true", help="show the plan in a live MeshCat viewer (Ctrl-C to quit)")
    g.add_argument("--open", action="store_true", help="with --live: open the viewer in a browser")
    g.add_argument("--live-seconds", type=_float_value, metavar="S", help="with --live: stop after S s (> 0)")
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
    srdf = {"srdf": args.srdf} if args.srdf else {}
    if _looks_like_urdf(args.robot):
        if not args.tip:
            raise UsageError(f"--tip is required when --robot is a URDF file ({args.robot}){_link_hint(args.robot)}")
        return Robot.from_urdf(
            args.robot, tip=args.tip, base=args.base, joints=args.joints, package_dirs=args.package_dir,
            locked=locked or None, **srdf,
        )
    if args.package_dir:
        raise UsageError("--package-dir applies to a URDF file only, not to an example robot")
    return Robot.from_example(
        args.robot, tip=args.tip, base=args.base, joints=args.joints, locked=locked or None, **srdf
    )


def _link_hint(path: str) -> str:
    """``"; links are: ..."`` for a readable URDF, else nothing (the real load reports the error)."""
    try:
        from planner.urdf import read_urdf

        tree = read_urdf(path)
    except PlannerError:
        return ""
    return "; links are: " + ", ".join(tree.links)


def _configuration(value: Any, seed: int, robot: Any, option: str) -> np.ndarray:
    """The configuration an option names: ``"neutral"``, ``"random"`` (seeded) or n numbers."""
    if value == "neutral":
        return robot.neutral()
    if value == "random":
        return robot.random_configuration(np.random.default_rng(seed), margin=0.05)
    try:
        return robot.check_configuration(value)
    except InvalidConfigurationError as err:
        raise InvalidConfigurationError(f"{option}: {len(value)} values given; {err}") from err


def _goals(args: argparse.Namespace, robot: Any = None) -> list[np.ndarray]:
    """The goal poses: one (--goal, --goal-file, --goal-q: FK with the robot), or a task's.

    A task's come from --goal repeated or --waypoints.
    """
    from planner import io as pio

    if args.goal_q is not None:
        return [robot.fk(_configuration(args.goal_q, 0, robot, "--goal-q"))]
    if args.goal_file is not None:
        return [pio.load_goal(args.goal_file)]
    if args.waypoints is not None:
        return pio.load_waypoints(args.waypoints)
    goals = []
    for k, values in enumerate(args.goal):
        try:
            goals.append(pio.parse_goal(values))
        except InvalidPoseError as err:
            where = f"--goal (number {k + 1})" if len(args.goal) > 1 else "--goal"
            raise InvalidPoseError(f"{where}: {err}") from err
    return goals


def _plan_options(args: argparse.Namespace) -> dict[str, Any]:
    names = ("mode", "tau", "beta", "position_tolerance", "rotation_tolerance", "max_iterations", "max_joint_step",
             "path_tolerance", "max_time", "collision_margin", "self_collision")
    return {name: getattr(args, name) for name in names if getattr(args, name) is not None}


def _cmd_plan(args: argparse.Namespace) -> int:
    from planner import io as pio
    from planner.plan import plan as run_plan

    if args.out is not None:
        pio.check_plan_path(args.out)  # fail before planning
    _check_visualization(args)
    timed = _check_timing(args)
    goals = _goals(args) if args.goal_q is None else None  # (a bad goal fails before the robot loads)
    scene = _scene(args)
    robot = _load_robot(args)
    q0 = _configuration(args.q0, args.seed, robot, "--q0")
    if goals is None:
        goals = _goals(args, robot)
    limits = _timing_limits(args, robot) if timed else None  # bad limits fail before planning
    task = None
    if len(goals) > 1 or args.waypoints is not None:
        from planner.task import plan_task

        task = plan_task(robot, q0, goals, scene=scene, **_plan_options(args))
        result = task.as_plan()
    else:
        result = run_plan(robot, q0, goals[0], scene=scene, **_plan_options(args))
    written = pio.save_plan(result, args.out, robot=robot, scene=scene) if args.out is not None else None
    if task is not None:
        _print_task(task)
    _print_validation(result, robot)
    if written is not None:
        print(f"plan written to  : {written}")
    trajectory = _time_plan(args, task if task is not None else result, robot, limits, scene) if timed else None
    _visualize(args, result, robot, trajectory, scene=scene)
    if not result.converged:
        where = f"; the plan was written to {written}" if written else ""
        _error(f"{_one_line(result.message)}{where}", kind=f"goal not reached ({result.status})")
        return EXIT_NOT_REACHED
    return EXIT_OK


def _cmd_replay(args: argparse.Namespace) -> int:
    from planner import io as pio

    _check_visualization(args)
    scene = _scene(args)  # --scene FILE overrides the scene the plan file records
    result, spec = pio.load_plan(args.plan_file)
    source = f"--scene {args.scene}"
    if scene is None:
        scene, source = pio.load_plan_scene(args.plan_file), "recorded in the plan file"
    robot = pio.robot_from_spec(spec) if spec is not None else None
    if robot is None and (args.html or args.live):
        raise UsageError(f"plan file {args.plan_file} records no robot; it cannot be replayed in MeshCat")
    if robot is not None:  # the recorded poses must be this robot's FK of the path (same URDF, same joints)
        pio.verify_plan(result, robot, where=f"plan file {str(args.plan_file)!r}")
    _print_validation(result, robot)
    if scene is not None:
        print(f"scene            : {len(scene)} obstacles ({source}): {', '.join(scene.names)}")
    trajectory = _replay_trajectory(args, result, robot)
    _visualize(args, result, robot, trajectory, scene)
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
    if args.live_seconds is not None and not (math.isfinite(args.live_seconds) and args.live_seconds > 0):
        raise UsageError(f"--live-seconds {args.live_seconds!r}: expected a positive number of seconds")
    if args.live_seconds is not None and not args.live:
        raise UsageError("--live-seconds applies with --live only")
    if args.html or args.live:
        from planner import replay

        replay.check_extra()
        if args.html:
            replay.check_html_path(args.html)
    if args.plot:
        from planner import plot

        plot.check_extra()
        plot.output_paths(args.plot)


def _visualize(args: argparse.Namespace, result: Any, robot: Any, trajectory: Any = None, scene: Any = None) -> None:
    """Write the --html replay and the --plot figures, show --live; with the scene's obstacles.

    ``scene`` (a planner.Scene) defaults to the --scene file when the command has one.
    """
    if scene is None and getattr(args, "scene", None) is not None:
        scene = _scene(args)
    keywords = {} if trajectory is None else {"trajectory": trajectory}  # real speed; else the untimed replay speed
    if scene is not None:
        keywords["scene"] = scene  # the obstacles (drawn, and measured in the clearance plot)
    if args.html:
        from planner.replay import save_html

        replay = save_html(result, robot, args.html, fps=args.fps, **keywords)
        speed = "real speed" if trajectory is not None else "untimed plan"
        seconds = f", {replay.duration:.2f} s at {speed}" if hasattr(replay, "duration") else ""
        drawn = f", {len(scene)} obstacles" if scene is not None else ""
        print(
            f"replay written to: {replay.path} ({replay.frames} frames{seconds}{drawn}, "
            f"{replay.size_bytes / 1e6:.1f} MB)"
        )
    if args.plot:
        from planner.plot import save_plots

        for path in save_plots(result, robot, args.plot, **keywords):
            print(f"plot written to  : {path}")
    if args.live:
        from planner.replay import show

        viewer = show(result, robot, open_browser=args.open, fps=args.fps, **keywords)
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
    q = _configuration(args.q, args.seed, robot, "--q")
    T = robot.fk(q)
    label = args.q if isinstance(args.q, str) else "--q"
    print(f"tip pose at q = {label} (base frame):")
    print(_matrix_lines(T, indent=2))
    if label != "--q":
        print(f"  q = {_numbers_word(q)}")
    print(f"  as --goal (x,y,z,qw,qx,qy,qz): {_numbers_word(_pose_numbers(T))}")
    if args.frames:
        print(f"frames ({len(robot.model.frames)}):")
        rows = [("name", "type")] + [(f.name, str(f.type).rsplit(".", 1)[-1]) for f in robot.model.frames]
        print(_table(rows, indent=2))
    else:
        links = _link_frames(robot)
        print(f"link frames ({len(links)}; usable as --tip / --base; --frames lists all {len(robot.frame_names)}):")
        print(textwrap.fill(", ".join(links), width=100, initial_indent="  ", subsequent_indent="  "))
    if args.collisions:
        _print_collision_model(robot)
    return EXIT_OK


# ---------------------------------------------------------------------------------- collisions (issue 9)
def _scene(args: argparse.Namespace) -> Any:
    """The --scene file as a planner.Scene (validated), or None."""
    if args.scene is None:
        return None
    from planner.scene import Scene

    return Scene.load(args.scene)


def _samples(text: str) -> int:
    """Argparse type of --samples: a whole number from 1 to 1000000."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 1_000_000:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number from 1 to 1000000")
    return value


def _print_collision_model(robot: Any) -> None:
    model = robot.collision_model
    if not model.has_geometry:
        print("collision model: none (the URDF has no <collision> geometry; no collision check can run)")
        return
    shapes = ", ".join(f"{n} {kind}" for kind, n in sorted(model.shape_counts().items()))
    if model.source == "srdf":
        source = f"SRDF {model.srdf_path}"
    else:
        note = f" (SRDF {robot.srdf_path} disables no pair)" if robot.srdf_path else ""
        source = f"computed{note}: " + ", ".join(
            f"{sum(1 for p in model.disabled if p.reason == r)} {r}" for r in ("Adjacent", "Default", "Always", "Never")
        )
    moving = sum(1 for g in model.geometry_model.geometryObjects if g.parentJoint > 0)
    print(f"collision model ({model.build_time:.2f} s to build):")
    print(f"  geometries     : {model.n_geometries} ({moving} moved by planned joints; {shapes})")
    print(f"  meshes         : {'convex hulls' if model.convex else 'triangle meshes'}")
    print(f"  pairs checked  : {model.n_pairs} of {model.candidate_pairs} on different joints")
    print(f"  disabled pairs : {source}")


def _cmd_srdf(args: argparse.Namespace) -> int:
    from planner.collision import DEFAULT_SAMPLES, disabled_pairs
    from planner.srdf import REASONS, write_srdf

    robot = _load_robot(args)
    samples = args.samples or DEFAULT_SAMPLES
    pairs = disabled_pairs(robot, samples=samples, seed=args.seed)
    if not pairs:
        raise UsageError(f"robot {robot.name!r} has no collision geometry; there is nothing to disable")
    comment = (
        f"disabled collision pairs of {robot.name} ({robot.urdf_path.name}) computed by sclerp-planner: "
        f"planner.collision.disabled_pairs, {samples} samples, seed {args.seed}"
    )
    path = write_srdf(args.out, robot.name, pairs, comment=comment)
    counts = ", ".join(f"{sum(1 for p in pairs if p.reason == r)} {r}" for r in REASONS)
    print(f"disabled pairs   : {len(pairs)} ({counts}; {samples} samples, seed {args.seed})")
    print(f"SRDF written to  : {path}")
    return EXIT_OK


def _link_frames(robot: Any) -> list[str]:
    import pinocchio as pin

    return [f.name for f in robot.model.frames if f.type == pin.FrameType.BODY]


def _cmd_robots(args: argparse.Namespace) -> int:
    from planner.robot import ARM_MIN_JOINTS, example_robots

    robots = example_robots()
    arms = [r for r in robots if r.arm]
    print(
        f"example robots ({len(robots)}, {len(arms)} arms; arm: a default tip, or a fixed base and a chain of "
        f">= {ARM_MIN_JOINTS} joints){'' if args.arms else '; --arms lists only the arms'}:"
    )
    rows = [("name", "arm", "default tip", "longest chain (a --tip to try)")]
    for r in arms if args.arms else robots:
        chain = f"{r.chain_joints} joints to {r.chain_tip}" if r.chain_tip else ("URDF unreadable" if r.problem else "")
        rows.append((r.name, "arm" if r.arm else "-", r.default_tip or "-", chain))
    print(_table(rows, indent=2))
    return EXIT_OK


# ------------------------------------------------------------------ tasks and timing (issue 10)
_TIMING_VALUES = ("joint_limits", "max_acceleration", "max_velocity", "velocity_scale", "acceleration_scale", "rate")


def _time_arguments(p: argparse.ArgumentParser, output: bool) -> None:
    g = p.add_argument_group(
        "timing (toppra): a trajectory within velocity and acceleration limits, at rest at both ends"
    )
    g.add_argument("--time", action="store_true", help="time-parameterize the plan and print its duration and peaks")
    if output:
        g.add_argument(
            "--trajectory",
            metavar="FILE",
            help="write the timed trajectory (implies --time): .csv, .json (ROS 2 JointTrajectory), "
            ".mcap or .db3 (rosbag2; the [ros] extra)",
        )
    else:
        g.add_argument(
            "--trajectory", metavar="FILE", help="replay at the timing of this trajectory file (.csv or .json)"
        )
    g.add_argument(
        "--joint-limits", metavar="YAML", help="MoveIt joint_limits.yaml (max_velocity, max_acceleration per joint)"
    )
    g.add_argument(
        "--max-acceleration",
        type=number_list,
        metavar="A",
        help="acceleration limit, rad/s^2: one number or one per joint (default: the yaml's, else 1, a "
        "conservative default the output names)",
    )
    g.add_argument(
        "--max-velocity", type=number_list, metavar="V", help="velocity limit, rad/s: one or one per joint (URDF's)"
    )
    g.add_argument("--velocity-scale", type=_float_value, metavar="S", help="factor in (0, 1] on the velocity limits")
    g.add_argument(
        "--acceleration-scale", type=_float_value, metavar="S", help="factor in (0, 1] on the acceleration limits"
    )
    g.add_argument("--rate", type=_float_value, metavar="HZ", help="trajectory samples per second (default 1000)")
    g.add_argument(
        "--stop-at-waypoints", action="store_true", help="a task: come to rest at each waypoint (default: pass through)"
    )


def _check_timing(args: argparse.Namespace, replaying: bool = False) -> bool:
    """Whether to time the plan; reject timing options without --time, and bad values, before planning."""
    from planner import trajectory_io

    timed = bool(args.time or (args.trajectory is not None and not replaying))
    given = [f"--{name.replace('_', '-')}" for name in _TIMING_VALUES if getattr(args, name) is not None]
    if args.stop_at_waypoints:
        given.append("--stop-at-waypoints")
    if given and not timed:
        raise UsageError(f"{', '.join(given)} apply to a timed plan: add --time (or --trajectory FILE)")
    if args.rate is not None and not (math.isfinite(args.rate) and args.rate > 0):
        raise UsageError(f"--rate {args.rate!r}: expected a positive number of samples per second")
    for name in ("velocity_scale", "acceleration_scale"):
        value = getattr(args, name)
        if value is not None and not 0 < value <= 1:
            raise UsageError(f"--{name.replace('_', '-')} {value!r}: expected a number in (0, 1]")
    if args.trajectory is not None and not replaying:
        suffix = trajectory_io.check_trajectory_path(args.trajectory)
        if suffix in (".mcap", ".db3"):
            import importlib.util

            if importlib.util.find_spec("rosbags") is None:
                raise planner.MissingExtraError(
                    f"--trajectory {args.trajectory}: rosbag2 files need the rosbags package: "
                    "pip install 'sclerp-planner[ros]'"
                )
        parent = Path(args.trajectory).parent
        if not parent.is_dir():
            raise UsageError(f"--trajectory {args.trajectory}: folder {str(parent)!r} does not exist")
    if args.joint_limits is not None:
        from planner.limits import read_joint_limits_yaml

        read_joint_limits_yaml(args.joint_limits)  # a malformed file fails now
    return timed


def _timing_limits(args: argparse.Namespace, robot: Any) -> Any:
    from planner.limits import joint_limits

    def one_or_all(values: Any) -> Any:
        return values[0] if values is not None and len(values) == 1 else values

    return joint_limits(
        robot,
        one_or_all(args.max_velocity),
        one_or_all(args.max_acceleration),
        yaml_path=args.joint_limits,
        velocity_scale=1.0 if args.velocity_scale is None else args.velocity_scale,
        acceleration_scale=1.0 if args.acceleration_scale is None else args.acceleration_scale,
    )


def _time_plan(args: argparse.Namespace, subject: Any, robot: Any, limits: Any, scene: Any = None) -> Any:
    """Time the plan or task (its timed motion checked against ``scene`` too), print the summary, write --trajectory."""
    from planner.trajectory import time_parameterize

    options: dict[str, Any] = {"limits": limits, "stop_at_waypoints": bool(args.stop_at_waypoints), "scene": scene}
    if args.rate is not None:
        options["rate_hz"] = float(args.rate)
    traj = time_parameterize(subject, robot, **options)
    _print_timing(traj)
    if getattr(args, "trajectory", None) is not None and not isinstance(args.trajectory, bool):
        from planner.trajectory_io import save_trajectory

        out = save_trajectory(traj, args.trajectory)
        rate = 1000.0 if args.rate is None else args.rate
        print(f"trajectory written to: {out} ({len(traj.times)} samples at {rate:g} Hz)")
    return traj


def _replay_trajectory(args: argparse.Namespace, result: Any, robot: Any) -> Any:
    """The trajectory ``planner replay`` plays: --trajectory FILE, or the plan timed with --time."""
    if args.trajectory is not None and args.time:
        raise UsageError("give either --trajectory FILE (its timing) or --time (time the plan now), not both")
    if args.trajectory is not None:
        from planner.trajectory_io import load_trajectory

        if [name for name in _TIMING_VALUES if getattr(args, name) is not None] or args.stop_at_waypoints:
            raise UsageError("the timing options apply to --time, not to a --trajectory file")
        traj = load_trajectory(args.trajectory)
        if tuple(traj.joint_names) != tuple(result.joint_names):
            raise UsageError(
                f"trajectory joints {list(traj.joint_names)} differ from the plan's {list(result.joint_names)}"
            )
        print(f"trajectory       : {args.trajectory} ({traj.duration:.3f} s, {len(traj.times)} samples)")
        return traj
    if not _check_timing(args, replaying=True):
        return None
    if robot is None:
        raise UsageError(f"plan file {args.plan_file} records no robot; it cannot be timed")
    return _time_plan(args, result, robot, _timing_limits(args, robot))


def _print_task(task: Any) -> None:
    """One line per segment, then the fraction done."""
    for k, seg in enumerate(task.segments):
        print(
            f"segment {k}        : {seg.status} in {seg.iterations} iterations to waypoint {k} "
            f"(position error {seg.position_error:.3g} m, rotation error {seg.rotation_error:.3g})"
        )
    left = len(task.waypoints) - len(task.segments)
    if left:
        print(f"not planned      : {left} waypoint(s) after the failed segment")
    print(f"task             : {task.completed} of {len(task.waypoints)} waypoints, fraction done {task.fraction:.3f}")


def _print_timing(traj: Any) -> None:
    """Duration, peak velocity and acceleration as shares of their limits, the limits used, the check."""
    check, limits = traj.check, traj.limits
    pieces, slowed = traj.info.get("pieces", 1), len(traj.info.get("refined", {}))
    print(
        f"duration         : {traj.duration:.4g} s  (stops at {len(traj.stops)} corner(s) inside; "
        f"{slowed} corner(s) passed slowly; {pieces} piece(s))"
    )
    for kind, ratios, values, unit in (
        ("velocity", check.velocity_ratios, limits.velocity, "rad/s"),
        ("acceleration", check.acceleration_ratios, limits.acceleration, "rad/s^2"),
    ):
        j = int(np.argmax(ratios))
        label = f"peak {kind}".ljust(17)
        print(f"{label}: {ratios[j]:.4f} of its limit ({traj.joint_names[j]}: limit {values[j]:.4g} {unit})")
    lines = limits.summary().splitlines()
    print(f"limits           : {lines[0]}")
    for line in lines[1:]:
        print(f"                   {line}")
    print(f"check            : {_one_line(check.message)}")
    if check.collision_checked:
        pair = " and ".join(check.closest_pair)
        print(
            f"timed clearance  : {check.min_clearance:.4g} m  ({pair} at t = {check.clearance_time:.3f} s; "
            f"collision margin {check.collision_margin:g} m certified between the samples too)"
        )
    else:
        print("timed clearance  : not checked (the plan was not collision-checked)")
    seconds = traj.info.get("clearance", {}).get("seconds", 0.0)
    print(f"timing time      : {traj.info.get('elapsed', float('nan')):.3g} s  (clearance check {seconds:.3g} s)")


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
    p.add_argument(
        "--scene",
        metavar="FILE",
        help="world obstacles for every case: a JSON scene file (see planner.scene); --random cases are drawn "
        "clear of them",
    )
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
    scene = _scene(args)
    robot = _load_robot(args)
    options = _plan_options(args)
    if scene is not None:
        options["scene"] = scene
    if args.random is not None:
        accept = batch.collision_free(robot, options)  # the starts the plans' checks accept
        cases = batch.random_cases(robot, args.random, args.seed, margin=args.margin, accept=accept)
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


def _numbers_word(values: Any) -> str:
    """Numbers as one comma-separated word that --goal, --q0 and --q read back (10 significant digits)."""
    return ",".join(f"{float(v):.10g}" for v in np.asarray(values, dtype=float).reshape(-1))


def _pose_numbers(T: np.ndarray) -> np.ndarray:
    """The 7 numbers x, y, z, qw, qx, qy, qz of a pose (quaternion real part first, qw ≥ 0)."""
    from planner.dualquat import quat_from_matrix

    return np.concatenate([T[:3, 3], quat_from_matrix(T[:3, :3])])


def _table(rows: Sequence[Sequence[str]], indent: int = 0) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = (" " * indent + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows)
    return "\n".join(line.rstrip() for line in lines)


def _clearance_line(result: Any) -> str:
    """The smallest distance between checked bodies, or that nothing was checked."""
    if not getattr(result, "collision_checked", False):
        return "clearance        : not checked (no collision geometry, or the checks were turned off)"
    margin = result.options.get("collision_margin")
    pair = " and ".join(result.closest_pair)
    return f"clearance        : {result.min_clearance:.4g} m  ({pair}; collision margin {margin:g} m)"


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
    for line in _path_lines(result):
        print(line)
    print(_clearance_line(result))
    best = result.best_index
    if 0 <= best < result.iterations:
        print(
            f"closest to goal  : step {best} (position error {result.position_errors[best]:.6g} m, "
            f"rotation error {result.rotation_errors[best]:.6g})"
        )
    step = result.max_joint_step
    print(f"iterations       : {result.iterations}  (mode {result.mode}; largest joint step {step:.4g})")
    print(f"time             : {result.elapsed:.4g} s")


def _path_lines(result: Any) -> list[str]:
    """The screw-path deviation, and one line saying where the plan left the path if it did."""
    deviation = float(result.path_deviation)
    if not math.isfinite(deviation):
        return []
    tolerance = result.options.get("path_tolerance")
    if result.mode == "report" or not isinstance(tolerance, (int, float)):
        return [f"path deviation   : {deviation:.4g} m  (largest distance of the tip from the screw path)"]
    lines = [
        f"path deviation   : {deviation:.4g} m  (largest distance of the tip from the screw path; "
        f"path_tolerance {tolerance:g} m)"
    ]
    if deviation > tolerance:
        extra = result.extra
        left, back = extra.get("left_path_at"), extra.get("rejoined_path_at")
        where = f" between steps {left} and {back} (where two passes were joined)" if left is not None else ""
        lines.append(f"off the path     : the plan left the screw path{where}, by up to {deviation:.4g} m")
    return lines


def _one_line(text: Any) -> str:
    return " ".join(str(text).split())


def _bounded(text: str, limit: int = MAX_ERROR_CHARS) -> str:
    """``text`` on one line, cut to ``limit`` characters (saying how long it was)."""
    line = _one_line(text)
    if len(line) <= limit:
        return line
    return f"{line[: limit - 40].rstrip()} ... ({len(line)} characters)"


def _error(message: str, kind: str = "error") -> None:
    print(f"{PROG}: {kind}: {_bounded(message)}", file=sys.stderr)


# ---------------------------------------------------------------------------------- entry point
class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that ``finally`` blocks (temp files, the live viewer) run."""


def _raise_terminated(signum: int, frame: Any) -> None:
    raise _Terminated


@contextlib.contextmanager
def _sigterm_unwinds() -> Iterator[None]:
    """While inside, SIGTERM raises :class:`_Terminated` (main thread only); the old handler comes back after.

    Entered after :func:`_preload`: an exception raised during trimesh's import would be swallowed.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _preload(command: str) -> None:
    """Import what ``command`` needs now, while Ctrl-C and SIGTERM still exit at once (:mod:`planner._signals`).

    (The URDF is read by :mod:`planner.urdf`, not yourdfpy: trimesh, which yourdfpy imports and
    which catches ``BaseException`` around its optional imports, is not imported by a command.)
    """
    if command in ("plan", "info", "replay"):
        import planner.io  # noqa: F401
        import planner.plan  # noqa: F401
        import planner.robot  # noqa: F401


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``planner`` command.

    Args:
        argv: the words after the program name; default ``sys.argv[1:]``.

    Returns:
        The exit code: 0 success, 1 goal not reached, 2 bad input, 3 internal error,
        130 interrupted, 143 terminated (see the module docstring).
    """
    words = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in words[: words.index("--")] if "--" in words else "--debug" in words
    try:
        with warnings.catch_warnings():
            if not debug:  # (numpy's RuntimeWarnings and the like would come before the one error line)
                warnings.simplefilter("ignore")
            return _run(words)
    except KeyboardInterrupt:
        _error("interrupted")
        return EXIT_INTERRUPTED
    except _Terminated:
        _error("terminated")
        return EXIT_TERMINATED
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


def _run(words: list[str]) -> int:
    """Parse ``words``, import what the command needs, run it; exceptions go to :func:`main`."""
    try:
        args = build_parser().parse_args(join_number_words(words))
    except SystemExit as stop:  # --help, --version
        return int(stop.code or 0) if isinstance(stop.code, (int, type(None))) else EXIT_BAD_INPUT
    _preload(args.command)
    # From here a Ctrl-C is a KeyboardInterrupt and SIGTERM a _Terminated: `finally` blocks clean up.
    _signals.restore_defaults()
    logging.basicConfig(level=logging.DEBUG if args.debug else logging.WARNING, format="%(name)s: %(message)s")
    if not args.debug:  # yourdfpy (planner.poe's second reading of a URDF) logs parse errors; RobotError reports them
        logging.getLogger("yourdfpy").setLevel(logging.CRITICAL)
    with _sigterm_unwinds():
        return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
