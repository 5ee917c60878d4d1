#!/usr/bin/env python3
"""Benchmark: time parameterization of the planner's plans (cost, durations, optimality, limits).

Cases: issue 5's protocol, by importing ``scripts/benchmark.py``'s case generation: per arm,
seeded q_start and q_goal uniform in the URDF limits shrunk by 5 % of each range on each side,
goal = FK(q_goal). Each case is planned with the default mode (``planner.plan``); each plan
that converged is timed with ``planner.time_parameterize`` at the URDF's velocity limits and
the acceleration limit given (default 1 rad/s², Rethink's MoveIt setting for Baxter). Start and
goal configurations are drawn free of self-collision with the planner's margin, as
``scripts/benchmark.py`` draws them.

Measured per plan:
    * cost: wall time of ``time_parameterize`` (ms; the CPU time of the thread too), and its
      ratio to the plan's own wall time (measured in the same run, case by case);
    * duration (s), and its ratio to a reference: the same toppra problem (the same path
      pieces and limits) on a grid ``--reference-density`` times per knot interval (default
      64, against 8), with no averaging of the timing law and no stretch — the time-optimal
      duration along that path, to toppra's discretization (target: ratio ≤ 1.05);
    * the limits, densely and independently of the function's own verification: the
      trajectory is sampled at 4 kHz at times of this script's own (offset from the
      trajectory's samples) and the peaks of |q̇ᵢ|/vᵢ and |q̈ᵢ|/aᵢ are taken (must be ≤ 1 + 1e-6),
      with the tip deviation the verification reports (must be ≤ 1 mm);
    * stops (corners where the motion comes to rest) and refined corners (passed slowly);
    * the clearance check inside ``time_parameterize`` (the plans are collision-checked for
      self-collision by default, so their timed motions are certified to keep the margin too):
      its wall time (ms, ``info["clearance"]["seconds"]``) and its share of the timing's.

Times vary with the machine's load; the ratios measured in the same run are the comparable
figures. Run ``python scripts/benchmark_timing.py --help``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchmark import _versions, make_cases, self_collision_free  # noqa: E402  (issue 5's cases, versions line)

from planner.plan import plan  # noqa: E402
from planner.robot import Robot  # noqa: E402
from planner.trajectory import TimingError, reference_duration, time_parameterize  # noqa: E402

DEFAULT_ARMS = ("baxter", "panda", "ur5")
TARGET_RATIO = 1.05
DENSE_RATE = 4000.0  # Hz, this script's own sampling of the limits


@dataclass(frozen=True)
class CaseTiming:
    """One timed plan (times in s, durations in s, ratios dimensionless, deviation in m)."""

    case: int
    plan_time_s: float
    plan_cpu_s: float
    timing_time_s: float
    timing_cpu_s: float
    duration_s: float
    reference_s: float
    peak_velocity_ratio: float
    peak_acceleration_ratio: float
    tip_deviation_m: float
    stops: int
    refined: int
    grid_points: int
    clearance_time_s: float = float("nan")
    min_clearance_m: float = float("nan")
    error: str = ""


def _dense_peaks(traj: Any) -> tuple[float, float]:
    """Peaks of |q̇ᵢ|/vᵢ and |q̈ᵢ|/aᵢ at DENSE_RATE, at times offset from the trajectory's own samples."""
    t = np.concatenate([[0.0], np.arange(0.123 / DENSE_RATE, traj.duration, 1.0 / DENSE_RATE), [traj.duration]])
    _, qd, qdd = traj.sample(t)
    return (
        float(np.max(np.abs(qd) / traj.limits.velocity)),
        float(np.max(np.abs(qdd) / traj.limits.acceleration)),
    )


def run_arm(arm: str, cases: int, seed: int, acceleration: float, density: int, quiet: bool) -> list[CaseTiming]:
    """Plan and time every case of ``arm``; returns one record per converged plan."""
    robot = Robot.from_example(arm)
    out = []
    for case in make_cases(robot, arm, cases, seed, accept=self_collision_free(robot)):  # as scripts/benchmark.py
        started, cpu_started = time.perf_counter(), time.thread_time()
        result = plan(robot, case.q_start, case.goal)
        plan_time, plan_cpu = time.perf_counter() - started, time.thread_time() - cpu_started
        if not result.converged:
            continue
        wall, cpu = time.perf_counter(), time.thread_time()
        try:
            traj = time_parameterize(result, robot, max_acceleration=acceleration)
        except TimingError as err:
            out.append(CaseTiming(case.index, plan_time, plan_cpu, *(float("nan"),) * 7, 0, 0, 0, error=str(err)))
            if not quiet:
                print(f"{arm} case {case.index}: TimingError: {err}", file=sys.stderr, flush=True)
            continue
        wall, cpu = time.perf_counter() - wall, time.thread_time() - cpu
        reference = reference_duration(traj, density=density)
        rv, ra = _dense_peaks(traj)
        out.append(
            CaseTiming(
                case=case.index,
                plan_time_s=plan_time,
                plan_cpu_s=plan_cpu,
                timing_time_s=wall,
                timing_cpu_s=cpu,
                duration_s=traj.duration,
                reference_s=reference,
                peak_velocity_ratio=rv,
                peak_acceleration_ratio=ra,
                tip_deviation_m=traj.check.tip_deviation,
                stops=len(traj.stops),
                refined=len(traj.info["refined"]),
                grid_points=int(traj.info["grid_points"]),
                clearance_time_s=float(traj.info["clearance"]["seconds"]),
                min_clearance_m=float(traj.check.min_clearance),
            )
        )
        if not quiet and len(out) % 10 == 0:
            print(f"[{time.strftime('%H:%M:%S')}] {arm}: {len(out)} plans timed", file=sys.stderr, flush=True)
    return out


def summarize(arm: str, rows: list[CaseTiming]) -> dict[str, Any]:
    """Medians, percentiles and worst cases of one arm's records."""
    ok = [r for r in rows if not r.error]
    if not ok:
        return {"arm": arm, "plans": len(rows), "failures": len(rows)}

    def col(name: str) -> np.ndarray:
        return np.array([getattr(r, name) for r in ok], dtype=float)

    ratio = col("duration_s") / col("reference_s")
    cost_ratio = col("timing_time_s") / col("plan_time_s")
    cpu_ratio = col("timing_cpu_s") / col("plan_cpu_s")
    return {
        "arm": arm,
        "plans": len(rows),
        "failures": len(rows) - len(ok),
        "plan_ms": float(np.median(col("plan_time_s")) * 1e3),
        "timing_ms": float(np.median(col("timing_time_s")) * 1e3),
        "timing_cpu_ms": float(np.median(col("timing_cpu_s")) * 1e3),
        "timing_p95_ms": float(np.percentile(col("timing_time_s"), 95) * 1e3),
        "cost_ratio": float(np.median(cost_ratio)),
        "cpu_cost_ratio": float(np.median(cpu_ratio)),
        "duration_s": float(np.median(col("duration_s"))),
        "duration_p95_s": float(np.percentile(col("duration_s"), 95)),
        "ratio_median": float(np.median(ratio)),
        "ratio_p95": float(np.percentile(ratio, 95)),
        "ratio_max": float(np.max(ratio)),
        "within_target": float(np.mean(ratio <= TARGET_RATIO)),
        "peak_velocity_ratio": float(np.max(col("peak_velocity_ratio"))),
        "peak_acceleration_ratio": float(np.max(col("peak_acceleration_ratio"))),
        "tip_deviation_max_mm": float(np.max(col("tip_deviation_m")) * 1e3),
        "stops_per_plan": float(np.mean(col("stops"))),
        "refined_per_plan": float(np.mean(col("refined"))),
        "grid_points": float(np.median(col("grid_points"))),
        "clearance_ms": float(np.median(col("clearance_time_s")) * 1e3),
        "clearance_share": float(np.median(col("clearance_time_s") / col("timing_time_s"))),
    }


def format_table(summaries: list[dict[str, Any]], settings: dict[str, Any]) -> str:
    """The summaries as a fixed-width table, with the settings and the machine/versions line."""
    head = (
        f"{'arm':<7} {'plans':>5} {'fail':>4} {'plan ms':>8} {'time ms':>8} {'cpu ms':>7} {'p95 ms':>8} "
        f"{'cost/plan':>9} {'cpu':>5} {'dur s':>6} {'p95 s':>6} {'T/Tref':>7} {'p95':>6} {'max':>6} {'<=1.05':>7} "
        f"{'max v/v':>8} {'max a/a':>8} {'tip mm':>7} {'stops':>6} {'slowed':>6} {'grid':>6} "
        f"{'chk ms':>7} {'chk/time':>8}"
    )
    lines = [head, "-" * len(head)]
    for s in summaries:
        if "plan_ms" not in s:
            lines.append(f"{s['arm']:<7} {s['plans']:>5} {s['failures']:>4}  (no plan timed)")
            continue
        lines.append(
            f"{s['arm']:<7} {s['plans']:>5} {s['failures']:>4} {s['plan_ms']:>8.1f} {s['timing_ms']:>8.1f} "
            f"{s['timing_cpu_ms']:>7.1f} {s['timing_p95_ms']:>8.1f} {s['cost_ratio']:>9.1f} "
            f"{s['cpu_cost_ratio']:>5.1f} {s['duration_s']:>6.2f} "
            f"{s['duration_p95_s']:>6.2f} {s['ratio_median']:>7.4f} {s['ratio_p95']:>6.3f} {s['ratio_max']:>6.3f} "
            f"{100 * s['within_target']:>6.1f}% {s['peak_velocity_ratio']:>8.6f} {s['peak_acceleration_ratio']:>8.6f} "
            f"{s['tip_deviation_max_mm']:>7.3f} {s['stops_per_plan']:>6.2f} {s['refined_per_plan']:>6.2f} "
            f"{s['grid_points']:>6.0f} {s['clearance_ms']:>7.1f} {s['clearance_share']:>8.3f}"
        )
    m, v = settings["machine"], settings["versions"]
    lines += [
        "",
        "(medians over the converged plans; cost/plan = median of time_parameterize time / plan time, case by case",
        " (wall; cpu: CPU time of the thread);",
        f" T/Tref = duration / toppra on a {settings['reference_density']}x-per-knot grid, no averaging, no stretch;",
        f" max v/v, a/a = peaks sampled at {DENSE_RATE:g} Hz by this script; tip mm = largest tip deviation (1 kHz);",
        " stops = corners where the motion comes to rest; slowed = corners refined and passed slowly;",
        " chk ms = the clearance check inside time_parameterize (median), chk/time = its share of the timing.)",
        f"limits: URDF velocity, acceleration {settings['acceleration']:g} rad/s^2; {settings['cases']} cases per arm,"
        f" seed {settings['seed']}",
        f"machine: {m['platform']}, {m['cpus']} CPUs, Python {m['python']}; "
        + ", ".join(f"{k} {val}" for k, val in v.items()),
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(
        description="Benchmark planner.time_parameterize on issue 5's cases; prints a table, writes JSON."
    )
    parser.add_argument(
        "--arms", default=",".join(DEFAULT_ARMS), help="comma-separated arms (default baxter,panda,ur5)"
    )
    parser.add_argument("--cases", type=int, default=40, help="cases per arm (default 40)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0, as scripts/benchmark.py)")
    parser.add_argument("--acceleration", type=float, default=1.0, help="acceleration limit, rad/s^2 (default 1)")
    parser.add_argument("--reference-density", type=int, default=64, help="reference grid points per knot (64)")
    parser.add_argument("--json", default=None, help="also write the per-case records and summaries to this JSON file")
    parser.add_argument("--quick", action="store_true", help="smoke run: 4 cases per arm")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = parser.parse_args(argv)
    cases = 4 if args.quick else args.cases
    if cases < 1 or args.acceleration <= 0 or args.reference_density < 8:
        parser.error("--cases must be >= 1, --acceleration > 0 and --reference-density >= 8")
    arms = [a.strip() for a in args.arms.split(",") if a.strip()]
    versions = _versions()
    from importlib import metadata

    for name in ("toppra", "scipy"):
        versions[name] = metadata.version(name)
    settings = {
        "cases": cases,
        "seed": args.seed,
        "acceleration": args.acceleration,
        "reference_density": args.reference_density,
        "machine": {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count()},
        "versions": versions,
    }
    records, summaries = {}, []
    for arm in arms:
        rows = run_arm(arm, cases, args.seed, args.acceleration, args.reference_density, args.quiet)
        records[arm] = [asdict(r) for r in rows]
        summaries.append(summarize(arm, rows))
    print(format_table(summaries, settings))
    if args.json:
        Path(args.json).write_text(
            json.dumps({"settings": settings, "summaries": summaries, "cases": records}, indent=1)
        )
        print(f"JSON written to {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
