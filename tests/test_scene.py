"""Tests of planner.scene: obstacle values, validation, JSON files, the CLI's --scene.

References: the JSON written is read back with the json module and compared with the inputs;
poses given as 7 numbers against Pinocchio's quaternion-to-matrix; distances of a loaded scene
against the same obstacles built in Python, measured with coal directly.
"""

from __future__ import annotations

import json
import subprocess
import sys

import coal
import numpy as np
import pinocchio as pin
import pytest

from planner import Robot, Scene, SceneError, cli
from planner.scene import Box, Cylinder, Mesh, Sphere, parse_pose

Q_TYPICAL = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])


def _quat_matrix(qw, qx, qy, qz) -> np.ndarray:
    return pin.Quaternion(qw, qx, qy, qz).normalized().toRotationMatrix()


@pytest.fixture
def mesh_file(tmp_path):
    import trimesh

    path = tmp_path / "meshes" / "block.stl"
    path.parent.mkdir()
    trimesh.creation.box(extents=(0.1, 0.2, 0.3)).export(path)
    return path


def _sample_scene(mesh_file) -> Scene:
    c = np.cos(0.3)
    s = np.sin(0.3)
    pose = np.array([[c, -s, 0, 0.6], [s, c, 0, 0.2], [0, 0, 1, -0.3], [0, 0, 0, 1.0]])
    return (
        Scene()
        .add_box("table", [1.2, 0.8, 0.05], pose)
        .add_sphere("ball", 0.06, [0.7, 0.3, 0.1])
        .add_cylinder("post", 0.03, 0.5, [0.5, -0.2, 0.0, np.cos(0.2), np.sin(0.2), 0.0, 0.0])
        .add_mesh("block", mesh_file, [0.8, 0.1, 0.2, 1, 0, 0, 0], scale=[1.0, 2.0, 0.5])
    )


# ---------------------------------------------------------------------------------------------
# values and poses
# ---------------------------------------------------------------------------------------------
def test_obstacles_are_frozen_values(mesh_file):
    scene = _sample_scene(mesh_file)
    assert len(scene) == 4 and scene.names == ("table", "ball", "post", "block")
    assert [type(o) for o in scene.obstacles] == [Box, Sphere, Cylinder, Mesh]
    table = scene["table"]
    with pytest.raises(AttributeError):
        table.size = np.ones(3)
    with pytest.raises(ValueError):
        table.pose[0, 3] = 1.0  # read-only array
    np.testing.assert_array_equal(scene["ball"].pose[:3, 3], [0.7, 0.3, 0.1])
    assert "ball" in scene and "nothing" not in scene
    with pytest.raises(KeyError, match="table, ball, post, block"):
        scene["nothing"]
    assert scene.remove("ball").names == ("table", "post", "block")


def test_seven_number_pose_is_position_and_wxyz_quaternion():
    q = np.array([0.3, -0.2, 0.5, 0.7])
    q /= np.linalg.norm(q)
    T = parse_pose([0.1, 0.2, 0.3, *q])
    np.testing.assert_allclose(T[:3, :3], _quat_matrix(*q), atol=1e-12)
    np.testing.assert_array_equal(T[:3, 3], [0.1, 0.2, 0.3])
    # a quaternion typed with 4 decimals is normalised, a matrix typed so is projected onto SE(3)
    T = parse_pose([0, 0, 0, 0.7071, 0.7071, 0, 0])
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    M = np.eye(4)
    M[:3, :3] = np.round(_quat_matrix(*q), 4)
    np.testing.assert_allclose(np.linalg.det(parse_pose(M)[:3, :3]), 1.0, atol=1e-12)
    exact = np.eye(4)
    exact[:3, :3] = _quat_matrix(*q)
    np.testing.assert_array_equal(parse_pose(exact), exact)  # already rigid: kept bit for bit


@pytest.mark.parametrize(
    ("call", "fragments"),
    [
        (lambda s: s.add_box("b", [0.1, -0.2, 0.3]), ["'b'", "size", "positive"]),
        (lambda s: s.add_box("b", [0.1, 0.2]), ["'b'", "size", "3 positive"]),
        (lambda s: s.add_sphere("s", 0.0, [0, 0, 0]), ["'s'", "radius", "positive"]),
        (lambda s: s.add_sphere("s", float("nan"), [0, 0, 0]), ["'s'", "radius"]),
        (lambda s: s.add_sphere("s", 0.1, [0, 0, float("inf")]), ["'s'", "position"]),
        (lambda s: s.add_cylinder("c", 0.1, -1.0), ["'c'", "length"]),
        (lambda s: s.add_box("b", [1, 1, 1], np.diag([1.0, 2.0, 1.0, 1.0])), ["'b'", "pose", "rigid"]),
        (lambda s: s.add_box("b", [1, 1, 1], [0, 0, 0, 2, 0, 0, 0]), ["'b'", "pose", "norm"]),
        (lambda s: s.add_box("b", [1, 1, 1], [0, 0, 0]), ["'b'", "pose", "7 numbers"]),
        (lambda s: s.add_mesh("m", "/no/such/file.stl"), ["'m'", "does not exist"]),
        (lambda s: s.add_sphere("", 0.1, [0, 0, 0]), ["name"]),
    ],
)
def test_bad_obstacles(call, fragments):
    with pytest.raises(SceneError) as err:
        call(Scene())
    for fragment in fragments:
        assert fragment in str(err.value)


def test_duplicate_name_and_unreadable_mesh(tmp_path):
    scene = Scene().add_sphere("ball", 0.1, [0, 0, 0])
    with pytest.raises(SceneError, match="duplicate obstacle name 'ball'"):
        scene.add_box("ball", [1, 1, 1])
    junk = tmp_path / "junk.stl"
    junk.write_text("this is not a mesh")
    with pytest.raises(SceneError, match="'junk'.*cannot be read"):
        scene.add_mesh("junk", junk)
    text = tmp_path / "notes.txt"
    text.write_text("x")
    with pytest.raises(SceneError, match="suffix"):
        scene.add_mesh("notes", text)


# ---------------------------------------------------------------------------------------------
# files
# ---------------------------------------------------------------------------------------------
def test_save_load_round_trip(tmp_path, mesh_file):
    scene = _sample_scene(mesh_file)
    path = scene.save(tmp_path / "scene.json")
    doc = json.loads(path.read_text())
    assert [o["type"] for o in doc["obstacles"]] == ["box", "sphere", "cylinder", "mesh"]
    assert doc["obstacles"][3]["path"] == "meshes/block.stl"  # relative to the file's folder
    assert doc["obstacles"][0]["size"] == [1.2, 0.8, 0.05]
    loaded = Scene.load(path)
    assert loaded.names == scene.names
    for a, b in zip(loaded.obstacles, scene.obstacles, strict=True):
        assert a == b
    # the same distances: coal on each obstacle, placed as built, against a probe sphere
    probe = coal.Sphere(0.01)
    probe_pose = coal.Transform3s(np.eye(3), np.array([0.3, 0.1, 0.4]))
    for a, b in zip(loaded.obstacles, scene.obstacles, strict=True):
        shapes = []
        for o in (a, b):
            geometry = {
                "box": lambda o: coal.Box(*o.size),
                "sphere": lambda o: coal.Sphere(o.radius),
                "cylinder": lambda o: coal.Cylinder(o.radius, o.length),
                "mesh": lambda o: coal.MeshLoader().load(str(o.path), o.scale),
            }[o.kind](o)
            T = coal.Transform3s(o.pose[:3, :3].copy(), o.pose[:3, 3].copy())
            shapes.append(coal.distance(geometry, T, probe, probe_pose, coal.DistanceRequest(), coal.DistanceResult()))
        assert shapes[0] == shapes[1]
    # the folder moves with its meshes: relative paths still resolve
    moved = tmp_path / "moved"
    (tmp_path / "meshes").rename(tmp_path / "moved_meshes")
    moved.mkdir()
    (moved / "meshes").symlink_to(tmp_path / "moved_meshes")
    (moved / "scene.json").write_text(path.read_text())
    assert Scene.load(moved / "scene.json")["block"].path == (moved / "meshes" / "block.stl").resolve()


def test_loaded_scene_gives_the_same_distances(tmp_path, mesh_file):
    robot = Robot.from_example("baxter")
    scene = _sample_scene(mesh_file)
    loaded = Scene.load(scene.save(tmp_path / "scene.json"))
    a = robot.collision_model.checker(scene).distances(Q_TYPICAL)
    b = robot.collision_model.checker(loaded).distances(Q_TYPICAL)
    np.testing.assert_array_equal(a.distance, b.distance)


def test_poses_in_files_may_be_matrices_or_seven_numbers(tmp_path):
    M = np.eye(4)
    M[:3, 3] = [0.1, 0.2, 0.3]
    doc = {
        "obstacles": [
            {"type": "box", "name": "a", "size": [1, 1, 1], "pose": M.tolist()},
            {"type": "box", "name": "b", "size": [1, 1, 1], "pose": M.reshape(-1).tolist()},
            {"type": "box", "name": "c", "size": [1, 1, 1], "pose": [0.1, 0.2, 0.3, 1, 0, 0, 0]},
            {"type": "box", "name": "d", "size": [1, 1, 1]},
        ]
    }
    path = tmp_path / "s.json"
    path.write_text(json.dumps(doc))
    scene = Scene.load(path)
    for name in "abc":
        np.testing.assert_array_equal(scene[name].pose, M)
    np.testing.assert_array_equal(scene["d"].pose, np.eye(4))


@pytest.mark.parametrize(
    ("obstacles", "fragments"),
    [
        ([{"type": "cone", "name": "x", "radius": 1}], ["obstacle 0", "'x'", "unknown shape type 'cone'"]),
        ([{"type": "box", "name": "t", "size": [1, -1, 1]}], ["obstacle 0", "'t'", "size", "positive"]),
        (
            [
                {"type": "sphere", "name": "a", "radius": 1, "position": [0, 0, 0]},
                {
                    "type": "box",
                    "name": "b",
                    "size": [1, 1, 1],
                    "pose": [[1, 0, 0, 0], [0, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
                },
            ],
            ["obstacle 1", "'b'", "pose", "rigid"],
        ),
        (
            [
                {"type": "sphere", "name": "a", "radius": 1, "position": [0, 0, 0]},
                {"type": "sphere", "name": "a", "radius": 2, "position": [1, 0, 0]},
            ],
            ["obstacle 1", "duplicate", "'a'"],
        ),
        ([{"type": "box", "name": "t"}], ["obstacle 0", "'t'", "missing field 'size'"]),
        ([{"type": "box", "name": "t", "size": [1, 1, 1], "colour": "red"}], ["'t'", "unknown field 'colour'"]),
        ([{"type": "box", "size": [1, 1, 1]}], ["obstacle 0", "no 'name'"]),
        ([{"type": "mesh", "name": "m", "path": "missing.stl"}], ["obstacle 0", "'m'", "does not exist"]),
        ("not a list", ["'obstacles'", "list"]),
    ],
)
def test_bad_scene_files(tmp_path, obstacles, fragments):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"obstacles": obstacles}))
    with pytest.raises(SceneError) as err:
        Scene.load(path)
    message = str(err.value)
    assert "\n" not in message and str(path) in message
    for fragment in fragments:
        assert fragment in message


def test_unreadable_scene_files(tmp_path):
    with pytest.raises(SceneError, match="cannot read scene file"):
        Scene.load(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"obstacles": [')
    with pytest.raises(SceneError, match="not valid JSON"):
        Scene.load(bad)
    bad.write_text('{"obstacle": []}')
    with pytest.raises(SceneError, match="'obstacles'"):
        Scene.load(bad)


def test_save_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "scene.json"
    Scene().add_sphere("ball", 0.1, [0, 0, 0]).save(path)
    before = path.read_text()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr("os.fsync", boom)
    with pytest.raises(Exception, match="disk full"):
        Scene().add_box("box", [1, 1, 1]).save(path)
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.json"]


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------
GOAL = "0.7463,0.6413,-0.0374,0.0443,-0.5984,0.7993,0.0332"


def test_cli_bad_scene_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"obstacles": [{"type": "box", "name": "table", "size": [1, 0, 1]}]}))
    out = tmp_path / "plan.json"
    code = cli.main(["plan", "--robot", "baxter", "--goal", GOAL, "--scene", str(path), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == cli.EXIT_BAD_INPUT
    assert err.count("\n") == 1 and "obstacle 0 ('table')" in err and "size" in err
    assert not out.exists()  # checked before planning


def test_cli_scene_file_end_to_end(tmp_path, mesh_file):
    """A real subprocess: a valid scene is accepted and the plan runs; a JSON error is one line, exit 2."""
    scene = tmp_path / "scene.json"
    _sample_scene(mesh_file).save(scene)
    base = [sys.executable, "-m", "planner.cli", "plan", "--robot", "baxter", "--goal", GOAL]
    ok = subprocess.run([*base, "--scene", str(scene)], capture_output=True, text=True, timeout=300, check=False)
    assert ok.returncode in (0, 1), ok.stderr
    assert "status" in ok.stdout
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    bad = subprocess.run([*base, "--scene", str(broken)], capture_output=True, text=True, timeout=300, check=False)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "not valid JSON" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_a_scene_file_that_is_not_a_regular_file_is_refused_at_once(tmp_path):
    """/dev/zero (endless) and a FIFO with no writer (would block) are refused, not read."""
    import os
    import time

    fifo = tmp_path / "scene.fifo"
    os.mkfifo(fifo)
    for path in ("/dev/zero", fifo):
        started = time.monotonic()
        with pytest.raises(SceneError, match="not a regular file"):
            Scene.load(path)
        assert time.monotonic() - started < 5
