#!/usr/bin/env python3
"""Benchmark of many plans at once: plans/s of a serial loop, plan_many and Dask; memory over a long batch.

Every method plans the same cases (issue 5's protocol, :func:`planner.batch.random_cases`: q_start
and q_goal uniform inside the limits shrunk by 5 %, goal FK(q_goal)), with the planner's
default options, and keeps the whole plans (paths included):

* ``serial loop`` — ``[plan(robot, q0, goal) for ...]``, the reference;
* ``plan_many(workers=1)`` — in this process (target: within 10 % of the loop);
* ``stdlib pool of 2`` — ``multiprocessing.Pool(2)``, the robot sent once per process, chunks of
  20: what two processes give without Dask;
* ``Dask 1 worker, chunk 1`` / ``chunk 20`` and ``Dask 2 workers, chunk 20`` — ``plan_many`` on
  a ``LocalCluster`` of single-threaded worker processes, started before the timed call and
  closed after it (target: 2 workers ≥ 1.6× one);
* ``plan_many(workers=2), start included`` — the whole call, the cluster's start and stop included.

Rates are medians over ``--repeats`` rounds; in each round the methods run one after the other
on the same cases, so slow drifts of a shared machine hit them alike, and no cluster is alive
while the in-process methods run. Every process loads the compiled kernels before it is timed
(:func:`warm_kernels`: the steady state of a long batch), except in the last method. Then ``--memory-cases``
cases (default 10,000) go through ``plan_many`` on the 2-worker cluster into a results folder
with paths (:func:`planner.batch_files.run_batch`'s writer), and the resident memory (RSS) of
the driver and of each worker is printed every tenth of the way: flat means the window of
chunks in flight bounds it.

Run ``python scripts/benchmark_batch.py --help`` (``--quick`` for a short smoke run).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import multiprocessing
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import psutil

from planner.batch import Case, collision_free, plan_many, random_cases
from planner.batch_files import BatchWriter, batch_manifest
from planner.plan import plan
from planner.robot import Robot

_POOL_ROBOT: Any = None


def warm_kernels() -> str:
    """Load the planner's compiled kernels in this process now, if numba is installed; which ones plan.

    A long batch's processes switch to them after their first second of planning
    (``planner.accel``'s ``auto``); the rates below are those of that steady state, in every
    process alike, and only the last method (the whole ``plan_many(workers=2)`` call) includes
    the processes' start and that warm-up.
    """
    from planner import accel
    from planner.errors import MissingExtraError

    try:
        accel.warmup()
    except MissingExtraError:
        return "numpy"
    return accel.for_plan().name


def _pool_init(robot: Robot) -> None:
    global _POOL_ROBOT
    _POOL_ROBOT = robot
    warm_kernels()


def _pool_plan(case: tuple[np.ndarray, np.ndarray]) -> Any:
    return plan(_POOL_ROBOT, case[0], case[1])


def timed(run: Callable[[], int], expected: int) -> float:
    """Wall time (s) of ``run()``, which must return ``expected`` (the number of plans made)."""
    started = time.perf_counter()
    count = run()
    wall = time.perf_counter() - started
    if count != expected:
        raise RuntimeError(f"{count} plans made; expected {expected}")
    return wall


@contextlib.contextmanager
def local_cluster(n: int) -> Iterator[Any]:
    """A client of a running LocalCluster of ``n`` single-threaded worker processes, closed after use.

    The cluster ``plan_many(workers=n)`` starts (:func:`planner.batch_dask.start_local_cluster`:
    short debugging logs, no worker profiles), so the rates and the memory run measure that one.
    """
    from planner.batch_dask import start_local_cluster

    cluster, client = start_local_cluster(n)
    try:
        client.submit(sum, [1, 2]).result()  # the workers are up
        client.run(warm_kernels)
        yield client
    finally:
        client.close()
        cluster.close()


def quiet_dask_logs() -> None:
    """Dask's own loggers at WARNING (they log every start and stop at INFO), here and in the workers."""
    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "warning")  # read when dask is imported, also by workers
    import distributed  # noqa: F401 - configures its loggers

    for name in list(logging.root.manager.loggerDict):
        if name.split(".")[0] == "distributed":
            logging.getLogger(name).setLevel(logging.WARNING)


def machine_line() -> str:
    import dask
    import pinocchio

    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    versions = f"numpy {np.__version__}, pinocchio {pinocchio.__version__}, dask {dask.__version__}"
    return (
        f"{platform.machine()} {platform.system()}, {os.cpu_count()} CPUs, load average {load}; "
        f"Python {platform.python_version()}, {versions}"
    )


def rate_table(robot: Robot, cases: list[Case], repeats: int) -> list[tuple[str, float, float]]:
    """(method, median plans/s, median wall s) per method.

    In each round the in-process methods run with no cluster alive; each Dask measurement gets a
    cluster started before (not timed) and closed after it, except the last, which is timed whole.
    """
    pairs = [(c.q0, c.goal) for c in cases]
    n = len(cases)
    print(f"kernels: {warm_kernels()} in this process and, before timing, in every pool and cluster process")

    def serial() -> float:
        return timed(lambda: len([plan(robot, q0, goal) for q0, goal in pairs]), n)

    def one() -> float:
        return timed(lambda: len(list(plan_many(robot, cases, progress=False))), n)

    def pool() -> float:  # the processes' start is not timed, as the clusters' is not
        with multiprocessing.get_context("spawn").Pool(2, initializer=_pool_init, initargs=(robot,)) as workers:
            workers.map(_pool_plan, pairs[:2], chunksize=1)
            return timed(lambda: len(workers.map(_pool_plan, pairs, chunksize=20)), n)

    def dask(count: int, chunk: int) -> Callable[[], float]:
        def run() -> float:
            with local_cluster(count) as client:
                return timed(
                    lambda: len(list(plan_many(robot, cases, scheduler=client, chunk_size=chunk, progress=False))), n
                )

        return run

    def started_cluster() -> float:
        return timed(lambda: len(list(plan_many(robot, cases, workers=2, progress=False))), n)

    methods: list[tuple[str, Callable[[], float]]] = [
        ("serial loop over plan()", serial),
        ("plan_many(workers=1)", one),
        ("stdlib pool of 2, chunk 20", pool),
        ("Dask 1 worker, chunk 1", dask(1, 1)),
        ("Dask 1 worker, chunk 20", dask(1, 20)),
        ("Dask 2 workers, chunk 20", dask(2, 20)),
        ("plan_many(workers=2), start incl.", started_cluster),
    ]
    walls: dict[str, list[float]] = {name: [] for name, _ in methods}
    for r in range(repeats):
        for name, run in methods:
            wall = run()
            walls[name].append(wall)
            print(f"  round {r + 1}: {name:<36} {n / wall:8.1f} plans/s", file=sys.stderr, flush=True)
    return [(name, n / statistics.median(w), statistics.median(w)) for name, w in walls.items()]


def memory_run(robot: Robot, count: int, seed: int, client: Any) -> list[tuple[int, float, list[float]]]:
    """(cases done, driver RSS MB, worker RSS MB...) every tenth of ``count`` cases through plan_many + writer."""
    cases = random_cases(robot, count, seed=seed + 1, accept=collision_free(robot))

    def worker_rss() -> float:
        return psutil.Process().memory_info().rss / 1e6

    samples = []
    step = max(1, count // 10)
    with tempfile.TemporaryDirectory() as folder:
        manifest = batch_manifest(robot, {}, {"random": count, "seed": seed + 1}, count, keep_paths=True)
        with BatchWriter.open(folder, manifest) as writer:
            for k, result in enumerate(plan_many(robot, cases, scheduler=client, progress=False), start=1):
                writer.add(k - 1, cases[k - 1], result)
                if k % step == 0 or k == count:
                    workers = sorted(client.run(worker_rss).values())
                    samples.append((k, psutil.Process().memory_info().rss / 1e6, workers))
                    print(f"  {k} cases: driver {samples[-1][1]:.1f} MB", file=sys.stderr, flush=True)
    return samples


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--robot", default="baxter", help="example robot (default baxter, left arm)")
    p.add_argument("--cases", type=int, default=300, help="cases per rate measurement (default 300)")
    p.add_argument("--repeats", type=int, default=3, help="rounds of the rate measurements (default 3)")
    p.add_argument("--memory-cases", type=int, default=10_000, help="cases of the memory run (default 10000; 0: none)")
    p.add_argument("--seed", type=int, default=0, help="seed of the cases (default 0)")
    p.add_argument("--quick", action="store_true", help="60 cases, 1 round, 1000 memory cases")
    args = p.parse_args(argv)
    if args.quick:
        args.cases, args.repeats, args.memory_cases = 60, 1, 1000
    if args.cases < 0 or args.repeats < 1 or args.memory_cases < 0:
        p.error("--repeats must be >= 1, --cases and --memory-cases >= 0")

    quiet_dask_logs()
    robot = Robot.from_example(args.robot)
    cases = random_cases(robot, args.cases, seed=args.seed, accept=collision_free(robot))
    print(f"machine: {machine_line()}")
    print(f"cases  : {args.cases} random {robot.name} cases (seed {args.seed}), {args.repeats} round(s), plans kept")
    started = time.perf_counter()
    if args.cases:
        print_rates(rate_table(robot, cases, args.repeats))
    if args.memory_cases:
        print_memory(robot, args.memory_cases, args.seed)
    print(
        f"\ntotal {time.perf_counter() - started:.0f} s; machine after: load average "
        f"{', '.join(f'{v:.2f}' for v in os.getloadavg())} (a shared machine: rates are noisy, ratios are same-run)"
    )
    return 0


def print_rates(rows: list[tuple[str, float, float]]) -> None:
    """The table of rates and the ratios the targets are about."""
    print()
    serial_rate = rows[0][1]
    rates = {name: rate for name, rate, _ in rows}
    print(f"{'method':<36}{'plans/s':>9}{'x serial':>10}{'median s':>10}")
    print("-" * 65)
    for name, rate, wall in rows:
        print(f"{name:<36}{rate:>9.1f}{rate / serial_rate:>10.2f}{wall:>10.2f}")
    one, two = rates["plan_many(workers=1)"], rates["Dask 2 workers, chunk 20"]
    dask_one = rates["Dask 1 worker, chunk 20"]
    print()
    print(f"plan_many(workers=1) / serial loop      : {one / serial_rate:.2f}  (target >= 0.90)")
    print(f"Dask 2 workers / plan_many(workers=1)   : {two / one:.2f}  (target >= 1.6)")
    print(f"Dask 2 workers / Dask 1 worker          : {two / dask_one:.2f}")
    print(f"Dask chunk 20 / chunk 1 (1 worker)      : {dask_one / rates['Dask 1 worker, chunk 1']:.2f}")
    print(f"stdlib pool of 2 / serial loop          : {rates['stdlib pool of 2, chunk 20'] / serial_rate:.2f}")


def print_memory(robot: Robot, count: int, seed: int) -> None:
    """RSS of the driver and the workers along a batch of ``count`` cases on 2 Dask workers."""
    print()
    print(f"memory over {count} cases (plan_many on 2 Dask workers, paths written to a folder):")
    started = time.perf_counter()
    with local_cluster(2) as client:
        samples = memory_run(robot, count, seed, client)
    print(f"{'cases':>8}{'driver MB':>11}{'worker MB':>22}")
    for k, driver, workers in samples:
        print(f"{k:>8}{driver:>11.1f}{'  '.join(f'{w:.1f}' for w in workers):>22}")
    first, last = samples[min(1, len(samples) - 1)], samples[-1]
    print(
        f"growth from {first[0]} to {last[0]} cases: driver {last[1] - first[1]:+.1f} MB, workers "
        f"{', '.join(f'{b - a:+.1f}' for a, b in zip(first[2], last[2], strict=True))} MB "
        f"({count / (time.perf_counter() - started):.1f} plans/s)"
    )


if __name__ == "__main__":
    sys.exit(main())
