#!/usr/bin/env python3
"""Hand-coded POE kinematics (planner.poe) side by side with Pinocchio (planner.Robot).

For each arm, the POE twin ``PoeRobot.from_robot(robot)`` (joint twists = columns of the
spatial Jacobian at q = 0, reference pose = FK(0)) is compared with the Pinocchio robot:

* **agreement** over ``--samples`` seeded random configurations uniform inside the joint
  limits (continuous joints in [−π, π]): the largest tip position difference (m), the largest
  rotation angle between the two tip orientations (rad, ‖log(R_pinᵀ R_poe)‖) and the largest
  entry-wise difference of the (6, n) spatial Jacobians;
* **cost** of one FK + Jacobian evaluation (``fk_jacobian``) on each backend, in µs: the median
  over ``--repeat`` timeit repeats, each a pass over 100 fixed configurations, the two backends
  taking turns repeat by repeat (same run, same machine state);
* **the same plan** on both backends: one seeded problem per arm (start and goal
  configurations inside the limits shrunk by 20 % of each range, goal pose = FK(goal
  configuration)), planned with ``planner.plan.plan`` in the ``default`` and ``report``
  modes: the largest joint difference between the two paths (∞ if their lengths differ)
  and the median wall time of ``--plan-repeat`` runs on each backend.

It also checks the report's Baxter POE model (``planner.poe.report_baxter``): its axes
against the URDF's and the rotation of FK(π/3) against the matrix printed in the report.

The plan is also run on Pinocchio from q0 moved by 1e-14 per joint: the planner's own
sensitivity to round-off, to tell a backend disagreement from an ill-conditioned plan (the
report's rule B = Jᵀ(JJᵀ)⁻¹J₂ has no damping and amplifies round-off near singular
configurations).

Exit status 1 when a kinematics difference exceeds 1e-10, or two plan paths differ by more
than 1e-8 and by more than 10 times that sensitivity (see :func:`failures`).
Run ``python scripts/compare_poe.py --help``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import time
import timeit
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from planner.plan import plan
from planner.poe import REPORT_BAXTER_AXES, PoeRobot, report_baxter, urdf_joint_axes
from planner.robot import Robot

ROOT = Path(__file__).resolve().parents[1]
PRISMATIC_URDF = ROOT / "urdf" / "prismatic_arm.urdf"

#: Robot label → how to build it.
ARMS: dict[str, Callable[[], Robot]] = {
    "baxter_left": lambda: Robot.from_example("baxter"),
    "baxter_right": lambda: Robot.from_example("baxter", tip="right_gripper"),
    "panda": lambda: Robot.from_example("panda"),
    "ur5": lambda: Robot.from_example("ur5"),
    "kinova": lambda: Robot.from_example("kinova"),
    "xarm7": lambda: Robot.from_example("xarm7"),
    "prismatic_arm": lambda: Robot.from_urdf(PRISMATIC_URDF, tip="tool"),
}
MODES = ("default", "report")
KINEMATICS_TOLERANCE = 1e-10
PATH_TOLERANCE = 1e-8
#: q0 is moved by this much (rad or m, each joint) to measure the planner's own round-off sensitivity.
PERTURBATION = 1e-14
#: The rotation of FK(π/3) printed in the report, Section 4.1.
REPORT_FK_PI3_ROTATION = np.array(
    [[-0.4881, -0.8727, -0.0163], [-0.1422, 0.0979, -0.9850], [0.8611, -0.4784, -0.1719]]
)


def agreement(robot: Robot, poe: PoeRobot, samples: int, rng: np.random.Generator) -> dict[str, float]:
    """Largest FK position (m), rotation (rad) and Jacobian differences over random configurations."""
    pos = rot = jac = 0.0
    for _ in range(samples):
        q = robot.random_configuration(rng)
        T_pin, J_pin = robot.fk_jacobian(q)
        T_poe, J_poe = poe.fk_jacobian(q)
        pos = max(pos, float(np.linalg.norm(T_poe[:3, 3] - T_pin[:3, 3])))
        rot = max(rot, float(np.linalg.norm(pin.log3(T_pin[:3, :3].T @ T_poe[:3, :3]))))
        jac = max(jac, float(np.abs(J_poe - J_pin).max()))
    return {"fk_position_m": pos, "fk_rotation_rad": rot, "jacobian": jac}


def eval_cost(robot: Robot, poe: PoeRobot, rng: np.random.Generator, repeat: int) -> dict[str, float]:
    """Median µs of one ``fk_jacobian`` call on each backend (backends alternate repeat by repeat)."""
    qs = [robot.random_configuration(rng) for _ in range(100)]

    def sweep(kin) -> Callable[[], None]:
        f = kin.fk_jacobian
        return lambda: [f(q) for q in qs]

    runs: dict[str, list[float]] = {"pinocchio": [], "poe": []}
    sweep(robot)(), sweep(poe)()  # warm-up, not timed
    for _ in range(repeat):  # bounded
        for label, kin in (("pinocchio", robot), ("poe", poe)):
            runs[label].append(timeit.timeit(sweep(kin), number=1) / len(qs) * 1e6)
    pin_us = statistics.median(runs["pinocchio"])
    poe_us = statistics.median(runs["poe"])
    return {"pinocchio_us": pin_us, "poe_us": poe_us, "ratio": poe_us / pin_us}


def _plan(kinematics: Robot | PoeRobot, q0: np.ndarray, goal: np.ndarray, mode: str):
    """A plan of the kinematics alone (POE has no collision model, so the Pinocchio robot plans without one too)."""
    return plan(kinematics, q0, goal, mode=mode, self_collision=False)


def same_plan(robot: Robot, poe: PoeRobot, rng: np.random.Generator, plan_repeat: int) -> dict[str, Any]:
    """One problem, both modes, both backends: path difference and median times.

    Also the planner's own round-off sensitivity: the largest joint difference between the
    Pinocchio plan and the Pinocchio plan from q0 moved by ``PERTURBATION`` rad (random signs),
    and the largest condition number of the spatial Jacobian along the Pinocchio path.
    """
    q0 = robot.random_configuration(rng, margin=0.2)
    goal = robot.fk(robot.random_configuration(rng, margin=0.2))
    q0_moved = q0 + PERTURBATION * rng.choice([-1.0, 1.0], size=q0.shape)
    out: dict[str, Any] = {"q0": q0.tolist(), "goal": goal.tolist()}
    for mode in MODES:
        times: dict[str, list[float]] = {"pinocchio": [], "poe": []}
        plans = {label: _plan(kin, q0, goal, mode) for label, kin in (("pinocchio", robot), ("poe", poe))}
        for _ in range(plan_repeat):  # bounded; the runs above were warm-ups
            for label, kin in (("pinocchio", robot), ("poe", poe)):
                t = time.perf_counter()
                plans[label] = _plan(kin, q0, goal, mode)
                times[label].append(time.perf_counter() - t)
        a, b = plans["pinocchio"], plans["poe"]
        moved = _plan(robot, q0_moved, goal, mode)
        out[mode] = {
            "status_pinocchio": a.status,
            "status_poe": b.status,
            "iterations": a.iterations,
            "path_difference": _path_difference(a.path, b.path),
            "sensitivity": _path_difference(a.path, moved.path),
            "max_jacobian_condition": max(float(np.linalg.cond(robot.jacobian(q))) for q in a.path),
            "pinocchio_ms": statistics.median(times["pinocchio"]) * 1e3,
            "poe_ms": statistics.median(times["poe"]) * 1e3,
        }
    return out


def _path_difference(a: np.ndarray, b: np.ndarray) -> float:
    """Largest joint difference of two paths (rad or m); ∞ when their lengths differ."""
    return float(np.abs(a - b).max()) if a.shape == b.shape else math.inf


def report_model_check(robot: Robot) -> dict[str, float]:
    """The report's Baxter model: axes against the URDF, FK(π/3) rotation against the printed matrix."""
    axes, _ = urdf_joint_axes(robot)
    R = report_baxter(robot).fk(np.full(7, math.pi / 3))[:3, :3]
    return {
        "axes_vs_urdf": float(np.abs(axes - REPORT_BAXTER_AXES).max()),
        "fk_pi3_rotation_vs_printed": float(np.abs(R - REPORT_FK_PI3_ROTATION).max()),
        "fk_pi3_rotation_rounded_equal": bool(np.array_equal(np.round(R, 4), REPORT_FK_PI3_ROTATION)),
    }


def run(arms: Sequence[str], samples: int, seed: int, repeat: int, plan_repeat: int, quiet: bool) -> dict[str, Any]:
    """Run the whole comparison; returns the JSON-ready document."""
    rows = []
    for k, label in enumerate(arms):
        if not quiet:
            print(f"[{k + 1}/{len(arms)}] {label}", file=sys.stderr)
        robot = ARMS[label]()
        poe = PoeRobot.from_robot(robot)
        row: dict[str, Any] = {"robot": label, "n": robot.n, "joint_types": list(robot.joint_types)}
        # one random stream per part, so that e.g. --samples does not change the plan problems
        row.update(agreement(robot, poe, samples, np.random.default_rng([seed, k, 0])))
        row.update(eval_cost(robot, poe, np.random.default_rng([seed, k, 1]), repeat))
        row["plans"] = same_plan(robot, poe, np.random.default_rng([seed, k, 2]), plan_repeat)
        rows.append(row)
    doc: dict[str, Any] = {
        "machine": {
            "platform": platform.platform(),
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "pinocchio": pin.__version__,
            "numpy": np.__version__,
        },
        "samples": samples,
        "seed": seed,
        "repeat": repeat,
        "plan_repeat": plan_repeat,
        "rows": rows,
    }
    if "baxter_left" in arms:
        doc["report_model"] = report_model_check(ARMS["baxter_left"]())
    return doc


def _fmt(x: float) -> str:
    return "∞" if math.isinf(x) else f"{x:.1e}"


def table(doc: dict[str, Any]) -> str:
    """The comparison as a markdown table (plus a line on the report's model)."""
    head = (
        "| robot | n | FK pos (m) | FK rot (rad) | Jacobian | Pinocchio µs | POE µs | POE/Pin "
        "| path diff default | plan ms default Pin / POE | path diff report | plan ms report Pin / POE |"
    )
    lines = [head, "|" + "---|" * 12]
    for r in doc["rows"]:
        cells = [r["robot"], str(r["n"]), _fmt(r["fk_position_m"]), _fmt(r["fk_rotation_rad"]), _fmt(r["jacobian"])]
        cells += [f"{r['pinocchio_us']:.1f}", f"{r['poe_us']:.1f}", f"{r['ratio']:.1f}×"]
        for mode in MODES:
            p = r["plans"][mode]
            status = "" if p["status_pinocchio"] == p["status_poe"] == "converged" else (
                f" ({p['status_pinocchio']} / {p['status_poe']})"
            )
            cells.append(f"{_fmt(p['path_difference'])} ({_fmt(p['sensitivity'])}){status}")
            cells.append(f"{p['pinocchio_ms']:.1f} / {p['poe_ms']:.1f}")
        lines.append("| " + " | ".join(cells) + " |")
    m = doc["machine"]
    lines.append("")
    lines.append(
        "Path diff: largest joint difference (rad or m) between the Pinocchio and the POE plan; in parentheses, "
        f"between the Pinocchio plan and the Pinocchio plan from q0 moved by {PERTURBATION:g} per joint "
        "(the planner's own round-off sensitivity)."
    )
    lines.append(
        f"{doc['samples']} configurations per arm, seed {doc['seed']}; µs: median of {doc['repeat']} passes over "
        f"100 configurations; plans: median of {doc['plan_repeat']} runs. Python {m['python']}, "
        f"pinocchio {m['pinocchio']}, numpy {m['numpy']}, {m['machine']}, {m['cpus']} CPUs."
    )
    if "report_model" in doc:
        rm = doc["report_model"]
        lines.append(
            f"Report's Baxter POE model: axes vs URDF {rm['axes_vs_urdf']:.1e}; FK(π/3) rotation vs the printed "
            f"matrix {rm['fk_pi3_rotation_vs_printed']:.1e} "
            f"(equal to 4 decimals: {'yes' if rm['fk_pi3_rotation_rounded_equal'] else 'no'})."
        )
    return "\n".join(lines)


def failures(doc: dict[str, Any]) -> tuple[list[str], list[str]]:
    """``(disagreements, notes)``.

    A disagreement is a kinematics difference above 1e-10, or plan paths differing by more than
    1e-8 *and* by more than 10 times the planner's own round-off sensitivity. Paths differing by
    more than 1e-8 within that sensitivity (an ill-conditioned plan) give a note.
    """
    bad, notes = [], []
    for r in doc["rows"]:
        for key in ("fk_position_m", "fk_rotation_rad", "jacobian"):
            if not r[key] <= KINEMATICS_TOLERANCE:
                bad.append(f"{r['robot']}: {key} = {r[key]:.3g} > {KINEMATICS_TOLERANCE:g}")
        for mode in MODES:
            p = r["plans"][mode]
            d, sens = p["path_difference"], p["sensitivity"]
            if d <= PATH_TOLERANCE:
                continue
            text = (
                f"{r['robot']}: {mode} plan paths differ by {d:.3g} > {PATH_TOLERANCE:g}; the plan from q0 moved by "
                f"{PERTURBATION:g} differs by {sens:.3g}; max cond(J) on the path {p['max_jacobian_condition']:.3g}"
            )
            (notes if d <= 10 * sens else bad).append(text)
    return bad, notes


def write_json(path: str | os.PathLike, doc: dict[str, Any]) -> Path:
    """Write ``doc`` as JSON, atomically (temporary file in the same folder, then os.replace)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=target.name + ".", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1, default=lambda x: None if x is None else str(x))
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def _arms(text: str) -> list[str]:
    names = [s for s in text.split(",") if s]
    bad = [s for s in names if s not in ARMS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown arm(s) {bad or text!r}; choose from {', '.join(ARMS)}")
    return names


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from err
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be ≥ 1")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Compare the hand-coded POE kinematics with Pinocchio: agreement, cost, same plan.",
    )
    parser.add_argument(
        "--arms", type=_arms, default=list(ARMS), help=f"comma-separated arms (default: {','.join(ARMS)})"
    )
    parser.add_argument("--samples", type=_positive, default=2000, help="random configurations per arm (default 2000)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--repeat", type=_positive, default=31, help="timing repeats per backend (default 31)")
    parser.add_argument("--plan-repeat", type=_positive, default=5, help="runs of each plan per backend (default 5)")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON to PATH")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = parser.parse_args(argv)

    doc = run(args.arms, args.samples, args.seed, args.repeat, args.plan_repeat, args.quiet)
    print(table(doc))
    if args.json:
        print(f"wrote {write_json(args.json, doc)}", file=sys.stderr)
    bad, notes = failures(doc)
    for line in notes:
        print(f"ILL-CONDITIONED PLAN {line}", file=sys.stderr)
    for line in bad:
        print(f"DISAGREEMENT {line}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
