"""Time parameterization: limits checked densely here, finite differences, rest at the ends, the tip on the path.

References: velocity limits read from the URDF by yourdfpy; positions, velocities and
accelerations checked at our own sample times (1 kHz, offset from the trajectory's samples);
velocities against central finite differences of positions and accelerations against finite
differences of velocities; the tip by Pinocchio's FK against the plan's joint polyline cut into
fine steps (brute-force nearest point); a lower bound on the duration from each joint's own
rest-to-rest minimum time.
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from planner import Robot
from planner.errors import InvalidOptionError, PlanFileError
from planner.limits import DEFAULT_ACCELERATION, joint_limits, read_joint_limits_yaml
from planner.plan import plan
from planner.result import Plan
from planner.task import plan_task
from planner.trajectory import TimingError, Trajectory, reference_duration, time_parameterize

pytest.importorskip("toppra")

sys.path.insert(0, str(Path(__file__).parent))
from timing_cases import DQ, Q0, reference_plan  # noqa: E402


@pytest.fixture(scope="module")
def baxter(baxter_left) -> Robot:
    return baxter_left


@pytest.fixture(scope="module")
def baxter_plan(baxter) -> Plan:
    return reference_plan(baxter)


@pytest.fixture(scope="module")
def traj(baxter, baxter_plan) -> Trajectory:
    return time_parameterize(baxter_plan, baxter, max_acceleration=2.0)


def _urdf_velocity(robot: Robot, urdf_joints) -> np.ndarray:
    joints = urdf_joints(robot.urdf_path)
    return np.array([joints[name].limit.velocity for name in robot.joint_names])


def _own_times(duration: float, offset: float = 3.7e-4) -> np.ndarray:
    """1 kHz sample times of our own, offset from the trajectory's samples, with both ends."""
    return np.concatenate([[0.0], np.arange(offset, duration, 1e-3), [duration]])


def _pin_tips(robot: Robot, configs: np.ndarray) -> np.ndarray:
    data = robot.model.createData()
    fid = robot.model.getFrameId(robot.tip)
    out = []
    for q in configs:
        pin.framesForwardKinematics(robot.model, data, np.asarray(q))
        out.append(data.oMf[fid].translation.copy())
    return np.array(out)


def _distance_to_polyline(points: np.ndarray, curve: np.ndarray) -> np.ndarray:
    a, b = curve[:-1], curve[1:]
    out = []
    for p in points:
        ab, ap = b - a, p - a
        u = np.clip(np.sum(ap * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-300), 0, 1)
        out.append(np.min(np.linalg.norm(ap - u[:, None] * ab, axis=1)))
    return np.array(out)


def _rest_to_rest_time(d: float, v: float, a: float) -> float:
    """Minimum time to move a distance d from rest to rest with |q̇| ≤ v, |q̈| ≤ a (bang-bang, trapezoid)."""
    return 2 * math.sqrt(d / a) if d <= v * v / a else d / v + v / a


def test_limits_hold_at_our_own_samples(baxter, baxter_plan, traj, urdf_joints):
    v = _urdf_velocity(baxter, urdf_joints)
    a = np.full(7, 2.0)
    np.testing.assert_allclose(traj.limits.velocity, v)
    assert traj.limits.velocity_source == ("urdf",) * 7 and traj.limits.acceleration_source == ("user",) * 7
    for offset in (0.0, 3.7e-4, 8.1e-4):
        q, qd, qdd = traj.sample(_own_times(traj.duration, offset))
        assert np.all(np.abs(qd) <= v * (1 + 1e-6)), np.max(np.abs(qd) / v)
        assert np.all(np.abs(qdd) <= a * (1 + 1e-6)), np.max(np.abs(qdd) / a)
        assert np.all(q >= baxter.lower - 1e-9) and np.all(q <= baxter.upper + 1e-9)
    # the limits are used, not merely respected: some joint gets close to its acceleration limit
    assert np.max(np.abs(traj.accelerations) / a) > 0.95
    # the stored arrays are samples of the same motion
    q, qd, qdd = traj.sample(traj.times)
    np.testing.assert_allclose(q, traj.positions, atol=1e-12)
    np.testing.assert_allclose(qd, traj.velocities, atol=1e-12)
    np.testing.assert_allclose(qdd, traj.accelerations, atol=1e-12)
    assert traj.check.passed and traj.check.peak_acceleration_ratio <= 1 + 1e-6


def test_finite_differences_agree(traj):
    t = np.linspace(0.01, traj.duration - 0.01, 400)
    h = 1e-5
    q_plus, qd_plus, _ = traj.sample(t + h)
    q_minus, qd_minus, _ = traj.sample(t - h)
    _, qd, qdd = traj.sample(t)
    np.testing.assert_allclose((q_plus - q_minus) / (2 * h), qd, atol=1e-6)
    # accelerations: the timing law's jerk is bounded (ramps of at least 1 ms), so the error is O(h · jerk)
    scale = np.max(np.abs(traj.accelerations))
    np.testing.assert_allclose((qd_plus - qd_minus) / (2 * h), qdd, atol=2e-2 * scale)
    # and over the stored 1 kHz samples, the velocity changes by the integral of the acceleration (trapezoid)
    dt = np.diff(traj.times)[:, None]
    integral = 0.5 * (traj.accelerations[1:] + traj.accelerations[:-1]) * dt
    np.testing.assert_allclose(np.diff(traj.velocities, axis=0), integral, atol=2e-3 * scale)


def test_starts_and_ends_at_rest_on_the_plan(baxter_plan, traj):
    for t, q_plan in ((0.0, baxter_plan.path[0]), (traj.duration, baxter_plan.path[-1])):
        q, qd, qdd = traj.sample(t)
        np.testing.assert_allclose(q, q_plan, atol=1e-12)
        np.testing.assert_allclose(qd, 0.0, atol=1e-12)
        np.testing.assert_allclose(qdd, 0.0, atol=1e-12)
    assert traj.times[0] == 0.0 and traj.times[-1] == traj.duration
    np.testing.assert_allclose(np.diff(traj.times)[:-1], 1e-3, atol=1e-12)


def test_tip_follows_the_planned_path(baxter, baxter_plan, traj):
    path = np.asarray(baxter_plan.path)
    fine = np.vstack([a + (b - a) * u for a, b in zip(path[:-1], path[1:]) for u in np.linspace(0, 1, 16)[:-1]])
    curve = _pin_tips(baxter, np.vstack([fine, path[-1:]]))
    q, _, _ = traj.sample(_own_times(traj.duration))
    dist = _distance_to_polyline(_pin_tips(baxter, q), curve)
    assert np.max(dist) <= 1e-3
    assert traj.check.tip_deviation == pytest.approx(np.max(dist), abs=1e-4)


def test_duration_is_near_the_time_optimum(baxter, baxter_plan, traj):
    v, a = traj.limits.velocity, traj.limits.acceleration
    net = np.abs(baxter_plan.path[-1] - baxter_plan.path[0])
    lower = max(_rest_to_rest_time(d, vi, ai) for d, vi, ai in zip(net, v, a))
    assert traj.duration >= lower
    assert traj.duration <= 1.05 * reference_duration(traj, density=64)


def test_scaling_and_default_limits(baxter, baxter_plan, traj):
    slow = time_parameterize(baxter_plan, baxter, max_acceleration=2.0, acceleration_scale=0.5, velocity_scale=0.5)
    np.testing.assert_allclose(slow.limits.acceleration, 1.0)
    np.testing.assert_allclose(slow.limits.velocity, 0.5 * traj.limits.velocity)
    assert slow.duration > traj.duration
    _, qd, qdd = slow.sample(_own_times(slow.duration))
    assert np.all(np.abs(qdd) <= 1.0 + 1e-6) and np.all(np.abs(qd) <= slow.limits.velocity * (1 + 1e-6))
    default = time_parameterize(baxter_plan, baxter)
    assert default.limits.acceleration_source == ("default",) * 7 and default.limits.uses_default_acceleration
    np.testing.assert_allclose(default.limits.acceleration, DEFAULT_ACCELERATION)
    assert "default" in default.limits.summary()


def test_sample_shapes_and_resample(traj):
    q, qd, qdd = traj.sample(0.5)
    assert q.shape == qd.shape == qdd.shape == (7,)
    q, _, _ = traj.sample([0.1, 0.2, 0.3])
    assert q.shape == (3, 7)
    coarse = traj.resample(100.0)
    np.testing.assert_allclose(np.diff(coarse.times)[:-1], 0.01, atol=1e-12)
    assert coarse.duration == traj.duration and coarse.check.passed
    q_ref, qd_ref, _ = traj.sample(coarse.times)
    np.testing.assert_allclose(coarse.positions, q_ref, atol=1e-12)
    np.testing.assert_allclose(coarse.velocities, qd_ref, atol=1e-12)


def test_quintic_interpolation_of_samples_is_exact_on_quintics():
    """A trajectory with samples only interpolates with quintics: exact for a quintic polynomial."""
    coeffs = np.array([[0.3, -1.2, 0.5, 0.8, -0.4, 0.1], [-0.2, 0.4, 1.1, -0.6, 0.2, -0.05]])  # x^0..x^5
    polys = [np.polynomial.Polynomial(c) for c in coeffs]
    times = np.array([0.0, 0.4, 1.1, 1.5, 2.0])
    values = [np.column_stack([p.deriv(k)(times) if k else p(times) for p in polys]) for k in range(3)]
    samples = Trajectory(times, *values, joint_names=("a", "b"))
    t = np.linspace(0, 2.0, 301)
    q, qd, qdd = samples.sample(t)
    np.testing.assert_allclose(q, np.column_stack([p(t) for p in polys]), atol=1e-12)
    np.testing.assert_allclose(qd, np.column_stack([p.deriv()(t) for p in polys]), atol=1e-11)
    np.testing.assert_allclose(qdd, np.column_stack([p.deriv(2)(t) for p in polys]), atol=1e-10)
    assert not samples.exact


def _corner_plan(robot: Robot) -> Plan:
    """A joint path with a right-angle corner: 12 steps along joint 1, then 12 along joint 3."""
    q0 = np.clip(Q0, robot.lower, robot.upper)
    legs = [q0 + np.outer(np.arange(13) * 0.04, np.eye(7)[1])]
    legs.append(legs[0][-1] + np.outer(np.arange(1, 13) * 0.04, np.eye(7)[3]))
    path = np.vstack(legs)
    return _joint_plan(robot, path)


def _joint_plan(robot: Robot, path: np.ndarray) -> Plan:
    """A Plan for a given joint path (poses from FK), as the planner would return it."""
    poses = np.array([robot.fk(q) for q in path])
    zeros = np.zeros(len(path))
    return Plan(
        path=path, poses=poses, goal=poses[-1], position_errors=zeros, rotation_errors=zeros, status="converged",
        message="a given path", joint_names=robot.joint_names, mode="default", options={}, elapsed=0.0,
    )  # fmt: skip


def test_a_joint_space_corner_is_passed_slowly_or_stopped_at(baxter):
    corner = _corner_plan(baxter)
    traj = time_parameterize(corner, baxter)
    refined, stops = traj.info["refined"], traj.info["corners"]
    assert (12 in refined and not stops) or stops == [12]
    # near the corner the motion slows: the speed there is a small share of the legs' peak speed
    q, qd, _ = traj.sample(_own_times(traj.duration))
    at_corner = int(np.argmin(np.linalg.norm(q - corner.path[12], axis=1)))
    speed = np.linalg.norm(qd, axis=1)
    assert speed[at_corner] < 0.2 * speed.max()
    # only the two legs' joints move
    off = np.delete(q - corner.path[0], [1, 3], axis=1)
    np.testing.assert_allclose(off, 0.0, atol=1e-12)
    assert traj.check.passed and traj.check.tip_deviation <= 1e-3


def test_a_reversal_in_joint_space(baxter):
    """Forth and back along one joint: the path's tangent vanishes at the turn; the arm stops there."""
    q0 = np.clip(Q0, baxter.lower, baxter.upper)
    out, back = np.arange(13) * 0.04, np.arange(11, 5, -1) * 0.04
    legs = np.vstack([q0 + np.outer(out, np.eye(7)[1]), q0 + np.outer(back, np.eye(7)[1])])
    traj = time_parameterize(_joint_plan(baxter, legs), baxter)
    q, qd, qdd = traj.sample(_own_times(traj.duration))
    turn = int(np.argmax(q[:, 1]))
    assert q[turn, 1] == pytest.approx(legs[12, 1], abs=2e-3) and abs(qd[turn, 1]) < 0.05
    assert traj.check.passed


def test_task_waypoints_passed_or_stopped_at(baxter):
    q0 = np.clip(Q0, baxter.lower, baxter.upper)
    targets = [baxter.fk(q0 + f * DQ) for f in (0.35, 0.7, 1.0)]
    task = plan_task(baxter, q0, targets)
    assert task.converged
    passing = time_parameterize(task, baxter)
    stopping = time_parameterize(task, baxter, stop_at_waypoints=True)
    assert len(stopping.stops) >= 2 and stopping.duration > passing.duration
    for start in task.segment_starts[1:]:
        hits = [t for t in stopping.stops if np.allclose(stopping.sample(t)[0], task.path[start], atol=1e-12)]
        assert len(hits) == 1
        assert np.allclose(stopping.sample(hits[0])[1], 0.0, atol=1e-12)
    # passing through: nowhere inside the trajectory is the arm at rest unless at a corner it stops at
    t = _own_times(passing.duration)[5:-5]
    speed = np.max(np.abs(passing.sample(t)[1]) / passing.limits.velocity, axis=1)
    near_stop = np.any(np.abs(t[:, None] - np.array(passing.stops or [-1.0])[None, :]) < 0.05, axis=1)
    assert np.all(speed[~near_stop] > 1e-3)
    assert passing.check.passed and stopping.check.passed


def test_continuous_joints(kinova):
    q0 = np.zeros(kinova.n) + 0.5
    q0 = np.clip(q0, kinova.lower, kinova.upper)
    goal = kinova.fk(q0 + 0.3)
    result = plan(kinova, q0, goal)
    traj = time_parameterize(result, kinova, max_acceleration=1.5)
    continuous = [i for i, t in enumerate(kinova.joint_types) if t == "continuous"]
    assert continuous and traj.check.passed
    np.testing.assert_allclose(traj.limits.velocity[continuous], kinova.model.velocityLimit[continuous])


def test_velocity_limits_agree_with_the_urdf(baxter, panda, ur5, kinova, urdf_joints):
    for robot in (baxter, panda, ur5, kinova):
        limits = joint_limits(robot)
        np.testing.assert_allclose(limits.velocity, _urdf_velocity(robot, urdf_joints))
        assert set(limits.velocity_source) == {"urdf"}


MOVEIT_YAML = """\
# joint_limits.yaml allows the dynamics properties specified in the URDF to be overwritten or augmented as needed
# Specific joint properties can be changed with the keys [max_position, min_position, max_velocity, max_acceleration]
# Joint limits can be turned off with [has_velocity_limits, has_acceleration_limits]
default_velocity_scaling_factor: 0.1
default_acceleration_scaling_factor: 0.1
joint_limits:
  left_e0:
    has_velocity_limits: true
    max_velocity: 1.0
    has_acceleration_limits: true
    max_acceleration: 1.0
  left_e1: {has_velocity_limits: true, max_velocity: 0.8, has_acceleration_limits: true, max_acceleration: 0.5}
  left_s0:
    has_velocity_limits: false
    max_velocity: 0
    has_acceleration_limits: true
    max_acceleration: 2
    has_jerk_limits: false
    max_jerk: 0
  left_s1:
    has_position_limits: true
    min_position: -2.147
    max_position: 1.047
  right_e0:
    has_velocity_limits: true
    max_velocity: 1.0
    has_acceleration_limits: true
    max_acceleration: 1.0
"""


def test_moveit_joint_limits_yaml(baxter, tmp_path):
    path = tmp_path / "joint_limits.yaml"
    path.write_text(MOVEIT_YAML)
    read = read_joint_limits_yaml(path)
    assert read.velocity == {"left_e0": 1.0, "left_e1": 0.8, "right_e0": 1.0}
    assert read.acceleration == {"left_e0": 1.0, "left_e1": 0.5, "left_s0": 2.0, "right_e0": 1.0}
    assert read.default_velocity_scaling_factor == 0.1
    limits = joint_limits(baxter, yaml_path=path)
    names = list(baxter.joint_names)
    assert limits.velocity[names.index("left_e1")] == 0.8 and limits.velocity_source[names.index("left_e1")] == "yaml"
    assert limits.velocity_source[names.index("left_s0")] == "urdf"  # has_velocity_limits: false
    assert limits.acceleration[names.index("left_s0")] == 2.0
    assert limits.acceleration_source[names.index("left_w0")] == "default"
    # an argument wins over the file
    assert set(joint_limits(baxter, max_acceleration=3.0, yaml_path=path).acceleration) == {3.0}


E0 = "joint_limits:\n  left_e0: "


@pytest.mark.parametrize(
    "text, match",
    [
        (
            "joint_limits:\n  left_e0: {has_velocity_limits: true}\n",
            "left_e0.*has_velocity_limits: true but no max_velocity",
        ),
        (
            "joint_limits:\n  left_e0: {has_acceleration_limits: true, max_acceleration: fast}\n",
            "max_acceleration = 'fast'",
        ),
        ("joint_limits:\n  left_e0: {has_acceleration_limits: true, max_acceleration: -1}\n", "max_acceleration = -1"),
        (
            "joint_limits:\n  left_e0: {has_velocity_limits: yes please, max_velocity: 1}\n",
            "has_velocity_limits = 'yes",
        ),
        ("joint_limits:\n  left_e0: 1.0\n", "left_e0.*must be a mapping"),
        ("limits:\n  left_e0: {}\n", "no 'joint_limits:' mapping"),
        ("joint_limits: {left_e0: [1, 2\n", "not valid YAML"),
        (
            "joint_limits:\n  head_pan: {has_velocity_limits: true, max_velocity: 1}\n",
            "names none of the planned joints",
        ),
    ],
)
def test_malformed_yaml_is_a_clear_error(baxter, tmp_path, text, match):
    path = tmp_path / "joint_limits.yaml"
    path.write_text(text)
    with pytest.raises(PlanFileError, match=match):
        joint_limits(baxter, yaml_path=path)


def test_bad_options_are_clear_errors(baxter, baxter_plan, panda):
    with pytest.raises(InvalidOptionError, match="max_acceleration must be positive.*left_s0 = -1"):
        time_parameterize(baxter_plan, baxter, max_acceleration=-1.0)
    with pytest.raises(InvalidOptionError, match="max_velocity has 3 values"):
        time_parameterize(baxter_plan, baxter, max_velocity=[1, 2, 3])
    with pytest.raises(InvalidOptionError, match="velocity_scale = 1.5"):
        time_parameterize(baxter_plan, baxter, velocity_scale=1.5)
    with pytest.raises(InvalidOptionError, match="rate_hz = 0"):
        time_parameterize(baxter_plan, baxter, rate_hz=0)
    with pytest.raises(InvalidOptionError, match="not the robot's planned joints"):
        time_parameterize(baxter_plan, panda)
    with pytest.raises(PlanFileError, match="cannot read joint limits file"):
        time_parameterize(baxter_plan, baxter, joint_limits_yaml="/nonexistent/joint_limits.yaml")


def test_an_impossible_tolerance_is_a_timing_error(baxter, baxter_plan):
    with pytest.raises(TimingError, match="strays .* mm from the planned tip path"):
        time_parameterize(baxter_plan, baxter, tip_tolerance=1e-7, max_rounds=2)


def test_a_plan_that_does_not_move(baxter):
    q0 = np.clip(Q0, baxter.lower, baxter.upper)
    still = plan(baxter, q0, baxter.fk(q0))
    traj = time_parameterize(still, baxter)
    assert traj.duration == 0.0 and traj.check.passed
    np.testing.assert_array_equal(traj.sample(0.0)[0], q0)


def test_resampled_trajectory_keeps_the_check_honest(traj):
    """A coarse resample of a trajectory read from samples only: the check measures what the interpolation does."""
    coarse = replace(traj.resample(20.0), _evaluate=None, _pieces=())
    again = coarse.resample(1000.0)
    assert again.check.peak_acceleration_ratio == pytest.approx(
        np.max(np.abs(coarse.sample(np.arange(0, coarse.duration, 1e-3))[2]) / traj.limits.acceleration), rel=1e-6
    )
