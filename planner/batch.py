"""Many plans at once: :func:`plan_many` runs :func:`planner.plan` over a batch of cases.

A *case* is a start configuration and a goal pose (:class:`Case`). :func:`plan_many` plans
each one with the same options and yields one :class:`CaseResult` per case, in case order:
in this process (``workers=1``, no Dask needed), on a ``dask.distributed.LocalCluster`` of
single-threaded worker processes on 127.0.0.1 (``workers=N``), or on an existing Dask cluster
(``scheduler="tcp://host:8786"``), so the same batch runs on many machines.

How the Dask runs work (the robot sent once per worker, chunks of cases, a bounded window of
chunks in flight, results put back in order) is :mod:`planner.batch_dask`.

One bad case — a q0 of the wrong length, a goal that is not a rigid transform, an exception
inside the planner — becomes a result with status ``"error"`` and its message; the batch goes
on. Bad options (the same for every case) are rejected before anything runs.

:func:`random_cases` draws cases by issue 5's protocol (``scripts/benchmark.py``); the
results folder of ``planner batch`` (written, resumed and loaded) is :mod:`planner.batch_files`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import sys
import zlib
from array import array
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner import io as pio
from planner.errors import BatchError, InvalidOptionError, InvalidPoseError, PlannerError
from planner.plan import plan
from planner.result import Plan

logger = logging.getLogger(__name__)

__all__ = [
    "Case",
    "CaseResult",
    "PlanSummary",
    "BatchSummary",
    "Tally",
    "plan_many",
    "random_cases",
    "collision_free",
    "as_cases",
    "check_options",
    "plan_case",
    "goal_matrix",
    "DEFAULT_CHUNK_SIZE",
    "RANDOM_MARGIN",
]

#: Cases per Dask task (issue 13 measured 74 plans/s with chunks of 20 against 59 with one plan per task).
DEFAULT_CHUNK_SIZE = 20
#: Fraction of each joint range left out on each side by :func:`random_cases` (issue 5's protocol).
RANDOM_MARGIN = 0.05


# ---------------------------------------------------------------------------------------- values
@dataclass(frozen=True, eq=False)
class Case:
    """One planning problem of a batch.

    Attributes:
        id: the case's name in the results (a string or a whole number; its position in the
            batch when none is given).
        q0: start configuration, shape (n,), rad or m, as given (checked when planned).
        goal: goal pose of the tip in the base frame: a (4, 4) matrix, 16 numbers (row-major)
            or 7 numbers ``x, y, z, qw, qx, qy, qz`` (m; unit quaternion, real part first).
        error: why the case cannot be planned (e.g. a bad row of a cases file), else None.
        q_goal: the configuration the goal is FK of (:func:`random_cases`), else None.
    """

    id: Any
    q0: Any
    goal: Any
    error: str | None = None
    q_goal: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class PlanSummary:
    """What :func:`plan_many` keeps of a :class:`~planner.result.Plan` when paths are not kept.

    Attributes:
        status, message, iterations, position_error (m), rotation_error (eq. 9),
        path_deviation (m), progress, max_joint_step (rad or m), elapsed (s), best_index,
        blocked_joints: as the plan's.
        q_final: the last configuration, shape (n,).
        extra: the plan's ``extra`` entries that are single numbers, strings, booleans or None.
        min_clearance: the plan's ``min_clearance`` (m) when plans have one, else None.
        duration: the plan's ``duration`` (s) when plans have one, else None.
    """

    status: str
    message: str
    iterations: int
    position_error: float
    rotation_error: float
    path_deviation: float
    progress: float
    max_joint_step: float
    elapsed: float
    best_index: int
    q_final: np.ndarray
    blocked_joints: tuple[str, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)
    min_clearance: float | None = None
    duration: float | None = None

    @property
    def converged(self) -> bool:
        """True when the goal was reached within both tolerances."""
        return self.status == "converged"

    @classmethod
    def of(cls, result: Plan) -> PlanSummary:
        """The summary of a plan (its scalar diagnostics and last configuration)."""
        scalars = (str, bool, int, float, type(None), np.integer, np.floating, np.bool_)
        return cls(
            status=result.status,
            message=result.message,
            iterations=result.iterations,
            position_error=result.position_error,
            rotation_error=result.rotation_error,
            path_deviation=float(result.path_deviation),
            progress=float(result.progress),
            max_joint_step=result.max_joint_step,
            elapsed=float(result.elapsed),
            best_index=int(result.best_index),
            q_final=np.array(result.q_final, dtype=float),
            blocked_joints=tuple(result.blocked_joints),
            extra={k: v for k, v in result.extra.items() if isinstance(v, scalars)},
            min_clearance=_optional_float(getattr(result, "min_clearance", None)),
            duration=_optional_float(getattr(result, "duration", None)),
        )


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


@dataclass(frozen=True, eq=False)
class CaseResult:
    """How one case of a batch ended.

    Attributes:
        id: the case's id.
        status: the plan's status (see :data:`planner.STATUSES`), or ``"error"`` when the case
            raised (bad input, an exception inside the planner).
        plan: the :class:`~planner.result.Plan`, or its :class:`PlanSummary` when paths are not
            kept; None on error.
        error: ``"ExceptionType: message"`` of what the case raised, else None.
    """

    id: Any
    status: str
    plan: Plan | PlanSummary | None
    error: str | None = None

    @property
    def converged(self) -> bool:
        """True when the case's plan reached the goal."""
        return self.status == "converged"


@dataclass(frozen=True)
class BatchSummary:
    """Totals of a batch.

    Attributes:
        cases: number of cases.
        statuses: cases by status (plan statuses and ``"error"``).
        median_plan_time: median ``Plan.elapsed`` of the planned cases, s (nan when none).
        wall_time: wall time of the run, s.
        throughput: cases per second of wall time (nan when ``wall_time`` is 0).
        first_errors: ``(id, error)`` of the first few cases that raised.
    """

    cases: int
    statuses: dict[str, int]
    median_plan_time: float
    wall_time: float
    throughput: float
    first_errors: tuple[tuple[Any, str], ...] = ()

    @property
    def converged(self) -> int:
        """Number of cases whose plan reached the goal."""
        return self.statuses.get("converged", 0)

    @property
    def errors(self) -> int:
        """Number of cases that raised instead of planning."""
        return self.statuses.get("error", 0)

    def describe(self) -> str:
        """One line: cases, counts by status, median plan time and throughput."""
        counts = ", ".join(f"{status} {count}" for status, count in sorted(self.statuses.items()))
        return (
            f"{self.cases} cases ({counts or 'none'}); median plan time {1e3 * self.median_plan_time:.3g} ms; "
            f"{self.throughput:.4g} plans/s over {self.wall_time:.3g} s"
        )


class Tally:
    """Running totals of a batch, without keeping its results: ``add`` each, then ``summary``."""

    #: How many errors the summary quotes.
    KEEP_ERRORS = 5

    def __init__(self) -> None:
        """An empty tally."""
        self._statuses: Counter[str] = Counter()
        self._times = array("d")
        self._errors: list[tuple[Any, str]] = []

    def add(self, status: str, elapsed: float = math.nan, case_id: Any = None, error: str | None = None) -> None:
        """Count one case with its status, plan time (s; nan when it did not plan) and error, if any."""
        self._statuses[status] += 1
        if math.isfinite(elapsed):
            self._times.append(elapsed)
        if error and len(self._errors) < self.KEEP_ERRORS:
            self._errors.append((case_id, error))

    def add_result(self, result: CaseResult) -> None:
        """Count one :class:`CaseResult`."""
        elapsed = math.nan if result.plan is None else float(result.plan.elapsed)
        self.add(result.status, elapsed, result.id, result.error)

    def summary(self, wall_time: float) -> BatchSummary:
        """The :class:`BatchSummary` of what was added, over ``wall_time`` seconds."""
        cases = sum(self._statuses.values())
        return BatchSummary(
            cases=cases,
            statuses=dict(self._statuses),
            median_plan_time=float(np.median(self._times)) if len(self._times) else math.nan,
            wall_time=wall_time,
            throughput=cases / wall_time if wall_time > 0 else math.nan,
            first_errors=tuple(self._errors),
        )


# ---------------------------------------------------------------------------------------- cases
def collision_free(robot: Any, options: dict[str, Any] | None = None) -> Callable[[np.ndarray], bool] | None:
    """A filter for :func:`random_cases` that keeps the configurations plans with ``options`` can start from.

    With self-collision checks (the default of :func:`planner.plan`), a start closer than
    ``collision_margin`` to the robot's own body is an error (issue 9), and a goal there cannot
    be reached: the filter accepts q when every checked pair (self, and ``options["scene"]``'s
    obstacles) is at least the margin apart. None (no filter) when nothing is checked
    (``self_collision=False`` and no scene) or the chain has no collision model (its plans run
    unchecked and say so).
    """
    from planner.errors import CollisionError
    from planner.plan import PlanOptions

    options = dict(options or {})
    scene = options.get("scene")
    if options.get("self_collision", True) is False and scene is None:
        return None
    try:
        model = robot.collision_model
    except CollisionError:
        return None
    if model is None or (not getattr(model, "n_pairs", 1) and scene is None):
        return None
    margin = float(options.get("collision_margin", PlanOptions().collision_margin))
    if options.get("self_collision", True) is False:  # the scene only
        checker = model.checker(scene, self_collision=False)
        return lambda q: not checker.collisions(q, margin)
    return lambda q: not robot.collisions(q, scene, margin=margin)


def random_cases(
    robot: Any,
    count: int,
    seed: int,
    margin: float = RANDOM_MARGIN,
    accept: Callable[[np.ndarray], bool] | None = None,
    stream: str | None = None,
    max_attempts: int = 1000,
) -> list[Case]:
    """Draw ``count`` reachable cases by issue 5's protocol (as ``scripts/benchmark.py`` does).

    For each case, q_start then q_goal are drawn uniform inside the joint limits shrunk by
    ``margin`` of each range on each side (continuous joints in [−π, π]), from
    ``np.random.default_rng([seed, zlib.crc32(stream.encode())])``; the goal is FK(q_goal).
    With ``accept``, each configuration is redrawn until ``accept(q)`` is true (rejection
    sampling, e.g. "collision-free"); without it the draws are exactly the benchmark's.

    Args:
        robot: the robot (``random_configuration``, ``fk``, ``name``).
        count: number of cases, ≥ 0.
        seed: a whole number ≥ 0.
        margin: fraction in [0, 0.5) of each joint range left out on each side.
        accept: optional filter ``accept(q (n,)) -> bool`` for start and goal configurations.
        stream: the name mixed into the seed; default ``robot.name`` (for an example robot its
            example name, as the benchmark's arm name).
        max_attempts: draws allowed for one configuration before giving up.

    Returns:
        The cases, ids 0 … count−1, each with its ``q_goal``.

    Raises:
        InvalidOptionError: a bad count, seed, margin or max_attempts.
        BatchError: ``accept`` rejected ``max_attempts`` draws in a row.
    """
    for name, value, least in (("count", count, 0), ("seed", seed, 0), ("max_attempts", max_attempts, 1)):
        _check_whole(name, value, least)
    if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not 0.0 <= margin < 0.5:
        raise InvalidOptionError(f"margin = {margin!r}; expected a fraction in [0, 0.5)")
    name = stream if stream is not None else str(robot.name)
    rng = np.random.default_rng([int(seed), zlib.crc32(name.encode())])

    def draw(index: int, which: str) -> np.ndarray:
        for _ in range(max_attempts):
            q = robot.random_configuration(rng, margin=margin)
            if accept is None or accept(q):
                return q
        raise BatchError(
            f"accept rejected {max_attempts} random configurations in a row while drawing case {index}'s {which} "
            f"configuration (acceptance rate below 1/{max_attempts}); loosen the filter, lower margin "
            f"(now {margin:g}) or raise max_attempts"
        )

    cases = []
    for i in range(int(count)):
        q_start = draw(i, "start")
        q_goal = draw(i, "goal")
        cases.append(Case(id=i, q0=q_start, goal=robot.fk(q_goal), q_goal=q_goal))
    return cases


def as_cases(cases: Any) -> Iterator[Case]:
    """The cases of ``cases`` as :class:`Case` values, lazily, in order.

    Accepted: a sequence (or any iterable) of ``(q0, goal)`` pairs, of :class:`Case` values or
    of mappings with keys ``q0``, ``goal`` and optionally ``id``; or a table of columns
    (a mapping of column name to values, an ``.npz`` file opened with ``np.load``, a pandas
    DataFrame or a pyarrow Table) with columns ``q0``, ``goal`` and optionally ``id``. Cases
    without an id get their position. An item that is none of these, an id that is not a
    string or whole number, or an id that repeats an earlier one becomes a case with an
    ``error``, planned as an error result.

    Raises:
        BatchError: a table without ``q0`` and ``goal`` columns, or with columns of different
            lengths.
    """
    seen: set[Any] = set()
    for case in _raw_cases(cases):
        if case.error is None:
            try:
                hash(case.id)
            except TypeError:
                case = Case(repr(case.id), None, None, error=f"id {case.id!r} is not a string or whole number")
            if case.error is None and case.id in seen:
                case = Case(case.id, case.q0, case.goal, error=f"id {case.id!r} repeats an earlier case's id")
            elif case.error is None:
                seen.add(case.id)
        yield case


def _raw_cases(cases: Any) -> Iterator[Case]:
    columns = _table_columns(cases)
    if columns is not None:
        k = len(columns["q0"])
        ids = columns.get("id")
        for i in range(k):
            yield _row_case(
                i, {"id": ids[i] if ids is not None else i, "q0": columns["q0"][i], "goal": columns["goal"][i]}
            )
        return
    if isinstance(cases, (str, bytes)) or not isinstance(cases, Iterable):
        raise BatchError(
            f"cases must be a sequence of (q0, goal) pairs or a table with columns q0, goal (and id); "
            f"got a {type(cases).__name__}"
        )
    for i, item in enumerate(cases):
        if isinstance(item, Case):
            yield item
        elif isinstance(item, Mapping):
            yield _row_case(i, {"id": i, **item})
        else:
            try:
                q0, goal = item
            except (TypeError, ValueError):
                yield Case(i, None, None, error=f"case {i} is a {type(item).__name__}, not a (q0, goal) pair")
                continue
            yield Case(i, q0, goal)


def _row_case(index: int, row: Mapping[str, Any]) -> Case:
    """A case from one table row (``id``, ``q0``, ``goal``); a bad id or missing value is its error."""
    case_id = row.get("id", index)
    if isinstance(case_id, np.generic):
        case_id = case_id.item()
    if isinstance(case_id, bool) or not isinstance(case_id, (str, int)):
        return Case(str(case_id), None, None, error=f"row {index}: id {case_id!r} is not a string or whole number")
    missing = [name for name in ("q0", "goal") if row.get(name) is None]
    if missing:
        return Case(case_id, None, None, error=f"row {index}: no {' and no '.join(missing)}")
    return Case(case_id, row["q0"], row["goal"])


def _table_columns(cases: Any) -> dict[str, list[Any]] | None:
    """The columns of a table of cases as lists, or None when ``cases`` is not a table."""
    if isinstance(cases, Mapping):
        names = list(cases.keys())
    elif hasattr(cases, "column_names"):  # pyarrow Table
        names = list(cases.column_names)
    elif hasattr(cases, "columns") and hasattr(cases, "__getitem__"):  # pandas DataFrame
        names = [str(c) for c in cases.columns]
    else:
        return None
    if "q0" not in names or "goal" not in names:
        raise BatchError(f"the cases table has columns {names}; expected q0 and goal (and optionally id)")
    columns = {name: _column_values(cases[name]) for name in ("id", "q0", "goal") if name in names}
    lengths = {name: len(values) for name, values in columns.items()}
    if len(set(lengths.values())) > 1:
        raise BatchError(f"the cases table's columns have different lengths: {lengths}")
    return columns


def _column_values(column: Any) -> list[Any]:
    if hasattr(column, "to_pylist"):  # pyarrow
        return column.to_pylist()
    return list(column)


def _count(cases: Any) -> int | None:
    """Number of cases, when it is known without reading them."""
    if isinstance(cases, Mapping) and "q0" in cases:
        return len(cases["q0"])
    with contextlib.suppress(TypeError):
        return len(cases)
    return None


def goal_matrix(goal: Any) -> np.ndarray:
    """A case's goal as a (4, 4) matrix: a 4x4 or 16 numbers as given, 7 numbers via a quaternion.

    Args:
        goal: (4, 4), 16 numbers (row-major) or 7 numbers ``x, y, z, qw, qx, qy, qz``.

    Returns:
        The (4, 4) matrix (not yet checked for rigidity: :func:`planner.plan` does that).

    Raises:
        InvalidPoseError: not numbers, or neither 7 nor 16 of them.
    """
    try:
        arr = np.asarray(goal, dtype=float)
    except (TypeError, ValueError) as err:
        raise InvalidPoseError(f"goal {goal!r} is not numbers; expected a 4x4 pose, 16 or 7 numbers") from err
    if arr.shape == (4, 4):
        return arr
    if arr.size == 16:
        return arr.reshape(4, 4)
    if arr.size == 7:
        return pio.parse_goal(arr)
    raise InvalidPoseError(
        f"goal has shape {arr.shape}; expected a 4x4 pose, 16 numbers (row-major) or 7 (x, y, z, qw, qx, qy, qz)"
    )


# ---------------------------------------------------------------------------------------- planning
def check_options(robot: Any, **options: Any) -> None:
    """Check planning options as :func:`planner.plan` does, before a batch starts.

    Plans the motion from ``robot.neutral()`` to its own pose (zero iterations, a few ms):
    whatever options ``plan`` accepts, it accepts here, and the ``InvalidOptionError`` of a bad
    one comes before any case is planned, any folder written or any cluster started.

    Raises:
        InvalidOptionError: an option is unknown or out of range.
    """
    q = robot.neutral()
    try:
        plan(robot, q, robot.fk(q), **options)
    except InvalidOptionError:
        raise
    except PlannerError as err:  # e.g. neutral in collision with a scene: not the options' fault
        logger.debug("option check plan raised %s (ignored)", err)


def plan_case(robot: Any, case: Case, options: Mapping[str, Any], keep_paths: bool = True) -> CaseResult:
    """Plan one case with ``plan(robot, q0, goal, **options)``; anything it raises becomes an error result."""
    if case.error is not None:
        return CaseResult(case.id, "error", None, case.error)
    try:
        result = plan(robot, case.q0, goal_matrix(case.goal), **options)
    except Exception as err:  # one bad case must not stop the batch: it is recorded with its error
        logger.debug("case %r raised %s: %s", case.id, type(err).__name__, err)
        return CaseResult(case.id, "error", None, f"{type(err).__name__}: {' '.join(str(err).split())}")
    return CaseResult(case.id, result.status, result if keep_paths else PlanSummary.of(result))


def plan_many(
    robot: Any,
    cases: Any,
    workers: int = 1,
    scheduler: Any = None,
    progress: bool = True,
    keep_paths: bool = True,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    window: int | None = None,
    dashboard_address: str | None = None,
    **options: Any,
) -> Iterator[CaseResult]:
    """Plan every case with the same options; yield one :class:`CaseResult` per case, in case order.

    Args:
        robot: the robot (:class:`planner.Robot` or ``PoeRobot``); it must pickle for Dask.
        cases: (q0, goal) pairs or a table with columns ``id``, ``q0``, ``goal`` (see
            :func:`as_cases`); read lazily, so a generator of many cases works.
        workers: 1 plans in this process (no Dask); N > 1 starts a ``LocalCluster`` of N
            single-threaded worker processes on 127.0.0.1 (closed at the end).
        scheduler: an existing Dask cluster instead: its address (``"tcp://host:8786"``) or a
            ``distributed.Client`` (left open). Only with ``workers=1``.
        progress: show a progress bar (count, rate, ETA) on stderr when it is a terminal.
        keep_paths: yield whole plans; False yields :class:`PlanSummary` values (less to send
            back from the workers).
        chunk_size: cases per Dask task.
        window: most chunks submitted or waiting to be yielded at a time (default four per
            worker thread, at least 4).
        dashboard_address: with ``workers`` > 1, serve the Dask dashboard there (e.g.
            ``"127.0.0.1:8787"``; needs bokeh). Default: no dashboard.
        **options: passed to :func:`planner.plan` unchanged for every case (``mode``,
            tolerances, bounds, and any option ``plan`` takes); they must pickle for Dask.

    Returns:
        An iterator of results; closing it early (or Ctrl-C) cancels the rest and closes the
        cluster or client it started.

    Raises:
        InvalidOptionError: bad ``workers``, ``chunk_size``, ``window``, both ``workers`` > 1
            and ``scheduler``, an invalid planning option, or one that does not pickle.
        MissingExtraError: Dask is needed but not installed (``pip install 'sclerp-planner[batch]'``).
        BatchError: (while iterating) the scheduler cannot be reached, or no worker is connected
            for :data:`planner.batch_dask.WORKER_TIMEOUT` s.
    """
    _check_whole("workers", workers)
    _check_whole("chunk_size", chunk_size)
    if window is not None:
        _check_whole("window", window)
    if scheduler is not None and workers != 1:
        raise InvalidOptionError(f"workers = {workers} and scheduler = {scheduler!r}: give one or the other")
    if dashboard_address is not None and workers == 1:
        raise InvalidOptionError(
            f"dashboard_address = {dashboard_address!r} needs workers > 1 (a LocalCluster started here)"
        )
    check_options(robot, **options)
    total = _count(cases)
    if workers == 1 and scheduler is None:
        results = (plan_case(robot, case, options, keep_paths) for case in as_cases(cases))
    else:
        from planner import batch_dask

        results = batch_dask.plan_on_dask(
            robot, as_cases(cases), options, keep_paths, workers, scheduler, chunk_size, window, dashboard_address
        )
    return _with_progress(results, total, progress)


def _check_whole(name: str, value: Any, least: int = 1) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise InvalidOptionError(f"{name} = {value!r}; expected a whole number ≥ {least}")


def _with_progress(results: Iterator[CaseResult], total: int | None, progress: bool) -> Iterator[CaseResult]:
    """``results``, counted by a tqdm bar on stderr (count, rate, ETA) when wanted and stderr is a terminal."""
    show = progress and _stderr_is_terminal()
    if not show:
        yield from results
        return
    from tqdm import tqdm

    bar = tqdm(total=total, unit="plan", desc="planning", file=sys.stderr, mininterval=0.5, dynamic_ncols=True)
    try:
        for result in results:
            bar.update(1)
            yield result
    finally:
        bar.close()
        close = getattr(results, "close", None)
        if close is not None:
            close()


def _stderr_is_terminal() -> bool:
    try:
        return sys.stderr is not None and sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False
