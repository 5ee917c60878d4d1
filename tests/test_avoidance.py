"""Collision-aware plans, checked by an independent dense sampler.

The reference here is Pinocchio and coal called directly: the URDF's collision geometry read with
``pin.buildGeomFromUrdf``, reduced with ``pin.buildReducedModel`` like the robot, the SRDF's pairs
removed with ``pin.removeCollisionPairs``, obstacles added as coal shapes, and every path sampled
between its configurations (at most 0.005 rad apart) with ``pin.computeDistances`` — not the
planner's checker, its cache or its conservative-advancement bounds.
"""

from __future__ import annotations

import sys
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest

from planner import Robot, plan
from planner.errors import InvalidConfigurationError, InvalidOptionError
from planner.poe import PoeRobot
from planner.scene import Box, Scene, Sphere

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from benchmark import make_cases  # noqa: E402  (issue 5's protocol: the cases the benchmark runs)

README_Q0 = np.array([0, -0.55, 0, 0.75, 0, 1.26, 0])


def _readme_goal() -> np.ndarray:
    goal = np.eye(4)
    goal[:3, :3] = pin.Quaternion(0.0443, -0.5984, 0.7993, 0.0332).normalized().toRotationMatrix()
    goal[:3, 3] = [0.7463, 0.6413, -0.0374]
    return goal


class DenseReference:
    """Distances of a robot's bodies to obstacles (and to each other), straight from Pinocchio + coal."""

    def __init__(self, robot: Robot, obstacles=(), self_collision: bool = False) -> None:
        full = robot.full_model
        geom = pin.buildGeomFromUrdf(
            full, str(robot.urdf_path), pin.GeometryType.COLLISION, package_dirs=robot.package_dirs
        )
        locked = [j for j in range(1, full.njoints) if full.names[j] not in robot.joint_names]
        self.model, self.geom = pin.buildReducedModel(full, geom, locked, robot.full_q_reference)
        self.data = self.model.createData()
        robot_count = self.geom.ngeoms
        if self_collision:
            self.geom.addAllCollisionPairs()
            pin.removeCollisionPairs(self.model, self.geom, str(robot.srdf_path))
        moving = [i for i in range(robot_count) if self.geom.geometryObjects[i].parentJoint != 0]
        for obstacle in obstacles:
            if isinstance(obstacle, Sphere):
                shape = coal.Sphere(obstacle.radius)
            elif isinstance(obstacle, Box):
                shape = coal.Box(*obstacle.size)
            else:
                raise TypeError(obstacle)
            index = self.geom.addGeometryObject(pin.GeometryObject(obstacle.name, 0, 0, pin.SE3(obstacle.pose), shape))
            for i in moving:
                self.geom.addCollisionPair(pin.CollisionPair(i, index))
        self.gdata = pin.GeometryData(self.geom)
        self.robot = robot

    def distance(self, q: np.ndarray) -> float:
        pin.computeDistances(self.model, self.data, self.geom, self.gdata, self.robot.to_pinocchio(q))
        return min(r.min_distance for r in self.gdata.distanceResults)

    def path_distance(self, path: np.ndarray, spacing: float = 0.005) -> float:
        """Smallest distance over the path, sampled every ``spacing`` rad (max joint change) between rows."""
        best = self.distance(path[0])
        for a, b in zip(path[:-1], path[1:]):
            k = max(1, int(np.ceil(np.abs(b - a).max() / spacing)))
            for t in np.arange(1, k + 1) / k:
                best = min(best, self.distance(a + t * (b - a)))
        return best


@pytest.fixture(scope="module")
def baxter() -> Robot:
    return Robot.from_example("baxter")


def test_a_sphere_on_the_tips_own_path_ends_the_plan_with_collision(baxter):
    """The README's plan, a sphere where its tip passes halfway: ``collision``, named, and never entered.

    (Without a detour: with one, the plan goes around the sphere, ``tests/test_detour.py``.)
    """
    goal = _readme_goal()
    free = plan(baxter, README_Q0, goal, self_collision=False)
    assert free.converged
    ball = Sphere("ball", 0.04, free.poses[len(free.poses) // 2][:3, 3])
    scene = Scene([ball])
    reference = DenseReference(baxter, [ball])
    assert reference.path_distance(free.path) < 0  # without avoidance the gripper goes through it
    p = plan(baxter, README_Q0, goal, scene=scene, detour=False)
    assert p.status == "collision"
    assert "ball" in p.message and p.closest_pair[1] == "ball"
    assert 0 < p.progress < 1
    assert p.collision_checked
    assert reference.path_distance(p.path) >= 0.01 - 1e-6  # the margin held, between the rows too
    # min_clearance is the smallest distance over the path's rows (the reference at the rows agrees)
    rows = min(reference.distance(q) for q in p.path)
    assert p.min_clearance <= rows + 1e-6


def _elbow_case(robot: Robot):
    """Benchmark case 5 (seed 0) and a sphere just outside its elbow halfway: the free plan hits it."""
    case = make_cases(robot, "baxter", 6, 0)[5]
    free = plan(robot, case.q_start, case.goal, self_collision=False)
    q = free.path[len(free.path) // 2]
    pin.framesForwardKinematics(robot.model, robot.data, q)
    at = {
        n: robot.data.oMf[robot.model.getFrameId(n)].translation
        for n in ("left_upper_shoulder", "left_lower_elbow", "left_wrist")
    }
    axis = at["left_wrist"] - at["left_upper_shoulder"]
    axis /= np.linalg.norm(axis)
    out = at["left_lower_elbow"] - at["left_upper_shoulder"]
    out -= np.dot(out, axis) * axis
    centre = at["left_lower_elbow"] + 0.1 * out / np.linalg.norm(out)
    return case, free, Sphere("ball", 0.05, centre)


def test_an_obstacle_at_the_elbow_is_avoided_with_the_tip_on_the_screw_path(baxter):
    case, free, ball = _elbow_case(baxter)
    reference = DenseReference(baxter, [ball])
    assert free.converged and reference.path_distance(free.path) < 0  # the free plan's elbow hits the ball
    p = plan(baxter, case.q_start, case.goal, scene=Scene([ball]))
    assert p.converged, p.message
    assert p.extra["left_path_at"] is None  # a single pass: the redundancy did it, no join
    T = baxter.fk(p.path[-1])
    assert np.linalg.norm(T[:3, 3] - case.goal[:3, 3]) <= 1e-3
    assert reference.path_distance(p.path) >= 0.01 - 1e-6
    assert p.path_deviation <= 3e-3 + 1e-9
    assert float(np.abs(np.diff(p.path, axis=0)).max()) <= 0.05 + 1e-12


def _wall_between_rows(robot: Robot, path: np.ndarray) -> Box | None:
    """A 1 cm wall across the gripper's motion between two rows of ``path``, clear of every row by > 2 cm.

    Searched over the path's motions, wall sizes and shifts along the motion, with the reference only.
    """
    for i in range(len(path) - 1):
        a, b = path[i], path[i + 1]
        start, end = robot.fk(a)[:3, 3], robot.fk(b)[:3, 3]
        normal = (end - start) / np.linalg.norm(end - start)
        side = np.cross(normal, [0.0, 0.0, 1.0])
        frame = np.eye(4)
        frame[:3, 0], frame[:3, 1] = normal, side / np.linalg.norm(side)
        frame[:3, 2] = np.cross(frame[:3, 0], frame[:3, 1])
        for size in (0.02, 0.04):
            for shift in (0.5, 0.4, 0.6):
                frame[:3, 3] = robot.fk(a + shift * (b - a))[:3, 3]
                wall = Box("wall", [0.01, size, size], frame.copy())
                reference = DenseReference(robot, [wall])
                if min(reference.distance(q) for q in path) > 0.02 and reference.path_distance(path) < 0:
                    return wall
    return None


def test_a_thin_wall_crossed_only_between_two_rows_is_caught(baxter):
    """Big joint steps: a 1 cm wall that every row of the free plan clears by 2 cm but its motion crosses."""
    goal = _readme_goal()
    options = dict(max_joint_step=0.3, max_position_step=0.1, max_rotation_step=0.4)
    free = plan(baxter, README_Q0, goal, self_collision=False, **options)
    assert free.converged
    wall = _wall_between_rows(baxter, free.path)
    assert wall is not None  # (checking the rows alone would call the free plan clear)
    p = plan(baxter, README_Q0, goal, scene=Scene([wall]), **options)
    assert DenseReference(baxter, [wall]).path_distance(p.path) >= 0.01 - 1e-6
    assert p.status in ("collision", "converged")


def test_report_mode_paths_are_checked_afterwards(baxter):
    goal = _readme_goal()
    free = plan(baxter, README_Q0, goal, self_collision=False)
    ball = Sphere("ball", 0.04, free.poses[len(free.poses) // 2][:3, 3])
    p = plan(baxter, README_Q0, goal, mode="report", scene=Scene([ball]))
    reference = DenseReference(baxter, [ball])
    assert reference.path_distance(p.path) < 0.01  # the report's rule goes (almost) straight through
    assert p.status == "collision" and "ball" in p.message


def test_q0_in_collision_is_an_error_naming_the_pair(baxter):
    tip = baxter.fk(README_Q0)[:3, 3]
    with pytest.raises(InvalidConfigurationError, match="in collision.*ball|ball.*in collision"):
        plan(baxter, README_Q0, _readme_goal(), scene=Scene([Sphere("ball", 0.05, tip)]))
    for offset in ([0.0, 0.0, 0.16], [0.0, 0.0, -0.16], [0.16, 0.0, 0.0], [0.0, 0.16, 0.0], [0.0, -0.16, 0.0]):
        near = Scene([Sphere("ball", 0.05, tip + offset)])
        distance = DenseReference(baxter, near.obstacles).distance(README_Q0)
        if 0.005 < distance < 0.2:
            break
    assert 0.005 < distance < 0.2
    with pytest.raises(InvalidConfigurationError, match="collision_margin"):
        plan(baxter, README_Q0, _readme_goal(), scene=near, collision_margin=distance + 0.01)


def test_what_was_checked_is_said(baxter):
    goal = _readme_goal()
    checked = plan(baxter, README_Q0, goal)
    assert checked.collision_checked and np.isfinite(checked.min_clearance) and len(checked.closest_pair) == 2
    reference = DenseReference(baxter, self_collision=True)
    rows = min(reference.distance(q) for q in checked.path)
    # the planner's meshes are convex hulls (larger than the meshes): its distances are never larger
    assert checked.min_clearance <= rows + 1e-6
    unchecked = plan(baxter, README_Q0, goal, self_collision=False)
    assert not unchecked.collision_checked and np.isnan(unchecked.min_clearance)
    poe = PoeRobot.from_robot(baxter)
    assert not plan(poe, README_Q0, goal).collision_checked
    with pytest.raises(InvalidOptionError, match="no collision model"):
        plan(poe, README_Q0, goal, scene=Scene([Sphere("ball", 0.05, [2.0, 0.0, 0.0])]))


def test_collision_options_are_validated(baxter):
    for bad in (
        dict(collision_margin=-0.01),
        dict(influence_distance=0.0),
        dict(avoidance_gain=1.5),
        dict(self_collision="yes"),
    ):
        with pytest.raises(InvalidOptionError):
            plan(baxter, README_Q0, _readme_goal(), **bad)


def test_plans_on_random_cases_keep_the_margin(baxter):
    """Issue 5's cases with collision-free ends: every returned path keeps the margin, densely checked."""
    reference = DenseReference(baxter, self_collision=True)
    checked = 0
    for case in make_cases(baxter, "baxter", 24, 1):
        if baxter.collisions(case.q_start, margin=0.01) or baxter.collisions(case.q_goal, margin=0.01):
            continue
        p = plan(baxter, case.q_start, case.goal)
        assert p.status in ("converged", "collision", "joint_limit", "singular", "stalled"), p.message
        assert reference.path_distance(p.path, spacing=0.01) >= 0.01 - 1e-6, p.message
        checked += 1
    assert checked >= 6


def _run_cli(tmp_path, *argv):
    import subprocess

    return subprocess.run(
        [sys.executable, "-m", "planner.cli", *argv], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )


def test_cli_scene_end_to_end(tmp_path, baxter):
    """``planner plan --scene``: a sphere on the tip's path is gone around (a detour, exit 0); a sphere at the
    goal stops the plan (exit 1, status collision, the file says so); the same plan without the scene converges;
    ``--no-self-collision`` says nothing was checked."""
    goal = "0.7463,0.6413,-0.0374,0.0443,-0.5984,0.7993,0.0332"
    q0 = "0,-0.55,0,0.75,0,1.26,0"
    free = plan(baxter, README_Q0, _readme_goal(), self_collision=False)
    from planner.io import load_plan

    halfway = Sphere("ball", 0.04, free.poses[len(free.poses) // 2][:3, 3])
    at_goal = Sphere("ball", 0.04, free.poses[-1][:3, 3])
    Scene([halfway]).save(tmp_path / "scene.json")
    Scene([at_goal]).save(tmp_path / "goal_scene.json")
    base = ["plan", "--robot", "baxter", "--q0", q0, "--goal", goal]
    around = _run_cli(tmp_path, *base, "--scene", "scene.json", "--out", "around.json")
    assert around.returncode == 0, around.stderr
    saved, _ = load_plan(tmp_path / "around.json")
    assert saved.status == "converged" and "detour" in saved.message
    assert DenseReference(baxter, [halfway]).path_distance(saved.path) >= 0.01 - 1e-6
    blocked = _run_cli(tmp_path, *base, "--scene", "goal_scene.json", "--out", "plan.json")
    assert blocked.returncode == 1, blocked.stderr
    assert "collision" in blocked.stdout and "ball" in blocked.stdout
    assert len(blocked.stderr.strip().splitlines()) == 1
    saved, _ = load_plan(tmp_path / "plan.json")
    assert saved.status == "collision"
    assert DenseReference(baxter, [at_goal]).path_distance(saved.path) >= 0.01 - 1e-6
    clear = _run_cli(tmp_path, *base)
    assert clear.returncode == 0 and "clearance        : " in clear.stdout and "not checked" not in clear.stdout
    unchecked = _run_cli(tmp_path, *base, "--no-self-collision")
    assert unchecked.returncode == 0 and "clearance        : not checked" in unchecked.stdout
    (tmp_path / "bad.json").write_text('{"obstacles": [{"type": "cone", "name": "x"}]}')
    bad = _run_cli(tmp_path, *base, "--scene", "bad.json")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "cone" in bad.stderr


@pytest.mark.parametrize("suffix", [".json", ".csv", ".npz"])
def test_plan_files_keep_what_was_checked(tmp_path, baxter, suffix):
    from planner.io import load_plan, save_plan

    p = plan(baxter, README_Q0, _readme_goal())
    loaded, _ = load_plan(save_plan(p, tmp_path / f"plan{suffix}", robot=baxter))
    assert loaded.collision_checked and loaded.closest_pair == p.closest_pair
    assert loaded.min_clearance == pytest.approx(p.min_clearance, abs=1e-12)
    assert np.isfinite(loaded.min_clearance) and loaded.min_clearance >= 0.01


def test_a_plan_does_not_depend_on_earlier_queries(baxter):
    """The same plan, before and after other plans and queries on the same (cached) checker, bit for bit.

    coal warm-starts each pair from its previous query, and the checker caches distances: a plan
    resets both first, so it is a function of its inputs only. The case is one whose join is
    shaped by distance rows (found by the batch tests: without the reset it differs by ~1e-6).
    """
    from planner.batch import collision_free, random_cases

    cases = random_cases(baxter, 10, seed=7, accept=collision_free(baxter))
    case = cases[6]
    plan(baxter, cases[0].q0, cases[0].goal)
    first = plan(baxter, case.q0, case.goal)  # after case 0
    assert first.extra["collision"]["row_steps"] > 0  # distance rows shaped the steps: the delicate case
    for other in cases[:6]:  # after cases 0-5 and other queries on the same checker
        plan(baxter, other.q0, other.goal)
    rng = np.random.default_rng(1)
    for _ in range(20):
        baxter.clearance(baxter.random_configuration(rng, 0.05))
    again = plan(baxter, case.q0, case.goal)
    np.testing.assert_array_equal(again.path, first.path)
    assert again.status == first.status and again.min_clearance == first.min_clearance


def test_a_pair_whose_distance_barely_changes_does_not_push_the_tip_off_the_path():
    """UR5's wrist_2_link and ee_link stay about 2 cm apart whatever the joints do: inside the influence
    distance on every step, with a distance gradient near zero. Its null-space push must stay bounded,
    so the collision-aware plan follows the screw path as the unchecked one does (Pinocchio FK of the
    returned path against the ScLERP curve, computed here)."""
    ur5 = Robot.from_example("ur5")
    from planner.batch import collision_free, random_cases

    cases = random_cases(ur5, 40, seed=0, margin=0.05, accept=collision_free(ur5), stream="ur5")
    checked = []
    for case in cases[:12]:
        free = plan(ur5, case.q0, case.goal, self_collision=False)
        aware = plan(ur5, case.q0, case.goal)
        if free.converged and free.extra.get("left_path_at") is None and aware.extra["collision"]["row_steps"]:
            checked.append(case.id)
            start, goal = pin.SE3(ur5.fk(case.q0)), pin.SE3(case.goal)
            curve = np.array([(start * pin.exp6(s * pin.log6(start.inverse() * goal))).translation
                              for s in np.linspace(0, 1, 2001)])
            tips = np.array([ur5.fk(q)[:3, 3] for q in aware.path])
            far = max(np.min(np.linalg.norm(curve - p, axis=1)) for p in tips)
            assert aware.converged and far <= 3e-3 + 1e-4, (case.id, far, aware.message)
    assert len(checked) >= 2, "no single-pass case with distance rows: nothing was tested"
