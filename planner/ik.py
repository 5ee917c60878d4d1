"""Inverse kinematics for one goal pose: a configuration inside the joint limits.

The planner uses it when the screw path is blocked, to find a goal configuration to track
the path backward from. Damped least squares (Levenberg–Marquardt damping) with an active
set of joints held at their limits, from a bounded list of seeds.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import eigenpy
import numpy as np
import pinocchio as pin

from planner.robot import tip_jacobian

__all__ = ["IkResult", "ik_iteration", "solve_ik", "tip_error", "tip_jacobian", "tip_kinematics"]

_MIN_DAMPING2 = 1e-4  # (0.01)²: the floor of λ² far from the goal (m², rad²)


def tip_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """[Δp; Δθ] from pose ``current`` to ``target`` (4x4, base frame).

    Δp = p_target − p_current (m); Δθ = log(R_target R_currentᵀ), the rotation vector (rad)
    that turns the current orientation into the target one, expressed in the base frame.
    """
    out = np.empty(6)
    out[:3] = target[:3, 3] - current[:3, 3]
    out[3:] = pin.log3(target[:3, :3] @ current[:3, :3].T)
    return out


def tip_kinematics(robot) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """``q ↦ (pose (4, 4), tip-point Jacobian (6, n))`` for ``robot``, rows [ṗ; ω], base frame.

    The robot's own ``fk_tip_jacobian`` when it has one (one Pinocchio call; a
    :class:`planner.Robot`'s, without the checks of q: the planner's q is always a finite
    float (n,) array), else
    ``fk_jacobian`` followed by :func:`tip_jacobian` (any duck-typed kinematics).
    """
    direct = getattr(robot, "_fk_tip_jacobian_unchecked", None) or getattr(robot, "fk_tip_jacobian", None)
    if direct is not None:
        return direct

    def from_spatial(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        T, J = robot.fk_jacobian(q)
        return T, tip_jacobian(J, T[:3, 3])

    return from_spatial


def ik_iteration(
    T: np.ndarray,
    J: np.ndarray,
    goal: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    held: np.ndarray,
    lam2: float,
    max_joint_step: float,
    min_damping2: float = _MIN_DAMPING2,
) -> tuple[float, float, np.ndarray, np.ndarray, float]:
    """One iteration of :func:`solve_ik` at q (n,) with pose T (4, 4) and tip-point Jacobian J (6, n).

    The errors to the goal and the damped least-squares step that follows (see
    :func:`solve_ik`): ``held`` (bool (n,)) are the joints held at a limit, ``lam2`` the
    damping λ² (m², rad²), ``min_damping2`` the floor of λ² far from the goal.

    Returns:
        ``(e_p (m), e_r (rad), q_next (n,), held_next (n,), λ²_next)``; with non-finite errors,
        q, held and lam2 unchanged.
    """
    err = tip_error(goal, T)
    ex, ey, ez, rx, ry, rz = err.tolist()
    e_p, e_r = math.sqrt(ex * ex + ey * ey + ez * ez), math.sqrt(rx * rx + ry * ry + rz * rz)
    cost = e_p + e_r
    if not math.isfinite(cost):
        return e_p, e_r, q, held, lam2
    if held.any():  # release the joints that the error pulls back inside
        pull = J.T @ err
        held = held & (((q <= lower) & (pull < 0.0)) | ((q >= upper) & (pull > 0.0)))
        J = J * ~held
    A = J @ J.T
    A.flat[:: A.shape[0] + 1] += max(lam2, min(min_damping2, 0.01 * cost * cost)) + 1e-12
    dq = J.T @ eigenpy.LLT(A).solve(err).reshape(len(A))  # (A ≻ 0: damped; Eigen without numpy.linalg's wrappers)
    largest = max(map(abs, dq.tolist()))  # (finite: the errors are)
    if largest > 2.0 * max_joint_step:
        lam2 = min(4.0 * lam2, 1.0)
    elif largest < max_joint_step:
        lam2 = max(0.25 * lam2, 1e-10)
    if largest > max_joint_step:
        dq *= max_joint_step / largest
    q_next = q + dq
    out = (q_next < lower) | (q_next > upper)
    if out.any():  # stop at the limit and hold the joint there from the next iteration
        q_next = np.minimum(np.maximum(q_next, lower), upper)
        held = held | out
    return e_p, e_r, q_next, held, lam2


@dataclass(frozen=True)
class IkResult:
    """Outcome of :func:`solve_ik`.

    Attributes:
        q: best configuration found, shape (n,), inside the limits.
        found: True when ``q`` is within the tolerances.
        position_error: ‖p(q) − p_goal‖, m.
        rotation_error: rotation angle from R(q) to R_goal, rad.
        iterations: total iterations over all seeds.
    """

    q: np.ndarray
    found: bool
    position_error: float
    rotation_error: float
    iterations: int


def solve_ik(
    robot,
    goal: np.ndarray,
    seeds: Iterable[np.ndarray],
    position_tolerance: float = 1e-5,
    rotation_tolerance: float = 1e-5,
    iterations_per_seed: int = 150,
    max_joint_step: float = 0.3,
    stall_iterations: int = 10,
    damping: float = 0.3,
    accept: Callable[[np.ndarray], bool] | None = None,
    step: Callable[..., tuple[float, float, np.ndarray, np.ndarray, float]] | None = None,
) -> IkResult:
    """Find q inside the limits with FK(q) = goal, trying each seed in turn.

    Each iteration is one damped least-squares (Levenberg–Marquardt) step on the tip error
    e = [Δp; Δθ] (:func:`tip_error`): Δq = J_fᵀ (J_f J_fᵀ + λ²I)⁻¹ e, scaled so that no joint
    moves more than ``max_joint_step``. The damping adapts like a trust region: λ starts at
    ``damping`` for each seed, grows 2× when the step came out over twice the bound (the
    linear model asks for far more than one step can do: a more damped, gradient-like
    direction spreads the motion over the joints) and halves when it came out within the
    bound, so the last steps are Gauss–Newton (quadratic convergence). It never goes below
    min(0.01, 0.1 (‖Δp‖ + ‖Δθ‖)), which keeps J_f J_fᵀ + λ²I well conditioned at singularities.

    Joint limits by an active set kept from one iteration to the next: a joint whose step
    would cross its limit stops at the limit and is *held* there (its column of J, J_f, is
    zeroed so that the other joints take over its share of the task); a held joint is
    released as soon as the error gradient Jᵀe pulls it back inside. One 6×6 solve per
    iteration, none of the clamp-and-solve-again rounds of :func:`planner.step.limited_step`.

    Args:
        robot: kinematics (fk_tip_jacobian or fk_jacobian, lower, upper).
        goal: goal pose (4, 4), base frame.
        seeds: start configurations (n,), tried in order; a finite iterable bounds the work.
        position_tolerance: m.
        rotation_tolerance: rad.
        iterations_per_seed: bound on DLS iterations from each seed.
        max_joint_step: bound on each iteration's joint step, rad or m.
        stall_iterations: a seed is dropped after this many iterations without 1 % progress
            (after 2 when it stalls within 0.05 rad of where an earlier seed got stuck; a seed
            equal to an earlier one is skipped).
        damping: initial damping λ of each seed (m, rad).
        accept: a test a solution must also pass (the planner's: collision-free with the
            margin); a solution it refuses ends that seed like a failed descent.
        step: the implementation of one iteration, with the signature of :func:`ik_iteration`
            (the default; ``planner.accel.Ops.ik_iteration``).

    Returns:
        The first configuration within tolerance, or the best one seen.
    """
    lower = np.array(robot.lower, dtype=float)  # (writable copies: the compiled step takes no read-only arrays)
    upper = np.array(robot.upper, dtype=float)
    kinematics = tip_kinematics(robot)
    step = step or ik_iteration
    goal = np.asarray(goal, dtype=float)
    lam_start2 = damping * damping
    best: tuple[np.ndarray, float, float] | None = None
    best_cost = math.inf
    total = 0
    tried: list[np.ndarray] = []
    failed = np.empty((0, len(lower)))  # where the seeds tried so far got stuck, one row each
    for seed in seeds:
        q = np.minimum(np.maximum(np.asarray(seed, dtype=float), lower), upper)
        if not np.all(np.isfinite(q)):
            continue  # a NaN seed: nothing to descend from
        if any(float(np.abs(q - f).max()) <= 1e-12 for f in tried):
            continue  # the same start again: the same (failed) descent
        tried.append(q)
        held = np.zeros(len(q), dtype=bool)  # joints held at a limit
        seed_best, seed_best_at = math.inf, 0
        lam2 = lam_start2
        for iteration in range(iterations_per_seed):
            T, J = kinematics(q)
            e_p, e_r, q_next, held_next, lam2_next = step(
                T, J, goal, q, lower, upper, held, lam2, max_joint_step, _MIN_DAMPING2
            )
            cost = e_p + e_r
            if not math.isfinite(cost):
                break  # NaN kinematics: give up this seed
            if cost < best_cost:
                best, best_cost = (q, e_p, e_r), cost
            if e_p <= position_tolerance and e_r <= rotation_tolerance:
                if accept is None or accept(q):
                    return IkResult(q, True, e_p, e_r, total)
                break  # at the goal but refused: next seed
            if cost < 0.99 * seed_best:
                seed_best, seed_best_at = cost, iteration
            elif iteration - seed_best_at >= stall_iterations:
                break  # no 1 % progress: a local minimum or a limit; next seed
            elif iteration - seed_best_at >= 2 and len(failed) and float(np.abs(failed - q).max(axis=1).min()) < 0.05:
                break  # stalling where an earlier seed got stuck
            total += 1
            q, held, lam2 = q_next, held_next, lam2_next
        failed = np.vstack((failed, q))
    if best is None:
        if not tried:
            raise ValueError("solve_ik needs at least one seed (with finite coordinates)")
        return IkResult(tried[0], False, math.inf, math.inf, total)  # NaN kinematics from every seed
    return IkResult(best[0], False, best[1], best[2], total)
