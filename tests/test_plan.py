"""Tests of planner.plan.plan against independent references.

The report's rule (Section 3.3) is recomputed here with Pinocchio's exp6/log6 for ScLERP,
pin.Quaternion for γ, our own spatial J₁ and J₂ and ``np.linalg.pinv`` for Jᵀ(JJᵀ)⁻¹.
Final poses are checked with ``robot.fk`` (itself checked against yourdfpy in
test_robot.py) and our own eq. (8)/(9) errors.
"""

from __future__ import annotations

import importlib
import time
import warnings

import numpy as np
import pytest

from planner import Robot
from planner.errors import InvalidConfigurationError, InvalidOptionError, InvalidPoseError, PlannerError
from planner.plan import PlanOptions, plan
from planner.result import STATUSES

BAXTER_GOAL_Q = np.array([0.2, -0.5, 0.3, 1.0, 0.2, 0.6, 0.1])


def _errors(ref, T: np.ndarray, goal: np.ndarray) -> tuple[float, float]:
    """Eq. (8) position error (m) and eq. (9) rotation error from pin.Quaternion."""
    e_p = float(np.linalg.norm(T[:3, 3] - goal[:3, 3]))
    return e_p, ref.eq9(ref.quat_of(T[:3, :3]), ref.quat_of(goal[:3, :3]))


def _report_steps(robot, ref, q0, goal, tau, beta, steps):
    """Θ(1..steps) of the report's rule, recomputed independently."""
    q = np.array(q0, dtype=float)
    out = []
    for _ in range(steps):
        T, J = robot.fk_jacobian(q)
        T_next = ref.screw_pose(T, goal, tau)  # A(t+1) = A(t) ⊗ (A(t)* ⊗ A_f)^τ as a matrix
        Q = ref.quat_of(T[:3, :3])
        Q_next = ref.quat_of(T_next[:3, :3], reference=Q)  # same hemisphere as Q
        gamma = np.concatenate([T[:3, 3], Q])
        gamma_next = np.concatenate([T_next[:3, 3], Q_next])
        B = np.linalg.pinv(J) @ ref.J2(gamma)  # Jᵀ(JJᵀ)⁻¹J₂ for full row rank J
        q = q + beta * B @ (gamma_next - gamma)
        out.append(q.copy())
    return np.array(out)


# ---------------------------------------------------------------------------------------
# Report mode
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("tau, beta", [(0.5, 0.1), (0.2, 0.7)])
def test_report_mode_reproduces_the_rule(baxter_left, ref, tau, beta):
    q0 = np.full(7, np.pi / 3)
    goal = baxter_left.fk(BAXTER_GOAL_Q)
    result = plan(baxter_left, q0, goal, mode="report", tau=tau, beta=beta, max_iterations=5)
    assert result.mode == "report"
    np.testing.assert_array_equal(result.path[0], q0)
    expected = _report_steps(baxter_left, ref, q0, goal, tau, beta, 4)
    np.testing.assert_allclose(result.path[1:5], expected, atol=1e-10)


def test_report_mode_reproduces_the_rule_ur5(ur5, ref):
    rng = np.random.default_rng(3)
    q0, qg = ur5.random_configuration(rng, 0.2), ur5.random_configuration(rng, 0.2)
    goal = ur5.fk(qg)
    result = plan(ur5, q0, goal, mode="report", max_iterations=4)
    np.testing.assert_allclose(result.path[1:4], _report_steps(ur5, ref, q0, goal, 0.5, 0.1, 3), atol=1e-10)


def test_report_mode_printed_j1_reproduces_its_rule(baxter_left, ref):
    """printed_j1=True runs eq. (2) as printed (body J₁) in J₂; recompute it and see it fail to converge."""
    q0 = np.full(7, np.pi / 3)
    goal = baxter_left.fk(BAXTER_GOAL_Q)
    result = plan(baxter_left, q0, goal, mode="report", printed_j1=True, max_iterations=4)
    q = q0.copy()
    for row in result.path[1:4]:
        T, J = baxter_left.fk_jacobian(q)
        T_next = ref.screw_pose(T, goal, 0.5)
        Q = ref.quat_of(T[:3, :3])
        gamma = np.concatenate([T[:3, 3], Q])
        gamma_next = np.concatenate([T_next[:3, 3], ref.quat_of(T_next[:3, :3], reference=Q)])
        q = q + 0.1 * np.linalg.pinv(J) @ ref.J2(gamma, body=True) @ (gamma_next - gamma)
        np.testing.assert_allclose(row, q, atol=1e-10)
    spatial = plan(baxter_left, q0, goal, mode="report", max_iterations=300)
    printed = plan(baxter_left, q0, goal, mode="report", printed_j1=True, max_iterations=300)
    assert spatial.converged and not printed.converged
    assert printed.rotation_error > 0.1


def test_report_mode_converges_on_baxter(baxter_left, ref):
    q0 = np.full(7, np.pi / 3)  # the report's start (left_s1 just past its limit: allowed here)
    goal = baxter_left.fk(BAXTER_GOAL_Q)
    result = plan(baxter_left, q0, goal, mode="report")
    assert result.status == "converged" and result.converged
    assert result.options["position_tolerance"] == 0.01 and result.options["rotation_tolerance"] == 0.01
    e_p, e_r = _errors(ref, baxter_left.fk(result.path[-1]), goal)
    assert e_p <= 0.01 and e_r <= 0.01
    assert result.position_error == pytest.approx(e_p, abs=1e-12)
    assert result.rotation_error == pytest.approx(e_r, abs=1e-7)
    assert result.iterations < 2000


def test_report_mode_at_singular_start(ur5, ref):
    q0 = np.zeros(6)  # UR5 stretched out: rank 5
    assert np.linalg.matrix_rank(ref.fd_jacobian(ur5.fk, q0), tol=1e-6) == 5
    result = plan(ur5, q0, ur5.fk(np.array([0.3, -0.4, 0.2, 0.5, 0.1, 0.3])), mode="report")
    assert result.status == "singular"
    assert np.all(np.isfinite(result.path))
    assert "singular" in result.message


# ---------------------------------------------------------------------------------------
# Default mode on random batches
# ---------------------------------------------------------------------------------------

def kinematic_plan(*args, **kwargs):
    """``plan`` without the collision checks: these tests are about joint paths (collisions: test_avoidance.py)."""
    return plan(*args, self_collision=False, **kwargs)


BATCHES = [("baxter_left", 15), ("panda", 10), ("ur5", 10), ("kinova", 4)]


@pytest.mark.parametrize("name, count", BATCHES)
def test_default_mode_random_batch(name, count, request, ref):
    robot = request.getfixturevalue(name)
    rng = np.random.default_rng(100 + count)
    converged = 0
    for _ in range(count):
        q0 = robot.random_configuration(rng, margin=0.1)
        goal = robot.fk(robot.random_configuration(rng, margin=0.1))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # see test_no_runtime_warning_with_continuous_joints
            result = kinematic_plan(robot, q0, goal)
        assert result.status in STATUSES and result.mode == "default"
        path = result.path
        assert path.shape == (result.iterations + 1, robot.n)
        np.testing.assert_array_equal(path[0], q0)
        assert np.all(path >= robot.lower - 1e-12) and np.all(path <= robot.upper + 1e-12)
        steps = np.abs(np.diff(path, axis=0))
        assert np.max(steps) <= 0.05 + 1e-12
        fks = np.array([robot.fk(q) for q in path])
        np.testing.assert_allclose(result.poses, fks, atol=1e-12)
        np.testing.assert_allclose(result.position_errors, np.linalg.norm(fks[:, :3, 3] - goal[:3, 3], axis=1),
                                   atol=1e-12)
        if result.converged:
            converged += 1
            e_p, e_r = _errors(ref, fks[-1], goal)
            assert e_p <= 1e-3 and e_r <= 1e-3
        assert 0 <= result.best_index <= result.iterations
    assert converged >= 0.9 * count


def test_default_mode_smaller_joint_step(panda):
    rng = np.random.default_rng(7)
    q0 = panda.random_configuration(rng, 0.1)
    goal = panda.fk(panda.random_configuration(rng, 0.1))
    result = plan(panda, q0, goal, max_joint_step=0.01, max_iterations=400)
    assert np.max(np.abs(np.diff(result.path, axis=0))) <= 0.01 + 1e-12
    assert result.options["max_joint_step"] == 0.01


def test_rotation_errors_are_eq9(baxter_left, ref):
    rng = np.random.default_rng(8)
    q0 = baxter_left.random_configuration(rng, 0.1)
    goal = baxter_left.fk(baxter_left.random_configuration(rng, 0.1))
    for mode in ("default", "report"):
        result = kinematic_plan(baxter_left, q0, goal, mode=mode, max_iterations=300)
        expected = [_errors(ref, baxter_left.fk(q), goal)[1] for q in result.path]
        np.testing.assert_allclose(result.rotation_errors, expected, atol=1e-7)
        assert result.rotation_errors.shape == result.position_errors.shape == (len(result.path),)


def test_path_deviation_when_on_path(baxter_left, ref):
    rng = np.random.default_rng(9)
    q0 = baxter_left.random_configuration(rng, 0.2)
    q_goal = np.clip(q0 + 0.3 * rng.normal(size=7), baxter_left.lower, baxter_left.upper)
    goal = baxter_left.fk(q_goal)
    result = plan(baxter_left, q0, goal)
    assert result.converged
    assert result.extra["left_path_at"] is None
    assert result.progress == 1.0
    # own dense sampling of the screw path from the start pose to the goal
    start = baxter_left.fk(q0)
    curve = np.array([ref.screw_pose(start, goal, s)[:3, 3] for s in np.linspace(0, 1, 2001)])
    spacing = np.max(np.linalg.norm(np.diff(curve, axis=0), axis=1))
    tips = np.array([baxter_left.fk(q)[:3, 3] for q in result.path])
    mine = np.max(np.min(np.linalg.norm(tips[:, None, :] - curve[None], axis=2), axis=1))
    assert mine < 5e-3
    assert result.path_deviation <= mine + 1e-9
    assert result.path_deviation >= mine - spacing


# ---------------------------------------------------------------------------------------
# How plans end
# ---------------------------------------------------------------------------------------


def test_goal_outside_workspace(baxter_left, ref):
    rng = np.random.default_rng(10)
    q0 = baxter_left.random_configuration(rng, 0.1)
    goal = baxter_left.fk(q0).copy()
    goal[:3, 3] += [5.0, 0.0, 0.0]
    started = time.perf_counter()
    result = plan(baxter_left, q0, goal)
    assert time.perf_counter() - started < 3.0
    assert result.status in STATUSES and result.status not in ("converged", "max_iterations")
    assert not result.converged
    assert result.iterations < 5000  # ended on its own, before the iteration bound
    total = np.array([sum(_errors(ref, baxter_left.fk(q), goal)) for q in result.path])
    # the row with the smallest error (position + rotation); eq. (9) via acos resolves ~1e-8
    assert total[result.best_index] <= total.min() + 1e-7
    assert result.position_errors[result.best_index] > 3.5  # Baxter's reach is ~1.2 m


def test_goal_beyond_joint_limit(baxter_left):
    q_goal = np.array([0.0, 1.6, 0, 0, 0, 0, 0])  # left_s1 upper limit is 1.047
    assert q_goal[1] > baxter_left.upper[1]
    started = time.perf_counter()
    result = kinematic_plan(baxter_left, np.zeros(7), baxter_left.fk(q_goal))
    assert time.perf_counter() - started < 3.0
    assert result.status == "joint_limit"
    assert "left_s1" in result.blocked_joints
    assert "left_s1" in result.message
    assert np.all(result.path >= baxter_left.lower) and np.all(result.path <= baxter_left.upper)


def test_single_joint_goal_beyond_limit():
    robot = Robot.from_example("baxter", joints=["left_s0"])
    result = kinematic_plan(robot, [0.0], robot.fk([robot.upper[0] + 0.3]))
    assert result.status == "joint_limit"
    assert result.blocked_joints == ("left_s0",)
    assert result.path[-1][0] == pytest.approx(robot.upper[0])


def test_singular_start_default_mode(ur5, ref):
    q0 = np.zeros(6)
    assert np.linalg.matrix_rank(ref.fd_jacobian(ur5.fk, q0), tol=1e-6) == 5
    goal = ur5.fk(np.array([0.3, -0.4, 0.2, 0.5, 0.1, 0.3]))
    result = plan(ur5, q0, goal)
    assert result.converged  # the damping lets it leave the singular start
    assert np.all(np.isfinite(result.path)) and np.all(np.isfinite(result.position_errors))
    assert np.all(np.isfinite(result.rotation_errors))
    e_p, e_r = _errors(ref, ur5.fk(result.path[-1]), goal)
    assert e_p <= 1e-3 and e_r <= 1e-3


def test_singular_goal_default_mode(ur5):
    """Goal at the stretched-out (singular) pose, start nearby: no NaN, no crash."""
    q0 = np.array([0.1, -0.3, 0.4, 0.2, 0.3, 0.1])
    goal = ur5.fk(np.zeros(6))
    result = plan(ur5, q0, goal, max_iterations=600)
    assert result.converged
    assert np.all(np.isfinite(result.path))
    assert np.linalg.norm(ur5.fk(result.path[-1])[:3, 3] - goal[:3, 3]) <= 1e-3


def test_max_iterations(baxter_left):
    rng = np.random.default_rng(11)
    q0 = baxter_left.random_configuration(rng, 0.1)
    goal = baxter_left.fk(baxter_left.random_configuration(rng, 0.1))
    for mode in ("default", "report"):
        result = kinematic_plan(baxter_left, q0, goal, mode=mode, max_iterations=3)
        assert result.status == "max_iterations"
        assert result.iterations == 3 and result.path.shape == (4, 7) and result.poses.shape == (4, 4, 4)
        assert "3 iterations" in result.message


def test_start_at_goal(panda, ref):
    q0 = np.array([0.1, -0.2, 0.3, -1.5, 0.2, 1.2, 0.4])
    for mode in ("default", "report"):
        result = plan(panda, q0, panda.fk(q0), mode=mode)
        assert result.converged
        assert result.iterations <= 1
        e_p, e_r = _errors(ref, panda.fk(result.path[-1]), panda.fk(q0))
        assert e_p < 1e-6 and e_r < 1e-6  # (default mode: 7-joint null-space motion may nudge it)


def test_duck_typed_kinematics(panda):
    """plan() only needs the kinematics interface."""

    class Wrapped:
        def __init__(self, robot):
            self.joint_names, self.lower, self.upper, self.nq = robot.joint_names, robot.lower, robot.upper, robot.n
            self._r = robot

        def fk(self, q):
            return self._r.fk(q)

        def fk_jacobian(self, q):
            return self._r.fk_jacobian(q)

        def check_configuration(self, q):
            return self._r.check_configuration(q)

    rng = np.random.default_rng(12)
    q0 = panda.random_configuration(rng, 0.1)
    goal = panda.fk(panda.random_configuration(rng, 0.1))
    a, b = kinematic_plan(panda, q0, goal), kinematic_plan(Wrapped(panda), q0, goal)
    # The wrapper has no fk_tip_jacobian, so the planner forms the tip Jacobian itself: the
    # same numbers up to rounding.
    np.testing.assert_allclose(a.path, b.path, rtol=0, atol=1e-9)
    assert a.status == b.status


def test_no_runtime_warning_with_continuous_joints(kinova):
    """±inf limits of continuous joints must not produce inf − inf (a RuntimeWarning)."""
    rng = np.random.default_rng(13)
    q0 = kinova.random_configuration(rng, 0.1)
    goal = kinova.fk(kinova.random_configuration(rng, 0.1))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        result = plan(kinova, q0, goal, max_iterations=5, self_collision=False)
    assert result.iterations <= 5 and np.all(np.isfinite(result.path))
    np.testing.assert_allclose(result.poses, [kinova.fk(q) for q in result.path], atol=1e-12)


# ---------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "options, match",
    [
        ({"position_tolerance": -1e-3}, r"position_tolerance = -0\.001 is out of range"),
        ({"rotation_tolerance": 0.0}, r"rotation_tolerance = 0\.0 is out of range"),
        ({"tau": 0.0}, r"tau = 0\.0 is out of range.*\(0, 1\]"),
        ({"tau": 1.5}, r"tau = 1\.5 is out of range"),
        ({"beta": 2.0}, r"beta = 2\.0 is out of range"),
        ({"max_joint_step": 0.0}, r"max_joint_step = 0\.0 is out of range"),
        ({"max_joint_step": float("nan")}, r"max_joint_step = nan is out of range"),
        ({"max_iterations": 0}, r"max_iterations = 0 is out of range"),
        ({"max_iterations": 2.5}, r"max_iterations = 2\.5 is out of range"),
        ({"max_iterations": 10**7}, r"max_iterations = 10000000 is out of range; .* from 1 to 1000000"),
        ({"max_joint_step": 1e-8}, r"max_joint_step = 1e-08 is out of range; expected a number in \[0\.0001, 3\.14"),
        ({"max_position_step": 1e-8}, r"max_position_step = 1e-08 is out of range; expected .* \[0\.0001, inf\)"),
        ({"max_rotation_step": 4.0}, r"max_rotation_step = 4\.0 is out of range"),
        ({"rotation_tolerance": 2.0}, r"rotation_tolerance = 2\.0 is out of range; expected .* \(0, 1\.41421\]"),
        ({"ik_restarts": 10**6}, r"ik_restarts = 1000000 is out of range"),
        ({"tau": np.float64(np.nan)}, r"tau = nan is out of range"),
        ({"patience": True}, r"patience = True is out of range"),
        ({"null_space_gain": 1.5}, r"null_space_gain = 1\.5 is out of range"),
        ({"null_space_gain": True}, r"null_space_gain = True is out of range"),
        ({"rejoin_overlap": -5}, r"rejoin_overlap = -5 is out of range; expected a number in \[0, 1\]"),
        ({"rejoin_overlap": 7.0}, r"rejoin_overlap = 7\.0 is out of range"),
        ({"leave_path": "no"}, r"leave_path = 'no' must be True or False"),
        ({"printed_j1": 1}, r"printed_j1 = 1 must be True or False"),
        ({"tau": np.array([0.5])}, r"tau = \[0\.5\] is out of range"),
        ({"min_progress": 0.0}, r"min_progress = 0\.0 is out of range"),
        ({"path_tolerance": 0.0}, r"path_tolerance = 0\.0 is out of range"),
        ({"path_tolerance": -0.003}, r"path_tolerance = -0\.003 is out of range"),
        ({"path_tolerance": float("nan")}, r"path_tolerance = nan is out of range"),
        ({"step_size": 0.1}, r"unknown option\(s\) step_size; options are: .*max_joint_step"),
    ],
)
def test_option_validation(baxter_left, options, match):
    goal = baxter_left.fk(BAXTER_GOAL_Q)
    with pytest.raises(InvalidOptionError, match=match):
        plan(baxter_left, np.zeros(7), goal, **options)


def test_unknown_mode(baxter_left):
    with pytest.raises(InvalidOptionError, match=r"mode 'fast' is not one of default, report"):
        plan(baxter_left, np.zeros(7), baxter_left.fk(np.zeros(7)), mode="fast")


def test_q0_outside_limits(baxter_left):
    q0 = np.full(7, np.pi / 3)  # left_s1 = 1.0472 > 1.047
    with pytest.raises(InvalidConfigurationError, match=r"left_s1 = 1\.0472 not in \[-2\.147, 1\.047\]") as info:
        plan(baxter_left, q0, baxter_left.fk(BAXTER_GOAL_Q))
    assert "left_s0" not in str(info.value)
    result = plan(baxter_left, q0, baxter_left.fk(BAXTER_GOAL_Q), mode="report", max_iterations=2)  # report: no limits
    np.testing.assert_array_equal(result.path[0], q0)
    assert result.iterations == 2 and result.status == "max_iterations"


def test_q0_bad_shape_or_nan(baxter_left):
    goal = baxter_left.fk(BAXTER_GOAL_Q)
    with pytest.raises(InvalidConfigurationError, match=r"shape \(6,\)"):
        plan(baxter_left, np.zeros(6), goal)
    with pytest.raises(InvalidConfigurationError, match="non-finite"):
        plan(baxter_left, [np.nan] + [0.0] * 6, goal, mode="report")


def test_goal_not_rigid(baxter_left):
    goal = baxter_left.fk(BAXTER_GOAL_Q).copy()
    goal[:3, :3] *= 2.0
    with pytest.raises(InvalidPoseError, match="not orthonormal"):
        plan(baxter_left, np.zeros(7), goal)
    with pytest.raises(InvalidPoseError, match=r"shape \(3, 3\)"):
        plan(baxter_left, np.zeros(7), np.eye(3))
    with pytest.raises(PlannerError):
        plan(baxter_left, np.zeros(7), np.full((4, 4), np.nan))


def test_blocked_path_leaves_it_and_converges(baxter_left, ref):
    """left_e1 = −1 is beyond its limit (−0.05), yet another in-limit arm pose reaches that tip pose."""
    goal = baxter_left.fk(np.array([0, 0, 0, -1.0, 0, 0, 0]))
    result = plan(baxter_left, np.zeros(7), goal)
    assert result.converged
    left = result.extra["left_path_at"]
    assert isinstance(left, int) and 0 <= left < result.iterations
    assert 0 <= result.progress < 1 and "blocked" in result.message
    assert np.all(result.path >= baxter_left.lower) and np.all(result.path <= baxter_left.upper)
    e_p, e_r = _errors(ref, baxter_left.fk(result.path[-1]), goal)
    assert e_p <= 1e-3 and e_r <= 1e-3
    # between leaving and rejoining the path: a reconfiguration that holds the tip on the
    # path's position curve, then (what it could not cover) a straight line in joint space
    line_at, rejoined = result.extra["joint_line_at"], result.extra["rejoined_path_at"]
    assert left <= line_at < rejoined <= result.iterations
    assert line_at - left == result.extra["reconfiguration_steps"]
    line = np.diff(result.path[line_at : rejoined + 1], axis=0)
    cosines = line @ line[0] / (np.linalg.norm(line, axis=1) * np.linalg.norm(line[0]))
    np.testing.assert_allclose(cosines, 1.0, atol=1e-9)
    np.testing.assert_allclose(
        np.max(np.abs(result.path[rejoined] - result.path[left])), result.extra["join_gap_rad"], rtol=1e-12
    )
    left_rad = np.max(np.abs(result.path[rejoined] - result.path[line_at]))
    np.testing.assert_allclose(left_rad, result.extra["reconfiguration_left_rad"], rtol=1e-9)
    # off the path only on that line: the rest stays within a few pose steps of the screw
    curve = np.array([ref.screw_pose(result.poses[0], goal, s)[:3, 3] for s in np.linspace(0, 1, 2001)])
    tips = np.array([baxter_left.fk(q)[:3, 3] for q in result.path])
    dev = np.min(np.linalg.norm(tips[:, None, :] - curve[None], axis=2), axis=1)
    on_path = np.r_[dev[: left + 1], dev[rejoined:]]
    assert np.max(on_path) < result.options["path_tolerance"] + 1e-4  # only on-path parts are joined
    assert result.path_deviation == pytest.approx(np.max(dev), abs=1e-4)  # it says how far it strayed


@pytest.mark.parametrize("arm", ["baxter", "panda", "ur5"])
def test_joined_plans_leave_the_path_only_between_the_passes(arm, request, ref):
    """On random blocked cases, the kept parts of both passes stay within path_tolerance of the screw path."""
    robot = request.getfixturevalue({"baxter": "baxter_left"}.get(arm, arm))
    rng = np.random.default_rng(21)
    joined = 0
    for _ in range(12):
        q0, q_goal = robot.random_configuration(rng, 0.05), robot.random_configuration(rng, 0.05)
        goal = robot.fk(q_goal)
        result = kinematic_plan(robot, q0, goal)
        if result.extra.get("left_path_at") is None or not result.converged:
            continue
        joined += 1
        left, rejoined = result.extra["left_path_at"], result.extra["rejoined_path_at"]
        curve = np.array([ref.screw_pose(robot.fk(q0), goal, s)[:3, 3] for s in np.linspace(0, 1, 2001)])
        kept = np.r_[result.path[: left + 1], result.path[rejoined:]]
        tips = np.array([robot.fk(q)[:3, 3] for q in kept])
        dev = np.min(np.linalg.norm(tips[:, None, :] - curve[None], axis=2), axis=1)
        assert np.max(dev) < result.options["path_tolerance"] + 1e-4
        assert np.max(np.abs(np.diff(result.path, axis=0))) <= 0.05 + 1e-12
        assert np.all(result.path >= robot.lower) and np.all(result.path <= robot.upper)
    assert joined >= 3  # the property was exercised


@pytest.mark.parametrize("tolerance", [3e-3, 1e-2])
def test_a_pass_that_strays_from_the_path_stops_there(baxter_left, ref, tolerance):
    """leave_path=False: a forward pass ends at its first configuration farther than path_tolerance off the path."""
    rng = np.random.default_rng(4)
    strayed = 0
    for _ in range(15):
        q0 = baxter_left.random_configuration(rng, 0.05)
        goal = baxter_left.fk(baxter_left.random_configuration(rng, 0.05))
        result = kinematic_plan(baxter_left, q0, goal, leave_path=False, path_tolerance=tolerance)
        curve = np.array([ref.screw_pose(baxter_left.fk(q0), goal, s)[:3, 3] for s in np.linspace(0, 1, 2001)])
        tips = np.array([baxter_left.fk(q)[:3, 3] for q in result.path])
        dev = np.min(np.linalg.norm(tips[:, None, :] - curve[None], axis=2), axis=1)
        if result.status != "max_iterations" and not result.converged:  # (those are checked periodically)
            assert np.max(dev[:-1]) < tolerance + 1e-4
        if "strayed" in result.message:
            strayed += 1
            assert dev[-1] > tolerance - 1e-4 and result.status in ("joint_limit", "singular", "stalled")
            assert f"path_tolerance = {tolerance:g} m" in result.message
    assert strayed >= 2


def test_path_tolerance_inf_turns_the_check_off(baxter_left):
    """With no tolerance the forward pass may drift: it then runs longer than with the default one."""
    rng = np.random.default_rng(4)
    longer = 0
    for _ in range(10):
        q0 = baxter_left.random_configuration(rng, 0.05)
        goal = baxter_left.fk(baxter_left.random_configuration(rng, 0.05))
        tight = kinematic_plan(baxter_left, q0, goal, leave_path=False)
        loose = kinematic_plan(baxter_left, q0, goal, leave_path=False, path_tolerance=float("inf"))
        assert "strayed" not in loose.message
        longer += loose.iterations > tight.iterations
    assert longer >= 1


def test_a_joint_pinned_at_the_end_of_its_turns_is_unwound_on_the_path(ur5, ref):
    """UR5's wrist 1 (range ±2π) hits +2π-side limit on the way; the same arm pose with it a
    turn back is a goal configuration whose backward pass joins without leaving the path."""
    q0 = np.array([-1.8219, 1.206, -2.3461, -5.2709, -1.5111, 1.9375])
    goal = ur5.fk(np.array([4.5206, 0.8306, 0.3711, -4.3352, -2.8287, -0.7666]))
    result = kinematic_plan(ur5, q0, goal)
    assert result.converged and "wrist_1_joint" in result.message
    curve = np.array([ref.screw_pose(ur5.fk(q0), goal, s)[:3, 3] for s in np.linspace(0, 1, 2001)])
    tips = np.array([ur5.fk(q)[:3, 3] for q in result.path])
    dev = np.min(np.linalg.norm(tips[:, None, :] - curve[None], axis=2), axis=1)
    assert np.max(dev) < 5e-3  # (from the pass's own branch it strayed 0.3 m)
    assert np.ptp(result.path[:, 3]) > np.pi  # wrist 1 went most of a turn back
    assert np.all(result.path >= ur5.lower) and np.all(result.path <= ur5.upper)


def test_whole_turns_bring_the_backward_pass_nearest(ur5):
    """The turn shift (2π per joint whose range spans more than a turn) against a brute-force search."""
    loop = importlib.import_module("planner.plan")._DefaultLoop(
        ur5, np.zeros(6), ur5.fk(np.zeros(6)), PlanOptions.make()
    )
    spans = ur5.upper - ur5.lower
    rng = np.random.default_rng(5)
    for _ in range(50):
        configs = np.array([ur5.random_configuration(rng) for _ in range(3)])
        difference = rng.uniform(-3 * np.pi, 3 * np.pi, size=6)
        shift = loop.limits.turns(configs, difference)
        for joint in range(6):
            if spans[joint] <= 2 * np.pi + 1e-9:
                assert shift[joint] == 0.0
                continue
            allowed = [
                2 * np.pi * k
                for k in range(-3, 4)
                if np.all(configs[:, joint] + 2 * np.pi * k >= ur5.lower[joint] - 1e-12)
                and np.all(configs[:, joint] + 2 * np.pi * k <= ur5.upper[joint] + 1e-12)
            ]
            best = min(allowed, key=lambda t: abs(difference[joint] - t))
            assert abs(difference[joint] - shift[joint]) == pytest.approx(abs(difference[joint] - best), abs=1e-12)


def test_leave_path_false_stops_instead(baxter_left):
    goal = baxter_left.fk(np.array([0, 0, 0, -1.0, 0, 0, 0]))
    result = plan(baxter_left, np.zeros(7), goal, leave_path=False)
    assert result.status == "joint_limit" and result.blocked_joints == ("left_e1",)
    assert 0 < result.progress < 1 and "left_e1" in result.message
    # the joint named is at its limit at the end, and no path was joined
    assert result.path[-1][3] == pytest.approx(baxter_left.lower[3], abs=1e-9)
    assert "joined" not in result.message and result.extra.get("rejoined_path_at") is None


def test_max_iterations_bounds_a_joined_plan(baxter_left):
    """The join of a blocked path counts against max_iterations too: no plan is longer."""
    goal = baxter_left.fk(np.array([0, 0, 0, -1.0, 0, 0, 0]))
    full = kinematic_plan(baxter_left, np.zeros(7), goal)
    assert full.converged and full.extra["left_path_at"] is not None
    for bound in (full.iterations - 1, 60, full.iterations + 40):
        result = kinematic_plan(baxter_left, np.zeros(7), goal, max_iterations=bound)
        assert result.iterations <= bound and result.path.shape[0] == result.poses.shape[0]
        assert result.status in ("converged", "max_iterations")
        if result.status == "max_iterations":
            assert f"max_iterations = {bound}" in result.message or f"iteration bound of {bound}" in result.message


# ---------------------------------------------------------------------------------------
# IK (planner.ik, used when the path is blocked)
# ---------------------------------------------------------------------------------------


def test_tip_error_and_tip_jacobian(panda, ref):
    from planner.ik import tip_error, tip_jacobian

    rng = np.random.default_rng(20)
    for _ in range(5):
        q = panda.random_configuration(rng)
        T, J = panda.fk_jacobian(q)
        target = panda.fk(panda.random_configuration(rng))
        err = tip_error(target, T)
        np.testing.assert_allclose(err[:3], target[:3, 3] - T[:3, 3], atol=1e-14)
        # rotation vector w with exp(ŵ) R = R_target, from the quaternion of R_target Rᵀ
        Qd = ref.quat_of(target[:3, :3] @ T[:3, :3].T)
        Qd = Qd if Qd[0] >= 0 else -Qd
        angle = 2 * np.arctan2(np.linalg.norm(Qd[1:]), Qd[0])
        np.testing.assert_allclose(err[3:], angle * Qd[1:] / np.linalg.norm(Qd[1:]), atol=1e-10)
        # [ṗ; ω] Jacobian: position rows by finite differences of the tip position
        h = 1e-6
        Jp = np.column_stack([(panda.fk(q + h * e)[:3, 3] - panda.fk(q - h * e)[:3, 3]) / (2 * h) for e in np.eye(7)])
        Jt = tip_jacobian(J, T[:3, 3])
        np.testing.assert_allclose(Jt[:3], Jp, atol=1e-8)
        np.testing.assert_allclose(Jt[3:], J[3:], atol=1e-15)


def test_solve_ik(panda, ref):
    from planner.ik import solve_ik

    rng = np.random.default_rng(21)
    for _ in range(3):
        goal = panda.fk(panda.random_configuration(rng, 0.1))
        seeds = [panda.random_configuration(rng) for _ in range(4)]
        result = solve_ik(panda, goal, seeds, position_tolerance=1e-6, rotation_tolerance=1e-6)
        assert result.found
        assert panda.within_limits(result.q, tol=0.0)
        T = panda.fk(result.q)
        assert np.linalg.norm(T[:3, 3] - goal[:3, 3]) <= 1e-6
        assert ref.eq9(ref.quat_of(T[:3, :3]), ref.quat_of(goal[:3, :3])) <= 1e-6
    # unreachable: best effort, not found, still inside the limits
    far = np.eye(4)
    far[:3, 3] = [3.0, 0.0, 0.0]
    result = solve_ik(panda, far, [panda.neutral()], iterations_per_seed=30)
    assert not result.found and result.position_error > 1.5 and panda.within_limits(result.q, tol=0.0)
    assert result.iterations <= 30
    with pytest.raises(ValueError, match="at least one seed"):
        solve_ik(panda, far, [])
