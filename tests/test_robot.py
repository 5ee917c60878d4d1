"""Tests of planner.robot.Robot against independent references.

References: yourdfpy's chain of URDF joint transforms (no Pinocchio) for FK and limits,
central finite differences of FK for the spatial Jacobian (twist from Ṫ T⁻¹, rows [v; ω]),
the adjoint formula of Murray–Li–Sastry (2.58) for a change of base frame.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import Robot
from planner.errors import InvalidConfigurationError, PlannerError, RobotError

ROBOTS = ["baxter_left", "baxter_right", "panda", "ur5", "kinova"]
LEFT = ("left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2")


def _cfg(robot: Robot, q) -> dict[str, float]:
    cfg = dict(robot.locked)
    cfg.update(zip(robot.joint_names, q, strict=True))
    return cfg


def _random_q(robot: Robot, rng: np.random.Generator, beyond: float = 0.0) -> np.ndarray:
    """Random q; ``beyond`` widens the range (FK must not care about limits)."""
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi) - beyond
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi) + beyond
    return rng.uniform(lo, hi)


# ---------------------------------------------------------------------------------------
# FK and Jacobian
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ROBOTS)
def test_fk_matches_urdf_chain(name, request, urdf_fk):
    robot = request.getfixturevalue(name)
    rng = np.random.default_rng(11)
    for _ in range(8):
        q = _random_q(robot, rng, beyond=0.3)
        expected = urdf_fk(robot.urdf_path, robot.tip, robot.base, _cfg(robot, q))
        np.testing.assert_allclose(robot.fk(q), expected, atol=1e-12)
        T, _ = robot.fk_jacobian(q)
        np.testing.assert_allclose(T, expected, atol=1e-12)


@pytest.mark.parametrize("name", ROBOTS)
def test_jacobian_matches_finite_differences(name, request, ref):
    robot = request.getfixturevalue(name)
    rng = np.random.default_rng(12)
    for _ in range(5):
        q = _random_q(robot, rng)
        J_fd = ref.fd_jacobian(robot.fk, q)
        J = robot.jacobian(q)
        assert J.shape == (6, robot.n)
        np.testing.assert_allclose(J, J_fd, atol=1e-8)
        np.testing.assert_allclose(robot.fk_jacobian(q)[1], J_fd, atol=1e-8)


def test_jacobian_matches_pinocchio_integrate_perturbation(panda):
    """Pink-style check: a small tangent step δ changes the pose by exp6(J δ) (spatial, left)."""
    import pinocchio as pin

    rng = np.random.default_rng(13)
    q = _random_q(panda, rng)
    J = panda.jacobian(q)
    T = panda.fk(q)
    h = 1e-6
    for _ in range(3):
        delta = rng.normal(size=panda.n)
        q_pin = pin.integrate(panda.model, panda.to_pinocchio(q), h * delta)
        pin.framesForwardKinematics(panda.model, panda.data, q_pin)
        T_next = panda.data.oMf[panda.tip_frame_id].homogeneous  # panda base is the root frame
        twist = pin.log6(pin.SE3(T_next @ np.linalg.inv(T))).vector / h
        np.testing.assert_allclose(twist, J @ delta, atol=1e-5)


def test_kinova_continuous_joints_wrap(kinova, urdf_fk):
    assert kinova.joint_types.count("continuous") == 3
    rng = np.random.default_rng(14)
    q = _random_q(kinova, rng)
    shifted = q.copy()
    for i, jtype in enumerate(kinova.joint_types):
        if jtype == "continuous":
            shifted[i] += 2 * math.pi * (1 if i % 2 else -1)
    np.testing.assert_allclose(kinova.fk(shifted), kinova.fk(q), atol=1e-12)
    # one angle per continuous joint, also for angles beyond ±π
    assert kinova.to_pinocchio(q).shape == (9,)
    np.testing.assert_allclose(kinova.fk(shifted), urdf_fk(kinova.urdf_path, kinova.tip, kinova.base,
                                                           _cfg(kinova, shifted)), atol=1e-12)
    assert kinova.within_limits(shifted) == kinova.within_limits(q)


def test_full_configuration_reproduces_fk(kinova, baxter_left):
    import pinocchio as pin

    rng = np.random.default_rng(15)
    for robot in (kinova, baxter_left):
        q = _random_q(robot, rng)
        q_full = robot.full_configuration(q)
        data = robot.full_model.createData()
        pin.framesForwardKinematics(robot.full_model, data, q_full)
        fid = robot.full_model.getFrameId(robot.tip)
        np.testing.assert_allclose(data.oMf[fid].homogeneous, robot.fk(q), atol=1e-12)  # base = root here


# ---------------------------------------------------------------------------------------
# Base frame, joint subsets, locked joints
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("base", ["torso", "left_arm_mount"])
def test_other_base_frame(base, baxter_left, urdf_fk, ref):
    robot = Robot.from_example("baxter", base=base)
    assert robot.base == base
    assert robot.joint_names == LEFT
    rng = np.random.default_rng(16)
    T_world_base = urdf_fk(robot.urdf_path, base, "base", {})
    for _ in range(4):
        q = _random_q(robot, rng)
        world = baxter_left.fk(q)
        np.testing.assert_allclose(robot.fk(q), np.linalg.inv(T_world_base) @ world, atol=1e-12)
        np.testing.assert_allclose(robot.fk(q), urdf_fk(robot.urdf_path, robot.tip, base, _cfg(robot, q)),
                                   atol=1e-12)
        J = robot.jacobian(q)
        np.testing.assert_allclose(J, ref.fd_jacobian(robot.fk, q), atol=1e-8)
        np.testing.assert_allclose(J, ref.adjoint(np.linalg.inv(T_world_base)) @ baxter_left.jacobian(q),
                                   atol=1e-12)
        # the tip-point Jacobian [ṗ; ω]: ṗ by finite differences of the tip position, ω as above
        T, J_tip = robot.fk_tip_jacobian(q)
        np.testing.assert_allclose(T, robot.fk(q), atol=1e-15)
        p_of = lambda x: robot.fk(x)[:3, 3]  # noqa: E731
        dp = np.column_stack([(p_of(q + h) - p_of(q - h)) / 2e-6 for h in 1e-6 * np.eye(robot.n)])
        np.testing.assert_allclose(J_tip[:3], dp, atol=1e-8)
        np.testing.assert_allclose(J_tip[3:], J[3:], atol=1e-12)


def test_joint_subset_and_locked_values(urdf_fk, ref):
    locked = {"left_s0": 0.3, "left_w1": -0.5, "head_pan": 0.7}
    robot = Robot.from_example("baxter", joints=["left_e1", "left_s1"], locked=locked)
    assert robot.joint_names == ("left_s1", "left_e1")  # base-to-tip order, whatever was given
    assert robot.n == 2 and robot.nq == 2
    for name, value in locked.items():
        assert robot.locked[name] == pytest.approx(value)
    assert robot.locked["left_e0"] == 0.0
    rng = np.random.default_rng(17)
    for _ in range(4):
        q = _random_q(robot, rng)
        cfg = {"left_s0": 0.3, "left_w1": -0.5, "head_pan": 0.7, "left_s1": q[0], "left_e1": q[1]}
        np.testing.assert_allclose(robot.fk(q), urdf_fk(robot.urdf_path, robot.tip, robot.base, cfg), atol=1e-12)
        np.testing.assert_allclose(robot.jacobian(q), ref.fd_jacobian(robot.fk, q), atol=1e-8)
    # the locked value moves the tip (and an off-chain lock does not)
    other = Robot.from_example("baxter", joints=["left_e1", "left_s1"], locked={"head_pan": -1.0})
    assert np.linalg.norm(other.fk([0.1, 0.2])[:3, 3] - robot.fk([0.1, 0.2])[:3, 3]) > 0.05
    same_arm = Robot.from_example("baxter", joints=["left_e1", "left_s1"], locked={"left_s0": 0.3, "left_w1": -0.5})
    np.testing.assert_allclose(same_arm.fk([0.1, 0.2]), robot.fk([0.1, 0.2]), atol=1e-12)


def test_single_joint_jacobian_shape(ref):
    robot = Robot.from_example("baxter", joints=["left_s0"])
    J = robot.jacobian([0.2])
    assert J.shape == (6, 1)
    np.testing.assert_allclose(J, ref.fd_jacobian(robot.fk, np.array([0.2])), atol=1e-8)


# ---------------------------------------------------------------------------------------
# Joint names and limits
# ---------------------------------------------------------------------------------------


def test_baxter_joint_names(baxter_left, baxter_right):
    assert baxter_left.joint_names == LEFT
    assert baxter_right.joint_names == tuple(n.replace("left", "right") for n in LEFT)
    assert baxter_left.tip == "left_gripper" and baxter_right.tip == "right_gripper"
    assert baxter_left.joint_types == ("revolute",) * 7


@pytest.mark.parametrize("name", ROBOTS)
def test_limits_equal_urdf(name, request, urdf_joints):
    robot = request.getfixturevalue(name)
    joints = urdf_joints(robot.urdf_path)
    assert robot.lower.shape == robot.upper.shape == (robot.n,)
    for i, jname in enumerate(robot.joint_names):
        joint = joints[jname]
        assert robot.joint_types[i] == joint.type
        if joint.type == "continuous":
            assert robot.lower[i] == -np.inf and robot.upper[i] == np.inf
        else:
            assert robot.lower[i] == pytest.approx(joint.limit.lower, abs=1e-12)
            assert robot.upper[i] == pytest.approx(joint.limit.upper, abs=1e-12)


def test_random_configuration_and_neutral(kinova, panda, urdf_joints):
    rng = np.random.default_rng(18)
    for robot in (kinova, panda):
        qs = np.array([robot.random_configuration(rng, margin=0.1) for _ in range(200)])
        lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
        hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
        span = hi - lo
        assert np.all(qs >= lo + 0.1 * span) and np.all(qs <= hi - 0.1 * span)
        assert all(robot.within_limits(q) for q in qs)
        neutral = robot.neutral()
        assert robot.within_limits(neutral)
        # Zero, or the URDF limit nearest zero when zero is outside the range (limits read by yourdfpy).
        joints = urdf_joints(robot.urdf_path)
        for name, value in zip(robot.joint_names, neutral, strict=True):
            limit = joints[name].limit
            if joints[name].type == "continuous" or limit.lower <= 0.0 <= limit.upper:
                assert value == 0.0, name
            else:
                assert value == (limit.lower if limit.lower > 0.0 else limit.upper), name
    assert not panda.within_limits(panda.upper + 1e-3)


# ---------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------


def test_unknown_example_robot():
    with pytest.raises(RobotError, match=r"unknown example robot 'no_such_bot'.*`planner robots`.*baxter.*panda"):
        Robot.from_example("no_such_bot")
    with pytest.raises(RobotError, match=r"unknown example robot 'pandaa'; did you mean 'panda'"):
        Robot.from_example("pandaa")


def test_unknown_frame():
    """A typo gets the closest names; no close name gets the count and where to list them, not 114 names."""
    with pytest.raises(RobotError, match=r"frame 'left_griper' not found.*did you mean 'left_gripper'"):
        Robot.from_example("baxter", tip="left_griper")
    with pytest.raises(RobotError, match=r"frame 'no_such_frame' not found.*planner info --robot baxter --frames"):
        Robot.from_example("baxter", tip="no_such_frame")
    with pytest.raises(RobotError, match=r"base link 'torsoo' not found.*did you mean 'torso'"):
        Robot.from_example("baxter", base="torsoo")


def test_base_not_above_tip():
    with pytest.raises(RobotError, match=r"'left_gripper' is not below link 'right_arm_mount'"):
        Robot.from_example("baxter", base="right_arm_mount")
    with pytest.raises(RobotError, match="no movable joint"):
        Robot.from_example("baxter", base="left_wrist")


def test_joints_not_on_chain():
    with pytest.raises(RobotError, match=r"right_s0.*not movable joints on the chain.*left_s0"):
        Robot.from_example("baxter", joints=["left_s0", "right_s0"])
    with pytest.raises(RobotError, match="twice"):
        Robot.from_example("baxter", joints=["left_s0", "left_s0"])
    with pytest.raises(RobotError, match=r"locked joint 'elbow' not found"):
        Robot.from_example("baxter", locked={"elbow": 0.1})
    with pytest.raises(RobotError, match=r"'left_s1' is planned"):
        Robot.from_example("baxter", locked={"left_s1": 0.1})


def test_bad_configurations(baxter_left):
    with pytest.raises(InvalidConfigurationError, match=r"shape \(6,\); expected \(7,\).*left_s0"):
        baxter_left.check_configuration(np.zeros(6))
    with pytest.raises(InvalidConfigurationError, match="non-finite"):
        baxter_left.check_configuration([0.0, np.nan, 0, 0, 0, 0, 0])
    with pytest.raises(InvalidConfigurationError, match="not a list of numbers"):
        baxter_left.check_configuration(["a"] * 7)
    np.testing.assert_array_equal(baxter_left.check_configuration([1] * 7), np.ones(7))


def test_unreadable_urdf(tmp_path):
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'><joint ")
    with pytest.raises(RobotError, match="broken.urdf"):
        Robot.from_urdf(broken, tip="a")
    with pytest.raises(RobotError, match="does not exist"):
        Robot.from_urdf(tmp_path / "missing.urdf", tip="a")


def test_minimal_urdf_file(tmp_path, urdf_fk, ref):
    """A hand-written 2-link URDF: FK is the textbook planar arm."""
    text = """<?xml version="1.0"?>
<robot name="planar">
  <link name="base"/><link name="l1"/><link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="tip"/>
    <origin xyz="0.5 0 0"/><axis xyz="0 0 1"/><limit lower="-1" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="j3" type="fixed"><parent link="tip"/><child link="tool"/><origin xyz="0.3 0 0"/></joint>
  <link name="tool"/>
</robot>
"""
    path = tmp_path / "planar.urdf"
    path.write_text(text)
    robot = Robot.from_urdf(path, tip="tool")
    assert robot.joint_names == ("j1", "j2") and robot.base == "base"
    np.testing.assert_allclose(robot.lower, [-2, -1])
    np.testing.assert_allclose(robot.upper, [2, 1.5])
    a, b = 0.4, -0.7
    T = robot.fk([a, b])
    planar = [0.5 * np.cos(a) + 0.3 * np.cos(a + b), 0.5 * np.sin(a) + 0.3 * np.sin(a + b), 0.0]
    np.testing.assert_allclose(T[:3, 3], planar, atol=1e-12)
    np.testing.assert_allclose(T, urdf_fk(path, "tool", "base", {"j1": a, "j2": b}), atol=1e-12)
    np.testing.assert_allclose(robot.jacobian([a, b]), ref.fd_jacobian(robot.fk, np.array([a, b])), atol=1e-8)


def test_errors_are_planner_errors():
    for cls in (RobotError, InvalidConfigurationError):
        assert issubclass(cls, PlannerError)
    with pytest.raises(PlannerError):
        Robot.from_example("no_such_bot")
    with pytest.raises(PlannerError):
        Robot.from_example("baxter").check_configuration([0.0])


def test_kinematics_reject_bad_configurations(baxter_left):
    """fk, jacobian and fk_jacobian check q like plan() does: the library's own error, not
    Pinocchio's C++ message, and never a silent NaN pose."""
    for call in (baxter_left.fk, baxter_left.jacobian, baxter_left.fk_jacobian):
        with pytest.raises(InvalidConfigurationError, match=r"shape \(3,\); expected \(7,\)"):
            call([0.0] * 3)
        with pytest.raises(InvalidConfigurationError, match="non-finite"):
            call([np.nan] * 7)
        with pytest.raises(InvalidConfigurationError, match="not a list of numbers"):
            call("abc")
