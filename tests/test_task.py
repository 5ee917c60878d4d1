"""Tasks of several waypoints: joined paths, stopping at a failed segment, the fraction done.

References: the reached poses are checked with Pinocchio's forward kinematics called here;
the fraction's segment sizes are recomputed from Pinocchio's log6/exp6 (the screw path's
tip curve sampled densely, its rotation angle from the twist), not from planner.path.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from planner import Robot, load_plan, save_plan
from planner.errors import InvalidPoseError
from planner.plan import plan
from planner.task import TaskPlan, parse_waypoints, plan_task

Q0 = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])
QS = [
    np.array([0.2, -0.45, 0.1, 0.9, 0.1, 1.0, 0.2]),
    np.array([0.35, -0.3, 0.0, 1.1, -0.1, 0.8, 0.4]),
    np.array([0.1, -0.5, -0.2, 1.0, 0.2, 1.1, 0.0]),
]


@pytest.fixture(scope="module")
def baxter() -> Robot:
    return Robot.from_example("baxter")


def _pin_tip(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Tip pose by Pinocchio directly (the reduced Baxter model: one coordinate per joint, base = world)."""
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
    return data.oMf[model.getFrameId(robot.tip)].homogeneous


def _screw_steps(a: np.ndarray, b: np.ndarray, dp: float = 0.02, dtheta: float = 0.08) -> float:
    """max(L/Δp, θ/Δθ) from Pinocchio: L the length of the tip's screw curve, θ the rotation angle."""
    twist = pin.log6(pin.SE3(np.linalg.inv(a) @ b)).vector
    points = np.array([(a @ pin.exp6(s * twist).homogeneous)[:3, 3] for s in np.linspace(0, 1, 2001)])
    length = np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1))
    return max(length / dp, np.linalg.norm(twist[3:]) / dtheta)


@pytest.fixture(scope="module")
def waypoints(baxter) -> list[np.ndarray]:
    return [_pin_tip(baxter, q) for q in QS]


@pytest.fixture(scope="module")
def task(baxter, waypoints) -> TaskPlan:
    return plan_task(baxter, Q0, waypoints)


def test_three_waypoints_are_reached_in_order(baxter, waypoints, task):
    assert task.converged and task.fraction == 1.0 and task.completed == 3
    assert len(task.segments) == 3 and task.failed_segment is None
    # joined without duplicates: each segment's first configuration is its predecessor's last, kept once
    assert len(task.path) == 1 + sum(seg.iterations for seg in task.segments)
    assert task.segment_starts[0] == 0
    for k, seg in enumerate(task.segments):
        start = task.segment_starts[k]
        np.testing.assert_array_equal(task.path[start : start + len(seg.path)], seg.path)
        if k:
            np.testing.assert_array_equal(seg.path[0], task.segments[k - 1].path[-1])
    assert not np.any(np.all(np.diff(task.path, axis=0) == 0.0, axis=1)), "a configuration is repeated"
    # each segment ends at its waypoint (Pinocchio's FK, the planner's 1 mm / 1e-3 tolerances)
    ends = [*task.segment_starts[1:], len(task.path) - 1]
    for end, goal in zip(ends, waypoints, strict=True):
        T = _pin_tip(baxter, task.path[end])
        assert np.linalg.norm(T[:3, 3] - goal[:3, 3]) <= 1e-3
        angle = np.linalg.norm(pin.log3(goal[:3, :3].T @ T[:3, :3]))
        assert 2 * np.sin(angle / 4) <= 1e-3  # eq. (9)
    for q, T in zip(task.path[:: max(1, len(task.path) // 25)], task.poses[:: max(1, len(task.path) // 25)]):
        np.testing.assert_allclose(T, _pin_tip(baxter, q), atol=1e-12)
    assert baxter.within_limits(task.path.min(axis=0)) and baxter.within_limits(task.path.max(axis=0))
    assert task.max_joint_step <= 0.05 + 1e-12
    np.testing.assert_array_equal(task.q_final, task.path[-1])
    np.testing.assert_allclose(task.waypoints, np.array(waypoints), atol=1e-12)
    np.testing.assert_array_equal(task.completed_path, task.path)


def test_segments_are_the_plans_of_each_leg(baxter, waypoints, task):
    """Segment k is plan() from where segment k - 1 ended (options passed through unchanged)."""
    q = Q0
    for seg, goal in zip(task.segments, task.waypoints, strict=True):
        again = plan(baxter, q, goal)
        np.testing.assert_array_equal(again.path, seg.path)
        q = again.q_final
    fast = plan_task(baxter, Q0, waypoints[:1], max_joint_step=0.02)
    assert fast.segments[0].options["max_joint_step"] == 0.02 and fast.max_joint_step <= 0.02 + 1e-12


def test_seven_number_waypoints_give_the_same_task(baxter, waypoints, task):
    seven = []
    for T in waypoints:
        quat = pin.Quaternion(T[:3, :3])
        seven.append([*T[:3, 3], quat.w, quat.x, quat.y, quat.z])
    again = plan_task(baxter, Q0, seven)
    np.testing.assert_allclose(again.waypoints, np.array(waypoints), atol=1e-12)
    assert again.converged and len(again.path) == len(task.path)


def test_unreachable_middle_waypoint_stops_the_task_with_its_fraction(baxter, waypoints):
    far = waypoints[0].copy()
    far[:3, 3] += [0.0, 1.5, 0.0]  # 1.5 m beyond the first waypoint: out of the arm's reach
    result = plan_task(baxter, Q0, [waypoints[0], far, waypoints[2]])
    assert not result.converged and result.status == result.segments[-1].status != "converged"
    assert len(result.segments) == 2 and result.completed == 1 and result.failed_segment == 1
    assert "segment 1" in result.message and result.status in result.message
    # fraction = (n0 + p1 n1) / (n0 + n1 + n2), the sizes from Pinocchio, p1 the failed segment's progress
    start = _pin_tip(baxter, Q0)
    n = [_screw_steps(start, waypoints[0]), _screw_steps(waypoints[0], far), _screw_steps(far, waypoints[2])]
    np.testing.assert_allclose(result.segment_sizes, n, rtol=1e-3)
    failed = result.segments[1]
    # 1.5 m away is decided unreachable before any step (planner.reach): no progress, no step taken
    assert failed.status == "unreachable" and np.isnan(failed.progress) and len(failed.path) == 1
    p1 = 0.0
    assert result.fraction == pytest.approx((n[0] + p1 * n[1]) / sum(n), rel=1e-3)
    assert result.fraction < (n[0] + n[1]) / sum(n)
    # what was done stays usable: the first leg reaches its waypoint, the failed leg stays in the limits
    done = result.completed_path
    assert len(done) == result.segment_starts[1] + 1
    assert np.linalg.norm(_pin_tip(baxter, done[-1])[:3, 3] - waypoints[0][:3, 3]) <= 1e-3
    assert baxter.within_limits(result.path.min(axis=0)) and baxter.within_limits(result.path.max(axis=0))


def test_report_mode_fraction_uses_what_is_left(baxter, waypoints):
    """Report mode has no progress: p is the share of the segment's steps no longer left at its best pose."""
    far = waypoints[0].copy()
    far[:3, 3] += [0.0, 1.5, 0.0]
    result = plan_task(baxter, Q0, [far], mode="report", max_iterations=30)
    seg = result.segments[0]
    assert not result.converged and np.isnan(seg.progress)
    best = _pin_tip(baxter, seg.path[seg.best_index])
    start = _pin_tip(baxter, Q0)
    expected = max(0.0, 1.0 - _screw_steps(best, far) / _screw_steps(start, far))
    assert result.fraction == pytest.approx(expected, rel=1e-3, abs=1e-6)


def test_task_as_plan_saves_and_loads(baxter, waypoints, task, tmp_path):
    as_plan = task.as_plan()
    np.testing.assert_array_equal(as_plan.path, task.path)
    np.testing.assert_allclose(as_plan.goal, waypoints[-1], atol=1e-12)
    errors = np.linalg.norm(task.poses[:, :3, 3] - waypoints[-1][:3, 3], axis=1)
    np.testing.assert_allclose(as_plan.position_errors, errors, atol=1e-15)
    assert as_plan.progress == task.fraction and as_plan.status == "converged"
    out = save_plan(as_plan, tmp_path / "task.json", robot=baxter)
    loaded, spec = load_plan(out)
    record = loaded.extra["task"]
    assert record["segment_starts"] == list(task.segment_starts)
    np.testing.assert_allclose(record["waypoints"], np.array(waypoints))
    assert record["segment_statuses"] == ["converged"] * 3 and spec["example"] == "baxter"


def test_bad_waypoints_are_clear_errors(baxter):
    with pytest.raises(InvalidPoseError, match="empty"):
        plan_task(baxter, Q0, [])
    with pytest.raises(InvalidPoseError, match="waypoint 1: goal has 5 numbers"):
        parse_waypoints([np.eye(4), [1, 2, 3, 4, 5]])
    with pytest.raises(InvalidPoseError, match="waypoint 0"):
        plan_task(baxter, Q0, [np.full((4, 4), np.nan)])
    with pytest.raises(InvalidPoseError, match="list of poses"):
        parse_waypoints("0,0,0,1,0,0,0")
