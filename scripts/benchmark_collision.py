#!/usr/bin/env python3
"""Benchmark (issue 9): the collision-aware planner against the planner without it and pink with barriers.

Scenes (``scripts/scenes/``, :class:`planner.Scene` JSON files in the robot's base frame, read
with ``Scene.load``):

* ``baxter_tabletop.json`` (Baxter's left arm): a table 0.8 x 1.6 m whose top is 0.25 m below
  the base frame's origin (the shoulder is at z = 0.4 m) and in front of the robot, a block on
  it, and two balls (8 cm radius) above it. They were placed where the screw paths of the
  protocol's random goals go: on 200 collision-free cases, about a third of the paths of the
  planner *without* collision checking hit one of them and 45 % came within 5 cm, while 10 % of
  the random configurations are rejected for touching them.
* ``panda_tabletop.json``: the table the panda stands on (its top at the base, z = 0; the
  base link itself is fixed and not checked), a block in front and a ball above it.

An arm without a scene file is benchmarked for self-collision alone.

Cases: issue 5's protocol (``benchmark.make_cases``: q_start and q_goal uniform inside the
limits shrunk by 5 %, goal = FK(q_goal), the seed mixed with the arm name), with q_start and
q_goal rejection-sampled to be collision-free, self and scene, with the planner's margin
(``robot.collisions(q, scene, margin=0.01)`` empty). The script prints how many draws that took.

Methods, in one run on the same cases, taking turns case by case:

* ``no-check`` — ``plan(robot, q_start, goal, self_collision=False)``, no scene: the planner
  without collision checking;
* ``planner`` — ``plan(robot, q_start, goal, scene=scene, collision_margin=0.01)``, self-collision
  on (the default): the collision-aware planner;
* ``pink-barrier`` — pink's differential IK with ``pink.barriers.SelfCollisionBarrier`` over a
  geometry model built here from the URDF + SRDF with Pinocchio (reduced like the planner's
  robot), the scene's obstacles added as geometries fixed to the universe and paired with the
  arm's moving bodies, and the settings of pink's barrier example
  ``examples/barriers/kukas_self_collision.py`` (see ``scripts/pink_driver.py``:
  ``barrier_settings_for``), except two: ``d_min`` = 0.01 m, the margin the cases keep, instead
  of the example's 0.05 m (``--pink-d-min``), and the barrier constrains the 20 closest pairs
  at each step (pink's ``n_collision_pairs``; ``--pink-barrier-pairs``) instead of all of them:
  pink builds the barrier's Jacobian in a Python loop over its pairs, which over all of
  Baxter's 439 pairs took about 10x longer per step.

Both planner methods use the benchmark's tolerances (1 mm, 1e-3) and their other defaults.

Success = issue 5's criteria (``benchmark.score``: the final pose within 1 mm and eq. (9) ≤ 1e-3
of the goal, inside the joint limits, no joint step > 0.1 rad; called *converged* below) **and
no collision**, verified by the script itself (``scripts/collision_audit.py``): its own coal
geometry model from the URDF + SRDF + scene (the URDF's meshes as they are; the planner checks
their convex hulls), every path interpolated so no joint moves more than 0.005 rad between
samples, ``pin.computeCollisions`` with security margin 0 (a *collision*) and, separately,
0.01 m (a *margin violation*), and coal distances for the path's clearance (exact below 5 cm).

Reported per arm and method: converged and successful shares; among the converged plans, how
many collide (must be 0 for the planner) and how many violate the margin; colliding paths among
all returned paths that could be checked (no jump); the median and minimum clearance of the
converged plans (mm; negative: penetration); the median screw-path deviation of successful plans
(mm, as issue 5); the median wall and CPU time per plan; and the collision work per computed
step (``plan.extra["collision"]["seconds"]`` over the plan's computed steps, µs, median over
plans; its ratio to one ``robot.fk_jacobian`` timed in the same run, and distance queries per
step). Against issue 9's targets: the planner's success against pink-with-barriers'; the share
of the *clean* cases (the planner without collision checking converges and its path touches
nothing) that the collision-aware planner solves (target ≥ 90 %); and the median plan time with
collision checking over the same planner without it, on the same cases (target ≤ 3×).

The planner's compiled kernels (``pip install ".[fast]"``) are loaded before the first case
(``planner.accel.warmup``), so every plan of both planner methods runs the same implementation,
that of a long-lived process after its first second of planning (``PLANNER_KERNELS=auto``;
``PLANNER_KERNELS=numpy`` benchmarks the numpy path); the script prints which one planned.
Times are wall time (``time.perf_counter``) and CPU time of the thread (``time.thread_time``)
around each planning call; the machine is shared, so absolute times are noisy and the same-run
ratios are the comparable figures. Run ``python scripts/benchmark_collision.py --help``.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import platform
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from benchmark import (
    MAX_JOINT_STEP,
    POSITION_TOLERANCE,
    ROTATION_TOLERANCE,
    Case,
    CaseResult,
    FkJacobianTimer,
    computed_steps,
    make_cases,
    score,
    to_json_value,
    write_json,
)
from collision_audit import MARGIN, CollisionAudit, PathAudit

from planner import accel
from planner.errors import MissingExtraError, PlannerError
from planner.plan import plan
from planner.robot import Robot
from planner.scene import Scene

METHODS = ("no-check", "planner", "pink-barrier")
DEFAULT_ARMS = ("baxter", "panda")
SCENE_DIR = Path(__file__).resolve().parent / "scenes"
#: The scene file of each arm (an arm without one is benchmarked for self-collision alone).
SCENE_FILES = {"baxter": "baxter_tabletop.json", "panda": "panda_tabletop.json"}
QUICK_CASES = 5
#: The closest pairs pink's barrier constrains at each step (its ``n_collision_pairs``; 0 = all).
PINK_BARRIER_PAIRS = 20


# ------------------------------------------------------------------------------------ values


@dataclass(frozen=True)
class Outcome:
    """How one method did on one case.

    Attributes:
        method: the method's name.
        score: issue 5's criteria (``score.success`` is *converged* here), times, errors.
        audit: the script's dense collision check of the path; None when the path could not be
            checked (a jump beyond 0.1 rad or a non-finite configuration).
        collision_seconds: the planner's own collision work (``extra["collision"]["seconds"]``), s;
            nan for pink or a plan that raised.
        collision_queries: the planner's distance computations (``extra["collision"]["queries"]``).
        success: converged and no collision.
        closest_pair: the planner's ``Plan.closest_pair`` (for a ``collision`` stop: the pair that
            blocked it); ``()`` for pink or when collisions were not checked.
    """

    method: str
    score: CaseResult
    audit: PathAudit | None
    collision_seconds: float
    collision_queries: int
    success: bool
    closest_pair: tuple[str, ...] = ()

    @property
    def converged(self) -> bool:
        """Issue 5's criteria hold (pose, limits, joint steps)."""
        return self.score.success

    @property
    def collides(self) -> bool:
        """The dense check found a collision."""
        return self.audit is not None and self.audit.collides


@dataclass(frozen=True)
class MethodSummary:
    """One method on one arm; distances in mm, times in ms, collision work in µs per computed step."""

    arm: str
    method: str
    cases: int
    converged_rate: float
    success_rate: float
    converged_collisions: int
    converged_margin_violations: int
    checked_paths: int
    colliding_paths: int
    clearance_median_mm: float
    clearance_min_mm: float
    deviation_median_mm: float
    median_time_ms: float
    median_cpu_time_ms: float
    collision_us_per_step: float
    collision_step_ratio: float
    collision_queries_per_step: float
    failure_statuses: dict[str, int]


@dataclass(frozen=True)
class Targets:
    """Issue 9's targets on one arm (planner = the collision-aware planner)."""

    planner_success: float
    pink_success: float
    planner_converged_collisions: int
    clean_cases: int
    clean_solved: int
    clean_margin_cases: int
    clean_margin_solved: int
    time_ratio: float
    time_ratio_clean: float
    cpu_time_ratio: float


@dataclass(frozen=True)
class ArmRun:
    """Everything measured on one arm."""

    arm: str
    scene_file: str | None
    scene: list[str]
    audit: str
    draws: int
    accepted: int
    fk_jacobian_us: float
    summaries: list[MethodSummary]
    targets: Targets | None
    diagnosis: list[str]
    outcomes: dict[str, list[Outcome]] = field(repr=False)


# ------------------------------------------------------------------------------------ set-up


def load_scene(arm: str) -> tuple[Scene | None, Path | None]:
    """The arm's scene (``SCENE_FILES``), read with ``Scene.load``; (None, None) when it has none."""
    name = SCENE_FILES.get(arm)
    if name is None:
        return None, None
    path = SCENE_DIR / name
    return Scene.load(path), path


def describe_scene(scene: Scene | None) -> list[str]:
    """One line per obstacle: shape, name, size (m) and centre (base frame, m)."""
    if scene is None:
        return ["no scene: self-collision only"]
    lines = []
    for o in scene:
        centre = ", ".join(f"{v:.2f}" for v in np.asarray(o.pose)[:3, 3])
        if o.kind == "box":
            size = " x ".join(f"{v:.2f}" for v in o.size) + " m"
        elif o.kind == "sphere":
            size = f"radius {o.radius:.2f} m"
        elif o.kind == "cylinder":
            size = f"radius {o.radius:.2f} m, length {o.length:.2f} m"
        else:
            size = f"mesh {Path(o.path).name}"
        lines.append(f"{o.kind:<8} {o.name:<10} {size:<24} centre ({centre})")
    return lines


class CountingFilter:
    """``accept(q)`` that counts its calls: no pair (self and scene) closer than ``margin`` at q."""

    def __init__(self, robot: Robot, scene: Scene | None, margin: float = MARGIN) -> None:
        """Use the planner's checker, as the planner checks q0."""
        self.robot, self.scene, self.margin = robot, scene, margin
        self.draws = 0
        self.accepted = 0

    def __call__(self, q: np.ndarray) -> bool:
        """True when q is collision-free with the margin."""
        self.draws += 1
        ok = not self.robot.collisions(q, self.scene, margin=self.margin)
        self.accepted += ok
        return ok


# ------------------------------------------------------------------------------------ running


@dataclass(frozen=True)
class MethodRun:
    """What one method returned on one case, and what it cost.

    Attributes:
        path: the joint path (m+1, n).
        status: the method's own status (``error:<type>`` when the planner raised).
        wall_s: wall time of the call, s.
        cpu_s: CPU time of the thread over the call, s.
        iterations: the method's iterations (kept steps).
        steps: every step it computed (the planner: tracking, reconfiguration and IK; pink: its iterations).
        collision: the planner's ``extra["collision"]`` (seconds, queries, ...), or {}.
        closest_pair: the planner's ``Plan.closest_pair``, or ().
    """

    path: np.ndarray
    status: str
    wall_s: float
    cpu_s: float
    iterations: int
    steps: int
    collision: dict[str, Any]
    closest_pair: tuple[str, ...] = ()


#: Plans per implementation of the planner's hot loops (``plan.extra["kernels"]``: numpy or numba), per arm.
KERNELS_USED: Counter = Counter()


def run_planner(robot: Robot, case: Case, scene: Scene | None, checked: bool) -> MethodRun:
    """Plan one case with the planner; ``checked``: collision-aware (self and ``scene``), else no collision check."""
    options: dict[str, Any] = {"position_tolerance": POSITION_TOLERANCE, "rotation_tolerance": ROTATION_TOLERANCE}
    if checked:
        options.update(scene=scene, collision_margin=MARGIN)
    else:
        options.update(self_collision=False)
    cpu, started = time.thread_time(), time.perf_counter()
    try:
        result = plan(robot, case.q_start, case.goal, **options)
    except PlannerError as err:
        wall, cpu = time.perf_counter() - started, time.thread_time() - cpu
        return MethodRun(case.q_start[None, :], f"error:{type(err).__name__}", wall, cpu, 0, 0, {})
    wall, cpu = time.perf_counter() - started, time.thread_time() - cpu
    KERNELS_USED[result.extra.get("kernels", "?")] += 1
    collision = dict(result.extra.get("collision", {}))
    steps = computed_steps(result)
    return MethodRun(result.path, result.status, wall, cpu, result.iterations, steps, collision, result.closest_pair)


def run_pink(driver: Any, case: Case) -> MethodRun:
    """Drive pink (with its barrier) to the case's goal."""
    cpu = time.thread_time()
    res = driver.run(case.q_start, case.goal)
    cpu = time.thread_time() - cpu
    return MethodRun(res.path, res.status, res.elapsed, cpu, res.iterations, res.iterations, {})


def judge(robot: Robot, case: Case, method: str, audit: CollisionAudit, run: MethodRun) -> Outcome:
    """Check one method's path on one case: issue 5's criteria, then the dense collision check."""
    scored = score(robot, case, run.path, run.status, run.wall_s, run.iterations)
    scored = CaseResult(**{**asdict(scored), "cpu_time_s": run.cpu_s, "steps": run.steps})
    checkable = math.isfinite(scored.max_joint_step) and scored.max_joint_step <= MAX_JOINT_STEP
    audited = audit.audit(run.path) if checkable else None
    return Outcome(
        method=method,
        score=scored,
        audit=audited,
        collision_seconds=float(run.collision.get("seconds", math.nan)),
        collision_queries=int(run.collision.get("queries", 0)),
        success=scored.success and audited is not None and not audited.collides,
        closest_pair=tuple(run.closest_pair),
    )


def run_arm(
    arm: str,
    methods: Sequence[str],
    n: int,
    seed: int,
    pink_d_min: float = MARGIN,
    pink_pairs: int = PINK_BARRIER_PAIRS,
    progress: Callable[[str, int, int], None] | None = None,
) -> ArmRun:
    """Run ``methods`` on ``n`` collision-free cases of ``arm`` in its scene; see the module docstring."""
    KERNELS_USED.clear()
    robot = Robot.from_example(arm)
    scene, scene_path = load_scene(arm)
    accept = CountingFilter(robot, scene)
    cases = make_cases(robot, arm, n, seed, accept=accept)
    audit = CollisionAudit(robot, scene, margin=MARGIN)
    driver = None
    if "pink-barrier" in methods:
        from pink_driver import PinkDriver, barrier_settings_for

        settings = barrier_settings_for(
            d_min=pink_d_min,
            pairs=pink_pairs,
            position_tolerance=POSITION_TOLERANCE,
            rotation_tolerance=ROTATION_TOLERANCE,
        )
        driver = PinkDriver(robot, settings, collision_model=audit.geometry_copy())

    fkj = FkJacobianTimer(robot, seed, n)
    outcomes: dict[str, list[Outcome]] = {m: [] for m in methods}
    for case in cases:
        for method in methods:
            if method == "pink-barrier":
                run = run_pink(driver, case)
            else:
                run = run_planner(robot, case, scene, checked=method == "planner")
            outcomes[method].append(judge(robot, case, method, audit, run))
        fkj.case_done(case.index)
        if progress is not None:
            progress(arm, case.index + 1, n)
    fkj_us = fkj.finish()
    summaries = [summarize(arm, m, outcomes[m], fkj_us) for m in methods]
    return ArmRun(
        arm=arm,
        scene_file=str(scene_path.relative_to(SCENE_DIR.parent)) if scene_path is not None else None,
        scene=describe_scene(scene),
        audit=audit.summary(),
        draws=accept.draws,
        accepted=accept.accepted,
        fk_jacobian_us=fkj_us,
        summaries=summaries,
        targets=targets(outcomes) if {"no-check", "planner"} <= set(methods) else None,
        diagnosis=[
            *diagnose(outcomes, scene.names if scene is not None else (), robot.n),
            f"planner plans by implementation (planner.accel, PLANNER_KERNELS={accel.choice()}): "
            + ", ".join(f"{k} {v}" for k, v in sorted(KERNELS_USED.items())),
        ],
        outcomes=outcomes,
    )


# ------------------------------------------------------------------------------------ statistics


def _median(values: Sequence[float]) -> float:
    return float(np.median(values)) if len(values) else math.nan


def _rate(flags: Sequence[bool]) -> float:
    return float(np.mean(flags)) if len(flags) else math.nan


def summarize(arm: str, method: str, outcomes: list[Outcome], fk_jacobian_us: float) -> MethodSummary:
    """Aggregate one method's outcomes on one arm."""
    converged = [o for o in outcomes if o.converged]
    checked = [o for o in outcomes if o.audit is not None]
    clearances = [o.audit.min_distance * 1e3 for o in converged if o.audit is not None]
    work = [o for o in outcomes if math.isfinite(o.collision_seconds) and o.score.steps > 0]
    us_per_step = _median([o.collision_seconds / o.score.steps * 1e6 for o in work])
    return MethodSummary(
        arm=arm,
        method=method,
        cases=len(outcomes),
        converged_rate=_rate([o.converged for o in outcomes]),
        success_rate=_rate([o.success for o in outcomes]),
        converged_collisions=sum(o.collides for o in converged),
        converged_margin_violations=sum(o.audit is not None and o.audit.margin_violation for o in converged),
        checked_paths=len(checked),
        colliding_paths=sum(o.collides for o in checked),
        clearance_median_mm=_median(clearances),
        clearance_min_mm=min(clearances) if clearances else math.nan,
        deviation_median_mm=_median([o.score.deviation_mm for o in outcomes if o.success]),
        median_time_ms=_median([o.score.time_s for o in outcomes]) * 1e3,
        median_cpu_time_ms=_median([o.score.cpu_time_s for o in outcomes]) * 1e3,
        collision_us_per_step=us_per_step,
        collision_step_ratio=us_per_step / fk_jacobian_us,
        collision_queries_per_step=_median([o.collision_queries / o.score.steps for o in work]),
        failure_statuses=dict(
            Counter(o.score.status + (" (collides)" if o.collides else "") for o in outcomes if not o.success)
        ),
    )


def targets(outcomes: dict[str, list[Outcome]]) -> Targets:
    """Issue 9's targets from the per-case outcomes (the same cases for every method)."""
    off, on = outcomes["no-check"], outcomes["planner"]
    pink = outcomes.get("pink-barrier", [])
    clean = [i for i, o in enumerate(off) if o.converged and not o.collides]
    clean_margin = [i for i in clean if off[i].audit is not None and not off[i].audit.margin_violation]

    def ratio(field_name: str, cases: Sequence[int]) -> float:
        a = _median([getattr(on[i].score, field_name) for i in cases])
        b = _median([getattr(off[i].score, field_name) for i in cases])
        return a / b if b > 0 else math.nan

    every = range(len(on))
    return Targets(
        planner_success=_rate([o.success for o in on]),
        pink_success=_rate([o.success for o in pink]),
        planner_converged_collisions=sum(o.collides for o in on if o.converged),
        clean_cases=len(clean),
        clean_solved=sum(on[i].success for i in clean),
        clean_margin_cases=len(clean_margin),
        clean_margin_solved=sum(on[i].success for i in clean_margin),
        time_ratio=ratio("time_s", every),
        time_ratio_clean=ratio("time_s", clean),
        cpu_time_ratio=ratio("cpu_time_s", every),
    )


def _by_body(pairs: Sequence[tuple[str, ...]], obstacles: Sequence[str]) -> str:
    """``self 20, scene 28 (table 10, block 8)`` for body pairs (an obstacle is always the second body)."""
    scene = Counter(p[1] for p in pairs if len(p) == 2 and p[1] in obstacles)
    own = len(pairs) - sum(scene.values())
    detail = f" ({', '.join(f'{k} {v}' for k, v in scene.most_common())})" if scene else ""
    return f"self {own}, scene {sum(scene.values())}{detail}"


def diagnose(outcomes: dict[str, list[Outcome]], obstacles: Sequence[str], n: int) -> list[str]:
    """Where the no-check paths collide, and what stopped the collision-aware planner (one line each)."""
    lines = []
    off, on = outcomes.get("no-check"), outcomes.get("planner")
    if off is not None:
        hits = [o.audit for o in off if o.audit is not None and o.audit.collides]
        hand = sum(max(a.collision_joints) == n for a in hits)
        first = _by_body([a.collision_pair for a in hits], obstacles)
        lines.append(
            f"no-check paths that collide: {len(hits)}; first pair: {first}"
            f"; {hand} of them with a body carried by the last joint (hand, gripper: the screw path itself may be "
            "blocked)"
        )
    if on is not None:
        stops = [i for i, o in enumerate(on) if o.score.status == "collision"]
        pairs = [on[i].closest_pair for i in stops]
        both = sum(off is not None and off[i].collides for i in stops)
        lines.append(
            f"the planner's 'collision' stops: {len(stops)}, {both} of them where the no-check path collides; "
            f"closest pair: {_by_body(pairs, obstacles)}"
        )
    return lines


# ------------------------------------------------------------------------------------ output


def machine_line() -> str:
    """Python, platform, CPUs, load and the versions of what was measured."""
    from importlib import metadata

    versions = []
    for name in ("sclerp-planner", "pin", "coal", "numpy", "pin-pink", "daqp"):
        try:
            versions.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            versions.append(f"{name} (not installed)")
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    return (
        f"Python {platform.python_version()} on {platform.platform()}, {os.cpu_count()} CPUs, "
        f"load average {load}; {', '.join(versions)}"
    )


def _verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def format_arm(run: ArmRun) -> str:
    """The tables of one arm: scene, methods, failures and the targets."""
    share = run.accepted / run.draws if run.draws else math.nan
    lines = [
        f"== {run.arm}: {run.scene_file or 'no scene file'}",
        *(f"  {line}" for line in run.scene),
        f"  script's collision model: {run.audit}",
        f"  cases: {run.summaries[0].cases if run.summaries else 0}, collision-free start and goal (self and scene, "
        f"margin {MARGIN} m): {run.accepted} of {run.draws} draws accepted ({100 * share:.0f} %)",
        "",
    ]
    header = (
        f"{'method':<12} {'conv%':>6} {'succ%':>6} {'coll':>5} {'margin':>6} {'coll/chk':>9} {'clr med':>8} "
        f"{'clr min':>8} {'dev med':>8} {'med ms':>8} {'cpu ms':>8} {'coll us/st':>10} {'xFK+J':>6} {'q/step':>6}"
    )
    lines += [header, "-" * len(header)]
    for s in run.summaries:
        lines.append(
            f"{s.method:<12} {100 * s.converged_rate:>6.1f} {100 * s.success_rate:>6.1f} {s.converged_collisions:>5d} "
            f"{s.converged_margin_violations:>6d} {f'{s.colliding_paths}/{s.checked_paths}':>9} "
            f"{s.clearance_median_mm:>8.1f} {s.clearance_min_mm:>8.1f} {s.deviation_median_mm:>8.2f} "
            f"{s.median_time_ms:>8.1f} {s.median_cpu_time_ms:>8.1f} {s.collision_us_per_step:>10.1f} "
            f"{s.collision_step_ratio:>6.1f} {s.collision_queries_per_step:>6.2f}"
        )
    lines.append(f"(one fk_jacobian: {run.fk_jacobian_us:.2f} us, median over the run)")
    lines.append("failed plans (status, and whether the path collides):")
    for s in run.summaries:
        failed = ", ".join(f"{k} {v}" for k, v in s.failure_statuses.items()) or "none"
        lines.append(f"  {s.method:<12} {failed}")
    lines += run.diagnosis
    t = run.targets
    if t is not None:
        clean = t.clean_solved / t.clean_cases if t.clean_cases else math.nan
        clean_margin = t.clean_margin_solved / t.clean_margin_cases if t.clean_margin_cases else math.nan
        lines += [
            "against issue 9's targets:",
            f"  collisions in the planner's converged plans: {t.planner_converged_collisions} (target 0: "
            f"{_verdict(t.planner_converged_collisions == 0)})",
            f"  success: planner {100 * t.planner_success:.1f} % vs pink-barrier {100 * t.pink_success:.1f} % "
            f"(target >=: {_verdict(t.planner_success >= t.pink_success)})"
            if math.isfinite(t.pink_success)
            else "  success against pink-barrier: pink-barrier not run",
            f"  clean cases (no-check converges, its path touches nothing): {t.clean_cases}; the planner solves "
            f"{t.clean_solved} = {100 * clean:.1f} % (target >= 90 %: {_verdict(clean >= 0.9)}); "
            f"of the {t.clean_margin_cases} that also keep the margin: {t.clean_margin_solved} = "
            f"{100 * clean_margin:.1f} %",
            f"  median plan time, planner / no-check: {t.time_ratio:.2f}x over all cases (target <= 3x: "
            f"{_verdict(t.time_ratio <= 3.0)}), {t.time_ratio_clean:.2f}x over the clean cases; CPU time "
            f"{t.cpu_time_ratio:.2f}x",
        ]
    return "\n".join(lines)


COLUMNS = """\
Columns: conv% = issue 5's criteria met (pose within 1 mm / 1e-3, limits, steps <= 0.1 rad); succ% = converged
and no collision; coll / margin = converged plans whose path collides / comes closer than the margin (0.01 m);
coll/chk = colliding paths among all returned paths checked (any status, no jump); clr med / min = median and
smallest clearance of the converged plans' paths, mm (negative: penetration); dev med = median screw-path
deviation of successful plans, mm; med ms / cpu ms = median wall / CPU time per plan; coll us/st = the planner's
collision work per computed step, us (median over plans), xFK+J = its ratio to one fk_jacobian, q/step = its
distance queries per step. Collisions are checked by the script: its own coal model, joints every 0.005 rad."""


def to_json(runs: list[ArmRun], settings: dict[str, Any], total: float, per_case: bool = True) -> dict[str, Any]:
    """A JSON-ready dict (nan → null); ``per_case`` keeps every outcome."""
    arms = []
    for run in runs:
        doc = asdict(run)
        if not per_case:
            doc.pop("outcomes")
        arms.append(doc)
    return to_json_value({"settings": settings, "total_time_s": total, "arms": arms})


# ------------------------------------------------------------------------------------ main


def _arms(text: str) -> list[str]:
    arms = [t.strip() for t in text.split(",") if t.strip()]
    if not arms:
        raise argparse.ArgumentTypeError("no arms given")
    return arms


def _methods(text: str) -> list[str]:
    methods = [t.strip() for t in text.split(",") if t.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise argparse.ArgumentTypeError(f"unknown methods {bad or text!r}; choose from {', '.join(METHODS)}")
    return methods


def _quiet_pink_limit_warnings() -> None:
    """Drop the warning pink logs (root logger) for each step outside its limits; our score counts those."""

    def keep(record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("Value %f at index %d is out of limits")

    logging.getLogger().addFilter(keep)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(
        description="Benchmark collision-aware planning (issue 9): the planner with and without collision checking "
        "and pink with SelfCollisionBarrier, on collision-free random cases in a tabletop scene; prints tables and "
        "writes JSON."
    )
    parser.add_argument(
        "--arms",
        type=_arms,
        default=list(DEFAULT_ARMS),
        help="example-robot-data names "
        "(default: baxter,panda; baxter = its left arm); scenes: " + ", ".join(SCENE_FILES),
    )
    parser.add_argument("--methods", type=_methods, default=list(METHODS), help=f"default: {','.join(METHODS)}")
    parser.add_argument("--cases", type=int, default=100, help="cases per arm (default: 100)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument(
        "--pink-d-min",
        type=float,
        default=MARGIN,
        help=f"SelfCollisionBarrier d_min, m (default: {MARGIN}, the cases' margin; pink's example uses 0.05)",
    )
    parser.add_argument(
        "--pink-barrier-pairs",
        type=int,
        default=PINK_BARRIER_PAIRS,
        help=f"closest pairs pink's barrier constrains per step (default: {PINK_BARRIER_PAIRS}; 0 = all, as pink's "
        "example, about 10x slower on Baxter)",
    )
    parser.add_argument("--json", default="/tmp/bench_collision.json", help="output JSON (default: %(default)s)")
    parser.add_argument("--no-per-case", action="store_true", help="leave the per-case records out of the JSON")
    parser.add_argument("--quick", action="store_true", help=f"smoke run: {QUICK_CASES} cases per arm")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = parser.parse_args(argv)
    n = QUICK_CASES if args.quick else args.cases
    if n < 1:
        parser.error(f"--cases must be at least 1, got {n}")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0, got {args.seed}")
    if args.pink_barrier_pairs < 0:
        parser.error(f"--pink-barrier-pairs must be >= 0, got {args.pink_barrier_pairs}")
    if not (math.isfinite(args.pink_d_min) and args.pink_d_min >= 0):
        parser.error(f"--pink-d-min must be a distance >= 0 (m), got {args.pink_d_min}")
    if "pink-barrier" in args.methods:
        try:
            import pink  # noqa: F401
        except ImportError:
            parser.error("method pink-barrier needs pink and a QP solver: pip install pin-pink daqp")
        _quiet_pink_limit_warnings()

    def progress(arm: str, done: int, total: int) -> None:
        if not args.quiet and (done == total or done % max(1, total // 10) == 0):
            print(f"[{time.strftime('%H:%M:%S')}] {arm}: {done}/{total} cases", file=sys.stderr, flush=True)

    if accel.choice() != "numpy":  # (the steady state of a long-lived process: see the module docstring)
        try:
            accel.warmup()
        except MissingExtraError:
            pass
    started = time.perf_counter()
    machine = machine_line()
    runs = []
    try:
        for arm in args.arms:
            runs.append(run_arm(arm, args.methods, n, args.seed, args.pink_d_min, args.pink_barrier_pairs, progress))
            print(format_arm(runs[-1]), end="\n\n", flush=True)
    except PlannerError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    total = time.perf_counter() - started
    print(COLUMNS)
    print(f"\n{n} cases per arm, seed {args.seed}; total run time {total:.1f} s")
    print(f"machine at the start: {machine}")
    print(f"machine at the end:   {machine_line()}")
    settings = {
        "arms": args.arms,
        "methods": args.methods,
        "cases_per_arm": n,
        "seed": args.seed,
        "margin_m": MARGIN,
        "position_tolerance_m": POSITION_TOLERANCE,
        "rotation_tolerance_eq9": ROTATION_TOLERANCE,
        "max_joint_step_rad": MAX_JOINT_STEP,
        "pink_d_min_m": args.pink_d_min,
        "machine": machine,
    }
    if "pink-barrier" in args.methods:
        from pink_driver import barrier_settings_for

        settings["pink"] = asdict(barrier_settings_for(d_min=args.pink_d_min, pairs=args.pink_barrier_pairs))
    out = write_json(args.json, to_json(runs, settings, total, per_case=not args.no_per_case))
    print(f"JSON written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
