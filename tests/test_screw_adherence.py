"""Converged default plans stay within path_tolerance of the screw path, except where they say they left it.

The reference is independent of the planner's own curve functions: the screw path is sampled
densely with Pinocchio's ``SE3.Interpolate`` (T_start · exp6(s · log6(T_start⁻¹ T_goal))) and
the distance of each tip position to the polyline through those samples is computed here.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from planner import Robot, plan

SAMPLES = 2001  # polyline through the ScLERP positions: chords within ~1e-6 m of the curve for these arms
SLACK = 2e-4  # m: the planner measures against its own 257-sample polyline (chords within ~0.05 mm)

ARMS = [("baxter", None, 12), ("panda", None, 10), ("ur5", None, 10), ("kinova", None, 6), ("xarm7", None, 6)]


def _screw_positions(start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    a, b = pin.SE3(start), pin.SE3(goal)
    return np.array([pin.SE3.Interpolate(a, b, s).translation for s in np.linspace(0.0, 1.0, SAMPLES)])


def _distance_to_polyline(points: np.ndarray, curve: np.ndarray) -> np.ndarray:
    a, ab = curve[:-1], np.diff(curve, axis=0)
    length2 = np.maximum((ab * ab).sum(axis=1), 1e-300)
    out = np.empty(len(points))
    for k, p in enumerate(points):
        t = np.clip(((p - a) * ab).sum(axis=1) / length2, 0.0, 1.0)
        out[k] = np.sqrt((((a + t[:, None] * ab) - p) ** 2).sum(axis=1)).min()
    return out


def _clear_configuration(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    """A configuration inside the limits (shrunk 5 %) that keeps the default collision margin (the planner's
    start must; a goal configuration in collision is not a goal the planner may reach)."""
    for _ in range(500):
        q = robot.random_configuration(rng, 0.05)
        if not robot.collisions(q, margin=0.01):
            return q
    raise AssertionError(f"no collision-free configuration of {robot.name} in 500 draws")


def _cases():
    for name, tip, count in ARMS:
        for k in range(count):
            yield pytest.param(name, tip, 500 + k, id=f"{name}-{k}")


@pytest.fixture(scope="module")
def robots():
    return {}


@pytest.mark.parametrize("name, tip, seed", list(_cases()))
def test_converged_plans_stay_on_the_screw_path_except_where_they_say(robots, name, tip, seed):
    robot = robots.setdefault(name, Robot.from_example(name, tip=tip))
    rng = np.random.default_rng(seed)
    q0 = _clear_configuration(robot, rng)
    goal = robot.fk(_clear_configuration(robot, rng))
    result = plan(robot, q0, goal)  # with the default collision checks
    if not result.converged:
        pytest.skip(f"not converged ({result.status}): the rule is about converged plans")
    tolerance = result.options["path_tolerance"]
    positions = np.array([robot.fk(q)[:3, 3] for q in result.path])  # FK here, not the plan's poses
    distance = _distance_to_polyline(positions, _screw_positions(robot.fk(q0), goal))
    on_path = np.ones(len(distance), dtype=bool)
    left, back = result.extra.get("left_path_at"), result.extra.get("rejoined_path_at")
    if left is not None:  # the plan says it left the path between these two rows
        on_path[left + 1 : back] = False
    worst = int(np.argmax(np.where(on_path, distance, -1.0)))
    assert distance[worst] <= tolerance + SLACK, (
        f"row {worst} of {len(distance)} is {distance[worst] * 1e3:.2f} mm from the screw path "
        f"(path_tolerance {tolerance * 1e3:g} mm; the plan left it between {left} and {back}): {result.message}"
    )
    # path_deviation is the largest distance of all rows, off-path ones included.
    assert result.path_deviation == pytest.approx(distance.max(), abs=SLACK)
