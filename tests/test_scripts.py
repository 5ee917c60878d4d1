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
    proc = _run(str(SCRIPTS / "benchmark.py"), "--arms", "ur5", "--cases", "3", "--methods", "default,default@0.1,pink",
                "--json", str(out), "--quiet")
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
            assert case["success"] == expected
        assert result["success_rate"] == pytest.approx(np.mean([c["success"] for c in result["per_case"]]))
    assert "pink median time / planner median time" in proc.stdout
    steps = {r["method"]: r["largest_joint_step"] for r in doc["results"]}
    assert steps["default"] <= 0.05 + 1e-12 and steps["default@0.1"] <= 0.1 + 1e-12
