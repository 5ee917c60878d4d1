"""Which implementation runs the planner's hot loops: numpy, or the compiled kernels of :mod:`planner.kernels`.

The kernels need numba (the optional extra: ``pip install "sclerp-planner[fast]"``). Both
implementations give the same plans to 1e-9 on the benchmark's cases, except after a join
(the reconfiguration amplifies rounding: then no more than numpy differs from itself for a
1-ulp change of q0) and where collision rows shape the steps (the compiled rows measure with
:mod:`planner.gjk`, numpy's with coal, whose nearest points are not unique on parallel faces);
``tests/test_kernels.py`` checks exactly that. The choice, for the
whole process, comes from :func:`use` or else from the
environment variable ``PLANNER_KERNELS``:

* ``numpy`` — numpy only (numba is never imported);
* ``numba`` — the kernels from the first plan on (compiled on first use if numba's disk cache
  is cold; :class:`planner.errors.MissingExtraError` without numba);
* ``auto`` (default) — numpy until this process has spent :data:`AUTO_AFTER` seconds planning
  (:data:`AUTO_AFTER_COLD` while numba's disk cache holds no compiled kernels yet), then the
  kernels if numba is installed. Loading them from the cache costs about 1–2 s (numba's
  import included); compiling them into a cold cache about 90 s of one core. So a one-off
  ``planner plan`` (a few ms of planning) never pays either, while a long-lived process (a
  batch, a benchmark, a service) pays it once, after it has planned for about as long as
  loading takes: the ski-rental rule, never much worse than the better of the two choices.
  ``python -m planner.kernels`` compiles the kernels into the cache ahead of time.

The kernels cover the steps without distance rows (the joint-limit box; most steps, also with
collision checks on), the active set of a step whose distance rows (:mod:`planner.avoidance`)
bind (:func:`planner.step._constrained_step`), the target advance, the reconfiguration's
position task, the IK iteration and the distances to the screw curve; and the collision work
of :mod:`planner.distance_kernels`: a step's rows, the motion guard's bisection and the search
for a path's clearance, with :mod:`planner.gjk`'s certified distances instead of coal's Python
calls (what a guard refuses, and the clearance a plan reports, stay coal's numbers).
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner import avoidance, bounds, ik, path, step
from planner.errors import InvalidOptionError, MissingExtraError

logger = logging.getLogger(__name__)

__all__ = [
    "Ops",
    "NUMPY",
    "ENV_VAR",
    "CHOICES",
    "AUTO_AFTER",
    "AUTO_AFTER_COLD",
    "use",
    "using",
    "choice",
    "for_plan",
    "record",
    "warmup",
]

ENV_VAR = "PLANNER_KERNELS"
CHOICES = ("auto", "numpy", "numba")
#: Seconds of planning (sum of ``Plan.elapsed``) after which ``auto`` loads the kernels from numba's cache.
AUTO_AFTER = 1.0
#: The same while the cache holds no compiled kernels (``auto`` then compiles them).
AUTO_AFTER_COLD = 90.0


@dataclass(frozen=True)
class Ops:
    """One implementation of the hot-loop operations; each has the signature of its numpy function.

    Attributes:
        name: ``"numpy"`` or ``"numba"``.
        box_step: :func:`planner.step._box_step`, the step inside the joint limits.
        constrained_step: :func:`planner.step._constrained_step`, the step with distance rows too.
        joint_step: :func:`planner.step.joint_step`, the same from a configuration, and the next one.
        advance_target: :func:`planner.path.advance_target`, the screw-path target to track.
        position_task: :func:`planner.path.position_task`, the reconfiguration's position error.
        ik_iteration: :func:`planner.ik.ik_iteration`, one iteration of the inverse kinematics.
        curve_distance: :func:`planner.path.curve_distance`, distances to the screw path's curve.
        beyond_curve: :func:`planner.path.beyond_curve`, which positions are farther than a limit.
        pair_rates: :func:`planner.bounds.pair_rates`, how fast collision pairs' distances can change.
        proxy_bounds: :func:`planner.bounds.proxy_bounds`, lower bounds on pairs' distances from spheres and boxes.
        distance_rows: :func:`planner.avoidance.distance_rows`, the collision rows of a step.
        near_candidates: :func:`planner.bounds.near_candidates`, the pairs a configuration's rows must measure.
        carry_bounds: :func:`planner.bounds.carry_bounds`, every pair's bound carried over a step.
        candidates_at: :func:`planner.bounds.candidates_at`, the pairs that may be near a
            configuration, from bounds cached at others.
        chain_frames: the joints' placements and the spatial Jacobian of a serial chain
            (:func:`planner.kernels.chain_frames`); None: Pinocchio's ``computeJointJacobians``.
        track_step: one tracking iteration without collision rows, ``advance_target`` then
            ``joint_step`` in one call (:func:`planner.kernels.track_step`); None: the two calls.
        reconfigure_step: one reconfiguration iteration without collision rows, ``position_task``
            then ``joint_step`` (:func:`planner.kernels.reconfigure_step`); None: the two calls.
        row_step: the step with collision rows from a configuration, and the next one
            (:func:`planner.kernels.row_step`); None: :func:`planner.step.limited_step` and a clip.
        advance: the motion guard's bisection in one call, its distances from :mod:`planner.gjk`
            (:func:`planner.distance_kernels.advance`); None: the checker's own, with coal.
        clearance_candidates: which (configuration, pair) entries of a path may hold its smallest
            distance, from GJK's bounds (:func:`planner.distance_kernels.clearance_candidates`);
            None: the checker asks coal configuration by configuration.
        collision_rows: a step's distance rows in one call, GJK's distances, nearest points and
            normals (:func:`planner.distance_kernels.collision_rows`); None: coal's, pair by pair.
        rows_or_carry: ``collision_rows`` and, for a step without rows, the guard's
            ``carry_bounds``, in one call (:func:`planner.distance_kernels.rows_or_carry`);
            None: the two calls.
        verify_steps: ``rows_or_carry`` over a run of steps already taken, while each one is
            plain (:func:`planner.distance_kernels.verify_steps`); None: one call a step.
        guard_steps: the guard of each step of a polyline in one call, while the compiled
            bisection certifies it (:func:`planner.distance_kernels.guard_steps`); None: one
            guard a step.
    """

    name: str
    box_step: Callable[..., step.StepResult]
    constrained_step: Callable[..., step.StepResult]
    joint_step: Callable[..., tuple[np.ndarray, step.StepResult]]
    advance_target: Callable[..., tuple[int, np.ndarray, float, bool]]
    position_task: Callable[[np.ndarray, np.ndarray, float, float], np.ndarray]
    ik_iteration: Callable[..., tuple[float, float, np.ndarray, np.ndarray, float]]
    curve_distance: Callable[[np.ndarray, np.ndarray], np.ndarray]
    beyond_curve: Callable[..., np.ndarray]
    pair_rates: Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray]]
    proxy_bounds: Callable[..., np.ndarray]
    distance_rows: Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray]]
    near_candidates: Callable[..., np.ndarray]
    carry_bounds: Callable[..., tuple]
    candidates_at: Callable[..., np.ndarray]
    chain_frames: Callable[..., tuple[np.ndarray, np.ndarray]] | None = None
    track_step: Callable[..., tuple] | None = None
    reconfigure_step: Callable[..., tuple] | None = None
    row_step: Callable[..., tuple] | None = None
    advance: Callable[..., tuple] | None = None
    clearance_candidates: Callable[..., tuple] | None = None
    collision_rows: Callable[..., tuple] | None = None
    rows_or_carry: Callable[..., tuple] | None = None
    verify_steps: Callable[..., tuple] | None = None
    guard_steps: Callable[..., tuple] | None = None


NUMPY = Ops(
    name="numpy",
    box_step=step._box_step,
    constrained_step=step._constrained_step,
    joint_step=step.joint_step,
    advance_target=path.advance_target,
    position_task=path.position_task,
    ik_iteration=ik.ik_iteration,
    curve_distance=path.curve_distance,
    beyond_curve=path.beyond_curve,
    pair_rates=bounds.pair_rates,
    proxy_bounds=bounds.proxy_bounds,
    distance_rows=avoidance.distance_rows,
    near_candidates=bounds.near_candidates,
    carry_bounds=bounds.carry_bounds,
    candidates_at=bounds.candidates_at,
)

_lock = threading.Lock()
_chosen: str | None = None  # set by use(); None: the environment variable decides
_compiled: Ops | None = None  # the kernels, once loaded
_unavailable = ""  # why the kernels cannot be loaded (auto then stays on numpy), "" while unknown
_planned = 0.0  # seconds of planning so far in this process (for auto)
_warm: bool | None = None  # whether numba's cache holds the kernels, once looked at
_override: Ops | None = None  # set by using(): the implementation every plan takes, whatever the choice


def use(name: str | None) -> None:
    """Choose the implementation for this process: ``"auto"``, ``"numpy"`` or ``"numba"``; None: ``$PLANNER_KERNELS``.

    Raises:
        InvalidOptionError: an unknown name.
        MissingExtraError: ``"numba"`` without numba installed (or kernels that fail to compile).
    """
    global _chosen
    if name is not None and name not in CHOICES:
        raise InvalidOptionError(f"kernels {name!r} is not one of {', '.join(CHOICES)}")
    _chosen = name
    if name == "numba":
        _load()


def choice() -> str:
    """The current choice: the one given to :func:`use`, else ``$PLANNER_KERNELS``, else ``"auto"``."""
    if _chosen is not None:
        return _chosen
    value = os.environ.get(ENV_VAR, "auto").strip().lower() or "auto"
    if value not in CHOICES:
        raise InvalidOptionError(f"{ENV_VAR}={value!r} is not one of {', '.join(CHOICES)}")
    return value


@contextlib.contextmanager
def using(ops: Ops) -> Iterator[Ops]:
    """Plan with ``ops`` inside the block, whatever the choice, in every thread (for measurements).

    E.g. the numpy loop with one of its functions compiled,
    ``dataclasses.replace(NUMPY, joint_step=compiled.joint_step)`` (``compiled``: the Ops that
    :func:`for_plan` gives after ``use("numba")``), to see what that function costs in place
    (``scripts/benchmark_speed.py``). The loops take the numpy path while ``ops.track_step``
    (and the other fused kernels) are None.

    Raises:
        InvalidOptionError: ``ops`` is not an :class:`Ops` (a name such as ``"numba"`` goes to :func:`use`).
    """
    global _override
    if not isinstance(ops, Ops):
        raise InvalidOptionError(f"accel.using needs an Ops (e.g. dataclasses.replace(NUMPY, ...)), not {ops!r}")
    previous, _override = _override, ops
    try:
        yield ops
    finally:
        _override = previous


def for_plan() -> Ops:
    """The implementation the next plan runs with (loading the kernels when the choice says so)."""
    if _override is not None:
        return _override
    which = choice()
    if which == "numpy":
        return NUMPY
    if which == "numba":
        return _load()
    if _compiled is not None:
        return _compiled
    if _unavailable or _planned < AUTO_AFTER or (_planned < AUTO_AFTER_COLD and not cache_warm()):
        return NUMPY
    try:
        return _load()
    except MissingExtraError:
        return NUMPY


def cache_warm() -> bool:
    """Whether numba's disk cache seems to hold the compiled kernels (index files of both kernel modules)."""
    global _warm
    if _warm is None:
        folders = [Path(__file__).parent / "__pycache__"]
        if os.environ.get("NUMBA_CACHE_DIR"):
            folders.append(Path(os.environ["NUMBA_CACHE_DIR"]))
        _warm = all(
            any(next(folder.rglob(pattern), None) is not None for folder in folders if folder.is_dir())
            for pattern in ("kernels.*.nbi", "distance_kernels.*.nbi")
        )
    return _warm


def record(seconds: float) -> None:
    """Count ``seconds`` of planning toward :data:`AUTO_AFTER` (called by :func:`planner.plan.plan`)."""
    global _planned
    _planned += seconds


@dataclass(frozen=True)
class WarmupReport:
    """What :func:`warmup` did.

    Attributes:
        seconds: wall time of loading the kernels (numba's import, then compiling or reading the cache), s.
        already_loaded: the kernels were loaded in this process before.
    """

    seconds: float
    already_loaded: bool


def warmup() -> WarmupReport:
    """Load the kernels now, compiling them into numba's disk cache if it is cold (``python -m planner.kernels``).

    Raises:
        MissingExtraError: numba is not installed, or the kernels fail to compile.
    """
    loaded = _compiled is not None
    started = time.perf_counter()
    _load()
    return WarmupReport(time.perf_counter() - started, loaded)


def _load() -> Ops:
    """The compiled kernels, imported (and compiled or read from the cache) on first use."""
    global _compiled, _unavailable
    if _compiled is not None:
        return _compiled
    with _lock:
        if _compiled is not None:
            return _compiled
        if _unavailable:
            raise MissingExtraError(_unavailable)
        started = time.perf_counter()
        try:
            from planner import distance_kernels, kernels

            distance_kernels.warm()  # (compiled for their callers' types on first use otherwise: in a plan)
        except ImportError as err:
            _unavailable = (
                f"the compiled kernels need numba ({err}); install the extra: pip install 'sclerp-planner[fast]', "
                f"or set {ENV_VAR}=numpy"
            )
            raise MissingExtraError(_unavailable) from err
        except Exception as err:  # numba present but failing (version clash, compiler error)
            _unavailable = f"the compiled kernels failed to load: {type(err).__name__}: {err}; set {ENV_VAR}=numpy"
            logger.warning("%s", _unavailable)
            raise MissingExtraError(_unavailable) from err
        _compiled = _kernel_ops(kernels, distance_kernels)
        logger.info("planner kernels loaded in %.3f s", time.perf_counter() - started)
    return _compiled


def _kernel_ops(kernels, distance_kernels) -> Ops:
    """The kernels of the modules ``kernels`` and ``distance_kernels`` behind the numpy functions' signatures."""

    def box_step(
        J: np.ndarray,
        twist: np.ndarray,
        room_low: np.ndarray,
        room_high: np.ndarray,
        max_joint_step: float,
        singular_threshold: float,
        max_damping: float,
        null_velocity: np.ndarray | None,
    ) -> step.StepResult:
        z = np.zeros(J.shape[1]) if null_velocity is None else null_velocity
        dq, saturated, sigma_min, scale = kernels.box_step(
            J, twist, room_low, room_high, max_joint_step, singular_threshold, max_damping, z
        )
        return step.StepResult(dq, saturated, sigma_min, scale)

    def constrained_step(
        J: np.ndarray,
        twist: np.ndarray,
        room_low: np.ndarray,
        room_high: np.ndarray,
        max_joint_step: float,
        singular_threshold: float,
        max_damping: float,
        null_velocity: np.ndarray | None,
        G: np.ndarray,
        h: np.ndarray,
    ) -> step.StepResult:
        z = np.zeros(J.shape[1]) if null_velocity is None else null_velocity
        dq, saturated, sigma_min, scale, held = kernels.constrained_step(
            J, twist, room_low, room_high, max_joint_step, singular_threshold, max_damping, z, G, h
        )
        return step.StepResult(dq, saturated, sigma_min, scale, tuple(held.tolist()))

    def joint_step(
        J: np.ndarray,
        task: np.ndarray,
        q: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        max_joint_step: float,
        null_velocity: np.ndarray | None,
        singular_threshold: float = 0.04,
        max_damping: float = 0.04,
    ) -> tuple[np.ndarray, step.StepResult]:
        z = np.zeros(len(q)) if null_velocity is None else null_velocity
        q_next, dq, saturated, sigma_min, scale = kernels.joint_step(
            J, task, q, lower, upper, max_joint_step, z, singular_threshold, max_damping
        )
        return q_next, step.StepResult(dq, saturated, sigma_min, scale)

    def beyond_curve(
        positions: np.ndarray, curve: np.ndarray, limit: float, near: tuple[int, int] | None = None
    ) -> np.ndarray:
        first, last = (0, -1) if near is None else near
        return kernels.beyond_curve(np.asarray(positions, dtype=float).reshape(-1, 3), curve, limit, first, last)

    def curve_distance(positions: np.ndarray, curve: np.ndarray) -> np.ndarray:
        return kernels.curve_distance(np.asarray(positions, dtype=float).reshape(-1, 3), curve)

    return Ops(
        name="numba",
        box_step=box_step,
        constrained_step=constrained_step,
        joint_step=joint_step,
        advance_target=kernels.advance_target,
        position_task=kernels.position_task,
        ik_iteration=kernels.ik_iteration,
        curve_distance=curve_distance,
        beyond_curve=beyond_curve,
        pair_rates=kernels.pair_rates,
        proxy_bounds=kernels.proxy_bounds,
        distance_rows=kernels.distance_rows,
        near_candidates=kernels.near_candidates,
        carry_bounds=kernels.carry_bounds,
        candidates_at=kernels.candidates_at,
        chain_frames=kernels.chain_frames,
        track_step=kernels.track_step,
        reconfigure_step=kernels.reconfigure_step,
        row_step=kernels.row_step,
        advance=distance_kernels.advance,
        clearance_candidates=distance_kernels.clearance_candidates,
        collision_rows=distance_kernels.collision_rows,
        rows_or_carry=distance_kernels.rows_or_carry,
        verify_steps=distance_kernels.verify_steps,
        guard_steps=distance_kernels.guard_steps,
    )
