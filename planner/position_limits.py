"""The joint position limits as a part of the default step: room to each limit, the pull toward the middle, whole turns.

The step itself (:func:`planner.step.limited_step`) clamps a joint at its limit and solves
again for the others; this module holds what the planning loop needs around that, for one
robot and one set of options:

* the *room* to each limit, ``lower − q`` and ``upper − q`` (≤ 0 and ≥ 0 inside the limits);
* the null-space velocity that keeps a redundant arm away from its limits, toward the middle
  of each finite range (a gradient of Σ (q_i − q_mid,i)² / half_range_i², Liégeois 1977);
* the joints whose range spans more than a turn: for a revolute joint q and q ± 2π give the same
  pose, so a configuration can be moved by whole turns (:meth:`PositionLimits.turns`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["PositionLimits"]


@dataclass(frozen=True)
class PositionLimits:
    """The joint limits of one robot, as the default planning loop uses them.

    Attributes:
        lower, upper: limits, shape (n,), rad or m (±inf for continuous joints).
        middle: the middle of each finite range (0 for infinite ones), (n,).
        pull_coefficient: ``c`` of the null-space velocity ``c ⊙ (q − middle)`` (n,), or None
            for no pull (arms with at most 6 joints, or a zero gain).
        period: 2π for revolute joints whose range spans more than a turn, else 0, (n,).
    """

    lower: np.ndarray
    upper: np.ndarray
    middle: np.ndarray
    pull_coefficient: np.ndarray | None
    period: np.ndarray

    @classmethod
    def of(
        cls,
        lower: np.ndarray,
        upper: np.ndarray,
        joint_types: Sequence[str],
        null_space_gain: float,
        max_joint_step: float,
    ) -> PositionLimits:
        """The limits of a robot with these limits (n,) and joint types, and the pull's gain.

        The pull is ``q̇₀ = −k (q − q_mid) / half_range²`` per step, k = null_space_gain ·
        max_joint_step (rad or m), on arms with more than six joints (redundant for a 6-D task).
        """
        lower = np.asarray(lower, dtype=float)
        upper = np.asarray(upper, dtype=float)
        finite = np.isfinite(lower) & np.isfinite(upper)
        lo, hi = np.where(finite, lower, -1.0), np.where(finite, upper, 1.0)
        middle = np.where(finite, 0.5 * (lo + hi), 0.0)
        inv_half2 = np.where(finite, 1.0 / np.maximum(0.5 * (hi - lo), 1e-9) ** 2, 0.0)
        gain = null_space_gain * max_joint_step if len(lower) > 6 else 0.0
        turnable = np.array([t != "prismatic" for t in joint_types]) & (upper - lower > 2.0 * np.pi + 1e-9)
        return cls(lower, upper, middle, -gain * inv_half2 if gain else None, np.where(turnable, 2.0 * np.pi, 0.0))

    def clip(self, q: np.ndarray) -> np.ndarray:
        """The configuration q (n,) clipped into the limits."""
        return np.minimum(np.maximum(q, self.lower), self.upper)

    def pull(self, q: np.ndarray) -> np.ndarray | None:
        """The null-space velocity toward the middle of the ranges at q (n,), or None without a pull."""
        return None if self.pull_coefficient is None else self.pull_coefficient * (q - self.middle)

    def unwound(self, q: np.ndarray, joint: int) -> np.ndarray | None:
        """The configuration q with ``joint`` moved a turn back toward the middle of its range, or None.

        None when the joint has no turn to spare (its range spans less than a turn beyond q).
        """
        if self.period[joint] <= 0.0:
            return None
        out = q.copy()
        out[joint] -= math.copysign(self.period[joint], q[joint] - self.middle[joint])
        return out if self.lower[joint] <= out[joint] <= self.upper[joint] else None

    def turns(self, configs: np.ndarray, difference: np.ndarray) -> np.ndarray:
        """Whole turns per joint (rad) that bring ``difference`` (..., n) nearest zero.

        The turns are added to all of ``configs`` (k, n) and keep each of them inside the limits.
        """
        if not np.any(self.period):
            return np.zeros_like(difference)
        period = np.where(self.period > 0.0, self.period, 1.0)
        fewest = np.ceil((self.lower - configs.min(axis=0)) / period - 1e-12)
        most = np.floor((self.upper - configs.max(axis=0)) / period + 1e-12)
        return np.where(self.period > 0.0, np.clip(np.round(difference / period), fewest, most) * period, 0.0)
