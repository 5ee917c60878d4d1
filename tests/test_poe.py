"""POE kinematics (planner.poe) against independent references.

References: Pinocchio (planner.Robot and pin.exp6), the URDF read with yourdfpy, central finite
differences, the closed-form SCARA kinematics of Murray–Li–Sastry Example 3.1, and the numbers
printed in the report (Section 4.1).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from planner.errors import InvalidConfigurationError, PlannerError, RobotError
from planner.poe import (
    BAXTER_LEFT_JOINTS,
    REPORT_BAXTER_AXES,
    REPORT_BAXTER_AXIS_1_AS_PRINTED,
    PoeRobot,
    adjoint,
    body_jacobian,
    exp_twist,
    forward_kinematics,
    hat,
    joint_twist,
    joint_twists,
    report_baxter,
    spatial_jacobian,
    urdf_joint_axes,
)
from planner.robot import Robot

PRISMATIC_URDF = Path(__file__).resolve().parents[1] / "urdf" / "prismatic_arm.urdf"

# Printed in the report, Section 4.1: the rotation of FK(π/3) (all seven joints at π/3).
REPORT_FK_PI3_ROTATION = np.array(
    [[-0.4881, -0.8727, -0.0163], [-0.1422, 0.0979, -0.9850], [0.8611, -0.4784, -0.1719]]
)

ROBOTS = {
    "baxter_left": lambda: Robot.from_example("baxter"),
    "baxter_right": lambda: Robot.from_example("baxter", tip="right_gripper"),
    "panda": lambda: Robot.from_example("panda"),
    "ur5": lambda: Robot.from_example("ur5"),
    "kinova": lambda: Robot.from_example("kinova"),
    "xarm7": lambda: Robot.from_example("xarm7"),
    "prismatic_arm": lambda: Robot.from_urdf(PRISMATIC_URDF, tip="tool"),
    # a base that is not the URDF root, and chains with locked joints between planned ones
    "baxter_mount": lambda: Robot.from_example("baxter", base="left_arm_mount"),
    "panda_locked": lambda: Robot.from_example(
        "panda",
        joints=["panda_joint1", "panda_joint2", "panda_joint4", "panda_joint5", "panda_joint7"],
        locked={"panda_joint3": 0.7, "panda_joint6": 1.2},
    ),
    "prismatic_locked": lambda: Robot.from_urdf(
        PRISMATIC_URDF, tip="tool", joints=["j1_base_yaw", "j3_shoulder", "j5_wrist_pitch", "j6_wrist_roll"],
        locked={"j2_lift": 0.1, "j4_telescope": 0.2},
    ),
}


@pytest.fixture(scope="module")
def robots() -> dict[str, Robot]:
    return {name: make() for name, make in ROBOTS.items()}


@pytest.fixture(scope="module")
def twins(robots) -> dict[str, PoeRobot]:
    return {name: PoeRobot.from_robot(robot) for name, robot in robots.items()}


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.linalg.norm(pin.log3(Ra.T @ Rb)))


def spatial_fd(fk, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Spatial Jacobian by central differences: column i = (dg/dθ_i · g⁻¹)^∨, [v; ω]."""
    g = fk(q)
    ginv = np.linalg.inv(g)
    cols = []
    for i in range(len(q)):
        dq = np.zeros(len(q))
        dq[i] = h
        dg = (fk(q + dq) - fk(q - dq)) / (2 * h)
        X = dg @ ginv
        cols.append(np.concatenate([X[:3, 3], [X[2, 1], X[0, 2], X[1, 0]]]))
    return np.array(cols).T


def body_fd(fk, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Body Jacobian by central differences: column i = (g⁻¹ · dg/dθ_i)^∨, [v; ω]."""
    g = fk(q)
    ginv = np.linalg.inv(g)
    cols = []
    for i in range(len(q)):
        dq = np.zeros(len(q))
        dq[i] = h
        X = ginv @ ((fk(q + dq) - fk(q - dq)) / (2 * h))
        cols.append(np.concatenate([X[:3, 3], [X[2, 1], X[0, 2], X[1, 0]]]))
    return np.array(cols).T


# ---------------------------------------------------------------------------- against Pinocchio
@pytest.mark.parametrize("name", list(ROBOTS))
def test_poe_twin_matches_pinocchio(robots, twins, name):
    robot, poe = robots[name], twins[name]
    rng = np.random.default_rng(7)
    worst = np.zeros(4)
    for _ in range(60):
        q = robot.random_configuration(rng)
        T_pin, J_pin = robot.fk_jacobian(q)
        T_poe, J_poe = poe.fk_jacobian(q)
        worst = np.maximum(
            worst,
            [
                np.abs(T_poe[:3, 3] - T_pin[:3, 3]).max(),
                rotation_angle(T_poe[:3, :3], T_pin[:3, :3]),
                np.abs(J_poe - J_pin).max(),
                max(np.abs(poe.fk(q) - T_pin).max(), np.abs(poe.jacobian(q) - J_pin).max()),
            ],
        )
    assert np.all(worst <= 1e-10), worst


@pytest.mark.parametrize("name", ["panda", "kinova", "prismatic_arm"])
def test_body_jacobian_matches_pinocchio_local(robots, twins, name):
    robot, poe = robots[name], twins[name]
    rng = np.random.default_rng(11)
    for _ in range(20):
        q = robot.random_configuration(rng)
        q_pin = robot.to_pinocchio(q)
        J_local = pin.computeFrameJacobian(robot.model, robot.data, q_pin, robot.tip_frame_id, pin.LOCAL)
        np.testing.assert_allclose(poe.body_jacobian(q), J_local, atol=1e-10)


@pytest.mark.parametrize("name", list(ROBOTS))
def test_screws_from_jacobian_equal_screws_from_urdf(robots, twins, name):
    """Pinocchio's Jacobian at q = 0 and the URDF's own origins and axes give the same twists."""
    robot, poe = robots[name], twins[name]
    axes, points = urdf_joint_axes(robot)
    np.testing.assert_allclose(joint_twists(axes, points, robot.joint_types), poe.twists, atol=1e-12)
    np.testing.assert_allclose(poe.axes, axes, atol=1e-12)
    np.testing.assert_allclose(poe.gst0, robot.fk(np.zeros(robot.n)), atol=0)


@pytest.mark.parametrize("name", ["baxter_left", "prismatic_arm"])
def test_points_lie_on_the_urdf_axes(robots, twins, name):
    axes, origins = urdf_joint_axes(robots[name])
    poe = twins[name]
    rev = np.array([t != "prismatic" for t in poe.joint_types])
    offset = poe.points[rev] - origins[rev]
    np.testing.assert_allclose(np.cross(offset, axes[rev]), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(poe.points[rev] * axes[rev], axis=1), 0.0, atol=1e-12)  # closest to origin


def test_twin_copies_the_interface(robots, twins):
    robot, poe = robots["prismatic_arm"], twins["prismatic_arm"]
    assert poe.joint_names == robot.joint_names
    assert poe.joint_types == ("revolute", "prismatic", "revolute", "prismatic", "revolute", "continuous")
    assert poe.n == poe.nq == robot.n == 6
    assert poe.source is robot
    np.testing.assert_array_equal(poe.lower, robot.lower)
    np.testing.assert_array_equal(poe.upper, robot.upper)
    np.testing.assert_array_equal(poe.neutral(), robot.neutral())
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = poe.random_configuration(rng, margin=0.1)
        assert poe.within_limits(q) and robot.within_limits(q)
    q = poe.neutral()
    q[1] = poe.upper[1] + 0.01  # the lift, 1 cm past its top
    assert not poe.within_limits(q) and not robot.within_limits(q)
    # prismatic joints: ω = 0, and their axes are the URDF's directions
    assert np.all(poe.twists[[1, 3], 3:] == 0.0)
    np.testing.assert_array_equal(np.isnan(poe.points[:, 0]), [False, True, False, True, False, False])


# ---------------------------------------------------------------------------- finite differences
@pytest.mark.parametrize("name", ["prismatic_arm", "baxter_left", "kinova"])
def test_jacobians_by_finite_differences(robots, twins, name):
    robot, poe = robots[name], twins[name]
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = robot.random_configuration(rng)
        np.testing.assert_allclose(poe.jacobian(q), spatial_fd(poe.fk, q), atol=1e-7)
        np.testing.assert_allclose(poe.body_jacobian(q), body_fd(poe.fk, q), atol=1e-7)


def test_free_functions_on_general_screws_by_finite_differences():
    """Twists with |ω| ≠ 1 and non-zero pitch, a prismatic twist, and a rotated gst0."""
    rng = np.random.default_rng(5)
    twists = np.array(
        [
            [0.3, -0.2, 0.5, 0.0, 0.0, 2.0],  # |ω| = 2 and pitch
            [0.0, 0.6, 0.8, 0.0, 0.0, 0.0],  # prismatic
            [0.1, 0.4, -0.3, 0.5, -0.5, 0.1],  # unaligned, pitch
            [-0.2, 0.0, 0.7, 0.0, 1.0, 0.0],
        ]
    )
    gst0 = pin.SE3(pin.exp3(np.array([0.3, -0.2, 0.5])), np.array([0.4, 0.1, 0.2])).homogeneous
    fk = lambda th: forward_kinematics(gst0, twists, th)  # noqa: E731
    for _ in range(5):
        th = rng.uniform(-2, 2, 4)
        np.testing.assert_allclose(spatial_jacobian(twists, th), spatial_fd(fk, th), atol=1e-7)
        np.testing.assert_allclose(body_jacobian(gst0, twists, th), body_fd(fk, th), atol=1e-7)
        # and the product itself, against Pinocchio's exp6 of each twist
        expected = np.eye(4)
        for xi, t in zip(twists, th, strict=True):
            expected = expected @ pin.exp6(pin.Motion(xi[:3] * t, xi[3:] * t)).homogeneous
        np.testing.assert_allclose(fk(th), expected @ gst0, atol=1e-12)


@pytest.mark.parametrize(
    "xi", [[0.3, -0.2, 0.5, 0.0, 0.0, 1.0], [1.0, 2.0, 3.0, 0.0, 0.0, 0.0], [0.1, 0.4, -0.3, 0.5, -0.5, 0.1]]
)
@pytest.mark.parametrize("theta", [0.0, 1e-9, 0.7, -2.5, math.pi])
def test_exp_twist_matches_exp6(xi, theta):
    xi = np.array(xi)
    expected = pin.exp6(pin.Motion(xi[:3] * theta, xi[3:] * theta)).homogeneous
    np.testing.assert_allclose(exp_twist(xi, theta), expected, atol=1e-14)


def test_adjoint_maps_twists_between_frames():
    g = pin.SE3(pin.exp3(np.array([0.2, -0.5, 0.4])), np.array([0.3, -0.1, 0.8]))
    xi = np.array([0.1, 0.2, -0.3, 0.4, -0.6, 0.2])
    np.testing.assert_allclose(adjoint(g.homogeneous) @ xi, g.act(pin.Motion(xi)).vector, atol=1e-14)
    np.testing.assert_allclose(hat([1.0, 2.0, 3.0]) @ [0.5, -1.0, 2.0], np.cross([1.0, 2.0, 3.0], [0.5, -1.0, 2.0]))


def test_scara_closed_form():
    """MLS Example 3.1 (SCARA, RRRP): the POE map equals the textbook's closed form."""
    l0, l1, l2 = 0.4, 0.35, 0.25
    z = [0.0, 0.0, 1.0]
    poe = PoeRobot.from_axes(
        [z, z, z, z],
        [[0, 0, 0], [0, l1, 0], [0, l1 + l2, 0], None],
        ["revolute", "revolute", "revolute", "prismatic"],
        np.array([[1, 0, 0, 0], [0, 1, 0, l1 + l2], [0, 0, 1, l0], [0, 0, 0, 1.0]]),
    )
    rng = np.random.default_rng(1)
    for _ in range(10):
        t1, t2, t3, t4 = rng.uniform(-2, 2, 4)
        c, s = math.cos(t1 + t2 + t3), math.sin(t1 + t2 + t3)
        expected = np.array(
            [
                [c, -s, 0, -l1 * math.sin(t1) - l2 * math.sin(t1 + t2)],
                [s, c, 0, l1 * math.cos(t1) + l2 * math.cos(t1 + t2)],
                [0, 0, 1, l0 + t4],
                [0, 0, 0, 1],
            ]
        )
        np.testing.assert_allclose(poe.fk([t1, t2, t3, t4]), expected, atol=1e-14)
        # MLS eq. 3.56 lists the SCARA spatial Jacobian; its last column is [0, 0, 1; 0].
        np.testing.assert_allclose(poe.jacobian([t1, t2, t3, t4])[:, 3], [0, 0, 1, 0, 0, 0], atol=1e-15)


# ---------------------------------------------------------------------------- the report's Baxter
def test_report_axes_equal_urdf_axes(robots):
    axes, _ = urdf_joint_axes(robots["baxter_left"])
    # The URDF writes π/4 and π/2 with 4 to 11 digits (e.g. rpy "0 0 0.7854"), hence ~1.3e-6.
    np.testing.assert_allclose(axes, REPORT_BAXTER_AXES, atol=2e-6)
    # ω₁ as printed in the report is not the URDF's first axis: the slip NOTES.md describes.
    assert np.linalg.norm(axes[0] - REPORT_BAXTER_AXIS_1_AS_PRINTED) > 1.0


def test_report_fk_pi3_rotation_matches_the_printed_matrix(robots):
    report = report_baxter(robots["baxter_left"])
    R = report.fk(np.full(7, math.pi / 3))[:3, :3]
    np.testing.assert_array_equal(np.round(R, 4), REPORT_FK_PI3_ROTATION)
    # The same from the URDF side, with the report's tool orientation: R_urdf(θ) · R_urdf(0)ᵀ.
    robot = robots["baxter_left"]
    R_urdf = robot.fk(np.full(7, math.pi / 3))[:3, :3] @ robot.fk(np.zeros(7))[:3, :3].T
    np.testing.assert_array_equal(np.round(R_urdf, 4), REPORT_FK_PI3_ROTATION)
    # With ω₁ as printed the rotation does not come out.
    printed = REPORT_BAXTER_AXES.copy()
    printed[0] = REPORT_BAXTER_AXIS_1_AS_PRINTED
    R_printed = report_baxter(robot, axes=printed).fk(np.full(7, math.pi / 3))[:3, :3]
    assert np.abs(R_printed - REPORT_FK_PI3_ROTATION).max() > 0.1


def test_report_model_is_the_urdf_up_to_the_tool_orientation(robots):
    robot = robots["baxter_left"]
    report = report_baxter(robot)
    assert report.joint_names == BAXTER_LEFT_JOINTS and report.source is robot
    np.testing.assert_array_equal(report.gst0[:3, :3], np.eye(3))
    R0 = robot.fk(np.zeros(7))[:3, :3]
    rng = np.random.default_rng(2)
    for _ in range(20):
        q = robot.random_configuration(rng)
        T_rep, T_urdf = report.fk(q), robot.fk(q)
        np.testing.assert_allclose(T_rep[:3, 3], T_urdf[:3, 3], atol=2e-5)
        np.testing.assert_allclose(T_rep[:3, :3], T_urdf[:3, :3] @ R0.T, atol=2e-5)


def test_report_baxter_needs_the_left_arm(robots):
    with pytest.raises(RobotError, match="left arm"):
        report_baxter(robots["baxter_right"])


# ---------------------------------------------------------------------------- one planner, two backends
@pytest.mark.parametrize("name", ["panda", "prismatic_arm"])
@pytest.mark.parametrize("mode", ["default", "report"])
def test_same_plan_on_both_backends(robots, twins, name, mode):
    from planner.plan import plan

    robot, poe = robots[name], twins[name]
    rng = np.random.default_rng(21)
    q0 = robot.random_configuration(rng, margin=0.2)
    goal = robot.fk(robot.random_configuration(rng, margin=0.2))
    a = plan(robot, q0, goal, mode=mode, max_iterations=400)
    b = plan(poe, q0, goal, mode=mode, max_iterations=400)
    assert a.status == b.status
    assert a.path.shape == b.path.shape
    np.testing.assert_allclose(b.path, a.path, atol=1e-8)


# ---------------------------------------------------------------------------- bad inputs
def test_zero_axis_is_rejected():
    with pytest.raises(RobotError, match="zero"):
        joint_twist([0, 0, 0], [0, 0, 0], "revolute")
    with pytest.raises(RobotError, match="joint 1: axis .* is zero"):
        joint_twists([[0, 0, 1], [0, 0, 0]], [[0, 0, 0], None], ["revolute", "prismatic"])
    with pytest.raises(RobotError, match="twist 0 .* is zero"):
        PoeRobot(np.zeros((1, 6)), np.eye(4))


def test_mismatched_lengths_are_rejected():
    with pytest.raises(RobotError, match="mismatched lengths: 2 axes, 1 points and 2 joint types"):
        joint_twists([[0, 0, 1], [0, 1, 0]], [[0, 0, 0]], ["revolute", "revolute"])
    with pytest.raises(RobotError, match="mismatched lengths: 2 twists and 3 joint types"):
        PoeRobot(np.eye(6)[:2], np.eye(4), ["prismatic"] * 3)
    with pytest.raises(RobotError, match="2 twists and 1 joint names"):
        PoeRobot(np.eye(6)[:2], np.eye(4), joint_names=["a"])
    with pytest.raises(RobotError, match="lower limits .* expected 2 numbers"):
        PoeRobot(np.eye(6)[:2], np.eye(4), lower=[0.0])
    with pytest.raises(RobotError, match=r"shape \(2, 5\); expected \(n, 6\)"):
        PoeRobot(np.zeros((2, 5)), np.eye(4))
    poe = PoeRobot(np.eye(6)[:2], np.eye(4))
    with pytest.raises(InvalidConfigurationError, match=r"shape \(3,\); expected \(2,\) for joints joint1, joint2"):
        poe.fk([0.0, 0.0, 0.0])
    with pytest.raises(InvalidConfigurationError, match="non-finite"):
        poe.jacobian([0.0, float("nan")])
    with pytest.raises(InvalidConfigurationError, match=r"expected \(2,\), one per twist"):
        forward_kinematics(np.eye(4), np.eye(6)[:2], [0.0])


def test_unknown_joint_type_is_rejected():
    with pytest.raises(RobotError, match="unknown type 'helical'; valid types are: revolute, continuous, prismatic"):
        joint_twist([0, 0, 1], [0, 0, 0], "helical")
    with pytest.raises(RobotError, match="joint 1 has unknown type 'R'"):
        PoeRobot.from_axes([[0, 0, 1], [0, 0, 1]], [[0, 0, 0], [0, 0, 0]], ["revolute", "R"], np.eye(4))


def test_inconsistent_types_and_poses_are_rejected():
    with pytest.raises(RobotError, match="joint 0 is prismatic but its twist .* has ω ≠ 0"):
        PoeRobot([[0, 0, 0, 0, 0, 1]], np.eye(4), ["prismatic"])
    with pytest.raises(RobotError, match="joint 0 is revolute but its twist .* has ω = 0"):
        PoeRobot([[1, 0, 0, 0, 0, 0]], np.eye(4), ["revolute"])
    with pytest.raises(RobotError, match="joint 1 is prismatic but its twist"):
        spatial_jacobian(np.eye(6)[[0, 3]], [0.1, 0.2], joint_types=["prismatic", "prismatic"])
    with pytest.raises(RobotError, match="needs a point on its axis"):
        joint_twist([0, 0, 1], None, "revolute")
    with pytest.raises(RobotError, match="gst0 is not a rigid transform"):
        PoeRobot([[1, 0, 0, 0, 0, 0]], 2 * np.eye(4))
    with pytest.raises(RobotError, match=r"gst0 is not a rigid transform: pose has shape \(3, 3\)"):
        PoeRobot([[1, 0, 0, 0, 0, 0]], np.eye(3))
    with pytest.raises(RobotError, match="lower limit above upper limit for joints \\['joint1'\\]"):
        PoeRobot([[1, 0, 0, 0, 0, 0]], np.eye(4), lower=[1.0], upper=[0.0])
    with pytest.raises(PlannerError, match="non-finite"):
        PoeRobot([[np.inf, 0, 0, 0, 0, 0]], np.eye(4))


# ---------------------------------------------------------------------------- the comparison script
def test_compare_script_smoke(tmp_path, capsys):
    import importlib.util
    import json

    path = Path(__file__).resolve().parents[1] / "scripts" / "compare_poe.py"
    spec = importlib.util.spec_from_file_location("compare_poe", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "poe.json"
    argv = ["--arms", "prismatic_arm,baxter_left", "--samples", "20", "--repeat", "1", "--plan-repeat", "1"]
    assert module.main([*argv, "--quiet", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| prismatic_arm | 6 |" in printed and "equal to 4 decimals: yes" in printed
    doc = json.loads(out.read_text())
    assert [r["robot"] for r in doc["rows"]] == ["prismatic_arm", "baxter_left"]
    for row in doc["rows"]:
        assert max(row["fk_position_m"], row["fk_rotation_rad"], row["jacobian"]) <= 1e-10
        assert row["pinocchio_us"] > 0 and row["poe_us"] > 0
        for mode in ("default", "report"):
            plans = row["plans"][mode]
            assert plans["path_difference"] <= max(1e-8, 10 * plans["sensitivity"])
    with pytest.raises(SystemExit):
        module.main(["--arms", "atlas"])
