"""Inverse kinematics for one goal pose: a configuration inside the joint limits.

The planner uses it when the screw path is blocked, to find a goal configuration it can
reach by a straight line in joint space. Damped least squares with the limit-saturating step
of :func:`planner.step.limited_step`, from a bounded list of seeds.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from planner.robot import tip_jacobian
from planner.step import limited_step

__all__ = ["IkResult", "solve_ik", "tip_error", "tip_jacobian", "tip_kinematics"]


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

    The robot's own ``fk_tip_jacobian`` when it has one (one Pinocchio call), else
    ``fk_jacobian`` followed by :func:`tip_jacobian` (any duck-typed kinematics).
    """
    direct = getattr(robot, "fk_tip_jacobian", None)
    if direct is not None:
        return direct

    def from_spatial(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        T, J = robot.fk_jacobian(q)
        return T, tip_jacobian(J, T[:3, 3])

    return from_spatial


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
) -> IkResult:
    """Find q inside the limits with FK(q) = goal, trying each seed in turn.

    Args:
        robot: kinematics (fk_tip_jacobian or fk_jacobian, lower, upper).
        goal: goal pose (4, 4), base frame.
        seeds: start configurations (n,), tried in order; a finite iterable bounds the work.
        position_tolerance: m.
        rotation_tolerance: rad.
        iterations_per_seed: bound on DLS iterations from each seed.
        max_joint_step: bound on each iteration's joint step, rad or m.
        stall_iterations: a seed is dropped after this many iterations without 1 % progress.

    Returns:
        The first configuration within tolerance, or the best one seen.
    """
    lower = np.asarray(robot.lower, dtype=float)
    upper = np.asarray(robot.upper, dtype=float)
    kinematics = tip_kinematics(robot)
    best = None
    total = 0
    for seed in seeds:
        q = np.clip(np.asarray(seed, dtype=float), lower, upper)
        seed_best, seed_best_at = np.inf, 0
        for iteration in range(iterations_per_seed):
            T, J = kinematics(q)
            err = tip_error(goal, T)
            e_p, e_r = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
            if best is None or e_p + e_r < best[1] + best[2]:
                best = (q.copy(), e_p, e_r)
            if e_p <= position_tolerance and e_r <= rotation_tolerance:
                return IkResult(q, True, e_p, e_r, total)
            if e_p + e_r < 0.99 * seed_best:
                seed_best, seed_best_at = e_p + e_r, iteration
            elif iteration - seed_best_at >= stall_iterations:
                break  # no 1 % progress: a local minimum or a limit; next seed
            total += 1
            step = limited_step(J, err, lower - q, upper - q, max_joint_step)
            q = np.clip(q + step.dq, lower, upper)
    if best is None:
        raise ValueError("solve_ik needs at least one seed")
    return IkResult(best[0], False, best[1], best[2], total)
