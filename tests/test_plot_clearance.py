"""The clearance plot: its numbers against Pinocchio + coal called directly, and the figure that shows them.

The reference builds the collision world here: the URDF's collision geometry
(``pin.buildGeomFromUrdf``), reduced like the robot (``pin.buildReducedModel``), meshes replaced by
their convex hulls (what ``build_collision_model`` checks by default), the SRDF's pairs removed
with ``pin.removeCollisionPairs``, obstacles added as coal shapes at ``oMbase · pose``, and
``pin.computeDistances`` at each path configuration.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

from planner import Robot, plan
from planner.errors import InvalidOptionError
from planner.scene import Box, Cylinder, Scene, Sphere

pytest.importorskip("matplotlib", reason="the plot tests need the [plot] extra: pip install 'sclerp-planner[plot]'")
from matplotlib import image as mimage  # noqa: E402

from planner import plot  # noqa: E402

README_Q0 = np.array([0, -0.55, 0, 0.75, 0, 1.26, 0])


def _readme_goal() -> np.ndarray:
    goal = np.eye(4)
    goal[:3, :3] = pin.Quaternion(0.0443, -0.5984, 0.7993, 0.0332).normalized().toRotationMatrix()
    goal[:3, 3] = [0.7463, 0.6413, -0.0374]
    return goal


class Reference:
    """Per-row distances: each obstacle against the moving links, and the SRDF-filtered self pairs."""

    def __init__(self, robot: Robot, scene: Scene) -> None:
        full = robot.full_model
        geom = pin.buildGeomFromUrdf(
            full, str(robot.urdf_path), pin.GeometryType.COLLISION, package_dirs=list(robot.package_dirs)
        )
        locked = [j for j in range(1, full.njoints) if full.names[j] not in robot.joint_names]
        self.model, self.geom = pin.buildReducedModel(full, geom, locked, robot.full_q_reference)
        for g in self.geom.geometryObjects:
            if isinstance(g.geometry, coal.BVHModelBase):
                g.geometry.buildConvexHull(True, "Qt")
                g.geometry = g.geometry.convex
        self.geom.addAllCollisionPairs()
        pin.removeCollisionPairs(self.model, self.geom, str(robot.srdf_path))
        self.self_pairs = len(self.geom.collisionPairs)
        count = self.geom.ngeoms
        data = full.createData()
        pin.framesForwardKinematics(full, data, robot.full_configuration(np.zeros(robot.n)))
        oMbase = data.oMf[full.getFrameId(robot.base)]
        moving = [i for i in range(count) if self.geom.geometryObjects[i].parentJoint != 0]
        self.owner = ["self"] * self.self_pairs
        for o in scene:
            shape = {
                Box: lambda o: coal.Box(*o.size),
                Sphere: lambda o: coal.Sphere(o.radius),
                Cylinder: lambda o: coal.Cylinder(o.radius, o.length),
            }[type(o)](o)
            index = self.geom.addGeometryObject(pin.GeometryObject(o.name, 0, 0, oMbase * pin.SE3(o.pose), shape))
            for i in moving:
                self.geom.addCollisionPair(pin.CollisionPair(i, index))
                self.owner.append(o.name)
        self.gdata = pin.GeometryData(self.geom)
        self.data = self.model.createData()
        self.robot = robot

    def distances(self, q: np.ndarray) -> np.ndarray:
        pin.computeDistances(self.model, self.data, self.geom, self.gdata, self.robot.to_pinocchio(q))
        return np.array([r.min_distance for r in self.gdata.distanceResults])


@pytest.fixture(scope="module")
def baxter() -> Robot:
    return Robot.from_example("baxter")


@pytest.fixture(scope="module")
def case(baxter):
    """The README plan with a ball on its path (test_avoidance's case), a box under the arm and a post."""
    goal = _readme_goal()
    free = plan(baxter, README_Q0, goal, self_collision=False)
    scene = Scene().add_sphere("ball", 0.04, free.poses[len(free.poses) // 2][:3, 3])
    scene.add_box("table", [0.8, 0.8, 0.05], [0.8, 0.4, -0.4, 1, 0, 0, 0])
    scene.add_cylinder("post", 0.03, 0.6, [0.4, 0.9, 0.0, 0.9238795, 0.3826834, 0, 0])
    result = plan(baxter, README_Q0, goal, scene=scene)
    assert result.collision_checked and result.closest_pair[1] == "ball", result.closest_pair
    return result, scene


def test_clearance_series_is_coal_distance_at_each_configuration(baxter, case):
    result, scene = case
    c = plot.clearance_along(result, baxter, scene)
    ref = Reference(baxter, scene)
    rows = np.array([ref.distances(q) for q in result.path])  # (m+1, pairs)
    owner = np.array(ref.owner)
    # (to coal's accuracy: GJK stops at a relative 1e-6, and the checker starts it from the shapes'
    # bounding boxes where the reference's coal warm-starts, so the two agree to ~1e-7 m, not to rounding)
    np.testing.assert_allclose(c.distance, rows.min(axis=1), atol=2e-6)
    assert list(c.by_body) == ["ball", "table", "post", plot.SELF]
    for name in scene.names:
        np.testing.assert_allclose(c.by_body[name], rows[:, owner == name].min(axis=1), atol=2e-6)
    np.testing.assert_allclose(c.by_body[plot.SELF], rows[:, owner == "self"].min(axis=1), atol=2e-6)
    # the closest pair of the worst row, named as the planner names it (link, obstacle)
    k = int(np.argmin(rows.min(axis=1)))
    assert c.index == k and c.closest_pair[1] == owner[int(np.argmin(rows[k]))] == "ball"
    assert c.margin == result.options["collision_margin"] == 0.01
    # the planner's own summary is the same number (over the same rows)
    assert c.min_distance == pytest.approx(result.min_clearance, abs=1e-9)
    assert c.closest_pair == result.closest_pair


def test_clearance_figure_draws_the_series_the_margin_and_the_pair(baxter, case, tmp_path):
    result, scene = case
    c = plot.clearance_along(result, baxter, scene)
    fig = plot.clearance_figure(result, baxter, scene, clearance=c)
    ax = fig.axes[0]
    lines = {line.get_label(): line for line in ax.get_lines()}
    np.testing.assert_allclose(lines["minimum (all checked pairs)"].get_ydata(), c.distance)
    for name in scene.names:
        np.testing.assert_allclose(lines[f"to {name}"].get_ydata(), c.by_body[name])
    np.testing.assert_allclose(lines[plot.SELF].get_ydata(), c.by_body[plot.SELF])
    assert lines["margin 0.01 m"].get_ydata()[0] == pytest.approx(0.01)
    texts = " ".join(t.get_text() for t in ax.texts) + ax.get_title()
    a, b = result.closest_pair
    assert a in texts and b in texts and f"{c.min_distance:.4g} m" in texts
    # save_plots writes it (a real PNG) after the other three
    written = plot.save_plots(result, baxter, tmp_path / "run.png", scene=scene)
    assert [p.name for p in written] == ["run_path.png", "run_joints.png", "run_errors.png", "run_clearance.png"]
    img = mimage.imread(written[-1])
    assert img.shape[0] >= 400 and img.shape[1] >= 700
    assert 0.02 < np.mean(np.any(img[..., :3] < 0.9, axis=-1)) < 0.9


def test_without_the_scene_the_figure_says_the_plan_was_closer(baxter, case):
    """Plotting a scene plan without its scene: self pairs only, and the title says what is missing."""
    result, _ = case
    c = plot.clearance_along(result, baxter)
    assert list(c.by_body) == [plot.SELF] and c.min_distance > result.min_clearance
    title = plot.clearance_figure(result, baxter, clearance=c).axes[0].get_title()
    assert "pass the plan's scene" in title and "ball" in title


def test_no_clearance_figure_for_an_unchecked_plan(baxter, tmp_path):
    goal = baxter.fk(README_Q0 + 0.1)
    result = plan(baxter, README_Q0, goal, self_collision=False)
    assert not result.collision_checked
    written = plot.save_plots(result, baxter, tmp_path / "figs")
    assert [p.name for p in written] == ["path.png", "joints.png", "errors.png"]
    with pytest.raises(InvalidOptionError, match="no collision pairs"):
        plot.clearance_along(result, baxter)
