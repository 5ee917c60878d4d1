"""Planning a batch on Dask: the robot sent once per worker, cases in chunks, results in case order.

:func:`plan_on_dask` is what :func:`planner.batch.plan_many` runs for ``workers`` > 1 (a
``dask.distributed.LocalCluster`` of single-threaded worker processes on 127.0.0.1, started
here and closed at the end) or a ``scheduler`` (an existing cluster's address, or a
``distributed.Client``). The robot and the options travel once to each worker
(``Client.scatter(..., broadcast=True)``); cases travel in chunks, one Dask task per chunk (the
per-task overhead of Dask is a few milliseconds, as much as a plan), as copies, so that pickling
leaves the caller's cases as they were (:func:`_detached`); at most ``window`` chunks
are submitted or finished-but-not-yet-yielded at a time, so the memory of the driver and the
scheduler stays flat however many cases there are, and results that finish out of order wait in
that bounded buffer until their turn (Dask's own debugging records, which would grow through a
long batch, are kept short in the clusters and clients made here: :func:`dask_config`). A worker
may run several threads (``dask worker --nthreads 4``): each thread plans with its own copy of
the robot, whose Pinocchio ``data`` is a workspace that must not be shared (and so do the
options). A chunk task that fails (a lost worker, a case that cannot be sent) is retried case by
case, so that only a case that fails on its own is an error.

Dask is imported here only, and this module only when a batch needs it.
"""

from __future__ import annotations

import contextlib
import copy
import logging
import pickle
import threading
import time
import uuid
import weakref
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from planner.batch import Case, CaseResult, plan_case
from planner.errors import BatchError, InvalidOptionError, MissingExtraError

logger = logging.getLogger(__name__)

__all__ = ["plan_on_dask", "dask_config", "start_local_cluster", "WORKER_TIMEOUT", "LOG_LENGTH"]

#: How long to wait for a Dask worker to be connected before giving up, s.
WORKER_TIMEOUT = 60.0
#: How often the loop wakes up to check that workers are still connected, s.
_POLL = 1.0
#: Length of Dask's debugging logs in the clusters and clients made here (Dask's default: 1000).
LOG_LENGTH = 100


def dask_config(dashboard: bool = False) -> dict[str, Any]:
    """The Dask settings a batch's cluster, its workers and its client are started with.

    Dask keeps ``distributed.admin.low-level-log-length`` (1000) entries of its debugging logs,
    among them the last batches of messages each connection sent, whole: here the chunks of cases
    (issue 13 measured about 5 kB a case in the driver, which runs a LocalCluster's scheduler);
    :data:`LOG_LENGTH` still tell a task's recent story. Without a dashboard, what only the
    dashboard shows is kept short too: each worker's profiles of its running task (sampled every
    10 ms and kept for 1000 s, about 100 kB a second) are off, and each server keeps its last
    :data:`LOG_LENGTH` CPU and memory samples (two a second; an hour of them by default).
    """
    settings: dict[str, Any] = {"distributed.admin.low-level-log-length": LOG_LENGTH}
    if not dashboard:
        settings["distributed.worker.profile.enabled"] = False
        settings["distributed.admin.system-monitor.log-length"] = LOG_LENGTH
    return settings


def plan_on_dask(
    robot: Any,
    cases: Iterator[Case],
    options: Mapping[str, Any],
    keep_paths: bool,
    workers: int,
    scheduler: Any,
    chunk_size: int,
    window: int | None,
    dashboard_address: str | None,
) -> Iterator[CaseResult]:
    """Plan ``cases`` on Dask; the arguments are :func:`planner.batch.plan_many`'s, already checked.

    Raises (at once, before any cluster starts):
        MissingExtraError: dask.distributed (or bokeh, for a dashboard) is not installed.
        InvalidOptionError: an option does not pickle.

    The iterator raises :class:`~planner.errors.BatchError` when the scheduler cannot be
    reached or no worker is connected for :data:`WORKER_TIMEOUT` s.
    """
    distributed = _require_distributed()
    if dashboard_address is not None:
        _require_bokeh()
    work = _Work(robot, _picklable(options), keep_paths)
    return _dask_results(distributed, work, cases, workers, scheduler, chunk_size, window, dashboard_address)


@dataclass(frozen=True, eq=False)
class _Work:
    """What every Dask worker needs once: the robot, the options and whether to keep paths."""

    robot: Any
    options: dict[str, Any]
    keep_paths: bool


_thread_local = threading.local()


def _thread_copy(work: _Work) -> _Work:
    """This thread's own copy of ``work``.

    The robot's Pinocchio ``data`` is a workspace, and options such as a scene may hold collision
    objects that are workspaces too: threads must not share them.
    """
    copies = getattr(_thread_local, "works", None)
    if copies is None:
        copies = _thread_local.works = weakref.WeakKeyDictionary()
    mine = copies.get(work)
    if mine is None:
        mine = copies[work] = copy.deepcopy(work)
    return mine


def _plan_chunk(work: _Work, chunk: list[Case]) -> list[CaseResult]:
    """The Dask task: plan a chunk of cases on a worker."""
    mine = _thread_copy(work)
    return [plan_case(mine.robot, case, mine.options, mine.keep_paths) for case in chunk]


def _require_distributed() -> Any:
    try:
        import distributed
    except ImportError as err:
        raise MissingExtraError(
            "planning with workers > 1 or on a Dask scheduler needs dask.distributed: "
            "pip install 'sclerp-planner[batch]'"
        ) from err
    return distributed


def _require_bokeh() -> None:
    try:
        import bokeh  # noqa: F401
    except ImportError as err:
        raise MissingExtraError("the Dask dashboard needs bokeh: pip install bokeh") from err


def _picklable(options: Mapping[str, Any]) -> dict[str, Any]:
    """The options as a dict, checked to pickle (they travel to the Dask workers)."""
    for name, value in options.items():
        try:
            pickle.dumps(value)
        except Exception as err:
            raise InvalidOptionError(
                f"option {name} = {value!r} cannot be pickled, so it cannot be sent to Dask workers: {err}"
            ) from err
    return dict(options)


def _detached(case: Case) -> Case:
    """A copy of ``case`` with new NumPy arrays, to be sent to the workers instead of the caller's.

    Sending a value pickles it, and pickling changes the objects that stay here: each NumPy
    array keeps its buffer description (about 70 B) from its first export until it is freed,
    and a dataclass gets its ``__dict__`` (about 100 B). For cases the caller holds (a list of
    10,000) that was 0.3 kB a case of growth in the driver (issue 13); a copy dies with its chunk.
    """
    arrays = {
        name: value.copy() for name in ("q0", "goal", "q_goal") if isinstance(value := getattr(case, name), np.ndarray)
    }
    return replace(case, **arrays)


def _chunks(cases: Iterator[Case], size: int) -> Iterator[list[Case]]:
    """Lists of ``size`` cases (the last one shorter), of copies of the cases (:func:`_detached`)."""
    chunk: list[Case] = []
    for case in cases:
        chunk.append(_detached(case))
        if len(chunk) == size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


def _dask_results(
    distributed: Any,
    work: _Work,
    cases: Iterator[Case],
    workers: int,
    scheduler: Any,
    chunk_size: int,
    window: int | None,
    dashboard_address: str | None,
) -> Iterator[CaseResult]:
    """Plan ``cases`` on Dask in chunks, with at most ``window`` chunks in flight or buffered; yield in order."""
    with contextlib.ExitStack() as stack:
        client = _connect(distributed, stack, workers, scheduler, dashboard_address)
        threads = _wait_for_workers(client)
        window = window or max(4, 4 * threads)
        try:
            work_future = client.scatter(work, broadcast=True, hash=False)
        except Exception as err:
            raise BatchError(
                f"cannot send the robot and options to the Dask workers: {type(err).__name__}: {err}"
            ) from err
        chunks = _chunks(cases, chunk_size)
        queue = _OrderedChunks(client, work_future)
        stack.callback(queue.cancel)
        yielded = 0
        exhausted = False
        while True:
            while not exhausted and queue.submitted - yielded < window:
                chunk = next(chunks, None)
                if chunk is None:
                    exhausted = True
                    break
                queue.submit(chunk)
            while yielded in queue.ready:
                yield from queue.ready.pop(yielded)
                yielded += 1
            if exhausted and yielded == queue.submitted:
                return
            for future in _first_done(distributed, client, list(queue.pending)):
                queue.collect(future)


class _OrderedChunks:
    """Chunks of cases on Dask, their results gathered per chunk; a failed chunk task is retried case by case.

    Attributes:
        pending: the Dask futures not collected yet → (chunk number, offset in the chunk, cases).
        ready: chunk number → its results, once every case of the chunk has one.
        submitted: number of chunks submitted.
    """

    def __init__(self, client: Any, work_future: Any) -> None:
        """Submit to ``client``; ``work_future`` is the scattered :class:`_Work`."""
        self._client = client
        self._work = work_future
        self._token = uuid.uuid4().hex[:12]
        self._slots: dict[int, list[CaseResult | None]] = {}
        self.pending: dict[Any, tuple[int, int, list[Case]]] = {}
        self.ready: dict[int, list[CaseResult]] = {}
        self.submitted = 0

    def submit(self, chunk: list[Case]) -> None:
        """Send a chunk of cases to the workers as one task."""
        self._slots[self.submitted] = [None] * len(chunk)
        self._send(self.submitted, 0, chunk)
        self.submitted += 1

    def _send(self, number: int, offset: int, cases: list[Case]) -> None:
        key = f"planner-{self._token}-{number}-{offset}-{len(cases)}"
        future = self._client.submit(_plan_chunk, self._work, cases, key=key, pure=False)
        self.pending[future] = (number, offset, cases)

    def collect(self, future: Any) -> None:
        """Take the results of a finished task.

        A failed task (a lost worker, a case that cannot be sent) is resubmitted case by case, so that
        only a case that fails on its own is recorded as an error.
        """
        number, offset, cases = self.pending.pop(future)
        try:
            results = future.result()
        except Exception as err:  # KilledWorker, a task that cannot be deserialised, ...
            ids = f"cases {cases[0].id!r} to {cases[-1].id!r}" if len(cases) > 1 else f"case {cases[0].id!r}"
            message = " ".join(f"the Dask task planning {ids} failed: {type(err).__name__}: {err}".split())
            if len(cases) > 1:
                logger.warning("%s; planning them one by one", message)
                for j, case in enumerate(cases):
                    self._send(number, offset + j, [case])
                return
            logger.warning("%s", message)
            results = [CaseResult(cases[0].id, "error", None, message)]
        finally:
            future.release()
        slots = self._slots[number]
        slots[offset : offset + len(results)] = results
        if all(slot is not None for slot in slots):
            self.ready[number] = self._slots.pop(number)  # type: ignore[assignment]

    def cancel(self) -> None:
        """Cancel the tasks not collected yet."""
        if self.pending:
            self._client.cancel(list(self.pending))
            self.pending.clear()


def start_local_cluster(workers: int, dashboard_address: str | None = None, on_close: Any = None) -> tuple[Any, Any]:
    """``(cluster, client)``: the LocalCluster ``plan_many(workers=...)`` starts, and a client of it.

    ``workers`` single-threaded worker processes on loopback, started with :func:`dask_config`;
    no dashboard unless ``dashboard_address`` (then the scheduler's HTTP server for health checks
    only, on a free loopback port, not 8787). ``on_close(f)`` is given the cluster's and then the
    client's ``close`` as each exists (an ``ExitStack.callback`` closes the client first); without
    it the caller closes both.
    """
    import dask

    distributed = _require_distributed()
    no_dashboard = {"dashboard": False, "dashboard_address": "127.0.0.1:0"}
    with dask.config.set(dask_config(dashboard=dashboard_address is not None)):
        cluster = distributed.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=dashboard_address,
            scheduler_kwargs=None if dashboard_address else no_dashboard,
        )
        if on_close is not None:
            on_close(cluster.close)
        client = distributed.Client(cluster)
        if on_close is not None:
            on_close(client.close)
    return cluster, client


def _connect(
    distributed: Any, stack: contextlib.ExitStack, workers: int, scheduler: Any, dashboard_address: str | None
) -> Any:
    """A Dask client: of a new LocalCluster, of the scheduler at an address, or the given one."""
    import dask

    # dask_config's settings are read as the scheduler, the nannies (which pass them on to their
    # workers) and the client start, and as the scheduler opens each worker's connection (a worker
    # that joins later gets Dask's defaults there). A cluster started elsewhere keeps its own.
    settings = dask_config(dashboard=dashboard_address is not None)
    if scheduler is None:
        cluster, client = start_local_cluster(workers, dashboard_address, on_close=stack.callback)
        logger.info("started a LocalCluster of %d worker processes at %s", workers, cluster.scheduler_address)
        return client
    if isinstance(scheduler, str):
        try:
            with dask.config.set(settings):
                client = distributed.Client(scheduler, timeout=WORKER_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as err:
            raise BatchError(f"cannot connect to the Dask scheduler at {scheduler!r}: {err}") from err
        stack.callback(client.close)
        return client
    if not isinstance(scheduler, distributed.Client):
        raise InvalidOptionError(f"scheduler {scheduler!r} is neither an address (tcp://...) nor a distributed.Client")
    return scheduler


def _wait_for_workers(client: Any) -> int:
    """Wait (at most :data:`WORKER_TIMEOUT` s) for a worker; return the number of worker threads."""
    try:
        client.wait_for_workers(1, timeout=WORKER_TIMEOUT)
    except TimeoutError as err:
        raise BatchError(
            f"no Dask worker joined the scheduler {client.scheduler.address} within {WORKER_TIMEOUT:g} s; "
            "start some with 'dask worker ADDRESS'"
        ) from err
    return sum(client.nthreads().values())


def _first_done(distributed: Any, client: Any, futures: Sequence[Any]) -> set[Any]:
    """Wait for at least one of ``futures``, checking that workers are connected; bounded by WORKER_TIMEOUT."""
    alone_since = None
    while True:
        try:
            return distributed.wait(futures, timeout=_POLL, return_when="FIRST_COMPLETED").done
        except TimeoutError:
            pass
        if client.nthreads():
            alone_since = None
        elif alone_since is None:
            alone_since = time.monotonic()
        elif time.monotonic() - alone_since > WORKER_TIMEOUT:
            raise BatchError(
                f"no Dask worker has been connected to {client.scheduler.address} for {WORKER_TIMEOUT:g} s; "
                "the batch cannot go on"
            )
