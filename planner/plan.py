r"""The planner: move the tip from its pose at q0 to a goal pose along the screw path.

:func:`plan` runs one of two step rules in a bounded loop (``reference/report.md``, Section 3.3):

``mode="report"`` — the report's algorithm, step by step:
    1. g(t) = FK(Θ(t)); γ(t) = [p; Q] and A(t), its unit dual quaternion;
    2. A(t+1) = A(t) ⊗ (A(t)* ⊗ A_goal)^τ (ScLERP, eq. 1), γ(t+1) from A(t+1);
    3. Θ(t+1) = Θ(t) + β B(Θ(t)) (γ(t+1) − γ(t)), B = Jᵀ(JJᵀ)⁻¹J₂ (eqs. 4–7);
    4. stop when position (eq. 8) and rotation (eq. 9) errors are within tolerance.
    J₁ is used in its spatial form (the printed one is the body-frame map; see NOTES.md).
    Joint limits are ignored, as in the report. Defaults τ = 0.5, β = 0.1, 0.01 m.

``mode="default"`` — the same ScLERP screw path, followed so a robot can run it:
    the path from the start pose to the goal is cut into pose steps of at most
    ``max_position_step`` (m) and ``max_rotation_step`` (rad); each iteration tracks the
    next point with a damped least-squares step (:func:`planner.step.limited_step`) that
    never leaves the joint limits and never moves a joint more than ``max_joint_step``,
    using the null space of 7-joint arms to stay away from the limits. If the path is
    blocked (a joint pinned at a limit, a singularity), the planner leaves the path and
    heads straight for the goal, and reports how far the tip strayed
    (``Plan.path_deviation``). It stops early when no progress is made.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from planner import dualquat
from planner.errors import InvalidConfigurationError, InvalidOptionError
from planner.ik import solve_ik, tip_error, tip_jacobian
from planner.path import path_deviation, screw_length
from planner.result import Plan
from planner.step import SingularJacobianError, limited_step, report_step

logger = logging.getLogger(__name__)

__all__ = ["plan", "PlanOptions", "Kinematics", "MODES"]

MODES = ("default", "report")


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


@dataclass(frozen=True)
class PlanOptions:
    """Validated options of :func:`plan` (see there for their meaning)."""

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
    leave_path: bool = True
    null_space_gain: float = 0.2
    ik_restarts: int = 8
    min_progress: float = 1e-3
    printed_j1: bool = False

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
        def positive(name: str, upper: float = math.inf, closed: bool = False) -> None:
            value = getattr(self, name)
            try:
                ok = value > 0 and (value <= upper if closed else value < upper)
            except TypeError:
                ok = False
            if not ok or isinstance(value, bool) or (math.isnan(value) if isinstance(value, float) else False):
                bound = f"(0, {upper}]" if closed else f"(0, {upper})"
                raise InvalidOptionError(f"{name} = {value!r} is out of range; expected a number in {bound}")

        for name in (
            "position_tolerance",
            "rotation_tolerance",
            "max_joint_step",
            "max_position_step",
            "max_rotation_step",
            "max_time",
        ):
            positive(name, closed=name == "max_time")
        positive("tau", 1.0, closed=True)
        positive("min_progress", 1.0)
        positive("beta", 1.0, closed=True)
        for name in ("max_iterations", "patience", "ik_restarts"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
                raise InvalidOptionError(f"{name} = {value!r} is out of range; expected a whole number ≥ 1")
        if not (isinstance(self.null_space_gain, (int, float)) and 0.0 <= self.null_space_gain <= 1.0):
            raise InvalidOptionError(f"null_space_gain = {self.null_space_gain!r} is out of range; expected [0, 1]")


def plan(robot: Kinematics, q0: Any, goal: Any, mode: str = "default", **options: Any) -> Plan:
    """Plan a joint path that moves the tip from FK(q0) to ``goal`` along the screw path.

    Args:
        robot: the kinematics (:class:`planner.Robot`, or ``planner.poe.PoeRobot``).
        q0: start configuration, shape (n,), rad or m. In the default mode it must be inside
            the joint limits.
        goal: goal pose of the tip in the robot's base frame (``oMgoal``), (4, 4).
        mode: ``"default"`` (bounded, limit-aware) or ``"report"`` (the report's rule).
        **options: any field of :class:`PlanOptions`:
            ``position_tolerance`` (m; default 1e-3, report 0.01), ``rotation_tolerance``
            (eq. 9 metric; default 1e-3, report 0.01), ``max_iterations`` (default 5000,
            report 2000), ``max_time`` (s); report mode: ``tau`` (0.5), ``beta`` (0.1),
            ``printed_j1`` (False; True runs eq. (2)'s J₁ as printed, the body-frame map);
            default mode: ``max_joint_step`` (rad or m per iteration, 0.05),
            ``max_position_step`` (m, 0.02) and ``max_rotation_step`` (rad, 0.08) along the
            screw path, ``patience`` (iterations without progress before stopping, 40),
            ``leave_path`` (head straight for the goal when the path is blocked, True),
            ``null_space_gain`` (0.2), ``min_progress`` (relative error decrease that counts as
            progress, 1e-3), ``ik_restarts`` (random IK seeds when the path is blocked, 8).

    Returns:
        A :class:`planner.result.Plan`; ``plan.status`` says how the loop ended.

    Raises:
        InvalidConfigurationError: q0 has the wrong shape, is not finite, or (default mode)
            is outside the joint limits.
        InvalidPoseError: goal is not a rigid transform.
        InvalidOptionError: an option is unknown or out of range.
    """
    opts = PlanOptions.make(mode, **options)
    q0 = robot.check_configuration(q0)
    goal = dualquat.check_transform(goal)
    if opts.mode == "default":
        outside = [
            f"{name} = {value:.6g} not in [{lo:.6g}, {hi:.6g}]"
            for name, value, lo, hi in zip(robot.joint_names, q0, robot.lower, robot.upper)
            if not lo <= value <= hi
        ]
        if outside:
            raise InvalidConfigurationError(f"q0 is outside the joint limits: {'; '.join(outside)}")
        loop = _DefaultLoop(robot, q0, goal, opts)
    else:
        loop = _ReportLoop(robot, q0, goal, opts)
    started = time.perf_counter()
    status, message = loop.run(started)
    elapsed = time.perf_counter() - started
    return loop.result(status, message, elapsed)


# ---------------------------------------------------------------------------------------- loops


class _Loop:
    """State shared by both step rules: the recorded path and the errors to the goal."""

    def __init__(self, robot: Kinematics, q0: np.ndarray, goal: np.ndarray, opts: PlanOptions) -> None:
        self.robot = robot
        self.opts = opts
        self.goal = goal
        self.goal_dq = dualquat.from_matrix(goal, check=False)
        self.goal_p = goal[:3, 3].copy()
        self.goal_R = goal[:3, :3].copy()
        self.q = q0.copy()
        self.path = [q0.copy()]
        self.poses: list[np.ndarray] = []
        self.position_errors: list[float] = []
        self.rotation_errors: list[float] = []
        self.extra: dict[str, Any] = {}
        self.blocked: tuple[str, ...] = ()
        self.progress = float("nan")

    def record_pose(self, T: np.ndarray) -> tuple[float, float]:
        """Store the pose of the last configuration and its errors (eq. 8, eq. 9)."""
        self.poses.append(T)
        gx, gy, gz = self.goal_p
        e_p = math.sqrt((T[0, 3] - gx) ** 2 + (T[1, 3] - gy) ** 2 + (T[2, 3] - gz) ** 2)
        # eq. (9) from the rotation matrices: |Q·Q_goal| = cos(θ/2) with cos θ = (tr(R_goalᵀR) − 1)/2,
        # and φ = min‖Q ∓ Q_goal‖ = √(2 − 2 cos(θ/2)) = 2 sin(θ/4) (resolution ~1e-8 from acos).
        c = min(1.0, max(-1.0, 0.5 * (float(np.sum(self.goal_R * T[:3, :3])) - 1.0)))
        e_r = 2.0 * math.sin(0.25 * math.acos(c))
        self.position_errors.append(e_p)
        self.rotation_errors.append(e_r)
        return e_p, e_r

    def reached(self, e_p: float, e_r: float) -> bool:
        return e_p <= self.opts.position_tolerance and e_r <= self.opts.rotation_tolerance

    def out_of_time(self, started: float) -> bool:
        return time.perf_counter() - started > self.opts.max_time

    def result(self, status: str, message: str, elapsed: float) -> Plan:
        while len(self.poses) < len(self.path):  # the loop stopped right after a step
            self.record_pose(self.robot.fk(self.path[len(self.poses)]))
        path = np.array(self.path)
        poses = np.array(self.poses)
        e_p = np.array(self.position_errors)
        e_r = np.array(self.rotation_errors)
        # Best configuration: smallest error, position (m) and rotation (≈ rad/2) together.
        best = int(np.argmin(e_p + e_r))
        deviation = float(np.max(path_deviation(poses[:, :3, 3], poses[0], self.goal))) if len(poses) else 0.0
        for array in (path, poses, e_p, e_r):
            array.setflags(write=False)
        return Plan(
            path=path,
            poses=poses,
            goal=self.goal,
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
            extra=self.extra,
        )


class _ReportLoop(_Loop):
    """The report's Section 3.3 loop (with J₁ in its spatial form and a bound)."""

    def run(self, started: float) -> tuple[str, str]:
        opts = self.opts
        gamma_prev = None
        for iteration in range(opts.max_iterations + 1):
            T, J = self.robot.fk_jacobian(self.q)
            e_p, e_r = self.record_pose(T)
            if self.reached(e_p, e_r):
                return "converged", f"reached the goal in {iteration} iterations"
            if iteration == opts.max_iterations:
                break
            if self.out_of_time(started):
                return "max_iterations", f"time bound of {opts.max_time} s reached after {iteration} iterations"
            A = dualquat.from_matrix(T, check=False)
            gamma = dualquat.to_gamma(A, reference=gamma_prev)
            gamma_next = dualquat.to_gamma(dualquat.sclerp(A, self.goal_dq, opts.tau), reference=gamma)
            try:
                dq = report_step(J, gamma, gamma_next, opts.beta, opts.printed_j1)
            except (SingularJacobianError, np.linalg.LinAlgError) as err:
                return "singular", f"singular Jacobian at iteration {iteration}: {err}"
            if not np.all(np.isfinite(dq)):
                return "numerical_failure", f"non-finite joint step at iteration {iteration}"
            self.q = self.q + dq
            self.path.append(self.q.copy())
            gamma_prev = gamma
        return "max_iterations", (
            f"goal not reached in {opts.max_iterations} iterations "
            f"(position error {self.position_errors[-1]:.4g} m, rotation error {self.rotation_errors[-1]:.4g})"
        )


class _DefaultLoop(_Loop):
    """Follow the screw path with bounded, limit-aware damped least-squares steps.

    Phases: ``"path"`` tracks the ScLERP path point by point; if it is blocked for
    ``patience`` iterations and ``leave_path`` is set, :func:`planner.ik.solve_ik` finds a
    goal configuration inside the limits and ``"joint"`` moves there along a straight line
    in joint space (bounded steps), which the box-shaped limits always allow; ``"final"``
    then closes the last round-off gap with damped steps on the goal pose.
    """

    def __init__(self, robot: Kinematics, q0: np.ndarray, goal: np.ndarray, opts: PlanOptions) -> None:
        super().__init__(robot, q0, goal, opts)
        self.lower = np.asarray(robot.lower, dtype=float)
        self.upper = np.asarray(robot.upper, dtype=float)
        finite = np.isfinite(self.lower) & np.isfinite(self.upper)
        lo, hi = np.where(finite, self.lower, -1.0), np.where(finite, self.upper, 1.0)
        self.middle = np.where(finite, 0.5 * (lo + hi), 0.0)
        self.inv_half2 = np.where(finite, 1.0 / np.maximum(0.5 * (hi - lo), 1e-9) ** 2, 0.0)
        self.redundant = robot.nq > 6
        self.q0 = q0

    def _null_velocity(self) -> np.ndarray | None:
        """Null-space motion toward the middle of the joint ranges (gradient of Σ((q−m)/h)²)."""
        if not self.redundant or self.opts.null_space_gain == 0.0:
            return None
        return -self.opts.null_space_gain * self.opts.max_joint_step * (self.q - self.middle) * self.inv_half2

    def run(self, started: float) -> tuple[str, str]:
        opts = self.opts
        start_pose = self.robot.fk(self.q)
        a = dualquat.from_matrix(start_pose, check=False)
        length, angle = screw_length(start_pose, self.goal)
        segments = max(1, math.ceil(max(length / opts.max_position_step, angle / opts.max_rotation_step)))
        # One ScLERP step along the screw: D = (A_start* ⊗ A_goal)^(1/segments); point k is A_start ⊗ D^k.
        step_dq = dualquat.power(dualquat.mul(dualquat.conj(a), self.goal_dq), 1.0 / segments)
        k = 0  # index of the path point being tracked
        point_dq = a
        target = start_pose
        phase = "path"
        q_goal = self.q
        self.extra.update(segments=segments, screw_length_m=length, screw_angle_rad=angle, left_path_at=None)

        best_error = math.inf
        best_iteration = 0
        saturated_count = np.zeros(self.robot.nq, dtype=int)
        last_sigma = math.inf
        step_limit = np.array([opts.max_position_step] * 3 + [opts.max_rotation_step] * 3)
        for iteration in range(opts.max_iterations + 1):
            T, J = self.robot.fk_jacobian(self.q)
            e_p, e_r = self.record_pose(T)
            if self.reached(e_p, e_r) and (k == segments or phase != "path"):
                if phase == "path":
                    self.progress = 1.0
                    return "converged", f"reached the goal along the screw path in {iteration} iterations"
                return "converged", (
                    f"reached the goal in {iteration} iterations; the screw path was blocked at "
                    f"{self.progress:.0%} (iteration {self.extra['left_path_at']}), the rest is a joint-space line"
                )
            if iteration == opts.max_iterations:
                break
            if self.out_of_time(started):
                return "max_iterations", f"time bound of {opts.max_time} s reached after {iteration} iterations"

            if phase == "joint":
                # Straight line in joint space to q_goal, at most max_joint_step per joint.
                delta = q_goal - self.q
                largest = float(np.max(np.abs(delta)))
                if largest > 1e-12:
                    self.q = self.q + (
                        delta if largest <= opts.max_joint_step else delta * (opts.max_joint_step / largest)
                    )
                    self.path.append(self.q.copy())
                    continue
                phase = "final"
                best_error, best_iteration = math.inf, iteration
            if phase == "path":
                # Advance along the path while the tip is within one pose step of its target.
                err = tip_error(target, T)
                ratio = float((np.abs(err) / step_limit).max())
                while k < segments and ratio <= 1.0:
                    k += 1
                    point_dq = dualquat.mul(point_dq, step_dq) if k < segments else self.goal_dq
                    target = dualquat.to_matrix(point_dq) if k < segments else self.goal
                    err = tip_error(target, T)
                    ratio = float((np.abs(err) / step_limit).max())
                self.progress = k / segments
            else:
                err = tip_error(self.goal, T)
                ratio = float((np.abs(err) / step_limit).max())
            # Tip velocity [ṗ; ω] toward the target, scaled to at most one pose step.
            if ratio > 1.0:
                err = err / ratio
            step = limited_step(
                tip_jacobian(J, T[:3, 3]),
                err,
                self.lower - self.q,
                self.upper - self.q,
                opts.max_joint_step,
                null_velocity=self._null_velocity(),
            )
            if not np.all(np.isfinite(step.dq)):
                return "numerical_failure", f"non-finite joint step at iteration {iteration}"
            self.q = np.minimum(np.maximum(self.q + step.dq, self.lower), self.upper)
            self.path.append(self.q.copy())
            saturated_count = np.where(step.saturated, saturated_count + 1, 0)
            last_sigma = step.sigma_min

            # Progress: distance to the goal, plus the path still ahead while on it.
            remaining = e_p + e_r + (segments - k) * opts.max_position_step if phase == "path" else e_p + e_r
            if remaining < best_error * (1.0 - opts.min_progress):
                best_error, best_iteration = remaining, iteration
            elif iteration - best_iteration >= opts.patience:
                if phase == "path" and opts.leave_path:
                    found = self._goal_configuration()
                    if found is not None:
                        q_goal, phase = found, "joint"
                        self.extra["left_path_at"] = iteration
                        logger.debug("path blocked at s = %.3f; joint-space line to an IK solution", k / segments)
                        continue
                    self.extra["ik_failed"] = True
                return self._stuck(iteration, saturated_count, last_sigma)
        return "max_iterations", (
            f"goal not reached in {opts.max_iterations} iterations "
            f"(position error {self.position_errors[-1]:.4g} m, rotation error {self.rotation_errors[-1]:.4g})"
        )

    def _goal_configuration(self) -> np.ndarray | None:
        """A configuration inside the limits at the goal pose, or None (bounded, seeded IK)."""
        rng = np.random.default_rng(0)
        lo = np.where(np.isfinite(self.lower), self.lower, -np.pi)
        hi = np.where(np.isfinite(self.upper), self.upper, np.pi)
        seeds = [self.q, self.q0, self.middle] + [rng.uniform(lo, hi) for _ in range(self.opts.ik_restarts)]
        tol = 0.25 * min(self.opts.position_tolerance, self.opts.rotation_tolerance)
        result = solve_ik(self.robot, self.goal, seeds, position_tolerance=tol, rotation_tolerance=tol)
        self.extra["ik_iterations"] = result.iterations
        return result.q if result.found else None

    def _stuck(self, iteration: int, saturated_count: np.ndarray, sigma_min: float) -> tuple[str, str]:
        where = (
            f"after {iteration} iterations, {self.progress:.0%} along the screw path, "
            f"{self.position_errors[-1]:.4g} m and {self.rotation_errors[-1]:.4g} from the goal"
        )
        if self.extra.get("ik_failed"):
            where += "; IK found no configuration inside the limits at the goal"
        blocked = tuple(name for name, c in zip(self.robot.joint_names, saturated_count) if c > 0)
        if blocked:
            self.blocked = blocked
            return "joint_limit", f"joints {', '.join(blocked)} are pinned at their limits {where}"
        if sigma_min < 1e-3:
            return "singular", f"the arm is at a singular configuration (σ_min = {sigma_min:.2g}) {where}"
        return "stalled", f"no progress for {self.opts.patience} iterations {where}"
