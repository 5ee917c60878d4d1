#!/usr/bin/env python3
"""Reachability map: which goals around Baxter's left arm the planner reaches along the screw path.

From one start configuration, the goal poses are the start tip pose moved to the points of a
cubic grid around it (same orientation: each screw path is a straight line of the tip). Every
goal is planned with :func:`planner.batch.plan_many` (on a local Dask cluster with
``--workers`` > 1) and put in one of four classes:

* ``screw path`` — reached, and the tip stayed within ``path_tolerance`` of the screw path;
* ``reconfigured`` — reached, but the plan left the screw path to reconfigure the arm
  (``plan.extra["left_path_at"]`` is not None, or ``path_deviation`` > ``path_tolerance``);
* ``not reached`` — the plan ended with another status (out of reach, joint limits, ...);
* ``error`` — the case raised.

The figure (PNG) has a 3D scatter of the grid and the three slices through the start; the
printed summary gives the counts per class, per distance from the start, and the run time.
Needs the ``[plot]`` extra (matplotlib) and, for ``--workers`` > 1, ``[batch]`` (Dask).

Run ``python scripts/reachability.py --help``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import platform
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from planner.batch import CaseResult, plan_many
from planner.plan import PlanOptions
from planner.robot import Robot

#: Baxter's left arm "untucked" pose (elbow bent, gripper in front of the robot), rad.
UNTUCKED = (-0.08, -1.0, -1.19, 1.94, 0.67, 1.03, -0.5)
CLASSES = ("screw path", "reconfigured", "not reached", "error")
COLORS = {"screw path": "tab:green", "reconfigured": "tab:orange", "not reached": "tab:gray", "error": "tab:red"}


def goal_grid(start: np.ndarray, extent: float, spacing: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """Offsets (k, 3) of a cubic grid of half-width ``extent`` (m) and the goals: ``start`` moved by each."""
    steps = int(round(extent / spacing))
    axis = spacing * np.arange(-steps, steps + 1)
    offsets = np.array(list(itertools.product(axis, axis, axis)))
    goals = []
    for d in offsets:
        goal = start.copy()
        goal[:3, 3] += d
        goals.append(goal)
    return offsets, goals


def classify(result: CaseResult, path_tolerance: float) -> str:
    """The class of one result (see the module docstring)."""
    p = result.plan
    if p is None:
        return "error"
    if not p.converged:
        return "not reached"
    if p.extra.get("left_path_at") is not None or p.path_deviation > path_tolerance:
        return "reconfigured"
    return "screw path"


def summary_lines(offsets: np.ndarray, classes: list[str], spacing: float) -> list[str]:
    """Counts per class, overall and per shell of distance from the start."""
    counts = Counter(classes)
    lines = [f"{'class':<14}{'goals':>7}{'share':>8}"]
    lines += [f"{c:<14}{counts[c]:>7}{100 * counts[c] / len(classes):>7.1f}%" for c in CLASSES]
    lines.append("")
    lines.append(f"{'distance m':<14}{'goals':>7}" + "".join(f"{c:>14}" for c in CLASSES))
    distance = np.linalg.norm(offsets, axis=1)
    edges = np.arange(0.0, distance.max() + spacing, spacing)
    for lo, hi in itertools.pairwise(edges):
        inside = [c for c, d in zip(classes, distance, strict=True) if lo <= d < hi]
        if inside:
            shell = Counter(inside)
            lines.append(
                f"{f'{lo:.2f}-{hi:.2f}':<14}{len(inside):>7}"
                + "".join(f"{100 * shell[c] / len(inside):>13.1f}%" for c in CLASSES)
            )
    return lines


def draw(offsets: np.ndarray, classes: list[str], start: np.ndarray, out: Path, title: str) -> None:
    """3D scatter of the grid and its three slices through the start, coloured by class; PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = offsets + start[:3, 3]
    labels = np.array(classes)
    fig = plt.figure(figsize=(12, 10))
    ax = fig.add_subplot(2, 2, 1, projection="3d")
    for c in CLASSES:
        sel = labels == c
        if sel.any():
            ax.scatter(*points[sel].T, s=12, c=COLORS[c], label=f"{c} ({sel.sum()})", depthshade=True)
    ax.scatter(*start[:3, 3], s=80, c="k", marker="*", label="start tip")
    ax.scatter(0, 0, 0, s=60, c="tab:blue", marker="s", label="base frame")
    ax.set_xlabel("x m")
    ax.set_ylabel("y m")
    ax.set_zlabel("z m")
    ax.legend(loc="upper left", fontsize=8)
    for k, (i, j, fixed) in enumerate(((0, 1, 2), (0, 2, 1), (1, 2, 0)), start=2):
        ax2 = fig.add_subplot(2, 2, k)
        on_slice = np.isclose(offsets[:, fixed], 0.0)
        for c in CLASSES:
            sel = on_slice & (labels == c)
            if sel.any():
                ax2.scatter(points[sel, i], points[sel, j], s=40, c=COLORS[c], marker="s", label=c)
        ax2.scatter(start[i, 3], start[j, 3], s=120, c="k", marker="*")
        names = "xyz"
        ax2.set_xlabel(f"{names[i]} m")
        ax2.set_ylabel(f"{names[j]} m")
        ax2.set_title(f"slice {names[fixed]} = {start[fixed, 3]:.3f} m (through the start)", fontsize=9)
        ax2.set_aspect("equal")
        ax2.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--robot", default="baxter", help="example robot (default baxter: its left arm)")
    p.add_argument("--tip", default=None, help="tip frame (default: the example's)")
    p.add_argument("--q0", default=",".join(map(str, UNTUCKED)), help="start configuration, rad (default: untucked)")
    p.add_argument("--extent", type=float, default=0.6, help="half-width of the grid around the start tip, m (0.6)")
    p.add_argument("--spacing", type=float, default=0.2, help="grid spacing, m (0.2: 7 x 7 x 7 = 343 goals)")
    p.add_argument("--workers", type=int, default=2, help="Dask worker processes (1: in this process; default 2)")
    p.add_argument("--path-tolerance", type=float, default=PlanOptions().path_tolerance, help="m (planner default)")
    p.add_argument("--max-goals", type=int, default=5000, help="refuse grids larger than this (a bound on run time)")
    p.add_argument("--out", default="reachability.png", help="PNG file to write (default reachability.png)")
    p.add_argument("--json", metavar="PATH", help="also write the goals, classes and statuses as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if not (args.spacing > 0 and args.extent >= 0):
        p.error("--spacing must be > 0 and --extent >= 0 (m)")
    if args.workers < 1:
        p.error("--workers must be >= 1")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    robot = Robot.from_example(args.robot, tip=args.tip)
    q0 = robot.check_configuration([float(v) for v in args.q0.split(",")])
    start = robot.fk(q0)
    offsets, goals = goal_grid(start, args.extent, args.spacing)
    if len(goals) > args.max_goals:
        print(
            f"{len(goals)} goals > --max-goals {args.max_goals}: raise the spacing or lower the extent", file=sys.stderr
        )
        return 2
    print(f"robot {robot.name} tip {robot.tip}; start q0 = {np.round(q0, 4).tolist()} rad")
    print(
        f"start tip at {np.round(start[:3, 3], 4).tolist()} m; {len(goals)} goals on a {args.spacing:g} m grid "
        f"of half-width {args.extent:g} m, start orientation; {args.workers} worker(s)"
    )
    started = time.perf_counter()
    results = list(
        plan_many(
            robot,
            [(q0, goal) for goal in goals],
            workers=args.workers,
            keep_paths=False,
            progress=not args.quiet,
            path_tolerance=args.path_tolerance,
        )
    )
    wall = time.perf_counter() - started
    classes = [classify(r, args.path_tolerance) for r in results]
    print()
    print("\n".join(summary_lines(offsets, classes, args.spacing)))
    statuses = Counter(r.status for r in results if r.status not in ("converged",))
    print(f"\nstatuses of the goals not reached: {dict(statuses) or 'none'}")
    times = [r.plan.elapsed for r in results if r.plan is not None]
    print(
        f"wall time {wall:.1f} s ({len(results) / wall:.1f} plans/s, cluster start included); median plan "
        f"{1e3 * np.median(times):.1f} ms; {platform.machine()}, {platform.python_version()}"
    )
    title = (
        f"{robot.name} {robot.tip}: goals reached along the screw path from q0 = {np.round(q0, 2).tolist()} "
        f"(grid {args.spacing:g} m, start orientation)"
    )
    draw(offsets, classes, start, Path(args.out), title)
    print(f"figure written to {args.out}")
    if args.json:
        doc = {
            "q0": q0.tolist(),
            "start": start.tolist(),
            "path_tolerance": args.path_tolerance,
            "offsets": offsets.tolist(),
            "classes": classes,
            "statuses": [r.status for r in results],
        }
        Path(args.json).write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
