"""The compiled motion guard and path clearance (planner.distance_kernels) against coal and the numpy checker."""

from __future__ import annotations

import collections
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import thin_sheet_across

from planner import Scene, accel, plan
from planner.collision import CollisionChecker

pytest.importorskip("numba")
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def compiled():
    """The compiled kernels, their guard's statuses counted (0 certified here, 1 handed to coal)."""
    ops = accel._load()
    statuses = collections.Counter()

    def counted(*args):
        out = ops.advance(*args)
        statuses[int(out[0])] += 1
        return out

    return dataclasses.replace(ops, advance=counted), statuses


def _scene() -> Scene:
    scene = Scene().add_box("table", [1.2, 1.2, 0.05], [0.7, 0.3, -0.35, 1, 0, 0, 0])
    return scene.add_sphere("ball", 0.08, [0.65, 0.45, 0.1])


def test_guard_certifies_only_what_dense_coal_sampling_confirms(baxter_left, compiled):
    ops, statuses = compiled
    scene = _scene()
    fast = baxter_left.collision_model.checker(scene)
    fast.use_kernels(ops)
    slow = baxter_left.collision_model.checker(scene)  # numpy and coal throughout
    rng = np.random.default_rng(7)
    margin = 0.01
    before = statuses.copy()
    agree = 0
    for _ in range(40):
        qa = baxter_left.random_configuration(rng, 0.05)
        qb = np.clip(qa + rng.uniform(-0.3, 0.3, baxter_left.n), baxter_left.lower, baxter_left.upper)
        check = fast.motion_clearance(qa, qb, margin=margin)
        dense = min(slow.clearance(qa + t * (qb - qa))[0] for t in np.linspace(0, 1, 61))
        if check.clear:
            assert dense >= margin - 1e-6 and check.min_distance <= dense + 1e-9
        if dense < margin:
            assert not check.clear and check.reason in ("violated", "unresolved")
        agree += check.clear == slow.motion_clearance(qa, qb, margin=margin).clear
    assert statuses[0] > before[0] and statuses[1] > before[1]  # (both ways taken)
    assert agree >= 38  # (the same decisions but where the two bisections' bounds differ near the margin)


def test_polyline_guard_in_one_call_is_the_guard_of_each_step(baxter_left, compiled):
    """guard_steps over a joint-space line cut in steps: what the per-step guard decides, and what coal confirms.

    The same check (clear or not, bound, pair, where) as the compiled guard called step by step
    (guard_steps None); a clear line is clear in coal's distances sampled densely along it, and
    its bound is below them.
    """
    ops, _ = compiled
    scene = _scene()
    checkers = [baxter_left.collision_model.checker(scene) for _ in range(2)]
    checkers[0].use_kernels(ops)
    checkers[1].use_kernels(dataclasses.replace(ops, guard_steps=None))
    slow = baxter_left.collision_model.checker(scene)  # numpy and coal throughout
    rng = np.random.default_rng(11)
    margin, outcomes = 0.01, collections.Counter()
    for _ in range(30):
        qa = baxter_left.random_configuration(rng, 0.05)
        qb = np.clip(qa + rng.uniform(-0.6, 0.6, baxter_left.n), baxter_left.lower, baxter_left.upper)
        steps = int(np.ceil(np.max(np.abs(qb - qa)) / 0.05))
        line = qa + np.linspace(0.0, 1.0, steps + 1)[:, None] * (qb - qa)
        one, each = [], []
        for checker, out in zip(checkers, (one, each)):
            checker.motion_clearance(qa, qa, margin=margin)  # (every bound at qa: the planner's state)
            out.append(checker._motion_steps(line, margin))
        a, b = one[0], each[0]
        assert (a.clear, a.min_distance, a.pair, a.at, a.reason) == (b.clear, b.min_distance, b.pair, b.at, b.reason)
        outcomes[a.clear] += 1
        if a.clear:
            dense = min(slow.clearance(qa + t * (qb - qa))[0] for t in np.linspace(0, 1, 8 * steps + 1))
            assert a.min_distance >= margin and a.min_distance <= dense + 1e-9
    assert outcomes[True] >= 5 and outcomes[False] >= 5  # (both decisions taken)


def test_guard_hands_a_thin_obstacle_to_coal(baxter_left, compiled):
    """A sheet crossed between two clear configurations: refused, in coal's numbers (test_collision's case)."""
    ops, _ = compiled
    qa = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])
    qb = qa.copy()
    qb[0] += 0.7
    pose = thin_sheet_across(baxter_left, qa, qb)
    scene = Scene().add_box("sheet", [0.01, 0.4, 0.4], pose)
    checkers = [baxter_left.collision_model.checker(scene) for _ in range(2)]
    checkers[0].use_kernels(ops)
    fast, slow = (c.motion_clearance(qa, qb, margin=0.0) for c in checkers)
    assert not fast.clear and fast.reason == "violated" and fast.pair[1] == "sheet"
    assert (fast.min_distance, fast.at, fast.pair) == (slow.min_distance, slow.at, slow.pair)


def test_path_clearance_is_coals_minimum(baxter_left, compiled):
    """Tabletop plans: min_clearance from the compiled search = coal's smallest over the configurations."""
    ops, _ = compiled
    sys.path.insert(0, str(ROOT / "scripts"))
    from benchmark import make_cases

    scene = Scene.load(ROOT / "scripts" / "scenes" / "baxter_tabletop.json")
    cases = make_cases(baxter_left, "baxter", 6, 0, accept=lambda q: not baxter_left.collisions(q, scene, margin=0.01))
    searched = collections.Counter()
    original = CollisionChecker._smallest_over

    def counted(self, Q, bounds, best):
        searched[bool(np.isfinite(bounds).any())] += 1
        return original(self, Q, bounds, best)

    try:
        CollisionChecker._smallest_over = counted
        for case in cases:
            accel.use("numba")
            accel._compiled, saved = ops, accel._compiled
            try:
                p = plan(baxter_left, case.q_start, case.goal, scene=scene, collision_margin=0.01)
            finally:
                accel._compiled = saved
                accel.use(None)  # (the session's choice: numpy, conftest)
            q = plan(baxter_left, case.q_start, case.goal, scene=scene, collision_margin=0.01)
            reference = min(baxter_left.clearance(c, scene) for c in p.path)
            assert p.min_clearance == pytest.approx(reference[0], abs=1e-12) and p.closest_pair == reference[1]
            if p.path.shape == q.path.shape and np.allclose(p.path, q.path, atol=1e-9):
                assert p.min_clearance == pytest.approx(q.min_clearance, abs=1e-12) and p.closest_pair == q.closest_pair
    finally:
        CollisionChecker._smallest_over = original
    assert searched[True] >= 3  # (paths whose clearance needed the search)


def test_a_mesh_obstacle_is_left_to_coal(baxter_left, compiled, tmp_path):
    """A triangle-mesh obstacle (which gjk does not measure): the compiled checker asks coal for everything."""
    import trimesh

    ops, _ = compiled
    path = tmp_path / "block.stl"
    trimesh.creation.box(extents=(0.2, 0.2, 0.3)).export(path)
    scene = _scene().add_mesh("block", path, [0.75, 0.6, -0.15, 1, 0, 0, 0])
    checker = baxter_left.collision_model.checker(scene)
    checker.use_kernels(ops)
    assert not checker._measurable  # (the mesh's pairs: coal's)
    kinds = checker._kernel_shapes[2]
    assert kinds[checker.geometry_names.index("scene/block")] < 0
    q0 = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])
    goal = baxter_left.fk(q0 + np.array([0.3, 0.2, -0.2, 0.3, 0.1, -0.2, 0.2]))
    accel.use("numba")
    accel._compiled, saved = ops, accel._compiled
    try:
        a = plan(baxter_left, q0, goal, scene=scene, collision_margin=0.01)
    finally:
        accel._compiled = saved
        accel.use(None)
    b = plan(baxter_left, q0, goal, scene=scene, collision_margin=0.01)
    assert a.extra["kernels"] == "numba" and b.extra["kernels"] == "numpy"
    assert a.status == b.status and a.min_clearance == pytest.approx(b.min_clearance, abs=1e-9)
    reference = min(baxter_left.clearance(q, scene)[0] for q in a.path)
    assert a.min_clearance == pytest.approx(reference, abs=1e-12)


def _planned_with(ops, robot, case, scene):
    """A plan with the compiled kernels ``ops`` (the session's own choice restored after)."""
    accel.use("numba")
    accel._compiled, saved = ops, accel._compiled
    try:
        return plan(robot, case.q_start, case.goal, scene=scene, collision_margin=0.01)
    finally:
        accel._compiled = saved
        accel.use(None)


def test_rows_and_guard_in_one_call_are_the_two_calls(baxter_left, compiled):
    """rows_or_carry, and verify_steps over runs of steps, against the compiled rows and guard called apart.

    The same plans, clearances, queries and guard checks: one call a step (verify_steps None), and
    the rows and the guard's carry apart (rows_or_carry None too).
    """
    from planner import collision, distance_kernels

    assert (collision._CARRIED, collision._TOUCHING) == (distance_kernels.CARRIED, distance_kernels.TOUCHING)
    ops, _ = compiled
    calls = collections.Counter()

    def counted(*args):
        out = ops.rows_or_carry(*args)
        calls[int(out[0])] += 1
        return out

    def runs(*args):
        out = ops.verify_steps(*args)
        calls["plain"] += int(out[0])  # (steps found plain in one call)
        return out

    variants = (
        dataclasses.replace(ops, rows_or_carry=counted, verify_steps=runs),
        dataclasses.replace(ops, verify_steps=None),
        dataclasses.replace(ops, rows_or_carry=None, verify_steps=None),
    )
    sys.path.insert(0, str(ROOT / "scripts"))
    from benchmark import make_cases

    scene = Scene.load(ROOT / "scripts" / "scenes" / "baxter_tabletop.json")
    cases = make_cases(baxter_left, "baxter", 6, 0, accept=lambda q: not baxter_left.collisions(q, scene, margin=0.01))
    for case in cases:
        a, *others = (_planned_with(o, baxter_left, case, scene) for o in variants)
        for b in others:
            assert a.status == b.status and np.array_equal(a.path, b.path)
            assert (a.min_clearance, a.closest_pair) == (b.min_clearance, b.closest_pair)
            assert {k: v for k, v in a.extra["collision"].items() if k != "seconds"} == {
                k: v for k, v in b.extra["collision"].items() if k != "seconds"
            }
    assert calls["plain"] > 50 and calls[distance_kernels.ROWS] > 0  # (both outcomes taken)


def test_path_travel_bounds_the_change_of_every_pair_distance(baxter_left):
    """The clearance search's skip: a pair's coal distance changes between two configurations of a path by at
    most both bodies' travel along it (Σ over its steps of Σ_j r_gj |Δq_j|), checked on a plan's path."""
    scene = _scene()
    checker = baxter_left.collision_model.checker(scene)
    q0 = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])
    goal = baxter_left.fk(q0 + np.array([0.5, 0.3, -0.4, 0.4, 0.3, -0.3, 0.4]))
    path = plan(baxter_left, q0, goal, self_collision=False).path
    radii = np.zeros((len(checker.geometry_names), baxter_left.n))
    radii[: len(checker._bounds._radii)] = checker._bounds._radii
    travel = np.vstack([np.zeros(len(radii)), np.cumsum(np.abs(np.diff(path, axis=0)) @ radii.T, axis=0)])
    pairs = checker._pairs  # (P, 2) geometry indices
    distances = np.array([checker.distances(q).distance for q in path])  # (k, P), coal
    rng = np.random.default_rng(3)
    for _ in range(40):
        c, d = rng.integers(len(path), size=2)
        moved = np.abs(travel[c] - travel[d])
        allowed = moved[pairs[:, 0]] + moved[pairs[:, 1]]
        assert np.all(np.abs(distances[c] - distances[d]) <= allowed + 1e-6)
    assert len(path) > 10 and travel[-1].max() > 0.1  # (a path that moves)


def test_direct_moves_bound_the_change_of_every_pair_distance(baxter_left):
    """The clearance search's second skip: between any two configurations, a pair's coal distance changes by at
    most both bodies' moves ‖x₁ − x₀‖ + ρ ‖R₁ − R₀‖_F (bounding sphere centre x, radius ρ, joint rotation R)."""
    from planner import distance_kernels, kernels

    scene = _scene()
    checker = baxter_left.collision_model.checker(scene)
    _, geometry_joint, centre, radius = checker._proxies[:4]
    chain = (checker._chain_placements, checker._chain_axes, checker._chain_prismatic)
    rng = np.random.default_rng(8)
    lower, upper = baxter_left.lower, baxter_left.upper
    Q = rng.uniform(lower, upper, size=(12, baxter_left.n))
    Q[1::2] = np.clip(Q[::2] + rng.normal(scale=0.15, size=(6, baxter_left.n)), lower, upper)  # (near pairs too)
    G = len(geometry_joint)
    centres_at, rotations_at = np.empty((len(Q), G, 3)), np.empty((len(Q), baxter_left.n + 1, 3, 3))
    for c, q in enumerate(Q):
        frames, _ = kernels.chain_frames(q, *chain)
        rotations_at[c] = frames[:, :3, :3]
        centres_at[c] = np.einsum("gij,gj->gi", frames[geometry_joint, :3, :3], centre) + frames[geometry_joint, :3, 3]
    distances = np.array([checker.distances(q).distance for q in Q])  # (k, P), coal
    tight = 0
    for c0 in range(len(Q)):
        for c1 in range(len(Q)):
            moved = np.array([distance_kernels._moved(centres_at, rotations_at, geometry_joint, radius, g, c0, c1)
                              for g in range(G)])  # fmt: skip
            allowed = moved[checker._pairs[:, 0]] + moved[checker._pairs[:, 1]]
            change = np.abs(distances[c1] - distances[c0])
            assert np.all(change <= allowed + 1e-6)
            tight += np.count_nonzero(change > 0.5 * allowed)
    assert tight > 0  # (a bound that some pairs come near: not vacuous)


def test_path_clearance_far_from_everything_is_coals_minimum(baxter_left, compiled):
    """A path whose clearance is above the rows' reach (every configuration searched, pairs skipped by travel)."""
    ops, _ = compiled
    measured = []

    def counted(*args):
        out = ops.clearance_candidates(*args)
        measured.append(int(out[2]))
        return out

    q0 = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])
    goal = baxter_left.fk(q0 + np.array([0.25, 0.1, -0.1, 0.15, 0.1, -0.1, 0.1]))
    case = collections.namedtuple("Case", "q_start goal")(q0, goal)
    p = _planned_with(dataclasses.replace(ops, clearance_candidates=counted), baxter_left, case, None)
    clearances = [baxter_left.clearance(q) for q in p.path]
    reference = min(clearances, key=lambda c: c[0])
    assert p.status == "converged" and reference[0] > 0.06  # (beyond the rows' reach: a search over the path)
    assert p.min_clearance == pytest.approx(reference[0], abs=1e-12) and p.closest_pair == reference[1]
    pairs = baxter_left.collision_model.checker().n_pairs
    assert measured and measured[0] < pairs * (len(p.path) - 1) / 4  # (most pair-configurations skipped)
