"""Regression tests for issue 11's reproducers: bounded input, honest results, PlannerError everywhere.

Each test is a reproducer that failed before its fix, checked against an independent value
(Pinocchio called here, yourdfpy's FK of the URDF, file-system facts).
"""

from __future__ import annotations

import functools
import importlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from planner import PlanFileError, PlannerError, Robot, cli, plan
from planner import dualquat as dq
from planner import io as pio
from planner.errors import InvalidConfigurationError, InvalidOptionError, InvalidPoseError
from planner.plan import goal_errors
from planner.reach import reach_bound
from planner.result import STATUSES, Plan

ROOT = Path(__file__).resolve().parent.parent
BAXTER_Q0 = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])


@pytest.fixture(scope="module")
def baxter(baxter_left: Robot) -> Robot:  # (conftest's, under a shorter name; conftest also gives kinova)
    return baxter_left


def _eq9(T1: np.ndarray, T2: np.ndarray) -> float:
    """Report eq. (9) from Pinocchio's quaternions: min(‖q₁ − q₂‖, ‖q₁ + q₂‖)."""
    q1 = pin.Quaternion(np.asarray(T1)[:3, :3]).coeffs()
    q2 = pin.Quaternion(np.asarray(T2)[:3, :3]).coeffs()
    return float(min(np.linalg.norm(q1 - q2), np.linalg.norm(q1 + q2)))


def _run_cli(*argv, timeout=120):
    """The installed command in a subprocess (``python -m planner.cli``)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run(
        [sys.executable, "-m", "planner.cli", *map(str, argv)], capture_output=True, text=True, timeout=timeout, env=env
    )


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("planner: ") and "Traceback" not in err, err
    return lines[0]


# ---------------------------------------------------------------------------------- item 3: bounded reads
def test_goal_file_dev_zero_and_fifo_are_refused_at_once(tmp_path):
    started = time.monotonic()
    with pytest.raises(PlanFileError, match="character device, not a regular file"):
        pio.load_goal("/dev/zero")
    fifo = tmp_path / "goal.json"
    os.mkfifo(fifo)
    result = {}
    reader = threading.Thread(target=lambda: result.setdefault("err", _catch(pio.load_goal, fifo)), daemon=True)
    reader.start()
    reader.join(5.0)
    assert not reader.is_alive(), "reading a FIFO without a writer blocked"
    assert isinstance(result["err"], PlanFileError) and "FIFO" in str(result["err"])
    with pytest.raises(PlanFileError, match="FIFO"):
        pio.load_plan(fifo)
    assert time.monotonic() - started < 5.0


def _catch(function, *args):
    try:
        function(*args)
    except Exception as err:  # noqa: BLE001 - the test inspects it
        return err
    return None


def test_reads_are_bounded_in_size(tmp_path):
    big = tmp_path / "big.txt"
    big.write_bytes(b"1 " * 5000)  # 10 kB
    with pytest.raises(PlanFileError, match=r"is 10000 bytes; the limit is 4096 bytes"):
        pio.read_bounded(big, 4096, "goal file")
    assert pio.read_bounded(big, 10000) == big.read_bytes()
    folder = tmp_path / "folder.json"
    folder.mkdir()
    with pytest.raises(PlanFileError, match="a folder, not a regular file"):
        pio.load_goal(folder)


def test_cli_goal_file_dev_zero_exit_2(tmp_path):
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    for source in ("/dev/zero", fifo):
        proc = _run_cli("plan", "--robot", "baxter", "--goal-file", source, timeout=120)
        assert proc.returncode == 2
        assert "not a regular file" in _one_error_line(proc.stderr)


# ---------------------------------------------------------------------------------- item 5: continuous joints
def test_continuous_joint_far_beyond_a_turn_is_refused(kinova):
    goal = kinova.fk(kinova.neutral())
    for value in (1e14, 1e16, -1e7):
        q0 = kinova.neutral()
        q0[0] = value
        with pytest.raises(InvalidConfigurationError, match=r"beyond ±1e\+06 \(rad or m\): j2s6s200_joint_1 = "):
            plan(kinova, q0, goal)


def test_continuous_joints_are_wrapped_and_poses_are_fk_of_the_path(kinova, urdf_fk):
    rng = np.random.default_rng(5)
    q0 = kinova.random_configuration(rng, 0.1)
    q0[0] += 2.0 * np.pi * 150  # 150 turns on: the same pose
    q0[3] -= 2.0 * np.pi * 7
    goal = kinova.fk(kinova.random_configuration(rng, 0.1))
    result = plan(kinova, q0, goal, self_collision=False)  # (about joint values, not bodies)
    assert result.converged, result.message
    assert abs(result.path[0][0]) <= np.pi and abs(result.path[0][3]) <= np.pi
    assert result.extra["q0_wrapped"] == {"j2s6s200_joint_1": q0[0], "j2s6s200_joint_4": q0[3]}
    names = kinova.joint_names
    start = urdf_fk(kinova.urdf_path, kinova.tip, kinova.base, dict(zip(names, q0)))  # yourdfpy, unwrapped q0
    np.testing.assert_allclose(result.poses[0], start, atol=1e-9)
    for q, T in zip(result.path, result.poses, strict=True):
        np.testing.assert_allclose(
            T, urdf_fk(kinova.urdf_path, kinova.tip, kinova.base, dict(zip(names, q))), atol=1e-9
        )
    assert np.max(np.abs(np.diff(result.path, axis=0))) <= result.options["max_joint_step"] + 1e-12
    final = urdf_fk(kinova.urdf_path, kinova.tip, kinova.base, dict(zip(names, result.path[-1])))
    assert np.linalg.norm(final[:3, 3] - goal[:3, 3]) <= 1e-3 and _eq9(final, goal) <= 1e-3


# ---------------------------------------------------------------------------------- item 6: exact eq. (9)
@pytest.mark.parametrize("angle", [3e-8, 1e-10, 1e-13, np.pi - 1e-9, np.pi - 1e-3, 1.0])
def test_eq9_is_exact_for_tiny_and_near_pi_rotations(angle):
    rng = np.random.default_rng(int(angle * 1e6) % 1000)
    goal = pin.SE3.Random().homogeneous
    axis = rng.normal(size=3)
    T = goal.copy()
    T[:3, :3] = goal[:3, :3] @ pin.exp3(angle * axis / np.linalg.norm(axis))
    e_r = goal_errors(T, goal)[1][0]
    assert abs(e_r - _eq9(T, goal)) <= 1e-15 + 1e-12 * _eq9(T, goal)
    assert e_r == pytest.approx(2.0 * math.sin(angle / 4.0), rel=1e-6)


def test_rotation_tolerance_1e_12_is_honest(baxter):
    start = baxter.fk(BAXTER_Q0)
    goal = start.copy()
    goal[:3, :3] = start[:3, :3] @ pin.exp3(np.array([3e-8, 0.0, 0.0]))  # φ = 1.5e-8: acos said 0
    result = plan(baxter, BAXTER_Q0, goal, rotation_tolerance=1e-12, position_tolerance=1e-9)
    assert result.rotation_errors[0] == pytest.approx(_eq9(start, goal), rel=1e-6) and result.rotation_errors[0] > 1e-8
    final = baxter.fk(result.path[-1])
    if result.converged:
        assert _eq9(final, goal) <= 1e-12 + 1e-15
    else:
        assert result.iterations > 0  # it did not claim the start was the goal


# ---------------------------------------------------------------------------------- item 8: plan files
@pytest.fixture
def small_plan(tmp_path, small_arm_urdf):
    robot = Robot.from_urdf(small_arm_urdf, tip="tool")
    result = plan(robot, [0.2, 0.3, 0.05], robot.fk(np.array([0.5, 0.1, 0.15])))
    return robot, result


def test_replay_refuses_a_plan_whose_robot_changed(tmp_path, small_arm_urdf, small_plan):
    robot, result = small_plan
    saved = pio.save_plan(result, tmp_path / "p.json", robot=robot)
    # The same file name, now a robot with a longer first link: FK(path) is 0.25 m off the recorded poses.
    small_arm_urdf.write_text(small_arm_urdf.read_text().replace('xyz="0 0 0.2"', 'xyz="0 0 0.45"'))
    changed = Robot.from_urdf(small_arm_urdf, tip="tool")
    with pytest.raises(PlanFileError, match=r"does not match its robot: at step \d+ .* 0\.25 m"):
        pio.load_plan(saved, robot=changed)
    proc = _run_cli("replay", saved)
    assert proc.returncode == 2
    assert "does not match its robot" in _one_error_line(proc.stderr)


def test_nan_path_entries_are_refused(tmp_path, small_plan):
    robot, result = small_plan
    saved = pio.save_plan(result, tmp_path / "p.json", robot=robot)
    doc = json.loads(saved.read_text())
    doc["path"][2][1] = "NaN"
    saved.write_text(json.dumps(doc))
    with pytest.raises(PlanFileError, match="path has a NaN or infinite value at step 2"):
        pio.load_plan(saved)


def test_csv_cut_at_a_row_boundary_is_detected(tmp_path, small_plan):
    robot, result = small_plan
    saved = pio.save_plan(result, tmp_path / "p.csv", robot=robot)
    lines = saved.read_text().splitlines(keepends=True)
    (tmp_path / "cut.csv").write_text("".join(lines[:-2]))  # two whole rows fewer
    with pytest.raises(PlanFileError, match=rf"has {len(result.path) - 2} step rows but records {len(result.path)}"):
        pio.load_plan(tmp_path / "cut.csv")
    header_only = [line for line in lines if line.startswith("#")] + [lines[6]]
    (tmp_path / "header.csv").write_text("".join(header_only))
    with pytest.raises(PlanFileError, match="has 0 step rows"):
        pio.load_plan(tmp_path / "header.csv")
    no_count = [line for line in lines if not line.startswith("# rows:")]
    (tmp_path / "old.csv").write_text("".join(no_count))
    with pytest.raises(PlanFileError, match=r"no '# rows: N' line"):
        pio.load_plan(tmp_path / "old.csv")
    (tmp_path / "mid.csv").write_text("".join(lines)[:-7])  # cut inside the last row
    with pytest.raises(PlanFileError, match="cut short"):
        pio.load_plan(tmp_path / "mid.csv")


@pytest.mark.parametrize(
    "change, match",
    [
        ({"options": [1, 2]}, r"'options' is \[1, 2\]; expected a object \(dict\)"),
        ({"extra": "x"}, r"'extra' is 'x'"),
        ({"status": "done"}, r"status 'done' is not one of converged"),
        ({"joint_names": [1, 2, 3]}, "must be a list of strings"),
        ({"robot": [1]}, "robot record is"),
        ({"path": [], "poses": [], "position_errors": [], "rotation_errors": []}, "has no steps"),
    ],
)
def test_plan_files_with_wrong_field_types_are_plan_file_errors(tmp_path, small_plan, change, match):
    robot, result = small_plan
    saved = pio.save_plan(result, tmp_path / "p.json", robot=robot)
    doc = json.loads(saved.read_text())
    doc.update(change)
    saved.write_text(json.dumps(doc))
    with pytest.raises(PlanFileError, match=match):
        pio.load_plan(saved)


def test_deeply_nested_files_are_plan_file_errors(tmp_path):
    deep = "[" * 100_000 + "]" * 100_000
    (tmp_path / "goal.json").write_text(deep)
    with pytest.raises(PlanFileError, match="nests brackets too deeply"):
        pio.load_goal(tmp_path / "goal.json")
    (tmp_path / "plan.json").write_text('{"format": ' + deep + "}")
    with pytest.raises(PlanFileError, match="nests brackets too deeply"):
        pio.load_plan(tmp_path / "plan.json")
    with pytest.raises(InvalidPoseError, match="is not a list of numbers"):
        pio.parse_goal(json.loads("[" * 500 + "1" + "]" * 500))


# ---------------------------------------------------------------------------------- item 9: honest messages
def test_report_mode_says_when_its_path_leaves_the_limits(baxter, urdf_joints):
    rng = np.random.default_rng(3)
    limits = urdf_joints(baxter.urdf_path)
    found = 0
    for _ in range(12):
        q0 = baxter.random_configuration(rng, 0.05)
        goal = baxter.fk(baxter.random_configuration(rng, 0.05))
        result = plan(baxter, q0, goal, mode="report", self_collision=False)
        lower = np.array([limits[n].limit.lower for n in baxter.joint_names])
        upper = np.array([limits[n].limit.upper for n in baxter.joint_names])
        outside = np.flatnonzero(((result.path < lower) | (result.path > upper)).any(axis=1))
        violations = result.extra.get("limit_violations")
        if not len(outside):
            assert not violations and "joint limits" not in result.message
            continue
        found += 1
        assert violations["configurations"] == len(outside) and violations["first_at"] == outside[0]
        worst = np.maximum(lower - result.path, result.path - upper).max()
        assert violations["by"] == pytest.approx(worst, abs=1e-12) and violations["unit"] == "rad"
        assert f"leaves the joint limits (the report's rule ignores them) at {len(outside)} of" in result.message
    assert found >= 3


@pytest.mark.parametrize("name, distance", [("baxter", 3.0), ("baxter", 7.8), ("kinova", 3.0), ("kinova", 7.8)])
def test_goals_beyond_reach_are_unreachable_before_any_iteration(name, distance, baxter, kinova):
    robot = {"baxter": baxter, "kinova": kinova}[name]
    q0 = robot.neutral()
    start = robot.fk(q0)
    goal = start.copy()
    direction = np.array([1.0, 0.5, 0.2]) / np.linalg.norm([1.0, 0.5, 0.2])
    goal[:3, 3] = start[:3, 3] + distance * direction
    for mode in ("default", "report"):
        started = time.perf_counter()
        result = plan(robot, q0, goal, mode=mode)
        assert time.perf_counter() - started < 1.0
        assert result.status == "unreachable" and result.iterations == 0 and not result.converged
        assert "unreachable, no iteration was run" in result.message
        assert result.extra["goal_distance_m"] > result.extra["reach_m"]
    assert "unreachable" in STATUSES


@pytest.mark.parametrize("name", ["baxter", "panda", "ur5", "kinova", "xarm7", "prismatic_arm"])
def test_reach_bound_holds_and_reachable_goals_are_never_unreachable(name, urdf_fk):
    if name == "prismatic_arm":
        robot = Robot.from_urdf(ROOT / "urdf" / "prismatic_arm.urdf", tip="tool")
    else:
        robot = Robot.from_example(name)
    rng = np.random.default_rng(8)
    reach = reach_bound(robot, robot.neutral())
    farthest = 0.0
    for _ in range(400):
        q = robot.random_configuration(rng)
        p = urdf_fk(robot.urdf_path, robot.tip, robot.base, dict(zip(robot.joint_names, q)))[:3, 3]
        farthest = max(farthest, float(np.linalg.norm(p - reach.center)))
    assert farthest <= reach.radius
    for _ in range(30):  # FK of random configurations, from random starts: never called unreachable
        q0, q = robot.random_configuration(rng), robot.random_configuration(rng)
        assert plan(robot, q0, robot.fk(q), max_iterations=1, self_collision=False).status != "unreachable"


def test_reach_bound_is_kept_per_robot_and_follows_its_limits():
    """The bound is computed once per robot and limits; a changed prismatic travel gives a new one.

    The bound sums the slider's largest travel max(|lower|, |upper|) (the module docstring): moving
    its upper limit 0.25 m beyond that travel must add 0.25 m to the radius.
    """
    robot = Robot.from_urdf(ROOT / "urdf" / "prismatic_arm.urdf", tip="tool")
    q = robot.neutral()
    first = reach_bound(robot, q)
    assert reach_bound(robot, robot.random_configuration(np.random.default_rng(3))) is first
    assert not first.center.flags.writeable
    assert reach_bound(robot, q, limits=False).radius == math.inf
    i = next(
        j
        for j, name in enumerate(robot.joint_names)
        if robot.model.joints[robot.model.getJointId(name)].shortname().startswith("JointModelP")
    )
    k = robot.model.joints[robot.model.getJointId(robot.joint_names[i])].idx_q
    travel = max(abs(robot.model.lowerPositionLimit[k]), abs(robot.model.upperPositionLimit[k]))
    upper = robot.model.upperPositionLimit.copy()
    upper[k] = travel + 0.25
    robot.model.upperPositionLimit = upper
    assert reach_bound(robot, q).radius == pytest.approx(first.radius + 0.25, abs=1e-12)


# ---------------------------------------------------------------------------------- items 10, 11, 13
@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--q0", "pi/0,-0.55,0,0.75,0,1.26,0"], "'pi/0' divides by zero"),
        (["--tau", "pi/0"], "'pi/0' divides by zero"),
        (["--lock", "head_pan=pi/0"], "divides by zero"),
        (["--q0", "1e308pi,0,0,0,0,0,0"], "beyond the range of floating-point numbers"),
        (["--live", "--live-seconds", "-1"], "--live-seconds -1.0: expected a positive number"),
        (["--max-joint-step", "1e-8"], "max_joint_step = 1e-08 is out of range"),
    ],
)
def test_bad_numbers_are_one_line_exit_2(capsys, argv, fragment):
    code = cli.main(
        ["plan", "--robot", "baxter", "--goal", "0.7463,0.6413,-0.0374,0.0443,-0.5984,0.7993,0.0332", *argv]
    )
    out, err = capsys.readouterr()
    assert code == 2
    assert fragment in _one_error_line(err)


def test_error_lines_are_bounded(tmp_path, capsys):
    many = tmp_path / "many.json"
    many.write_text(json.dumps(list(range(1_000_000))))
    code = cli.main(["plan", "--robot", "baxter", "--goal-file", str(many)])
    line = _one_error_line(capsys.readouterr().err)
    assert code == 2 and len(line) < 1000 and "1000000 numbers" in line
    text = tmp_path / "many.txt"
    text.write_text(" ".join(["0.5"] * 1_000_000))
    code = cli.main(["plan", "--robot", "baxter", "--goal-file", str(text)])
    line = _one_error_line(capsys.readouterr().err)
    assert code == 2 and len(line) < 1000 and "more than 16 numbers" in line
    assert len(cli._bounded("x" * 10**6)) <= cli.MAX_ERROR_CHARS


def test_warnings_do_not_reach_stderr(capsys, monkeypatch):
    planning = importlib.import_module("planner.plan")  # (the module; planner.plan is the function)

    def noisy(*args, **kwargs):
        np.float64(1e308) * 10.0  # a real numpy RuntimeWarning (overflow)
        raise InvalidOptionError("the one error line")

    monkeypatch.setattr(planning, "plan", noisy)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        code = cli.main(["plan", "--robot", "baxter", "--goal", "0.7463,0.6413,-0.0374,0.0443,-0.5984,0.7993,0.0332"])
    assert code == 2 and _one_error_line(capsys.readouterr().err) == "planner: error: the one error line"


@pytest.mark.parametrize(
    "call, error",
    [
        (lambda a: dq.mul(a, np.ones(7)), InvalidPoseError),
        (lambda a: dq.mul(a.astype(complex), a), InvalidPoseError),
        (lambda a: dq.check_transform(np.eye(4) * (1 + 0j)), InvalidPoseError),
        (lambda a: dq.quat_distance([1j, 0, 0, 0], [1, 0, 0, 0]), InvalidPoseError),
        (lambda a: dq.power(a, 10**400), InvalidOptionError),
        (lambda a: dq.power(a, float("inf")), InvalidOptionError),
        (lambda a: dq.power(dq.exp([0.1, 0.2, 0.3, 0.3, 0.2, 0.1]), 1e308), InvalidOptionError),
        (lambda a: dq.exp([1e300] * 6), InvalidOptionError),
        (lambda a: dq.sclerp(a, a, 1 + 2j), InvalidOptionError),
        (lambda a: dq.log([[1.0] * 8]), InvalidPoseError),
        (lambda a: dq.to_matrix([1.0, 0, 0, 0, 0, 0, 0, np.nan]), InvalidPoseError),
        (lambda a: dq.quat_from_matrix("abc"), InvalidPoseError),
    ],
)
def test_dualquat_errors_are_planner_errors_without_warnings(call, error):
    a = dq.from_matrix(np.eye(4))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(error) as info:
            call(a)
    assert isinstance(info.value, PlannerError)


@pytest.mark.parametrize(
    "options",
    [{"max_joint_step": 1e-8}, {"max_position_step": 1e-8}, {"max_rotation_step": 1e-9}, {"max_iterations": 10**9}],
)
def test_options_that_would_make_a_plan_unbounded_are_refused(baxter, options):
    with pytest.raises(InvalidOptionError, match="is out of range"):
        plan(baxter, BAXTER_Q0, baxter.fk(BAXTER_Q0), **options)


# ---------------------------------------------------------------------------------- signals, temp files
def _wait_until_numpy_is_loaded(pid: int, timeout: float = 60.0) -> None:
    """Wait until the process has mapped numpy's core library: Python's own start-up (``site``) is over,
    ``planner`` (whose first import installs the handlers) is being imported. On a loaded machine the
    interpreter's start-up alone can take most of a second; the delays count from here."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if "_multiarray_umath" in Path(f"/proc/{pid}/maps").read_text():
                return
        except OSError:
            return  # the process is gone (or there is no /proc): the delays count from the start
        time.sleep(0.01)


def _default_signals():
    """In the child before exec: SIGINT and SIGTERM at their defaults (an ignored signal would be inherited)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _signal_outcomes(argv, signum, fractions):
    """(delay, returncode, stderr) for the command stopped by ``signum`` at each fraction of its run (if still running).

    The command's own run time (from numpy's loading to its end) is measured first, uninterrupted;
    the delays are those fractions of it, so the signals land all along the run, start-up included,
    however fast or loaded the machine is.
    """
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    command = [sys.executable, "-m", "planner.cli", *argv]
    # (a child inherits an ignored SIGINT, and Python then leaves it ignored, as it should: a test
    # run that ignores it, e.g. after a library set SIG_IGN in this process, must not pass that on)
    popen = functools.partial(
        subprocess.Popen, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, preexec_fn=_default_signals
    )
    proc = popen(command)
    _wait_until_numpy_is_loaded(proc.pid)
    started = time.monotonic()
    complete, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0
    run_time = time.monotonic() - started
    outcomes = []
    for fraction in fractions:
        delay = fraction * run_time
        proc = popen(command)
        _wait_until_numpy_is_loaded(proc.pid)
        time.sleep(delay)
        running = proc.poll() is None
        if running:
            proc.send_signal(signum)
        out, err = proc.communicate(timeout=120)
        # A signal that lands while the interpreter shuts down (its work and output done, Python's
        # default handlers back) ends it silently: the command had ended before the signal.
        ended = proc.returncode == -signum and not err and out == complete
        if running and not ended:
            outcomes.append((delay, proc.returncode, err.decode()))
    return outcomes


@pytest.mark.parametrize(
    "signum, code, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")]
)
def test_ctrl_c_and_sigterm_at_any_moment_one_line(signum, code, word):
    argv = ["info", "--robot", "baxter"]  # imports, Baxter's URDF: 0.3-5 s
    outcomes = _signal_outcomes(argv, signum, [0.0, 0.2, 0.4, 0.6, 0.8])
    assert len(outcomes) >= 2, "the command ended before the signals: nothing was tested"
    for delay, returncode, err in outcomes:
        assert returncode == code, (delay, returncode, err)
        assert err.strip() == f"planner: error: {word}", (delay, err)


def test_sigterm_during_a_write_leaves_no_temp_file(tmp_path):
    script = (
        "import sys, time\n"
        "from planner.io import atomic_write\n"
        "def slow(f):\n"
        "    f.write(b'x' * 1000); f.flush(); print('writing', flush=True); time.sleep(60)\n"
        "atomic_write(sys.argv[1], slow)\n"
    )
    target = tmp_path / "plan.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", script, str(target)], stdout=subprocess.PIPE, env=env, text=True)
    assert proc.stdout.readline().strip() == "writing"
    temps = [p.name for p in tmp_path.iterdir()]
    assert len(temps) == 1 and temps[0].startswith(f".plan.json.{proc.pid}.") and temps[0].endswith(".tmp")
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 143
    proc.stdout.close()
    assert list(tmp_path.iterdir()) == []


def test_after_sigkill_the_next_write_removes_the_stale_temp_file(tmp_path, small_plan):
    robot, result = small_plan
    folder = tmp_path / "out"
    folder.mkdir()
    target = folder / "plan.json"
    script = (
        "import sys, time\n"
        "from planner.io import atomic_write\n"
        "def slow(f):\n"
        "    f.write(b'x'); f.flush(); print('writing', flush=True); time.sleep(60)\n"
        "atomic_write(sys.argv[1], slow)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", script, str(target)], stdout=subprocess.PIPE, env=env, text=True)
    assert proc.stdout.readline().strip() == "writing"
    proc.kill()
    proc.wait(timeout=30)
    proc.stdout.close()
    stale = [p for p in folder.iterdir() if p.name.endswith(".tmp")]
    assert len(stale) == 1
    live = folder / f".plan.json.{os.getpid()}.keepme.tmp"  # a temp file of a live writer stays
    live.write_bytes(b"")
    pio.save_plan(result, target, robot=robot)
    assert sorted(p.name for p in folder.iterdir()) == sorted([target.name, live.name])


def test_stale_meshcat_folders_are_removed(tmp_path):
    from planner import replay

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f"planner-meshcat-{dead.pid}-abcd"
    stale.mkdir()
    (stale / "ready.json").write_text(json.dumps({"pid": dead.pid}))
    mine = tmp_path / f"planner-meshcat-{os.getpid()}-efgh"
    mine.mkdir()
    other = tmp_path / "planner-meshcat-notapid"
    other.mkdir()
    assert replay.remove_stale_workdirs(tmp_path) == [stale]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([mine.name, other.name])


# ---------------------------------------------------------------------------------- a newcomer's friction
def _summary(capsys, tmp_path, q0: str, q_goal: str):
    out_file = tmp_path / "p.json"
    code = cli.main(["plan", "--robot", "baxter", "--q0", q0, "--goal-q", q_goal, "--out", str(out_file)])
    return code, capsys.readouterr().out, pio.load_plan(out_file)[0]


def test_summary_prints_the_deviation_and_when_the_plan_left_the_path(baxter, capsys, tmp_path):
    # Two passes joined within path_tolerance of the path: the deviation, and no off-path line.
    code, out, loaded = _summary(capsys, tmp_path, "0,0,0,0,0,0,0", "0,0,0,-1.0,0,0,0")
    assert code == 0 and loaded.converged and loaded.extra["left_path_at"] is not None
    np.testing.assert_allclose(loaded.goal, baxter.fk(np.array([0, 0, 0, -1.0, 0, 0, 0])), atol=1e-12)
    line = next(line for line in out.splitlines() if line.startswith("path deviation"))
    assert float(line.split(":")[1].split()[0]) == pytest.approx(loaded.path_deviation, rel=1e-3)
    assert loaded.path_deviation <= loaded.options["path_tolerance"] and "off the path" not in out
    # A join that leaves the path: one line says where and how far.
    q0, q_goal = (
        "0.5904,0.3578,-0.8554,0.1911,0.3942,-0.9052,1.2046",
        "-0.4737,-0.6736,2.6165,1.9599,1.893,0.4434,2.4317",
    )
    code, out, loaded = _summary(capsys, tmp_path, q0, q_goal)
    assert code == 0 and loaded.converged and loaded.path_deviation > loaded.options["path_tolerance"]
    left, back = loaded.extra["left_path_at"], loaded.extra["rejoined_path_at"]
    assert f"off the path     : the plan left the screw path between steps {left} and {back}" in out
    assert f"by up to {loaded.path_deviation:.4g} m" in out


def test_info_prints_the_tip_pose_as_goal_numbers(baxter, capsys, urdf_fk):
    q = np.array([0.1, -0.4, 0.2, 1.0, -0.3, 0.9, 0.4])
    code = cli.main(["info", "--robot", "baxter", "--q", ",".join(map(str, q))])
    out = capsys.readouterr().out
    assert code == 0
    numbers = [line for line in out.splitlines() if "as --goal (x,y,z,qw,qx,qy,qz):" in line][0].split(": ")[1]
    values = np.array([float(v) for v in numbers.split(",")])
    expected = urdf_fk(baxter.urdf_path, baxter.tip, baxter.base, dict(zip(baxter.joint_names, q)))
    np.testing.assert_allclose(values[:3], expected[:3, 3], atol=1e-9)
    quat = pin.Quaternion(pin.Quaternion(values[3], values[4], values[5], values[6]).toRotationMatrix())
    assert _eq9(quat.toRotationMatrix(), expected) <= 1e-9 and values[3] >= 0.0


def test_plan_help_shows_the_defaults(capsys):
    assert cli.main(["plan", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for fragment in ("default 0.001 [0.01]", "default 5000 [2000]", "(default 0.05)", "(default 0.003)", "(0.5)"):
        assert fragment in text, fragment


def test_max_joint_step_of_a_known_path():
    path = np.array([[0.0, 0.0], [0.1, -0.3], [0.15, -0.3], [0.15, -0.25]])
    poses = np.tile(np.eye(4), (4, 1, 1))
    result = Plan(
        path=path,
        poses=poses,
        goal=np.eye(4),
        position_errors=np.zeros(4),
        rotation_errors=np.zeros(4),
        status="converged",
        message="",
        joint_names=("a", "b"),
        mode="default",
        options={},
        elapsed=0.0,
    )
    assert result.max_joint_step == pytest.approx(0.3)  # row 0 → 1, joint b
    assert result.iterations == 3
    np.testing.assert_array_equal(result.q_final, [0.15, -0.25])


def test_sigterm_of_the_live_viewer_removes_its_server_and_folder(tmp_path, small_arm_urdf):
    pytest.importorskip("meshcat", reason="the live viewer needs the [viz] extra")
    import tempfile

    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    argv = ["plan", "--robot", small_arm_urdf, "--tip", "tool", "--q0", "0.2,0.3,0.05", "--goal-q", "0.25,0.35,0.07"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "planner.cli", *map(str, argv), "--live", "--live-seconds", "300"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        line = ""
        while "live viewer at" not in line and time.monotonic() < deadline:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, proc.stderr.read()
        folders = list(Path(tempfile.gettempdir()).glob(f"planner-meshcat-{proc.pid}-*"))
        assert len(folders) == 1, folders
        server = json.loads((folders[0] / "ready.json").read_text())["pid"]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 143
        assert proc.stderr.read().strip() == "planner: error: terminated"
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
        proc.stderr.close()
    assert not folders[0].exists()
    assert not pio.process_alive(server)  # (an unreaped zombie counts as gone)


@pytest.mark.parametrize("name", ["limits.yaml", "cases.csv", "traj.csv", "waypoints.txt"])
def test_input_files_that_are_fifos_are_refused_at_once(tmp_path, name):
    """A FIFO with no writer would block a plain read forever: every reader refuses it at once."""
    from planner.batch_files import read_cases
    from planner.limits import read_joint_limits_yaml
    from planner.trajectory_io import load_trajectory

    reader = {
        "limits.yaml": read_joint_limits_yaml,
        "cases.csv": read_cases,
        "traj.csv": load_trajectory,
        "waypoints.txt": pio.load_waypoints,
    }[name]
    fifo = tmp_path / name
    os.mkfifo(fifo)
    started = time.monotonic()
    with pytest.raises(PlanFileError, match="not a regular file"):
        reader(fifo)
    assert time.monotonic() - started < 5
