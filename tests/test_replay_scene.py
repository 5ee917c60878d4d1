"""The scene's obstacles in the MeshCat replay, the live viewer, plan files and the CLI.

References: the world pose of every obstacle is Pinocchio's placement of the base frame
(``pin.framesForwardKinematics`` on the full model) times the scene pose, computed here; the
shapes are the scene's numbers; a mesh obstacle's triangles are read back from the embedded
binary STL with numpy and compared with the vertices this test wrote to the mesh file.
"""

from __future__ import annotations

import base64
import gzip
import json
import re
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from planner import Robot, plan
from planner.errors import InvalidOptionError
from planner.scene import Scene

pytest.importorskip("meshcat", reason="the replay tests need the [viz] extra: pip install 'sclerp-planner[viz]'")
from planner import io as pio  # noqa: E402
from planner import replay  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import browser  # noqa: E402

Q0 = np.array([0.3, -0.5, -0.5, 1.2, 0.3, 0.8, 0.2])
DQ = np.array([0.4, 0.3, 0.3, -0.4, 0.3, -0.3, 0.4])
README_Q0 = np.array([0, -0.55, 0, 0.75, 0, 1.26, 0])
# a tetrahedron, metres, in the mesh file's own frame
TETRA = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.08, 0.0], [0.0, 0.0, 0.06]])
TETRA_FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
SCALE = np.array([2.0, 1.0, 0.5])


def _rot(axis, angle) -> np.ndarray:
    return pin.AngleAxis(angle, np.asarray(axis, float) / np.linalg.norm(axis)).toRotationMatrix()


def _pose(R, p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def _write_stl(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """An ASCII STL file (written here, independently of the code's binary STL writer)."""
    lines = ["solid tetra"]
    for f in faces:
        a, b, c = vertices[f]
        n = np.cross(b - a, c - a)
        n /= np.linalg.norm(n)
        lines.append(f"facet normal {n[0]:.9g} {n[1]:.9g} {n[2]:.9g}\n outer loop")
        lines += [f"  vertex {v[0]:.9g} {v[1]:.9g} {v[2]:.9g}" for v in (a, b, c)]
        lines.append(" endloop\nendfacet")
    lines.append("endsolid tetra\n")
    path.write_text("\n".join(lines))


def _read_binary_stl(data: bytes) -> np.ndarray:
    """(T, 3, 3) triangle corners of a binary STL."""
    count = int(np.frombuffer(data[80:84], dtype="<u4")[0])
    rows = np.frombuffer(data[84:], dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")], count=count)
    assert len(data) == 84 + 50 * count
    return rows["v"].astype(float)


def _embedded(html: str, element_id: str):
    match = re.search(rf'<script id="{element_id}" type="application/json">(.*?)</script>', html, re.S)
    assert match, element_id
    return json.loads(match.group(1))


def _matrix(values) -> np.ndarray:
    return np.array(values, dtype=float).reshape(4, 4).T  # column-major


def _obstacles(commands) -> dict[str, dict]:
    """{name: {"object": set_object command, "node": (4, 4) set_transform}} under /planner/scene."""
    out: dict[str, dict] = {}
    for c in commands:
        path = c.get("path", "")
        if not path.startswith("/planner/scene/"):
            continue
        entry = out.setdefault(path.rsplit("/", 1)[1], {})
        if c["type"] == "set_object":
            entry["object"] = c["object"]
        elif c["type"] == "set_transform":
            entry["node"] = _matrix(c["matrix"])
    return out


def _world(entry) -> np.ndarray:
    """The drawn world pose of an obstacle's geometry: node transform @ object matrix."""
    return entry["node"] @ _matrix(entry["object"]["object"]["matrix"])


def _oMbase(robot: Robot, q: np.ndarray) -> np.ndarray:
    model = robot.full_model
    data = model.createData()
    pin.framesForwardKinematics(model, data, robot.full_configuration(q))
    return data.oMf[model.getFrameId(robot.base)].homogeneous


@pytest.fixture(scope="module")
def mount_robot() -> Robot:
    """Baxter's left arm with its poses in the arm mount's frame: base ≠ world."""
    return Robot.from_example("baxter", base="left_arm_mount")


@pytest.fixture(scope="module")
def mesh_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("mesh") / "tetra.stl"
    _write_stl(path, TETRA, TETRA_FACES)
    return path


@pytest.fixture(scope="module")
def mount_scene(mesh_file) -> Scene:
    return (
        Scene()
        .add_box("table", [0.5, 0.4, 0.04], _pose(_rot([0, 0, 1], 0.3), [0.6, 0.1, -0.45]))
        .add_sphere("ball", 0.05, [0.2, 0.6, 0.5])
        .add_cylinder("post", 0.03, 0.4, _pose(_rot([1, 1, 0], 0.7), [-0.3, 0.5, 0.0]))
        .add_mesh("tetra", mesh_file, _pose(_rot([0.2, -1, 0.4], 1.1), [0.1, -0.5, 0.3]), scale=SCALE)
    )


@pytest.fixture(scope="module")
def mount_plan(mount_robot, mount_scene):
    q0 = np.clip(Q0, mount_robot.lower, mount_robot.upper)
    result = plan(mount_robot, q0, mount_robot.fk(q0 + DQ), scene=mount_scene)
    assert result.converged and result.collision_checked, result.message
    return result


@pytest.fixture(scope="module")
def mount_html(mount_robot, mount_plan, mount_scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "mount.html"
    info = replay.save_html(mount_plan, mount_robot, out, scene=mount_scene)
    return info, out.read_text(encoding="utf-8")


# ------------------------------------------------------------------------------- the commands


def test_obstacles_are_drawn_at_the_base_placement_times_their_pose(mount_robot, mount_plan, mount_scene, mount_html):
    info, html = mount_html
    assert info.obstacles == 4
    drawn = _obstacles(_embedded(html, "planner-commands"))
    assert sorted(drawn) == sorted(mount_scene.names)
    oMbase = _oMbase(mount_robot, mount_plan.path[0])
    assert np.linalg.norm(oMbase[:3, 3]) > 0.2 and abs(oMbase[0, 1]) > 0.5  # really not the world frame
    for name in ("table", "ball", "tetra"):
        np.testing.assert_allclose(_world(drawn[name]), oMbase @ mount_scene[name].pose, atol=2e-7)
    # the box: three.js width, height, depth are the scene's x, y, z edges
    geom = drawn["table"]["object"]["geometries"][0]
    assert geom["type"] == "BoxGeometry"
    assert [geom["width"], geom["height"], geom["depth"]] == pytest.approx([0.5, 0.4, 0.04])
    geom = drawn["ball"]["object"]["geometries"][0]
    assert geom["type"] == "SphereGeometry" and geom["radius"] == pytest.approx(0.05)
    # every obstacle semi-transparent, its material bound to its geometry
    for entry in drawn.values():
        (material,) = entry["object"]["materials"]
        assert material["transparent"] is True and 0.2 < material["opacity"] < 0.8
        assert entry["object"]["object"]["material"] == material["uuid"]


def test_a_cylinder_lies_along_its_poses_z_axis(mount_robot, mount_plan, mount_scene, mount_html):
    _, html = mount_html
    entry = _obstacles(_embedded(html, "planner-commands"))["post"]
    geom = entry["object"]["geometries"][0]
    assert geom["type"] == "CylinderGeometry"
    assert geom["radiusTop"] == geom["radiusBottom"] == pytest.approx(0.03) and geom["height"] == pytest.approx(0.4)
    # three.js builds the cylinder along its local y, from -h/2 to h/2: its end centres, drawn ...
    W = _world(entry)
    ends = [W @ np.array([0.0, s * geom["height"] / 2, 0.0, 1.0]) for s in (-1, 1)]
    # ... are the scene's: the centre ± length/2 along the pose's z, in the world
    T = _oMbase(mount_robot, mount_plan.path[0]) @ mount_scene["post"].pose
    expected = [T[:3, 3] + s * 0.2 * T[:3, 2] for s in (-1, 1)]
    np.testing.assert_allclose(np.array(ends)[:, :3], np.array(expected), atol=2e-7)
    # and its cross-section is round in the plane normal to that axis (a rigid placement)
    np.testing.assert_allclose(W[:3, :3].T @ W[:3, :3], np.eye(3), atol=1e-6)


def test_a_mesh_obstacle_embeds_the_scaled_triangles(mount_html, mesh_file):
    _, html = mount_html
    entry = _obstacles(_embedded(html, "planner-commands"))["tetra"]
    geom = entry["object"]["geometries"][0]
    assert geom["type"] == "_meshfile_geometry" and geom["format"] == "stl"
    key = geom["data"]["$mesh"]
    stored = _embedded(html, "planner-meshes")[key]
    assert stored["binary"] is True
    corners = _read_binary_stl(gzip.decompress(base64.b64decode(stored["data"])))
    assert corners.shape == (4, 3, 3)
    # every corner is a vertex of the file, scaled per axis; every face of the file is there
    expected = {tuple(np.round(f, 6)) for f in (TETRA[TETRA_FACES] * SCALE).reshape(-1, 3)}
    assert {tuple(np.round(v, 6)) for v in corners.reshape(-1, 3)} == expected
    faces = {frozenset(tuple(np.round(v, 6)) for v in tri) for tri in corners}
    assert faces == {frozenset(tuple(np.round(v, 6)) for v in tri) for tri in TETRA[TETRA_FACES] * SCALE}


def test_readme_plan_with_a_box_and_a_ball_draws_them_at_their_pose(tmp_path):
    """The avoidance test's case: a ball on the README plan's path, a box below; Baxter's base is the world."""
    robot = Robot.from_example("baxter")
    goal = np.eye(4)
    goal[:3, :3] = pin.Quaternion(0.0443, -0.5984, 0.7993, 0.0332).normalized().toRotationMatrix()
    goal[:3, 3] = [0.7463, 0.6413, -0.0374]
    free = plan(robot, README_Q0, goal, self_collision=False)
    scene = Scene().add_sphere("ball", 0.04, free.poses[len(free.poses) // 2][:3, 3])
    scene.add_box("shelf", [0.4, 0.5, 0.03], [0.75, 0.6, -0.3, 1, 0, 0, 0])
    result = plan(robot, README_Q0, goal, scene=scene)
    assert result.collision_checked and result.closest_pair[1] == "ball"
    info = replay.save_html(result, robot, tmp_path / "r.html", scene=scene)
    html = info.path.read_text()
    drawn = _obstacles(_embedded(html, "planner-commands"))
    oMbase = _oMbase(robot, result.path[0])
    for name in ("ball", "shelf"):
        np.testing.assert_allclose(_world(drawn[name]), oMbase @ scene[name].pose, atol=2e-7)
    np.testing.assert_allclose(_world(drawn["ball"])[:3, 3], free.poses[len(free.poses) // 2][:3, 3], atol=2e-7)
    # the info panel names the obstacles and the plan's clearance
    assert "2 obstacles" in html and f"{result.min_clearance:.3g} m" in html and "ball" in html


def test_no_scene_draws_no_obstacles_and_bad_scenes_are_refused(mount_robot, mount_plan, tmp_path):
    commands = replay.scene_commands(mount_plan, mount_robot).commands
    assert not any(c.get("path", "").startswith("/planner/scene") for c in commands)
    with pytest.raises(InvalidOptionError, match="scene must be a planner.Scene"):
        replay.save_html(mount_plan, mount_robot, tmp_path / "x.html", scene={"obstacles": []})
    with pytest.raises(InvalidOptionError, match="scene must be a planner.Scene"):
        replay.show(mount_plan, mount_robot, scene=[1])
    assert not (tmp_path / "x.html").exists()


def test_obstacle_names_become_distinct_meshcat_paths(mount_robot, mount_plan):
    scene = Scene().add_sphere("a/b", 0.02, [1, 0, 0]).add_sphere("a_b", 0.02, [0, 1, 0])
    drawn = _obstacles(replay.scene_commands(mount_plan, mount_robot, scene=scene).commands)
    assert sorted(drawn) == ["a_b", "a_b_2"]
    assert sorted(e["object"]["object"]["name"] for e in drawn.values()) == ["a/b", "a_b"]


def test_live_viewer_accepts_the_obstacles(mount_robot, mount_plan, mount_scene):
    """Each command (obstacle STL as msgpack binary included) is acknowledged by the MeshCat server."""
    sent = []
    with replay.LiveViewer() as viewer:
        send = viewer.send

        def recording(cmd, meshes=None):
            send(cmd, meshes)
            sent.append(cmd.get("path", ""))

        viewer.send = recording
        replay.show(mount_plan, mount_robot, viewer=viewer, scene=mount_scene)
    assert {f"/planner/scene/{n}" for n in mount_scene.names} <= set(sent)


# ------------------------------------------------------------------------------- plan files


@pytest.mark.parametrize("suffix", [".json", ".csv", ".npz"])
def test_plan_files_record_the_scene_exactly(mount_robot, mount_plan, mount_scene, mesh_file, tmp_path, suffix):
    folder = tmp_path / "run"
    folder.mkdir()
    local_mesh = folder / "meshes" / "tetra.stl"
    local_mesh.parent.mkdir()
    local_mesh.write_bytes(mesh_file.read_bytes())
    scene = Scene(o for o in mount_scene if o.kind != "mesh").add_mesh(
        "tetra", local_mesh, mount_scene["tetra"].pose, scale=SCALE
    )
    path = pio.save_plan(mount_plan, folder / f"p{suffix}", robot=mount_robot, scene=scene)
    back = pio.load_plan_scene(path)
    assert back is not None and back.names == scene.names
    for a, b in zip(scene, back, strict=True):
        assert a == b  # same type, arrays equal element by element (exact round trip)
    # the mesh path is stored relative to the plan file: the folder can move
    moved = tmp_path / "moved"
    folder.rename(moved)
    again = pio.load_plan_scene(moved / f"p{suffix}")
    assert again["tetra"].path == (moved / "meshes" / "tetra.stl").resolve()
    loaded, spec = pio.load_plan(moved / f"p{suffix}")  # the plan itself reads as before
    np.testing.assert_array_equal(loaded.path, mount_plan.path)
    # a file saved without a scene records none
    assert pio.load_plan_scene(pio.save_plan(mount_plan, tmp_path / f"n{suffix}", robot=mount_robot)) is None


# ------------------------------------------------------------------------------- the command line


def _cli(capsys, *argv):
    from planner.cli import main

    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _scene_file(path: Path, scene: Scene) -> Path:
    scene.save(path)
    return path


def test_cli_plan_and_replay_draw_the_obstacles(tmp_path, capsys):
    robot = Robot.from_example("baxter")
    q0 = np.clip(Q0, robot.lower, robot.upper)
    goal = robot.fk(q0 + DQ)
    numbers = [*goal[:3, 3], *pin.Quaternion(goal[:3, :3]).coeffs()[[3, 0, 1, 2]]]
    scene = Scene().add_box("crate", [0.3, 0.3, 0.3], [0.3, -0.7, -0.4, 1, 0, 0, 0])
    scene.add_cylinder("pole", 0.02, 0.6, _pose(_rot([1, 0, 0], 0.5), [-0.2, 0.9, 0.1]))
    scene_path = _scene_file(tmp_path / "s.json", scene)
    q_words = " ".join(f"{v:.17g}" for v in q0)
    goal_words = " ".join(f"{v:.17g}" for v in numbers)
    code, out, err = _cli(
        capsys, "plan", "--robot", "baxter", "--q0", q_words, "--goal", goal_words, "--scene", scene_path,
        "--html", tmp_path / "plan.html", "--out", tmp_path / "plan.json", "--plot", tmp_path / "figs",
    )  # fmt: skip
    assert code == 0, err
    assert "2 obstacles" in out and (tmp_path / "figs" / "clearance.png").is_file()
    oMbase = _oMbase(robot, q0)
    drawn = _obstacles(_embedded((tmp_path / "plan.html").read_text(), "planner-commands"))
    assert sorted(drawn) == ["crate", "pole"]
    np.testing.assert_allclose(_world(drawn["crate"]), oMbase @ scene["crate"].pose, atol=2e-7)
    axis = _world(drawn["pole"])[:3, 1]  # three.js's cylinder axis, in the world
    np.testing.assert_allclose(axis, (oMbase @ scene["pole"].pose)[:3, 2], atol=2e-7)

    # replay --scene draws them
    code, out, err = _cli(
        capsys, "replay", tmp_path / "plan.json", "--scene", scene_path, "--html", tmp_path / "r.html"
    )
    assert code == 0, err
    assert "scene            : 2 obstacles (--scene" in out
    assert sorted(_obstacles(_embedded((tmp_path / "r.html").read_text(), "planner-commands"))) == ["crate", "pole"]

    # planner plan --out records the scene: the file replays with it, no flag needed
    code, out, err = _cli(capsys, "replay", tmp_path / "plan.json", "--html", tmp_path / "r1.html")
    assert code == 0, err
    assert "recorded in the plan file" in out
    assert sorted(_obstacles(_embedded((tmp_path / "r1.html").read_text(), "planner-commands"))) == ["crate", "pole"]

    # a plan file saved with a scene from Python replays with it too; --scene overrides it
    loaded, _ = pio.load_plan(tmp_path / "plan.json")
    pio.save_plan(loaded, tmp_path / "with_scene.npz", robot=robot, scene=scene)
    code, out, err = _cli(capsys, "replay", tmp_path / "with_scene.npz", "--html", tmp_path / "r2.html")
    assert code == 0, err
    assert "recorded in the plan file" in out
    assert sorted(_obstacles(_embedded((tmp_path / "r2.html").read_text(), "planner-commands"))) == ["crate", "pole"]
    other = _scene_file(tmp_path / "other.json", Scene().add_sphere("lamp", 0.05, [0.0, 0.0, 1.2]))
    code, out, err = _cli(
        capsys, "replay", tmp_path / "with_scene.npz", "--scene", other, "--html", tmp_path / "r3.html"
    )
    assert code == 0, err
    assert sorted(_obstacles(_embedded((tmp_path / "r3.html").read_text(), "planner-commands"))) == ["lamp"]

    # a bad --scene: one line, non-zero, before anything is written
    (tmp_path / "bad.json").write_text(
        '{"obstacles": [{"type": "sphere", "name": "x", "radius": -1, "position": [0, 0, 0]}]}'
    )
    code, out, err = _cli(
        capsys, "replay", tmp_path / "plan.json", "--scene", tmp_path / "bad.json", "--html", tmp_path / "r4.html"
    )
    assert code != 0 and "radius" in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "r4.html").exists()


# ------------------------------------------------------------------------------- a real browser

REASON = browser.missing()
needs_browser = pytest.mark.skipif(REASON is not None, reason=f"browser test: {REASON}")

_FIND = """
var out = {};
arguments[0].forEach(function (n) {
  var node = viewer.scene_tree.find(["planner", "scene", n]).object;
  var mesh = node.children[0];
  if (!mesh) { out[n] = null; return; }
  mesh.updateMatrixWorld(true);
  var m = new MeshCat.THREE.Matrix4().copy(viewer.scene.matrixWorld).invert().multiply(mesh.matrixWorld);
  out[n] = {type: mesh.geometry.type, matrix: m.elements, opacity: mesh.material.opacity,
            transparent: mesh.material.transparent, visible: mesh.visible};
});
return out;
"""


@pytest.mark.browser
@needs_browser
def test_obstacles_render_in_chromium(mount_robot, mount_plan, mount_scene, mount_html, tmp_path):
    info, _ = mount_html

    def session(driver):
        driver.get(info.path.resolve().as_uri())
        state = browser.wait_for(
            driver, "window.plannerReplay && (plannerReplay.ready || plannerReplay.error) && plannerReplay", timeout=45
        )
        assert state and state["error"] is None and state["ready"], state
        return driver.execute_script(_FIND, list(mount_scene.names))

    t0 = time.monotonic()
    found = browser.run(session, width=700, height=500, timeout=80)
    assert time.monotonic() - t0 < 80
    oMbase = _oMbase(mount_robot, mount_plan.path[0])
    types = {"table": "BoxGeometry", "ball": "SphereGeometry", "post": "CylinderGeometry", "tetra": "BufferGeometry"}
    for name, kind in types.items():
        got = found[name]
        assert got is not None and got["type"] == kind and got["visible"] and got["transparent"], (name, got)
        # the mesh's world matrix relative to MeshCat's z-up world (three.js is y-up; the scene root rotates)
        M = np.array(got["matrix"], dtype=float).reshape(4, 4).T
        expected = oMbase @ mount_scene[name].pose
        if name == "post":
            expected = expected @ replay._Y_TO_Z
        np.testing.assert_allclose(M, expected, atol=1e-5)
