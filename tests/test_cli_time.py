"""The ``planner`` command's tasks and timing: repeated --goal, --waypoints, --time, --trajectory.

References: reached waypoints by Pinocchio FK called here; the written trajectory read with
the csv/json modules and checked against the limits given on the command line, densely
(its own samples) and by finite differences.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

from planner import Robot, cli
from planner import io as pio

Q0 = np.array([0.2, -0.5, 0.1, 1.2, 0.1, 0.8, 0.1])
QS = [np.array([0.3, -0.4, 0.15, 1.1, 0.2, 0.9, 0.2]), np.array([0.45, -0.3, 0.1, 1.25, 0.0, 0.8, 0.35])]


@pytest.fixture(scope="module")
def baxter() -> Robot:
    return Robot.from_example("baxter")


def _words(values) -> str:
    return ",".join(repr(float(v)) for v in np.asarray(values).reshape(-1))


def _seven(T: np.ndarray) -> str:
    q = pin.Quaternion(T[:3, :3])
    return _words([*T[:3, 3], q.w, q.x, q.y, q.z])


def _pin_tip(robot: Robot, q) -> np.ndarray:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, np.asarray(q, dtype=float))
    return data.oMf[robot.model.getFrameId(robot.tip)].homogeneous


def _run(args, capsys):
    code = cli.main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_three_goals_plan_a_task_and_time_it(baxter, tmp_path, capsys):
    goals = [_pin_tip(baxter, q) for q in QS] + [_pin_tip(baxter, Q0)]
    out_plan, out_traj = tmp_path / "task.json", tmp_path / "traj.csv"
    args = ["plan", "--robot", "baxter", "--q0", _words(Q0)]
    for T in goals:
        args += ["--goal", _seven(T)]
    args += ["--out", str(out_plan), "--trajectory", str(out_traj), "--max-acceleration", "1.5", "--rate", "250"]
    code, out, err = _run(args, capsys)
    assert code == 0, err
    assert "task             : 3 of 3 waypoints, fraction done 1.000" in out
    assert "duration         :" in out and "peak acceleration:" in out and "of its limit" in out
    assert "a_max [rad/s^2]: user: left_s0 1.5" in out
    # the task's plan file: each waypoint reached at its segment's end (Pinocchio's FK here)
    saved, spec = pio.load_plan(out_plan)
    record = saved.extra["task"]
    ends = [*record["segment_starts"][1:], len(saved.path) - 1]
    for end, goal in zip(ends, goals, strict=True):
        assert np.linalg.norm(_pin_tip(baxter, saved.path[end])[:3, 3] - goal[:3, 3]) <= 1e-3
    # the trajectory: at 250 Hz, within the limits at its samples, at rest at both ends
    rows = list(csv.reader(line for line in out_traj.read_text().splitlines() if not line.startswith("#")))
    table = np.array(rows[1:], dtype=float)
    t, q, qd, qdd = table[:, 0], table[:, 1:8], table[:, 8:15], table[:, 15:22]
    np.testing.assert_allclose(np.diff(t)[:-1], 1 / 250, atol=1e-9)
    v = np.array([baxter.model.velocityLimit[i] for i in range(7)])
    assert np.all(np.abs(qd) <= v * (1 + 1e-6)) and np.all(np.abs(qdd) <= 1.5 * (1 + 1e-6))
    np.testing.assert_allclose(q[0], Q0, atol=1e-12)
    np.testing.assert_allclose(q[-1], saved.path[-1], atol=1e-12)
    np.testing.assert_allclose(np.abs(qd[[0, -1]]) + np.abs(qdd[[0, -1]]), 0.0, atol=1e-12)
    # the positions' trapezoid-integrated velocities match (4 ms samples)
    np.testing.assert_allclose(np.diff(q, axis=0), 0.5 * (qd[1:] + qd[:-1]) * np.diff(t)[:, None], atol=2e-5)


def test_unreachable_middle_waypoint_stops_the_task(baxter, tmp_path, capsys):
    first = _pin_tip(baxter, QS[0])
    far = first.copy()
    far[:3, 3] += [0.0, 1.5, 0.0]
    waypoints = tmp_path / "waypoints.txt"
    waypoints.write_text(
        "# x y z qw qx qy qz per line\n" + "\n".join(_seven(T).replace(",", " ") for T in (first, far, first)) + "\n"
    )
    code, out, err = _run(["plan", "--robot", "baxter", "--q0", _words(Q0), "--waypoints", str(waypoints)], capsys)
    assert code == 1, (out, err)
    assert "task             : 1 of 3 waypoints" in out and "not planned      : 1 waypoint(s)" in out
    assert "segment 1" in err and len(err.strip().splitlines()) == 1
    fraction = float(out.split("fraction done ")[1].split()[0])
    assert 0.0 < fraction < 2 / 3


def test_waypoints_json_and_errors(baxter, tmp_path, capsys):
    path = tmp_path / "waypoints.json"
    path.write_text(json.dumps({"waypoints": [_pin_tip(baxter, q).tolist() for q in QS]}))
    code, out, err = _run(["plan", "--robot", "baxter", "--q0", _words(Q0), "--waypoints", str(path)], capsys)
    assert code == 0 and "2 of 2 waypoints" in out, err
    bad = tmp_path / "bad.txt"
    bad.write_text("0.5 0.5 0.1 1 0 0 0\n0.5 0.5 oops 1 0 0 0\n")
    code, out, err = _run(["plan", "--robot", "baxter", "--waypoints", str(bad)], capsys)
    assert code == 2 and "line 2" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--max-acceleration", "2"], "add --time"),
        (["--time", "--rate", "0"], "--rate 0.0"),
        (["--time", "--velocity-scale", "1.5"], "--velocity-scale 1.5"),
        (["--trajectory", "traj.txt"], ".csv, .json, .mcap, .db3"),
        (["--time", "--max-acceleration", "-1"], "max_acceleration must be positive"),
        (["--time", "--max-acceleration", "1,2,3"], "max_acceleration has 3 values"),
        (["--time", "--joint-limits", "/nonexistent/joint_limits.yaml"], "cannot read joint limits file"),
    ],
)
def test_bad_timing_options_are_one_line_exit_2(baxter, tmp_path, capsys, extra, message):
    args = ["plan", "--robot", "baxter", "--q0", _words(Q0), "--goal", _seven(_pin_tip(baxter, QS[0]))]
    code, out, err = _run(args + [e.replace("traj.txt", str(tmp_path / "traj.txt")) for e in extra], capsys)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert "Desired pose" not in out  # rejected before planning


def test_joint_limits_yaml_and_json_trajectory(baxter, tmp_path, capsys):
    yaml_path = tmp_path / "joint_limits.yaml"
    yaml_path.write_text(
        "joint_limits:\n"
        + "".join(
            f"  {name}:\n    has_velocity_limits: true\n    max_velocity: 0.8\n"
            "    has_acceleration_limits: true\n    max_acceleration: 0.6\n"
            for name in baxter.joint_names
        )
    )
    out_traj = tmp_path / "traj.json"
    args = ["plan", "--robot", "baxter", "--q0", _words(Q0), "--goal", _seven(_pin_tip(baxter, QS[1]))]
    args += ["--joint-limits", str(yaml_path), "--trajectory", str(out_traj), "--velocity-scale", "0.5"]
    code, out, err = _run(args, capsys)
    assert code == 0, err
    assert "yaml: left_s0 0.4" in out  # 0.8 x 0.5
    doc = json.loads(out_traj.read_text())
    qd = np.array([p["velocities"] for p in doc["points"]])
    qdd = np.array([p["accelerations"] for p in doc["points"]])
    assert np.max(np.abs(qd)) <= 0.4 * (1 + 1e-6) and np.max(np.abs(qdd)) <= 0.6 * (1 + 1e-6)
    assert np.max(np.abs(qdd)) > 0.5  # the acceleration limit is used


def test_replay_times_a_saved_plan_or_reads_a_trajectory(baxter, tmp_path, capsys):
    plan_file, traj_file = tmp_path / "plan.json", tmp_path / "traj.csv"
    args = ["plan", "--robot", "baxter", "--q0", _words(Q0), "--goal", _seven(_pin_tip(baxter, QS[0]))]
    code, _, err = _run(args + ["--out", str(plan_file), "--trajectory", str(traj_file)], capsys)
    assert code == 0, err
    code, out, err = _run(["replay", str(plan_file), "--trajectory", str(traj_file)], capsys)
    assert code == 0 and "trajectory       :" in out, err
    code, out, err = _run(["replay", str(plan_file), "--time", "--max-acceleration", "2"], capsys)
    assert code == 0 and "peak acceleration:" in out and "user: left_s0 2" in out, err
    code, out, err = _run(["replay", str(plan_file), "--trajectory", str(traj_file), "--time"], capsys)
    assert code == 2 and "not both" in err


def test_subprocess_writes_an_mcap(baxter, tmp_path):
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import Reader

    out = tmp_path / "traj.mcap"
    goal = _seven(_pin_tip(baxter, QS[0]))
    proc = subprocess.run(
        [sys.executable, "-m", "planner.cli", "plan", "--robot", "baxter", "--q0", _words(Q0), "--goal", goal,
         "--trajectory", str(out), "--rate", "100"],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "trajectory written to" in proc.stdout
    with Reader(out) as reader:
        assert [c.msgtype for c in reader.connections] == ["trajectory_msgs/msg/JointTrajectory"]
        assert reader.message_count == 1
