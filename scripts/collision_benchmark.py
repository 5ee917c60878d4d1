#!/usr/bin/env python3
"""Cost and statistics of the collision model (issue 9): build time, query cost, self-collision.

Four tables, from one run:

1. **Build** — per example robot: time to build the collision model from the URDF + SRDF
   (``planner.collision.build_collision_model``, median of ``--repeats`` fresh builds; for a
   robot whose SRDF disables nothing this includes computing the disabled pairs), the number
   of geometries, of candidate pairs (geometries on different joints) and of pairs checked.
2. **One configuration** — per arm, in *typical planning states*: the configurations of
   default-planner paths for issue 5's random cases (q_start, q_goal uniform inside the limits
   shrunk by 5 %, goal FK(q_goal)). µs per call (median) of ``fk_jacobian`` (the unit),
   ``collisions``, ``clearance``, ``distances`` over all pairs and over the pairs within 5 cm
   (every checked pair involves the planned arm: pairs of fixed bodies are not checked).
   Baxter is also measured with a tabletop scene.
3. **motion_clearance** (margin 1 cm) called along each of those paths' consecutive
   configurations in order, as the planner would (a new checker per path): µs per call, mean
   distance queries per call, the share of calls answered from the cache alone. Each cost's
   ratio to one ``fk_jacobian`` is measured in the same run.
4. **Self-collision** — per arm, ``--samples`` uniform configurations inside the limits shrunk
   by 5 %: the share in self-collision (SRDF pairs removed), the most frequent pairs, and
   percentiles of the smallest self-distance of the collision-free ones.

Query times are CPU time of the thread (``time.thread_time``), which other processes on a
shared machine inflate less than wall time; build times are wall time. Timings depend on the
machine's load; the same-run ratios are the comparable figures.
Run ``python scripts/collision_benchmark.py --help``.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence

import numpy as np
import pinocchio as pin

from planner import Robot, Scene, plan
from planner.collision import build_collision_model

BUILD_ROBOTS = ("baxter", "panda", "ur5", "kinova", "xarm7", "z1")
QUERY_ROBOTS = ("baxter", "panda", "ur5")
MARGIN = 0.01  # m, for motion_clearance
NEAR = 0.05  # m, "near pairs" for distances


def tabletop() -> Scene:
    """A table below Baxter's left-arm workspace and a few objects on and above it (base frame, m)."""
    scene = Scene().add_box("table", [0.9, 1.4, 0.04], [0.85, 0.2, -0.32, 1, 0, 0, 0])
    scene.add_box("crate", [0.2, 0.3, 0.2], [0.75, 0.55, -0.2, 1, 0, 0, 0])
    scene.add_sphere("ball", 0.07, [0.7, 0.2, -0.23])
    scene.add_cylinder("bottle", 0.04, 0.25, [0.95, 0.35, -0.175, 1, 0, 0, 0])
    return scene


def median_us(fn: Callable[[np.ndarray], object], configs: Sequence[np.ndarray], repeats: int = 3) -> float:
    """Median over configurations of the best of ``repeats`` timings of ``fn(q)``, µs."""
    out = []
    for q in configs:
        best = np.inf
        for _ in range(repeats):
            t = time.thread_time()
            fn(q)
            best = min(best, time.thread_time() - t)
        out.append(best)
    return 1e6 * float(np.median(out))


def build_table(names: Sequence[str], repeats: int) -> list[tuple]:
    rows = []
    for name in names:
        robot = Robot.from_example(name)
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            model = build_collision_model(robot)
            times.append(time.perf_counter() - t)
        srdf = robot.srdf_path.name if robot.srdf_path else "-"
        rows.append(
            (
                name,
                model.n_geometries,
                model.candidate_pairs,
                model.n_pairs,
                model.source,
                srdf,
                1e3 * statistics.median(times),
            )
        )
    return rows


def planning_paths(robot: Robot, cases: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    paths = []
    for _ in range(cases):
        q0 = robot.random_configuration(rng, 0.05)
        goal = robot.fk(robot.random_configuration(rng, 0.05))
        paths.append(plan(robot, q0, goal).path)
    return paths


def query_rows(robot: Robot, paths: list[np.ndarray], scene: Scene | None, label: str) -> dict[str, float]:
    model = robot.collision_model
    checker = model.checker(scene)
    configs = [q for path in paths for q in path[:: max(1, len(path) // 10)]]
    fkj = median_us(robot.fk_jacobian, configs)
    out = {"label": label, "pairs": checker.n_pairs, "fk_jacobian": fkj}
    out["collisions"] = median_us(checker.collisions, configs)
    out["clearance"] = median_us(checker.clearance, configs)
    out["distances_all"] = median_us(checker.distances, configs)
    near_counts = []

    def near(q: np.ndarray) -> None:
        checker.distances(q, near_pairs[q.tobytes()])

    near_pairs = {}
    for q in configs:
        d = checker.distances(q).distance
        near_pairs[q.tobytes()] = np.flatnonzero(d < NEAR)
        near_counts.append(near_pairs[q.tobytes()].size)
    out["distances_near"] = median_us(near, configs)
    out["near_pairs"] = float(np.median(near_counts))
    # motion_clearance along each path, in order, a fresh checker per path
    times, queries, clear = [], [], []
    for path in paths:
        checker = model.checker(scene)
        for qa, qb in zip(path[:-1], path[1:]):
            t = time.thread_time()
            check = checker.motion_clearance(qa, qb, MARGIN)
            times.append(time.thread_time() - t)
            queries.append(check.queries)
            clear.append(check.clear)
    times, queries, clear = 1e6 * np.array(times), np.array(queries), np.array(clear)
    out["motion_calls"] = len(times)
    out["motion_median"] = float(np.median(times))
    out["motion_clear_median"] = float(np.median(times[clear])) if clear.any() else np.nan
    out["motion_mean"] = float(np.mean(times))
    out["motion_queries"] = float(np.mean(queries))
    out["motion_cache_only"] = float(np.mean(queries == 0))
    out["motion_not_clear"] = float(np.mean(~clear))
    return out


def self_collision_stats(robot: Robot, samples: int, seed: int) -> dict[str, object]:
    rng = np.random.default_rng(seed)
    checker = robot.collision_model.checker()
    colliding, clear, pairs = 0, [], Counter()
    for _ in range(samples):
        q = robot.random_configuration(rng, 0.05)
        hits = checker.collisions(q)
        if hits:
            colliding += 1
            pairs.update(hits)
        else:
            clear.append(checker.clearance(q)[0])
    clear = np.array(clear)
    return {
        "colliding": colliding / samples,
        "top": pairs.most_common(3),
        "percentiles": np.percentile(clear, [1, 5, 10, 25, 50]) if clear.size else np.full(5, np.nan),
        "below": [float(np.mean(clear < x)) if clear.size else np.nan for x in (0.01, 0.02, 0.05)],
        "free": clear.size,
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    parser.add_argument("--cases", type=int, help="planner cases per arm for the query costs (20; --quick 3)")
    parser.add_argument("--samples", type=int, help="configurations per arm for self-collision (2000; --quick 200)")
    parser.add_argument("--repeats", type=int, help="fresh builds per robot (3; --quick 1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="a smoke run: 3 cases, 200 samples, 1 build")
    parser.add_argument("--build-robots", default=",".join(BUILD_ROBOTS), help="robots of the build table")
    parser.add_argument("--query-robots", default=",".join(QUERY_ROBOTS), help="arms of the query tables")
    args = parser.parse_args(argv)
    for key, full, quick in (("cases", 20, 3), ("samples", 2000, 200), ("repeats", 3, 1)):
        if getattr(args, key) is None:
            setattr(args, key, quick if args.quick else full)
    print(f"# {platform.machine()} {platform.python_version()} pinocchio {pin.__version__}; timings are noisy")

    print("\n## Build (ms: median of fresh builds)\n")
    print(f"{'robot':8} {'geoms':>5} {'cand.':>6} {'pairs':>6} {'source':>9} {'srdf':>26} {'ms':>8}")
    for name, g, c, p, source, srdf, ms in build_table(args.build_robots.split(","), args.repeats):
        print(f"{name:8} {g:5d} {c:6d} {p:6d} {source:>9} {srdf:>26} {ms:8.1f}")

    rows = []
    for name in args.query_robots.split(","):
        robot = Robot.from_example(name)
        paths = planning_paths(robot, args.cases, args.seed)
        variants = [(None, name)] + ([(tabletop(), "baxter+tabletop")] if name == "baxter" else [])
        rows += [query_rows(robot, paths, scene, label) for scene, label in variants]

    print("\n## One configuration (CPU µs, median over planning states; x = ratio to one fk_jacobian)\n")
    columns = [
        ("collisions", "collisions"),
        ("clearance", "clearance"),
        ("distances_all", "distances all"),
        ("distances_near", "distances <5cm"),
    ]
    print(
        f"{'arm':16} {'pairs':>5} {'FK+J':>6}"
        + "".join(f" {title:>14} {'x':>5}" for _, title in columns)
        + f" {'pairs <5cm':>10}"
    )
    for r in rows:
        f = r["fk_jacobian"]
        cells = "".join(f" {r[key]:14.1f} {r[key] / f:5.1f}" for key, _ in columns)
        print(f"{r['label']:16} {r['pairs']:5d} {f:6.1f}{cells} {r['near_pairs']:10.0f}")

    print(f"\n## motion_clearance along planner paths, in order (margin {MARGIN} m; CPU µs; x = / fk_jacobian)\n")
    print(
        f"{'arm':16} {'calls':>6} {'median':>8} {'x':>5} {'clear calls':>11} {'x':>5} {'mean':>8} "
        f"{'queries':>7} {'cache only':>10} {'not clear':>9}"
    )
    for r in rows:
        f = r["fk_jacobian"]
        print(
            f"{r['label']:16} {r['motion_calls']:6d} {r['motion_median']:8.1f} {r['motion_median'] / f:5.1f} "
            f"{r['motion_clear_median']:11.1f} {r['motion_clear_median'] / f:5.1f} {r['motion_mean']:8.1f} "
            f"{r['motion_queries']:7.1f} {100 * r['motion_cache_only']:9.1f}% {100 * r['motion_not_clear']:8.1f}%"
        )
    print("  (clear calls: median of the calls certified clear; queries: mean coal distance computations per call;")
    print("   cache only: calls answered from cached distances alone; not clear: calls whose segment comes")
    print("   closer than the margin — the planner does not avoid collisions yet, so some of its steps do)")

    print(f"\n## Self-collision of uniform configurations (limits shrunk 5 %, {args.samples} samples)\n")
    print(
        f"{'arm':8} {'colliding':>9}  {'smallest self-distance of the free ones, mm: p1 p5 p10 p25 p50':>64}  "
        f"{'<1cm':>5} {'<2cm':>5} {'<5cm':>5}"
    )
    tops = []
    for name in args.query_robots.split(","):
        s = self_collision_stats(Robot.from_example(name), args.samples, args.seed)
        pct = " ".join(f"{1e3 * v:7.1f}" for v in s["percentiles"])
        below = " ".join(f"{100 * v:4.1f}%" for v in s["below"])
        print(f"{name:8} {100 * s['colliding']:8.1f}%  {pct:>64}  {below}")
        tops.append((name, s["top"]))
    for name, top in tops:
        print(f"  {name} most frequent: " + "; ".join(f"{a}–{b} ({n})" for (a, b), n in top))
    return 0


if __name__ == "__main__":
    sys.exit(main())
