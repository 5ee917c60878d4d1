"""Trajectory files: read back with the csv and json modules and with rosbags' own Reader; atomic writes; bad files."""

from __future__ import annotations

import csv
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from planner.errors import MissingExtraError, PlanFileError
from planner.trajectory import Trajectory, time_parameterize
from planner.trajectory_io import DEFAULT_TOPIC, load_trajectory, save_trajectory

sys.path.insert(0, str(Path(__file__).parent))
from timing_cases import reference_plan  # noqa: E402


@pytest.fixture(scope="module")
def traj(baxter_left) -> Trajectory:
    return time_parameterize(reference_plan(baxter_left), baxter_left, max_acceleration=1.5, rate_hz=100.0)


def test_csv_has_named_columns_and_reads_back_exactly(traj, tmp_path):
    path = save_trajectory(traj, tmp_path / "traj.csv")
    lines = path.read_text().splitlines()
    assert lines[0] == '# format: "sclerp-planner/trajectory"'
    rows = list(csv.reader(line for line in lines if not line.startswith("#")))
    names = traj.joint_names
    assert rows[0] == ["time", *(f"pos_{n}" for n in names), *(f"vel_{n}" for n in names), *(f"acc_{n}" for n in names)]
    table = np.array(rows[1:], dtype=float)
    np.testing.assert_array_equal(table[:, 0], traj.times)
    np.testing.assert_array_equal(table[:, 1:8], traj.positions)
    np.testing.assert_array_equal(table[:, 15:], traj.accelerations)
    back = load_trajectory(path)
    np.testing.assert_array_equal(back.times, traj.times)
    np.testing.assert_array_equal(back.velocities, traj.velocities)
    assert back.joint_names == names and not back.exact
    np.testing.assert_array_equal(back.limits.acceleration, traj.limits.acceleration)
    assert back.limits.velocity_source == traj.limits.velocity_source
    # between the samples, the quintic interpolation stays close to the exact trajectory (100 Hz samples)
    t = np.linspace(0, traj.duration, 777)
    np.testing.assert_allclose(back.sample(t)[0], traj.sample(t)[0], atol=1e-5)


def test_json_is_a_ros_joint_trajectory(traj, tmp_path):
    path = save_trajectory(traj, tmp_path / "traj.json")
    doc = json.loads(path.read_text())
    assert set(doc) == {"header", "joint_names", "points"}
    assert doc["header"] == {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""}
    assert doc["joint_names"] == list(traj.joint_names) and len(doc["points"]) == len(traj.times)
    for k in (0, 7, len(traj.times) - 1):
        point = doc["points"][k]
        assert set(point) == {"positions", "velocities", "accelerations", "effort", "time_from_start"}
        stamp = point["time_from_start"]
        assert stamp["sec"] * 1_000_000_000 + stamp["nanosec"] == round(traj.times[k] * 1e9)
        assert 0 <= stamp["nanosec"] < 1_000_000_000
        np.testing.assert_array_equal(point["positions"], traj.positions[k])
    back = load_trajectory(path)
    np.testing.assert_allclose(back.times, traj.times, atol=1e-9)
    np.testing.assert_array_equal(back.accelerations, traj.accelerations)
    assert back.limits is None


@pytest.mark.parametrize("suffix", [".mcap", ".db3"])
def test_rosbag_reads_back_with_rosbags(traj, tmp_path, suffix):
    pytest.importorskip("rosbags", reason="the rosbag2 export needs the [ros] extra: pip install 'sclerp-planner[ros]'")
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    path = save_trajectory(traj, tmp_path / f"traj{suffix}")
    assert path.is_file() and list(tmp_path.iterdir()) == [path]  # one file, no scratch bag folder left
    store = get_typestore(Stores.ROS2_HUMBLE)
    with Reader(path) as reader:
        connections = [c for c in reader.connections if c.topic == DEFAULT_TOPIC]
        assert len(connections) == 1 and connections[0].msgtype == "trajectory_msgs/msg/JointTrajectory"
        messages = list(reader.messages(connections=connections))
    assert len(messages) == 1
    msg = store.deserialize_cdr(messages[0][2], connections[0].msgtype)
    assert list(msg.joint_names) == list(traj.joint_names) and len(msg.points) == len(traj.times)
    for k in (0, 11, len(traj.times) - 1):
        point = msg.points[k]
        np.testing.assert_array_equal(point.positions, traj.positions[k])
        np.testing.assert_array_equal(point.velocities, traj.velocities[k])
        np.testing.assert_array_equal(point.accelerations, traj.accelerations[k])
        assert point.time_from_start.sec + 1e-9 * point.time_from_start.nanosec == pytest.approx(
            traj.times[k], abs=1e-9
        )


def test_missing_rosbags_is_a_clear_error(traj, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "rosbags.rosbag2", None)  # import fails as if not installed
    with pytest.raises(MissingExtraError, match=r"sclerp-planner\[ros\]"):
        save_trajectory(traj, tmp_path / "traj.mcap")
    assert not list(tmp_path.iterdir())


def test_writes_are_atomic(traj, tmp_path, monkeypatch):
    target = tmp_path / "traj.csv"
    target.write_text("old contents\n")

    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(PlanFileError, match="disk full"):
        save_trajectory(traj, target)
    assert target.read_text() == "old contents\n"
    assert [p.name for p in tmp_path.iterdir()] == ["traj.csv"]  # the temp file was removed


def test_bad_paths_and_values(traj, tmp_path):
    with pytest.raises(PlanFileError, match=r"\.csv, \.json, \.mcap, \.db3"):
        save_trajectory(traj, tmp_path / "traj.txt")
    with pytest.raises(PlanFileError, match=r"read as \.csv, \.json"):
        load_trajectory(tmp_path / "traj.mcap")
    with pytest.raises(PlanFileError, match="folder"):
        save_trajectory(traj, tmp_path / "missing" / "traj.csv")
    bad = Trajectory(traj.times, traj.positions * np.nan, traj.velocities, traj.accelerations, traj.joint_names)
    with pytest.raises(PlanFileError, match="NaN"):
        save_trajectory(bad, tmp_path / "nan.json")


def _good_json(traj) -> dict:
    from planner.trajectory_io import joint_trajectory_dict

    return joint_trajectory_dict(traj.resample(10.0))


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d.pop("points"), "not a JointTrajectory"),
        (lambda d: d["points"][2].update(velocities=[]), "point 2 has 0 for 'velocities'"),
        (lambda d: d["points"][1].pop("accelerations"), "point 1 has nothing for 'accelerations'"),
        (lambda d: d["points"][3]["positions"].__setitem__(0, "x"), "point 3 'positions' has a value that is not"),
        (lambda d: d["points"][1].update(time_from_start={"sec": 0.5}), "point 1 needs 'time_from_start'"),
        (lambda d: d["points"][2].update(time_from_start={"sec": 0, "nanosec": 0}), "sample times must increase"),
        (lambda d: d.update(joint_names=[]), "non-empty list of names"),
    ],
)
def test_malformed_json_is_a_clear_error(traj, tmp_path, edit, match):
    doc = _good_json(traj)
    edit(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(PlanFileError, match=match):
        load_trajectory(path)


def test_malformed_csv_is_a_clear_error(traj, tmp_path):
    good = save_trajectory(traj.resample(10.0), tmp_path / "good.csv").read_text().splitlines()
    cases = {
        "no format line": (good[1:], "not a trajectory CSV"),
        "bad columns": (good[:4] + ["time,pos_a,vel_b"] + good[5:], "columns"),
        "a word": (good[:6] + [good[6].replace(good[6].split(",")[3], "fast")] + good[7:], "not a number"),
        "short row": (good[:6] + [",".join(good[6].split(",")[:-1])] + good[7:], "sample 1 has 21 values"),
        "bad record": (good[:2] + ["# limits: {oops"] + good[3:], "not JSON"),
    }
    for name, (lines, match) in cases.items():
        path = tmp_path / f"{name}.csv"
        path.write_text("\n".join(lines) + "\n")
        with pytest.raises(PlanFileError, match=match):
            load_trajectory(path)
