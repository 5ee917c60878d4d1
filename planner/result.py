"""The planner's result: :class:`Plan`, a frozen value with the path and its diagnostics."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Plan", "STATUSES"]

#: Every way a plan can end, with what it means.
STATUSES: dict[str, str] = {
    "converged": "the tip reached the goal within both tolerances",
    "max_iterations": "the iteration bound (or the time bound) was reached before the goal",
    "joint_limit": "joints pinned at their limits block the path to the goal",
    "singular": "the Jacobian became singular (J Jᵀ not invertible) and no step could be taken",
    "stalled": "the error stopped decreasing: the goal is out of reach from here",
    "numerical_failure": "a NaN or infinite value appeared in the step",
    "unreachable": "the goal is beyond the chain's reach (decided before any iteration; see planner.reach)",
    "collision": "every way on found would bring two bodies closer than collision_margin (the pair is named)",
}


@dataclass(frozen=True)
class Plan:
    """A planned joint path and how it ended.

    Attributes:
        path: joint configurations, shape (m+1, n), rad or m; ``path[0]`` is q0.
        poses: tip poses along the path in the base frame, shape (m+1, 4, 4).
        goal: the goal pose ``oMgoal``, shape (4, 4).
        position_errors: ‖p(t) − p_goal‖ along the path (report eq. 8), shape (m+1,), m.
        rotation_errors: φ(Q(t), Q_goal) along the path (report eq. 9), shape (m+1,).
        status: one of :data:`STATUSES`.
        message: a sentence explaining the status (which joints blocked, ...).
        joint_names: the n planned joints.
        mode: the step rule used (``"report"`` or ``"default"``).
        options: the options the planner ran with.
        elapsed: wall time of the planning loop, s.
        path_deviation: largest distance (m) from a tip position to the ideal screw path
            (nan when not computed).
        progress: fraction s ∈ [0, 1] of the screw path the forward pass reached (default
            mode; nan in report mode, which does not follow a precomputed path).
        blocked_joints: names of joints at a limit when the plan stopped on one.
        best_index: index into ``path`` of the configuration closest to the goal.
        collision_checked: whether collisions were checked (self-collision and/or a scene);
            False for a robot without collision geometry, or with both checks off.
        min_clearance: the smallest distance (m) between any two checked bodies over the
            path's configurations (exact, by coal; nan when not checked). Between consecutive
            configurations the planner certified at least ``collision_margin``.
        closest_pair: the two bodies (link or obstacle names) at ``min_clearance``.
        extra: other diagnostics, by name.
    """

    path: np.ndarray
    poses: np.ndarray
    goal: np.ndarray
    position_errors: np.ndarray
    rotation_errors: np.ndarray
    status: str
    message: str
    joint_names: tuple[str, ...]
    mode: str
    options: dict[str, Any]
    elapsed: float
    path_deviation: float = float("nan")
    progress: float = float("nan")
    blocked_joints: tuple[str, ...] = ()
    best_index: int = -1
    collision_checked: bool = False
    min_clearance: float = float("nan")
    closest_pair: tuple[str, str] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        """True when the goal was reached within both tolerances."""
        return self.status == "converged"

    @property
    def iterations(self) -> int:
        """Number of steps taken (m)."""
        return len(self.path) - 1

    @property
    def q_final(self) -> np.ndarray:
        """The last configuration, shape (n,)."""
        return self.path[-1]

    @property
    def position_error(self) -> float:
        """Final position error, m."""
        return float(self.position_errors[-1])

    @property
    def rotation_error(self) -> float:
        """Final rotation error φ (report eq. 9), dimensionless in [0, √2]."""
        return float(self.rotation_errors[-1])

    @property
    def max_joint_step(self) -> float:
        """Largest change of any joint between consecutive configurations, rad or m."""
        if len(self.path) < 2:
            return 0.0
        return float(np.max(np.abs(np.diff(self.path, axis=0))))
