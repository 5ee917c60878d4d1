"""Speed benchmark: the planner's numpy and numba paths per step and per plan, against pink and Pinocchio.

On issue 5's cases (``scripts/benchmark.py``: random start and goal configurations 0.05 inside
the limits, seeded per arm, free of self-collision with the planner's margin) for Baxter's left
arm, panda and UR5, in one process and one run:

* pink's median plan CPU time (``scripts/pink_driver.py``, its own arm-example settings);
* for each implementation (``numpy``, ``numba``: :mod:`planner.accel`) and each planning kind
  (``kinematic``: ``self_collision=False``; ``self-coll``: the default, self-collision avoided
  and certified), the median plan CPU time, pink's over it, µs per computed step (the loops'
  time over tracking + reconfiguration + IK steps) and that over one Pinocchio FK + Jacobian
  call (``robot.fk_jacobian``, timed between the arms' runs, median), and the success rate
  (status ``converged``). Every case is planned ``--repeats`` times (passes over the cases, pink's
  too) and its fastest counts: the medians are of those per-case minima, so a spell of the
  machine's noise in one pass does not move them.

A second table says where the numpy kinematic plan's time goes: the same cases planned by the
numpy loop with one group of its functions replaced by the compiled twin (``planner.accel.using``;
the loop, its glue and Pinocchio's calls stay as they are), and with all of them: the median plan,
the share of the numpy plans' total time that group saved, and pink's median over it. "all" is
the numpy loop's floor: no numpy rewrite of those functions can make its plans cheaper than that.
Each case is planned in every configuration in turn, ``--repeats`` times.

Usage: ``PYTHONPATH=. python scripts/benchmark_speed.py [--cases 30] [--seed 0] [--repeats 3]``. Needs numba
and pin-pink; the numba kernels are loaded before timing (compiled first if numba's cache is cold).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchmark import (  # noqa: E402
    POSITION_TOLERANCE,
    ROTATION_TOLERANCE,
    make_cases,
    measure_fk_jacobian,
    self_collision_free,
)
from pink_driver import PinkDriver, settings_for  # noqa: E402

from planner import accel  # noqa: E402
from planner.errors import PlannerError  # noqa: E402
from planner.plan import plan  # noqa: E402
from planner.robot import Robot  # noqa: E402

ARMS = ("baxter", "panda", "ur5")
KINDS = (("kinematic", False), ("self-coll", True))
#: The numpy functions of a kinematic plan, in groups, for the table of where its time goes (Ops fields).
GROUPS = {
    "none": (),
    "joint step": ("joint_step",),
    "target advance": ("advance_target",),
    "IK iteration": ("ik_iteration",),
    "screw-curve distances": ("curve_distance", "beyond_curve"),
    "position task": ("position_task",),
}
GROUPS["all"] = tuple(f for fields in GROUPS.values() for f in fields)


def numpy_shares(robot: Robot, cases: list, pink_ms: float, repeats: int) -> list[dict]:
    """One row per :data:`GROUPS` entry: the numpy kinematic plans with that group compiled (see the module doc)."""
    accel.use("numba")
    compiled = accel.for_plan()
    tolerances = {"position_tolerance": POSITION_TOLERANCE, "rotation_tolerance": ROTATION_TOLERANCE}
    mixes = {
        name: dataclasses.replace(accel.NUMPY, **{f: getattr(compiled, f) for f in fields})
        for name, fields in GROUPS.items()
    }
    cpu = {name: np.full((repeats, len(cases)), np.inf) for name in mixes}
    for r in range(repeats):
        for i, case in enumerate(cases):  # (each case in every configuration in turn: a slow spell hits them alike)
            for name, ops in mixes.items() if (r + i) % 2 == 0 else reversed(mixes.items()):
                with accel.using(ops):
                    started = time.thread_time()
                    try:
                        plan(robot, case.q_start, case.goal, self_collision=False, **tolerances)
                    except PlannerError:
                        pass
                    cpu[name][r, i] = time.thread_time() - started
    best = {name: times.min(axis=0) for name, times in cpu.items()}
    total = float(best["none"].sum())
    return [
        dict(
            group=name,
            plan_ms=1e3 * float(np.median(times)),
            saved=1.0 - float(times.sum()) / total,
            vs_pink=pink_ms / (1e3 * float(np.median(times))),
        )
        for name, times in best.items()
    ]


def run_arm(arm: str, n: int, seed: int, repeats: int) -> tuple[list[dict], list[dict]]:
    """``(rows, shares)``: a row per (implementation, kind) for ``arm`` with pink's median; :func:`numpy_shares`."""
    robot = Robot.from_example(arm)
    cases = make_cases(robot, arm, n, seed, accept=self_collision_free(robot))  # as scripts/benchmark.py
    tolerances = {"position_tolerance": POSITION_TOLERANCE, "rotation_tolerance": ROTATION_TOLERANCE}
    driver = PinkDriver(robot, settings_for(arm, **tolerances))
    fkj = [measure_fk_jacobian(robot, seed)]
    pink = np.full((repeats, n), np.inf)
    for r in range(repeats):
        for i, case in enumerate(cases):
            started = time.thread_time()
            driver.run(case.q_start, case.goal)
            pink[r, i] = time.thread_time() - started
    pink_ms = 1e3 * float(np.median(pink.min(axis=0)))
    rows = []
    for kernels in ("numpy", "numba"):
        accel.use(kernels)
        for kind, self_collision in KINDS:
            cpu, loop = np.full((repeats, n), np.inf), np.full((repeats, n), np.inf)
            steps, ok = 0, 0
            for r in range(repeats):
                for i, case in enumerate(cases):
                    started = time.thread_time()
                    try:
                        result = plan(robot, case.q_start, case.goal, self_collision=self_collision, **tolerances)
                    except PlannerError:
                        cpu[r, i], loop[r, i] = time.thread_time() - started, 0.0
                        continue
                    cpu[r, i], loop[r, i] = time.thread_time() - started, result.elapsed
                    if r == 0:  # (the same plan each time)
                        extra = result.extra
                        steps += sum(
                            extra.get(k, 0)
                            for k in ("tracking_iterations", "reconfiguration_iterations", "ik_iterations")
                        )
                        ok += result.status == "converged"
            fkj.append(measure_fk_jacobian(robot, seed))
            median_ms = 1e3 * float(np.median(cpu.min(axis=0)))
            rows.append(
                dict(
                    arm=arm,
                    kernels=kernels,
                    kind=kind,
                    plan_ms=median_ms,
                    pink_ms=pink_ms,
                    vs_pink=pink_ms / median_ms,
                    us_step=1e6 * float(loop.min(axis=0).sum()) / max(steps, 1),
                    success=ok / n,
                )
            )
    fkj_us = float(np.median(fkj))
    for row in rows:
        row["fkj_us"] = fkj_us
        row["x_fkj"] = row["us_step"] / fkj_us
    shares = [dict(arm=arm, **row) for row in numpy_shares(robot, cases, pink_ms, repeats)]
    return rows, shares


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=30, help="cases per arm (default 30)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3, help="times each case is planned; its fastest counts (3)")
    args = parser.parse_args(argv)
    if args.cases < 1 or args.repeats < 1:
        parser.error(f"--cases and --repeats must be at least 1, not {args.cases} and {args.repeats}")
    load = accel.warmup()
    load1 = os.getloadavg()[0]
    started = time.perf_counter()
    rows, shares = [], []
    for arm in ARMS:
        arm_rows, arm_shares = run_arm(arm, args.cases, args.seed, args.repeats)
        rows += arm_rows
        shares += arm_shares
    print(
        f"# {platform.machine()}, {os.cpu_count()} cores, load average {load1:.2f} at start and "
        f"{os.getloadavg()[0]:.2f} at end; numba kernels loaded in {load.seconds:.2f} s; "
        f"{args.cases} cases per arm, seed {args.seed}, each planned {args.repeats} times (its fastest counts); "
        f"CPU time of this thread; "
        f"run {time.perf_counter() - started:.0f} s"
    )
    head = "| arm | kernels | planning | median plan ms | pink ms | pink / plan | µs/step | FK+J µs | step / FK+J | "
    head += "success |"
    print(head)
    print("|---" * (head.count("|") - 1) + "|")
    for r in rows:
        print(
            f"| {r['arm']} | {r['kernels']} | {r['kind']} | {r['plan_ms']:.2f} | {r['pink_ms']:.2f} | "
            f"{r['vs_pink']:.1f}x | {r['us_step']:.1f} | {r['fkj_us']:.2f} | {r['x_fkj']:.1f}x | {r['success']:.0%} |"
        )
    print()
    print("# where the numpy kinematic plan's time goes: the numpy loop with one group of functions compiled")
    print("| arm | compiled | median plan ms | time saved | pink / plan |")
    print("|---|---|---|---|---|")
    for r in shares:
        print(f"| {r['arm']} | {r['group']} | {r['plan_ms']:.2f} | {r['saved']:.0%} | {r['vs_pink']:.1f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
