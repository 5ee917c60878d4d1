"""The timed motion keeps the plan's collision margin, checked by an independent dense sampler.

The reference is tests/test_avoidance.py's ``DenseReference``: Pinocchio and coal called directly
(the URDF's collision meshes read with ``pin.buildGeomFromUrdf``, reduced like the robot, the
SRDF's pairs removed, obstacles added as coal shapes, ``pin.computeDistances``), not the
planner's checker, its cache or its bounds. Trajectories are sampled at 1 kHz through
``Trajectory.sample`` (the exact time parameterization) at 500 Hz. The tolerance is coal's
``DISTANCE_SLACK`` (1e-6 m), which the certification already subtracts; the planner's meshes are
convex hulls, which contain the reference's meshes, so the reference's distances are never
smaller than the distances certified.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from planner import Robot, plan
from planner.result import Plan
from planner.scene import Scene, Sphere
from planner.trajectory import TimingError, Trajectory, time_parameterize

pytest.importorskip("toppra")

sys.path.insert(0, str(Path(__file__).parent))
from test_avoidance import README_Q0, DenseReference, _elbow_case, _readme_goal, _wall_between_rows  # noqa: E402
from timing_cases import start  # noqa: E402

MARGIN = 0.01  # the plans' default collision_margin, m
TOLERANCE = 1e-6  # m: coal's slack (planner.collision.DISTANCE_SLACK)


@pytest.fixture(scope="module")
def baxter() -> Robot:
    return Robot.from_example("baxter")


def _timed_distance(reference: DenseReference, traj: Trajectory, rate: float = 500.0) -> float:
    """Smallest reference distance over the trajectory sampled at ``rate`` (offset from its own samples), m."""
    times = np.concatenate([[0.0], np.arange(0.37 / rate, traj.duration, 1.0 / rate), [traj.duration]])
    q, _, _ = traj.sample(times)
    return min(reference.distance(x) for x in q)


def test_an_obstacle_at_the_elbow_timed_with_the_scene_keeps_the_margin(baxter):
    case, _, ball = _elbow_case(baxter)
    p = plan(baxter, case.q_start, case.goal, scene=Scene([ball]))
    assert p.converged and p.collision_checked, p.message
    traj = time_parameterize(p, baxter, scene=Scene([ball]))
    check = traj.check
    assert check.passed and check.collision_checked
    assert check.collision_margin == MARGIN and check.clearance_bound >= MARGIN
    assert "ball" in check.closest_pair and "certified" in check.message
    reference = DenseReference(baxter, [ball], self_collision=True)
    measured = _timed_distance(reference, traj)
    assert measured >= MARGIN - TOLERANCE
    # what the check reports: its smallest distance is an exact distance of the motion (the reference's
    # meshes are inside the planner's hulls: never closer), not far above the densely sampled one
    assert check.clearance_bound <= check.min_clearance <= measured + 1e-6
    assert measured - check.min_clearance < 1e-3
    assert traj.info["clearance"]["checked"] and traj.info["clearance"]["seconds"] > 0


def test_a_thin_wall_between_two_rows_timed_with_the_scene_keeps_the_margin(baxter):
    options = dict(max_joint_step=0.3, max_position_step=0.1, max_rotation_step=0.4)
    free = plan(baxter, README_Q0, _readme_goal(), self_collision=False, **options)
    wall = _wall_between_rows(baxter, free.path)
    assert wall is not None
    p = plan(baxter, README_Q0, _readme_goal(), scene=Scene([wall]), **options)
    assert p.collision_checked and len(p.path) >= 2
    # (0.3 rad steps: the planned tip path, FK of each step cut into 4, is a coarse chord of the true one,
    # so the tip check is loosened; the clearance is what this test checks)
    traj = time_parameterize(p, baxter, scene=Scene([wall]), tip_tolerance=0.1)
    assert traj.check.passed and traj.check.collision_checked
    assert _timed_distance(DenseReference(baxter, [wall], self_collision=True), traj) >= MARGIN - TOLERANCE


def _corner_plan(robot: Robot, checked: bool) -> Plan:
    """A joint-space corner: shoulder s0 by 0.3 rad, then s1 by 0.3 rad (3 configurations, scene checks only)."""
    qa = start(robot)
    qc = qa.copy()
    qc[0] += 0.3
    qb = qc.copy()
    qb[1] += 0.3
    path = np.array([qa, qc, qb])
    poses = np.array([robot.fk(q) for q in path])
    zeros = np.zeros(len(path))
    return Plan(
        path=path, poses=poses, goal=poses[-1], position_errors=zeros, rotation_errors=zeros,
        status="converged", message="a constructed corner", joint_names=tuple(robot.joint_names),
        mode="default", options={"collision_margin": MARGIN, "self_collision": False}, elapsed=0.0,
        collision_checked=checked,
    )  # fmt: skip


def _corner_ball(robot: Robot, plan_: Plan, clearance: float) -> tuple[Sphere, DenseReference]:
    """A ball at the tip of the corner's chord midpoint, sized so the polyline keeps ``clearance`` (m) from it."""
    centre = robot.fk(0.5 * (plan_.path[0] + plan_.path[-1]))[:3, 3]
    probe = DenseReference(robot, [Sphere("ball", 1e-3, centre)])
    # a sphere's distance to a convex shape is its centre's distance less its radius
    radius = probe.path_distance(plan_.path) + 1e-3 - clearance
    ball = Sphere("ball", radius, centre)
    return ball, DenseReference(robot, [ball])


def test_a_corner_cut_into_the_margin_is_caught_and_refined(baxter):
    """With a loose tip tolerance the B-spline cuts the corner through the margin; the scene check refines it."""
    unchecked = _corner_plan(baxter, checked=False)
    ball, reference = _corner_ball(baxter, unchecked, clearance=MARGIN + 3e-3)
    assert reference.path_distance(unchecked.path) >= MARGIN + 3e-3 - 1e-9  # the polyline keeps the margin
    cut = time_parameterize(unchecked, baxter, tip_tolerance=0.5)  # unchecked plan, no scene: not checked
    assert not cut.check.collision_checked and "collisions not checked" in cut.check.message
    assert _timed_distance(reference, cut) < MARGIN - 5e-3  # the corner-cutting spline enters the margin
    traj = time_parameterize(_corner_plan(baxter, checked=True), baxter, tip_tolerance=0.5, scene=Scene([ball]))
    assert traj.check.passed and traj.check.collision_checked and traj.check.clearance_bound >= MARGIN
    assert traj.info["refined"] or traj.stops  # the corner was refined (or the motion stops there)
    assert traj.info["clearance"]["fixes"] >= 1
    assert _timed_distance(reference, traj) >= MARGIN - TOLERANCE


def test_a_motion_that_cannot_keep_the_margin_is_an_error_naming_the_pair_and_time(baxter):
    """A scene whose ball the polyline itself passes within 5 mm of: no refinement helps."""
    unchecked = _corner_plan(baxter, checked=False)
    ball, reference = _corner_ball(baxter, unchecked, clearance=5e-3)
    assert reference.path_distance(unchecked.path) < MARGIN
    with pytest.raises(TimingError, match=r"collision_margin = 0\.01 m: .*ball.* at t = \d"):
        time_parameterize(unchecked, baxter, scene=Scene([ball]))


def test_an_unchecked_plan_is_not_checked_and_says_so(baxter):
    p = plan(baxter, README_Q0, _readme_goal(), self_collision=False)
    assert not p.collision_checked
    traj = time_parameterize(p, baxter)
    assert traj.check.passed and not traj.check.collision_checked
    assert np.isnan(traj.check.min_clearance) and traj.check.closest_pair == ()
    assert "collisions not checked (the plan was not collision-checked)" in traj.check.message
    assert not traj.info["clearance"]["checked"] and traj.info["clearance"]["queries"] == 0


def test_a_checked_plan_is_checked_for_self_collision_and_resampling_keeps_it(baxter):
    p = plan(baxter, README_Q0, _readme_goal())
    assert p.collision_checked
    traj = time_parameterize(p, baxter)
    assert traj.check.collision_checked and traj.check.clearance_bound >= MARGIN
    assert "self-collision, no scene given" in traj.check.message
    reference = DenseReference(baxter, self_collision=True)
    assert _timed_distance(reference, traj, rate=250.0) >= MARGIN - TOLERANCE
    again = traj.resample(100.0)
    assert again.check.collision_checked and again.check.min_clearance == traj.check.min_clearance
    assert "certified" in again.check.message and again.check.passed


def test_a_task_is_checked_segment_by_segment_options(baxter):
    from planner.task import plan_task

    q0 = start(baxter)
    first = baxter.fk(q0)
    first[:3, 3] += [0.0, -0.08, 0.0]
    second = first.copy()
    second[:3, 3] += [-0.08, 0.0, 0.0]
    task = plan_task(baxter, q0, [first, second])
    assert task.converged and all(seg.collision_checked for seg in task.segments)
    traj = time_parameterize(task, baxter)
    assert traj.check.collision_checked and traj.check.clearance_bound >= MARGIN
    saved = time_parameterize(task.as_plan(), baxter)
    assert saved.check.collision_checked


def test_bad_scene_is_an_error(baxter):
    from planner.errors import InvalidOptionError

    p = plan(baxter, README_Q0, _readme_goal(), self_collision=False)
    with pytest.raises(InvalidOptionError, match="scene must be a planner.Scene"):
        time_parameterize(p, baxter, scene=[Sphere("ball", 0.05, [2.0, 0.0, 0.0])])
