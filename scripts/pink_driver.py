"""Drive pink (differential IK on Pinocchio) to a goal pose, for the benchmark.

pink (``pip install pin-pink daqp``) is a velocity-level IK library: each call to
``pink.solve_ik(configuration, tasks, dt, solver)`` solves one quadratic program for a joint
velocity, which is integrated over ``dt``. It has no notion of "reaching a goal", so this
module runs it in a bounded loop with the benchmark's stopping rule.

Settings are copied from pink's own arm examples (stephane-caron/pink, ``examples/``):

* ``examples/arm_ur5.py`` (used for every arm without its own example, here UR5 and Baxter):
  ``FrameTask(tip, position_cost=1.0, orientation_cost=1.0, lm_damping=1.0)``,
  ``PostureTask(cost=1e-3)`` with its target at the start configuration,
  ``dt = 1/200 s`` (``RateLimiter(frequency=200.0)``), ``solve_ik(configuration, tasks, dt,
  solver=solver)`` with the default ``damping`` (1e-12) and the default limits
  (``limits=None``: pink's ``ConfigurationLimit`` with gain 0.5 and ``VelocityLimit`` from the
  URDF velocity limits), then ``configuration.integrate_inplace(velocity, dt)``.
* ``examples/arm_panda.py`` (panda): the same plus ``DampingTask(cost=1e-3)``, solver daqp.

The solver is ``"daqp"`` (the panda example's choice; the UR5 example takes ``quadprog`` if
installed, else the first available solver, which is daqp here).

With barriers (``barrier_settings_for``; pink's ``examples/barriers/kukas_self_collision.py``,
the example that uses ``SelfCollisionBarrier``): ``FrameTask(tip, position_cost=50.0,
orientation_cost=10.0)`` (``lm_damping`` left at its default, 0), ``PostureTask(cost=1e-3)``,
``SelfCollisionBarrier(n_collision_pairs=len(collision_model.collisionPairs), gain=20.0,
safe_displacement_gain=1.0, d_min=0.05)``, ``dt = 1/50 s`` (``RateLimiter(frequency=50.0)``),
``solve_ik(configuration, tasks, dt, solver=solver, barriers=barriers, safety_break=False)``
with the default limits, the solver ``osqp`` if installed, else the first available (daqp
here); the ``pink.Configuration`` gets the collision model and a ``pin.GeometryData`` with
``enable_contact = True`` (as the example's ``pink.utils.process_collision_pairs`` makes it).
The collision model is the caller's: a ``pin.GeometryModel`` of the driver's reduced model,
with its collision pairs (e.g. ``collision_audit.CollisionAudit.geometry_copy()``: the URDF's
geometry, the SRDF's pairs removed, scene obstacles attached to the universe). One change, in
the benchmark (``d_min`` is an argument): ``d_min`` is set to the distance the benchmark's
cases keep (the planner's margin, 0.01 m) rather than the example's 0.05 m, so that goals
drawn 1–5 cm from an obstacle stay reachable for pink. The benchmark may also limit the
barrier to the closest pairs (``pairs``; pink's ``n_collision_pairs``), because pink builds the
barrier's Jacobian in a Python loop over its pairs: over all of Baxter's 439 pairs (tabletop
scene) that loop took about 35× as long as the step's distance computations (profiled), and on
8 Baxter cases the 20 closest pairs gave the same successes (8 of 8) and the same smallest
clearance (10.4 mm) as all pairs, for a tenth of the CPU time.

Stopping rule (ours, not pink's): after every step the tip pose is compared with the goal;
the loop ends ``converged`` when the position error ‖p − p_goal‖ ≤ ``position_tolerance``
(m) and the report's eq. (9) metric φ = min(‖Q − Q_goal‖, ‖Q + Q_goal‖) ≤
``rotation_tolerance``; ``stalled`` when e_p + φ has not dropped by more than
``stall_improvement`` for ``stall_iterations`` consecutive steps; ``max_iterations`` after
``max_iterations`` steps; ``solver_error`` when pink raises (no QP solution, configuration
outside its limits).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

__all__ = ["PinkSettings", "PinkResult", "PinkDriver", "settings_for", "barrier_settings_for"]


@dataclass(frozen=True)
class PinkSettings:
    """pink task costs and loop bounds.

    Attributes:
        example: the pink example file these task settings come from.
        position_cost: FrameTask position cost, [cost]/[m].
        orientation_cost: FrameTask orientation cost, [cost]/[rad].
        lm_damping: FrameTask Levenberg–Marquardt damping (unitless).
        posture_cost: PostureTask cost, [cost]/[rad]; target = start configuration.
        damping_task_cost: DampingTask cost, [cost]/[rad/s]; 0 = no DampingTask.
        dt: integration step, s.
        solver: qpsolvers backend name.
        position_tolerance: success tolerance on the position error, m.
        rotation_tolerance: success tolerance on the eq. (9) metric.
        max_iterations: bound on the number of IK steps.
        stall_iterations: stop after this many steps without improvement.
        stall_improvement: smallest decrease of e_p + φ that counts as an improvement.
        barrier_gain: SelfCollisionBarrier gain; 0 = no barrier.
        safe_displacement_gain: SelfCollisionBarrier's safe-displacement cost gain.
        barrier_d_min: SelfCollisionBarrier's d_min, the distance every pair keeps, m.
        barrier_pairs: SelfCollisionBarrier's ``n_collision_pairs``, the closest pairs it
            constrains at each step; 0 = every pair of the collision model (as the example).
        safety_break: ``solve_ik``'s ``safety_break`` (raise when the configuration leaves the limits).
    """

    example: str = "examples/arm_ur5.py"
    position_cost: float = 1.0
    orientation_cost: float = 1.0
    lm_damping: float = 1.0
    posture_cost: float = 1e-3
    damping_task_cost: float = 0.0
    dt: float = 1.0 / 200.0
    solver: str = "daqp"
    position_tolerance: float = 1e-3
    rotation_tolerance: float = 1e-3
    max_iterations: int = 2000
    stall_iterations: int = 200
    stall_improvement: float = 1e-6
    barrier_gain: float = 0.0
    safe_displacement_gain: float = 0.0
    barrier_d_min: float = 0.0
    barrier_pairs: int = 0
    safety_break: bool = True


def settings_for(arm: str, **overrides: Any) -> PinkSettings:
    """The settings of pink's example for ``arm`` (panda: arm_panda.py; others: arm_ur5.py)."""
    if arm.startswith("panda"):
        base = PinkSettings(example="examples/arm_panda.py", damping_task_cost=1e-3)
    else:
        base = PinkSettings()
    return PinkSettings(**{**base.__dict__, **overrides})


def barrier_settings_for(d_min: float = 0.05, pairs: int = 0, **overrides: Any) -> PinkSettings:
    """The settings of pink's ``examples/barriers/kukas_self_collision.py`` (see the module docstring).

    Args:
        d_min: the barrier's minimum distance between collision pairs, m (the example's: 0.05).
        pairs: how many of the closest pairs the barrier constrains; 0 = all (the example's).
        **overrides: other fields, e.g. the tolerances.
    """
    import qpsolvers

    solver = "osqp" if "osqp" in qpsolvers.available_solvers else qpsolvers.available_solvers[0]
    base = PinkSettings(
        example="examples/barriers/kukas_self_collision.py",
        position_cost=50.0,
        orientation_cost=10.0,
        lm_damping=0.0,
        posture_cost=1e-3,
        dt=1.0 / 50.0,
        solver=solver,
        barrier_gain=20.0,
        safe_displacement_gain=1.0,
        barrier_d_min=float(d_min),
        barrier_pairs=int(pairs),
        safety_break=False,
    )
    return PinkSettings(**{**base.__dict__, **overrides})


@dataclass(frozen=True)
class PinkResult:
    """One pink run.

    Attributes:
        path: joint configurations in the robot's coordinates, shape (m+1, n), rad or m.
        status: ``converged``, ``stalled``, ``max_iterations`` or ``solver_error``.
        message: a sentence with the details.
        elapsed: wall time of the whole call (set-up and loop), s.
        iterations: number of IK steps taken (m).
        extra: other diagnostics.
    """

    path: np.ndarray
    status: str
    message: str
    elapsed: float
    iterations: int
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        """True when the loop met both tolerances."""
        return self.status == "converged"


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    x, y, z, w = pin.Quaternion(R).coeffs()
    return np.array([w, x, y, z])


def _eq9(a: np.ndarray, b: np.ndarray) -> float:
    return float(min(np.linalg.norm(a - b), np.linalg.norm(a + b)))


class PinkDriver:
    """Runs pink on a copy of a :class:`planner.robot.Robot`'s reduced Pinocchio model.

    The goal is given in the robot's base frame (as for :func:`planner.plan.plan`) and moved
    to the model's world frame once, from the constant base pose.

    Args:
        robot: a :class:`planner.robot.Robot` (uses ``model``, ``tip``, ``tip_frame_id``,
            ``to_pinocchio``, ``fk``).
        settings: the pink settings.
        collision_model: with ``settings.barrier_gain > 0``, the ``pin.GeometryModel`` (with
            its collision pairs) of a model with the same joints as ``robot.model``.
    """

    def __init__(self, robot: Any, settings: PinkSettings, collision_model: pin.GeometryModel | None = None) -> None:
        """Copy the model (pink attaches its limits to it) and find the base pose."""
        import pink  # noqa: F401  (fail early when the extra is missing)

        self.robot = robot
        self.settings = settings
        self.model = pin.Model(robot.model)
        self.data = self.model.createData()
        if settings.barrier_gain > 0.0 and collision_model is None:
            raise ValueError("a barrier (barrier_gain > 0) needs a collision_model with collision pairs")
        self.collision_model = collision_model
        self.frame = robot.model.frames[robot.tip_frame_id].name
        if self.model.getFrameId(self.frame) != robot.tip_frame_id:
            raise ValueError(f"frame name {self.frame!r} is not unique in the reduced model")
        self.nqs = np.array([self.model.nqs[j] for j in range(1, self.model.njoints)])
        self.idx = np.array([self.model.idx_qs[j] for j in range(1, self.model.njoints)])
        # World pose of the robot's base frame: oMbase = oMtip · (baseMtip)⁻¹ at any q.
        q = np.clip(np.zeros(robot.n), robot.lower, robot.upper)
        pin.framesForwardKinematics(self.model, self.data, robot.to_pinocchio(q))
        oMtip = self.data.oMf[robot.tip_frame_id].homogeneous
        self.oMbase = oMtip @ np.linalg.inv(robot.fk(q))

    def from_pinocchio(self, q_pin: np.ndarray) -> np.ndarray:
        """Robot coordinates (n,) from a Pinocchio configuration (continuous joints → angle)."""
        out = np.empty(len(self.nqs))
        for i, (k, j) in enumerate(zip(self.nqs, self.idx, strict=True)):
            out[i] = q_pin[j] if k == 1 else math.atan2(q_pin[j + 1], q_pin[j])
        return out

    def run(self, q0: np.ndarray, goal: np.ndarray) -> PinkResult:
        """Drive the tip from FK(q0) toward ``goal`` (4, 4, base frame) with pink.

        Returns:
            A :class:`PinkResult`; ``elapsed`` covers building the configuration and tasks
            and the whole loop.
        """
        import pink
        from pink.exceptions import PinkError
        from pink.tasks import DampingTask, FrameTask, PostureTask

        s = self.settings
        started = time.perf_counter()
        oMgoal = self.oMbase @ goal
        goal_p = oMgoal[:3, 3].copy()
        goal_Q = _quat_wxyz(oMgoal[:3, :3])
        barriers = []
        collision: dict[str, Any] = {}
        if s.barrier_gain > 0.0:
            from pink.barriers import SelfCollisionBarrier

            collision_data = pin.GeometryData(self.collision_model)
            collision_data.enable_contact = True
            collision = {"collision_model": self.collision_model, "collision_data": collision_data}
            pairs = len(self.collision_model.collisionPairs)
            barriers.append(
                SelfCollisionBarrier(
                    n_collision_pairs=min(s.barrier_pairs, pairs) if s.barrier_pairs > 0 else pairs,
                    gain=s.barrier_gain,
                    safe_displacement_gain=s.safe_displacement_gain,
                    d_min=s.barrier_d_min,
                )
            )
        configuration = pink.Configuration(
            self.model, self.data, self.robot.to_pinocchio(np.asarray(q0, float)), **collision
        )
        frame_task = FrameTask(
            self.frame, position_cost=s.position_cost, orientation_cost=s.orientation_cost, lm_damping=s.lm_damping
        )
        frame_task.set_target(pin.SE3(oMgoal[:3, :3].copy(), goal_p.copy()))
        posture_task = PostureTask(cost=s.posture_cost)
        posture_task.set_target_from_configuration(configuration)
        tasks = [frame_task, posture_task]
        if s.damping_task_cost > 0.0:
            tasks.append(DampingTask(cost=s.damping_task_cost))

        path = [configuration.q.copy()]
        status, message = "max_iterations", f"goal not reached in {s.max_iterations} iterations"
        best, best_iteration = math.inf, 0
        e_p = e_r = math.nan
        for iteration in range(s.max_iterations + 1):
            oMtip = configuration.get_transform_frame_to_world(self.frame)
            e_p = float(np.linalg.norm(oMtip.translation - goal_p))
            e_r = _eq9(_quat_wxyz(oMtip.rotation), goal_Q)
            if e_p <= s.position_tolerance and e_r <= s.rotation_tolerance:
                status, message = "converged", f"reached the goal in {iteration} iterations"
                break
            if e_p + e_r < best - s.stall_improvement:
                best, best_iteration = e_p + e_r, iteration
            elif iteration - best_iteration >= s.stall_iterations:
                status = "stalled"
                message = f"no progress for {s.stall_iterations} iterations (e_p {e_p:.4g} m, φ {e_r:.4g})"
                break
            if iteration == s.max_iterations:
                break
            try:
                velocity = pink.solve_ik(
                    configuration, tasks, s.dt, solver=s.solver, barriers=barriers, safety_break=s.safety_break
                )
            except PinkError as err:  # NoSolutionFound, NotWithinConfigurationLimits
                status, message = "solver_error", f"{type(err).__name__} at iteration {iteration}: {err}"
                break
            configuration.integrate_inplace(velocity, s.dt)
            path.append(configuration.q.copy())
        elapsed = time.perf_counter() - started
        q_path = np.array([self.from_pinocchio(q) for q in path])
        continuous = self.nqs == 2
        if np.any(continuous):  # angles from atan2 wrap at ±π; the motion does not
            q_path[:, continuous] = np.unwrap(q_path[:, continuous], axis=0)
        return PinkResult(
            path=q_path,
            status=status,
            message=message,
            elapsed=elapsed,
            iterations=len(path) - 1,
            extra={"position_error": e_p, "rotation_error": e_r},
        )
