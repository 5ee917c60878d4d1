"""plan_many, random_cases and the batch summaries, in process and on a real Dask LocalCluster.

References: a plain Python loop over ``planner.plan`` on the same cases (results must be equal,
case by case, paths exactly); issue 5's sampling protocol written out here with numpy;
goal quaternions converted by Pinocchio.
"""

from __future__ import annotations

import gc
import io
import pickle
import statistics
import subprocess
import sys
import time
import zlib
from collections import Counter

import numpy as np
import pinocchio as pin
import psutil
import pytest

from planner import InvalidOptionError, MissingExtraError, plan
from planner.batch import Case, PlanSummary, Tally, as_cases, collision_free, plan_many, random_cases
from planner.errors import BatchError

distributed = pytest.importorskip("distributed", reason="the Dask tests need the [batch] extra (dask[distributed])")


@pytest.fixture(scope="module")
def cases(baxter_left):
    return random_cases(baxter_left, 10, seed=7, accept=collision_free(baxter_left))


@pytest.fixture(scope="module")
def serial(baxter_left, cases):
    """The reference: a plain loop over plan()."""
    return [plan(baxter_left, c.q0, c.goal) for c in cases]


def assert_same_plans(results, reference, ids=None):
    assert len(results) == len(reference)
    for k, (got, want) in enumerate(zip(results, reference, strict=True)):
        assert got.error is None, got.error
        assert got.id == (k if ids is None else ids[k])
        assert got.status == want.status
        np.testing.assert_array_equal(got.plan.path, want.path)
        np.testing.assert_array_equal(got.plan.position_errors, want.position_errors)
        assert got.plan.path_deviation == want.path_deviation


# ------------------------------------------------------------------------------------ random cases


def test_random_cases_follow_issue_5_protocol(baxter_left, kinova):
    for robot, name in ((baxter_left, "baxter"), (kinova, "kinova")):
        got = random_cases(robot, 6, seed=3)
        rng = np.random.default_rng([3, zlib.crc32(name.encode())])
        lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
        hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
        span = hi - lo
        for k, case in enumerate(got):
            q_start = rng.uniform(lo + 0.05 * span, hi - 0.05 * span)
            q_goal = rng.uniform(lo + 0.05 * span, hi - 0.05 * span)
            assert case.id == k
            np.testing.assert_array_equal(case.q0, q_start)
            np.testing.assert_array_equal(case.q_goal, q_goal)
            full = robot.full_model  # the unreduced URDF model, locked joints at their values
            data = full.createData()
            pin.framesForwardKinematics(full, data, robot.full_configuration(q_goal))
            baseMtip = data.oMf[full.getFrameId(robot.base)].inverse() * data.oMf[full.getFrameId(robot.tip)]
            np.testing.assert_allclose(case.goal, baseMtip.homogeneous, atol=1e-12)


def test_random_cases_accept_filter_and_its_bound(baxter_left):
    def elbow_bent(q):
        return q[3] > 1.0

    got = random_cases(baxter_left, 5, seed=0, accept=elbow_bent)
    assert all(elbow_bent(c.q0) and elbow_bent(c.q_goal) for c in got)
    assert len({c.q0[3] for c in got}) == 5
    with pytest.raises(BatchError, match=r"accept rejected 50 random configurations in a row .* case 0's start"):
        random_cases(baxter_left, 3, seed=0, accept=lambda q: False, max_attempts=50)
    with pytest.raises(InvalidOptionError, match="margin = 0.5"):
        random_cases(baxter_left, 3, seed=0, margin=0.5)
    with pytest.raises(InvalidOptionError, match="count = -1"):
        random_cases(baxter_left, -1, seed=0)


# ------------------------------------------------------------------------------------ in process


def test_one_worker_equals_a_plain_loop(baxter_left, cases, serial):
    results = list(plan_many(baxter_left, cases, progress=False))
    assert_same_plans(results, serial)


def test_summaries_when_paths_are_not_kept(baxter_left, cases, serial):
    results = list(plan_many(baxter_left, [(c.q0, c.goal) for c in cases], keep_paths=False, progress=False))
    for got, want in zip(results, serial, strict=True):
        assert isinstance(got.plan, PlanSummary)
        assert got.plan.status == want.status
        assert got.plan.iterations == len(want.path) - 1
        assert got.plan.position_error == want.position_errors[-1]
        np.testing.assert_array_equal(got.plan.q_final, want.path[-1])
        assert got.plan.extra.get("left_path_at") == want.extra.get("left_path_at")
    assert len(pickle.dumps(results[0])) < len(pickle.dumps(serial[0])) / 3


def test_tables_and_seven_number_goals(baxter_left, cases, serial):
    goals7 = []
    for c in cases:
        quat = pin.Quaternion(c.goal[:3, :3])  # coeffs (x, y, z, w)
        goals7.append([*c.goal[:3, 3], quat.w, quat.x, quat.y, quat.z])
    table = {"id": [f"c{k}" for k in range(len(cases))], "q0": np.array([c.q0 for c in cases]), "goal": goals7}
    results = list(plan_many(baxter_left, table, progress=False))
    assert [r.id for r in results] == table["id"]
    for got, c in zip(results, cases, strict=True):
        np.testing.assert_allclose(got.plan.goal, c.goal, atol=1e-12)
    rows = [{"q0": c.q0, "goal": c.goal} for c in cases]  # mappings without ids: their positions
    assert_same_plans(list(plan_many(baxter_left, rows, progress=False)), serial)


def test_bad_cases_are_recorded_and_the_rest_planned(baxter_left, cases, serial):
    skewed = cases[2].goal.copy()
    skewed[:3, :3] *= 1.5
    outside = cases[3].q0.copy()
    outside[1] = 10.0
    given = [
        (cases[0].q0, cases[0].goal),
        (cases[1].q0[:5], cases[1].goal),  # wrong length
        (cases[2].q0, skewed),  # not a rigid transform
        (outside, cases[3].goal),  # q0 outside the limits: raised inside plan()
        "not a pair",
        (cases[5].q0, [0.1, 0.2]),  # two numbers as a goal
        (cases[6].q0, cases[6].goal),
    ]
    results = list(plan_many(baxter_left, given, progress=False))
    assert [r.status for r in results] == [serial[0].status, *["error"] * 5, serial[6].status]
    errors = [r.error for r in results[1:6]]
    assert errors[0].startswith("InvalidConfigurationError: configuration has shape (5,)")
    assert errors[1].startswith("InvalidPoseError:")
    assert "outside the joint limits" in errors[2] and "left_s1 = 10" in errors[2]
    assert "not a (q0, goal) pair" in errors[3]
    assert "goal has shape (2,)" in errors[4]
    assert all(r.plan is None for r in results[1:6])
    # Each plan resets its collision checker (coal's warm starts included): case 6 is the serial
    # loop's bit for bit, although cases 1-5 were not planned before it here.
    np.testing.assert_array_equal(results[6].plan.path, serial[6].path)


def test_repeated_ids_are_errors(baxter_left, cases):
    rows = [Case("a", cases[0].q0, cases[0].goal), Case("a", cases[1].q0, cases[1].goal)]
    results = list(plan_many(baxter_left, rows, progress=False))
    assert results[0].error is None
    assert results[1].status == "error" and "repeats" in results[1].error
    with pytest.raises(BatchError, match="expected q0 and goal"):
        list(as_cases({"q": [1], "goal": [2]}))


def test_bad_options_fail_before_planning(baxter_left, cases):
    with pytest.raises(InvalidOptionError, match="tau = 2"):
        plan_many(baxter_left, cases, mode="report", tau=2.0)
    with pytest.raises(InvalidOptionError, match="unknown option"):
        plan_many(baxter_left, cases, colision_margin=0.1)
    with pytest.raises(InvalidOptionError, match="workers = 0"):
        plan_many(baxter_left, cases, workers=0)
    with pytest.raises(InvalidOptionError, match="give one or the other"):
        plan_many(baxter_left, cases, workers=2, scheduler="tcp://127.0.0.1:1")

    class LocalFloat(float):  # a valid tolerance that cannot be pickled (a local class)
        pass

    with pytest.raises(InvalidOptionError, match="position_tolerance .* cannot be pickled"):
        plan_many(baxter_left, cases, workers=2, position_tolerance=LocalFloat(1e-3))


def test_one_worker_needs_no_dask_and_more_need_the_extra(baxter_left, cases, monkeypatch):
    script = (
        "import sys; import numpy as np; from planner import Robot\n"
        "from planner.batch import collision_free, plan_many, random_cases\n"
        "robot = Robot.from_example('baxter'); cases = random_cases(robot, 2, 0, accept=collision_free(robot))\n"
        "assert [r.error for r in plan_many(robot, cases, progress=False)] == [None, None]\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed', 'tqdm')))"
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if dask[distributed] were not installed
    with pytest.raises(MissingExtraError, match=r"pip install 'sclerp-planner\[batch\]'"):
        plan_many(baxter_left, cases, workers=2)
    with pytest.raises(MissingExtraError, match="sclerp-planner"):
        plan_many(baxter_left, cases, scheduler="tcp://127.0.0.1:1")


def test_progress_bar_on_a_terminal_only(baxter_left, cases, monkeypatch):
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    for terminal, progress in ((True, True), (False, True), (True, False)):
        stream = Terminal() if terminal else io.StringIO()
        monkeypatch.setattr("sys.stderr", stream)
        list(plan_many(baxter_left, cases[:3], progress=progress))
        shown = stream.getvalue()
        if terminal and progress:
            assert "3/3" in shown and "plan/s" in shown
        else:
            assert shown == ""


def test_tally_summary(baxter_left, cases):
    tally = Tally()
    results = list(plan_many(baxter_left, [*cases[:4], "bad"], progress=False))
    for result in results:
        tally.add_result(result)
    summary = tally.summary(wall_time=2.0)
    expected = Counter(r.plan.status for r in results[:4])
    expected["error"] = 1
    assert summary.statuses == dict(expected) and summary.cases == 5 and summary.errors == 1
    assert summary.throughput == 2.5
    assert summary.median_plan_time == statistics.median(r.plan.elapsed for r in results[:4])
    assert summary.first_errors[0][0] == 4 and "pair" in summary.first_errors[0][1]
    assert "5 cases" in summary.describe() and "error 1" in summary.describe()


# ------------------------------------------------------------------------------------ Dask


@pytest.fixture(scope="module")
def threaded_client():
    """A LocalCluster of 2 processes with 2 threads each (the robot must be copied per thread)."""
    cluster = distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=2,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
    )
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


def _unpicklable():
    raise RuntimeError("this value cannot be loaded on a worker")


class OnlyHere:
    """An array-like start configuration that plans in process but cannot be sent to Dask."""

    def __init__(self, q):
        self.q = np.asarray(q, dtype=float)

    def __array__(self, dtype=None, copy=None):
        return self.q if dtype is None else self.q.astype(dtype)

    def __reduce__(self):
        return (_unpicklable, ())


def test_dask_equals_serial_in_order_with_a_small_window(baxter_left, cases, serial, threaded_client):
    results = list(plan_many(baxter_left, cases, scheduler=threaded_client, chunk_size=2, window=3, progress=False))
    assert_same_plans(results, serial)
    summaries = list(plan_many(baxter_left, cases, scheduler=threaded_client, keep_paths=False, progress=False))
    assert [s.plan.iterations for s in summaries] == [len(p.path) - 1 for p in serial]


def test_a_failed_chunk_is_retried_case_by_case(baxter_left, cases, serial, threaded_client):
    given = list(cases)
    given[3] = Case(3, OnlyHere(cases[3].q0), cases[3].goal)
    assert plan(baxter_left, given[3].q0, given[3].goal).status == serial[3].status  # fine in process
    results = list(plan_many(baxter_left, given, scheduler=threaded_client, chunk_size=4, progress=False))
    assert results[3].status == "error" and "the Dask task planning case 3 failed" in results[3].error
    assert_same_plans(results[:3] + results[4:], serial[:3] + serial[4:], ids=[0, 1, 2, *range(4, 10)])


def _children():
    return {p.pid for p in psutil.Process().children(recursive=True)}


def test_local_cluster_of_two_workers_is_started_and_closed(baxter_left, cases, serial, threaded_client):
    before = _children()  # (the module's cluster is already running)
    results = plan_many(baxter_left, cases, workers=2, chunk_size=1, progress=False)
    first = [next(results) for _ in range(3)]
    started = _children() - before
    assert len(started) >= 2  # two worker processes (and their nannies)
    assert_same_plans(first, serial[:3])
    results.close()  # stopping early (as a break or Ctrl-C does) closes the cluster it started
    psutil.wait_procs([psutil.Process(p) for p in started if psutil.pid_exists(p)], timeout=30)
    assert not (_children() - before)


def _scheduler_logs(dask_scheduler):
    """Lengths of the scheduler's logs: messages sent (with the chunks of cases), transitions, CPU and memory."""
    streams = [*dask_scheduler.stream_comms.values(), *dask_scheduler.client_comms.values()]
    return (
        sorted({b.recent_message_log.maxlen for b in streams}),
        dask_scheduler.transition_log.maxlen,
        dask_scheduler.monitor.maxlen,
    )


def _worker_logs(dask_worker):
    """Lengths of a worker's logs (messages sent, stimuli with the chunks of cases, samples); profiling on?"""
    import dask

    return (
        dask_worker.batched_stream.recent_message_log.maxlen,
        dask_worker.state.stimulus_log.maxlen,
        dask_worker.monitor.maxlen,
        dask.config.get("distributed.worker.profile.enabled"),
    )


def test_dask_logs_of_a_batch_are_kept_short(baxter_left, cases, threaded_client):
    """Issue 13: Dask's logs of sent messages (each with a chunk of cases) and the workers' profiles grew the
    driver and the workers by 5-7 kB a case over 10,000 cases; the clusters and clients made here keep them short."""
    import dask

    from planner.batch_dask import LOG_LENGTH

    names = ("distributed.admin.low-level-log-length", "distributed.worker.profile.enabled")
    before = [dask.config.get(name) for name in names]
    results = plan_many(baxter_left, cases, workers=2, chunk_size=1, progress=False)
    next(results)
    client = distributed.default_client()  # the latest client: the one plan_many made
    try:
        assert client is not threaded_client and sorted(client.nthreads().values()) == [1, 1]
        assert client.scheduler_comm.recent_message_log.maxlen == LOG_LENGTH
        assert client.run_on_scheduler(_scheduler_logs) == ([LOG_LENGTH], LOG_LENGTH, LOG_LENGTH)
        assert set(client.run(_worker_logs).values()) == {(LOG_LENGTH, LOG_LENGTH, LOG_LENGTH, False)}
    finally:
        results.close()
    results = plan_many(baxter_left, cases, scheduler=threaded_client.scheduler.address, progress=False)
    next(results)
    client = distributed.default_client()  # a client of a running cluster: only its own log is ours to set
    try:
        assert client is not threaded_client and client.scheduler_comm.recent_message_log.maxlen == LOG_LENGTH
    finally:
        results.close()
    assert [dask.config.get(name) for name in names] == before  # this process's settings are left as they were


def _blocks_freed_by_emptying(held: list) -> int:
    """Python memory blocks (pymalloc's count, sys.getallocatedblocks) freed by emptying ``held``."""
    gc.collect()
    before = sys.getallocatedblocks()
    held.clear()  # cases hold no cycles: they are freed here, without a collection
    return before - sys.getallocatedblocks()


def test_sending_cases_to_dask_leaves_the_callers_cases_as_they_were(baxter_left, cases):
    """Issue 13: pickling a case for Dask grew the caller's case by 7 memory blocks (0.3 kB: its arrays'
    NumPy buffer descriptions and the dataclass's __dict__); over 10,000 held cases the driver grew by 3 MB.
    The process's own count of allocated blocks says the cases sent weigh what identical unsent ones do."""

    def fresh(k, c):
        return Case(k, c.q0.copy(), c.goal.copy(), q_goal=c.q_goal.copy())

    count = 100
    sent = [fresh(k, cases[k % len(cases)]) for k in range(count)]
    kept = [fresh(k, cases[k % len(cases)]) for k in range(count)]  # the same values, never sent
    # a cluster of its own, closed at the end: Dask's logs of sent messages (which hold what was pickled) go with it
    results = list(plan_many(baxter_left, sent, workers=2, chunk_size=5, progress=False))
    assert [r.id for r in results] == list(range(count)) and all(r.error is None for r in results)
    del results
    unsent = _blocks_freed_by_emptying(kept)
    assert unsent >= 4 * count  # the count sees the cases (5 blocks each: the Case, its values, its 3 arrays)
    extra = _blocks_freed_by_emptying(sent) - unsent
    assert abs(extra) < count // 2, f"{extra / count:+.1f} memory blocks a case sent (7 before the fix)"


def test_closing_early_releases_the_client_and_its_tasks(baxter_left, cases, threaded_client):
    def clients_and_tasks(dask_scheduler):
        return len(dask_scheduler.clients), len(dask_scheduler.tasks)

    idle = threaded_client.run_on_scheduler(clients_and_tasks)
    results = plan_many(baxter_left, cases, scheduler=threaded_client.scheduler.address, chunk_size=1, progress=False)
    next(results)
    assert threaded_client.run_on_scheduler(clients_and_tasks)[0] == idle[0] + 1
    results.close()
    def released() -> bool:  # this client gone, none of its tasks left (an earlier test's may be forgotten too)
        clients, tasks = threaded_client.run_on_scheduler(clients_and_tasks)
        return clients == idle[0] and tasks <= idle[1]

    for _ in range(50):  # the scheduler forgets a closed client's tasks asynchronously
        if released():
            break
        time.sleep(0.1)
    assert released(), (threaded_client.run_on_scheduler(clients_and_tasks), idle)
