"""The batch scripts run end to end: the reachability map and the batch benchmark (smoke runs).

Reference for the map: every goal of the grid planned here directly with ``planner.plan``, and
classified by the rule the script documents.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from planner import plan

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def test_reachability_map_classes_match_direct_plans(tmp_path, baxter_left):
    out, doc_path = tmp_path / "map.png", tmp_path / "map.json"
    proc = subprocess.run(
        [
            sys.executable,
            str(SCRIPTS / "reachability.py"),
            "--spacing",
            "0.3",
            "--extent",
            "0.3",
            "--workers",
            "1",
            "--out",
            str(out),
            "--json",
            str(doc_path),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads(doc_path.read_text())
    q0, start, tol = np.array(doc["q0"]), np.array(doc["start"]), doc["path_tolerance"]
    np.testing.assert_allclose(start, baxter_left.fk(q0), atol=1e-12)
    offsets = np.array(doc["offsets"])
    assert len(offsets) == 27 and set(np.round(offsets.ravel(), 9)) == {-0.3, 0.0, 0.3}
    for offset, cls, status in zip(offsets, doc["classes"], doc["statuses"], strict=True):
        goal = start.copy()
        goal[:3, 3] += offset
        p = plan(baxter_left, q0, goal, path_tolerance=tol)
        assert status == p.status
        if not p.converged:
            assert cls == "not reached"
        elif p.extra.get("left_path_at") is not None or p.path_deviation > tol:
            assert cls == "reconfigured"
        else:
            assert cls == "screw path"
    counts = {c: doc["classes"].count(c) for c in ("screw path", "reconfigured", "not reached")}
    for cls, n in counts.items():
        assert f"{cls:<14}{n:>7}" in proc.stdout


def test_batch_benchmark_help():
    proc = subprocess.run(
        [sys.executable, str(SCRIPTS / "benchmark_batch.py"), "--help"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0 and "--memory-cases" in proc.stdout
