"""Property-based tests (hypothesis): every input ends in a result or a PlannerError, within its bounds.

* ``plan`` on the example arms and ``urdf/``, random starts inside the limits, goals that are
  FK of a random configuration, perturbed, or far away, in both modes: a status of
  ``STATUSES``, at most ``max_iterations`` steps, poses equal to FK of the path (Pinocchio's
  full model, called here), and every ``converged`` plan within its tolerances (yourdfpy's FK
  of the URDF), its limits and its step bound.
* ``Robot.from_urdf`` on generated chains (random axes, origins, limits, fixed and continuous
  joints): a robot whose FK is yourdfpy's, or a RobotError.
* The CLI's number and pose parsers, and the plan and goal file loaders on random and cut-short
  files: a value or a PlannerError (never another exception).
* The worst inputs (far goals, the smallest steps, huge and endless files) in a subprocess under
  a memory limit and a timeout.

The examples are derandomized (a fixed sequence, the same on every run) and few, so that the
file runs in well under a minute.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from planner import PlannerError, Robot, cli, plan
from planner import io as pio
from planner.errors import RobotError
from planner.result import STATUSES

ROOT = Path(__file__).resolve().parent.parent
FAST = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,  # the same examples on every run (CI)
    database=None,  # nothing written to .hypothesis/
    phases=(Phase.explicit, Phase.generate),  # no shrinking: a failure is reported as found, in bounded time
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
ARMS = ("baxter", "panda", "ur5", "kinova", "xarm7", "prismatic_arm")
_ROBOTS: dict[str, Robot] = {}


def _robot(name: str) -> Robot:
    if name not in _ROBOTS:
        if name == "prismatic_arm":
            _ROBOTS[name] = Robot.from_urdf(ROOT / "urdf" / "prismatic_arm.urdf", tip="tool")
        else:
            _ROBOTS[name] = Robot.from_example(name)
    return _ROBOTS[name]


def _full_model_fk(robot: Robot, q: np.ndarray) -> np.ndarray:
    """The tip pose in the base frame from Pinocchio's *full* model (not the reduced one the robot uses)."""
    model = robot.full_model
    data = model.createData()
    pin.framesForwardKinematics(model, data, robot.full_configuration(q))
    tip = data.oMf[model.getFrameId(robot.tip)]
    base = data.oMf[model.getFrameId(robot.base)]
    return (base.inverse() * tip).homogeneous


def _eq9(T1: np.ndarray, T2: np.ndarray) -> float:
    q1 = pin.Quaternion(T1[:3, :3]).coeffs()
    q2 = pin.Quaternion(T2[:3, :3]).coeffs()
    return float(min(np.linalg.norm(q1 - q2), np.linalg.norm(q1 + q2)))


# ---------------------------------------------------------------------------------------------- plan
@FAST
@given(
    name=st.sampled_from(ARMS),
    seed=st.integers(0, 2**32 - 1),
    goal_kind=st.sampled_from(["fk", "perturbed", "far"]),
    mode=st.sampled_from(["default", "default", "report"]),
    max_iterations=st.integers(1, 400),
)
def test_plan_ends_in_a_true_result(name, seed, goal_kind, mode, max_iterations, urdf_fk):
    robot = _robot(name)
    rng = np.random.default_rng(seed)
    q0 = robot.random_configuration(rng)
    goal = robot.fk(robot.random_configuration(rng))
    if goal_kind == "perturbed":
        goal = goal @ pin.exp6(rng.normal(scale=0.05, size=6)).homogeneous
    elif goal_kind == "far":
        goal[:3, 3] = rng.normal(size=3) * 10.0 ** rng.uniform(0.5, 6)
    try:
        result = plan(robot, q0, goal, mode=mode, max_iterations=max_iterations, max_time=5.0)
    except PlannerError:
        return
    assert result.status in STATUSES
    assert result.iterations <= max_iterations
    assert result.path.shape == (result.iterations + 1, robot.n) and np.all(np.isfinite(result.path))
    np.testing.assert_array_equal(result.path[0], q0)
    for k in sorted({0, len(result.path) // 2, len(result.path) - 1}):
        np.testing.assert_allclose(result.poses[k], _full_model_fk(robot, result.path[k]), atol=1e-9)
    if mode == "default":
        assert np.all(result.path >= robot.lower - 1e-12) and np.all(result.path <= robot.upper + 1e-12)
        if len(result.path) > 1:
            assert np.max(np.abs(np.diff(result.path, axis=0))) <= result.options["max_joint_step"] + 1e-12
    if result.converged:
        final = urdf_fk(robot.urdf_path, robot.tip, robot.base, dict(zip(robot.joint_names, result.path[-1])))
        assert np.linalg.norm(final[:3, 3] - goal[:3, 3]) <= result.options["position_tolerance"] + 1e-12
        assert _eq9(final, goal) <= result.options["rotation_tolerance"] + 1e-12
    if result.status == "unreachable":
        assert goal_kind != "fk", "FK of a configuration inside the limits is reachable"


# ---------------------------------------------------------------------------------------------- URDFs
_JOINT = st.fixed_dictionaries(
    {
        "type": st.sampled_from(["revolute", "continuous", "prismatic", "fixed"]),
        "xyz": st.lists(st.floats(-0.4, 0.4), min_size=3, max_size=3),
        "rpy": st.lists(st.floats(-3.2, 3.2), min_size=3, max_size=3),
        "axis": st.one_of(
            st.sampled_from([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]),
            st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)
            .filter(lambda v: np.linalg.norm(v) > 0.1)
            .map(lambda v: (np.asarray(v) / np.linalg.norm(v)).tolist()),  # unit axes, as the URDF spec asks
        ),
        "lower": st.floats(-3.0, 0.0),
        "span": st.floats(0.01, 4.0),
    }
)


def _urdf(joints: list[dict]) -> str:
    links = "".join(f'<link name="l{i}"/>' for i in range(len(joints) + 1))
    body = []
    for i, j in enumerate(joints):
        limit = ""
        if j["type"] in ("revolute", "prismatic"):
            limit = f'<limit lower="{j["lower"]!r}" upper="{j["lower"] + j["span"]!r}" effort="1" velocity="1"/>'
        axis = "" if j["type"] == "fixed" else '<axis xyz="{} {} {}"/>'.format(*map(repr, j["axis"]))
        body.append(
            f'<joint name="j{i}" type="{j["type"]}"><parent link="l{i}"/><child link="l{i + 1}"/>'
            '<origin xyz="{} {} {}" rpy="{} {} {}"/>'.format(*map(repr, j["xyz"] + j["rpy"]))
            + f"{axis}{limit}</joint>"
        )
    return f'<?xml version="1.0"?><robot name="gen">{links}{"".join(body)}</robot>'


@settings(FAST, max_examples=30)
@given(joints=st.lists(_JOINT, min_size=1, max_size=6), seed=st.integers(0, 2**32 - 1))
def test_generated_urdfs_load_with_the_urdf_fk_or_fail_clearly(joints, seed, urdf_fk):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "gen.urdf"
        path.write_text(_urdf(joints))
        tip = f"l{len(joints)}"
        movable = [f"j{i}" for i, j in enumerate(joints) if j["type"] != "fixed"]
        try:
            robot = Robot.from_urdf(path, tip=tip)
        except RobotError as err:
            assert not movable, f"a chain with movable joints {movable} was refused: {err}"
            return
        assert list(robot.joint_names) == movable
        rng = np.random.default_rng(seed)
        for _ in range(3):
            q = robot.random_configuration(rng)
            expected = urdf_fk(path, tip, "l0", dict(zip(robot.joint_names, q)))
            np.testing.assert_allclose(robot.fk(q), expected, atol=1e-9)


# ---------------------------------------------------------------------------------------------- parsers
_NUMBER_TEXT = st.text(alphabet="0123456789.eE+-pi/*naf, []", max_size=30)


@FAST
@given(text=_NUMBER_TEXT)
def test_number_parsers_give_numbers_or_usage_errors(text):
    try:
        values = cli.number_list(text)
    except argparse.ArgumentTypeError as err:
        assert len(str(err)) < 1000
    else:
        assert values and all(isinstance(v, float) for v in values)
    try:
        value = cli._number(text)
    except ValueError:
        pass
    else:
        assert isinstance(value, float)
    words = cli.join_number_words(["--q0", *text.split(), "--out", "p.json"])
    assert words[-2:] == ["--out", "p.json"]


@FAST
@given(values=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=0, max_size=20))
def test_parse_goal_gives_a_rigid_transform_or_invalid_pose(values):
    try:
        T = pio.parse_goal(values)
    except PlannerError:
        return
    assert len(values) in (7, 16)
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0 and np.array_equal(T[3], [0, 0, 0, 1])
    np.testing.assert_array_equal(
        T[:3, 3], np.asarray(values)[:3] if len(values) == 7 else np.asarray(values)[[3, 7, 11]]
    )


# ---------------------------------------------------------------------------------------------- loaders
@pytest.fixture(scope="module")
def saved_plans(tmp_path_factory):
    robot = _robot("kinova")
    rng = np.random.default_rng(4)
    result = plan(robot, robot.random_configuration(rng, 0.1), robot.fk(robot.random_configuration(rng, 0.1)))
    folder = tmp_path_factory.mktemp("plans")
    return {
        suffix: pio.save_plan(result, folder / f"p{suffix}", robot=robot).read_bytes() for suffix in pio.PLAN_FORMATS
    }


@FAST
@given(data=st.binary(max_size=2000), suffix=st.sampled_from([*pio.PLAN_FORMATS, ".txt"]))
def test_loaders_on_random_bytes(data, suffix):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"f{suffix}"
        path.write_bytes(data)
        for load in (pio.load_goal, pio.load_plan) if suffix != ".txt" else (pio.load_goal,):
            try:
                load(path)
            except PlannerError as err:
                assert len(str(err)) < 5000
            else:
                assert load is pio.load_goal  # random bytes are never a plan


@FAST
@given(cut=st.floats(0.0, 0.9999), suffix=st.sampled_from(pio.PLAN_FORMATS))
def test_cut_short_plan_files_are_refused(saved_plans, cut, suffix):
    data = saved_plans[suffix]
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"p{suffix}"
        path.write_bytes(data[: int(cut * len(data))])
        with pytest.raises(PlannerError):
            pio.load_plan(path)


# ---------------------------------------------------------------------------------------------- worst inputs
_WORST = textwrap.dedent(
    """
    import os, sys, time
    import numpy as np
    from planner import Robot, plan, PlannerError
    from planner import io as pio
    robot = Robot.from_example("baxter")
    q0 = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])
    outcomes = []
    for x in (1e6, 1e9, 1e300):
        goal = robot.fk(q0); goal[0, 3] = x
        for mode in ("default", "report"):
            outcomes.append(plan(robot, q0, goal, mode=mode, max_time=1.0).status)
    goal = robot.fk(q0); goal[:3, 3] += (0.3, -0.4, 0.2)  # the smallest steps allowed, bounded by max_time
    outcomes.append(plan(robot, q0, goal, max_joint_step=1e-4, max_position_step=1e-4, max_rotation_step=1e-4,
                         max_time=1.0, max_iterations=10**6).status)
    for bad in ({"max_joint_step": 1e-8}, {"max_position_step": 1e-8}):
        try:
            plan(robot, q0, goal, max_time=1.0, **bad)
        except PlannerError:
            outcomes.append("refused")
    huge = sys.argv[1]
    with open(huge, "wb") as f:
        f.truncate(200 * 2**20)  # a sparse 200 MB file
    for load in (pio.load_goal, pio.load_plan):
        for path in (huge, "/dev/zero", huge + ".json"):
            try:
                load(path)
            except PlannerError:
                outcomes.append("refused")
    print(" ".join(outcomes))
    """
)


def _limit_memory():  # pragma: no cover - runs in the child
    limit = 4 * 2**30  # bytes of address space: numpy, Pinocchio, trimesh and scipy need ~2 GB mapped
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


def test_worst_inputs_under_a_memory_limit_and_a_timeout(tmp_path):
    huge = tmp_path / "huge.json"
    os.symlink("/dev/zero", str(huge) + ".json")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(
        [sys.executable, "-c", _WORST, str(huge)],
        capture_output=True,
        text=True,
        timeout=180,
        env=env,
        preexec_fn=_limit_memory,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    outcomes = proc.stdout.split()
    assert outcomes[:6] == ["unreachable"] * 6
    assert outcomes[6] in STATUSES and outcomes[6] != "unreachable"
    assert outcomes[7:] == ["refused"] * 8
