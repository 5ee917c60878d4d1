r"""Tasks: a sequence of poses the tip goes through, one screw segment per waypoint.

The report calls a task "a sequence of configurations in SE(3) that the robot must go
through" (Section 1). :func:`plan_task` plans it as segments: segment k is a
:func:`planner.plan.plan` from where segment k − 1 ended to waypoint k, along the screw path
between them, with every option of ``plan``. A segment that does not reach its waypoint stops
the task there; the segments planned so far (the failed one included: it stays inside the
limits, with bounded steps) are kept and :attr:`TaskPlan.fraction` says how much was done.

**Fraction done** (as MoveIt's ``computeCartesianPath`` reports it: the share of the
interpolated Cartesian path that was achieved). Each segment k is measured in the screw steps
the planner cuts it into,

.. math:: n_k = \max\big(L_k / \Delta p,\; \theta_k / \Delta\theta\big),

with L_k the length (m) of its tip's screw path and θ_k its rotation angle (rad), from
waypoint k − 1 (the start pose FK(q0) for k = 0) to waypoint k (:func:`planner.path.screw_length`),
and Δp, Δθ the plan's ``max_position_step`` and ``max_rotation_step`` (defaults 0.02 m and
0.08 rad). With f the first segment that failed and p_f ∈ [0, 1] its progress along its own
screw path (:attr:`planner.result.Plan.progress`),

.. math:: \text{fraction} = \frac{\sum_{k<f} n_k + p_f\, n_f}{\sum_k n_k}

(1 when every segment converged). In report mode, which has no ``progress``, p_f is the share
of the segment's screw steps no longer left between its best configuration and its waypoint.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import InvalidPoseError
from planner.io import parse_goal
from planner.path import screw_length
from planner.plan import Kinematics, PlanOptions, goal_errors, plan
from planner.result import Plan

__all__ = ["TaskPlan", "plan_task", "parse_waypoints", "segment_size"]


@dataclass(frozen=True)
class TaskPlan:
    """A planned task: the segments, their joined joint path, and how much of the task was done.

    Attributes:
        path: the joined joint path, shape (m+1, n), rad or m; ``path[0]`` is q0. Each segment's
            first configuration is its predecessor's last, kept once.
        poses: tip poses along ``path`` in the base frame, shape (m+1, 4, 4).
        segments: one :class:`~planner.result.Plan` per planned segment, in order; after a
            failure the failed segment is the last one.
        segment_starts: index into ``path`` of each segment's first configuration.
        waypoints: every waypoint of the task (planned or not), shape (k, 4, 4), base frame.
        status: ``"converged"`` when every waypoint was reached, else the failed segment's status.
        message: a sentence saying what happened (which segment failed and why).
        fraction: share of the task done, in [0, 1] (see the module docstring).
        segment_sizes: the weight n_k of each waypoint's segment in ``fraction`` (screw steps), (k,).
        joint_names: the n planned joints.
        elapsed: wall time of :func:`plan_task`, s.
    """

    path: np.ndarray
    poses: np.ndarray
    segments: tuple[Plan, ...]
    segment_starts: tuple[int, ...]
    waypoints: np.ndarray
    status: str
    message: str
    fraction: float
    segment_sizes: np.ndarray
    joint_names: tuple[str, ...]
    elapsed: float

    @property
    def converged(self) -> bool:
        """True when every waypoint was reached."""
        return self.status == "converged"

    @property
    def completed(self) -> int:
        """Number of segments that reached their waypoint."""
        return sum(seg.converged for seg in self.segments)

    @property
    def failed_segment(self) -> int | None:
        """Index of the segment that failed, or None."""
        return None if self.converged else len(self.segments) - 1

    @property
    def goal(self) -> np.ndarray:
        """The waypoint of the last planned segment (the failed one, or the task's last), (4, 4)."""
        return self.segments[-1].goal

    @property
    def iterations(self) -> int:
        """Steps in the joined path (m)."""
        return len(self.path) - 1

    @property
    def q_final(self) -> np.ndarray:
        """The last configuration, shape (n,)."""
        return self.path[-1]

    @property
    def position_error(self) -> float:
        """Final position error to :attr:`goal`, m (eq. 8)."""
        return self.segments[-1].position_error

    @property
    def rotation_error(self) -> float:
        """Final rotation error to :attr:`goal` (eq. 9)."""
        return self.segments[-1].rotation_error

    @property
    def max_joint_step(self) -> float:
        """Largest change of any joint between consecutive configurations, rad or m."""
        return float(np.max(np.abs(np.diff(self.path, axis=0)))) if len(self.path) > 1 else 0.0

    @property
    def completed_path(self) -> np.ndarray:
        """The joined path up to the last waypoint reached (``path[:1]`` if none was), (j+1, n)."""
        done = self.completed
        end = self.segment_starts[done] if done < len(self.segments) else len(self.path) - 1
        return self.path[: end + 1]

    def as_plan(self) -> Plan:
        """The task as one :class:`~planner.result.Plan` (for :func:`planner.save_plan`, replay, plots).

        The Plan has the joined ``path`` and ``poses``; its ``goal`` is :attr:`goal` and its
        per-step errors are to that goal; ``status``, ``message``, ``elapsed`` are the task's,
        ``progress`` is :attr:`fraction`, ``path_deviation`` the largest of the segments', and
        ``mode``/``options`` the first segment's; ``collision_checked`` when every segment was
        checked, then ``min_clearance``/``closest_pair`` the smallest segment's. ``extra["task"]`` records the task:
        ``waypoints`` (k, 4, 4), ``segment_starts``, ``segment_statuses``,
        ``segment_messages``, ``segment_sizes`` and ``fraction``.
        """
        e_p, e_r = goal_errors(self.poses, self.goal)
        first = self.segments[0]
        checked = all(seg.collision_checked for seg in self.segments)
        closest = min(self.segments, key=lambda seg: seg.min_clearance if checked else 0.0)
        return Plan(
            path=self.path,
            poses=self.poses,
            goal=self.goal,
            position_errors=e_p,
            rotation_errors=e_r,
            status=self.status,
            message=self.message,
            joint_names=self.joint_names,
            mode=first.mode,
            options=dict(first.options),
            elapsed=self.elapsed,
            path_deviation=max(seg.path_deviation for seg in self.segments),
            progress=self.fraction,
            blocked_joints=self.segments[-1].blocked_joints,
            best_index=int(np.argmin(e_p + e_r)),
            collision_checked=checked,
            min_clearance=closest.min_clearance if checked else float("nan"),
            closest_pair=closest.closest_pair if checked else (),
            extra={
                "task": {
                    "waypoints": np.array(self.waypoints),
                    "segment_starts": list(self.segment_starts),
                    "segment_statuses": [seg.status for seg in self.segments],
                    "segment_messages": [seg.message for seg in self.segments],
                    "segment_sizes": np.array(self.segment_sizes),
                    "fraction": self.fraction,
                }
            },
        )


def parse_waypoints(waypoints: Any) -> np.ndarray:
    """Waypoints as poses, shape (k, 4, 4).

    Args:
        waypoints: a non-empty sequence whose items are (4, 4) poses, 16 numbers (row-major)
            or 7 numbers ``x, y, z, qw, qx, qy, qz`` (m; quaternion real part first), in the
            base frame; or a (k, 4, 4) array. Each is checked by :func:`planner.io.parse_goal`.

    Raises:
        InvalidPoseError: an empty list, or an item that is not a rigid transform (the
            message names the item's index).
    """
    if isinstance(waypoints, np.ndarray) and waypoints.ndim == 2 and waypoints.shape == (4, 4):
        waypoints = [waypoints]
    if isinstance(waypoints, (str, bytes)) or not isinstance(waypoints, (Sequence, np.ndarray)):
        raise InvalidPoseError(
            f"waypoints must be a list of poses ((4, 4), 16 or 7 numbers each); got {type(waypoints).__name__}"
        )
    if len(waypoints) == 0:
        raise InvalidPoseError("waypoints is empty; a task needs at least one pose")
    out = []
    for k, item in enumerate(waypoints):
        try:
            out.append(parse_goal(item))
        except InvalidPoseError as err:
            raise InvalidPoseError(f"waypoint {k}: {err}") from err
    return np.array(out)


@dataclass(frozen=True)
class _StepSizes:
    """The pose step bounds a plan cuts its screw path with: Δp (m) and Δθ (rad)."""

    max_position_step: float
    max_rotation_step: float

    @classmethod
    def of(cls, seg: Plan) -> _StepSizes:
        """The bounds ``seg`` ran with (the defaults of :class:`~planner.plan.PlanOptions` if not recorded)."""
        defaults = PlanOptions()
        return cls(
            float(seg.options.get("max_position_step", defaults.max_position_step)),
            float(seg.options.get("max_rotation_step", defaults.max_rotation_step)),
        )


def segment_size(start: np.ndarray, goal: np.ndarray, steps: Any) -> float:
    """Screw steps of the segment from ``start`` to ``goal``: max(L / Δp, θ / Δθ) (module docstring).

    Args:
        start: the segment's start pose (4, 4), base frame.
        goal: its end pose (4, 4).
        steps: anything with ``max_position_step`` (m) and ``max_rotation_step`` (rad), e.g. a
            :class:`~planner.plan.PlanOptions`.
    """
    length, angle = screw_length(start, goal)
    return max(length / steps.max_position_step, angle / steps.max_rotation_step)


def plan_task(robot: Kinematics, q0: Any, waypoints: Any, **options: Any) -> TaskPlan:
    """Plan a task: from q0, through each waypoint in turn, along one screw segment each.

    Segment k is ``plan(robot, q_k, waypoints[k], **options)`` with q_0 = q0 and q_k the last
    configuration of segment k − 1. The first segment that does not converge stops the task.

    Args:
        robot: the kinematics (:class:`planner.Robot`, or ``planner.poe.PoeRobot``).
        q0: start configuration, shape (n,), rad or m.
        waypoints: the poses to go through, in order (see :func:`parse_waypoints`).
        **options: passed to every :func:`planner.plan.plan` call unchanged (``mode``,
            tolerances, step bounds, ...).

    Returns:
        A :class:`TaskPlan`.

    Raises:
        InvalidPoseError: a waypoint is not a rigid transform.
        InvalidOptionError, InvalidConfigurationError: as :func:`planner.plan.plan` raises them.
    """
    started = time.perf_counter()
    poses = parse_waypoints(waypoints)
    q = robot.check_configuration(q0)
    nominal_starts = [robot.fk(q), *poses[:-1]]
    segments: list[Plan] = []
    for goal in poses:
        seg = plan(robot, q, goal, **options)
        segments.append(seg)
        if not seg.converged:
            break
        q = seg.q_final
    steps = _StepSizes.of(segments[0])
    sizes = np.array([segment_size(a, b, steps) for a, b in zip(nominal_starts, poses, strict=True)])
    path = [segments[0].path] + [seg.path[1:] for seg in segments[1:]]
    tip = [segments[0].poses] + [seg.poses[1:] for seg in segments[1:]]
    starts = np.cumsum([0] + [len(seg.path) - 1 for seg in segments[:-1]])
    fraction, status, message = _outcome(segments, sizes, steps, len(poses))
    joined, joined_poses = np.concatenate(path), np.concatenate(tip)
    for array in (joined, joined_poses, poses, sizes):
        array.setflags(write=False)
    return TaskPlan(
        path=joined,
        poses=joined_poses,
        segments=tuple(segments),
        segment_starts=tuple(int(i) for i in starts),
        waypoints=poses,
        status=status,
        message=message,
        fraction=fraction,
        segment_sizes=sizes,
        joint_names=tuple(robot.joint_names),
        elapsed=time.perf_counter() - started,
    )


def _outcome(segments: list[Plan], sizes: np.ndarray, steps: _StepSizes, count: int) -> tuple[float, str, str]:
    """(fraction, status, message) of a task whose planned segments are ``segments``."""
    total = float(np.sum(sizes))
    last = segments[-1]
    if last.converged:
        return 1.0, "converged", f"reached all {count} waypoints in {sum(s.iterations for s in segments)} steps"
    f = len(segments) - 1
    progress = last.progress if math.isfinite(last.progress) else _remaining_progress(last, steps)
    done = float(np.sum(sizes[:f])) + float(np.clip(progress, 0.0, 1.0)) * float(sizes[f])
    fraction = done / total if total > 0.0 else 0.0
    message = (
        f"segment {f} (to waypoint {f} of {count}) did not reach its waypoint ({last.status}): {last.message}; "
        f"the task stops there, {f} of {count} waypoints reached, fraction done {fraction:.3f}"
    )
    return fraction, last.status, message


def _remaining_progress(seg: Plan, steps: _StepSizes) -> float:
    """Share of a segment's screw steps done, from what is left between its best configuration and its goal."""
    whole = segment_size(seg.poses[0], seg.goal, steps)
    if whole <= 0.0:
        return 1.0
    left = segment_size(seg.poses[seg.best_index], seg.goal, steps)
    return max(0.0, 1.0 - left / whole)
