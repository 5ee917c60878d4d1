"""Tests of planner.ik.solve_ik against independent references (Pinocchio FK and SE3 log)."""

import numpy as np
import pinocchio as pin
import pytest

from planner.ik import solve_ik
from planner.robot import Robot

ARMS = ["baxter", "panda", "ur5"]
TOL = 2.5e-4


@pytest.fixture(scope="module", params=ARMS)
def robot(request):
    return Robot.from_example(request.param)


def _seeds(robot, rng, k=12):
    lo, hi = robot.sampling_bounds()
    middle = np.where(np.isfinite(robot.lower), 0.5 * (robot.lower + robot.upper), 0.0)
    return [rng.uniform(lo, hi) for _ in range(3)] + [middle] + [rng.uniform(lo, hi) for _ in range(k - 4)]


def _pinocchio_pose(robot, q):
    """FK straight from Pinocchio on the reduced model (not via robot.fk)."""
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.to_pinocchio(q))
    oMf = data.oMf[robot.tip_frame_id]
    return robot._in_base(oMf)


def test_solutions_reach_goal_within_limits(robot):
    rng = np.random.default_rng(7)
    found = 0
    for _ in range(25):
        q_true = robot.random_configuration(rng)
        goal = robot.fk(q_true)
        r = solve_ik(robot, goal, _seeds(robot, rng), position_tolerance=TOL, rotation_tolerance=TOL)
        assert np.all(np.isfinite(r.q))
        assert np.all(r.q >= robot.lower) and np.all(r.q <= robot.upper)
        if r.found:
            found += 1
            # error in the tip frame from Pinocchio's SE3 log, independent of tip_error
            twist = pin.log6(_pinocchio_pose(robot, r.q).actInv(pin.SE3(goal))).vector
            assert np.linalg.norm(twist[3:]) <= TOL * (1 + 1e-6)
            assert np.linalg.norm(goal[:3, 3] - _pinocchio_pose(robot, r.q).translation) <= TOL * (1 + 1e-6)
            assert r.position_error <= TOL and r.rotation_error <= TOL
    assert found >= 24  # reachable goals (FK of an in-limit q): nearly always found


def test_reported_errors_match_pose(robot):
    rng = np.random.default_rng(3)
    goal = robot.fk(robot.random_configuration(rng))
    r = solve_ik(robot, goal, [robot.random_configuration(rng)], iterations_per_seed=5)
    pose = _pinocchio_pose(robot, r.q)
    assert r.position_error == pytest.approx(np.linalg.norm(goal[:3, 3] - pose.translation), abs=1e-12)
    angle = np.linalg.norm(pin.log3(goal[:3, :3] @ pose.rotation.T))
    assert r.rotation_error == pytest.approx(angle, abs=1e-9)


def test_goal_outside_workspace_fails_quickly(robot):
    rng = np.random.default_rng(5)
    goal = np.eye(4)
    goal[:3, 3] = [5.0, 5.0, 5.0]  # metres: far beyond any of these arms' reach
    seeds = _seeds(robot, rng, 14)
    r = solve_ik(robot, goal, seeds, position_tolerance=TOL, rotation_tolerance=TOL)
    assert not r.found
    assert r.iterations < 14 * 150 // 3  # stall detection drops the seeds long before the bound
    assert np.all(r.q >= robot.lower) and np.all(r.q <= robot.upper)
    reach = np.linalg.norm(_pinocchio_pose(robot, r.q).translation - goal[:3, 3])
    assert r.position_error == pytest.approx(reach, abs=1e-9)


def test_stretched_singular_seed_gives_no_nan():
    robot = Robot.from_example("ur5")
    q0 = np.zeros(robot.n)  # UR5 at zeros: arm stretched out, a singular configuration
    assert np.linalg.svd(robot.fk_tip_jacobian(q0)[1], compute_uv=False)[-1] < 1e-6
    rng = np.random.default_rng(11)
    for _ in range(5):
        goal = robot.fk(robot.random_configuration(rng))
        r = solve_ik(robot, goal, [q0], position_tolerance=TOL, rotation_tolerance=TOL)
        assert np.all(np.isfinite(r.q)) and np.isfinite(r.position_error) and np.isfinite(r.rotation_error)
        assert np.all(r.q >= robot.lower) and np.all(r.q <= robot.upper)
    goal = robot.fk(q0)  # the singular pose itself, from a nearby seed
    r = solve_ik(robot, goal, [q0 + 0.05], position_tolerance=TOL, rotation_tolerance=TOL)
    assert np.all(np.isfinite(r.q))


def test_seed_outside_limits_and_duplicates():
    robot = Robot.from_example("panda")
    rng = np.random.default_rng(2)
    goal = robot.fk(robot.random_configuration(rng))
    far = robot.upper + 10.0  # clipped into the limits before use
    r = solve_ik(robot, goal, [far, far, far] + _seeds(robot, rng))
    assert np.all(r.q >= robot.lower) and np.all(r.q <= robot.upper)
    # A goal out of reach: every seed fails, and the same seed again is not run again.
    unreachable = goal.copy()
    unreachable[:3, 3] += [3.0, 0.0, 0.0]
    single = solve_ik(robot, unreachable, [far], iterations_per_seed=150)
    repeated = solve_ik(robot, unreachable, [far] * 5, iterations_per_seed=150)
    assert not single.found and single.iterations > 0
    assert repeated.iterations == single.iterations


def test_goal_at_joint_limit():
    robot = Robot.from_example("baxter")
    rng = np.random.default_rng(4)
    q_true = robot.random_configuration(rng)
    q_true[3] = robot.upper[3]  # elbow at its limit
    goal = robot.fk(q_true)
    r = solve_ik(robot, goal, _seeds(robot, rng, 14), position_tolerance=TOL, rotation_tolerance=TOL)
    assert r.found
    assert np.all(r.q >= robot.lower) and np.all(r.q <= robot.upper)
    twist = pin.log6(_pinocchio_pose(robot, r.q).actInv(pin.SE3(goal))).vector
    assert np.linalg.norm(twist[3:]) <= TOL * (1 + 1e-6)


def test_bounded_iterations_and_no_seed():
    robot = Robot.from_example("baxter")
    rng = np.random.default_rng(9)
    goal = robot.fk(robot.random_configuration(rng))
    r = solve_ik(
        robot, goal, _seeds(robot, rng, 6), position_tolerance=-1.0, rotation_tolerance=-1.0, iterations_per_seed=20
    )
    assert not r.found and r.iterations <= 6 * 20
    with pytest.raises(ValueError):
        solve_ik(robot, goal, [])
