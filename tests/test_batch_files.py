"""Cases files and the resumable results folder of a batch.

References: the cases are written here with the standard csv/json modules and numpy; the
results on disk are compared with plans computed directly by ``planner.plan`` (exact values:
the table stores floats with repr), the Parquet copy is read with pyarrow directly, and
resumed folders are compared with uninterrupted runs.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import re

import numpy as np
import pytest

from planner import PlanFileError, plan
from planner.batch import Case, collision_free, plan_many, random_cases
from planner.batch_files import (
    BatchWriter,
    batch_manifest,
    cases_fingerprint,
    load_batch,
    read_cases,
    run_batch,
)
from planner.errors import BatchError


@pytest.fixture(scope="module")
def cases(baxter_left):
    return random_cases(baxter_left, 8, seed=11, accept=collision_free(baxter_left))


@pytest.fixture(scope="module")
def serial(baxter_left, cases):
    return [plan(baxter_left, c.q0, c.goal) for c in cases]


def numbers(values, sep=" "):
    return sep.join(repr(float(v)) for v in np.ravel(values))


# ------------------------------------------------------------------------------------ cases files


def test_the_three_cases_formats_read_the_same_cases(tmp_path, cases):
    ids = [f"k{i}" for i in range(len(cases))]
    with open(tmp_path / "a.csv", "w", newline="") as f:
        f.write("# a comment line\n")
        w = csv.writer(f)
        w.writerow(["id", "q0", "goal", "note"])
        for i, c in zip(ids, cases, strict=True):
            w.writerow([i, numbers(c.q0, ", "), "[" + numbers(c.goal) + "]", "ignored"])
    n = len(cases[0].q0)
    with open(tmp_path / "b.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([*(f"q0_{j}" for j in range(n)), *(f"goal_{j}" for j in range(16))])
        for c in cases:
            w.writerow([*(repr(float(v)) for v in c.q0), *(repr(float(v)) for v in c.goal.ravel())])
    with open(tmp_path / "c.jsonl", "w") as f:
        for i, c in zip(ids, cases, strict=True):
            f.write(json.dumps({"id": i, "q0": c.q0.tolist(), "goal": c.goal.tolist()}) + "\n\n")
    np.savez(
        tmp_path / "d.npz", q0=np.array([c.q0 for c in cases]), goal=np.array([c.goal for c in cases]), id=np.array(ids)
    )
    for name, expected_ids in (("a.csv", ids), ("b.csv", list(range(len(cases)))), ("c.jsonl", ids), ("d.npz", ids)):
        got = read_cases(tmp_path / name)
        assert [c.id for c in got] == expected_ids, name
        for g, c in zip(got, cases, strict=True):
            assert g.error is None
            np.testing.assert_array_equal(g.q0, c.q0)
            np.testing.assert_array_equal(np.reshape(g.goal, (4, 4)), c.goal)


def test_bad_rows_become_error_cases_with_their_line(tmp_path, cases):
    good = f'"{numbers(cases[0].q0)}","{numbers(cases[0].goal)}"'
    (tmp_path / "bad.csv").write_text(
        "q0,goal\n"
        f"{good}\n"
        f'"0.1 abc","{numbers(cases[0].goal)}"\n'
        f'"{numbers(cases[0].q0)}","1 2 3"\n'
        f"{good},extra\n"
        f'"","{numbers(cases[0].goal)}"\n'
    )
    got = read_cases(tmp_path / "bad.csv")
    assert [c.error is None for c in got] == [True, False, False, False, False]
    assert got[1].error == "line 3: q0 ['0.1', 'abc'] is not numbers"
    assert got[2].error.startswith("line 4: goal has 3 numbers")
    assert got[3].error == "line 5: 3 cells; the header has 2"
    assert got[4].error == "line 6: q0 is empty"
    (tmp_path / "bad.jsonl").write_text(
        json.dumps({"q0": cases[0].q0.tolist(), "goal": cases[0].goal.tolist()})
        + "\n{not json\n[1, 2]\n"
        + json.dumps({"id": "x", "q0": [1]})
        + "\n"
    )
    got = read_cases(tmp_path / "bad.jsonl")
    assert got[0].error is None and got[0].id == 0
    assert got[1].error.startswith("line 2: not JSON")
    assert got[2].error == "line 3: a JSON list, not an object"
    assert got[3].id == "x" and got[3].error == "line 4: no goal"


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("missing.csv", None, "cannot read cases file"),
        ("cases.txt", "q0,goal\n", "suffix '.txt'"),
        ("empty.csv", "# only a comment\n", "no header row"),
        ("cols.csv", "start,end\n1,2\n", r"has columns \['start', 'end'\]; expected q0 and goal"),
        ("latin.csv", b"q0,goal\n\xe9\n", "cannot read cases file"),
        ("none.jsonl", "\n\n", "holds no case"),
        ("bad.npz", b"not a zip", "cannot read cases file"),
    ],
)
def test_unreadable_cases_files(tmp_path, name, content, match):
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    with pytest.raises(PlanFileError, match=match):
        read_cases(path)


def test_npz_with_wrong_shapes_is_unreadable(tmp_path):
    np.savez(tmp_path / "s.npz", q0=np.zeros((3, 7)), goal=np.zeros((3, 5)))
    with pytest.raises(PlanFileError, match=r"goal \(3, 5\)"):
        read_cases(tmp_path / "s.npz")


# ------------------------------------------------------------------------------------ results folder


def check_table(batch, cases, serial, keep_paths=True):
    t = batch.table
    assert list(t["index"][: len(cases)]) == list(range(len(cases)))
    for k, (c, p) in enumerate(zip(cases, serial, strict=True)):
        assert t["id"][k] == str(c.id) and t["status"][k] == p.status
        assert t["iterations"][k] == len(p.path) - 1
        assert t["position_error"][k] == p.position_errors[-1]  # exact: floats are stored with repr
        assert t["rotation_error"][k] == p.rotation_errors[-1]
        assert t["elapsed"][k] > 0
        assert t["path_deviation"][k] == p.path_deviation
        left = p.extra.get("left_path_at")
        assert np.isnan(t["left_path_at"][k]) if left is None else t["left_path_at"][k] == left
        np.testing.assert_array_equal(t["q0"][k], c.q0)
        np.testing.assert_array_equal(t["goal"][k], c.goal)
        if keep_paths:
            np.testing.assert_array_equal(batch.path(k), p.path)
    if keep_paths:
        assert {k: v.shape for k, v in batch.iter_paths()} == {k: p.path.shape for k, p in enumerate(serial)}


def test_a_batch_folder_holds_the_plans(tmp_path, baxter_left, cases, serial):
    run = run_batch(baxter_left, cases, tmp_path / "out", cases_source={"test": 1}, keep_paths=True, progress=False)
    assert run.summary.cases == len(cases) and run.done_before == 0
    batch = load_batch(tmp_path / "out")
    assert batch.complete and len(batch) == len(cases)
    check_table(batch, cases, serial)
    assert batch.manifest["robot"]["example"] == "baxter" and batch.manifest["cases"] == {"test": 1}
    assert batch.position_of("3") == 3
    pq = pytest.importorskip("pyarrow.parquet")
    table = pq.read_table(tmp_path / "out" / "results.parquet").to_pydict()
    assert table["id"] == [str(c.id) for c in cases]
    assert table["position_error"] == [p.position_errors[-1] for p in serial]
    assert table["q0"] == [c.q0.tolist() for c in cases]
    # results.csv is itself a cases file
    again = read_cases(tmp_path / "out" / "results.csv")
    for g, c in zip(again, cases, strict=True):
        np.testing.assert_array_equal(g.q0, c.q0)
        np.testing.assert_array_equal(np.reshape(g.goal, (4, 4)), c.goal)


def test_without_paths_and_with_error_rows(tmp_path, baxter_left, cases, serial):
    given = [*cases[:3], Case("bad", [0.0] * 3, cases[0].goal)]
    run_batch(baxter_left, given, tmp_path / "out", progress=False)
    batch = load_batch(tmp_path / "out")
    assert len(batch) == 4
    check_table(batch, cases[:3], serial[:3], keep_paths=False)
    row = batch.row(3)
    assert row["status"] == "error" and row["error"].startswith("InvalidConfigurationError")
    assert np.isnan(row["iterations"]) and row["paths_file"] == ""
    with pytest.raises(BatchError, match="has no stored path"):
        batch.path(0)
    assert not (tmp_path / "out" / "paths").exists()


def _manifest(robot, cases, keep_paths=True, **options):
    return batch_manifest(robot, options, {"n": len(cases)}, len(cases), keep_paths)


def test_resume_after_a_torn_row_and_an_orphan_part(tmp_path, baxter_left, cases, serial):
    folder = tmp_path / "out"
    with BatchWriter.open(folder, _manifest(baxter_left, cases), flush_seconds=0.0) as writer:
        for k, result in enumerate(plan_many(baxter_left, cases[:4], progress=False)):
            writer.add(k, cases[k], result)
    # what a kill leaves: a part file no row names, a temporary file, half a row
    parts = sorted((folder / "paths").glob("part-*.npz"))
    assert len(parts) == 4
    orphan = folder / "paths" / "part-000009.npz"
    orphan.write_bytes(parts[0].read_bytes())
    (folder / "paths" / ".part-000010.npz.123.tmp").write_bytes(b"partial")
    with open(folder / "results.csv", "a") as f:
        f.write("4,4,converged,17,0.0")
    assert len(load_batch(folder)) == 4  # the torn row is not read
    with pytest.raises(BatchError, match="already holds a batch .4 cases done.; pass --resume"):
        run_batch(baxter_left, cases, folder, cases_source={"n": len(cases)}, keep_paths=True, progress=False)
    run = run_batch(
        baxter_left, cases, folder, cases_source={"n": len(cases)}, resume=True, keep_paths=True, progress=False
    )
    assert run.done_before == 4 and run.summary.cases == len(cases) - 4
    assert not orphan.exists() and not list((folder / "paths").glob(".*.tmp"))
    indices = [line.split(",")[0] for line in (folder / "results.csv").read_text().splitlines()[1:]]
    assert indices == [str(k) for k in range(len(cases))]  # each case once, none missing
    check_table(load_batch(folder), cases, serial)


def test_resume_refuses_another_batch(tmp_path, baxter_left, panda, cases):
    folder = tmp_path / "out"
    run_batch(baxter_left, cases[:2], folder, cases_source={"n": 2}, keep_paths=True, progress=False)
    for robot, options, keep, match in (
        (baxter_left, {"max_joint_step": 0.1}, True, re.escape('options: recorded {}, now {"max_joint_step": 0.1}')),
        (baxter_left, {}, False, "keep_paths: recorded true, now false"),
        (panda, {}, True, "robot: recorded"),
    ):
        with pytest.raises(BatchError, match=match):
            run_batch(
                robot,
                random_cases(robot, 2, 0, accept=collision_free(robot)) if robot is panda else cases[:2],
                folder,
                cases_source={"n": 2},
                resume=True,
                keep_paths=keep,
                progress=False,
                **options,
            )
    with pytest.raises(BatchError, match="cases: recorded"):
        run_batch(baxter_left, cases[:2], folder, cases_source={"n": 3}, resume=True, keep_paths=True, progress=False)


def test_folders_that_cannot_take_a_batch(tmp_path, baxter_left, cases):
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(BatchError, match="not empty and holds no batch manifest .notes.txt."):
        BatchWriter.open(tmp_path / "busy", _manifest(baxter_left, cases))
    (tmp_path / "file").write_text("")
    with pytest.raises(PlanFileError, match="is a file"):
        BatchWriter.open(tmp_path / "file", _manifest(baxter_left, cases))
    with BatchWriter.open(tmp_path / "out", _manifest(baxter_left, cases)):
        with pytest.raises(BatchError, match="in use by another running batch"):
            BatchWriter.open(tmp_path / "out", _manifest(baxter_left, cases), resume=True)
    with pytest.raises(PlanFileError, match="not a batch manifest"):
        (tmp_path / "fake").mkdir()
        (tmp_path / "fake" / "manifest.json").write_text("{}")
        load_batch(tmp_path / "fake")


def test_cases_fingerprint_follows_the_content(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text("q0,goal\n")
    b.write_text("q0,goal\n")
    assert cases_fingerprint(a) == cases_fingerprint(b)
    b.write_text("q0,goal\n\n")
    assert cases_fingerprint(a) != cases_fingerprint(b)


def test_manifest_records_dataclass_options_by_value(baxter_left):
    @dataclasses.dataclass(frozen=True)
    class Sphere:  # stands for a scene object: a dataclass of numbers and arrays
        center: np.ndarray
        radius: float

    def manifest(sphere):
        return batch_manifest(baxter_left, {"scene": sphere}, {}, 1, False)["options"]["scene"]

    a, b = manifest(Sphere(np.array([0.5, 0.0, 0.2]), 0.1)), manifest(Sphere(np.array([0.5, 0.0, 0.2]), 0.1))
    assert a == b and json.loads(json.dumps(a)) == a
    assert a["radius"] == 0.1 and a["center"]["__ndarray__"] == [0.5, 0.0, 0.2]
    assert manifest(Sphere(np.array([0.5, 0.0, 0.3]), 0.1)) != a
