#!/usr/bin/env python3
"""Benchmark: the planner's two modes against pink on random reachable goals.

Protocol (TRAC-IK style random reachable goals, made into path planning). For each arm a
seeded set of N cases is drawn: q_start and q_goal uniform inside the URDF limits shrunk by
5 % of each range on each side (continuous joints: [−π, π]); the goal is FK(q_goal), so it is
reachable, and the start is q_start. Both configurations are rejection-sampled to be free of
self-collision with the planner's margin (``robot.collisions(q, margin=0.01)`` empty: URDF
collision geometry minus the SRDF's pairs; issue 9), so every case has a collision-free start
and goal; a robot without collision geometry keeps the plain draws. Every method gets the same
cases, in the same order (the methods take turns case by case, so slow drifts of the machine
hit them alike).

A plan succeeds when its last configuration is within 1 mm (report eq. 8) and an eq. (9)
quaternion distance of 1e-3 of the goal, every configuration is within the joint limits
(slack 1e-9), no joint moves more than 0.1 rad between consecutive configurations, and the
path does not collide with the robot itself. These are checked here from the returned joint
path alone (FK by Pinocchio, quaternion by Pinocchio), not read from the method's own report;
self-collision by the script's own coal check (``scripts/collision_audit.py``: its own geometry
model from the URDF and SRDF, the path sampled so that no joint moves more than 0.005 rad
between samples, ``pin.computeCollisions`` with security margin 0), for every path that meets
the other criteria (the column ``coll`` counts those that collide).

Methods:
    * ``default`` — ``planner.plan.plan(robot, q_start, goal)`` (the default mode; it avoids
      self-collision, the default ``self_collision=True``, margin 0.01 m);
    * ``report`` — ``plan(..., mode="report")``, the report's rule, with the benchmark's
      tolerances (1 mm, 1e-3) instead of the mode's default 1 cm / 1e-2 (it does not avoid
      collisions; it checks its path afterwards and ends ``collision`` if it finds one);
    * ``default@0.1`` — the default mode with ``max_joint_step`` at the protocol's own bound
      on a joint's move between configurations, 0.1 rad (less 1e-9 for rounding; the
      default, 0.05 rad, is half of it);
    * ``pink`` — pink's differential IK with the settings of its own arm examples, run to
      the same tolerances (see ``scripts/pink_driver.py`` for settings and stopping rule).

Time is wall time (``time.perf_counter``) around each whole planning call; the CPU time of
the thread over the same call (``time.thread_time``) is shown too, as other processes on the
machine inflate wall time but not CPU time. The screw-path
deviation of a plan is the largest distance (mm) from the tip positions along its path to the
densely sampled ScLERP curve T(s) = T_start·exp(s·log(T_start⁻¹T_goal))
(:func:`planner.path.path_deviation`), computed outside the timed region, for successful plans.
The per-iteration cost (time / iterations, median over plans) is compared with one Pinocchio
FK + Jacobian evaluation (``Robot.fk_jacobian``), timed in the same run; so is the cost per
*step computed* (``us/step``: time over every step of the plan's loops, the discarded ones, the
reconfiguration's and the inverse kinematics' included; pink: its iterations).

Run ``python scripts/benchmark.py --help``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
import timeit
import zlib
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from collision_audit import MARGIN, CollisionAudit

from planner.errors import PlannerError
from planner.io import atomic_write
from planner.path import path_deviation
from planner.plan import plan
from planner.robot import Robot

METHODS = ("report", "default", "default@0.1", "pink")
DEFAULT_ARMS = ("baxter", "panda", "ur5")
POSITION_TOLERANCE = 1e-3  # m, eq. (8)
ROTATION_TOLERANCE = 1e-3  # eq. (9) metric
MAX_JOINT_STEP = 0.1  # rad (or m) between consecutive configurations
LIMIT_SLACK = 1e-9  # rad or m
LIMIT_MARGIN = 0.05  # fraction of each joint range left out on each side when drawing cases
MAX_DRAWS = 1000  # draws allowed for one collision-free configuration
#: plan() options of the planner's methods (the tolerances are added to each).
PLANNER_OPTIONS: dict[str, dict[str, Any]] = {
    "report": {"mode": "report"},
    "default": {"mode": "default"},
    # (less 1e-9: a step scaled to exactly 0.1 can come out a rounding error above the bound)
    "default@0.1": {"mode": "default", "max_joint_step": MAX_JOINT_STEP - 1e-9},
}


# ------------------------------------------------------------------------------------ values


@dataclass(frozen=True)
class Case:
    """One benchmark case: start configuration, goal configuration and goal pose (base frame)."""

    index: int
    q_start: np.ndarray
    q_goal: np.ndarray
    goal: np.ndarray


@dataclass(frozen=True)
class CaseResult:
    """How one method did on one case (times in s, errors in m and eq. 9 units, steps in rad)."""

    case: int
    status: str
    time_s: float
    iterations: int
    position_error: float
    rotation_error: float
    limit_violation: bool
    max_joint_step: float
    jump: bool
    success: bool
    deviation_mm: float  # largest distance to the screw path, mm (nan unless success)
    loop_time_s: float = math.nan  # the method's own timing of its loop (Plan.elapsed), s
    cpu_time_s: float = math.nan  # CPU time of this thread over the call (time.thread_time), s
    steps: int = 0  # every step the method computed: kept or not, tracking, reconfiguration and IK
    collides: bool | None = None  # the path collides (dense coal check); None: not checked


@dataclass(frozen=True)
class MethodResult:
    """Summary of one method on one arm, with its per-case results.

    Times in ms, errors in mm and eq. (9) units, deviations in mm, steps in rad.
    """

    arm: str
    method: str
    cases: int
    success_rate: float
    median_time_ms: float
    median_cpu_time_ms: float
    p95_time_ms: float
    median_iterations: float
    us_per_iteration: float
    us_per_step: float
    step_cost_ratio: float
    fk_jacobian_us: float
    iteration_cost_ratio: float
    median_position_error_mm: float
    median_rotation_error: float
    limit_violations: int
    jumps: int
    collisions: int  # paths meeting every other criterion that collide (dense coal check)
    largest_joint_step: float
    deviation_median_mm: float
    deviation_max_mm: float
    deviation_quartiles_mm: tuple[float, float, float]
    within_5mm: float
    median_success_time_ms: float
    median_failure_time_ms: float
    failure_success_time_ratio: float
    statuses: dict[str, int]
    failure_statuses: dict[str, int]
    per_case: list[CaseResult] = field(repr=False)


@dataclass(frozen=True)
class BenchmarkResult:
    """Everything one run measured."""

    results: list[MethodResult]
    fk_jacobian_us: dict[str, float]
    settings: dict[str, Any]
    total_time_s: float


# ------------------------------------------------------------------------------------ cases


def make_cases(robot: Robot, arm: str, n: int, seed: int, accept: Any = None, max_draws: int = MAX_DRAWS) -> list[Case]:
    """Draw ``n`` seeded cases for ``arm`` (the seed is mixed with the arm name).

    q_start, then q_goal, uniform inside the limits shrunk by ``LIMIT_MARGIN``; with ``accept``
    (``accept(q) -> bool``), each is redrawn until accepted (rejection sampling). The draws are
    those of ``planner.batch.random_cases(robot, n, seed, LIMIT_MARGIN, accept, stream=arm)``.

    Raises:
        PlannerError: ``accept`` rejected ``max_draws`` draws in a row.
    """
    rng = np.random.default_rng([seed, zlib.crc32(arm.encode())])

    def draw(index: int, which: str) -> np.ndarray:
        for _ in range(max_draws):
            q = robot.random_configuration(rng, margin=LIMIT_MARGIN)
            if accept is None or accept(q):
                return q
        raise PlannerError(f"{max_draws} draws in a row were rejected for case {index}'s {which} configuration")

    cases = []
    for i in range(n):
        q_start = draw(i, "start")
        q_goal = draw(i, "goal")
        cases.append(Case(i, q_start, q_goal, robot.fk(q_goal)))
    return cases


def self_collision_free(robot: Robot, margin: float = MARGIN) -> Any:
    """``accept(q)`` for :func:`make_cases`: no self-collision pair closer than ``margin`` (m); None if no geometry."""
    if not robot.collision_model.has_geometry:
        return None
    return lambda q: not robot.collisions(q, margin=margin)


def measure_fk_jacobian(robot: Robot, seed: int, configs: int = 100, repeats: int = 7) -> float:
    """Median wall time of one ``robot.fk_jacobian(q)`` call, µs (random q inside the limits)."""
    rng = np.random.default_rng(seed)
    qs = [robot.random_configuration(rng) for _ in range(configs)]

    def run() -> None:
        for q in qs:
            robot.fk_jacobian(q)

    run()  # warm up
    times = timeit.repeat(run, number=10, repeat=repeats)
    return float(np.median(times) / (10 * configs) * 1e6)


class FkJacobianTimer:
    """One ``robot.fk_jacobian`` timed at the start, after every tenth of ``n`` cases and at the end.

    The median of those samples (:meth:`finish`, µs) saw the same machine load as the plans.
    """

    def __init__(self, robot: Robot, seed: int, n: int) -> None:
        """Take the first sample."""
        self.robot, self.seed, self.every = robot, seed, max(1, n // 10)
        self.samples = [measure_fk_jacobian(robot, seed)]

    def case_done(self, index: int) -> None:
        """Call after case ``index`` (0-based)."""
        if (index + 1) % self.every == 0:
            self.samples.append(measure_fk_jacobian(self.robot, self.seed))

    def finish(self) -> float:
        """Take the last sample; the median of all, µs."""
        self.samples.append(measure_fk_jacobian(self.robot, self.seed))
        return float(np.median(self.samples))


# ------------------------------------------------------------------------------------ scoring


def _quat(R: np.ndarray) -> np.ndarray:
    return np.asarray(pin.Quaternion(R).coeffs())  # (x, y, z, w); the metric is order-free


def score(
    robot: Robot,
    case: Case,
    path: np.ndarray,
    status: str,
    time_s: float,
    iterations: int,
    audit: CollisionAudit | None = None,
) -> CaseResult:
    """Check a joint path against the success criteria (independently of the method).

    With ``audit``, a path that meets the other criteria is also checked for collisions
    (:meth:`CollisionAudit.first_collision`) and fails when it collides.
    """
    path = np.atleast_2d(np.asarray(path, dtype=float))
    final = robot.fk(path[-1])
    e_p = float(np.linalg.norm(final[:3, 3] - case.goal[:3, 3]))
    qa, qb = _quat(final[:3, :3]), _quat(case.goal[:3, :3])
    e_r = float(min(np.linalg.norm(qa - qb), np.linalg.norm(qa + qb)))
    finite = np.all(np.isfinite(path))
    violation = not finite or bool(np.any(path < robot.lower - LIMIT_SLACK) or np.any(path > robot.upper + LIMIT_SLACK))
    step = float(np.max(np.abs(np.diff(path, axis=0)))) if len(path) > 1 else 0.0
    if not finite:
        step = math.inf
    jump = step > MAX_JOINT_STEP
    success = finite and e_p <= POSITION_TOLERANCE and e_r <= ROTATION_TOLERANCE and not violation and not jump
    collides = None
    if success and audit is not None:
        collides = audit.first_collision(path) is not None
        success = not collides
    deviation = math.nan
    if success:
        positions = np.array([robot.fk(q)[:3, 3] for q in path])
        deviation = float(np.max(path_deviation(positions, robot.fk(case.q_start), case.goal))) * 1e3
    return CaseResult(
        case=case.index,
        status=status,
        time_s=time_s,
        iterations=iterations,
        position_error=e_p,
        rotation_error=e_r,
        limit_violation=violation,
        max_joint_step=step,
        jump=jump,
        success=success,
        deviation_mm=deviation,
        collides=collides,
    )


def _median(values: Sequence[float]) -> float:
    return float(np.median(values)) if len(values) else math.nan


def summarize(arm: str, method: str, per_case: list[CaseResult], fk_jacobian_us: float) -> MethodResult:
    """Aggregate per-case results into one :class:`MethodResult`."""
    times = np.array([r.time_s for r in per_case])
    ok = [r for r in per_case if r.success]
    failed = [r for r in per_case if not r.success]
    per_iter = [r.time_s / r.iterations * 1e6 for r in per_case if r.iterations > 0]
    us_iter = _median(per_iter)
    us_step = _median([r.time_s / r.steps * 1e6 for r in per_case if r.steps > 0])
    t_ok = _median([r.time_s for r in ok]) * 1e3
    t_fail = _median([r.time_s for r in failed]) * 1e3
    deviations = [r.deviation_mm for r in ok]
    return MethodResult(
        arm=arm,
        method=method,
        cases=len(per_case),
        success_rate=len(ok) / len(per_case) if per_case else math.nan,
        median_time_ms=float(np.median(times)) * 1e3,
        median_cpu_time_ms=_median([r.cpu_time_s for r in per_case]) * 1e3,
        p95_time_ms=float(np.percentile(times, 95)) * 1e3,
        median_iterations=_median([r.iterations for r in per_case]),
        us_per_iteration=us_iter,
        fk_jacobian_us=fk_jacobian_us,
        iteration_cost_ratio=us_iter / fk_jacobian_us,
        us_per_step=us_step,
        step_cost_ratio=us_step / fk_jacobian_us,
        median_position_error_mm=_median([r.position_error for r in per_case]) * 1e3,
        median_rotation_error=_median([r.rotation_error for r in per_case]),
        limit_violations=sum(r.limit_violation for r in per_case),
        jumps=sum(r.jump for r in per_case),
        collisions=sum(bool(r.collides) for r in per_case),
        largest_joint_step=max(r.max_joint_step for r in per_case),
        deviation_median_mm=_median(deviations),
        deviation_max_mm=max(deviations) if deviations else math.nan,
        deviation_quartiles_mm=tuple(float(v) for v in np.percentile(deviations, [25, 50, 75]))
        if deviations
        else (math.nan,) * 3,
        within_5mm=float(np.mean(np.array(deviations) <= 5.0)) if deviations else math.nan,
        median_success_time_ms=t_ok,
        median_failure_time_ms=t_fail,
        failure_success_time_ratio=t_fail / t_ok if ok and failed else math.nan,
        statuses=dict(Counter(r.status for r in per_case).most_common()),
        failure_statuses=dict(Counter(r.status + (" (collides)" if r.collides else "") for r in failed).most_common()),
        per_case=per_case,
    )


# ------------------------------------------------------------------------------------ running


def _run_planner(robot: Robot, case: Case, method: str) -> tuple[np.ndarray, str, float, int, float, int]:
    """Plan one case: (path, status, wall time s, iterations, the loop's own time s, steps computed)."""
    tolerances = {"position_tolerance": POSITION_TOLERANCE, "rotation_tolerance": ROTATION_TOLERANCE}
    options = dict(PLANNER_OPTIONS[method], **tolerances)
    started = time.perf_counter()
    try:
        result = plan(robot, case.q_start, case.goal, **options)
    except PlannerError as err:
        elapsed = time.perf_counter() - started
        return case.q_start[None, :], f"error:{type(err).__name__}", elapsed, 0, math.nan, 0
    elapsed = time.perf_counter() - started
    path = np.asarray(result.path)
    return path, result.status, elapsed, result.iterations, result.elapsed, computed_steps(result)


def computed_steps(result: Any) -> int:
    """Every step a :class:`planner.Plan`'s loops computed: tracking, reconfiguration and IK (kept or not)."""
    extra = result.extra
    steps = sum(extra.get(k, 0) for k in ("tracking_iterations", "reconfiguration_iterations", "ik_iterations"))
    return steps or result.iterations


def run_arm(
    arm: str, methods: Sequence[str], n: int, seed: int, progress: Any = None
) -> tuple[list[MethodResult], float, dict[str, Any]]:
    """Run ``methods`` on ``n`` cases of ``arm``.

    Args:
        arm: an example-robot-data name (``"baxter"`` = its left arm, ``"panda"``, ``"ur5"``...).
        methods: names from :data:`METHODS`.
        n: number of cases.
        seed: the random seed.
        progress: optional callable ``progress(arm, done, total)``.

    Returns:
        ``(results, fk_jacobian_us, pink_settings)``: one :class:`MethodResult` per method
        (in ``methods`` order), the FK + Jacobian time (µs) and the pink settings used (or {}).
    """
    robot = Robot.from_example(arm)
    cases = make_cases(robot, arm, n, seed, accept=self_collision_free(robot))
    audit = CollisionAudit(robot) if robot.collision_model.has_geometry else None
    driver = None
    pink_settings: dict[str, Any] = {}
    if "pink" in methods:
        from pink_driver import PinkDriver, settings_for

        settings = settings_for(arm, position_tolerance=POSITION_TOLERANCE, rotation_tolerance=ROTATION_TOLERANCE)
        driver = PinkDriver(robot, settings)
        pink_settings = asdict(settings)
    fkj = FkJacobianTimer(robot, seed, n)
    per_case: dict[str, list[CaseResult]] = {m: [] for m in methods}
    for case in cases:
        for method in methods:
            cpu_started = time.thread_time()
            if method == "pink" and driver is not None:
                res = driver.run(case.q_start, case.goal)
                path, status, elapsed, iterations = res.path, res.status, res.elapsed, res.iterations
                loop_time, steps = math.nan, res.iterations
            else:
                path, status, elapsed, iterations, loop_time, steps = _run_planner(robot, case, method)
            cpu = time.thread_time() - cpu_started
            scored = score(robot, case, path, status, elapsed, iterations, audit)
            per_case[method].append(replace(scored, loop_time_s=loop_time, cpu_time_s=cpu, steps=steps))
        fkj.case_done(case.index)
        if progress is not None:
            progress(arm, case.index + 1, n)
    fkj_us = fkj.finish()
    return [summarize(arm, m, per_case[m], fkj_us) for m in methods], fkj_us, pink_settings


def run_benchmark(
    arms: Sequence[str] = DEFAULT_ARMS,
    methods: Sequence[str] = METHODS,
    n: int = 500,
    seed: int = 0,
    progress: Any = None,
) -> BenchmarkResult:
    """Run the whole benchmark; see the module docstring for the protocol."""
    started = time.perf_counter()
    results: list[MethodResult] = []
    fkj: dict[str, float] = {}
    pink_settings: dict[str, Any] = {}
    for arm in arms:
        arm_results, fkj[arm], pink_settings[arm] = run_arm(arm, methods, n, seed, progress)
        results.extend(arm_results)
    settings = {
        "arms": list(arms),
        "methods": list(methods),
        "cases_per_arm": n,
        "seed": seed,
        "position_tolerance_m": POSITION_TOLERANCE,
        "rotation_tolerance_eq9": ROTATION_TOLERANCE,
        "max_joint_step_rad": MAX_JOINT_STEP,
        "limit_slack": LIMIT_SLACK,
        "limit_margin": LIMIT_MARGIN,
        "cases_collision_free": f"self-collision, margin {MARGIN} m (planner's checker; SRDF pairs removed)",
        "collision_check": "the script's own coal model (collision_audit.py), joints sampled every 0.005 rad",
        "planner_options": {
            method: dict(options, position_tolerance=POSITION_TOLERANCE, rotation_tolerance=ROTATION_TOLERANCE)
            for method, options in PLANNER_OPTIONS.items()
        },
        "pink": pink_settings if "pink" in methods else None,
        "versions": _versions(),
        "machine": {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count()},
    }
    return BenchmarkResult(results, fkj, settings, time.perf_counter() - started)


def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {}
    for name in ("sclerp-planner", "pin", "numpy", "pin-pink", "daqp", "qpsolvers"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


# ------------------------------------------------------------------------------------ output


def format_table(bench: BenchmarkResult) -> str:
    """The results as a fixed-width text table, plus the pink/default time ratios."""
    header = (
        f"{'arm':<7} {'method':<11} {'succ%':>6} {'med ms':>8} {'cpu ms':>7} {'p95 ms':>8} {'med it':>7} {'us/it':>7} "
        f"{'FK+J us':>7} {'ratio':>6} {'us/step':>7} {'ratio':>6} {'e_p mm':>8} {'e_r':>8} {'viol':>5} {'jumps':>5} "
        f"{'coll':>5} "
        f"{'max step':>8} "
        f"{'dev med':>7} {'dev max':>7} {'fail/ok t':>9}"
    )
    lines = [header, "-" * len(header)]
    for r in bench.results:
        lines.append(
            f"{r.arm:<7} {r.method:<11} {100 * r.success_rate:>6.1f} {r.median_time_ms:>8.2f} "
            f"{r.median_cpu_time_ms:>7.2f} {r.p95_time_ms:>8.2f} "
            f"{r.median_iterations:>7.0f} {r.us_per_iteration:>7.1f} {r.fk_jacobian_us:>7.2f} "
            f"{r.iteration_cost_ratio:>6.1f} {r.us_per_step:>7.1f} {r.step_cost_ratio:>6.1f} "
            f"{r.median_position_error_mm:>8.3g} {r.median_rotation_error:>8.2g} "
            f"{r.limit_violations:>5d} {r.jumps:>5d} {r.collisions:>5d} {r.largest_joint_step:>8.3g} "
            f"{r.deviation_median_mm:>7.2f} {r.deviation_max_mm:>7.1f} {r.failure_success_time_ratio:>9.2f}"
        )
    lines.append("")
    lines.append("statuses of failed plans:")
    for r in bench.results:
        failed = ", ".join(f"{k} {v}" for k, v in r.failure_statuses.items()) or "none"
        lines.append(f"  {r.arm:<7} {r.method:<11} {failed}")
    lines.append("")
    lines.append("screw-path deviation of successful plans, mm: 25th / 50th / 75th percentile, share within 5 mm:")
    for r in bench.results:
        q1, q2, q3 = r.deviation_quartiles_mm
        lines.append(f"  {r.arm:<7} {r.method:<11} {q1:8.2f} {q2:8.2f} {q3:8.2f}   {100 * r.within_5mm:5.1f} %")
    by = {(r.arm, r.method): r for r in bench.results}
    ratios = []
    for arm in bench.settings["arms"]:
        p = by.get((arm, "pink"))
        for method in ("default", "default@0.1"):
            d = by.get((arm, method))
            if d is not None and p is not None:
                ratios.append(
                    f"  {arm:<7} {method:<11} wall {p.median_time_ms / d.median_time_ms:5.2f}  "
                    f"cpu {p.median_cpu_time_ms / d.median_cpu_time_ms:5.2f}"
                    f"  (success: {method} {100 * d.success_rate:.1f} %, pink {100 * p.success_rate:.1f} %)"
                )
    if ratios:
        lines.append("")
        lines.append("pink median time / planner median time (wall clock and CPU time of the thread):")
        lines.extend(ratios)
    lines.append("")
    lines.append(
        f"{bench.settings['cases_per_arm']} cases per arm, seed {bench.settings['seed']}; "
        f"total run time {bench.total_time_s:.1f} s"
    )
    return "\n".join(lines)


def to_json_value(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: to_json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json_value(v) for v in value]
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return to_json_value(value.item())
    return value


def to_json(bench: BenchmarkResult, per_case: bool = True) -> dict[str, Any]:
    """A JSON-ready dict of the results (nan → null); ``per_case`` keeps every case's record."""
    results = []
    for r in bench.results:
        d = asdict(r)
        if not per_case:
            d.pop("per_case")
        results.append(d)
    return to_json_value(
        {
            "settings": bench.settings,
            "fk_jacobian_us": bench.fk_jacobian_us,
            "total_time_s": bench.total_time_s,
            "results": results,
        }
    )


def write_json(path: str | os.PathLike, doc: dict[str, Any]) -> Path:
    """Write ``doc`` to ``path`` atomically (``planner.io.atomic_write``), creating missing folders."""
    text = json.dumps(doc, indent=1) + "\n"
    atomic_write(path, lambda f: f.write(text.encode("utf-8")), what="benchmark JSON", make_parents=True)
    return Path(path)


# ------------------------------------------------------------------------------------ main


def _parse_list(text: str, valid: Sequence[str] | None, what: str) -> list[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise argparse.ArgumentTypeError(f"no {what} given")
    if valid is not None:
        bad = [t for t in items if t not in valid]
        if bad:
            raise argparse.ArgumentTypeError(f"unknown {what} {bad}; choose from {', '.join(valid)}")
    return items


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(
        description="Benchmark the planner (default and report modes) against pink on seeded random "
        "reachable goals; prints a table and writes JSON."
    )
    parser.add_argument(
        "--arms",
        type=lambda s: _parse_list(s, None, "arms"),
        default=list(DEFAULT_ARMS),
        help="comma-separated example-robot-data names (default: baxter,panda,ur5; baxter = left arm)",
    )
    parser.add_argument(
        "--methods",
        type=lambda s: _parse_list(s, METHODS, "methods"),
        default=list(METHODS),
        help="comma-separated methods from report,default,default@0.1,pink (default: all)",
    )
    parser.add_argument("--cases", type=int, default=500, help="cases per arm (default: 500)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument("--json", default="/tmp/bench.json", help="output JSON path (default: /tmp/bench.json)")
    parser.add_argument("--no-per-case", action="store_true", help="leave the per-case records out of the JSON")
    parser.add_argument("--quick", action="store_true", help="smoke run: 30 cases per arm")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = parser.parse_args(argv)
    n = 30 if args.quick else args.cases
    if n < 1:
        parser.error(f"--cases must be at least 1, got {n}")
    if "pink" in args.methods:
        try:
            import pink  # noqa: F401
        except ImportError:
            parser.error("method pink needs pink and a QP solver: pip install pin-pink daqp")

    def progress(arm: str, done: int, total: int) -> None:
        if not args.quiet and (done == total or done % max(1, total // 10) == 0):
            print(f"[{time.strftime('%H:%M:%S')}] {arm}: {done}/{total} cases", file=sys.stderr, flush=True)

    try:
        bench = run_benchmark(args.arms, args.methods, n, args.seed, progress)
    except PlannerError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(format_table(bench))
    out = write_json(args.json, to_json(bench, per_case=not args.no_per_case))
    print(f"JSON written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
