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
  (status ``converged``).

Usage: ``PYTHONPATH=. python scripts/benchmark_speed.py [--cases 30] [--seed 0]``. Needs numba
and pin-pink; the numba kernels are loaded before timing (compiled first if numba's cache is cold).
"""

from __future__ import annotations

import argparse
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


def run_arm(arm: str, n: int, seed: int) -> list[dict]:
    """One row per (implementation, kind) for ``arm``, with pink's median beside it."""
    robot = Robot.from_example(arm)
    cases = make_cases(robot, arm, n, seed, accept=self_collision_free(robot))  # as scripts/benchmark.py
    tolerances = {"position_tolerance": POSITION_TOLERANCE, "rotation_tolerance": ROTATION_TOLERANCE}
    driver = PinkDriver(robot, settings_for(arm, **tolerances))
    fkj = [measure_fk_jacobian(robot, seed)]
    pink = []
    for case in cases:
        started = time.thread_time()
        driver.run(case.q_start, case.goal)
        pink.append(time.thread_time() - started)
    pink_ms = 1e3 * float(np.median(pink))
    rows = []
    for kernels in ("numpy", "numba"):
        accel.use(kernels)
        for kind, self_collision in KINDS:
            cpu, loop, steps, ok = [], 0.0, 0, 0
            for case in cases:
                started = time.thread_time()
                try:
                    result = plan(robot, case.q_start, case.goal, self_collision=self_collision, **tolerances)
                except PlannerError:
                    cpu.append(time.thread_time() - started)
                    continue
                cpu.append(time.thread_time() - started)
                extra = result.extra
                loop += result.elapsed
                steps += sum(
                    extra.get(k, 0) for k in ("tracking_iterations", "reconfiguration_iterations", "ik_iterations")
                )
                ok += result.status == "converged"
            fkj.append(measure_fk_jacobian(robot, seed))
            median_ms = 1e3 * float(np.median(cpu))
            rows.append(
                dict(
                    arm=arm,
                    kernels=kernels,
                    kind=kind,
                    plan_ms=median_ms,
                    pink_ms=pink_ms,
                    vs_pink=pink_ms / median_ms,
                    us_step=1e6 * loop / max(steps, 1),
                    success=ok / n,
                )
            )
    fkj_us = float(np.median(fkj))
    for row in rows:
        row["fkj_us"] = fkj_us
        row["x_fkj"] = row["us_step"] / fkj_us
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=30, help="cases per arm (default 30)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    load = accel.warmup()
    load1 = os.getloadavg()[0]
    started = time.perf_counter()
    rows = [row for arm in ARMS for row in run_arm(arm, args.cases, args.seed)]
    print(
        f"# {platform.machine()}, {os.cpu_count()} cores, load average {load1:.2f} at start and "
        f"{os.getloadavg()[0]:.2f} at end; numba kernels loaded in {load.seconds:.2f} s; "
        f"{args.cases} cases per arm, seed {args.seed}; CPU time of this thread; "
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
