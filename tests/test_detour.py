"""Certified joint-space detours (planner.detour), alone and in the planner's join, against a dense reference.

The reference is ``DenseReference`` of ``tests/test_avoidance.py``: Pinocchio and coal called
directly on the URDF's geometry (the SRDF's pairs removed, the obstacles added as coal shapes),
every path sampled so that no joint moves more than 0.005 rad between samples — not the
planner's checker, its distance cache or its conservative-advancement bounds.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_avoidance import README_Q0, DenseReference, _readme_goal

from planner import Robot, plan
from planner.detour import densify, find_detour, path_length
from planner.errors import InvalidConfigurationError, InvalidOptionError
from planner.scene import Box, Scene, Sphere

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from benchmark import make_cases  # noqa: E402  (issue 5's protocol, as the collision benchmark draws it)

MARGIN = 0.01
STEP = 0.05
#: A configuration of Baxter's left arm whose tip is ~0.5 m from README_Q0's, the straight line between them clear.
Q_END = np.array([0.7, -0.2, -0.6, 1.3, 0.4, 0.6, 0.3])
ARM = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]


@pytest.fixture(scope="module")
def baxter() -> Robot:
    return Robot.from_example("baxter")


def _obstacle_on_the_line(robot: Robot, kind: str, q_a: np.ndarray, q_b: np.ndarray):
    """A ball where the tip passes halfway along q_a → q_b, or a 2 cm wall across the tip's motion at 35 %."""

    def tip(t: float) -> np.ndarray:
        return robot.fk(q_a + t * (q_b - q_a))[:3, 3]

    if kind == "ball":
        return Sphere("ball", 0.05, tip(0.5))
    motion = tip(0.4) - tip(0.3)
    x = motion / np.linalg.norm(motion)
    y = np.cross([0.0, 0.0, 1.0], x)
    y /= np.linalg.norm(y)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    pose[:3, 3] = tip(0.35)
    return Box("wall", (0.02, 0.15, 0.15), pose)


def _certify(robot: Robot, obstacles):
    checker = robot.collision_model.checker(Scene(list(obstacles)), self_collision=True)
    return lambda a, b: checker.motion_clearance(a, b, MARGIN)


def _sample_spacing(path: np.ndarray) -> float:
    return float(np.abs(np.diff(path, axis=0)).max())


@pytest.mark.parametrize("kind", ["ball", "wall"])
def test_a_detour_goes_around_an_obstacle_on_the_straight_line(baxter, kind):
    obstacle = _obstacle_on_the_line(baxter, kind, README_Q0, Q_END)
    reference = DenseReference(baxter, [obstacle], self_collision=True)
    assert min(reference.distance(README_Q0), reference.distance(Q_END)) > MARGIN  # both ends are clear
    assert reference.path_distance(np.array([README_Q0, Q_END])) < 0  # the straight line goes through it
    d = find_detour(_certify(baxter, [obstacle]), README_Q0, Q_END, baxter.lower, baxter.upper, STEP)
    assert d.found and d.reason == "found"
    assert np.array_equal(d.path[0], README_Q0) and np.array_equal(d.path[-1], Q_END)
    assert np.all(d.path >= baxter.lower) and np.all(d.path <= baxter.upper)
    assert _sample_spacing(d.path) <= STEP + 1e-12
    assert reference.path_distance(d.path) >= MARGIN - 1e-6  # between the rows too
    # the counters and the length say what was done
    assert d.samples >= 1 and d.nodes >= 2 and d.edges_checked >= 2 and d.seconds > 0
    assert d.length == pytest.approx(float(np.linalg.norm(np.diff(d.path, axis=0), axis=1).sum()))
    assert d.length > np.linalg.norm(Q_END - README_Q0)  # a detour is longer than the straight line
    # the waypoints are the path's corners: every densified row lies on an edge between two of them
    corners = d.waypoints
    assert np.array_equal(corners[0], README_Q0) and np.array_equal(corners[-1], Q_END)
    assert np.allclose(densify(corners, STEP), d.path, atol=1e-15)
    # seeded: a fresh checker gives the same detour
    again = find_detour(_certify(baxter, [obstacle]), README_Q0, Q_END, baxter.lower, baxter.upper, STEP)
    assert np.array_equal(again.path, d.path)


def test_a_clear_straight_line_is_its_own_detour(baxter):
    d = find_detour(_certify(baxter, []), README_Q0, Q_END, baxter.lower, baxter.upper, STEP)
    assert d.found and d.samples == 0 and d.edges_checked == 1 and len(d.waypoints) == 2
    k = int(np.ceil(np.abs(Q_END - README_Q0).max() / STEP))
    assert len(d.path) == k + 1
    assert np.allclose(d.path, README_Q0 + np.linspace(0, 1, k + 1)[:, None] * (Q_END - README_Q0), atol=1e-15)


def test_a_joint_without_limits_is_sampled_within_a_turn_of_the_ends(baxter):
    obstacle = _obstacle_on_the_line(baxter, "ball", README_Q0, Q_END)
    lower, upper = baxter.lower.copy(), baxter.upper.copy()
    lower[0], upper[0] = -np.inf, np.inf  # as a continuous joint's
    d = find_detour(_certify(baxter, [obstacle]), README_Q0, Q_END, lower, upper, STEP, max_samples=2000)
    assert d.found
    low, high = min(README_Q0[0], Q_END[0]) - np.pi, max(README_Q0[0], Q_END[0]) + np.pi
    assert np.all(d.path[:, 0] >= low) and np.all(d.path[:, 0] <= high)
    assert DenseReference(baxter, [obstacle], self_collision=True).path_distance(d.path) >= MARGIN - 1e-6


def test_a_detour_that_cannot_exist_ends_within_its_bounds(baxter):
    """Only the first joint may move (the others' limits pinned at the ends): the ball leaves no way around."""
    q_a, q_b = README_Q0.copy(), README_Q0.copy()
    q_a[0], q_b[0] = -0.6, 0.6
    ball = _obstacle_on_the_line(baxter, "ball", q_a, q_b)
    reference = DenseReference(baxter, [ball], self_collision=True)
    assert reference.path_distance(np.array([q_a, q_b])) < 0
    lower, upper = q_a.copy(), q_a.copy()
    lower[0], upper[0] = baxter.lower[0], baxter.upper[0]
    started = time.perf_counter()
    d = find_detour(_certify(baxter, [ball]), q_a, q_b, lower, upper, STEP, max_samples=200)
    assert not d.found and d.reason == "samples" and d.samples == 200
    assert time.perf_counter() - started < 10.0
    assert d.path.shape == (1, 7) and np.array_equal(d.path[0], q_a) and d.length == 0.0


def test_the_other_bounds_end_the_search(baxter):
    obstacle = _obstacle_on_the_line(baxter, "ball", README_Q0, Q_END)
    certify = _certify(baxter, [obstacle])
    args = (README_Q0, Q_END, baxter.lower, baxter.upper, STEP)
    late = find_detour(certify, *args, deadline=time.perf_counter() - 1.0)
    assert not late.found and late.reason == "time" and late.samples == 0
    few = find_detour(certify, *args, max_configurations=5)  # fewer than the straight line needs
    assert not few.found and few.reason == "configurations"
    none = find_detour(certify, *args, max_samples=0)
    assert not none.found and none.reason == "samples" and none.edges_checked == 1


def test_bad_input_is_refused(baxter):
    certify = _certify(baxter, [])
    outside = README_Q0.copy()
    outside[3] = baxter.upper[3] + 0.1
    with pytest.raises(InvalidConfigurationError, match=r"q_to\[3\].*outside the joint limits"):
        find_detour(certify, README_Q0, outside, baxter.lower, baxter.upper, STEP)
    with pytest.raises(InvalidConfigurationError, match="expected 7"):
        find_detour(certify, README_Q0, Q_END[:6], baxter.lower, baxter.upper, STEP)
    with pytest.raises(InvalidOptionError, match="max_step"):
        find_detour(certify, README_Q0, Q_END, baxter.lower, baxter.upper, 0.0)
    with pytest.raises(InvalidOptionError, match="max_samples"):
        find_detour(certify, README_Q0, Q_END, baxter.lower, baxter.upper, STEP, max_samples=-1)
    for options in (dict(detour="yes"), dict(detour_samples=0), dict(detour_samples=2.5)):
        with pytest.raises(InvalidOptionError, match=next(iter(options))):
            plan(baxter, README_Q0, _readme_goal(), **options)


def test_densify_and_length_agree_with_the_geometry():
    corners = np.array([[0.0, 0.0], [0.3, 0.0], [0.3, 0.4]])
    path = densify(corners, 0.1)
    assert len(path) == 1 + 3 + 4 and np.array_equal(path[3], corners[1]) and np.array_equal(path[-1], corners[2])
    assert path_length(path) == pytest.approx(0.7)


# ------------------------------------------------------------------------------- in the planner


def _check_plan_path(robot: Robot, p, reference: DenseReference, goal: np.ndarray) -> None:
    """Converged, within tolerance at the end, inside the limits, steps ≤ max_joint_step, the margin kept densely."""
    assert p.converged, p.message
    T = robot.fk(p.path[-1])
    assert np.linalg.norm(T[:3, 3] - goal[:3, 3]) <= 1e-3
    assert np.all(p.path >= robot.lower - 1e-12) and np.all(p.path <= robot.upper + 1e-12)
    assert _sample_spacing(p.path) <= STEP + 1e-12
    assert reference.path_distance(p.path) >= MARGIN - 1e-6


def test_a_sphere_on_the_tips_path_is_gone_around_by_a_detour(baxter):
    """The README's plan with a sphere halfway on its tip's path: it used to stop there ("collision")."""
    goal = _readme_goal()
    free = plan(baxter, README_Q0, goal, self_collision=False)
    ball = Sphere("ball", 0.04, free.poses[len(free.poses) // 2][:3, 3])
    reference = DenseReference(baxter, [ball], self_collision=True)
    assert reference.path_distance(free.path) < 0
    stopped = plan(baxter, README_Q0, goal, scene=Scene([ball]), detour=False)
    assert stopped.status == "collision" and "detour" not in stopped.extra and "detour" not in stopped.message
    p = plan(baxter, README_Q0, goal, scene=Scene([ball]))
    _check_plan_path(baxter, p, reference, goal)
    detour = p.extra["detour"]
    assert detour["found"] and detour["configurations"] >= 1 and detour["seconds"] > 0
    assert f"detour of {detour['configurations']} configurations" in p.message
    assert {"samples", "nodes", "edges_checked", "length"} <= set(detour)
    # the detour's rows are in the path, after the joint line's start (the reconfiguration's end)
    start = p.extra["joint_line_at"]
    assert p.extra["rejoined_path_at"] - start == detour["configurations"]


def _benchmark_case(robot: Robot, index: int):
    """Case ``index`` of the collision benchmark (``scripts/benchmark_collision.py``) for Baxter, and its scene."""
    scene = Scene.load(Path(__file__).resolve().parents[1] / "scripts" / "scenes" / "baxter_tabletop.json")
    cases = make_cases(robot, "baxter", index + 1, 0, accept=lambda q: not robot.collisions(q, scene, margin=MARGIN))
    return cases[index], scene


def test_a_join_line_through_the_robots_body_is_replaced_by_a_detour(baxter):
    """Benchmark case 5: the screw path is blocked at a joint limit, and the joint line of the join would cross
    Baxter's own torso; the plan used to end "collision", it now converges by a detour."""
    case, scene = _benchmark_case(baxter, 5)
    options = dict(scene=scene, position_tolerance=1e-3, rotation_tolerance=1e-3)
    stopped = plan(baxter, case.q_start, case.goal, detour=False, **options)
    assert stopped.status == "collision" and "joint-space line" in stopped.message
    p = plan(baxter, case.q_start, case.goal, **options)
    reference = DenseReference(baxter, list(scene), self_collision=True)
    _check_plan_path(baxter, p, reference, case.goal)
    assert p.extra["detour"]["found"] and "detour" in p.message
    assert p.iterations <= p.options["max_iterations"]


def test_an_enclosed_goal_configuration_fails_quickly_with_collision(baxter):
    """One planned joint (the rest locked at README_Q0): a ball between q0 and the goal configuration encloses
    it, so no detour exists; the plan ends "collision" within the detour's sample bound, in seconds."""
    one = Robot.from_example("baxter", joints=["left_s0"], locked=dict(zip(ARM[1:], README_Q0[1:])))
    q0, q_goal = np.array([-0.6]), np.array([0.6])
    ball = Sphere("ball", 0.05, one.fk(np.zeros(1))[:3, 3])
    started = time.perf_counter()
    p = plan(one, q0, one.fk(q_goal), scene=Scene([ball]), detour_samples=200)
    assert time.perf_counter() - started < 10.0
    assert p.status == "collision"
    detour = p.extra["detour"]
    assert not detour["found"] and detour["reason"] == "samples" and detour["samples"] == 200
    assert "detour" in p.message and "detour_samples = 200" in p.message
    assert DenseReference(one, [ball], self_collision=True).path_distance(p.path) >= MARGIN - 1e-6
    without = plan(one, q0, one.fk(q_goal), scene=Scene([ball]), detour=False)
    assert without.status == "collision" and without.message == p.message.split("; a backward pass")[0]
    assert np.array_equal(without.path, p.path)
