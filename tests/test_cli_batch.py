"""The ``planner batch`` command: cases files, bad rows, usage errors, SIGKILL and --resume, --scheduler.

References: plans computed here directly with ``planner.plan`` on the same cases (the batch's
table and paths must equal them); cases files written with the csv module; a real Dask
scheduler and two real ``dask worker`` processes started here on 127.0.0.1.
"""

from __future__ import annotations

import contextlib
import csv
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from planner import Robot, cli, load_batch, plan
from planner.batch import collision_free, random_cases


@pytest.fixture(scope="module")
def cases(baxter_left):
    return random_cases(baxter_left, 12, seed=5, accept=collision_free(baxter_left))


@pytest.fixture(scope="module")
def serial(baxter_left, cases):
    return [plan(baxter_left, c.q0, c.goal) for c in cases]


def run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def numbers(values):
    return " ".join(repr(float(v)) for v in np.ravel(values))


def check_folder(folder: Path, cases, serial, ids=None):
    batch = load_batch(folder)
    assert batch.complete
    lines = (folder / "results.csv").read_text().splitlines()[1:]
    assert sorted(int(line.split(",")[0]) for line in lines) == list(range(len(cases)))  # once each
    for k, (c, p) in enumerate(zip(cases, serial, strict=True)):
        assert batch.table["id"][k] == str(c.id if ids is None else ids[k])
        assert batch.table["status"][k] == p.status
        assert batch.table["position_error"][k] == p.position_errors[-1]
        np.testing.assert_array_equal(batch.path(k), p.path)


def test_random_cases_on_the_command_line(tmp_path, capsys, cases, serial):
    code, out, err = run(
        capsys,
        "batch",
        "--random",
        12,
        "--seed",
        5,
        "--robot",
        "baxter",
        "--out",
        tmp_path / "r",
        "--keep-paths",
        "--quiet",
    )
    assert code == (0 if all(p.converged for p in serial) else 1), err
    check_folder(tmp_path / "r", cases, serial)
    assert "cases        : 12 random (seed 5, margin 0.05)" in out
    assert "planned      : 12 now in this process" in out
    converged = sum(p.converged for p in serial)
    assert f"converged {converged}" in out


def test_a_cases_file_with_bad_rows(tmp_path, capsys, cases, serial):
    path = tmp_path / "cases.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["id", "q0", "goal"])
        w.writerow(["a", numbers(cases[0].q0), numbers(cases[0].goal)])
        w.writerow(["b", "0.1 0.2 oops", numbers(cases[1].goal)])  # not numbers
        w.writerow(["c", numbers(cases[2].q0[:6]), numbers(cases[2].goal)])  # 6 joints
        w.writerow(["d", numbers(cases[3].q0), numbers(2 * cases[3].goal)])  # not a rigid transform
        w.writerow(["e", numbers(cases[4].q0), numbers(cases[4].goal)])
    code, out, err = run(capsys, "batch", path, "--robot", "baxter", "--out", tmp_path / "r", "--keep-paths")
    assert code == 1
    assert err.count("\n") == 1 and err.startswith("planner: not all reached: ") and "(3 raised)" in err
    batch = load_batch(tmp_path / "r")
    assert list(batch.table["id"]) == ["a", "b", "c", "d", "e"]
    assert list(batch.table["status"]) == [serial[0].status, "error", "error", "error", serial[4].status]
    assert batch.table["error"][1] == "line 3: q0 ['0.1', '0.2', 'oops'] is not numbers"
    assert batch.table["error"][2].startswith("InvalidConfigurationError: configuration has shape (6,)")
    assert batch.table["error"][3].startswith("InvalidPoseError:")
    np.testing.assert_array_equal(batch.path(0), serial[0].path)
    np.testing.assert_array_equal(batch.path(4), serial[4].path)
    assert "error        : case b: line 3" in out


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["missing.csv", "--out", "r"], "cannot read cases file"),
        (["cases.txt", "--out", "r"], "suffix '.txt'"),
        (["cols.csv", "--out", "r"], "expected q0 and goal"),
        (["--out", "r"], "give a cases file or --random N"),
        (["cols.csv", "--random", "3", "--out", "r"], "give a cases file or --random N"),
        (["--random", "3", "--resume"], "--resume needs --out DIR"),
        (["--random", "3", "--keep-paths"], "--keep-paths needs --out DIR"),
        (["--random", "3", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "not allowed with argument"),
        (["--random", "3", "--random-typo"], "unrecognized arguments"),
        (["--random", "0", "--out", "r"], "'0' is not a whole number >= 1"),
        (["--random", "3", "--out", "r", "--mode", "report", "--tau", "2"], "tau = 2.0 is out of range"),
        (["--random", "3", "--out", "r", "--flush-seconds", "-1"], "--flush-seconds -1.0"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch, argv, match):
    (tmp_path / "cases.txt").write_text("q0,goal\n")
    (tmp_path / "cols.csv").write_text("start,end\n1,2\n")
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, "batch", *argv, "--robot", "baxter")
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("planner: error: ") and match in err, err
    assert not (tmp_path / "r").exists()  # nothing is written before the error


def test_a_folder_holding_another_batch_is_refused(tmp_path, capsys):
    code, _, err = run(capsys, "batch", "--random", 1, "--robot", "baxter", "--out", tmp_path / "r", "--quiet")
    assert code in (0, 1), err
    code, _, err = run(capsys, "batch", "--random", 1, "--robot", "baxter", "--out", tmp_path / "r", "--quiet")
    assert code == 2 and "already holds a batch (1 cases done); pass --resume" in err
    code, _, err = run(
        capsys, "batch", "--random", 1, "--seed", 1, "--robot", "baxter", "--out", tmp_path / "r", "--resume"
    )
    assert code == 2 and "holds a different batch" in err and '"seed": 0' in err and '"seed": 1' in err


def test_unreadable_cases_file_in_a_subprocess(tmp_path):
    (tmp_path / "latin.csv").write_bytes(b"q0,goal\n\xe9\n")
    proc = subprocess.run(
        [sys.executable, "-m", "planner.cli", "batch", "latin.csv", "--robot", "baxter"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "cannot read cases file 'latin.csv'" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_sigkill_midway_then_resume(tmp_path, capsys, cases, serial):
    folder = tmp_path / "r"
    argv = ["batch", "--random", "12", "--seed", "5", "--robot", "baxter", "--out", str(folder), "--keep-paths"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "planner.cli", *argv, "--flush-seconds", "0", "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        table = folder / "results.csv"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if table.exists() and table.read_text().count("\n") >= 3:  # header and 2 rows
                break
            assert proc.poll() is None, "the batch ended before it could be killed"
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    done = len(load_batch(folder))
    assert 2 <= done < len(cases)
    code, out, err = run(capsys, *argv, "--resume", "--quiet")
    assert code == (0 if all(p.converged for p in serial) else 1), err
    assert f"planned      : {len(cases) - done} now in this process, {done} done before" in out
    check_folder(folder, cases, serial)


# ------------------------------------------------------------------------------------ a Dask cluster


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def dask_cluster(request):
    """``python -m dask scheduler`` and two ``dask worker`` processes (one with two threads) on 127.0.0.1."""
    distributed = pytest.importorskip("distributed", reason="needs the [batch] extra (dask[distributed])")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    processes: list[subprocess.Popen] = []

    def signal_group(p, sig):  # each runs in its own session: its group is it and its children
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, sig)

    def stop():
        for p in processes:
            signal_group(p, signal.SIGTERM)
        for p in processes:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                signal_group(p, signal.SIGKILL)
                p.wait(timeout=10)

    request.addfinalizer(stop)
    dask = [sys.executable, "-m", "dask"]
    local = ["--host", "127.0.0.1", "--no-dashboard", "--dashboard-address", "127.0.0.1:0"]
    commands = [[*dask, "scheduler", "--port", str(port), *local, "--idle-timeout", "300"]]
    commands += [[*dask, "worker", address, "--nthreads", n, *local, "--death-timeout", "60"] for n in ("1", "2")]
    for command in commands:
        processes.append(
            subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        )
    with distributed.Client(address, timeout=60) as client:
        client.wait_for_workers(2, timeout=90)
        assert sorted(client.nthreads().values()) == [1, 2]
    return address


def test_a_batch_on_a_dask_scheduler(tmp_path, capsys, cases, serial, dask_cluster):
    code, out, err = run(
        capsys,
        "batch",
        "--random",
        12,
        "--seed",
        5,
        "--robot",
        "baxter",
        "--scheduler",
        dask_cluster,
        "--chunk-size",
        2,
        "--out",
        tmp_path / "r",
        "--keep-paths",
        "--quiet",
    )
    assert code == (0 if all(p.converged for p in serial) else 1), err
    assert f"planned      : 12 now on the Dask cluster at {dask_cluster}" in out
    check_folder(tmp_path / "r", cases, serial)


def test_robot_is_rebuilt_from_the_manifest(tmp_path, capsys, baxter_left):
    code, _, err = run(capsys, "batch", "--random", 2, "--robot", "baxter", "--out", tmp_path / "r", "--quiet")
    assert code in (0, 1), err
    from planner.io import robot_from_spec

    rebuilt = robot_from_spec(load_batch(tmp_path / "r").manifest["robot"])
    assert isinstance(rebuilt, Robot) and rebuilt.joint_names == baxter_left.joint_names


def test_random_cases_with_a_scene(tmp_path, capsys, baxter_left):
    """--scene: random starts and goals are drawn clear of the obstacles, and each case plans with them."""
    from test_avoidance import DenseReference  # Pinocchio + coal straight, no planner code

    from planner import Scene

    table_pose = np.eye(4)
    table_pose[:3, 3] = [0.7, 0.3, -0.3]
    scene = Scene().add_box("table", [1.0, 1.6, 0.05], table_pose).add_sphere("ball", 0.08, [0.6, 0.7, 0.2])
    scene.save(tmp_path / "scene.json")
    argv = ["batch", "--random", 4, "--seed", 3, "--robot", "baxter", "--scene", tmp_path / "scene.json"]
    code, out, err = run(capsys, *argv, "--out", tmp_path / "r", "--keep-paths", "--quiet")
    assert code in (0, 1), err
    batch = load_batch(tmp_path / "r")
    reference = DenseReference(baxter_left, list(scene))
    assert list(batch.table["index"]) == [0, 1, 2, 3] and set(batch.table["status"]) != {"error"}
    for k in range(4):
        path, goal = batch.path(k), batch.table["goal"][k]
        assert reference.distance(path[0]) >= 0.01 - 1e-6  # the start keeps the margin from the obstacles
        serial = plan(baxter_left, path[0], goal, scene=scene)
        assert batch.table["status"][k] == serial.status
        np.testing.assert_allclose(path, serial.path, atol=1e-12)
