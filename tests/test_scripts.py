"""The study scripts run end to end and their JSON says what their tables say."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def _run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout, check=False)


def test_report_cases_reproduces_the_printed_rotation(tmp_path):
    out = tmp_path / "cases.json"
    proc = _run(str(SCRIPTS / "report_cases.py"), "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    printed = np.array([[-0.4881, -0.8727, -0.0163], [-0.1422, 0.0979, -0.9850], [0.8611, -0.4784, -0.1719]])
    np.testing.assert_allclose(doc["fk_pi3_rotation_report_convention"], printed, atol=5e-5)
    rows = {(row["case"], row["rule"]): row for row in doc["cases"]}
    for case in ("case 1", "case 2"):
        default = rows[(case, "default planner")]
        assert default["status"] == "converged" and default["within_limits"]
        assert default["max_joint_step_rad"] <= 0.05 + 1e-12
        # the obtained pose recorded is FK of the result; its distance to the desired one is the error
        gap = np.linalg.norm(np.array(default["obtained"])[:3, 3] - np.array(default["desired"])[:3, 3])
        assert gap == pytest.approx(default["position_error_m"], abs=1e-12) and gap <= 1e-3
        assert rows[(case, "report rule as printed (body J1)")]["status"] != "converged"
    assert "largest difference from the report's printed rotation" in proc.stdout


def test_benchmark_smoke_run_is_consistent(tmp_path):
    """Three UR5 cases, default and pink: each case's success flag follows from its own numbers."""
    out = tmp_path / "bench.json"
    proc = _run(
        str(SCRIPTS / "benchmark.py"),
        "--arms",
        "ur5",
        "--cases",
        "3",
        "--methods",
        "default,default@0.1,pink",
        "--json",
        str(out),
        "--quiet",
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert {r["method"] for r in doc["results"]} == {"default", "default@0.1", "pink"}
    for result in doc["results"]:
        assert len(result["per_case"]) == 3
        for case in result["per_case"]:
            expected = (
                case["position_error"] <= 1e-3
                and case["rotation_error"] <= 1e-3
                and not case["limit_violation"]
                and not case["jump"]
            )
            # the path is checked for self-collision exactly when it meets the other criteria
            assert (case["collides"] is not None) == expected
            assert case["success"] == (expected and not case["collides"])
        assert result["success_rate"] == pytest.approx(np.mean([c["success"] for c in result["per_case"]]))
        assert result["collisions"] == sum(bool(c["collides"]) for c in result["per_case"])
    assert "pink median time / planner median time" in proc.stdout
    assert " coll " in proc.stdout.splitlines()[0]
    steps = {r["method"]: r["largest_joint_step"] for r in doc["results"]}
    assert steps["default"] <= 0.05 + 1e-12 and steps["default@0.1"] <= 0.1 + 1e-12


# ---------------------------------------------------------------------------------------------
# issue 9: the benchmarks' own collision check, collision-free cases, the collision benchmark
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scripts_on_path():
    sys.path.insert(0, str(SCRIPTS))
    yield
    sys.path.remove(str(SCRIPTS))


def test_dense_path_bounds_every_joint_change(scripts_on_path):
    from collision_audit import dense_path

    rng = np.random.default_rng(3)
    path = np.cumsum(rng.uniform(-0.05, 0.05, (12, 7)), axis=0)
    path[5] = path[4]  # a repeated configuration
    samples, where = dense_path(path, 0.005)
    assert np.max(np.abs(np.diff(samples, axis=0))) <= 0.005 + 1e-12
    # every configuration of the path is a sample, at its own index, in order
    for i, q in enumerate(path):
        k = int(np.flatnonzero(where == i)[0])
        np.testing.assert_allclose(samples[k], q, atol=1e-12)
    assert np.all(np.diff(where) > 0) and where[0] == 0 and where[-1] == len(path) - 1
    # samples lie on the segments: q(i + t) = (1 − t) q_i + t q_{i+1}
    i, t = np.floor(where[:-1]).astype(int), where[:-1] % 1
    np.testing.assert_allclose(samples[:-1], (1 - t)[:, None] * path[i] + t[:, None] * path[i + 1], atol=1e-12)


def test_audit_catches_a_collision_between_two_free_configurations(scripts_on_path, baxter_left):
    """A 2 cm pebble where the gripper passes halfway through a 0.6 rad shoulder swing; the planner's checker agrees."""
    from collision_audit import CollisionAudit

    from planner.scene import Scene

    q_a = np.array([0, -0.55, 0, 0.75, 0, 1.26, 0.0])
    q_b = q_a + [0.6, 0, 0, 0, 0, 0, 0]
    scene = Scene().add_sphere("pebble", 0.02, baxter_left.fk(0.5 * (q_a + q_b))[:3, 3])
    # the second implementation (the planner's checker) finds both ends free
    assert baxter_left.collisions(q_a, scene) == [] and baxter_left.collisions(q_b, scene) == []
    audit = CollisionAudit(baxter_left, scene)
    result = audit.audit(np.array([q_a, q_b]))
    assert result.collides and result.margin_violation and result.min_distance < 0
    assert result.collision_pair[1] == "pebble" and result.collision_pair[0].startswith("l_gripper")
    assert 0 < result.collision_at < 1
    assert audit.first_collision(np.array([q_a, q_b])) == (result.collision_at, result.collision_pair)
    at = result.collision_at
    assert result.collision_pair in baxter_left.collisions(q_a + at * (q_b - q_a), scene)
    before = at - 1 / (result.samples - 1)  # the sample before the first collision is free
    assert baxter_left.collisions(q_a + before * (q_b - q_a), scene) == []
    # with the pebble 6 cm lower (below the fingertips), the same motion is free; its clearance (below the
    # 5 cm cap: exact at every sample) is the smallest of the planner's checker over the same samples
    lower = Scene().add_sphere("pebble", 0.02, scene["pebble"].position - [0, 0, 0.06])
    clear = CollisionAudit(baxter_left, lower, self_collision=False).audit(np.array([q_a, q_b]))
    assert not clear.collides and not clear.margin_violation
    checker = baxter_left.collision_model.checker(lower, self_collision=False)
    qs = q_a + np.linspace(0, 1, clear.samples)[:, None] * (q_b - q_a)
    assert 0.01 < clear.min_distance < 0.05
    assert clear.min_distance == pytest.approx(min(checker.clearance(q)[0] for q in qs), abs=1e-6)
    # 20 cm lower, nothing comes within the cap: the clearance is the smallest at the path's own configurations
    far = Scene().add_sphere("pebble", 0.02, scene["pebble"].position - [0, 0, 0.2])
    far_audit = CollisionAudit(baxter_left, far, self_collision=False).audit(np.array([q_a, q_b]))
    checker = baxter_left.collision_model.checker(far, self_collision=False)
    assert far_audit.min_distance == pytest.approx(min(checker.clearance(q)[0] for q in (q_a, q_b)), abs=1e-6)


def test_audit_distances_match_the_planners_checker_on_primitives(scripts_on_path, baxter_left):
    """Obstacles against Baxter's arm (cylinders, boxes): the same coal shapes, built by two implementations."""
    from collision_audit import CollisionAudit

    from planner.scene import Scene

    scene = Scene.load(SCRIPTS / "scenes" / "baxter_tabletop.json")
    audit = CollisionAudit(baxter_left, scene, self_collision=False)
    checker = baxter_left.collision_model.checker(scene, self_collision=False)
    assert audit.n_pairs == checker.n_pairs
    rng = np.random.default_rng(5)
    for _ in range(40):
        q = baxter_left.random_configuration(rng)
        sample = audit.check(q, all_distances=True)
        distance, pair = checker.clearance(q)
        assert sample.distance == pytest.approx(distance, abs=1e-6)  # EPA tolerance in penetration
        assert (sample.contact >= 0) == bool(checker.collisions(q))
        assert sample.within_margin == bool(checker.collisions(q, margin=0.01))
        if distance < 0.05:  # below the cap the cheap path computes the same distance
            assert audit.check(q).distance == pytest.approx(distance, abs=1e-6)


def test_make_cases_rejection_sampling_keeps_the_random_sequence(scripts_on_path, panda):
    import zlib

    from benchmark import LIMIT_MARGIN, make_cases

    accept = lambda q: q[0] > 0.0  # noqa: E731  (half of the draws)
    cases = make_cases(panda, "panda", 4, 7, accept=accept)
    rng = np.random.default_rng([7, zlib.crc32(b"panda")])
    draws = [panda.random_configuration(rng, margin=LIMIT_MARGIN) for _ in range(200)]
    kept = [q for q in draws if q[0] > 0.0]
    for i, case in enumerate(cases):
        np.testing.assert_array_equal(case.q_start, kept[2 * i])
        np.testing.assert_array_equal(case.q_goal, kept[2 * i + 1])
        np.testing.assert_allclose(case.goal, panda.fk(case.q_goal))
    plain = make_cases(panda, "panda", 2, 7)
    np.testing.assert_array_equal(plain[1].q_goal, draws[3])
    with pytest.raises(Exception, match="rejected"):
        make_cases(panda, "panda", 1, 7, accept=lambda q: False, max_draws=5)


def test_collision_benchmark_smoke_run_is_consistent(tmp_path):
    """Two panda cases, all three methods: flags follow from their numbers, the planner's successes never collide."""
    out = tmp_path / "bench_collision.json"
    proc = _run(
        str(SCRIPTS / "benchmark_collision.py"),
        "--arms",
        "panda",
        "--cases",
        "2",
        "--json",
        str(out),
        "--quiet",
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    (arm,) = doc["arms"]
    assert arm["scene_file"] == "scenes/panda_tabletop.json" and any("table" in line for line in arm["scene"])
    assert arm["accepted"] == 4 and arm["draws"] >= 4
    summaries = {s["method"]: s for s in arm["summaries"]}
    assert set(summaries) == {"no-check", "planner", "pink-barrier"}
    for method, outcomes in arm["outcomes"].items():
        assert len(outcomes) == 2
        for o in outcomes:
            sc = o["score"]
            converged = (
                sc["position_error"] <= 1e-3
                and sc["rotation_error"] <= 1e-3
                and not sc["limit_violation"]
                and not sc["max_joint_step"] > 0.1
            )
            assert sc["success"] == converged
            audit = o["audit"]
            assert (audit is None) == (sc["max_joint_step"] > 0.1)  # every path without a jump is checked
            assert o["success"] == (converged and not audit["collides"])
            if audit["collides"]:
                assert audit["min_distance"] <= 1e-6 and audit["margin_violation"]
        s = summaries[method]
        assert s["success_rate"] == pytest.approx(np.mean([o["success"] for o in outcomes]))
        assert s["converged_collisions"] == sum(o["score"]["success"] and o["audit"]["collides"] for o in outcomes)
    assert summaries["planner"]["converged_collisions"] == 0
    off, on = arm["outcomes"]["no-check"], arm["outcomes"]["planner"]
    clean = [i for i, o in enumerate(off) if o["score"]["success"] and not o["audit"]["collides"]]
    t = arm["targets"]
    assert t["clean_cases"] == len(clean) and t["clean_solved"] == sum(on[i]["success"] for i in clean)
    ratio = np.median([o["score"]["time_s"] for o in on]) / np.median([o["score"]["time_s"] for o in off])
    assert t["time_ratio"] == pytest.approx(ratio)
    assert "against issue 9's targets" in proc.stdout and "machine at the start: Python" in proc.stdout
