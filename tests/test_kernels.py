"""The compiled kernels (planner.kernels, numba) against their numpy twins, and whole plans of both paths.

Skipped without numba (the optional ``[fast]`` extra). The numpy functions are the reference
here; they are checked against independent math in test_step.py, test_path.py and test_ik.py.
Plans: on Baxter, panda and UR5 the joint paths of the two implementations agree to 1e-9 for
kinematic planning and for collision-aware plans whose steps never got a distance row. With
distance rows the rows come from coal's nearest points, which jump by millimetres between
configurations 1e-15 apart (several nearest points on parallel faces): there both plans keep the
margin but need not be the same path. The compiled active set of those steps is compared with
numpy's directly, and on a tabletop plan whose rows bind in many steps (without such jumps).
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner import Scene, accel, plan, step
from planner.errors import InvalidOptionError
from planner.ik import ik_iteration
from planner.path import ScrewTargets, advance_target, beyond_curve, curve_distance, position_task, screw_positions

pytest.importorskip("numba", reason="the compiled kernels need numba (pip install '.[fast]')")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def kernels():
    return accel._load()


@pytest.fixture(autouse=True)
def _restore_choice():
    yield
    accel.use(None)


def _jacobians(rng, count, n=7):
    """Random (6, n) Jacobians, some nearly singular (a column pair made almost equal or a row scaled down)."""
    out = []
    for k in range(count):
        J = rng.normal(size=(6, n))
        if k % 3 == 1:
            J[5] *= 1e-3  # σ_min below the damping threshold
        elif k % 3 == 2:
            J[:, 1] = J[:, 0] + 1e-6 * rng.normal(size=6)
        out.append(J)
    return out


def _same_step(a: step.StepResult, b: step.StepResult) -> None:
    np.testing.assert_allclose(b.dq, a.dq, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(b.saturated, a.saturated)
    assert b.scale == pytest.approx(a.scale, rel=1e-12)
    # σ² is an eigenvalue of J Jᵀ, accurate to ~1e-16 ‖J‖² in absolute terms (so σ near 0 is not to 1e-12)
    assert b.sigma_min**2 == pytest.approx(a.sigma_min**2, rel=1e-8, abs=1e-13)


@pytest.mark.parametrize("n", [7, 6, 4])
def test_box_step_matches_numpy(kernels, n):
    rng = np.random.default_rng(n)
    saturated = 0
    for J in _jacobians(rng, 60, n):
        twist = rng.normal(size=6) * 0.05
        room_low, room_high = -rng.uniform(0.0, 0.1, n), rng.uniform(0.0, 0.1, n)
        z = rng.normal(size=n) * 0.02 if rng.random() < 0.5 else None
        a = step._box_step(J, twist, room_low, room_high, 0.05, 0.04, 0.04, z)
        b = kernels.box_step(J, twist, room_low, room_high, 0.05, 0.04, 0.04, z)
        _same_step(a, b)
        saturated += bool(a.saturated.any())
    assert saturated >= 10  # the clamping rounds were exercised


def _row_cases(rng, count, n):
    """Inputs of ``step._constrained_step``: 1–5 rows G Δq ≤ h that the box step violates (some, not all).

    Mixed in: near-singular J (from :func:`_jacobians`), nearly parallel rows (two links near one
    obstacle), joints at a limit (no room on one side), null_velocity None, zero or not.
    """
    out = []
    for k, J in enumerate(_jacobians(rng, count, n)):
        twist = rng.normal(size=6) * 0.05
        room_low, room_high = -rng.uniform(0.0, 0.1, n), rng.uniform(0.0, 0.1, n)
        for j in np.flatnonzero(rng.random(n) < 0.15):  # a joint at a limit: no room on one side
            if rng.random() < 0.5:
                room_low[j] = 0.0
            else:
                room_high[j] = 0.0
        z = (None, np.zeros(n), rng.normal(size=n) * 0.02)[k % 3]
        m = int(rng.integers(1, 6))
        G = rng.normal(size=(m, n)) * rng.uniform(0.05, 1.0, size=(m, 1))
        if m > 1 and rng.random() < 0.4:
            G[1] = G[0] * rng.uniform(0.7, 1.4) + 10.0 ** rng.uniform(-4, -2) * rng.normal(size=n)
        box = step._box_step(J, twist, room_low, room_high, 0.05, 0.04, 0.04, z)
        # violated by up to 5 mm, or slack by up to 2 mm (per unit ‖G_i‖)
        h = G @ box.dq - np.linalg.norm(G, axis=1) * rng.uniform(-0.002, 0.005, m)
        out.append((J, twist, room_low, room_high, 0.05, 0.04, 0.04, z, G, h))
    return out


@pytest.mark.parametrize("n", [7, 6])
def test_constrained_step_matches_numpy(kernels, n):
    """The compiled active set against ``step._constrained_step``: the same step, clamps, σ_min, scale and held rows."""
    rng = np.random.default_rng(40 + n)
    held_two, clamped, parallel = 0, 0, 0
    for args in _row_cases(rng, 400, n):
        a = step._constrained_step(*args)
        b = kernels.constrained_step(*args)
        assert b.constrained == a.constrained
        np.testing.assert_array_equal(b.saturated, a.saturated)
        np.testing.assert_allclose(b.dq, a.dq, rtol=0, atol=1e-9 * float(np.abs(a.dq).max()))
        assert b.scale == pytest.approx(a.scale, rel=1e-9)
        assert b.sigma_min**2 == pytest.approx(a.sigma_min**2, rel=1e-8, abs=1e-13)
        held_two += len(a.constrained) >= 2
        clamped += bool(a.saturated.any())
        G = args[8]
        parallel += len(G) > 1 and abs(G[0] @ G[1]) > 0.9999 * np.linalg.norm(G[0]) * np.linalg.norm(G[1])
    assert held_two >= 40 and clamped >= 40 and parallel >= 40  # every branch was exercised
    # through limited_step (the box step first, as the planner calls it); and read-only inputs
    holding = 0
    for args in _row_cases(rng, 20, n):
        a = step.limited_step(*args)
        b = step.limited_step(*args, box_step=kernels.box_step, constrained_step=kernels.constrained_step)
        assert b.constrained == a.constrained
        holding += bool(a.constrained)
        np.testing.assert_allclose(b.dq, a.dq, rtol=0, atol=1e-9 * float(np.abs(a.dq).max()))
        frozen = [v.copy() if isinstance(v, np.ndarray) else v for v in args]
        for v in frozen:
            if isinstance(v, np.ndarray):
                v.setflags(write=False)
        c, d = kernels.constrained_step(*frozen), kernels.constrained_step(*args)
        assert c.constrained == d.constrained
        np.testing.assert_array_equal(c.dq, d.dq)
    assert holding >= 10


@pytest.mark.parametrize("n", [7, 6])
def test_row_step_matches_limited_step(kernels, n):
    """row_step(q, lower, upper, ...) == limited_step(room = limits − q) then the clip, as the planner's _step does.

    The rows of ``_row_cases`` are violated by the box step on most cases and met on some: both
    branches (the box step kept; the active set) are compared, with the held rows.
    """
    rng = np.random.default_rng(70 + n)
    kept = held = 0
    for J, twist, room_low, room_high, mjs, eps, lam, z, G, h in _row_cases(rng, 300, n):
        q = rng.uniform(-1.0, 1.0, n)
        lower, upper = q + room_low, q + room_high
        null = np.zeros(n) if z is None else z
        a = step.limited_step(J, twist, lower - q, upper - q, mjs, eps, lam, null, G, h)
        q_next, dq, saturated, sigma_min, scale, rows = kernels.row_step(
            J, twist, q, lower, upper, mjs, null, G, h, eps, lam
        )
        assert tuple(rows.tolist()) == a.constrained
        np.testing.assert_array_equal(saturated, a.saturated)
        np.testing.assert_allclose(dq, a.dq, rtol=0, atol=1e-9 * max(float(np.abs(a.dq).max()), 1e-12))
        np.testing.assert_allclose(q_next, np.minimum(np.maximum(q + a.dq, lower), upper), rtol=0, atol=1e-12)
        assert scale == pytest.approx(a.scale, rel=1e-9)
        assert sigma_min**2 == pytest.approx(a.sigma_min**2, rel=1e-8, abs=1e-13)
        kept += not a.constrained
        held += bool(a.constrained)
    assert kept >= 10 and held >= 100


def test_joint_step_matches_numpy(kernels):
    rng = np.random.default_rng(1)
    lower, upper = -np.ones(7), np.ones(7)
    for J in _jacobians(rng, 30):
        q = rng.uniform(-1.0, 1.0, 7)
        task = rng.normal(size=6) * 0.05
        null = rng.normal(size=7) * 0.01
        qa, a = step.joint_step(J, task, q, lower, upper, 0.05, null)
        qb, b = kernels.joint_step(J, task, q, lower, upper, 0.05, null)
        _same_step(a, b)
        np.testing.assert_allclose(qb, qa, rtol=0, atol=1e-12)


def test_advance_target_and_position_task_match_numpy(kernels, baxter_left):
    rng = np.random.default_rng(2)
    for _ in range(20):
        q0, q1 = (baxter_left.random_configuration(rng) for _ in range(2))
        start, goal = baxter_left.fk(q0), baxter_left.fk(q1)
        targets = ScrewTargets(start, goal, 40)
        window = targets.window(0)
        limit = np.array([0.02] * 3 + [0.08] * 3)
        T = baxter_left.fk(q0 + 0.01 * rng.normal(size=7))
        a = advance_target(T, window, 0, 0, 40, limit)
        b = kernels.advance_target(T, window, 0, 0, 40, limit)
        assert (a[0], a[3]) == (b[0], b[3])
        np.testing.assert_allclose(b[1], a[1], atol=1e-12)
        assert b[2] == pytest.approx(a[2], rel=1e-12)
        curve = screw_positions(start, goal, 257)
        s = rng.uniform()
        np.testing.assert_allclose(
            kernels.position_task(T, curve, s, 0.02), position_task(T, curve, s, 0.02), atol=1e-15
        )


def test_fused_tracking_and_reconfiguration_steps_match_numpy(kernels, baxter_left):
    """track_step == advance_target then joint_step (numpy), reconfigure_step == position_task then joint_step.

    As the planner's loops call them: the tracking task scaled by 1 / max(1, ratio), the pull toward
    the middle of the ranges or none; the reconfiguration's pull (q_to − q) · max_joint_step /
    distance on the position rows J[:3], and the distances it returns. Some cases reach the
    window's end (``more``).
    """
    rng = np.random.default_rng(21)
    segments = 3 * ScrewTargets.BLOCK  # (windows shorter than the path)
    robot = baxter_left
    lower, upper = np.array(robot.lower), np.array(robot.upper)
    middle = 0.5 * (lower + upper)
    limit = np.array([0.02] * 3 + [0.08] * 3)
    ended = 0
    for case in range(24):
        q0, q1 = robot.random_configuration(rng, 0.05), robot.random_configuration(rng, 0.05)
        if case % 4 == 3:  # a short path: every target of the window is within a step of the tip
            q1 = q0 + 1e-3 * rng.normal(size=7)
        start, goal = robot.fk(q0), robot.fk(q1)
        targets = ScrewTargets(start, goal, segments)
        q = q0 + (0.0 if case % 4 == 3 else 0.01) * rng.normal(size=7)
        T, J = robot.fk_tip_jacobian(q)
        k = 0 if case % 4 == 3 else int(rng.integers(0, 8))
        window = targets.window(k)
        pulled = case % 2 == 0
        pull = rng.uniform(0.0, 0.1, 7) if pulled else middle
        k_a, err, ratio, more = advance_target(T, window, k, k, segments, limit)
        out = (np.full(6, np.nan), np.full(7, np.nan), np.full(7, np.nan), np.zeros(7, dtype=bool))
        got = kernels.track_step(
            T, J, window, k, k, segments, limit, q, lower, upper, 0.05, pull, middle, pulled, 0.04, 0.04, *out
        )
        assert (got[0], got[2]) == (k_a, more)
        np.testing.assert_allclose(out[0], err, rtol=0, atol=1e-12)
        assert got[1] == pytest.approx(ratio, rel=1e-12)
        if more:
            ended += 1
            assert np.isnan(out[1]).all() and np.isnan(out[2]).all()  # (nothing computed past the window)
        else:
            task = err / ratio if ratio > 1.0 else err
            q_next, expected = step.joint_step(J, task, q, lower, upper, 0.05, pull * (q - middle) if pulled else None)
            _same_step(expected, step.StepResult(out[2], out[3], got[4], got[5]))
            np.testing.assert_allclose(out[1], q_next, rtol=0, atol=1e-12)
            assert got[3] is bool(np.isfinite(expected.dq).all())
        curve = screw_positions(start, goal, 257)
        s = float(rng.uniform())
        distance = float(np.max(np.abs(q1 - q)))
        q_next, _ = step.joint_step(
            J[:3], position_task(T, curve, s, 0.02), q, lower, upper, 0.05, (q1 - q) * (0.05 / distance)
        )
        got = kernels.reconfigure_step(T, J, curve, s, 0.02, q, q1, distance, lower, upper, 0.05, 0.04, 0.04)
        np.testing.assert_allclose(got[0], q_next, rtol=0, atol=1e-12)
        assert got[1] is True
        assert got[2] == pytest.approx(float(np.max(np.abs(q_next - q))), abs=1e-12)
        assert got[3] == pytest.approx(float(np.max(np.abs(q1 - q_next))), abs=1e-12)
    assert ended >= 1


def test_curve_distances_match_numpy(kernels, baxter_left):
    rng = np.random.default_rng(3)
    for _ in range(10):
        start, goal = (baxter_left.fk(baxter_left.random_configuration(rng)) for _ in range(2))
        curve = screw_positions(start, goal, 257)
        points = curve[rng.integers(0, 257, 50)] + 0.01 * rng.normal(size=(50, 3))
        np.testing.assert_allclose(kernels.curve_distance(points, curve), curve_distance(points, curve), atol=1e-14)
        for near in (None, (20, 60)):
            np.testing.assert_array_equal(
                kernels.beyond_curve(points, curve, 0.01, near), beyond_curve(points, curve, 0.01, near)
            )


def test_ik_iteration_matches_numpy(kernels, panda):
    rng = np.random.default_rng(4)
    lower, upper = np.array(panda.lower), np.array(panda.upper)
    for _ in range(30):
        q = panda.random_configuration(rng)
        goal = panda.fk(panda.random_configuration(rng))
        T, J = panda.fk_tip_jacobian(q)
        held = rng.random(7) < 0.2
        a = ik_iteration(T, J, goal, q, lower, upper, held, 1e-3, 0.2, 1e-4)
        b = kernels.ik_iteration(T, J, goal, q, lower, upper, held, 1e-3, 0.2, 1e-4)
        # (the rotation error's log near a half turn is ill-conditioned: 1e-9 there)
        assert b[0] == pytest.approx(a[0], rel=1e-12) and b[1] == pytest.approx(a[1], rel=1e-9)
        np.testing.assert_allclose(b[2], a[2], atol=1e-9)
        np.testing.assert_array_equal(b[3], a[3])
        assert b[4] == pytest.approx(a[4], rel=1e-12)


def _cases(robot, count, seed, clear):
    """(q0, goal pose) pairs of random configurations (0.05 inside the limits), both ends ≥ ``clear`` m clear."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(200 * count):
        q0, q1 = robot.random_configuration(rng, 0.05), robot.random_configuration(rng, 0.05)
        if clear is not None and (robot.clearance(q0)[0] < clear or robot.clearance(q1)[0] < clear):
            continue
        out.append((q0, robot.fk(q1)))
        if len(out) == count:
            return out
    raise AssertionError("not enough collision-free cases")


def _both(robot, q0, goal, **options):
    accel.use("numpy")
    a = plan(robot, q0, goal, **options)
    accel.use("numba")
    b = plan(robot, q0, goal, **options)
    return a, b


@pytest.mark.parametrize("name", ["baxter_left", "panda", "ur5"])
def test_kinematic_plans_equal(name, request):
    robot = request.getfixturevalue(name)
    joined = 0
    for q0, goal in _cases(robot, 8, 11, None):
        a, b = _both(robot, q0, goal, self_collision=False)
        assert (a.status, a.path.shape) == (b.status, b.path.shape), (a.message, b.message)
        gap = float(np.max(np.abs(b.path - a.path)))
        if a.extra.get("left_path_at") is None:
            assert gap <= 1e-9
            continue
        # A join's reconfiguration grows rounding differences (~1.3x a step on one Baxter case): the
        # kernels may differ there by no more than numpy differs from itself after moving q0 by 1 ulp.
        joined += 1
        accel.use("numpy")
        c = plan(robot, np.nextafter(q0, np.inf), goal, self_collision=False)
        assert c.path.shape == a.path.shape
        assert gap <= max(1e-9, 100.0 * float(np.max(np.abs(c.path - a.path))))


@pytest.mark.parametrize("name", ["baxter_left", "panda", "ur5"])
def test_self_collision_plans_equal_without_rows(name, request):
    robot = request.getfixturevalue(name)
    margin = 0.01
    row_free = 0
    for q0, goal in _cases(robot, 6, 12, margin + 0.005):  # (UR5's closest fixed-ish pair is 0.0198 m apart)
        a, b = _both(robot, q0, goal)
        for p in (a, b):
            assert p.collision_checked
            # an independent check of the margin at every configuration: coal through the checker's clearance
            assert min(robot.clearance(q)[0] for q in p.path) >= margin - 1e-6
        if a.extra["collision"]["row_steps"] == 0 and b.extra["collision"]["row_steps"] == 0:
            row_free += 1
            assert (a.status, a.path.shape) == (b.status, b.path.shape)
            np.testing.assert_allclose(b.path, a.path, rtol=0, atol=1e-9)
    if name != "ur5":  # (UR5's rows are active on almost every step: a pair is always ~0.02 m apart)
        assert row_free >= 3


def test_collision_plans_with_constrained_steps_equal(baxter_left, monkeypatch):
    """A Baxter plan in the tabletop scene whose steps hold collision rows: the same path with both implementations.

    Benchmark case 0 of ``scripts/benchmark_collision.py`` (seed 0): 78 of its steps go through the
    constrained step (up to 10 rows, two held at once), each implementation's own (counted: the steps
    that hold rows).
    """
    sys.path.insert(0, str(ROOT / "scripts"))
    from benchmark import make_cases

    scene = Scene.load(ROOT / "scripts" / "scenes" / "baxter_tabletop.json")
    clear = lambda q: not baxter_left.collisions(q, scene, margin=0.01)  # noqa: E731 (the benchmark's filter)
    case = make_cases(baxter_left, "baxter", 1, 0, accept=clear)[0]
    calls = {"numpy": 0, "numba": 0}

    def counted(name, function, held):
        def run(*args):
            out = function(*args)
            calls[name] += bool(held(out))  # (a step that holds rows)
            return out

        return run

    compiled = accel._load()
    numpy_ops = dataclasses.replace(
        accel.NUMPY, constrained_step=counted("numpy", step._constrained_step, lambda s: s.constrained)
    )
    # (the compiled step with rows calls the compiled active set itself: row_step)
    numba_ops = dataclasses.replace(compiled, row_step=counted("numba", compiled.row_step, lambda out: out[5].size))
    monkeypatch.setattr(accel, "NUMPY", numpy_ops)
    monkeypatch.setattr(accel, "_compiled", numba_ops)
    a, b = _both(baxter_left, case.q_start, case.goal, scene=scene, collision_margin=0.01)
    assert (a.extra["kernels"], b.extra["kernels"]) == ("numpy", "numba")
    assert a.converged and b.converged, (a.message, b.message)
    assert calls["numpy"] == calls["numba"] >= 20
    assert a.path.shape == b.path.shape
    np.testing.assert_allclose(b.path, a.path, rtol=0, atol=1e-6)


def test_a_stalled_reconfiguration_checks_only_the_steps_it_keeps(baxter_left):
    """Benchmark case 15 of ``scripts/benchmark_collision.py``: its reconfiguration stalls and drops steps.

    The compiled loop checks a reconfiguration step once it is sure to be kept
    (``planner.plan._Deferred``), numpy's each step as it takes it: the same path, and the
    compiled plan makes exactly one guard check fewer for each step the stall dropped. Coal, at
    most 0.01 rad apart between the path's configurations, finds the margin kept.
    """
    sys.path.insert(0, str(ROOT / "scripts"))
    from benchmark import make_cases

    scene = Scene.load(ROOT / "scripts" / "scenes" / "baxter_tabletop.json")
    clear = lambda q: not baxter_left.collisions(q, scene, margin=0.01)  # noqa: E731 (the benchmark's filter)
    case = make_cases(baxter_left, "baxter", 16, 0, accept=clear)[15]
    a, b = _both(baxter_left, case.q_start, case.goal, scene=scene, collision_margin=0.01)
    assert a.converged and b.converged, (a.message, b.message)
    dropped = a.extra["reconfiguration_iterations"] - a.extra["reconfiguration_steps"]
    assert dropped >= 20  # (the stall: patience = 40 steps without getting closer)
    assert (b.extra["reconfiguration_iterations"], b.extra["reconfiguration_steps"]) == (
        a.extra["reconfiguration_iterations"],
        a.extra["reconfiguration_steps"],
    )
    assert a.path.shape == b.path.shape
    np.testing.assert_allclose(b.path, a.path, rtol=0, atol=1e-9)
    assert a.extra["collision"]["guards"] - b.extra["collision"]["guards"] == dropped
    for q0, q1 in zip(b.path[:-1], b.path[1:]):
        k = max(1, int(np.ceil(np.max(np.abs(q1 - q0)) / 0.01)))
        for t in np.arange(k + 1) / k:
            assert baxter_left.clearance(q0 + t * (q1 - q0), scene)[0] >= 0.01 - 1e-6


def test_kernel_choice_errors(monkeypatch):
    with pytest.raises(InvalidOptionError, match="'fortran'"):
        accel.use("fortran")
    monkeypatch.setenv(accel.ENV_VAR, "cuda")  # (restored after the test: conftest sets it for the session)
    with pytest.raises(InvalidOptionError, match="PLANNER_KERNELS='cuda'"):
        accel.choice()


def test_using_plans_with_the_given_mix_and_restores_the_choice(kernels, panda):
    """accel.using: the numpy loop with the compiled joint step (what benchmark_speed's shares measure) gives
    numpy's plan; the compiled function is the one called; outside the block the choice decides again."""
    q0 = panda.neutral()
    goal = panda.fk(q0 + np.array([0.4, -0.3, 0.2, -0.4, 0.3, 0.5, -0.2]))
    accel.use("numpy")
    reference = plan(panda, q0, goal, self_collision=False)
    calls = []

    def counted(*args):
        calls.append(1)
        return kernels.joint_step(*args)

    mix = dataclasses.replace(accel.NUMPY, joint_step=counted)
    with accel.using(mix):
        assert accel.for_plan() is mix
        with accel.using(accel.NUMPY):  # (nested: the inner one, then the outer one again)
            assert accel.for_plan() is accel.NUMPY
        assert accel.for_plan() is mix
        mixed = plan(panda, q0, goal, self_collision=False)
    assert accel.for_plan() is accel.NUMPY
    with pytest.raises(InvalidOptionError, match="needs an Ops.*'numba'"):
        with accel.using("numba"):
            pass
    assert accel.for_plan() is accel.NUMPY
    assert len(calls) == mixed.extra["tracking_iterations"] + mixed.extra.get("reconfiguration_iterations", 0) > 0
    assert mixed.status == reference.status == "converged"
    assert mixed.path.shape == reference.path.shape
    np.testing.assert_allclose(mixed.path, reference.path, rtol=0, atol=1e-9)


@pytest.mark.parametrize("choice", ["numpy", "auto"])
def test_one_plan_does_not_import_numba(choice):
    """A one-off plan (numpy forced, or auto) never imports numba: no compile nor cache load for one command."""
    code = (
        "import sys, numpy as np\n"
        "from planner import Robot, plan\n"
        "r = Robot.from_example('panda')\n"
        "p = plan(r, r.neutral(), r.fk(r.neutral() + 0.3), self_collision=False)\n"
        "assert p.status == 'converged', p.message\n"
        "print('numba' in sys.modules)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT), PLANNER_KERNELS=choice)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_read_only_inputs_plan_with_the_kernels(baxter_left):
    """A Plan's rows are read-only; a task starts each segment from one: the kernels take them too."""
    q0 = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])
    goal = baxter_left.fk(q0 + 0.2)
    frozen_q0, frozen_goal = q0.copy(), goal.copy()
    frozen_q0.setflags(write=False)
    frozen_goal.setflags(write=False)
    accel.use("numpy")
    reference = plan(baxter_left, q0, goal, self_collision=False)
    accel.use("numba")
    result = plan(baxter_left, frozen_q0, frozen_goal, self_collision=False)
    assert result.converged and reference.converged
    np.testing.assert_allclose(result.path, reference.path, atol=1e-9)
    assert (reference.extra["kernels"], result.extra["kernels"]) == ("numpy", "numba")  # the plan says which ran
