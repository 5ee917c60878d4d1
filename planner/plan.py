r"""The planner: move the tip from its pose at q0 to a goal pose along the screw path.

:func:`plan` runs one of two step rules in a bounded loop (the report "Design of a motion planning
algorithm for robot manipulators", MEC 529, 2020, Section 3.3; ``docs/method.md``):

``mode="report"`` — the report's algorithm, step by step:
    1. g(t) = FK(Θ(t)); γ(t) = [p; Q] and A(t), its unit dual quaternion;
    2. A(t+1) = A(t) ⊗ (A(t)* ⊗ A_goal)^τ (ScLERP, eq. 1), γ(t+1) from A(t+1);
    3. Θ(t+1) = Θ(t) + β B(Θ(t)) (γ(t+1) − γ(t)), B = Jᵀ(JJᵀ)⁻¹J₂ (eqs. 4–7);
    4. stop when position (eq. 8) and rotation (eq. 9) errors are within tolerance.
    J₁ is used in its spatial form (the printed one is the body-frame map; ``docs/method.md``).
    Joint limits are ignored, as in the report. Defaults τ = 0.5, β = 0.1, 0.01 m.

``mode="default"`` — the same ScLERP screw path, followed so a robot can run it:
    the path from the start pose to the goal is cut into pose steps of at most
    ``max_position_step`` (m) and ``max_rotation_step`` (rad); each iteration tracks the
    next point with a damped least-squares step (:func:`planner.step.limited_step`) that
    never leaves the joint limits and never moves a joint more than ``max_joint_step``,
    using the null space of 7-joint arms to stay away from the limits. If the path is
    blocked (the tip strays more than ``path_tolerance`` from it, or no progress: a joint
    pinned at a limit, a singularity), the planner finds a goal configuration inside the
    limits (:func:`planner.ik.solve_ik`), tracks the same screw backward from it, and joins
    the on-path parts of the two passes where they are closest, by a reconfiguration that
    holds the tip on the path's position curve and a straight line in joint space — or, where
    that line is not collision-free, a certified joint-space detour (:mod:`planner.detour`);
    ``Plan.path_deviation`` and ``Plan.extra`` say how far and where the tip left the path.
    It stops early, with a status that says why, when no progress is made.
"""

from __future__ import annotations

import collections
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from planner import accel, dualquat
from planner.avoidance import CollisionAvoidance, plan_avoidance
from planner.collision import MotionCheck
from planner.detour import DEFAULT_SAMPLES, find_detour
from planner.errors import InvalidConfigurationError, InvalidOptionError, shorten
from planner.ik import solve_ik, tip_kinematics
from planner.path import (
    ScrewTargets,
    ScrewTwist,
    path_deviation,
)
from planner.position_limits import PositionLimits
from planner.reach import reach_bound
from planner.result import Plan
from planner.step import SingularJacobianError, StepResult, limited_step, report_step

logger = logging.getLogger(__name__)

__all__ = ["plan", "PlanOptions", "Kinematics", "MODES", "goal_errors"]

MODES = ("default", "report")

#: Every how many iterations a tracking pass checks its tip's distance to the path.
OFF_PATH_CHECK = 16
#: σ_min below which :func:`planner.step.limited_step` damps (its default ``singular_threshold``).
DAMPING_THRESHOLD = 0.04
#: λ_max, the damping at σ_min = 0 (limited_step's default ``max_damping``), for the compiled steps.
MAX_DAMPING = 0.04
#: How many times a step the collision guard refuses is halved before the pass stops.
GUARD_HALVINGS = 3
#: At most this many deferred steps (:class:`_Deferred`) wait for their collision check, made in one compiled call.
DEFER_RUN = 16


class Kinematics(Protocol):
    """What :func:`plan` needs from a robot (:class:`planner.Robot` or ``planner.poe.PoeRobot``)."""

    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray

    @property
    def nq(self) -> int:  # noqa: D102
        ...

    def fk(self, q: np.ndarray) -> np.ndarray:  # noqa: D102
        ...

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # noqa: D102
        ...

    def check_configuration(self, q: Any) -> np.ndarray:  # noqa: D102
        ...


#: Valid range (low, high) of each numeric option; the bounds say whether they are included.
#: The step bounds keep a plan finite: below 1e-4 (rad, m) a screw path of a few metres or
#: turns would need more pose steps than any iteration bound lets the planner take.
OPTION_RANGES: dict[str, tuple[float, float, str]] = {
    "position_tolerance": (0.0, math.inf, "(]"),
    "rotation_tolerance": (0.0, math.sqrt(2.0), "(]"),
    "max_time": (0.0, math.inf, "(]"),
    "tau": (0.0, 1.0, "(]"),
    "beta": (0.0, 1.0, "(]"),
    "max_joint_step": (1e-4, math.pi, "[]"),
    "max_position_step": (1e-4, math.inf, "[)"),
    "max_rotation_step": (1e-4, math.pi, "[]"),
    "path_tolerance": (0.0, math.inf, "(]"),
    "min_progress": (0.0, 1.0, "()"),
    "null_space_gain": (0.0, 1.0, "[]"),
    "rejoin_overlap": (0.0, 1.0, "[]"),
    "collision_margin": (0.0, math.inf, "[)"),
    "influence_distance": (0.0, math.inf, "()"),
    "avoidance_gain": (0.0, 1.0, "(]"),
}
#: Valid range of each whole-number option (both ends included).
COUNT_RANGES: dict[str, tuple[int, int]] = {
    "max_iterations": (1, 1_000_000),
    "patience": (1, 1_000_000),
    "ik_restarts": (1, 1000),
    "detour_samples": (1, 100_000),
}


@dataclass(frozen=True)
class PlanOptions:
    """Validated options of :func:`plan` (see there for their meaning).

    Ranges (:data:`OPTION_RANGES`, :data:`COUNT_RANGES`): tolerances > 0 (the rotation
    tolerance at most √2, the largest eq. (9) distance); ``max_joint_step`` and
    ``max_rotation_step`` in [1e-4, π], ``max_position_step`` ≥ 1e-4 m; ``max_iterations``
    and ``patience`` from 1 to 10⁶, ``ik_restarts`` from 1 to 1000; ``tau`` and ``beta`` in
    (0, 1]; ``max_time`` and ``path_tolerance`` > 0 (``inf`` allowed).
    """

    mode: str = "default"
    position_tolerance: float = 1e-3
    rotation_tolerance: float = 1e-3
    max_iterations: int = 5000
    max_time: float = math.inf
    tau: float = 0.5
    beta: float = 0.1
    max_joint_step: float = 0.05
    max_position_step: float = 0.02
    max_rotation_step: float = 0.08
    patience: int = 40
    path_tolerance: float = 3e-3
    leave_path: bool = True
    null_space_gain: float = 0.2
    ik_restarts: int = 8
    rejoin_overlap: float = 0.25
    min_progress: float = 1e-3
    printed_j1: bool = False
    self_collision: bool = True
    collision_margin: float = 0.01
    influence_distance: float = 0.05
    avoidance_gain: float = 0.5
    detour: bool = True
    detour_samples: int = DEFAULT_SAMPLES

    @classmethod
    def make(cls, mode: str = "default", **given: Any) -> PlanOptions:
        """Options for ``mode`` from the given values (None = default), validated."""
        if mode not in MODES:
            raise InvalidOptionError(f"mode {mode!r} is not one of {', '.join(MODES)}")
        fields = set(cls.__dataclass_fields__) - {"mode"}
        unknown = sorted(set(given) - fields)
        if unknown:
            raise InvalidOptionError(
                f"unknown option(s) {', '.join(unknown)}; options are: {', '.join(sorted(fields))}"
            )
        values: dict[str, Any] = {k: v for k, v in given.items() if v is not None}
        if mode == "report":
            values.setdefault("position_tolerance", 0.01)
            values.setdefault("rotation_tolerance", 0.01)
            values.setdefault("max_iterations", 2000)
        options = cls(mode=mode, **values)
        options._validate()
        return options

    def _validate(self) -> None:
        for name, (low, high, ends) in OPTION_RANGES.items():
            value = getattr(self, name)
            number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
                value, (bool, np.bool_)
            )
            above = number and (value >= low if ends[0] == "[" else value > low)
            below = number and (value <= high if ends[1] == "]" else value < high)
            if not (above and below):
                bounds = f"{ends[0]}{low:g}, {high:g}{ends[1]}"
                raise InvalidOptionError(f"{name} = {shorten(value)} is out of range; expected a number in {bounds}")
        for name, (low, high) in COUNT_RANGES.items():
            value = getattr(self, name)
            whole = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
            if not (whole and low <= value <= high):
                raise InvalidOptionError(
                    f"{name} = {shorten(value)} is out of range; expected a whole number from {low} to {high}"
                )
        for name in ("leave_path", "printed_j1", "self_collision", "detour"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidOptionError(f"{name} = {shorten(getattr(self, name))} must be True or False")


def plan(robot: Kinematics, q0: Any, goal: Any, mode: str = "default", scene: Any = None, **options: Any) -> Plan:
    """Plan a joint path that moves the tip from FK(q0) to ``goal`` along the screw path.

    Args:
        robot: the kinematics (:class:`planner.Robot`, or ``planner.poe.PoeRobot``).
        q0: start configuration, shape (n,), rad or m. In the default mode it must be inside
            the joint limits.
        goal: goal pose of the tip in the robot's base frame (``oMgoal``), (4, 4).
        mode: ``"default"`` (bounded, limit-aware) or ``"report"`` (the report's rule).
        scene: world obstacles (:class:`planner.Scene`, poses in the base frame), or None.
        **options: any field of :class:`PlanOptions`:
            ``position_tolerance`` (m; default 1e-3, report 0.01), ``rotation_tolerance``
            (eq. 9 metric; default 1e-3, report 0.01), ``max_iterations`` (default 5000,
            report 2000), ``max_time`` (s); report mode: ``tau`` (0.5), ``beta`` (0.1),
            ``printed_j1`` (False; True runs eq. (2)'s J₁ as printed, the body-frame map);
            default mode: ``max_joint_step`` (rad or m per iteration, 0.05),
            ``max_position_step`` (m, 0.02) and ``max_rotation_step`` (rad, 0.08) along the
            screw path, ``patience`` (iterations without progress before stopping, 40),
            ``path_tolerance`` (m, 3e-3: a tracking pass whose tip strays farther than this
            from the screw path is blocked, and passes are joined only where they were
            within it; ``inf`` turns the check off),
            ``leave_path`` (when the path is blocked, track it backward from an IK goal
            configuration and join the two passes, True), ``rejoin_overlap`` (how far, in s,
            the backward pass runs past the block, 0.25), ``null_space_gain`` (0.2),
            ``min_progress`` (relative decrease of the remaining distance that counts as
            progress, 1e-3), ``ik_restarts`` (random IK seeds when the path is blocked, 8);
            collisions (default mode avoids them, report mode checks its path afterwards):
            ``self_collision`` (check the robot against itself, minus the SRDF's pairs, True),
            ``collision_margin`` (m, 0.01: the distance every checked pair keeps, at and
            between the path's configurations), ``influence_distance`` (m beyond the margin
            where avoidance starts, 0.05), ``avoidance_gain`` (γ ∈ (0, 1]: the share of the
            gap a step may close, 0.5; see :mod:`planner.avoidance`), ``detour`` (where the
            straight joint-space line that joins two passes is not collision-free, or a collision
            blocks the screw path, search a certified joint-space detour, :mod:`planner.detour`,
            True; ``extra["detour"]`` says what it cost), ``detour_samples`` (its random samples, 300).

    Continuous joints of q0 outside [−π, π] are wrapped into it (the same pose): ``path[0]``
    is then the wrapped q0, and ``extra["q0_wrapped"]`` holds the values given. A goal the
    chain cannot reach (:func:`planner.reach.reach_bound`: farther from its first joint
    than the joint offsets and prismatic travel add up to, by more than
    ``position_tolerance``) ends at once with status ``unreachable`` (a one-configuration
    path; ``extra["reach_m"]`` and ``extra["goal_distance_m"]``).

    Returns:
        A :class:`planner.result.Plan`; ``plan.status`` says how the loop ended.

    Raises:
        InvalidConfigurationError: q0 has the wrong shape, is not finite, has a joint beyond
            ±:data:`MAX_JOINT_VALUE`, (default mode) is outside the joint limits, or is closer
            than ``collision_margin`` to a collision (the pair is named).
        InvalidPoseError: goal is not a rigid transform.
        InvalidOptionError: an option is unknown or out of range.
    """
    opts = PlanOptions.make(mode, **options)
    q0 = robot.check_configuration(q0)
    goal = dualquat.check_transform(goal)
    q0, wrapped = _wrap_continuous(robot, q0)
    q0 = np.array(q0, dtype=float)  # the planner's own, writable copy (a read-only q0, e.g. a Plan's row, is fine)
    if opts.mode == "default":
        outside = [
            f"{name} = {value:.6g} not in [{lo:.6g}, {hi:.6g}]"
            for name, value, lo, hi in zip(robot.joint_names, q0, robot.lower, robot.upper)
            if not lo <= value <= hi
        ]
        if outside:
            raise InvalidConfigurationError(f"q0 is outside the joint limits: {'; '.join(outside)}")
    started = time.perf_counter()
    beyond = _beyond_reach(robot, q0, goal, opts)
    if beyond is not None:  # (decided before the collision model is even built: no motion, nothing checked)
        loop: _Loop = _Loop(robot, q0, goal, opts)
        loop.extra.update(beyond[1])
        loop.extra.update(wrapped)
        return loop.result("unreachable", beyond[0], time.perf_counter() - started)
    ops = accel.for_plan() if opts.mode == "default" else accel.NUMPY
    avoidance = plan_avoidance(
        robot, q0, scene, opts.self_collision, opts.collision_margin, opts.influence_distance, opts.avoidance_gain, ops
    )
    started = time.perf_counter()  # the loop's time: the collision model is built once per robot, before
    if opts.mode == "default":
        loop = _DefaultLoop(robot, q0, goal, opts, avoidance, ops)
        loop.extra["kernels"] = loop.ops.name  # which implementation ran: "numpy" or "numba" (planner.accel)
    else:
        loop = _ReportLoop(robot, q0, goal, opts, avoidance)
    loop.extra.update(wrapped)
    status, message = loop.run(started)
    if avoidance is not None and opts.mode == "report":
        status, message = loop.check_motions(status, message)
    elapsed = time.perf_counter() - started
    accel.record(elapsed)
    return loop.result(status, message, elapsed)


#: Largest |q| (rad or m) accepted for any joint of q0: past it a float's resolution (2e-10 at
#: 1e6) no longer allows small steps, and no joint turns or slides that far.
MAX_JOINT_VALUE = 1e6


def _wrap_continuous(robot: Kinematics, q0: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
    """q0 with continuous joints wrapped into [−π, π], and ``{"q0_wrapped": {name: given value}}`` (or {}).

    A continuous joint at q and at q − 2πk gives the same pose; the planner starts from the
    wrapped value, so ``path[0]`` is the wrapped q0 and poses and FK(path) agree (the given
    value is kept in ``extra``). |q| > :data:`MAX_JOINT_VALUE` is refused for every joint.
    """
    absurd = [f"{name} = {value:.6g}" for name, value in zip(robot.joint_names, q0) if abs(value) > MAX_JOINT_VALUE]
    if absurd:
        raise InvalidConfigurationError(
            f"q0 has joint values beyond ±{MAX_JOINT_VALUE:g} (rad or m): {', '.join(absurd)}; "
            "a continuous joint's angle can be given within [-pi, pi]"
        )
    types = getattr(robot, "joint_types", None)
    if types is None:
        return q0, {}
    given = {}
    q = q0.copy()
    for i, (name, kind) in enumerate(zip(robot.joint_names, types)):
        if kind == "continuous" and abs(q[i]) > math.pi:
            given[name] = float(q[i])
            q[i] = math.remainder(q[i], 2.0 * math.pi)
    return (q, {"q0_wrapped": given}) if given else (q0, {})


def _beyond_reach(robot: Kinematics, q0: np.ndarray, goal: np.ndarray, opts: PlanOptions) -> tuple[str, dict] | None:
    """(message, extra) when the goal is farther from the chain than it can reach (:mod:`planner.reach`), else None.

    The goal counts as reachable when it is within ``position_tolerance`` (plus round-off)
    of the reach ball: only goals no configuration can get within tolerance of are refused.
    """
    reach = reach_bound(robot, q0, limits=opts.mode == "default")
    if reach is None or not math.isfinite(reach.radius):
        return None
    excess = reach.excess(goal[:3, 3])
    if excess <= opts.position_tolerance + 1e-9 * (1.0 + reach.radius):
        return None
    distance = excess + reach.radius
    message = (
        f"the goal is {distance:.4g} m from the chain's first joint, which the tip can never be farther from than "
        f"{reach.radius:.4g} m (the joint offsets and prismatic travel summed): unreachable, no iteration was run"
    )
    return message, {"reach_m": reach.radius, "goal_distance_m": distance, "reach_center": reach.center.tolist()}


# ---------------------------------------------------------------------------------------- loops


def goal_errors(poses: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r"""Position (eq. 8, m) and rotation (eq. 9) errors of poses (k, 4, 4) to the goal (4, 4).

    Eq. (9) is evaluated from the rotation matrices. With θ the angle of
    R_rel = R_goalᵀR, |Q·Q_goal| = cos(θ/2), so
    φ = min(‖Q − Q_goal‖, ‖Q + Q_goal‖) = √(2 − 2 cos(θ/2)) = 2 sin(θ/4).
    θ itself is taken as atan2(sin θ, cos θ) with sin θ = ‖vee(R_rel − R_relᵀ)‖/2 (the
    antisymmetric part) and cos θ = (tr R_rel − 1)/2: each is accurate where the other is
    not (sin near 0, cos near π), so θ and φ are exact to round-off (~1e-16) over [0, π], where
    acos of the trace alone resolves only ~1e-8 near 0. Returns two arrays of shape (k,).
    """
    poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
    d = poses[:, :3, 3] - goal[:3, 3]
    e_p = np.hypot(np.hypot(d[:, 0], d[:, 1]), d[:, 2])  # (no overflow for far goals)
    rel = np.einsum("ji,kjl->kil", goal[:3, :3], poses[:, :3, :3])  # R_goalᵀ R, (k, 3, 3)
    twice_sin = np.sqrt(
        (rel[:, 2, 1] - rel[:, 1, 2]) ** 2 + (rel[:, 0, 2] - rel[:, 2, 0]) ** 2 + (rel[:, 1, 0] - rel[:, 0, 1]) ** 2
    )
    theta = np.arctan2(0.5 * twice_sin, 0.5 * (np.trace(rel, axis1=1, axis2=2) - 1.0))
    return e_p, 2.0 * np.sin(0.25 * theta)


class _Loop:
    """State shared by both step rules: the recorded path and its poses."""

    def __init__(
        self,
        robot: Kinematics,
        q0: np.ndarray,
        goal: np.ndarray,
        opts: PlanOptions,
        avoidance: CollisionAvoidance | None = None,
    ) -> None:
        self.robot = robot
        self.fk = getattr(robot, "_fk_unchecked", robot.fk)  # (the loops' q is always a finite (n,) array)
        self.opts = opts
        self.avoidance = avoidance
        self.goal = goal
        self.goal_dq = dualquat.from_matrix(goal, check=False)
        self.q0 = q0
        self.path: list[np.ndarray] = [q0.copy()]
        self.poses: list[np.ndarray] = []
        self.extra: dict[str, Any] = {}
        self.blocked: tuple[str, ...] = ()
        self.progress = float("nan")

    def within_tolerance(self, T: np.ndarray, goal: np.ndarray) -> bool:
        """Both closeness tests of the report's Step 7 (eqs. 8 and 9) between T and goal."""
        e_p, e_r = goal_errors(T, goal)
        return e_p[0] <= self.opts.position_tolerance and e_r[0] <= self.opts.rotation_tolerance

    def _within(self, error: np.ndarray) -> bool:
        """Both closeness tests of eqs. (8) and (9) from the tip error [Δp; Δθ] (6,) to the goal (:func:`tip_error`).

        ‖Δp‖ is eq. (8); with θ = ‖Δθ‖, the angle between the orientations, eq. (9) is 2 sin(θ/4)
        (see :func:`goal_errors`).
        """
        ex, ey, ez, rx, ry, rz = error.tolist()
        return (
            math.sqrt(ex * ex + ey * ey + ez * ez) <= self.opts.position_tolerance
            and 2.0 * math.sin(0.25 * math.sqrt(rx * rx + ry * ry + rz * rz)) <= self.opts.rotation_tolerance
        )

    def out_of_time(self, started: float) -> bool:
        return time.perf_counter() - started > self.opts.max_time

    def check_motions(self, status: str, message: str) -> tuple[str, str]:
        """The report's rule knows no bodies: certify its path afterwards, motion by motion (status, message)."""
        assert self.avoidance is not None
        for i in range(len(self.path) - 1):
            check = self.avoidance.guard(self.path[i], self.path[i + 1])
            if not check.clear:
                return "collision", (
                    f"{message}; but the motion from configuration {i} to {i + 1} brings {check.pair[0]} and "
                    f"{check.pair[1]} within collision_margin = {self.opts.collision_margin:g} m "
                    f"({check.min_distance:.4g} m; the report's rule does not avoid collisions)"
                )
        return status, message

    def _deviation(self, positions: np.ndarray) -> float:
        """Largest distance (m) of the tip positions (k, 3) of the path from the screw path."""
        return float(np.max(path_deviation(positions, self.poses[0], self.goal)))

    def result(self, status: str, message: str, elapsed: float) -> Plan:
        while len(self.poses) < len(self.path):  # poses of configurations the loop did not evaluate
            self.poses.append(self.fk(self.path[len(self.poses)]))
        del self.poses[len(self.path) :]
        path = np.array(self.path)
        poses = np.array(self.poses)
        e_p, e_r = goal_errors(poses, self.goal)
        # Best configuration: smallest error, position (m) and rotation (≈ rad/2) together.
        best = int(np.argmin(e_p + e_r))
        # (A one-pose path is on the path: its start. No curve is sampled, which could overflow for far goals.)
        deviation = self._deviation(poses[:, :3, 3]) if len(poses) > 1 else 0.0
        clearance, pair = math.nan, ()
        if self.avoidance is not None:
            clearance, pair = self.avoidance.path_clearance(path)
            self.extra["collision"] = {
                "pairs": self.avoidance.checker.n_pairs,
                "queries": self.avoidance.queries,
                "guards": self.avoidance.guards,
                "seconds": self.avoidance.seconds,
                "row_steps": self.avoidance.row_steps,
            }
        goal = self.goal.copy()
        for array in (path, poses, e_p, e_r, goal):
            array.setflags(write=False)
        return Plan(
            path=path,
            poses=poses,
            goal=goal,
            position_errors=e_p,
            rotation_errors=e_r,
            status=status,
            message=message,
            joint_names=tuple(self.robot.joint_names),
            mode=self.opts.mode,
            options={k: getattr(self.opts, k) for k in self.opts.__dataclass_fields__},
            elapsed=elapsed,
            path_deviation=deviation,
            progress=self.progress,
            blocked_joints=self.blocked,
            best_index=best,
            collision_checked=self.avoidance is not None,
            min_clearance=clearance,
            closest_pair=pair,
            extra=self.extra,
        )


class _ReportLoop(_Loop):
    """The report's Section 3.3 loop (with J₁ in its spatial form and a bound).

    The rule ignores joint limits, as the report does; where its path leaves them, the
    message says so and ``extra["limit_violations"]`` says where (:func:`_limit_violations`).
    """

    def run(self, started: float) -> tuple[str, str]:
        status, message = self._iterate(started)
        violations = _limit_violations(self.robot, np.asarray(self.path))
        if violations:
            self.extra["limit_violations"] = violations
            v = violations
            message += (
                f"; the path leaves the joint limits (the report's rule ignores them) at {v['configurations']} of "
                f"{len(self.path)} configurations, first at step {v['first_at']}, most {v['joint']} by {v['by']:.4g} "
                f"{v['unit']}"
            )
        return status, message

    def _iterate(self, started: float) -> tuple[str, str]:
        opts = self.opts
        gamma_prev = None
        for iteration in range(opts.max_iterations + 1):
            T, J = self.robot.fk_jacobian(self.q0 if iteration == 0 else self.path[-1])
            self.poses.append(T)
            if self.within_tolerance(T, self.goal):  # Step 7
                return "converged", f"reached the goal in {iteration} iterations"
            if iteration == opts.max_iterations:
                break
            if self.out_of_time(started):
                return "max_iterations", f"time bound of {opts.max_time} s reached after {iteration} iterations"
            A = dualquat.from_matrix(T, check=False)  # Step 2
            gamma = dualquat.to_gamma(A, reference=gamma_prev)
            gamma_next = dualquat.to_gamma(dualquat.sclerp(A, self.goal_dq, opts.tau), reference=gamma)  # Steps 3-4
            try:
                dq = report_step(J, gamma, gamma_next, opts.beta, opts.printed_j1)  # Step 5
            except (SingularJacobianError, np.linalg.LinAlgError) as err:
                return "singular", f"singular Jacobian at iteration {iteration}: {err}"
            q_next = self.path[-1] + dq
            if not math.isfinite(float(q_next.sum())):  # a NaN step, or one that overflows
                return "numerical_failure", f"non-finite joint step at iteration {iteration}"
            self.path.append(q_next)
            gamma_prev = gamma
        e_p, e_r = goal_errors(self.poses[-1], self.goal)
        return "max_iterations", (
            f"goal not reached in {opts.max_iterations} iterations "
            f"(position error {e_p[0]:.4g} m, rotation error {e_r[0]:.4g})"
        )


def _limit_violations(robot: Kinematics, path: np.ndarray) -> dict[str, Any]:
    """Where ``path`` (m+1, n) leaves the joint limits: {} if nowhere.

    Otherwise ``configurations`` (how many rows are outside), ``first_at`` (the first such
    row), ``joint``, ``by`` and ``unit`` (the joint farthest outside, how far, rad or m).
    """
    lower, upper = np.asarray(robot.lower, dtype=float), np.asarray(robot.upper, dtype=float)
    beyond = np.maximum(lower - path, path - upper)  # > 0 outside, (m+1, n)
    rows = np.flatnonzero((beyond > 0.0).any(axis=1))
    if not len(rows):
        return {}
    row, joint = np.unravel_index(int(np.argmax(beyond)), beyond.shape)
    types = getattr(robot, "joint_types", ("revolute",) * len(lower))
    return {
        "configurations": len(rows),
        "first_at": int(rows[0]),
        "joint": robot.joint_names[joint],
        "by": float(beyond[row, joint]),
        "unit": "m" if types[joint] == "prismatic" else "rad",
    }


@dataclass
class _Track:
    """What one pass of screw-path tracking produced (see :meth:`_DefaultLoop._track`).

    ``configs[i]`` was tracking path parameter ``s[i]`` (0 at the pass's start pose, 1 at
    its end pose) and has pose ``poses[i]``.
    """

    configs: list[np.ndarray]
    poses: list[np.ndarray]
    s: list[float]
    reached: bool = False
    reason: str = ""  # why the pass stopped: "reached", "stop_s", "blocked", "off_path", "budget", "time", "nan"
    steps: list[StepResult] = field(default_factory=list)  # steps[i] took configs[i] to configs[i + 1]
    off_path_limit: float = 0.0  # how far off the path the pass started (allowed for it)
    collision: MotionCheck | None = None  # the guard's refusal that ended the pass (reason "collision")
    avoiding: tuple[tuple[str, str], ...] = ()  # pairs whose distance rows the last kept step held

    @property
    def saturated(self) -> tuple[int, ...]:
        """Joints clamped at a limit in the last step kept: why the pass ended where it did."""
        return tuple(int(i) for i in np.flatnonzero(self.steps[-1].saturated)) if self.steps else ()

    @property
    def sigma_min(self) -> float:
        """σ_min of the last step kept (inf before any step)."""
        return self.steps[-1].sigma_min if self.steps else math.inf


class _Deferred:
    """Steps a loop took before their collision check (:meth:`_DefaultLoop._reconfigure`, :meth:`_DefaultLoop._track`).

    Step i goes from ``configs[first + i]`` to ``configs[first + i + 1]`` (configs: the list the
    loop appends its configurations to, the plan's path or a pass's); ``pending`` holds the
    unchecked steps in order, each as ``(i, step, state)``: what the loop needs to take it
    again, beginning with the pose T (4, 4) and tip-point Jacobian J (6, n) at its start and the
    compiled step's end q_next, and the loop's state before it. ``cut(i)`` cuts the loop's lists
    back to step i's start.
    """

    def __init__(self, loop: _DefaultLoop, configs: list[np.ndarray], cut: Callable[[int], None]) -> None:
        self.loop = loop
        self.configs = configs
        self.first = len(configs) - 1
        self.cut = cut
        self.pending: collections.deque = collections.deque()

    def add(self, i: int, step: tuple, state: tuple) -> None:
        self.pending.append((i, step, state))

    def check(self, upto: int) -> tuple[int, tuple, tuple] | None:
        """Check the pending steps i < ``upto`` in order, as the loop checks a step it takes.

        (``_rows`` at its start, then the guard's first check of it; a run of steps in one compiled
        call, :meth:`CollisionAvoidance.verify`, while each is plain.) None when each one is
        clear as it was taken; else ``(i, state, (step, rows, check))`` for the first that is
        not, the path and poses cut back to its start and nothing left pending: the loop takes
        step i again from ``state``, with that check's outcome, then defers the next ones.
        """
        loop, pending, avoidance, configs = self.loop, self.pending, self.loop.avoidance, self.configs
        while pending and pending[0][0] < upto:
            run = [entry for entry in pending if entry[0] < upto]  # (steps i, i + 1, …: configs[first + i] on)
            start = self.first + run[0][0]
            verified = avoidance.verify(
                configs[start : start + len(run) + 1], [e[1][0] for e in run], [e[1][1] for e in run]
            )
            if verified is None:  # (the bounds are elsewhere: the first step alone, as the loop checks it)
                T, J, q_next = run[0][1][:3]
                verified = 0, loop._rows(configs[start], T, J, q_next, True)
            plain, outcome = verified
            for _ in range(plain):
                pending.popleft()
            if outcome is None:
                continue
            i, step, state = pending.popleft()
            rows, check = outcome
            q, q_next = configs[self.first + i], step[2]
            if rows is None and check is None:  # (the first check, as _guarded would make it)
                check = avoidance.guard(q, q_next)
            if rows is None and check.clear:
                continue
            self.cut(i)
            pending.clear()
            return i, state, (step, rows, check)
        return None


class _DefaultLoop(_Loop):
    """Follow the screw path with bounded, limit-aware damped least-squares steps.

    1. Track the screw path forward from q0 (:meth:`_track`).
    2. If it is blocked and ``leave_path`` is set: find a goal configuration inside the limits
       by inverse kinematics (seeded from where the forward pass stopped), track the same
       screw backward from it toward the start, and join the two passes where their
       configurations are closest: first a reconfiguration in the null space of the tip
       position task (the tip stays on the path's position curve while the orientation
       turns, :meth:`_reconfigure`), then a straight line in joint space for what is left
       (always inside the box of joint limits; where it is not collision-free, a certified
       detour around the obstacle, :mod:`planner.detour`). The tip leaves the path there, and where
       the reconfiguration cannot hold it (it corrects the tip's position every step).
    """

    def __init__(
        self,
        robot: Kinematics,
        q0: np.ndarray,
        goal: np.ndarray,
        opts: PlanOptions,
        avoidance: CollisionAvoidance | None = None,
        ops: accel.Ops = accel.NUMPY,
    ) -> None:
        super().__init__(robot, q0, goal, opts, avoidance)
        self.ops = ops  # numpy or the compiled kernels (planner.accel)
        types = getattr(robot, "joint_types", ("revolute",) * robot.nq)
        self.limits = PositionLimits.of(robot.lower, robot.upper, types, opts.null_space_gain, opts.max_joint_step)
        # (writable copies: the compiled kernels take no read-only arrays)
        self.lower, self.upper = np.array(self.limits.lower), np.array(self.limits.upper)
        self.unit = "rad" if all(t != "prismatic" for t in types) else "rad or m"  # of joint-space distances
        self.kinematics = tip_kinematics(robot)  # q ↦ (pose, tip-point Jacobian [ṗ; ω])
        self.iterations_used = 0

    def run(self, started: float) -> tuple[str, str]:
        opts = self.opts
        start_pose = self.robot.fk(self.q0)
        screw = ScrewTwist(start_pose, self.goal)
        length, angle = screw.length()
        segments = max(1, math.ceil(max(length / opts.max_position_step, angle / opts.max_rotation_step)))
        self.extra.update(segments=segments, screw_length_m=length, screw_angle_rad=angle, left_path_at=None)

        targets = ScrewTargets(start_pose, self.goal, segments, twist=screw)  # ScLERP points, eq. (1)
        self.curve = screw.positions(np.linspace(0.0, 1.0, 257))  # the path's tip positions
        forward = self._track(self.q0, targets, 1.0, started, opts.path_tolerance, self.curve)
        self.progress = forward.s[-1]
        if forward.reached:
            self._take(forward)
            return "converged", f"reached the goal along the screw path in {self.iterations} iterations"
        if forward.reason in ("time", "budget", "nan") or not opts.leave_path or self._ends_at_goal(forward):
            self._take(forward)
            return self._stopped(forward)
        if (forward.collision is not None or forward.avoiding) and not opts.detour:
            # A collision blocks the screw path itself (or avoiding one pushed the tip off it):
            # stop there rather than leave the path (with ``detour``, join a backward pass around it).
            self._take(forward)
            return self._stopped(forward)

        # Before a block is noticed, saturated or damped steps trade position for orientation
        # and the tip drifts off the path: only the part of each pass that stayed within
        # path_tolerance of it is used to join them.
        on_forward = self._on_path(forward)
        q_goal = self._goal_configuration(forward.configs[:on_forward], forward.saturated)
        if q_goal is None:
            self._take(forward)
            self.extra["ik_failed"] = True
            return self._stopped(forward)
        # Backward along the same screw (ScLERP(goal, start, u) is ScLERP(start, goal, 1 - u)).
        stop_u = 1.0 - max(0.0, forward.s[on_forward - 1] - opts.rejoin_overlap)
        back_targets = ScrewTargets(start_pose, self.goal, segments, reverse=True, twist=screw)
        backward = self._track(q_goal, back_targets, stop_u, started, opts.path_tolerance, self.curve[::-1])
        backward.s = [1.0 - u for u in backward.s]
        on_backward = self._on_path(backward)
        i, j, turns = _closest_pair(forward, backward, on_forward, on_backward, self.limits.turns)
        if np.any(turns):  # the same backward pass, whole turns away on some joints, is nearer
            backward.configs = [q + turns for q in backward.configs]
        self._take(forward, upto=i)
        left_at = len(self.path) - 1
        held = self._reconfigure(backward.configs[j], forward.s[i], backward.s[j], started)
        line_at = len(self.path) - 1
        line_fits = self._joint_line(backward.configs[j], started)
        rejoined_at = len(self.path) - 1
        if line_fits:
            self.path.extend(backward.configs[j - 1 :: -1] if j > 0 else [])
            self.poses.extend(backward.poses[j - 1 :: -1] if j > 0 else [])
        self.extra.update(
            left_path_at=left_at,
            joint_line_at=line_at,
            rejoined_path_at=rejoined_at,
            blocked_at_s=forward.s[-1],
            backward_blocked_at_s=backward.s[-1],
            joined_at_s=(forward.s[i], backward.s[j]),
            join_gap_rad=float(np.max(np.abs(backward.configs[j] - forward.configs[i]))),
            reconfiguration_steps=held,
        )
        if not line_fits or self.iterations > opts.max_iterations:  # (the joint line counts too)
            del self.path[1:], self.poses[:]
            self._take(forward)
            self.extra.update(left_path_at=None, joint_line_at=None, rejoined_path_at=None)
            e_p, e_r = goal_errors(forward.poses[-1], self.goal)
            hit = self.extra.get("join_collision")
            tried = self._detour_tried()
            if forward.collision is not None or forward.avoiding:  # (today's stop, the detour tried)
                status, message = self._stopped(forward)
                return status, message + tried
            if hit is not None:
                why = self._blocked_names(forward) or "no progress"
                return "collision", (
                    f"the screw path was blocked at s = {forward.s[-1]:.2f} ({why}) and the joint-space line that "
                    f"would join it to a backward pass from the goal "
                    f"brings {hit['pair'][0]} and {hit['pair'][1]} within collision_margin = "
                    f"{opts.collision_margin:g} m ({e_p[0]:.4g} m and {e_r[0]:.4g} from the goal){tried}"
                )
            return "max_iterations", (
                f"the screw path was blocked at s = {forward.s[-1]:.2f} and joining it to a backward pass "
                f"from the goal needs more than max_iterations = {opts.max_iterations} iterations "
                f"({e_p[0]:.4g} m and {e_r[0]:.4g} from the goal)"
            )
        why = "the tip strayed from it" if forward.reason == "off_path" else "no progress"
        if forward.collision is not None:
            why = f"{forward.collision.pair[0]} and {forward.collision.pair[1]} would come within the margin"
        elif forward.avoiding:
            why = "keeping " + "; ".join(f"{a} and {b}" for a, b in forward.avoiding) + " apart"
        line = f"joint-space line of {self.extra['reconfiguration_left_rad']:.3g} {self.unit}"
        detour = self.extra.get("detour")
        if detour is not None and detour["found"]:
            hit = self.extra["join_collision"]
            line = (
                f"collision-free joint-space detour of {detour['configurations']} configurations, "
                f"{detour['length']:.3g} {self.unit} long (the path left the screw path by it: the straight line "
                f"would bring {hit['pair'][0]} and {hit['pair'][1]} within the margin)"
            )
        return "converged", (
            f"reached the goal in {self.iterations} iterations; the screw path was blocked at "
            f"s = {forward.s[-1]:.2f} ({self._blocked_names(forward) or why}), so it was also tracked "
            f"backward from an inverse-kinematics goal configuration; the two passes were joined at "
            f"s = {forward.s[i]:.2f} by {held} reconfiguration steps that hold the tip on the path and a "
            f"{line}"
        )

    @property
    def iterations(self) -> int:
        return len(self.path) - 1

    def _deviation(self, positions: np.ndarray) -> float:
        """Largest distance (m) of the tip positions (k, 3) of the path from the screw path (``self.curve``)."""
        return float(np.max(self.ops.curve_distance(positions, self.curve)))

    # -------------------------------------------------------------------------------- passes
    def _track(
        self,
        q: np.ndarray,
        targets: ScrewTargets,
        stop_s: float,
        started: float,
        off_path: float = math.inf,
        curve: np.ndarray | None = None,
    ) -> _Track:
        """Track the screw path points ``targets`` (segments + 1 poses (4, 4)) from configuration q.

        The target advances from point k to k + 1 while the tip is within one pose step of
        it. Stops on reaching the last point within tolerance, on reaching ``s ≥ stop_s``
        (when ``stop_s < 1``), when the remaining distance has not dropped by ``min_progress``
        for ``patience`` iterations ("blocked"), on the iteration/time bounds, or once the tip
        is farther than ``off_path`` (m) from the path's position curve (``self.curve``, checked
        every OFF_PATH_CHECK iterations, when blocked and when reached; the pass then ends at its first
        configuration that far off, reason "off_path"). ``curve``: the path's tip positions
        (samples, 3) in the pass's direction (default ``self.curve``; reversed for a backward
        pass).

        With the compiled steps and a collision check, a step without rows is taken at once and
        checked with the next ones, up to DEFER_RUN of them in one compiled call
        (:class:`_Deferred`), and before the pass ends or checks its tip's distance to the path;
        the first a check changes (a distance row at its start, a guard that does not clear it)
        sends the loop back to it: the same pass as checking each step when it is taken.
        """
        opts = self.opts
        curve = self.curve if curve is None else curve
        step_limit = np.array([opts.max_position_step] * 3 + [opts.max_rotation_step] * 3)
        segments = len(targets) - 1
        track = _Track(configs=[q], poses=[], s=[0.0])
        k = k0 = 0
        window = targets.window(0)  # targets k0, k0 + 1, …
        advance = self.ops.advance_target
        best, best_at = math.inf, 0
        kinematics = self.kinematics
        checked = 0  # poses before this index were found within off_path of the curve
        steps = 0
        # The compiled kernels advance the target and take the step without collision rows in one call
        # (a step that gets rows is then taken again, with them).
        fused = self.ops.track_step
        if fused is not None:
            limits = self.limits
            pulled = limits.pull_coefficient is not None
            pull = limits.pull_coefficient if pulled else limits.middle
            fixed = (
                self.lower,
                self.upper,
                opts.max_joint_step,
                pull,
                limits.middle,
                pulled,
                DAMPING_THRESHOLD,
                MAX_DAMPING,
            )
            n, empty, err = len(q), np.empty, np.empty(6)
        last = opts.max_iterations - self.iterations_used  # (the loop's constants, looked up once)
        keep, patience, max_time, clock = 1.0 - opts.min_progress, opts.patience, opts.max_time, time.perf_counter
        # With a collision check, the compiled steps without rows are taken first and checked in runs
        # (_Deferred); a check that changes one sends the loop back to it (``back``).
        deferred = back = resumed = None
        if fused is not None and self.avoidance is not None:

            def cut(i: int) -> None:
                del track.configs[i + 1 :], track.poses[i + 1 :], track.s[i + 1 :], track.steps[i:]

            deferred = _Deferred(self, track.configs, cut)
        defer = deferred is not None
        iteration = 0
        while back is not None or iteration <= last:
            if back is not None:  # (a deferred step again, with its check's outcome)
                iteration, (k, k0, window, best, best_at, checked, steps), resumed = back
                (T, J, q_next, dq, saturated, sigma_min, scale, ratio, err), rows, check = resumed
                q, back, finite = track.configs[-1], None, True
            else:
                T, J = kinematics(q)
                track.poses.append(T)
                if off_path < math.inf and len(track.poses) - checked >= OFF_PATH_CHECK:
                    back = deferred.check(iteration) if deferred is not None else None  # (what it may cut: checked)
                    if back is not None:
                        continue
                    if self._first_off_path(track, checked, off_path, curve):
                        break
                    checked = len(track.poses)
                if fused is not None:  # (the step's arrays: written by the kernel, fresh each iteration but err)
                    q_next, dq, saturated = empty(n), empty(n), empty(n, dtype=bool)
                    k, ratio, more, finite, sigma_min, scale = fused(
                        T, J, window, k0, k, segments, step_limit, q, *fixed, err, q_next, dq, saturated
                    )
                    while more:  # the advance reached the last target of the window
                        window, k0 = targets.window(k), k
                        k, ratio, more, finite, sigma_min, scale = fused(
                            T, J, window, k0, k, segments, step_limit, q, *fixed, err, q_next, dq, saturated
                        )
                else:
                    k, err, ratio, more = advance(T, window, k0, k, segments, step_limit)
                    while more:  # the advance reached the last target of the window
                        window, k0 = targets.window(k), k
                        k, err, ratio, more = advance(T, window, k0, k, segments, step_limit)
                track.s[-1] = k / segments
                end = ""
                if k == segments and self._within(err):  # (err is to the pass's end pose)
                    end = "reached"
                elif stop_s < 1.0 and k / segments >= stop_s:
                    end = "stop_s"
                else:
                    remaining = (segments - k) + ratio  # in pose steps
                    if remaining < best * keep:
                        best, best_at = remaining, iteration
                    elif iteration - best_at >= patience:
                        end = "blocked"
                    if not end and iteration == last:
                        end = "budget"
                    if not end and clock() - started > max_time:  # (out_of_time, inline)
                        end = "time"
                finite = fused is not None and finite
                if deferred is not None and (end or not (defer and finite) or len(deferred.pending) >= DEFER_RUN):
                    back = deferred.check(iteration)  # (the pass ends, or a step checked now: none left before it)
                    if back is not None:
                        continue
                if end:
                    track.reason, track.reached = end, end == "reached"
                    break
                if defer and finite:  # (taken now, as it is without rows; checked with the next run)
                    state = (k, k0, window, best, best_at, checked, steps)
                    deferred.add(iteration, (T, J, q_next, dq, saturated, sigma_min, scale, ratio, err.copy()), state)
                    track.avoiding = ()
                    q = q_next
                    track.configs.append(q)
                    track.s.append(k / segments)
                    track.steps.append(StepResult(dq, saturated, sigma_min, scale))
                    steps += 1
                    iteration += 1
                    continue
                rows, check = self._rows(q, T, J, q_next if fused is not None else None, finite)
            if fused is not None and rows is None:  # (the step toward err / max(1, ratio): joint_step's, as _step's)
                step = StepResult(dq, saturated, sigma_min, scale)
                stop = "" if finite else "nan"
                if not stop and self.avoidance is not None:
                    track.avoiding = ()
                    q_next, stop = self._guarded(q, q_next, track, check)
            else:
                if ratio > 1.0:
                    err = err / ratio
                q_next, step, stop = self._step(q, T, J, J, err, self.limits.pull(q), rows, track)
            if stop:
                track.reason = stop
                break
            q = q_next
            track.configs.append(q)
            track.s.append(k / segments)
            track.steps.append(step)
            steps += 1
            iteration += 1
            defer = deferred is not None and rows is None
        self.iterations_used += steps  # (an off-path tail cut from the pass was work too)
        if track.reason in ("blocked", "reached") and off_path < math.inf and checked < len(track.poses):
            if self._first_off_path(track, checked, off_path, curve):  # did it stray since the last check?
                track.reached = False
        self.extra["tracking_iterations"] = self.iterations_used  # both passes' steps so far
        return track

    def _step(
        self,
        q: np.ndarray,
        T: np.ndarray,
        J: np.ndarray,
        task_jacobian: np.ndarray,
        task: np.ndarray,
        null: np.ndarray | None,
        rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
        track: _Track | None = None,
    ) -> tuple[np.ndarray, StepResult, str]:
        """One constrained step from q (pose T, tip-point Jacobian J): ``(q_next, step, "")`` or a reason to stop.

        The task ``task_jacobian Δq ≈ task`` comes after the joint limits (clamps) and the
        distance ``rows`` at q (``self.avoidance.rows(q, T, J)``, None without any); the step is
        then certified collision-free between q and q_next (:meth:`_guarded`). Reasons:
        ``"nan"`` (non-finite step) and ``"collision"`` (``track.collision`` says which pair).
        """
        if rows is None:
            q_next, step = self.ops.joint_step(
                task_jacobian, task, q, self.lower, self.upper, self.opts.max_joint_step, null
            )
        elif self.ops.row_step is not None:
            G, h, push = rows  # (the compiled step with the rows, and the next configuration, in one call)
            q_next, dq, saturated, sigma_min, scale, held = self.ops.row_step(
                task_jacobian,
                task,
                q,
                self.lower,
                self.upper,
                self.opts.max_joint_step,
                push if null is None else null + push,
                G,
                h,
                DAMPING_THRESHOLD,
                MAX_DAMPING,
            )
            step = StepResult(dq, saturated, sigma_min, scale, tuple(held.tolist()))
        else:
            G, h, push = rows
            step = limited_step(
                task_jacobian,
                task,
                self.lower - q,
                self.upper - q,
                self.opts.max_joint_step,
                null_velocity=push if null is None else null + push,
                G=G,
                h=h,
                box_step=self.ops.box_step,
                constrained_step=self.ops.constrained_step,
            )
            q_next = self.limits.clip(q + step.dq)
        if not math.isfinite(sum(step.dq.tolist())):
            return q, step, "nan"
        if self.avoidance is None:
            return q_next, step, ""
        if track is not None:
            track.avoiding = tuple(self.avoidance.pair_names_of(step.constrained))
        q_next, stop = self._guarded(q, q_next, track)
        return q_next, step, stop

    def _rows(
        self, q: np.ndarray, T: np.ndarray, J: np.ndarray, q_next: np.ndarray | None, finite: bool
    ) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray] | None, MotionCheck | None]:
        """``(rows, check)``: the collision rows at q (None: none) and the first check of the step without rows.

        Given that step's end q_next (``finite``: the step is), its guard's first check is made
        with the rows when there are none (``avoidance.rows_and_guard``); ``check`` None: not made.
        """
        if self.avoidance is None:
            return None, None
        if q_next is None:
            return self.avoidance.rows(q, T, J), None
        return self.avoidance.rows_and_guard(q, T, J, q_next, finite)

    def _guarded(
        self, q: np.ndarray, q_next: np.ndarray, track: _Track | None, first: MotionCheck | None = None
    ) -> tuple[np.ndarray, str]:
        """``(q_next, "")`` once q → q_next is certified, halved up to GUARD_HALVINGS times; else (q, "collision").

        ``first``: the check of q → q_next when it is already made (:meth:`_rows`).
        """
        assert self.avoidance is not None
        check = first if first is not None else self.avoidance.guard(q, q_next)
        for _ in range(GUARD_HALVINGS):
            if check.clear:
                return q_next, ""
            q_next = 0.5 * (q + q_next)
            check = self.avoidance.guard(q, q_next)
        if check.clear:
            return q_next, ""
        if track is not None:
            track.collision = check
        return q, "collision"

    def _take(self, track: _Track, upto: int | None = None) -> None:
        """Append the forward pass (configurations after q0) up to index ``upto`` to the plan."""
        end = len(track.configs) if upto is None else upto + 1
        self.path.extend(track.configs[1:end])
        self.poses.extend(track.poses[:end])

    def _reconfigure(self, q_to: np.ndarray, s_from: float, s_to: float, started: float) -> int:
        """Move toward q_to in the null space of the tip *position* task, the tip on the path.

        The two passes meet at about the same path point but, in general, on different
        branches of the inverse kinematics (elbow or wrist flipped): a straight joint line
        between them swings the tip away from the path. Here the joint-space pull toward q_to,
        ``clip(q_to − q)``, acts through the null space of the 3-row position Jacobian while
        damped least squares keeps the tip on the screw path's position curve, at a parameter
        that moves from ``s_from`` to ``s_to`` as the configuration nears q_to (where the passes
        did not overlap); the orientation turns on the way. Bounded by ``patience``
        iterations without getting closer (the path then goes back to the closest
        configuration, dropping those steps) and by the iteration budget; what is left is
        closed by :meth:`_joint_line`. Returns the steps kept.

        With the compiled steps and a collision check, a step is checked once it is sure to be
        kept (:class:`_Deferred`): the steps before the closest configuration so far, which no
        stall drops (in one compiled call, once DEFER_RUN wait), and at the end whatever is kept.
        The steps a stall drops are never checked; where a check changes a step (a distance row
        at its start, a guard that does not clear it), the loop goes back to that step, takes it
        again with the check's outcome and goes on deferring from the next (each going back is to
        a later step: bounded by the iterations).
        """
        opts = self.opts
        q = self.path[-1]
        first = len(self.path) - 1  # path[first + i] is the configuration of iteration i
        curve = self.curve
        d0 = max(float(np.max(np.abs(q_to - q))), 1e-12)
        best, best_at, taken, frac = math.inf, 0, 0, 0.0
        stalled = False
        position_task = self.ops.position_task
        fused = self.ops.reconfigure_step
        fixed = (self.lower, self.upper, opts.max_joint_step, DAMPING_THRESHOLD, MAX_DAMPING)
        distance = max(map(abs, (q_to - q).tolist()))
        deferred = None
        if fused is not None and self.avoidance is not None:

            def cut(i: int) -> None:
                del self.path[first + i + 1 :], self.poses[first + i + 1 :]

            deferred = _Deferred(self, self.path, cut)
        defer = deferred is not None  # (not right after a step with rows: the next one is likely to get rows too)
        back = None  # (a check sent the loop back: (step index, state, (step, rows, check)))
        iteration, budget = 0, max(0, opts.max_iterations - self.iterations_used)
        while True:  # (again after a check at the end sent the loop back to a deferred step)
            while back is not None or iteration < budget:
                if back is not None:  # (a deferred step again, with its check's outcome)
                    iteration, (best, best_at, frac, distance), resumed = back
                    (T, J, q_next, s, finite, moved, left), rows, check = resumed
                    taken, q, back = iteration, self.path[-1], None
                else:
                    if distance <= opts.max_joint_step or self.out_of_time(started):
                        break
                    if distance < best * (1.0 - opts.min_progress):
                        best, best_at = distance, iteration
                        if deferred is not None and len(deferred.pending) >= DEFER_RUN:
                            back = deferred.check(best_at)  # (the steps before best_at are kept)
                            if back is not None:
                                continue
                    elif iteration - best_at >= opts.patience:
                        stalled = True
                        break
                    frac = max(frac, 1.0 - distance / d0)
                    T, J = self.kinematics(q)
                    if taken:
                        self.poses.append(T)  # the pose of the configuration appended last round
                    s = s_from + (s_to - s_from) * frac
                    if fused is not None:  # (position_task, joint_step, the distances: one call; unused with rows)
                        q_next, finite, moved, left = fused(
                            T, J, curve, s, opts.max_position_step, q, q_to, distance, *fixed
                        )
                        if defer and finite and moved >= 1e-9:  # (taken now, checked once kept)
                            deferred.add(
                                iteration, (T, J, q_next, s, finite, moved, left), (best, best_at, frac, distance)
                            )
                            distance = left
                            q = q_next
                            self.path.append(q)
                            taken += 1
                            iteration += 1
                            continue
                    back = deferred.check(iteration) if deferred is not None else None  # (none left before it)
                    if back is not None:
                        continue
                    rows, check = self._rows(
                        q, T, J, q_next if fused is not None else None, fused is not None and finite
                    )
                if fused is not None and rows is None:
                    stop = "" if finite else "nan"
                    if finite and self.avoidance is not None:
                        guarded, stop = self._guarded(q, q_next, None, check)
                        if guarded is not q_next:  # (halved, or refused)
                            q_next = guarded
                            moved = max(map(abs, (q_next - q).tolist()))
                            left = max(map(abs, (q_to - q_next).tolist()))
                else:
                    error = position_task(T, curve, s, opts.max_position_step)
                    pull = (q_to - q) * (opts.max_joint_step / distance)
                    q_next, step, stop = self._step(q, T, J, J[:3], error, pull, rows)
                    moved = max(map(abs, (q_next - q).tolist()))
                    left = max(map(abs, (q_to - q_next).tolist()))
                if stop or moved < 1e-9:  # a non-finite, refused or vanishing step: stop
                    break
                distance = left
                q = q_next
                self.path.append(q)
                taken += 1
                iteration += 1
                defer = deferred is not None and rows is None
            back = deferred.check(best_at if stalled else taken) if deferred is not None else None  # (what is kept)
            if back is None:
                break
            stalled = False  # (a kept step changed: go on from it)
        if len(self.poses) < len(self.path):  # the loop ended before evaluating the last one
            self.poses.append(self.fk(q))
        self.iterations_used += taken
        self.extra["reconfiguration_iterations"] = taken  # including those dropped below
        if stalled:  # the last ``patience`` steps got no closer: go back to the closest one
            del self.path[first + best_at + 1 :], self.poses[first + best_at + 1 :]
            taken = best_at
            q = self.path[-1]
        self.extra["reconfiguration_left_rad"] = float(np.max(np.abs(q_to - q)))
        return taken

    def _joint_line(self, q_to: np.ndarray, started: float) -> bool:
        """Straight line in joint space from the last configuration to q_to, steps ≤ max_joint_step.

        False, with nothing appended, when the line needs more steps than the iteration bound
        has left, when it is not certified collision-free (``extra["join_collision"]``) and no
        detour is found around it (:func:`planner.detour.find_detour`, with ``detour``:
        ``extra["detour"]``, its configurations counted as iterations), or when the time bound
        is reached on the way (its steps are then taken back).
        """
        q_from = self.path[-1]
        delta = q_to - q_from
        steps = max(1, math.ceil(float(np.max(np.abs(delta))) / self.opts.max_joint_step))
        if self.iterations + steps > self.opts.max_iterations:
            return False
        line = [q_to if t == steps else q_from + delta * (t / steps) for t in range(1, steps + 1)]
        if self.avoidance is not None:  # (step by step: a long segment's one bound is loose, it costs more queries)
            check = self.avoidance.guard_steps(np.array([q_from, *line]))
            if not check.clear:
                self.extra["join_collision"] = {"pair": list(check.pair), "distance_m": check.min_distance}
                return self._detour(q_from, q_to, started)
        first = len(self.path)
        for t, q in enumerate(line, start=1):
            self.path.append(q)
            self.poses.append(self.fk(q))
            if t % 64 == 0 and self.out_of_time(started):
                del self.path[first:], self.poses[first:]
                return False
        if self.avoidance is not None:  # (the line's certified bound holds at each of its configurations)
            self.avoidance.bound_at(self.path[first:], check.min_distance)
        return True

    def _detour(self, q_from: np.ndarray, q_to: np.ndarray, started: float) -> bool:
        """Append a certified joint-space detour q_from → q_to (:func:`planner.detour.find_detour`), if one is found."""
        if not self.opts.detour:
            return False
        assert self.avoidance is not None
        found = find_detour(
            self.avoidance.guard,
            q_from,
            q_to,
            self.lower,
            self.upper,
            self.opts.max_joint_step,
            max_samples=self.opts.detour_samples,
            max_configurations=self.opts.max_iterations - self.iterations,
            deadline=started + self.opts.max_time,
        )
        self.extra["detour"] = found.summary()
        if not found.found:
            return False
        self.path.extend(found.path[1:])
        self.poses.extend(self.robot.fk(q) for q in found.path[1:])
        return True

    def _detour_tried(self) -> str:
        """What the message adds when a detour was searched and not found ("" otherwise)."""
        detour = self.extra.get("detour")
        if detour is None or detour["found"]:
            return ""
        why = {
            "samples": f"within detour_samples = {self.opts.detour_samples}",
            "time": f"within max_time = {self.opts.max_time} s",
            "configurations": f"that fits in max_iterations = {self.opts.max_iterations}",
        }[detour["reason"]]
        return (
            f"; a backward pass from the goal was tracked and a certified joint-space detour to join it was "
            f"searched, none found {why} "
            f"({detour['samples']} samples, {detour['nodes']} nodes, {detour['seconds']:.3g} s)"
        )

    def _goal_configuration(self, near: list[np.ndarray], blocked: tuple[int, ...] = ()) -> np.ndarray | None:
        """A configuration inside the limits at the goal pose, or None (bounded, seeded IK).

        Seeds: the on-path part ``near`` of the forward pass (its end; then that end with
        each ``blocked`` joint whose range spans more than a turn moved a turn back toward
        the middle, the same arm pose with that joint unwound; then ¾, ½ and the start of
        ``near``), q0, the middle of the ranges, then ``ik_restarts`` random ones. The
        solution is moved by the whole turns that bring it nearest the end of ``near``.
        """
        rng = np.random.default_rng(0)
        lo = np.where(np.isfinite(self.lower), self.lower, -np.pi)
        hi = np.where(np.isfinite(self.upper), self.upper, np.pi)
        picks = sorted({len(near) - 1, (3 * len(near)) // 4, len(near) // 2, 0}, reverse=True)
        seeds = [near[k] for k in picks] + [self.q0, self.limits.middle]
        for i in blocked:  # a joint pinned at the end of a range over a turn: also try it unwound
            unwound = self.limits.unwound(near[-1], i)
            if unwound is not None:
                seeds.insert(1, unwound)
        seeds += list(rng.uniform(lo, hi, size=(self.opts.ik_restarts, len(lo))))  # (= one draw per seed)
        tol = 0.25 * min(self.opts.position_tolerance, self.opts.rotation_tolerance)
        accept = None if self.avoidance is None else self.avoidance.clear
        result = solve_ik(
            self.robot,
            self.goal,
            seeds,
            position_tolerance=tol,
            rotation_tolerance=tol,
            accept=accept,
            step=self.ops.ik_iteration,
        )
        self.extra["ik_iterations"] = result.iterations
        if not result.found:
            return None
        turns = self.limits.turns(result.q[None], near[-1] - result.q)
        turns[list(blocked)] = 0.0  # (a blocked joint a turn back is what an unwound seed is for)
        return result.q + turns

    def _first_off_path(self, track: _Track, checked: int, limit: float, curve: np.ndarray) -> bool:
        """Whether a pose of ``track`` from index ``checked`` on is farther than ``limit`` (m) from ``curve``.

        If so, the pass is cut just after the first such configuration (reason "off_path").
        The samples near the path parameters the poses were tracking are tried first.
        """
        limit = max(limit, track.off_path_limit)
        positions = np.array([T[:3, 3] for T in track.poses[checked:]])
        s = track.s[checked : len(track.poses)]
        margin = 2.0 / max(1, self.extra["segments"])  # the tip may lag its target by a step or so
        near = (int((s[0] - margin) * (len(curve) - 1)), int(math.ceil((s[-1] + margin) * (len(curve) - 1))))
        beyond = self.ops.beyond_curve(positions, curve, limit, near)
        if checked == 0 and beyond[0]:  # a pass may start off the path by up to the IK tolerance
            limit = track.off_path_limit = float(self.ops.curve_distance(positions[:1], curve)[0])
            beyond = self.ops.beyond_curve(positions, curve, limit, near)
        off = np.flatnonzero(beyond)
        if not len(off):
            return False
        end = checked + int(off[0]) + 1
        del track.configs[end:], track.poses[end:], track.s[end:], track.steps[end - 1 :]
        track.reason = "off_path"
        return True

    def _on_path(self, track: _Track) -> int:
        """How many configurations from the start of a pass keep the tip within path_tolerance of the path (≥ 1)."""
        poses = track.poses[: len(track.configs)]
        if len(poses) < len(track.configs):  # the pass ended before evaluating its last configuration
            poses = poses + [self.fk(track.configs[-1])]
        distance = self.ops.curve_distance(np.asarray(poses)[:, :3, 3], self.curve)
        off = np.flatnonzero(distance > max(self.opts.path_tolerance, distance[0]))
        return int(off[0]) if len(off) else len(track.configs)

    # -------------------------------------------------------------------------------- endings
    def _blocked_names(self, track: _Track) -> str:
        return ", ".join(self.robot.joint_names[i] for i in track.saturated)

    def _last_pose(self, track: _Track) -> np.ndarray:
        return track.poses[-1] if len(track.poses) == len(track.configs) else self.fk(track.configs[-1])

    def _ends_at_goal(self, track: _Track) -> bool:
        """Whether the pass's last configuration is within both tolerances of the goal (large tolerances)."""
        return self.within_tolerance(self._last_pose(track), self.goal)

    def _stopped(self, track: _Track) -> tuple[str, str]:
        e_p, e_r = goal_errors(self._last_pose(track), self.goal)
        where = (
            f"after {self.iterations} iterations, {track.s[-1]:.0%} along the screw path, "
            f"{e_p[0]:.4g} m and {e_r[0]:.4g} from the goal"
        )
        if e_p[0] <= self.opts.position_tolerance and e_r[0] <= self.opts.rotation_tolerance:
            # Large tolerances: the goal is reached although the pass stopped before the path's end.
            return "converged", f"reached the goal within the tolerances {where} (the pass stopped: {track.reason})"
        if track.reason == "time":
            return "max_iterations", f"time bound of {self.opts.max_time} s reached {where}"
        if track.reason == "budget":
            return "max_iterations", f"iteration bound of {self.opts.max_iterations} reached {where}"
        if track.reason == "nan":
            return "numerical_failure", f"non-finite joint step {where}"
        margin = f"collision_margin = {self.opts.collision_margin:g} m"
        if track.collision is not None:
            pair = track.collision.pair
            return "collision", (
                f"the next step would bring {pair[0]} and {pair[1]} within {margin} "
                f"({track.collision.min_distance:.4g} m) {where}"
            )
        if track.avoiding:
            pairs = "; ".join(f"{a} and {b}" for a, b in track.avoiding)
            kind = "strayed from the screw path" if track.reason == "off_path" else "made no progress"
            return "collision", f"the tip {kind} while keeping {pairs} apart by {margin} {where}"
        if self.extra.get("ik_failed"):
            where += "; IK found no configuration inside the limits at the goal"
        if track.reason == "off_path":
            # The tip strayed from the path: pinned joints or damping near a singularity gave
            # up position to follow the rest of the task.
            strayed = f"the tip strayed more than path_tolerance = {self.opts.path_tolerance:g} m from the screw path"
            if track.saturated:
                self.blocked = tuple(self.robot.joint_names[i] for i in track.saturated)
                return "joint_limit", f"{strayed} with joints {', '.join(self.blocked)} at their limits {where}"
            if track.sigma_min < DAMPING_THRESHOLD:
                return "singular", f"{strayed} near a singular configuration (σ_min = {track.sigma_min:.2g}) {where}"
            return "stalled", f"{strayed} {where}"
        if track.saturated:
            self.blocked = tuple(self.robot.joint_names[i] for i in track.saturated)
            return "joint_limit", f"joints {', '.join(self.blocked)} are pinned at their limits {where}"
        if track.sigma_min < 1e-3:
            return "singular", f"the arm is at a singular configuration (σ_min = {track.sigma_min:.2g}) {where}"
        return "stalled", f"no progress for {self.opts.patience} iterations {where}"


def _closest_pair(
    forward: _Track, backward: _Track, forward_count: int, backward_count: int, turns: Any
) -> tuple[int, int, np.ndarray]:
    """Where to join the passes: indices (i, j) of a forward and a backward configuration.

    Only the first ``forward_count`` and ``backward_count`` configurations of the passes are
    considered. Among pairs at about the same path parameter, the one whose joint-space
    distance (max norm) is smallest once the backward configuration is moved by the whole
    turns ``turns(backward configurations, difference)`` allows (of pairs tied to 1e-9, the
    one with the least Euclidean distance); where the passes do not
    overlap, the two ends. Returns (i, j, those turns (n,)).
    """
    fs = np.asarray(forward.s[:forward_count])
    bs = np.asarray(backward.s[:backward_count])  # non-increasing, from 1
    f_configs = np.asarray(forward.configs[:forward_count])
    b_configs = np.asarray(backward.configs[:backward_count])
    lowest = bs[-1]
    candidates = np.flatnonzero(fs >= lowest - 1e-12)
    if len(candidates) == 0:
        return len(fs) - 1, len(bs) - 1, turns(np.asarray(backward.configs), f_configs[-1] - b_configs[-1])
    # For each candidate, the backward configuration whose s is nearest (bs reversed is sorted).
    order = bs[::-1]  # non-decreasing
    right = np.clip(np.searchsorted(order, fs[candidates]), 0, len(order) - 1)
    left = np.clip(right - 1, 0, len(order) - 1)
    nearer = np.where(np.abs(order[left] - fs[candidates]) <= np.abs(order[right] - fs[candidates]), left, right)
    j = len(bs) - 1 - nearer
    difference = f_configs[candidates] - b_configs[j]
    shift = turns(np.asarray(backward.configs), difference)
    gap = np.abs(difference - shift)
    dist = np.max(gap, axis=1)
    # Near-ties (one joint, pinned in both passes, sets the max norm of several pairs) go to the
    # pair with the least Euclidean distance: a choice that rounding cannot flip.
    tied = np.flatnonzero(dist <= dist.min() * (1.0 + 1e-9) + 1e-12)
    best = int(tied[np.argmin(np.einsum("ij,ij->i", gap[tied], gap[tied]))]) if len(tied) > 1 else int(tied[0])
    return int(candidates[best]), int(j[best]), shift[best]
