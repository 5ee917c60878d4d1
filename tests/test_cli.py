"""Tests of the ``planner`` command: in-process through ``main([...])``, plus real subprocess runs."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from planner import MissingExtraError, Robot, cli
from planner import io as pio
from planner.plan import plan as run_plan

Q0 = np.array([0.2, -0.5, 0.1, 1.2, 0.1, 0.8, 0.1])  # Baxter left arm, well inside the limits
NEG_Q0 = np.array([-0.1, -0.5, 0.1, 1.2, 0.1, 0.8, 0.1])  # negative first

_EXAMPLES: dict = {}


@pytest.fixture(autouse=True)
def cached_examples(monkeypatch):
    """Load each example robot once for the whole module (Baxter takes ~0.5 s to load)."""
    original = Robot.from_example.__func__

    def cached(cls, name, tip=None, base=None, joints=None, locked=None):
        key = (name, tip, base, tuple(joints) if joints else None, tuple(sorted((locked or {}).items())))
        if key not in _EXAMPLES:
            _EXAMPLES[key] = original(cls, name, tip=tip, base=base, joints=joints, locked=locked)
        return _EXAMPLES[key]

    monkeypatch.setattr(Robot, "from_example", classmethod(cached))


@pytest.fixture(scope="module")
def baxter() -> Robot:
    return Robot.from_example("baxter")


def words(values) -> str:
    return ",".join(repr(float(v)) for v in np.asarray(values).reshape(-1))


def nearby_goal(robot: Robot, q0: np.ndarray, dp=(0.05, 0.0, 0.0)) -> np.ndarray:
    T = robot.fk(q0)
    T[:3, 3] += dp
    return T


def quat(T: np.ndarray) -> np.ndarray:
    q = pin.Quaternion(np.asarray(T)[:3, :3])
    return np.array([q.w, q.x, q.y, q.z])


def phi(T1: np.ndarray, T2: np.ndarray) -> float:
    """Report eq. (9), from Pinocchio's quaternions."""
    q1, q2 = quat(T1), quat(T2)
    return float(min(np.linalg.norm(q1 - q2), np.linalg.norm(q1 + q2)))


def run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def printed_matrices(out: str) -> tuple[np.ndarray, np.ndarray]:
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("Desired pose"))
    rows = np.array([[float(v) for v in lines[start + 1 + k].split()] for k in range(4)])
    return rows[:, :4], rows[:, 4:]


def printed_value(out: str, label: str) -> float:
    m = re.search(rf"^{label}\s*:\s*(\S+)", out, re.MULTILINE)
    assert m, f"{label!r} not printed in:\n{out}"
    return float(m.group(1))


def assert_one_line_error(err: str, *fragments: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("planner: error: "), err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])


# ------------------------------------------------------------------------------------ argv joining
@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--q0", "-0.1,0.5", "--out", "p.json"], ["--q0=-0.1,0.5", "--out", "p.json"]),
        (["--q0", "-0.1", "0.5", "-1e-3", "--out", "p.json"], ["--q0=-0.1,0.5,-1e-3", "--out", "p.json"]),
        (["--q0=-0.1,0.5"], ["--q0=-0.1,0.5"]),
        (["--q0", "neutral", "--goal", "-1,2,3", "4,5,6,7"], ["--q0", "neutral", "--goal=-1,2,3,4,5,6,7"]),
        (["--goal", "[-1,", "2,", "3]"], ["--goal=[-1,,2,,3]"]),
        (["--goal", "-1, 2, 3, 1, 0, 0, 0"], ["--goal=-1, 2, 3, 1, 0, 0, 0"]),
        (["--q0", "-pi/3", "2*pi/3", "-pi"], ["--q0=-pi/3,2*pi/3,-pi"]),
        (["--tau", "-1e-3", "--beta", "-.5"], ["--tau=-1e-3", "--beta=-.5"]),
        (["--tau", "--beta"], ["--tau", "--beta"]),
        (["replay", "p.json", "--q0"], ["replay", "p.json", "--q0"]),
        (["--", "--q0", "-1"], ["--", "--q0", "-1"]),
        (["--robot", "-1", "--q0", "-0.1,abc"], ["--robot", "-1", "--q0", "-0.1,abc"]),
    ],
)
def test_join_number_words(argv, expected):
    assert cli.join_number_words(argv) == expected


def test_number_list_values():
    assert cli.number_list("[-0.1,, 2e-3  -pi/2, 2pi, 0.5*pi]") == pytest.approx(
        (-0.1, 2e-3, -math.pi / 2, 2 * math.pi, math.pi / 2), abs=1e-15
    )
    assert math.isnan(cli.number_list("nan")[0])


# ------------------------------------------------------------------------------------ plan round trips
@pytest.mark.parametrize("suffix", [".json", ".csv", ".npz"])
def test_plan_round_trip(baxter, tmp_path, capsys, suffix):
    goal = nearby_goal(baxter, Q0, (0.05, -0.03, 0.02))
    out_file = tmp_path / f"plan{suffix}"
    code, out, err = run(
        capsys,
        "plan",
        "--robot",
        "baxter",
        "--tip",
        "left_gripper",
        "--q0",
        words(Q0),
        "--goal",
        words(goal),
        "--out",
        out_file,
    )
    assert code == cli.EXIT_OK, err
    assert err == ""
    assert f"plan written to  : {out_file}" in out
    loaded, spec = pio.load_plan(out_file)
    assert spec == {
        "example": "baxter",
        "urdf": None,
        "tip": "left_gripper",
        "base": "base",
        "joints": list(baxter.joint_names),
        "locked": dict(baxter.locked),
        "package_dirs": [],
    }
    # The file holds what plan() returns for the same inputs (it is deterministic); the goal as
    # parsed from 16 printed numbers is the typed one up to rounding.
    np.testing.assert_allclose(loaded.goal, goal, atol=1e-15)
    direct = run_plan(baxter, Q0, loaded.goal)
    np.testing.assert_array_equal(loaded.path, direct.path)
    np.testing.assert_array_equal(loaded.path[0], Q0)
    assert loaded.status == direct.status == "converged"
    np.testing.assert_allclose(loaded.goal, goal, atol=1e-15)
    # Validation, independently: FK of the file's last row against the goal (eq. 8, eq. 9 via Pinocchio).
    T_last = baxter.fk(loaded.path[-1])
    pos_err = float(np.linalg.norm(T_last[:3, 3] - goal[:3, 3]))
    rot_err = phi(T_last, goal)
    assert loaded.position_error == pytest.approx(pos_err, rel=1e-9, abs=1e-15)
    # Baxter's FK rotation is orthonormal to ~1e-11 only (URDF rpy rounding), so quaternion
    # extractions agree to ~1e-11.
    assert loaded.rotation_error == pytest.approx(rot_err, rel=1e-6, abs=1e-10)
    assert pos_err <= 1e-3 and rot_err <= 1e-3
    assert printed_value(out, "position error") == pytest.approx(pos_err, rel=1e-5)
    assert printed_value(out, "rotation error") == pytest.approx(rot_err, rel=1e-5, abs=1e-9)
    desired, obtained = printed_matrices(out)
    np.testing.assert_allclose(desired, goal, atol=5.1e-5)
    np.testing.assert_allclose(obtained, T_last, atol=5.1e-5)
    assert "status           : converged" in out
    assert printed_value(out, "iterations") == loaded.iterations


@pytest.mark.parametrize(
    "form",
    [
        lambda q, g: ["--q0", words(q), "--goal", words(g)],  # -0.1,... as one word
        lambda q, g: [f"--q0={words(q)}", f"--goal={words(g)}"],
        lambda q, g: ["--q0", *words(q).split(","), "--goal", *words(g).split(",")],  # separate words
        lambda q, g: ["--goal", words(g), "--q0", " ".join(words(q).split(","))],  # one quoted word, spaces
    ],
)
def test_negative_first_lists(baxter, tmp_path, capsys, form):
    goal = nearby_goal(baxter, NEG_Q0, (0.0, 0.0, 0.0))  # the start pose itself: reached with no step
    assert goal[0, 0] < 0 and NEG_Q0[0] < 0  # both lists start with a minus sign
    out_file = tmp_path / "plan.json"
    code, out, err = run(
        capsys, "plan", "--robot", "baxter", *form(NEG_Q0, goal), "--out", out_file, "--max-iterations", 5
    )
    assert code == cli.EXIT_OK, err
    loaded, _ = pio.load_plan(out_file)
    assert loaded.status == "converged" and loaded.iterations == 0
    np.testing.assert_array_equal(loaded.path[0], NEG_Q0)
    np.testing.assert_allclose(loaded.goal, goal, atol=1e-15)
    assert loaded.options["max_iterations"] == 5


def test_pi_and_options_reach_the_planner(baxter, tmp_path, capsys):
    q0 = np.array([math.pi / 16, -math.pi / 6, 0.1, math.pi / 3, 0.1, 0.8, 0.1])
    goal = nearby_goal(baxter, q0)
    out_file = tmp_path / "plan.npz"
    code, out, err = run(
        capsys,
        "plan",
        "--robot",
        "baxter",
        "--q0",
        "pi/16,-pi/6,0.1,pi/3,0.1,0.8,0.1",
        "--goal",
        words(goal),
        "--mode",
        "report",
        "--tau",
        "0.3",
        "--beta",
        "0.2",
        "--position-tolerance",
        "0.005",
        "--rotation-tolerance",
        "0.004",
        "--max-iterations",
        "300",
        "--path-tolerance",
        "0.004",
        "--out",
        out_file,
    )
    assert code == cli.EXIT_OK, err
    loaded, _ = pio.load_plan(out_file)
    np.testing.assert_allclose(loaded.path[0], q0, atol=1e-15)
    assert loaded.mode == "report"
    for name, value in [
        ("tau", 0.3),
        ("beta", 0.2),
        ("position_tolerance", 0.005),
        ("rotation_tolerance", 0.004),
        ("max_iterations", 300),
        ("path_tolerance", 0.004),
    ]:
        assert loaded.options[name] == value
    assert loaded.position_error <= 0.005
    direct = run_plan(
        baxter,
        q0,
        goal,
        mode="report",
        tau=0.3,
        beta=0.2,
        position_tolerance=0.005,
        rotation_tolerance=0.004,
        max_iterations=300,
    )
    np.testing.assert_allclose(loaded.path, direct.path, atol=1e-12)


def test_goal_file_and_seven_number_goal(baxter, tmp_path, capsys):
    goal = nearby_goal(baxter, Q0)
    q = quat(goal)
    seven = [*goal[:3, 3], *q]
    (tmp_path / "goal.json").write_text(json.dumps({"goal": seven}))
    for goal_args in (["--goal-file", tmp_path / "goal.json"], ["--goal", words(seven)]):
        out_file = tmp_path / "p.json"
        code, out, err = run(capsys, "plan", "--robot", "baxter", "--q0", words(Q0), *goal_args, "--out", out_file)
        assert code == 0, err
        np.testing.assert_allclose(pio.load_plan(out_file)[0].goal, goal, atol=1e-12)


def test_random_q0_is_seeded_and_inside_limits(baxter, tmp_path, capsys):
    far = np.eye(4)
    far[:3, 3] = (3.0, 0.0, 0.0)  # 3 m from the base: Baxter's arm links add up to less than 1.5 m
    starts = []
    for seed in (1, 1, 2):
        out_file = tmp_path / f"p{seed}.json"
        code, _, err = run(
            capsys,
            "plan",
            "--robot",
            "baxter",
            "--q0",
            "random",
            "--seed",
            seed,
            "--goal",
            words(far),
            "--max-iterations",
            1,
            "--out",
            out_file,
        )
        assert code == cli.EXIT_NOT_REACHED, err
        loaded = pio.load_plan(out_file)[0]
        assert loaded.status == "unreachable" and loaded.iterations == 0
        starts.append(loaded.path[0])
    np.testing.assert_array_equal(starts[0], starts[1])
    assert not np.array_equal(starts[0], starts[2])
    assert all(baxter.within_limits(q) for q in starts)


def test_unreachable_goal_exit_1_and_file_records_it(baxter, tmp_path, capsys):
    goal = nearby_goal(baxter, Q0, (10.0, 0.0, 0.0))  # 10 m away: far outside the workspace
    out_file = tmp_path / "far.json"
    code, out, err = run(
        capsys,
        "plan",
        "--robot",
        "baxter",
        "--q0",
        words(Q0),
        "--goal",
        words(goal),
        "--max-iterations",
        20,
        "--out",
        out_file,
    )
    assert code == cli.EXIT_NOT_REACHED == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("planner: goal not reached (") and str(out_file) in lines[0]
    loaded, _ = pio.load_plan(out_file)
    assert loaded.status != "converged" and not loaded.converged
    assert loaded.position_error > 8.0
    assert f"status           : {loaded.status}" in out


def test_urdf_robot(tmp_path, small_arm_urdf, capsys, urdf_fk):
    urdf = small_arm_urdf
    robot = Robot.from_urdf(urdf, tip="tool")
    q0 = np.array([0.2, 0.3, 0.05])
    goal = robot.fk(np.array([0.25, 0.35, 0.07]))
    out_file = tmp_path / "arm.csv"
    code, out, err = run(
        capsys, "plan", "--robot", urdf, "--tip", "tool", "--q0", words(q0), "--goal", words(goal), "--out", out_file
    )
    assert code == cli.EXIT_OK, err  # a goal of the arm itself, 0.05 rad and 2 cm of joint motion away
    loaded, spec = pio.load_plan(out_file)
    assert spec["urdf"] == str(urdf.resolve()) and spec["tip"] == "tool" and spec["example"] is None
    np.testing.assert_array_equal(loaded.path[0], q0)
    # The last configuration reaches the goal by yourdfpy's FK of the URDF (not Pinocchio's, not the plan's errors).
    final = urdf_fk(urdf, "tool", "base", dict(zip(("j1", "j2", "j3"), loaded.path[-1])))
    assert np.linalg.norm(final[:3, 3] - goal[:3, 3]) <= loaded.options["position_tolerance"]
    assert phi(final, goal) <= loaded.options["rotation_tolerance"]
    # A URDF needs --tip: the error names the links.
    code, _, err = run(capsys, "info", "--robot", urdf)
    assert code == 2
    assert_one_line_error(err, "--tip is required", "links are: base, l1, l2, l3, tool")
    # Subset of joints, a locked value.
    code, out, err = run(capsys, "info", "--robot", urdf, "--tip", "tool", "--joints", "j1,j3", "--lock", "j2=0.4")
    assert code == 0, err
    assert "j2=0.4" in out and re.search(r"^\s+2\s+j3\s+prismatic\s+0\.0000\s+0\.2000\s+\(m\)", out, re.MULTILINE)


# ------------------------------------------------------------------------------------ bad input
BAD_INPUTS = [
    (["--robot", "nosuchbot"], ["unknown example robot 'nosuchbot'", "baxter", "panda"]),
    (["--robot", "baxter", "--tip", "nosuchframe"], ["frame 'nosuchframe' not found", "--robot baxter --frames"]),
    (["--robot", "baxter", "--q0", "0.1,-0.2,0.3"], ["--q0: 3 values given", "expected (7,)", "left_s0"]),
    (["--robot", "baxter", "--joints", "left_s0,nosuchjoint"], ["nosuchjoint", "chain joints are"]),
    (["--robot", "baxter", "--tau", "2", "--mode", "report"], ["tau = 2.0 is out of range"]),
    (["--robot", "baxter", "--max-iterations", "0"], ["max_iterations = 0"]),
    (["--robot", "baxter", "--max-iterations", "abc"], ["--max-iterations", "'abc'"]),
    (["--robot", "baxter", "--path-tolerance", "-0.003"], ["path_tolerance = -0.003 is out of range"]),
    (["--robot", "baxter", "--mode", "fast"], ["--mode", "'fast'", "default", "report"]),
    (["--robot", "baxter", "--q0", "0.1,x"], ["--q0", "not a list of numbers", "'neutral' or 'random'"]),
    (["--robot", "baxter", "--out", "plan.txt"], ["'.txt'", ".json, .csv, .npz"]),
    (["--robot", "baxter", "--package-dir", "/tmp"], ["--package-dir applies to a URDF"]),
    (["--robot", "/no/such/robot.urdf", "--tip", "tool"], ["URDF file '/no/such/robot.urdf' does not exist"]),
]


@pytest.mark.parametrize(("extra", "fragments"), BAD_INPUTS)
def test_bad_input_one_line_exit_2(baxter, tmp_path, capsys, monkeypatch, extra, fragments):
    monkeypatch.chdir(tmp_path)
    goal = words(nearby_goal(baxter, Q0))
    args = ["plan", *extra, "--goal", goal]
    if "--q0" not in extra:
        args += ["--q0", words(Q0)]
    if "--out" not in extra:
        args += ["--out", "plan.json"]
    code, out, err = run(capsys, *args)
    assert code == cli.EXIT_BAD_INPUT == 2
    assert_one_line_error(err, *fragments)
    assert os.listdir(tmp_path) == []  # no plan written, no temp file


@pytest.mark.parametrize(
    ("goal", "fragments"),
    [
        ("2,0,0,0.5,0,2,0,0.5,0,0,2,0.5,0,0,0,1", ["--goal:", "not orthonormal"]),
        ("1,0,0,0,0,1,0,0,0,0,-1,0,0,0,0,1", ["--goal:", "det"]),
        ("0.5,0.5,nan,1,0,0,0", ["--goal:", "NaN or infinite"]),
        ("0.5,0.5,0.5,1,0,0,inf", ["--goal:", "NaN or infinite"]),
        ("0.5,0.5,0.5,1,0", ["--goal:", "5 numbers", "expected 7 (x, y, z, qw, qx, qy, qz) or 16"]),
        ("0.5,0.5,0.5,3,0,0,0", ["--goal:", "norm 3", "unit quaternion"]),
    ],
)
def test_bad_goal(tmp_path, capsys, monkeypatch, goal, fragments):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(capsys, "plan", "--robot", "baxter", "--goal", goal, "--out", "plan.json")
    assert code == 2
    assert_one_line_error(err, *fragments)
    assert os.listdir(tmp_path) == []


def test_unreadable_urdf(tmp_path, capsys):
    broken = tmp_path / "broken.urdf"
    broken.write_text('<robot name="broken"><link name="a"><joint name=')
    for command in (["plan", "--goal", "0,0,0,1,0,0,0"], ["info"]):
        code, _, err = run(capsys, *command, "--robot", broken, "--tip", "a")
        assert code == 2
        assert_one_line_error(err, "broken.urdf", "URDF")


def test_usage_errors(capsys):
    for argv, fragment in [
        ([], "required: COMMAND"),
        (["plan", "--robot", "baxter"], "one of the arguments --goal --goal-file --goal-q is required"),
        (["plan", "--goal", "0,0,0,1,0,0,0"], "--robot"),
        (["fly"], "invalid choice: 'fly'"),
        (["info", "--robot", "baxter", "--nope"], "unrecognized arguments: --nope"),
    ]:
        code, out, err = run(capsys, *argv)
        assert code == 2, argv
        assert_one_line_error(err, fragment)


def test_help_and_version(capsys):
    code, out, _ = run(capsys, "--help")
    assert code == 0 and "exit codes:" in out and "the goal was not reached" in out
    code, out, _ = run(capsys, "plan", "--help")
    assert code == 0 and "--max-joint-step" in out and "130" in out
    code, out, _ = run(capsys, "--version")
    assert code == 0 and out.startswith("planner 0.")


# ------------------------------------------------------------------------------------ info, robots
def test_info_lists_joints_limits_frames(baxter, capsys):
    import yourdfpy

    code, out, err = run(capsys, "info", "--robot", "baxter", "--tip", "left_gripper")
    assert code == 0, err
    # Limits against the URDF read independently (yourdfpy), in rad and deg.
    urdf = yourdfpy.URDF.load(
        str(baxter.urdf_path), load_meshes=False, build_scene_graph=False, load_collision_meshes=False
    )
    joints = {j.name: j for j in urdf.robot.joints}
    for k, name in enumerate(["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]):
        lim = joints[name].limit
        m = re.search(rf"^\s+{k + 1}\s+{name}\s+revolute\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)$", out, re.MULTILINE)
        assert m, name
        lo, hi, lo_deg, hi_deg = map(float, m.groups())
        assert lo == pytest.approx(lim.lower, abs=5e-5) and hi == pytest.approx(lim.upper, abs=5e-5)
        assert lo_deg == pytest.approx(math.degrees(lim.lower), abs=5e-3)
        assert hi_deg == pytest.approx(math.degrees(lim.upper), abs=5e-3)
    assert "base 'base' -> tip 'left_gripper', 7 planned joints" in out
    assert "locked joints (12)" in out and "right_s0=0" in out and "head_pan=0" in out
    assert "left_gripper" in out.split("link frames")[1]
    code, out, _ = run(capsys, "info", "--robot", "baxter", "--frames")
    assert code == 0
    assert re.search(r"^\s+left_gripper\s+BODY$", out, re.MULTILINE)
    assert re.search(r"^\s+left_s0\s+JOINT$", out, re.MULTILINE)


def test_robots_lists_examples(capsys):
    code, out, _ = run(capsys, "robots")
    assert code == 0
    assert re.search(r"^\s+baxter\s+arm\s+left_gripper$", out, re.MULTILINE)
    assert re.search(r"^\s+panda\s+arm\s+panda_hand_tcp$", out, re.MULTILINE)


# ------------------------------------------------------------------------------------ replay, visualization
@pytest.fixture()
def saved_plan(baxter, tmp_path):
    goal = nearby_goal(baxter, Q0)
    result = run_plan(baxter, Q0, goal)
    return pio.save_plan(result, tmp_path / "saved.json", robot=baxter), result


def test_replay_prints_validation(baxter, saved_plan, capsys):
    path, result = saved_plan
    code, out, err = run(capsys, "replay", path)
    assert code == 0, err
    desired, obtained = printed_matrices(out)
    np.testing.assert_allclose(desired, result.goal, atol=5.1e-5)
    np.testing.assert_allclose(obtained, baxter.fk(result.path[-1]), atol=5.1e-5)
    assert printed_value(out, "position error") == pytest.approx(result.position_error, rel=1e-5)


@pytest.fixture()
def fake_viz(monkeypatch):
    """Stand-ins for planner.replay and planner.plot that record their calls."""
    calls: list = []

    class Viewer:
        url = "http://127.0.0.1:7000/static/"

        def wait(self, timeout=None):
            calls.append(("wait", timeout))
            return True

        def close(self):
            calls.append(("close",))

    def save_html(plan, robot, path, *, fps=30.0):
        calls.append(("html", plan, robot, Path(path), fps))
        return types.SimpleNamespace(path=Path(path), frames=len(plan.path), size_bytes=1234)

    def show(plan, robot, *, open_browser=False, fps=30.0):
        calls.append(("show", plan, robot, open_browser, fps))
        return Viewer()

    def save_plots(plan, robot, out):
        calls.append(("plot", plan, robot, out))
        return [Path(out) / "path.png"]

    monkeypatch.setitem(
        sys.modules,
        "planner.replay",
        types.SimpleNamespace(save_html=save_html, show=show, check_html_path=Path, check_extra=lambda: None),
    )
    monkeypatch.setitem(
        sys.modules,
        "planner.plot",
        types.SimpleNamespace(save_plots=save_plots, output_paths=lambda out: {}, check_extra=lambda: None),
    )
    return calls


def test_plan_wires_html_and_plot(baxter, tmp_path, capsys, fake_viz):
    goal = nearby_goal(baxter, Q0)
    code, out, err = run(
        capsys,
        "plan",
        "--robot",
        "baxter",
        "--q0",
        words(Q0),
        "--goal",
        words(goal),
        "--out",
        tmp_path / "p.npz",
        "--html",
        tmp_path / "r.html",
        "--plot",
        tmp_path / "figs",
        "--fps",
        12,
    )
    assert code == 0, err
    kinds = [c[0] for c in fake_viz]
    assert kinds == ["html", "plot"]
    html, plot = fake_viz
    assert html[3] == tmp_path / "r.html" and html[4] == 12.0 and html[2].joint_names == baxter.joint_names
    np.testing.assert_array_equal(html[1].path, pio.load_plan(tmp_path / "p.npz")[0].path)
    assert plot[3] == str(tmp_path / "figs")
    assert f"replay written to: {tmp_path / 'r.html'}" in out and "plot written to" in out


def test_replay_wires_live_viewer(saved_plan, capsys, fake_viz):
    path, result = saved_plan
    code, out, err = run(capsys, "replay", path, "--live", "--live-seconds", "0.5", "--open")
    assert code == 0, err
    assert [c[0] for c in fake_viz] == ["show", "wait", "close"]
    assert fake_viz[0][3] is True and fake_viz[1] == ("wait", 0.5)
    np.testing.assert_array_equal(fake_viz[0][1].path, result.path)
    assert "live viewer at   : http://127.0.0.1:7000/static/" in out


def test_missing_extra_is_a_one_line_error(saved_plan, capsys, monkeypatch):
    def missing(*args, **kwargs):
        raise MissingExtraError("the MeshCat replay needs the meshcat package: pip install 'sclerp-planner[viz]'")

    monkeypatch.setitem(
        sys.modules,
        "planner.replay",
        types.SimpleNamespace(save_html=missing, show=missing, check_html_path=Path, check_extra=missing),
    )
    path, _ = saved_plan
    code, _, err = run(capsys, "replay", path, "--html", path.with_suffix(".html"))
    assert code == 2
    assert_one_line_error(err, "pip install 'sclerp-planner[viz]'")


def test_replay_without_robot_record(baxter, tmp_path, capsys):
    result = run_plan(baxter, Q0, nearby_goal(baxter, Q0))
    path = pio.save_plan(result, tmp_path / "bare.csv")  # no robot recorded
    code, out, err = run(capsys, "replay", path)
    assert code == 0 and "Obtained pose (recorded)" in out
    code, _, err = run(capsys, "replay", path, "--html", tmp_path / "x.html")
    assert code == 2
    assert_one_line_error(err, "records no robot")


def test_real_plots_from_replay(saved_plan, tmp_path, capsys):
    pytest.importorskip("matplotlib", reason="needs the [plot] extra")  # (planner.plot itself must import)
    path, _ = saved_plan
    code, out, err = run(capsys, "replay", path, "--plot", tmp_path / "figs" / "plan.png")
    assert code == 0, err
    written = [Path(line.split(": ", 1)[1]) for line in out.splitlines() if line.startswith("plot written to")]
    assert written and all(p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in written)


def test_bad_plan_file_for_replay(tmp_path, capsys):
    (tmp_path / "x.json").write_text("{}")
    code, _, err = run(capsys, "replay", tmp_path / "x.json")
    assert code == 2
    assert_one_line_error(err, "is not a plan file")
    code, _, err = run(capsys, "replay", tmp_path / "missing.npz")
    assert code == 2
    assert_one_line_error(err, "missing.npz")


# ------------------------------------------------------------------------------------ atomicity, exits
def test_failed_write_leaves_nothing_and_keeps_old_file(baxter, tmp_path, capsys, monkeypatch):
    out_file = tmp_path / "plan.json"
    out_file.write_text("old content")

    def boom(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pio.os, "replace", boom)
    code, _, err = run(
        capsys,
        "plan",
        "--robot",
        "baxter",
        "--q0",
        words(Q0),
        "--goal",
        words(nearby_goal(baxter, Q0)),
        "--out",
        out_file,
    )
    assert code == 2
    assert_one_line_error(err, "cannot write plan file", "No space left on device")
    assert os.listdir(tmp_path) == ["plan.json"] and out_file.read_text() == "old content"


def test_interrupt_and_internal_error(baxter, capsys, monkeypatch):
    import importlib

    planning = importlib.import_module("planner.plan")  # the module; `planner.plan` is the function

    args = ["plan", "--robot", "baxter", "--q0", words(Q0), "--goal", words(nearby_goal(baxter, Q0))]

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(planning, "plan", interrupt)
    code, _, err = run(capsys, *args)
    assert code == 130 and err.strip() == "planner: error: interrupted"

    def bug(*a, **k):
        raise RuntimeError("something broke")

    monkeypatch.setattr(planning, "plan", bug)
    code, _, err = run(capsys, *args)
    assert code == 3
    assert err.strip().startswith("planner: internal error: RuntimeError: something broke") and "\n" not in err.strip()
    with pytest.raises(RuntimeError, match="something broke"):
        cli.main(["--debug", *args])
    with pytest.raises(RuntimeError, match="something broke"):
        cli.main([*args, "--debug"])


# ------------------------------------------------------------------------------------ real processes
def _command() -> list[str]:
    exe = shutil.which("planner")
    return [exe] if exe else [sys.executable, "-m", "planner.cli"]


@pytest.mark.parametrize(
    ("argv", "start"),
    [
        (
            ["plan", "--robot", "baxter", "--q0", "-0.1,0.2", "--goal", "-1,0,0,1,0,0,0"],
            "planner: error: --q0: 2 values given",
        ),
        (["info", "--robot", "broken.urdf", "--tip", "a"], "planner: error: "),  # urdfdom prints to fd 2
    ],
)
def test_installed_command_bad_input_no_traceback(tmp_path, argv, start):
    (tmp_path / "broken.urdf").write_text('<robot name="broken"><link name="a"><joint name=')
    proc = subprocess.run([*_command(), *argv], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith(start)
    assert proc.stdout == ""


def test_python_dash_m_plans_and_writes(baxter, tmp_path):
    goal = nearby_goal(baxter, NEG_Q0)
    out_file = tmp_path / "plan.npz"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "planner.cli",
            "plan",
            "--robot",
            "baxter",
            "--q0",
            words(NEG_Q0),
            "--goal",
            words(goal),
            "--out",
            str(out_file),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert "status           : converged" in proc.stdout
    loaded, spec = pio.load_plan(out_file)
    np.testing.assert_array_equal(loaded.path[0], NEG_Q0)
    assert spec["example"] == "baxter"


def test_visualization_arguments_checked_before_planning(tmp_path, capsys):
    """A bad --html, --plot or --fps fails at once: exit 2, one line, and no plan file written."""
    out_file = tmp_path / "plan.json"
    base = ["plan", "--robot", "baxter", "--q0", words(Q0), "--goal", "0.7,0.6,0.0,1,0,0,0", "--out", out_file]
    for extra, message in (
        (["--html", tmp_path / "x.txt"], "must end in .html or .htm"),
        (["--plot", tmp_path / "x.jpg"], "must be a .png file name or a folder"),
        (["--fps", "0"], "--fps 0.0: expected a positive number"),
    ):
        code, _, err = run(capsys, *base, *extra)
        assert code == 2
        assert_one_line_error(err, message)
        assert not out_file.exists()


def test_seed_must_be_a_whole_number(capsys):
    code, _, err = run(capsys, "plan", "--robot", "baxter", "--q0", "random", "--seed", "-1", "--goal", "0,0,1,1,0,0,0")
    assert code == 2
    assert_one_line_error(err, "--seed", "'-1' is not a whole number >= 0")


def test_broken_pipe_is_quiet():
    """`planner robots | head -1`: the reader closes the pipe early; no error line, exit 0."""
    import subprocess

    cmd = [sys.executable, "-m", "planner.cli", "robots"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader leaves before anything is written: the write gets EPIPE
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0
    assert b"error" not in err


def test_missing_extra_is_reported_before_planning(tmp_path, capsys, monkeypatch):
    """Without meshcat (or matplotlib) installed, --html (--plot) fails at once, before any plan is written."""
    import importlib.util

    real_find_spec = importlib.util.find_spec

    def find_spec(name, *args, **kwargs):
        return None if name in ("meshcat", "matplotlib") else real_find_spec(name, *args, **kwargs)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    out_file = tmp_path / "plan.json"
    base = ["plan", "--robot", "baxter", "--q0", words(Q0), "--goal", "0.7,0.6,0.0,1,0,0,0", "--out", out_file]
    for extra, hint in ((["--html", tmp_path / "r.html"], "[viz]"), (["--plot", tmp_path / "p.png"], "[plot]")):
        code, out, err = run(capsys, *base, *extra)
        assert code == 2 and out == ""
        assert_one_line_error(err, hint)
        assert not out_file.exists()
