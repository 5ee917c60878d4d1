"""Rerun the report's Section 4 experiments on Baxter's URDF left arm.

The report (reference/report.md, Section 4) starts from Θ(0) = π/3 for all seven joints and
plans to two goals given in its own base frame, with its own link lengths (Figure 2, not in
the text). On the URDF:

* orientations are compared in the report's convention, R_report = R_urdf · R_urdf(0)ᵀ
  (its tool frame has identity orientation at Θ = 0), which reproduces the printed FK(π/3)
  rotation to all four decimals;
* positions cannot be reproduced (other frame origin and link lengths). The report's base
  frame has the URDF base's axes (its joint axes match the URDF's in that frame), so each
  target keeps the report's orientation, R = R_goal,report · R_urdf(0), and its displacement
  from the start, p = p_start + (p_goal,report − p_start,report). Those targets are out of the
  URDF arm's reach, so the goal is FK(q*) for the inverse-kinematics solution q* inside the
  limits nearest to the target (seeded restarts); the script prints how far it moved;
* case 2's Θ(0) and start pose are not reproducible from the text (its printed start has no
  Θ), so case 2 also starts at Θ(0) = π/3, with case 2's goal orientation and displacement.

Each case is run with the report's rule (``mode="report"``, τ = 0.5, β = 0.1, 0.01 m; J₁ in
its spatial form), with the rule exactly as printed (``printed_j1=True``), and with the
default planner (which needs a start inside the limits: π/3 is 2e-4 rad past left_s1's upper
limit, so it starts from the clipped Θ(0)).

Run: ``python scripts/report_cases.py [--json out.json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile

import numpy as np

from planner import Robot
from planner.ik import solve_ik
from planner.plan import plan

#: The report's printed matrices (Section 4.1).
REPORT_FK_PI3 = np.array(
    [
        [-0.4881, -0.8727, -0.0163, -0.0068],
        [-0.1422, 0.0979, -0.9850, 1.2868],
        [0.8611, -0.4784, -0.1719, 0.0528],
        [0, 0, 0, 1],
    ]
)
REPORT_GOAL_1 = np.array([[0.7071, 0, 0.7071, 0.25], [0, 1, 0, 0.8044], [-0.7071, 0, 0.7071, 0.7297], [0, 0, 0, 1]])
REPORT_START_2 = np.array(
    [
        [-0.5403, -0.8080, -0.2350, -0.5977],
        [-0.2791, 0.4355, -0.8558, 0.6037],
        [0.7939, -0.3968, -0.4608, -0.2519],
        [0, 0, 0, 1],
    ]
)
REPORT_GOAL_2 = np.array([[1, 0, 0, 0], [0, 1, 0, -0.2096], [0, 0, 1, 0.2499], [0, 0, 0, 1]])


def _orthonormal(R: np.ndarray) -> np.ndarray:
    """Nearest rotation to a 4-decimal printed matrix (SVD projection)."""
    U, _, Vt = np.linalg.svd(R)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def to_urdf(
    report_pose: np.ndarray, R0: np.ndarray, p_start_urdf: np.ndarray, p_start_report: np.ndarray
) -> np.ndarray:
    """Map a report pose to the URDF: R = R_report · R0, p = p_start_urdf + (p − p_start_report)."""
    T = np.eye(4)
    T[:3, :3] = _orthonormal(report_pose[:3, :3]) @ R0
    T[:3, 3] = p_start_urdf + (report_pose[:3, 3] - p_start_report)
    return T


def reachable_goal(robot: Robot, goal_report, start_report, g0, R0) -> tuple[np.ndarray, dict]:
    """The report's goal mapped to the URDF, then moved to the nearest pose the arm reaches.

    The mapped target keeps the report's orientation and displacement from the start; the
    goal is FK(q*) for the best inverse-kinematics solution q* inside the limits (seeded
    restarts), so it is reachable. Returns the goal and how far it is from the target.
    """
    target = np.eye(4)
    target[:3, :3] = _orthonormal(goal_report[:3, :3]) @ R0
    target[:3, 3] = g0[:3, 3] + (goal_report[:3, 3] - start_report[:3, 3])
    rng = np.random.default_rng(0)
    seeds = [robot.random_configuration(rng, 0.05) for _ in range(40)]
    ik = solve_ik(robot, target, seeds)
    goal = robot.fk(ik.q)
    return goal, {
        "target": target.tolist(),
        "position_offset_m": ik.position_error,
        "rotation_offset_rad": ik.rotation_error,
    }


def run_cases() -> dict:
    """Plan both cases with each rule; return the results as plain values."""
    robot = Robot.from_example("baxter", tip="left_gripper")
    R0 = robot.fk(np.zeros(7))[:3, :3]
    theta0 = np.full(7, np.pi / 3)
    g0 = robot.fk(theta0)
    fk_rotation_report_convention = g0[:3, :3] @ R0.T
    out: dict = {
        "fk_pi3_rotation_report_convention": fk_rotation_report_convention.tolist(),
        "fk_pi3_rotation_max_difference": float(np.abs(fk_rotation_report_convention - REPORT_FK_PI3[:3, :3]).max()),
        "fk_pi3_position_urdf": g0[:3, 3].tolist(),
        "fk_pi3_position_report": REPORT_FK_PI3[:3, 3].tolist(),
        "cases": [],
    }
    checker = robot.collision_model.checker()  # self-collision, as the planner checks it (SRDF pairs removed)
    cases = []
    for name, start_report, goal_report in (
        ("case 1", REPORT_FK_PI3, REPORT_GOAL_1),
        ("case 2", REPORT_START_2, REPORT_GOAL_2),
    ):
        goal, offset = reachable_goal(robot, goal_report, start_report, g0, R0)
        out.setdefault("goal_offsets", {})[name] = offset
        cases.append((name, theta0, goal))
    for name, q0, goal in cases:
        runs = {
            "report rule (spatial J1)": dict(mode="report"),
            "report rule as printed (body J1)": dict(mode="report", printed_j1=True),
            "default planner": dict(mode="default"),
            "default planner, collision-aware": dict(mode="default", self_collision=True),
        }
        for label, kwargs in runs.items():
            start = np.clip(q0, robot.lower, robot.upper) if kwargs["mode"] == "default" else q0
            # The report's experiments are kinematic: planned without collision checks, then checked.
            result = plan(robot, start, goal, **{"self_collision": False, **kwargs})
            obtained = robot.fk(result.q_final)
            motions = zip(result.path[:-1], result.path[1:])
            hit = next((c for a, b in motions if not (c := checker.motion_clearance(a, b)).clear), None)
            out["cases"].append(
                {
                    "case": name,
                    "rule": label,
                    "q0": start.tolist(),
                    "status": result.status,
                    "iterations": result.iterations,
                    "position_error_m": result.position_error,
                    "rotation_error": result.rotation_error,
                    "max_joint_step_rad": result.max_joint_step,
                    "within_limits": bool(
                        robot.within_limits(result.path.min(0)) and robot.within_limits(result.path.max(0))
                    ),
                    "path_deviation_m": result.path_deviation,
                    "self_collision": None if hit is None else list(hit.pair),
                    "desired": goal.tolist(),
                    "obtained": obtained.tolist(),
                    "desired_report_convention": _report_convention(goal, R0).tolist(),
                    "obtained_report_convention": _report_convention(obtained, R0).tolist(),
                }
            )
    return out


def _report_convention(T: np.ndarray, R0: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, :3] = T[:3, :3] @ R0.T
    return out


def _side_by_side(desired: np.ndarray, obtained: np.ndarray) -> str:
    rows = ["    desired (report convention)           obtained"]
    for a, b in zip(desired, obtained):
        rows.append("    " + " ".join(f"{x:8.4f}" for x in a) + "    " + " ".join(f"{x:8.4f}" for x in b))
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", help="write the results to this JSON file")
    args = parser.parse_args()
    results = run_cases()
    print("FK(π/3) rotation in the report's convention (R_urdf · R_urdf(0)ᵀ):")
    print(np.array2string(np.array(results["fk_pi3_rotation_report_convention"]), precision=4, suppress_small=True))
    print(f"largest difference from the report's printed rotation: {results['fk_pi3_rotation_max_difference']:.2e}")
    print(
        f"FK(π/3) position: URDF {np.round(results['fk_pi3_position_urdf'], 4)} m, "
        f"report {np.round(results['fk_pi3_position_report'], 4)} m (different frame and link lengths)"
    )
    for name, offset in results["goal_offsets"].items():
        print(
            f"{name}: the report's goal (its orientation, its displacement from the start) is out of reach; "
            f"the nearest reachable goal found is {offset['position_offset_m']:.3f} m and "
            f"{offset['rotation_offset_rad']:.3f} rad away from it"
        )
    for row in results["cases"]:
        print(
            f"\n{row['case']} — {row['rule']}: {row['status']} after {row['iterations']} iterations; "
            f"position error {row['position_error_m']:.4g} m, rotation error (eq. 9) {row['rotation_error']:.4g}, "
            f"largest joint step {row['max_joint_step_rad']:.3g} rad, within limits: {row['within_limits']}, "
            f"screw-path deviation {1e3 * row['path_deviation_m']:.1f} mm, "
            f"self-collision: {' and '.join(row['self_collision']) if row['self_collision'] else 'none'}"
        )
        if row["status"] == "converged":
            print(
                _side_by_side(np.array(row["desired_report_convention"]), np.array(row["obtained_report_convention"]))
            )
    if args.json:
        folder = os.path.dirname(os.path.abspath(args.json))
        with tempfile.NamedTemporaryFile("w", dir=folder, delete=False, suffix=".tmp") as tmp:
            json.dump(results, tmp, indent=2)
        os.replace(tmp.name, args.json)
        print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
