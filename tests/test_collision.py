"""Tests of planner.collision against independent references.

References: the URDF's collision elements read with yourdfpy and placed with yourdfpy's own
forward kinematics, turned into coal shapes and measured with ``coal.distance`` /
``coal.collide`` here in the test; analytic sphere and box distances; the SRDF parsed with
ElementTree; Pinocchio's ``removeCollisionPairs`` on a fresh geometry model; finite
differences; dense sampling of points on the bodies along joint-space segments.
"""

from __future__ import annotations

import pickle
import xml.etree.ElementTree as ET
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest
import yourdfpy
from conftest import thin_sheet_across

from planner import Robot
from planner.collision import (
    DisabledPair,
    build_collision_model,
    disabled_pairs,
    point_jacobian,
    read_srdf,
    write_srdf,
)
from planner.errors import CollisionError, InvalidOptionError, RobotError, SceneError
from planner.scene import Scene

# ---------------------------------------------------------------------------------------------
# independent references: URDF collision shapes, placed by yourdfpy
# ---------------------------------------------------------------------------------------------
_URDFS: dict[str, yourdfpy.URDF] = {}


def _urdf(robot: Robot) -> yourdfpy.URDF:
    key = str(robot.urdf_path)
    if key not in _URDFS:
        _URDFS[key] = yourdfpy.URDF.load(key, build_scene_graph=True, load_meshes=False, load_collision_meshes=False)
    return _URDFS[key]


def _mesh_file(robot: Robot, filename: str) -> Path:
    if filename.startswith("package://"):
        rest = filename[len("package://") :]
        for d in robot.package_dirs:
            if (Path(d) / rest).is_file():
                return Path(d) / rest
    return (robot.urdf_path.parent / filename).resolve()


def urdf_shapes(robot: Robot) -> list[tuple[str, int, object, np.ndarray, np.ndarray]]:
    """(link, index, coal shape, link-frame origin (4, 4), sample points (3, m) in the link frame)."""
    key = str(robot.urdf_path)
    if key not in _SHAPES:
        _SHAPES[key] = _read_shapes(robot)
    return _SHAPES[key]


_SHAPES: dict[str, list] = {}


def _read_shapes(robot: Robot) -> list[tuple[str, int, object, np.ndarray, np.ndarray]]:
    out = []
    for link in _urdf(robot).robot.links:
        for i, c in enumerate(link.collisions):
            g = c.geometry
            origin = np.eye(4) if c.origin is None else np.asarray(c.origin)
            if g.box is not None:
                half = np.asarray(g.box.size) / 2
                shape = coal.Box(*g.box.size)
                pts = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
            elif g.cylinder is not None:
                r, h = g.cylinder.radius, g.cylinder.length
                shape = coal.Cylinder(r, h)
                a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
                rim = np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros_like(a)])
                pts = np.vstack([rim + [0, 0, h / 2], rim - [0, 0, h / 2]])
            elif g.sphere is not None:
                r = g.sphere.radius
                shape = coal.Sphere(r)
                pts = r * np.vstack([np.eye(3), -np.eye(3), np.ones((1, 3)) / np.sqrt(3)])
            else:
                scale = np.ones(3) if g.mesh.scale is None else np.broadcast_to(np.asarray(g.mesh.scale, float), 3)
                path = _mesh_file(robot, g.mesh.filename)
                shape = coal.MeshLoader().load(str(path), np.asarray(scale, dtype=float))
                import trimesh

                loaded = trimesh.load(str(path), force="mesh")
                pts = np.asarray(loaded.vertices) * scale
                if len(pts) > 400:
                    pts = pts[np.random.default_rng(0).choice(len(pts), 400, replace=False)]
            out.append((link.name, i, shape, origin, origin[:3, :3] @ pts.T + origin[:3, 3:4]))
    return out


def link_poses(robot: Robot, q: np.ndarray) -> dict[str, np.ndarray]:
    """World (URDF root) pose of every link at q (planned) + the robot's locked values, by yourdfpy."""
    urdf = _urdf(robot)
    cfg = {name: 0.0 for name in urdf.actuated_joint_names}
    cfg.update({k: v for k, v in robot.locked.items() if k in cfg})
    cfg.update(dict(zip(robot.joint_names, np.asarray(q, dtype=float))))
    urdf.update_cfg(cfg)
    root = urdf.base_link
    return {link.name: np.array(urdf.get_transform(link.name, root)) for link in urdf.robot.links}


def coal_pose(T: np.ndarray) -> coal.Transform3s:
    return coal.Transform3s(np.asarray(T[:3, :3], dtype=float), np.asarray(T[:3, 3], dtype=float))


def moving_links(robot: Robot) -> set[str]:
    """Links below the first planned joint (found from the URDF tree)."""
    urdf = _urdf(robot)
    children: dict[str, list] = {}
    for j in urdf.robot.joints:
        children.setdefault(j.parent, []).append(j)
    first = next(j for j in urdf.robot.joints if j.name == robot.joint_names[0])
    out, stack = set(), [first.child]
    while stack:
        link = stack.pop()
        out.add(link)
        stack += [j.child for j in children.get(link, [])]
    return out


def reference_distances(robot: Robot, q: np.ndarray, shape, oMshape: np.ndarray) -> dict[str, float]:
    """Coal distance from each moving link's URDF shapes to one obstacle, by link."""
    poses = link_poses(robot, q)
    movers = moving_links(robot)
    out: dict[str, float] = {}
    for link, _, s, origin, _ in urdf_shapes(robot):
        if link in movers:
            res = coal.DistanceResult()
            placed = coal_pose(poses[link] @ origin)
            d = coal.distance(s, placed, shape, coal_pose(oMshape), coal.DistanceRequest(), res)
            out[link] = min(out.get(link, np.inf), d)
    return out


def reference_distance(robot: Robot, q: np.ndarray, shape, oMshape: np.ndarray) -> tuple[float, set[str]]:
    """Smallest of :func:`reference_distances` and the links within 1e-6 of it."""
    by_link = reference_distances(robot, q, shape, oMshape)
    best = min(by_link.values())
    return best, {link for link, d in by_link.items() if d <= best + 1e-6}


# ---------------------------------------------------------------------------------------------
# fixtures
# ---------------------------------------------------------------------------------------------
Q_TYPICAL = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])


@pytest.fixture(scope="module")
def baxter() -> Robot:
    return Robot.from_example("baxter")


@pytest.fixture(scope="module")
def prismatic(prismatic_collision_urdf) -> Robot:
    return Robot.from_urdf(prismatic_collision_urdf, tip="tool")


# ---------------------------------------------------------------------------------------------
# the model
# ---------------------------------------------------------------------------------------------
def _srdf_disabled(path: Path) -> set[frozenset]:
    root = ET.parse(path).getroot()
    return {frozenset((e.get("link1"), e.get("link2"))) for e in root.iter("disable_collisions")}


def test_from_example_finds_the_srdf():
    for name, filename in (("baxter", "baxter_manipulation.srdf"), ("panda", "panda.srdf"), ("ur5", "ur5.srdf")):
        robot = Robot.from_example(name)
        assert robot.srdf_path is not None and robot.srdf_path.name == filename
        assert robot.srdf_path.parent.name == "srdf" and robot.srdf_path.is_file()


def test_baxter_model_pairs_follow_urdf_and_srdf(baxter):
    """Geometries = the URDF's collision elements; active pairs = different joints minus the SRDF's pairs."""
    model = baxter.collision_model
    shapes = urdf_shapes(baxter)
    assert model.n_geometries == len(shapes) == 41
    assert model.source == "srdf"
    assert baxter.collision_model is model  # built once
    disabled = _srdf_disabled(baxter.srdf_path)
    gm = model.geometry_model
    links = [baxter.model.frames[g.parentFrame].name for g in gm.geometryObjects]
    joints = [g.parentJoint for g in gm.geometryObjects]
    expected = {
        (a, b)
        for a in range(gm.ngeoms)
        for b in range(a + 1, gm.ngeoms)
        if joints[a] != joints[b] and frozenset((links[a], links[b])) not in disabled
    }
    actual = {(cp.first, cp.second) for cp in gm.collisionPairs}
    assert actual == expected
    # Locked bodies are fixed (joint 0); every left-arm body moves; no pair of two fixed bodies.
    assert all(joints[links.index(n)] == 0 for n in ("torso", "pedestal", "right_upper_shoulder", "head"))
    assert all(joints[links.index(n)] > 0 for n in ("left_upper_shoulder", "left_wrist", "l_gripper_l_finger"))
    assert all(joints[a] + joints[b] > 0 for a, b in actual)


def test_from_urdf_srdf_errors(tmp_path, baxter):
    with pytest.raises(RobotError, match="does not exist"):
        Robot.from_urdf(baxter.urdf_path, tip="left_gripper", srdf=tmp_path / "missing.srdf")
    bad = tmp_path / "bad.srdf"
    bad.write_text("<robot><disable_collisions link1='a'")
    with pytest.raises(RobotError, match="cannot read SRDF"):
        Robot.from_urdf(baxter.urdf_path, tip="left_gripper", srdf=bad)
    unknown = tmp_path / "unknown.srdf"
    unknown.write_text('<robot name="b"><disable_collisions link1="torso" link2="no_such_link"/></robot>')
    with pytest.raises(RobotError, match="no_such_link"):
        Robot.from_urdf(baxter.urdf_path, tip="left_gripper", srdf=unknown)


def test_robot_without_collision_geometry():
    robot = Robot.from_urdf(Path(__file__).resolve().parents[1] / "urdf" / "prismatic_arm.urdf", tip="tool")
    model = robot.collision_model
    assert not model.has_geometry and model.n_pairs == 0 and model.source == "none"
    q = robot.neutral()
    assert robot.collisions(q) == [] and robot.clearance(q) == (np.inf, ("", ""))
    check = model.checker().motion_clearance(q, q + 0.1)
    assert check.clear and check.queries == 0


def test_pickled_robot_rebuilds_the_same_model(baxter):
    scene = Scene().add_sphere("ball", 0.1, [0.6, 0.4, 0.2])
    before = baxter.clearance(Q_TYPICAL, scene)
    copy = pickle.loads(pickle.dumps(baxter))
    assert copy._collision is None  # not pickled: rebuilt on first use
    assert copy.clearance(Q_TYPICAL, scene) == before
    assert copy.collision_model.n_pairs == baxter.collision_model.n_pairs


# ---------------------------------------------------------------------------------------------
# hand-placed configurations, against coal called here on the URDF's shapes
# ---------------------------------------------------------------------------------------------
def test_gripper_inside_a_box_collides(baxter):
    tip = baxter.fk(Q_TYPICAL)
    scene = Scene().add_box("crate", [0.12, 0.12, 0.12], tip)
    pairs = baxter.collisions(Q_TYPICAL, scene)
    crate_pairs = [p for p in pairs if p[1] == "crate"]
    assert crate_pairs, pairs
    box_world = baxter.base_pose @ tip
    poses = link_poses(baxter, Q_TYPICAL)
    for link, _ in crate_pairs:
        hits = [
            coal.collide(
                s,
                coal_pose(poses[link] @ o),
                coal.Box(0.12, 0.12, 0.12),
                coal_pose(box_world),
                coal.CollisionRequest(),
                coal.CollisionResult(),
            )
            for name, _, s, o, _ in urdf_shapes(baxter)
            if name == link
        ]
        assert any(hits), link
    assert ("l_gripper_l_finger_tip", "crate") in pairs


def test_box_5cm_clear_of_the_gripper(baxter):
    """A box placed 5 cm beyond the gripper: the distance matches coal on the URDF's shapes."""
    tip = baxter.fk(Q_TYPICAL)
    box = coal.Box(0.2, 0.2, 0.1)
    offset = 0.2
    for _ in range(3):  # solve offset so that the reference distance is 0.05 m
        pose = tip.copy()
        pose[:3, 3] += offset * tip[:3, 2]
        d, _ = reference_distance(baxter, Q_TYPICAL, box, baxter.base_pose @ pose)
        offset += 0.05 - d
    scene = Scene().add_box("wall", [0.2, 0.2, 0.1], pose)
    checker = baxter.collision_model.checker(scene, self_collision=False)
    distance, pair = checker.clearance(Q_TYPICAL)
    ref, links = reference_distance(baxter, Q_TYPICAL, box, baxter.base_pose @ pose)
    assert ref == pytest.approx(0.05, abs=1e-6)
    assert distance == pytest.approx(ref, abs=1e-6) and pair[1] == "wall" and pair[0] in links
    assert checker.collisions(Q_TYPICAL, margin=0.049) == []
    assert {(link, "wall") for link in links} <= set(checker.collisions(Q_TYPICAL, margin=0.051))
    # The nearest points are 5 cm apart along the normal, in the base frame.
    dist = checker.distances(Q_TYPICAL)
    k = int(np.argmin(dist.distance))
    np.testing.assert_allclose(dist.point_b[k] - dist.point_a[k], dist.distance[k] * dist.normal[k], atol=1e-6)
    assert dist.joint_a[k] == 7 and dist.joint_b[k] == 0  # the gripper moves with left_w2


def _find(baxter: Robot, want, seed: int = 3, tries: int = 4000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    for _ in range(tries):
        q = baxter.random_configuration(rng, 0.05)
        if want(q):
            return q
    raise AssertionError("no configuration found")


def _link_hits(robot: Robot, q: np.ndarray, link_a: str, link_b: str) -> bool:
    """Whether any URDF collision shape of link_a collides with one of link_b at q (coal, yourdfpy FK)."""
    poses = link_poses(robot, q)
    shapes = urdf_shapes(robot)
    return any(
        coal.collide(
            sa, coal_pose(poses[a] @ oa), sb, coal_pose(poses[b] @ ob), coal.CollisionRequest(), coal.CollisionResult()
        )
        for a, _, sa, oa, _ in shapes
        if a == link_a
        for b, _, sb, ob, _ in shapes
        if b == link_b
    )


def test_touching_its_own_torso():
    """With the exact meshes (convex=False), the checker's torso contacts are coal's on the URDF mesh."""
    baxter = Robot.from_example("baxter")
    baxter.collision_model = build_collision_model(baxter, convex=False)
    q = _find(baxter, lambda q: any("torso" in p for p in baxter.collisions(q)))
    pair = next(p for p in baxter.collisions(q) if "torso" in p)
    other = pair[1] if pair[0] == "torso" else pair[0]
    assert _link_hits(baxter, q, other, "torso"), pair
    # A configuration where the checker sees no collision: coal agrees for that link pair.
    free = _find(baxter, lambda q: baxter.collisions(q) == [], seed=4)
    assert not _link_hits(baxter, free, other, "torso")
    assert baxter.clearance(free)[0] > 0


def test_sphere_and_box_obstacles_against_analytic_distances(prismatic):
    """prismatic_arm's flange is a box; its base a cylinder: distances to a sphere and a box, analytically."""
    rng = np.random.default_rng(5)
    links = {name: (s, o) for name, _, s, o, _ in urdf_shapes(prismatic)}
    flange_box, flange_origin = links["flange"]
    half = np.array(flange_box.halfSide)
    for _ in range(10):
        q = prismatic.random_configuration(rng, 0.05)
        oMflange = link_poses(prismatic, q)["flange"] @ flange_origin
        centre = oMflange[:3, 3] + oMflange[:3, :3] @ rng.uniform(-1, 1, 3) * 0.3
        local = oMflange[:3, :3].T @ (centre - oMflange[:3, 3])
        outside = np.linalg.norm(np.maximum(np.abs(local) - half, 0.0))
        if outside < 0.06:
            continue
        scene = Scene().add_sphere("ball", 0.05, centre)
        checker = prismatic.collision_model.checker(scene, self_collision=False)
        names = checker.pair_names
        k = names.index(("flange", "ball"))
        dist = checker.distances(q, [k])
        assert dist.distance[0] == pytest.approx(outside - 0.05, abs=1e-6)  # point-box distance minus radius
        assert np.linalg.norm(dist.point_b[0] - centre) == pytest.approx(0.05, abs=1e-6)
        np.testing.assert_allclose(dist.point_b[0], centre - 0.05 * dist.normal[0], atol=1e-6)
    # A box obstacle above the base cylinder (radius 0.08, top at z = 0.1): gap = its bottom − 0.1.
    scene = Scene().add_box("lid", [0.3, 0.3, 0.02], [0, 0, 0.3, 1, 0, 0, 0])
    checker = prismatic.collision_model.checker(scene, self_collision=False)
    assert not any("base_link" in p for p in checker.pair_names)  # the fixed base is not checked against obstacles
    q = np.zeros(prismatic.n)
    ref = min(reference_distance(prismatic, q, coal.Box(0.3, 0.3, 0.02), np.eye(4) @ _translation([0, 0, 0.3]))[0], 1)
    assert checker.clearance(q)[0] == pytest.approx(ref, abs=1e-6)


def _translation(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def test_obstacle_poses_are_in_the_base_frame():
    """Baxter with base = left_arm_mount (not the URDF root): a sphere's position is read in that frame."""
    robot = Robot.from_example("baxter", base="left_arm_mount")
    assert not np.allclose(robot.base_pose, np.eye(4))
    q = Q_TYPICAL
    tip = robot.fk(q)
    centre = tip[:3, 3] + 0.25 * tip[:3, 2]
    scene = Scene().add_sphere("ball", 0.04, centre)
    checker = robot.collision_model.checker(scene, self_collision=False)
    poses = link_poses(robot, q)
    world = poses["left_arm_mount"] @ np.append(centre, 1.0)  # yourdfpy: base link's pose in the root frame
    ref, links = reference_distance(robot, q, coal.Sphere(0.04), _translation(world[:3]))
    distance, pair = checker.clearance(q)
    assert distance == pytest.approx(ref, abs=1e-6) and pair[1] == "ball" and pair[0] in links
    dist = checker.distances(q)
    k = int(np.argmin(dist.distance))
    assert np.linalg.norm(dist.point_b[k] - centre) == pytest.approx(0.04, abs=1e-6)  # base-frame points
    # the same obstacle given in the root frame to a root-based robot gives the same distance
    root_robot = Robot.from_example("baxter")
    scene_root = Scene().add_sphere("ball", 0.04, world[:3])
    assert root_robot.collision_model.checker(scene_root, False).clearance(q)[0] == pytest.approx(ref, abs=1e-6)


def test_mesh_obstacle(tmp_path, baxter):
    import trimesh

    path = tmp_path / "block.stl"
    trimesh.creation.box(extents=(0.1, 0.1, 0.1)).export(path)
    tip = baxter.fk(Q_TYPICAL)
    pose = tip.copy()
    pose[:3, 3] += 0.3 * tip[:3, 2]
    mesh_scene = Scene().add_mesh("block", path, pose)
    box_ref, _ = reference_distance(baxter, Q_TYPICAL, coal.Box(0.1, 0.1, 0.1), baxter.base_pose @ pose)
    d_mesh, pair = baxter.collision_model.checker(mesh_scene, False).clearance(Q_TYPICAL)
    assert pair[1] == "block" and d_mesh == pytest.approx(box_ref, abs=1e-6)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_convex_hulls_are_conservative(name):
    """Hull distances never exceed the mesh distances (the hull holds the mesh), and are much cheaper."""
    robot = Robot.from_example(name)
    hull = robot.collision_model.checker()
    mesh = build_collision_model(robot, convex=False).checker()
    assert robot.collision_model.convex and hull.pair_names == mesh.pair_names
    rng = np.random.default_rng(9)
    for _ in range(5):
        q = robot.random_configuration(rng, 0.05)
        d_hull, d_mesh = hull.distances(q).distance, mesh.distances(q).distance
        assert np.all(d_hull <= np.maximum(d_mesh, 0.0) + 1e-6)
        if mesh.collisions(q):
            assert hull.collisions(q)
    with pytest.raises(RobotError, match="another robot"):
        Robot.from_example(name).collision_model = robot.collision_model


def test_scene_changes_rebuild_the_cached_checker(baxter):
    scene = Scene().add_sphere("ball", 0.05, [2.0, 2.0, 2.0])
    assert baxter.collisions(Q_TYPICAL, scene) == []
    first = baxter.collision_model.cached_checker(scene)
    assert baxter.collision_model.cached_checker(scene) is first
    scene.add_box("crate", [0.12, 0.12, 0.12], baxter.fk(Q_TYPICAL))
    assert any(p[1] == "crate" for p in baxter.collisions(Q_TYPICAL, scene))
    with pytest.raises(SceneError, match="torso"):
        baxter.collision_model.checker(Scene().add_sphere("torso", 0.1, [1, 1, 1]))


def test_bad_margin(baxter):
    with pytest.raises(InvalidOptionError, match="margin"):
        baxter.collisions(Q_TYPICAL, margin=-0.01)
    with pytest.raises(InvalidOptionError, match="margin"):
        baxter.collision_model.cached_checker().motion_clearance(Q_TYPICAL, Q_TYPICAL, margin=float("nan"))


# ---------------------------------------------------------------------------------------------
# motion bounds
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["baxter", "panda", "prismatic"])
def test_displacement_bounds_bound_dense_point_motion(name, prismatic):
    robot = prismatic if name == "prismatic" else Robot.from_example(name)
    checker = robot.collision_model.checker()
    shapes = {(link, i): pts for link, i, _, _, pts in urdf_shapes(robot)}
    data = robot.full_model.createData()
    frame = {f.name: k for k, f in enumerate(robot.full_model.frames) if f.type == pin.FrameType.BODY}
    geometry_keys = []
    for g in checker.geometry_model.geometryObjects[: robot.collision_model.n_geometries]:
        link = robot.model.frames[g.parentFrame].name
        geometry_keys.append((link, int(g.name.rsplit("_", 1)[1])))
    rng = np.random.default_rng(11)
    ratios = []
    for trial in range(12):
        qa = robot.random_configuration(rng, 0.05)
        step = 0.6 if trial % 2 else 0.05
        qb = np.clip(qa + rng.uniform(-step, step, robot.n), *robot.sampling_bounds())
        bounds = checker.displacement_bounds(qa, qb)
        ts = np.linspace(0, 1, 41)
        moved: dict[tuple[str, int], float] = {}
        start: dict[str, np.ndarray] = {}
        for t in ts:
            pin.framesForwardKinematics(robot.full_model, data, robot.full_configuration(qa + t * (qb - qa)))
            for key, pts in shapes.items():
                M = data.oMf[frame[key[0]]]
                x = M.rotation @ pts + M.translation[:, None]
                if t == 0:
                    start[key] = x
                moved[key] = max(moved.get(key, 0.0), float(np.max(np.linalg.norm(x - start[key], axis=0))))
        for g, key in enumerate(geometry_keys):
            assert moved[key] <= bounds[g] + 1e-9, (key, moved[key], bounds[g])
            if moved[key] > 1e-3:
                ratios.append(bounds[g] / moved[key])
    print(name, np.percentile(ratios, [10, 50, 90]))
    assert ratios and np.median(ratios) < 6.0  # a bound, not a useless one


@pytest.mark.parametrize("name", ["prismatic", "baxter"])
def test_point_jacobian_by_finite_differences(name, prismatic, baxter):
    robot = prismatic if name == "prismatic" else baxter
    rng = np.random.default_rng(2)
    checker = robot.collision_model.checker()
    gm, gd = checker.geometry_model, pin.GeometryData(checker.geometry_model)
    data = robot.model.createData()
    baseMo = pin.SE3(np.linalg.inv(robot.base_pose))

    def point(q, g, local):
        pin.updateGeometryPlacements(robot.model, data, gm, gd, robot.to_pinocchio(q))
        return (baseMo * gd.oMg[int(g)]).act(local)

    for _ in range(3):
        q = robot.random_configuration(rng, 0.05)
        J = robot.jacobian(q)
        for g in np.flatnonzero(checker.geometry_joints > 0)[::3]:
            local = rng.uniform(-0.05, 0.05, 3)
            x = point(q, g, local)
            steps = 1e-6 * np.eye(robot.n)
            fd = np.column_stack([(point(q + h, g, local) - point(q - h, g, local)) / 2e-6 for h in steps])
            np.testing.assert_allclose(point_jacobian(J, x, checker.geometry_joints[g]), fd, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# motion_clearance
# ---------------------------------------------------------------------------------------------
def test_thin_obstacle_between_two_clear_configurations(baxter):
    qa = Q_TYPICAL.copy()
    qb = qa.copy()
    qb[0] += 0.7  # one large shoulder step: the gripper sweeps ~0.5 m
    pose = thin_sheet_across(baxter, qa, qb)
    scene = Scene().add_box("sheet", [0.01, 0.4, 0.4], pose)
    checker = baxter.collision_model.checker(scene)
    sheet = [i for i, p in enumerate(checker.pair_names) if p[1] == "sheet"]
    # Both ends are clear of the sheet; a configuration in between is not (coal on the URDF shapes).
    for q in (qa, qb):
        assert reference_distance(baxter, q, coal.Box(0.01, 0.4, 0.4), baxter.base_pose @ pose)[0] > 0.05
        assert min(checker.distances(q, sheet).distance) > 0.05
    ref_mid, _ = reference_distance(baxter, 0.5 * (qa + qb), coal.Box(0.01, 0.4, 0.4), baxter.base_pose @ pose)
    assert ref_mid < 0
    check = checker.motion_clearance(qa, qb, margin=0.0)
    assert not check.clear and check.reason == "violated" and check.pair[1] == "sheet"
    assert 0.0 < check.at < 1.0 and check.min_distance < 0
    q_at = qa + check.at * (qb - qa)
    assert reference_distance(baxter, q_at, coal.Box(0.01, 0.4, 0.4), baxter.base_pose @ pose)[0] < 0


def test_far_segments_are_certified_with_few_queries(baxter):
    checker = baxter.collision_model.checker()
    # A path of 0.05 rad steps in a region far from the body: the first call computes what it
    # must, the next ones reuse cached distances.
    q = Q_TYPICAL.copy()
    direction = np.array([0.3, -0.2, 0.1, 0.2, 0.0, -0.1, 0.4])
    direction *= 0.05 / np.abs(direction).max()
    queries = []
    for _ in range(20):
        check = checker.motion_clearance(q, q + direction, margin=0.01)
        assert check.clear
        dense = min(checker.clearance(q + t * direction)[0] for t in np.linspace(0, 1, 11))
        assert check.min_distance <= dense + 1e-9  # a lower bound
        queries.append(check.queries)
        q = q + direction
    assert queries[0] <= 2 * checker.n_pairs
    assert np.mean(queries[1:]) < 0.1 * checker.n_pairs, queries


def test_motion_clearance_agrees_with_dense_sampling(baxter):
    """Certified segments have no dense sample below the margin; segments with one are not certified."""
    scene = Scene().add_box("table", [1.2, 1.2, 0.05], [0.7, 0.3, -0.35, 1, 0, 0, 0])
    scene.add_sphere("ball", 0.08, [0.65, 0.45, 0.1])
    checker = baxter.collision_model.checker(scene)
    rng = np.random.default_rng(7)
    margin = 0.01
    seen = {True: 0, False: 0}
    for _ in range(40):
        qa = baxter.random_configuration(rng, 0.05)
        qb = np.clip(qa + rng.uniform(-0.3, 0.3, baxter.n), baxter.lower, baxter.upper)
        check = checker.motion_clearance(qa, qb, margin=margin)
        dense = min(checker.clearance(qa + t * (qb - qa))[0] for t in np.linspace(0, 1, 61))
        if check.clear:
            assert dense >= margin - 1e-6 and check.min_distance <= dense + 1e-9
        elif dense < margin:
            assert check.reason in ("violated", "unresolved")
        seen[check.clear] += 1
        if dense < margin:
            assert not check.clear
    assert seen[True] and seen[False]


# ---------------------------------------------------------------------------------------------
# computed disabled pairs and SRDF files
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def panda_pairs() -> tuple[Robot, list[DisabledPair]]:
    robot = Robot.from_example("panda")
    return robot, disabled_pairs(robot, samples=300, seed=1)


def test_disabled_pairs_include_the_adjacent_links(panda_pairs):
    robot, pairs = panda_pairs
    urdf = _urdf(robot)
    got = {frozenset((a, b)): reason for a, b, reason in pairs}
    assert len(got) == len(pairs)  # each pair once
    assert {reason for _, _, reason in pairs} <= {"Adjacent", "Default", "Always", "Never"}
    # every URDF joint between two links with collision geometry makes them adjacent
    with_geometry = {link.name for link in urdf.robot.links if link.collisions}
    direct = [frozenset((j.parent, j.child)) for j in urdf.robot.joints if {j.parent, j.child} <= with_geometry]
    assert direct and all(got.get(pair) == "Adjacent" for pair in direct)
    # panda_link8 has no geometry and joins panda_link7 to panda_hand: those two are adjacent through it
    joint_of = {j.child: j for j in urdf.robot.joints}
    assert "panda_link8" not in with_geometry and joint_of["panda_link8"].parent == "panda_link7"
    assert joint_of["panda_hand"].parent == "panda_link8"
    assert got.get(frozenset(("panda_link7", "panda_hand"))) == "Adjacent"
    # Default pairs really collide at the neutral configuration (coal on the URDF's shapes).
    for a, b, reason in pairs:
        if reason == "Default":
            assert _link_hits(robot, robot.neutral(), a, b), (a, b)  # zeros clipped into the limits


def test_disabled_pairs_are_reproducible_and_validated(panda_pairs):
    robot, pairs = panda_pairs
    assert disabled_pairs(robot, samples=300, seed=1) == pairs
    with pytest.raises(InvalidOptionError, match="samples"):
        disabled_pairs(robot, samples=0)


def test_write_srdf_round_trip(tmp_path, panda_pairs):
    robot, pairs = panda_pairs
    path = write_srdf(tmp_path / "panda_computed.srdf", "panda", pairs)
    assert read_srdf(path, [f.name for f in robot.full_model.frames]) == pairs
    # Pinocchio reads it back: a fresh full geometry model loses exactly the listed pairs.
    gm = pin.buildGeomFromUrdf(
        robot.full_model, str(robot.urdf_path), pin.GeometryType.COLLISION, package_dirs=robot.package_dirs
    )
    gm.addAllCollisionPairs()
    link = [robot.full_model.frames[g.parentFrame].name for g in gm.geometryObjects]
    before = {(cp.first, cp.second) for cp in gm.collisionPairs}
    pin.removeCollisionPairs(robot.full_model, gm, str(path))
    after = {(cp.first, cp.second) for cp in gm.collisionPairs}
    disabled = {frozenset((a, b)) for a, b, _ in pairs}
    assert after == {(a, b) for a, b in before if frozenset((link[a], link[b])) not in disabled}
    assert len(after) < len(before)
    # and a Robot built with it uses it
    with_srdf = Robot.from_urdf(robot.urdf_path, tip=robot.tip, package_dirs=robot.package_dirs, srdf=path)
    assert with_srdf.collision_model.source == "srdf" and with_srdf.srdf_path == path.resolve()


def test_robot_without_srdf_computes_its_pairs(prismatic):
    model = prismatic.collision_model
    assert model.source == "computed" and model.srdf_path is None
    assert ("base_link", "turntable", "Adjacent") in model.disabled
    names = {(model.link_names[cp.first], model.link_names[cp.second]) for cp in model.geometry_model.collisionPairs}
    disabled = {frozenset(p[:2]) for p in model.disabled}
    assert not any(frozenset(n) in disabled for n in names)
    assert prismatic.collisions(prismatic.neutral()) == []


def test_mesh_contact_normals_fall_back_to_a_unit_direction(tmp_path):
    """Two triangle meshes in contact: coal gives no normal; the checker still returns a unit one."""
    import trimesh

    robot = Robot.from_example("ur5")
    model = build_collision_model(robot, convex=False)
    path = tmp_path / "slab.stl"
    trimesh.creation.box(extents=(0.3, 0.3, 0.3)).export(path)
    q = robot.neutral()
    tip = robot.fk(q)
    scene = Scene().add_mesh("slab", path, tip)  # around the flange: meshes overlap
    checker = model.checker(scene, self_collision=False)
    dist = checker.distances(q)
    inside = dist.distance <= 1e-9
    assert inside.any()
    np.testing.assert_allclose(np.linalg.norm(dist.normal, axis=1), 1.0, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------
def test_cli_info_collisions(capsys):
    from planner import cli

    assert cli.main(["info", "--robot", "baxter", "--collisions"]) == 0
    out = capsys.readouterr().out
    assert "geometries     : 41" in out and "pairs checked  : 371 of 506" in out
    assert "baxter_manipulation.srdf" in out and "convex hulls" in out
    urdf = str(Path(__file__).resolve().parents[1] / "urdf" / "prismatic_arm.urdf")
    assert cli.main(["info", "--robot", urdf, "--tip", "tool", "--collisions"]) == 0
    assert "no collision check can run" in capsys.readouterr().out


def test_cli_srdf_writes_a_file_that_loads(tmp_path, capsys, prismatic_collision_urdf):
    from planner import cli

    out = tmp_path / "arm.srdf"
    argv = ["srdf", "--robot", str(prismatic_collision_urdf), "--tip", "tool", "--out", str(out), "--samples", "200"]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert "SRDF written to" in printed and out.is_file()
    robot = Robot.from_urdf(prismatic_collision_urdf, tip="tool", srdf=out)
    listed = read_srdf(out, [f.name for f in robot.full_model.frames])
    assert listed == disabled_pairs(robot, samples=200, seed=0)
    assert robot.collision_model.source == "srdf"
    gm = pin.buildGeomFromUrdf(robot.full_model, str(robot.urdf_path), pin.GeometryType.COLLISION)
    gm.addAllCollisionPairs()
    before = len(gm.collisionPairs)
    pin.removeCollisionPairs(robot.full_model, gm, str(out))
    assert len(gm.collisionPairs) < before
    # bad input: one line, exit 2
    assert cli.main([*argv[:-1], "0"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert cli.main(["info", "--robot", "baxter", "--srdf", str(tmp_path / "none.srdf")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not exist" in err


def test_segment_starting_in_collision_fails_at_zero(baxter):
    """Whether or not q_a's distances are cached, a start inside an obstacle fails at t = 0."""
    scene = Scene().add_box("crate", [0.12, 0.12, 0.12], baxter.fk(Q_TYPICAL))
    qb = Q_TYPICAL + 0.05
    for warm in (False, True):
        checker = baxter.collision_model.checker(scene)
        if warm:
            checker.distances(Q_TYPICAL)
        check = checker.motion_clearance(Q_TYPICAL, qb)
        assert not check.clear and check.at == 0.0 and check.reason == "violated"
        assert check.min_distance == pytest.approx(checker.clearance(Q_TYPICAL)[0], abs=1e-5)


def test_collision_benchmark_smoke_run():
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[1] / "scripts" / "collision_benchmark.py"
    argv = [sys.executable, str(script), "--quick", "--build-robots", "ur5", "--query-robots", "ur5", "--samples", "50"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    for title in ("## Build", "## One configuration", "## motion_clearance", "## Self-collision"):
        assert title in proc.stdout
    row = next(line for line in proc.stdout.splitlines() if line.startswith("ur5 ") and "srdf" in line)
    assert row.split()[1:4] == ["8", "27", "17"]  # geometries, candidate pairs, pairs after the SRDF


def test_chained_calls_agree_with_dense_sampling(baxter):
    """A random walk checked step by step (each call starting where the last ended, as the planner
    calls it): every step certified clear is clear at 41 samples along it; every step with a sample
    below the margin is reported not clear."""
    tip = baxter.fk(Q_TYPICAL)[:3, 3]
    scene = Scene().add_sphere("ball", 0.05, tip + [0.0, 0.0, -0.12])  # just below the gripper
    scene.add_box("wall", [0.02, 0.6, 0.6], [tip[0] + 0.15, tip[1], tip[2], 1, 0, 0, 0])
    checker = baxter.collision_model.checker(scene)
    rng = np.random.default_rng(21)
    margin = 0.02
    q = Q_TYPICAL.copy()
    outcomes = {True: 0, False: 0}
    for _ in range(150):
        step = rng.uniform(-1, 1, baxter.n) + 2.0 * (Q_TYPICAL - q)  # a walk that stays near the start
        step *= rng.uniform(0.02, 0.1) / np.abs(step).max()
        qb = np.clip(q + step, baxter.lower, baxter.upper)
        check = checker.motion_clearance(q, qb, margin=margin)
        dense = min(checker.clearance(q + t * (qb - q))[0] for t in np.linspace(0, 1, 41))
        if check.clear:
            assert dense >= margin - 1e-6 and check.min_distance <= dense + 1e-9
        if dense < margin:
            assert not check.clear
        outcomes[check.clear] += 1
        q = qb
    assert outcomes[True] > 20 and outcomes[False] > 5, outcomes


def test_mimic_chains(tmp_path):
    """urdf/mimic_arm.urdf has no collision geometry: an empty model; with some, a clear error."""
    path = Path(__file__).resolve().parents[1] / "urdf" / "mimic_arm.urdf"
    robot = Robot.from_urdf(path, tip="tool")
    assert robot.mimic_joints  # j3 and j5 move with planned joints
    assert not robot.collision_model.has_geometry
    assert robot.clearance(robot.neutral()) == (np.inf, ("", ""))
    sphere = '<collision><geometry><sphere radius="0.03"/></geometry></collision>'
    text = path.read_text().replace('<link name="l6"/>', f'<link name="l6">{sphere}</link>')
    text = text.replace('<link name="base_link"/>', f'<link name="base_link">{sphere}</link>')
    with_geometry = tmp_path / "mimic_collision.urdf"
    with_geometry.write_text(text)
    with pytest.raises(CollisionError, match="mimic joints"):
        build_collision_model(Robot.from_urdf(with_geometry, tip="tool"))


def test_shipped_srdf_of_a_larger_robot_is_read_leniently(tmp_path):
    """talos_arm ships Talos's whole SRDF: entries naming other links are skipped, not an error."""
    from planner.robot import example_robots

    tip = next(r.chain_tip for r in example_robots() if r.name == "talos_arm")
    robot = Robot.from_example("talos_arm", tip=tip)
    srdf_links = {
        e.get(k) for e in ET.parse(robot.srdf_path).getroot().iter("disable_collisions") for k in ("link1", "link2")
    }
    urdf_links = {link.name for link in _urdf(robot).robot.links}
    assert srdf_links - urdf_links  # the file does name links this URDF lacks
    kept = read_srdf(robot.srdf_path, urdf_links, strict=False)
    assert kept and all({a, b} <= urdf_links for a, b, _ in kept)
    with pytest.raises(RobotError, match="which the URDF does not have"):
        Robot.from_example("talos_arm", tip=tip, srdf=robot.srdf_path)  # given explicitly: strict
