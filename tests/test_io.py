"""Tests of planner.io: plan files (json, csv, npz), atomic writes, robot specs, goal parsing."""

from __future__ import annotations

import csv
import json
import math
import os

import numpy as np
import pinocchio as pin
import pytest

from planner import InvalidPoseError, PlanFileError, PlannerError, Robot, RobotError
from planner import io as pio
from planner.result import Plan


@pytest.fixture(scope="module")
def baxter() -> Robot:
    return Robot.from_example("baxter")


def pin_quat(T: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation, from Pinocchio (independent of planner.dualquat)."""
    q = pin.Quaternion(T[:3, :3])
    return np.array([q.w, q.x, q.y, q.z])


def make_plan(robot: Robot, steps: int = 6, status: str = "max_iterations") -> Plan:
    """A plan built by hand: a straight joint-space segment and its true FK poses and errors."""
    q0 = robot.neutral()
    q1 = q0 + np.linspace(0.05, 0.2, robot.n)
    path = np.array([q0 + s * (q1 - q0) for s in np.linspace(0.0, 1.0, steps + 1)])
    poses = np.array([robot.fk(q) for q in path])
    goal = robot.fk(q0 + 1.2 * (q1 - q0))
    qg = pin_quat(goal)
    pos_err = np.array([np.linalg.norm(T[:3, 3] - goal[:3, 3]) for T in poses])
    rot_err = np.array([min(np.linalg.norm(pin_quat(T) - qg), np.linalg.norm(pin_quat(T) + qg)) for T in poses])
    return Plan(
        path=path,
        poses=poses,
        goal=goal,
        position_errors=pos_err,
        rotation_errors=rot_err,
        status=status,
        message="goal not reached in 6 iterations (a \"quoted\" word, a comma, and a newline\nhere)",
        joint_names=robot.joint_names,
        mode="default",
        options={"position_tolerance": 1e-3, "max_time": math.inf, "max_iterations": 6, "leave_path": True,
                 "tau": np.float64(0.5), "patience": np.int64(40), "name": "NaN"},
        elapsed=0.0123,
        path_deviation=float("nan"),
        progress=0.25,
        blocked_joints=("left_s1",),
        best_index=steps,
        extra={"segments": 3, "weights": np.arange(4.0), "ints": np.arange(3), "nan": float("nan"),
               "neg_inf": -math.inf, "nested": {"a": [1, 2.5, None], "b": (np.float32(1.5), "x")},
               "arr_with_nan": np.array([1.0, np.nan, np.inf])},
    )


def assert_plans_equal(a: Plan, b: Plan, pose_tol: float = 0.0) -> None:
    np.testing.assert_array_equal(a.path, b.path)
    if pose_tol:
        np.testing.assert_allclose(a.poses, b.poses, atol=pose_tol, rtol=0)
    else:
        np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.goal, b.goal)
    np.testing.assert_array_equal(a.position_errors, b.position_errors)
    np.testing.assert_array_equal(a.rotation_errors, b.rotation_errors)
    for name in ("status", "message", "joint_names", "mode", "elapsed", "progress", "blocked_joints", "best_index"):
        assert getattr(a, name) == getattr(b, name), name
    assert math.isnan(a.path_deviation) and math.isnan(b.path_deviation)
    assert isinstance(b.joint_names, tuple) and isinstance(b.blocked_joints, tuple)


def expected_free(value):
    """What a free-form value should look like after a round trip: tuples → lists, numpy scalars → Python."""
    if isinstance(value, dict):
        return {k: expected_free(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [expected_free(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def assert_free_equal(got, want) -> None:
    if isinstance(want, np.ndarray):
        assert isinstance(got, np.ndarray) and got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)
    elif isinstance(want, dict):
        assert isinstance(got, dict) and set(got) == set(want)
        for k in want:
            assert_free_equal(got[k], want[k])
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want)
        for g, w in zip(got, want, strict=True):
            assert_free_equal(g, w)
    elif isinstance(want, float) and math.isnan(want):
        assert isinstance(got, float) and math.isnan(got)
    else:
        assert type(got) is type(want) and got == want, (got, want)


# ------------------------------------------------------------------------------------ round trips
@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_round_trip_every_field(baxter, tmp_path, suffix):
    plan = make_plan(baxter)
    out = pio.save_plan(plan, tmp_path / f"plan{suffix}", robot=baxter)
    assert out == tmp_path / f"plan{suffix}" and out.is_file()
    loaded, spec = pio.load_plan(out)
    assert_plans_equal(plan, loaded)
    assert_free_equal(loaded.options, expected_free(plan.options))
    assert_free_equal(loaded.extra, expected_free(plan.extra))
    assert spec == pio.robot_spec(baxter)
    assert sorted(os.listdir(tmp_path)) == [f"plan{suffix}"]  # no temp file left


def test_round_trip_csv(baxter, tmp_path):
    plan = make_plan(baxter)
    loaded, spec = pio.load_plan(pio.save_plan(plan, tmp_path / "plan.csv", robot=baxter))
    # Poses come back from (x, y, z, qw, qx, qy, qz): exact up to rounding.
    assert_plans_equal(plan, loaded, pose_tol=1e-14)
    assert_free_equal(loaded.options, expected_free(plan.options))
    assert_free_equal(loaded.extra, expected_free(plan.extra))
    assert spec == pio.robot_spec(baxter)


def test_round_trip_without_robot_and_empty_extra(baxter, tmp_path):
    plan = make_plan(baxter, steps=0)
    plan = Plan(**{**plan.__dict__, "extra": {}, "options": {}})
    for suffix in pio.PLAN_FORMATS:
        loaded, spec = pio.load_plan(pio.save_plan(plan, tmp_path / f"p{suffix}"))
        assert spec is None
        assert loaded.iterations == 0 and loaded.extra == {} and loaded.options == {}
        np.testing.assert_array_equal(loaded.path, plan.path)


def test_json_is_strict_json_with_nan_as_strings(baxter, tmp_path):
    plan = make_plan(baxter)
    path = pio.save_plan(plan, tmp_path / "plan.json", robot=baxter)

    def no_constants(name):
        raise AssertionError(f"bare {name} in the JSON file")

    doc = json.loads(path.read_text(), parse_constant=no_constants)
    assert doc["format"] == "sclerp-planner/plan" and doc["version"] == 1
    assert doc["path_deviation"] == "NaN"
    assert doc["options"]["max_time"] == {"__float__": "Infinity"}
    assert doc["options"]["name"] == "NaN"  # a string stays a string
    assert doc["extra"]["arr_with_nan"] == {"__ndarray__": [1.0, "NaN", "Infinity"], "dtype": "float64"}
    assert doc["robot"]["example"] == "baxter"
    # Human-readable convenience fields agree with the plan.
    assert doc["iterations"] == plan.iterations and doc["converged"] is False
    assert doc["position_error"] == plan.position_error
    # Rows of the path are plain lists of floats, q0 first.
    assert doc["path"][0] == plan.path[0].tolist()


def test_npz_needs_no_pickle(baxter, tmp_path):
    plan = make_plan(baxter)
    path = pio.save_plan(plan, tmp_path / "plan.npz", robot=baxter)
    with np.load(path, allow_pickle=False) as npz:
        np.testing.assert_array_equal(npz["path"], plan.path)
        assert npz["poses"].shape == (len(plan.path), 4, 4)
        meta = json.loads(str(npz["meta"]))
        robot = json.loads(str(npz["robot"]))
    assert meta["status"] == "max_iterations" and meta["joint_names"] == list(baxter.joint_names)
    assert robot["example"] == "baxter"


def test_csv_is_plain_csv(baxter, tmp_path):
    plan = make_plan(baxter)
    path = pio.save_plan(plan, tmp_path / "plan.csv", robot=baxter)
    lines = path.read_text().splitlines()
    comments = [line for line in lines if line.startswith("#")]
    assert [c.split(":")[0] for c in comments] == ["# format", "# version", "# robot", "# plan", "# rows"]
    assert comments[-1] == f"# rows: {len(plan.path)}"
    rows = list(csv.reader(line for line in lines if not line.startswith("#")))
    header = rows[0]
    assert header == ["step", *baxter.joint_names, "x", "y", "z", "qw", "qx", "qy", "qz",
                      "position_error", "rotation_error"]
    table = np.array(rows[1:], dtype=float)
    assert table.shape == (len(plan.path), 1 + 7 + 7 + 2)
    np.testing.assert_array_equal(table[:, 0], np.arange(len(plan.path)))
    np.testing.assert_array_equal(table[:, 1:8], plan.path)  # q0 is the first row, exactly
    # The pose columns against Pinocchio's own quaternion (sign fixed by w ≥ 0).
    for row, T in zip(table, plan.poses, strict=True):
        np.testing.assert_array_equal(row[8:11], T[:3, 3])
        q = pin_quat(T)
        q = q if q[0] >= 0 else -q
        np.testing.assert_allclose(row[11:15], q, atol=1e-14)
    np.testing.assert_array_equal(table[:, 15], plan.position_errors)
    # numpy reads it directly.
    np.testing.assert_array_equal(np.loadtxt(path, delimiter=",", skiprows=6), table)


# ------------------------------------------------------------------------------------ atomic writes
def test_unknown_suffix(baxter, tmp_path):
    plan = make_plan(baxter)
    with pytest.raises(PlanFileError, match=r"'\.txt'.*\.json, \.csv, \.npz"):
        pio.save_plan(plan, tmp_path / "plan.txt")
    with pytest.raises(PlanFileError, match=r"\(none\)"):
        pio.save_plan(plan, tmp_path / "plan")
    with pytest.raises(PlanFileError, match=r"'\.yaml'"):
        pio.load_plan(tmp_path / "plan.yaml")
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("suffix", pio.PLAN_FORMATS)
def test_unserialisable_value_leaves_nothing(baxter, tmp_path, suffix):
    plan = make_plan(baxter)
    bad = Plan(**{**plan.__dict__, "extra": {"callback": object()}})
    target = tmp_path / f"plan{suffix}"
    with pytest.raises(PlanFileError, match=r"plan extra\['callback'\].*object is not serialisable"):
        pio.save_plan(bad, target)
    assert os.listdir(tmp_path) == []
    pio.save_plan(plan, target)
    before = target.read_bytes()
    with pytest.raises(PlanFileError):
        pio.save_plan(bad, target)
    assert target.read_bytes() == before
    assert os.listdir(tmp_path) == [target.name]


@pytest.mark.parametrize("suffix", pio.PLAN_FORMATS)
@pytest.mark.parametrize("fail", ["replace", "fsync"])
def test_failure_mid_write_leaves_old_file_and_no_temp(baxter, tmp_path, monkeypatch, suffix, fail):
    plan = make_plan(baxter)
    target = tmp_path / f"plan{suffix}"
    pio.save_plan(plan, target)
    before = target.read_bytes()
    seen = []

    def boom(*args, **kwargs):
        seen.append([p for p in os.listdir(tmp_path) if p.endswith(".tmp")])  # the temp file exists now
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pio.os, fail, boom)
    changed = Plan(**{**plan.__dict__, "status": "converged"})
    with pytest.raises(PlanFileError, match="No space left on device"):
        pio.save_plan(changed, target)
    monkeypatch.undo()
    assert seen and len(seen[0]) == 1
    assert os.listdir(tmp_path) == [target.name]
    assert target.read_bytes() == before
    assert pio.load_plan(target)[0].status == "max_iterations"


def test_keyboard_interrupt_mid_write_cleans_up(baxter, tmp_path, monkeypatch):
    plan = make_plan(baxter)

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pio.np, "savez_compressed", interrupt)
    with pytest.raises(KeyboardInterrupt):
        pio.save_plan(plan, tmp_path / "plan.npz")
    assert os.listdir(tmp_path) == []


def test_missing_folder_and_folder_target(baxter, tmp_path):
    plan = make_plan(baxter)
    with pytest.raises(PlanFileError, match="does not exist"):
        pio.save_plan(plan, tmp_path / "nowhere" / "plan.json")
    (tmp_path / "d.json").mkdir()
    with pytest.raises(PlanFileError, match="is a folder"):
        pio.save_plan(plan, tmp_path / "d.json")


def test_new_file_mode_follows_umask(baxter, tmp_path):
    umask = os.umask(0o027)
    try:
        path = pio.save_plan(make_plan(baxter), tmp_path / "plan.json")
    finally:
        os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o640


# ------------------------------------------------------------------------------------ bad files
def test_load_errors(baxter, tmp_path):
    with pytest.raises(PlanFileError, match="cannot read plan file.*missing.json"):
        pio.load_plan(tmp_path / "missing.json")
    (tmp_path / "other.json").write_text('{"hello": 1}')
    with pytest.raises(PlanFileError, match="not a plan file"):
        pio.load_plan(tmp_path / "other.json")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(PlanFileError, match="not a plan file"):
        pio.load_plan(tmp_path / "list.json")
    (tmp_path / "broken.json").write_text('{"format": ')
    with pytest.raises(PlanFileError, match="cannot read plan file.*broken.json"):
        pio.load_plan(tmp_path / "broken.json")
    good = pio.save_plan(make_plan(baxter), tmp_path / "good.npz")
    (tmp_path / "cut.npz").write_bytes(good.read_bytes()[:100])
    with pytest.raises(PlanFileError, match="cut.npz"):
        pio.load_plan(tmp_path / "cut.npz")
    np.savez(tmp_path / "arrays.npz", a=np.zeros(3))
    with pytest.raises(PlanFileError, match="not a plan file"):
        pio.load_plan(tmp_path / "arrays.npz")
    (tmp_path / "plain.csv").write_text("a,b\n1,2\n")
    with pytest.raises(PlanFileError, match="not a plan file"):
        pio.load_plan(tmp_path / "plain.csv")
    doc = json.loads(pio.save_plan(make_plan(baxter), tmp_path / "v.json").read_text())
    doc["version"] = 99
    (tmp_path / "v.json").write_text(json.dumps(doc))
    with pytest.raises(PlanFileError, match="version 99"):
        pio.load_plan(tmp_path / "v.json")
    doc["version"] = 1
    doc["path"] = doc["path"][:-1]
    (tmp_path / "short.json").write_text(json.dumps(doc))
    with pytest.raises(PlanFileError, match="shape"):
        pio.load_plan(tmp_path / "short.json")


# ------------------------------------------------------------------------------------ robot specs
def test_robot_spec_example(baxter):
    spec = pio.robot_spec(baxter)
    assert spec["example"] == "baxter" and spec["urdf"] is None
    assert spec["tip"] == "left_gripper" and spec["base"] == "base"
    assert spec["joints"] == ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]
    json.dumps(spec)  # JSON-friendly
    rebuilt = pio.robot_from_spec(spec)
    assert rebuilt.joint_names == baxter.joint_names
    rng = np.random.default_rng(3)
    for _ in range(3):
        q = baxter.random_configuration(rng)
        np.testing.assert_allclose(rebuilt.fk(q), baxter.fk(q), atol=1e-14)


def test_robot_spec_urdf_with_subset_and_locked(small_arm_urdf):
    urdf = small_arm_urdf
    robot = Robot.from_urdf(urdf, tip="tool", joints=["j1", "j3"], locked={"j2": 0.4})
    spec = pio.robot_spec(robot)
    assert spec["example"] is None and spec["urdf"] == str(urdf.resolve())
    assert spec["joints"] == ["j1", "j3"] and spec["locked"] == {"j2": 0.4}
    rebuilt = pio.robot_from_spec(json.loads(json.dumps(spec)))
    q = np.array([0.3, 0.1])
    # Independent reference: j1 about z at height 0.1, j2 = 0.4 about y at 0.3, then 0.3 + d + 0.05 along x.
    c1, s1, c2, s2 = math.cos(0.3), math.sin(0.3), math.cos(0.4), math.sin(0.4)
    Rz = np.array([[c1, -s1, 0], [s1, c1, 0], [0, 0, 1]])
    Ry = np.array([[c2, 0, s2], [0, 1, 0], [-s2, 0, c2]])
    p = np.array([0, 0, 0.3]) + Rz @ Ry @ np.array([0.3 + 0.1 + 0.05, 0, 0])
    np.testing.assert_allclose(rebuilt.fk(q)[:3, 3], p, atol=1e-12)
    np.testing.assert_allclose(rebuilt.fk(q)[:3, :3], Rz @ Ry, atol=1e-12)


def test_robot_from_spec_errors():
    with pytest.raises(PlanFileError, match="unknown keys.*colour"):
        pio.robot_from_spec({"example": "baxter", "colour": "red"})
    with pytest.raises(PlanFileError, match="neither an example robot nor a URDF"):
        pio.robot_from_spec({"tip": "x"})
    with pytest.raises(PlanFileError, match="must be a dict"):
        pio.robot_from_spec(["baxter"])
    with pytest.raises(PlanFileError, match="list of joint names"):
        pio.robot_from_spec({"example": "baxter", "joints": "left_s0"})
    with pytest.raises(RobotError, match="unknown example robot 'baxterr'.*baxter"):
        pio.robot_from_spec({"example": "baxterr"})
    with pytest.raises(PlannerError, match="no 'tip'"):
        pio.robot_from_spec({"urdf": "/x.urdf"})


# ------------------------------------------------------------------------------------ goals
def rot_z(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_parse_goal_seven_numbers_real_part_first():
    theta = 0.7
    T = pio.parse_goal([0.1, -0.2, 0.3, math.cos(theta / 2), 0, 0, math.sin(theta / 2)])
    np.testing.assert_allclose(T[:3, :3], rot_z(theta), atol=1e-15)
    np.testing.assert_array_equal(T[:3, 3], [0.1, -0.2, 0.3])
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    # A 90° turn about x typed with 4 decimals is normalised.
    T = pio.parse_goal(["0", "0", "0", "0.7071", "0.7071", "0", "0"])
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)


def test_parse_goal_sixteen_numbers_row_major():
    R = rot_z(-1.2)
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = [0.5, 0.25, -0.125]
    np.testing.assert_allclose(pio.parse_goal(M.reshape(-1).tolist()), M, atol=1e-15)
    np.testing.assert_allclose(pio.parse_goal(M), M, atol=1e-15)  # (4, 4) also accepted


def test_parse_goal_report_matrix_typed_with_four_decimals():
    gd = [0.7071, 0, 0.7071, 0.25, 0, 1, 0, 0.8044, -0.7071, 0, 0.7071, 0.7297, 0, 0, 0, 1]
    T = pio.parse_goal(gd)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-14)
    np.testing.assert_allclose(T[:3, :3], np.array(gd).reshape(4, 4)[:3, :3], atol=1e-4)
    # The nearest rotation to the typed one is the 45° turn about y.
    c = math.sqrt(0.5)
    np.testing.assert_allclose(T[:3, :3], [[c, 0, c], [0, 1, 0], [-c, 0, c]], atol=1e-14)
    np.testing.assert_array_equal(T[:3, 3], [0.25, 0.8044, 0.7297])


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ([1, 2, 3, 4, 5], r"5 numbers.*expected 7 \(x, y, z, qw, qx, qy, qz\) or 16"),
        ([], "0 numbers"),
        ([0, 0, 0, 2, 0, 0, 0], r"norm 2.*unit quaternion"),
        ([0, 0, 0, 0, 0, 0, 0], "norm 0"),
        ([0, 0, float("nan"), 1, 0, 0, 0], "NaN or infinite"),
        ([*np.eye(4).reshape(-1)[:15], float("inf")], "NaN or infinite"),
        (np.diag([2.0, 2.0, 2.0, 1.0]).reshape(-1).tolist(), "not orthonormal"),
        (np.diag([1.0, 1.0, -1.0, 1.0]).reshape(-1).tolist(), "det"),
        (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1.0]]).reshape(-1).tolist(), "bottom row"),
        (["a", "b"], "not a list of numbers"),
    ],
)
def test_parse_goal_rejects(values, match):
    with pytest.raises(InvalidPoseError, match=match):
        pio.parse_goal(values)


def test_load_goal_files(baxter, tmp_path):
    M = np.eye(4)
    M[:3, :3] = rot_z(0.4)
    M[:3, 3] = [0.3, -0.1, 0.9]
    (tmp_path / "g.json").write_text(json.dumps(M.tolist()))
    np.testing.assert_allclose(pio.load_goal(tmp_path / "g.json"), M, atol=1e-15)
    (tmp_path / "g7.json").write_text(json.dumps({"goal": [0.3, -0.1, 0.9, math.cos(0.2), 0, 0, math.sin(0.2)]}))
    np.testing.assert_allclose(pio.load_goal(tmp_path / "g7.json"), M, atol=1e-15)
    text = "# the goal\n" + "\n".join(" ".join(repr(float(v)) for v in row) for row in M) + "\n"
    (tmp_path / "g.txt").write_text(text)
    np.testing.assert_allclose(pio.load_goal(tmp_path / "g.txt"), M, atol=1e-15)
    # A saved plan is a goal file too.
    plan = make_plan(baxter)
    saved = pio.save_plan(plan, tmp_path / "plan.json")
    np.testing.assert_allclose(pio.load_goal(saved), plan.goal, atol=1e-12)


def test_load_goal_errors(tmp_path):
    with pytest.raises(PlanFileError, match="cannot read goal file"):
        pio.load_goal(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("[1, 2,")
    with pytest.raises(PlanFileError, match="not valid JSON"):
        pio.load_goal(tmp_path / "bad.json")
    (tmp_path / "obj.json").write_text('{"pose": [1]}')
    with pytest.raises(PlanFileError, match="without a 'goal'"):
        pio.load_goal(tmp_path / "obj.json")
    (tmp_path / "words.txt").write_text("one two")
    with pytest.raises(PlanFileError, match="other than numbers"):
        pio.load_goal(tmp_path / "words.txt")
    (tmp_path / "five.txt").write_text("1 2 3 4 5")
    with pytest.raises(InvalidPoseError, match="5 numbers"):
        pio.load_goal(tmp_path / "five.txt")


def test_incomplete_or_foreign_files_name_the_problem(tmp_path):
    incomplete = tmp_path / "p.json"
    incomplete.write_text(json.dumps({"format": pio.FORMAT_NAME, "version": pio.FORMAT_VERSION}))
    with pytest.raises(PlanFileError, match=r"has no field 'path': it is incomplete"):
        pio.load_plan(incomplete)
    garbage = tmp_path / "g.npz"
    garbage.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(PlanFileError, match=r"cannot read plan file .*g\.npz"):
        pio.load_plan(garbage)
