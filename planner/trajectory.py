r"""Time parameterization: a planned joint path, timed within velocity and acceleration limits.

:func:`time_parameterize` turns a :class:`~planner.result.Plan` or a
:class:`~planner.task.TaskPlan` into a :class:`Trajectory` — times, positions, velocities and
accelerations — that moves along the same joint path, starts and ends at rest, and keeps
|q̇ᵢ| ≤ vᵢ and |q̈ᵢ| ≤ aᵢ (limits from :func:`planner.limits.joint_limits`) everywhere.

How (each step is checked at the end, and tightened in a bounded loop if the check fails):

1. **The geometric path.** A plan is a polyline in joint space (steps ≤ 0.05 rad). Its corners
   would need infinite acceleration at any non-zero speed, so the path q(s) is a clamped cubic
   B-spline whose control points lie on the plan's polyline, evenly spaced along it (about
   the plan's median step apart; the plan's own steps are uneven, and tiny ones, where it
   converges or reconfigures, would make the curvature spiky), with knots from the chord
   length (de Boor's averaging, so ‖q'(s)‖ ≈ 1 and s is about the joint-space arc length, rad).
   It is C², starts and ends at the plan's first and last configurations, and, because a
   B-spline lies in the convex hull of each 4 consecutive control points (all on the
   polyline), it never leaves the box of joint limits. It cuts the polyline's corners.
   Where that puts the tip more than 0.6 × ``tip_tolerance`` from the planned tip path (a
   joint-space corner: a plan's reconfiguration joins, a task's waypoint), or leaves a planned
   configuration's tip that far from the spline's (a reversal), the corner is **refined**:
   the corner itself and points at 1/k of the spacing on each side of it become control points
   (k = 2 … 4), so the spline hugs the corner and the motion **slows** through it. Where even
   k = 4 is not enough the path is split there and the motion **stops** at that corner, each
   piece's B-spline passing through it. With ``stop_at_waypoints=True`` a task also stops at
   every waypoint; otherwise its waypoints are passed through (slowly where they are corners).
2. **Time-optimal parameterization** of each piece with toppra (TOPP-RA, Pham & Pham 2018;
   joint velocity and acceleration constraints, the "interpolation" discretization, ``seidel``
   solver) on a grid of the B-spline's knots with ``grid_density`` − 1 points between each two,
   from rest to rest (at least :data:`MIN_GRID_POINTS` points per piece: toppra's
   discretization is conservative by O(Δs)). Between grid points the path acceleration s̈
   is constant (toppra's ``ParametrizeConstAccel``): q̇ = q'(s) ṡ, q̈ = q'(s) s̈ + q''(s) ṡ².
3. **Rest at both ends, continuous acceleration.** The timing law s(t) is averaged over a
   window of ``ramp_time`` seconds (a moving average in time, which turns every jump of s̈
   into a ramp of that length and starts and ends the motion with q̇ = q̈ = 0 exactly); this
   lengthens each piece by ``ramp_time``. If the averaging pushes a limit up by more than
   0.1 %, the window is halved (down to 1 ms).
4. **Limits everywhere.** toppra enforces the constraints at its grid points only; between
   them q'(s), q''(s) vary. Each piece is sampled densely (at least 2 kHz, 8 samples per
   grid interval, and where s crosses a knot of the spline, a kink of q̈), the peak ratios
   r_v = max |q̇ᵢ|/vᵢ and r_a = max |q̈ᵢ|/aᵢ are measured and the
   piece's time is stretched uniformly by k = max(1, r_v, √r_a) (× (1 + 1e-4)): q(t/k) has
   velocities ÷ k and accelerations ÷ k², so the limits then hold with the margin measured.
5. **Verification** (:func:`verify_trajectory`, run by :func:`time_parameterize` and stored in
   :attr:`Trajectory.check`): sampled at 1 kHz, |q̇ᵢ| ≤ vᵢ and |q̈ᵢ| ≤ aᵢ with relative slack
   1e-6, positions inside the limits, q̇ = q̈ = 0 at both ends, and the tip (Pinocchio FK of each
   sample) within ``tip_tolerance`` (1 mm) of the planned tip path (FK of the plan's joint
   polyline, each step cut into 4), and back, each planned configuration's tip within it of
   the timed tip path. A tip check that fails refines (or splits) the path at the nearest
   configuration and starts again (at most ``max_rounds`` times); a limit check that fails
   by a peak between the dense samples stretches by what it measured. Then, if it still
   fails, :class:`TimingError`.

6. **Clearance.** When the plan was collision-checked (``plan.collision_checked``; a task:
   every segment), the timed motion must keep its ``collision_margin`` too, against the same
   checks (self-collision as ``plan.options["self_collision"]`` says, and the ``scene`` passed
   in), between samples too. The timing law s(t) never decreases and stays in [0, L], so the
   motion visits exactly the B-spline's points q(s): each piece's curve is certified, before it
   is timed, by a march of chords [s₀, s₁] (doubled where certified, halved where not): the
   curve is within δⱼ = (s₁ − s₀)²/8 · max|q''ⱼ| of the chord (q'' is piecewise linear: its
   maximum is exact), a pair's distance changes by at most (W δ)ₚ over such a deviation (W:
   the checker's displacement weights), so the chord certified by conservative advancement
   (:meth:`~planner.collision.CollisionChecker.motion_clearance`) with margin + maxₚ (W δ)ₚ
   certifies the curve with the margin (coal's distances less 1e-6 m). Where a corner is cut
   into the margin it is refined (k = 2, 4) and then split, as in step 1, in at most
   :data:`CLEARANCE_ROUNDS` rounds; then :class:`TimingError` names the pair and the time.
   :attr:`Trajectory.check` records ``collision_checked``, ``clearance_bound`` (the certified
   lower bound), ``min_clearance`` / ``closest_pair`` / ``clearance_time`` (the smallest exact
   distance found: at the chords' ends and knots, then locally refined).

The trajectory is exact: :meth:`Trajectory.sample` evaluates q(s(t)) at any time. Its arrays
hold samples at ``rate_hz``. A trajectory read back from a file has only its samples;
``sample`` then interpolates them with quintic polynomials through positions, velocities and
accelerations (what ros2_control's joint trajectory controller does with such points).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from planner.errors import InvalidOptionError, PlannerError
from planner.limits import JointLimits, joint_limits
from planner.result import Plan

logger = logging.getLogger(__name__)

__all__ = [
    "CHECK_RATE",
    "LIMIT_SLACK",
    "TIP_TOLERANCE",
    "Trajectory",
    "TrajectoryCheck",
    "TimingError",
    "time_parameterize",
    "verify_trajectory",
    "check_limits",
    "reference_duration",
    "tip_positions",
    "sample_times",
]

#: Rate (Hz) at which the verification samples a trajectory.
CHECK_RATE = 1000.0
#: Relative slack of the velocity and acceleration checks: |q̇ᵢ| ≤ vᵢ (1 + LIMIT_SLACK).
LIMIT_SLACK = 1e-6
#: Largest distance (m) of the timed tip from the planned tip path.
TIP_TOLERANCE = 1e-3
#: Share of ``tip_tolerance`` a corner may cut before the path is split (and stops) there.
CORNER_SHARE = 0.6
#: Position slack of the joint-limit check, rad or m (round-off of the B-spline's convex combinations).
POSITION_SLACK = 1e-9
#: Fewest toppra grid points per piece (short pieces get a denser grid: toppra is conservative by O(Δs)).
MIN_GRID_POINTS = 400
_MIN_RAMP = 1e-3  # s: the smallest averaging window tried
_RAMP_GROWTH = 1e-3  # the averaging may raise a peak ratio by this share before the window is halved
_STRETCH_MARGIN = 1e-4  # k is raised by this share above the measured ratios (dense sampling misses a little)


class TimingError(PlannerError):
    """A time parameterization cannot be found, or its result does not pass the verification."""


# ---------------------------------------------------------------------------------------- values


@dataclass(frozen=True)
class TrajectoryCheck:
    """What :func:`verify_trajectory` measured on a trajectory (a value; ``passed`` says if it holds).

    Attributes:
        rate_hz: the sampling rate of the check, Hz.
        samples: number of samples checked.
        peak_velocity_ratio: max over joints and samples of |q̇ᵢ| / vᵢ.
        peak_acceleration_ratio: max over joints and samples of |q̈ᵢ| / aᵢ.
        velocity_ratios: the per-joint peaks of |q̇ᵢ| / vᵢ, shape (n,).
        acceleration_ratios: the per-joint peaks of |q̈ᵢ| / aᵢ, shape (n,).
        position_margin: smallest distance of a sample to a position limit, rad or m
            (negative: outside the limits).
        end_speed: largest |q̇ᵢ| / vᵢ and |q̈ᵢ| / aᵢ at the first and last sample.
        tip_deviation: largest distance of a sample's tip from the planned tip path, m (nan if
            not checked).
        tip_tolerance: the bound on ``tip_deviation``, m.
        passed: every condition holds (ratios ≤ 1 + :data:`LIMIT_SLACK`, margin ≥ −1e-9,
            end_speed ≤ 1e-9, tip_deviation ≤ tip_tolerance, and, when ``collision_checked``,
            ``clearance_bound`` ≥ ``collision_margin``).
        message: a sentence: what holds, or what does not and where.
        worst_tip_time: time (s) of the largest tip deviation.
        collision_checked: whether the timed motion was checked for collisions (see
            :func:`check_clearance`; False when the plan was not collision-checked).
        min_clearance: the smallest exact distance (m, coal) between two checked bodies found
            along the motion (at the check's points: at most a plan step apart, denser near
            obstacles); nan when not checked.
        closest_pair: the two bodies (link or obstacle names) at ``min_clearance``.
        clearance_time: the time (s) of ``min_clearance``, or of the failure when the margin
            is not kept.
        clearance_bound: a certified lower bound (m) on every checked pair's distance over the
            whole motion, between the points too (≥ ``collision_margin`` when the check passes;
            when it fails, the distance found below the margin).
        collision_margin: the distance (m) the motion must keep: the plan's ``collision_margin``.
    """

    rate_hz: float
    samples: int
    peak_velocity_ratio: float
    peak_acceleration_ratio: float
    velocity_ratios: np.ndarray
    acceleration_ratios: np.ndarray
    position_margin: float
    end_speed: float
    tip_deviation: float
    tip_tolerance: float
    passed: bool
    message: str
    worst_tip_time: float = math.nan
    collision_checked: bool = False
    min_clearance: float = math.nan
    closest_pair: tuple[str, ...] = ()
    clearance_time: float = math.nan
    clearance_bound: float = math.nan
    collision_margin: float = math.nan


@dataclass(frozen=True)
class Trajectory:
    """A timed joint trajectory: samples of positions, velocities and accelerations.

    Attributes:
        times: sample times from 0 to :attr:`duration`, shape (k,), s.
        positions: q at each time, shape (k, n), rad or m.
        velocities: q̇, shape (k, n), rad/s or m/s.
        accelerations: q̈, shape (k, n), rad/s² or m/s².
        joint_names: the n joints.
        limits: the :class:`~planner.limits.JointLimits` it was timed with (None if unknown,
            e.g. read from a ROS JSON file).
        check: the verification of :func:`verify_trajectory` (None if not run).
        stops: times (s) at which the motion comes to rest inside the trajectory (corners and,
            with ``stop_at_waypoints``, a task's waypoints); the two ends are not listed.
        info: how it was computed: ``pieces``, ``grid_points``, ``ramp_time`` (s, per piece),
            ``stretch`` (per piece), ``solve_time`` (toppra, s), ``elapsed`` (s), ``corners``
            (indices into the plan's path where it stops), ``rounds``.
    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    joint_names: tuple[str, ...]
    limits: JointLimits | None = None
    check: TrajectoryCheck | None = None
    stops: tuple[float, ...] = ()
    info: dict[str, Any] = field(default_factory=dict)
    _evaluate: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]] | None = field(
        default=None, repr=False, compare=False
    )
    _pieces: tuple[Any, ...] = field(default=(), repr=False, compare=False)

    @property
    def duration(self) -> float:
        """Length of the trajectory, s."""
        return float(self.times[-1]) if len(self.times) else 0.0

    @property
    def exact(self) -> bool:
        """True when :meth:`sample` evaluates the time parameterization itself (not an interpolation)."""
        return self._evaluate is not None

    def sample(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, velocities and accelerations at time(s) ``t``.

        Args:
            t: a time or an array of k times, s; clipped to [0, duration].

        Returns:
            ``(q, q̇, q̈)``: each (n,) for a scalar ``t``, (k, n) for an array. Exact for a
            trajectory from :func:`time_parameterize`; for one read from a file, quintic
            Hermite interpolation of the samples (positions, velocities and accelerations
            matched at each sample time).
        """
        scalar = np.ndim(t) == 0
        ts = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        if self._evaluate is not None:
            q, qd, qdd = self._evaluate(ts)
        else:
            q, qd, qdd = _quintic_hermite(self.times, self.positions, self.velocities, self.accelerations, ts)
        return (q[0], qd[0], qdd[0]) if scalar else (q, qd, qdd)

    def resample(self, rate_hz: float) -> Trajectory:
        """The same trajectory with samples at ``rate_hz`` (and at its end time).

        Its :attr:`check` has the limit conditions measured again (on its own samples at
        :data:`CHECK_RATE`, through :meth:`sample`) and keeps this trajectory's tip deviation
        and clearance (the motion is the same).
        """
        times = sample_times(self.duration, rate_hz)
        q, qd, qdd = self.sample(times)
        out = replace(self, times=times, positions=q, velocities=qd, accelerations=qdd)
        if self.check is not None and self.limits is not None:
            limit_check = check_limits(out, self.limits)
            tip = self.check.tip_deviation
            combined = _combine(limit_check, tip, self.check.tip_tolerance, self.check.worst_tip_time)
            out = replace(out, check=_with_clearance_of(combined, self.check))
        return out

    def peak_ratios(self) -> tuple[float, float]:
        """(max |q̇ᵢ|/vᵢ, max |q̈ᵢ|/aᵢ) over the stored samples (nan without limits)."""
        if self.limits is None:
            return math.nan, math.nan
        return (
            float(np.max(np.abs(self.velocities) / self.limits.velocity)),
            float(np.max(np.abs(self.accelerations) / self.limits.acceleration)),
        )


def sample_times(duration: float, rate_hz: float) -> np.ndarray:
    """0, 1/rate, 2/rate, ... and ``duration`` itself (not repeated), s.

    Raises:
        InvalidOptionError: ``rate_hz`` is not a positive finite number.
    """
    if (
        isinstance(rate_hz, bool)
        or not isinstance(rate_hz, (int, float))
        or not (math.isfinite(rate_hz) and rate_hz > 0)
    ):
        raise InvalidOptionError(f"rate_hz = {rate_hz!r} must be a positive number of samples per second")
    count = int(math.floor(duration * rate_hz + 1e-9))
    times = np.arange(count + 1) / rate_hz
    if duration - times[-1] > 1e-12:
        times = np.append(times, duration)
    else:
        times[-1] = duration
    return times


# --------------------------------------------------------------------------- the geometric path


def _zero_curve(n: int) -> Callable[[Any], np.ndarray]:
    """A derivative of order above the spline's degree: zero, shaped like the spline's values."""
    return lambda s: np.zeros(np.shape(s) + (n,))


class _BSplinePath:
    """q(s): a clamped cubic B-spline whose control points are joint configurations (toppra's path API)."""

    def __init__(self, points: np.ndarray, origin: np.ndarray | None = None) -> None:
        from scipy.interpolate import BSpline

        self.points = points
        #: index of the plan step (its first configuration) each control point lies on
        self.origin = np.arange(len(points)) if origin is None else np.asarray(origin, dtype=int)
        chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        m = len(points)
        degree = min(3, m - 1)
        inner = [float(np.mean(chord[j + 1 : j + degree + 1])) for j in range(m - degree - 1)]
        knots = np.concatenate([[chord[0]] * (degree + 1), inner, [chord[-1]] * (degree + 1)])
        self.spline = BSpline(knots, points, degree)
        self.derivatives = [self.spline] + [
            self.spline.derivative(k) if k <= degree else _zero_curve(points.shape[1]) for k in (1, 2)
        ]
        self.knots = np.unique(knots)
        #: Greville abscissa of each control point: where the curve is closest to "being at" it.
        self.greville = np.array([np.mean(knots[i + 1 : i + degree + 1]) for i in range(m)]) if degree else chord

    def __call__(self, s: Any, order: int = 0) -> np.ndarray:
        return self.derivatives[order](s)

    @property
    def dof(self) -> int:
        return self.points.shape[1]

    @property
    def path_interval(self) -> np.ndarray:
        return np.array([self.knots[0], self.knots[-1]])

    @property
    def length(self) -> float:
        return float(self.knots[-1])

    def steps_at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The plan steps (first, last) the curve at each s lies near: those of the control points shaping it."""
        spans = np.clip(np.searchsorted(self.knots, s, side="right") - 1, 0, len(self.knots) - 2)
        m = len(self.origin)
        return self.origin[np.maximum(spans - 1, 0)], self.origin[np.minimum(spans + 4, m - 1)]


def _control_points(
    path: np.ndarray, first: int, last: int, refine: dict[int, int], spacing: float
) -> tuple[np.ndarray, np.ndarray]:
    """Control points of the piece path[first..last], and the plan step each one lies on.

    Points evenly spaced along the plan's polyline, ``spacing`` apart (rad or m, Euclidean in
    joint space; about the plan's median step), the ends included: a B-spline with evenly
    spaced knots, whose curvature the plan's uneven steps (small ones where it converges or
    reconfigures) do not make spiky. Every point is on the polyline, so inside the joint
    limits. At a configuration i with ``refine[i] = k``, i itself and points at spacing / k on
    each side of it replace the even points nearer than 1.5 × spacing / k: the B-spline then
    cuts that corner about k times less (and the motion slows through it instead of stopping).
    """
    piece = path[first : last + 1]
    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(piece, axis=0), axis=1))])
    length = float(chord[-1])
    count = max(1, int(math.ceil(length / spacing - 1e-9)))
    u = np.linspace(0.0, length, count + 1)
    for i, k in refine.items():
        if first < i < last:
            c, h = float(chord[i - first]), spacing / k
            u = u[np.abs(u - c) >= 1.5 * h]
            u = np.concatenate([u, [c - h, c, c + h]])
    u = np.unique(np.clip(u, 0.0, length))
    segment = np.clip(np.searchsorted(chord, u, side="right") - 1, 0, len(piece) - 2)
    span = np.where(chord[segment + 1] > chord[segment], chord[segment + 1] - chord[segment], 1.0)
    frac = (u - chord[segment]) / span
    points = piece[segment] + frac[:, None] * (piece[segment + 1] - piece[segment])
    return points, first + segment


def _vertex_parameters(path: np.ndarray, first: int, last: int, spline: _BSplinePath, points: np.ndarray) -> np.ndarray:
    """The spline parameter nearest to each configuration path[first..last] (by arc length along the polyline).

    A control point's spline parameter is its Greville abscissa; between control points the
    arc length along the polyline is mapped linearly.
    """
    piece = path[first : last + 1]
    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(piece, axis=0), axis=1))])
    segment = spline.origin - first  # arc length of each control point along the polyline (they lie on it)
    on_line = chord[segment] + np.linalg.norm(points - piece[segment], axis=1)
    return np.interp(chord, on_line, spline.greville)


# ------------------------------------------------------------------------------ the timing law


@dataclass
class _Timing:
    """s(t) of one piece: toppra's grid and ṡ there, constant s̈ between, averaged over ``ramp``, stretched by k.

    t ∈ [0, (t_N + ramp) k] maps to the raw law at τ = t/k − ramp/2, averaged over [τ − ramp/2, τ + ramp/2].
    """

    grid: np.ndarray  # (N+1,) s at the grid points
    sd: np.ndarray  # (N+1,) ṡ at the grid points
    ramp: float = 0.0
    stretch: float = 1.0

    def __post_init__(self) -> None:
        ds = np.diff(self.grid)
        speed = self.sd[:-1] + self.sd[1:]
        self.dt = 2.0 * ds / np.where(speed > 0, speed, np.inf)
        if np.any(speed <= 0):
            raise TimingError("toppra's profile stops inside a piece (ṡ = 0 at two neighbouring grid points)")
        self.t = np.concatenate([[0.0], np.cumsum(self.dt)])
        self.sdd = (self.sd[1:] ** 2 - self.sd[:-1] ** 2) / (2.0 * ds)
        dt = self.dt
        self.S = np.concatenate(
            [[0.0], np.cumsum(self.grid[:-1] * dt + 0.5 * self.sd[:-1] * dt**2 + self.sdd * dt**3 / 6)]
        )

    @property
    def raw_duration(self) -> float:
        return float(self.t[-1])

    @property
    def duration(self) -> float:
        return (self.raw_duration + self.ramp) * self.stretch

    def _raw(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(s, ṡ, s̈, ∫s) of the unaveraged law at times tau (0 before the start, at rest at the end after it)."""
        T, L = self.raw_duration, float(self.grid[-1])
        i = np.clip(np.searchsorted(self.t, tau, side="right") - 1, 0, len(self.dt) - 1)
        x = np.clip(tau, 0.0, T) - self.t[i]
        s = self.grid[i] + self.sd[i] * x + 0.5 * self.sdd[i] * x * x
        v = self.sd[i] + self.sdd[i] * x
        a = np.where((tau >= 0.0) & (tau < T), self.sdd[i], 0.0)
        integral = self.S[i] + self.grid[i] * x + 0.5 * self.sd[i] * x * x + self.sdd[i] * x**3 / 6
        before, after = tau < 0.0, tau > T
        s = np.where(before, 0.0, s)
        v = np.where(before | after, 0.0, v)
        integral = np.where(before, 0.0, np.where(after, self.S[-1] + L * (tau - T), integral))
        return s, v, a, integral

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, ṡ, s̈) at piece times t (s)."""
        k = self.stretch
        tau = np.asarray(t, dtype=float) / k
        if self.ramp <= 0.0:
            s, v, a, _ = self._raw(tau)
        else:
            h = self.ramp
            s1, v1, _, i1 = self._raw(tau)
            s0, v0, _, i0 = self._raw(tau - h)
            s, v, a = (i1 - i0) / h, (s1 - s0) / h, (v1 - v0) / h
        return s, v / k, a / (k * k)

    def check_times(self, rate: float) -> np.ndarray:
        """Dense times for measuring peaks: ``rate`` Hz, and 8 in each grid interval (also shifted by the ramp)."""
        T = self.duration
        inside = (self.t[:-1, None] + self.dt[:, None] * (np.arange(8) / 8.0)[None, :]).ravel()
        inside = np.concatenate([inside, [self.raw_duration]])
        if self.ramp > 0:
            inside = np.concatenate([inside, inside + self.ramp])
        uniform = np.linspace(0.0, T, max(int(math.ceil(T * rate)), 16) + 1)
        return np.unique(np.clip(np.concatenate([uniform, inside * self.stretch]), 0.0, T))


@dataclass
class _Piece:
    """One rest-to-rest part of a trajectory: its path, its timing law, where it starts in time and in the plan."""

    path: _BSplinePath
    timing: _Timing
    first: int  # index into the (deduplicated) plan path of its first configuration
    last: int
    start_time: float = 0.0

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(s, q, q̇, q̈) at piece times t."""
        s, sd, sdd = self.timing(t)
        s = np.clip(s, 0.0, self.path.length)
        d1 = self.path(s, 1)
        return s, self.path(s, 0), d1 * sd[:, None], d1 * sdd[:, None] + self.path(s, 2) * (sd * sd)[:, None]


def _evaluator(pieces: Sequence[_Piece]) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    starts = np.array([p.start_time for p in pieces])

    def evaluate(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        which = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(pieces) - 1)
        n = pieces[0].path.dof
        q, qd, qdd = np.empty((len(t), n)), np.empty((len(t), n)), np.empty((len(t), n))
        for j, piece in enumerate(pieces):
            mask = which == j
            if np.any(mask):
                _, q[mask], qd[mask], qdd[mask] = piece.evaluate(t[mask] - piece.start_time)
        return q, qd, qdd

    return evaluate


# ----------------------------------------------------------------------------------- toppra


def _toppra():
    """Import toppra (slow: it imports scipy and matplotlib) with its INFO chatter kept quiet."""
    import toppra
    import toppra.algorithm
    import toppra.constraint

    logging.getLogger("toppra").setLevel(max(logging.WARNING, logging.getLogger(__name__).getEffectiveLevel()))
    return toppra


def _grid(path: _BSplinePath, density: int, at_least: int = 0) -> np.ndarray:
    """The knots with ``density`` − 1 points between each two (more, evenly, for at least ``at_least`` points)."""
    knots = path.knots
    density = max(density, math.ceil(at_least / max(len(knots) - 1, 1)))
    parts = [knots] + [knots[:-1] + np.diff(knots) * (j / density) for j in range(1, density)]
    return np.unique(np.concatenate(parts))


def _constraints(limits: JointLimits) -> list[Any]:
    """The joint velocity and acceleration constraints ("interpolation" discretization) for ``limits``."""
    toppra = _toppra()
    v, a = np.asarray(limits.velocity), np.asarray(limits.acceleration)
    return [
        toppra.constraint.JointVelocityConstraint(np.column_stack([-v, v])),
        toppra.constraint.JointAccelerationConstraint(
            np.column_stack([-a, a]), discretization_scheme=toppra.constraint.DiscretizationType.Interpolation
        ),
    ]


def _solve(path: _BSplinePath, constraints: list[Any], grid: np.ndarray) -> np.ndarray:
    """ṡ at the grid points of the time-optimal rest-to-rest law (toppra), (N+1,)."""
    toppra = _toppra()
    algorithm = toppra.algorithm.TOPPRA(constraints, path, gridpoints=grid, solver_wrapper="seidel")
    _, sd, _ = algorithm.compute_parameterization(0.0, 0.0)
    if sd is None or not np.all(np.isfinite(sd)):
        raise TimingError(
            f"toppra found no time parameterization of a path piece of {path.length:.4g} rad on {len(grid)} grid "
            f"points ({algorithm.problem_data.return_code})"
        )
    return np.asarray(sd, dtype=float)


def _peaks(piece: _Piece, limits: JointLimits, rate: float) -> tuple[float, float]:
    """(max |q̇|/v, max |q̈|/a) of a piece, sampled densely (:meth:`_Timing.check_times`).

    Also at the times the path parameter crosses the spline's knots, where the third
    derivative of q(s) jumps and |q̈| can peak in a kink (found by interpolating the dense
    samples' s, which increases with t).
    """
    times = piece.timing.check_times(rate)
    s, _, qd, qdd = piece.evaluate(times)
    order = np.concatenate([[True], np.diff(s) > 0])
    at_knots = np.interp(piece.path.knots, s[order], times[order])
    _, _, qd_k, qdd_k = piece.evaluate(at_knots)
    qd, qdd = np.vstack([qd, qd_k]), np.vstack([qdd, qdd_k])
    return float(np.max(np.abs(qd) / limits.velocity)), float(np.max(np.abs(qdd) / limits.acceleration))


def _time_piece(
    path: _BSplinePath, limits: JointLimits, constraints: list[Any], density: int, ramp: float, rate: float
) -> _Timing:
    """The timing law of one piece (steps 2–4 of the module docstring)."""
    grid = _grid(path, density, MIN_GRID_POINTS)
    try:
        sd = _solve(path, constraints, grid)
    except TimingError:  # a badly conditioned grid: once more on a finer one
        grid = _grid(path, 2 * density, 2 * MIN_GRID_POINTS)
        sd = _solve(path, constraints, grid)
    piece = _Piece(path, _Timing(grid, sd), 0, 0)
    rv0, ra0 = _peaks(piece, limits, rate)
    window = ramp
    for _ in range(64):  # halve the window down to _MIN_RAMP at most (ramp / 2**64 is far below it)
        piece.timing = _Timing(grid, sd, ramp=window)
        rv, ra = _peaks(piece, limits, rate)
        grown = max(rv / max(rv0, 1e-300), math.sqrt(ra / max(ra0, 1e-300)))
        if grown <= 1.0 + _RAMP_GROWTH or window <= _MIN_RAMP:
            break
        window = max(window / 2.0, _MIN_RAMP)
    piece.timing.stretch = max(1.0, rv, math.sqrt(ra)) * (1.0 + _STRETCH_MARGIN)
    return piece.timing


# ------------------------------------------------------------------------------ path pieces


def tip_positions(robot: Any, configs: np.ndarray) -> np.ndarray:
    """Tip positions FK(q)[:3, 3] of many configurations (k, n), base frame, (k, 3), m.

    The same as ``robot.fk`` row by row, with Pinocchio called directly (no per-call checks);
    the base frame's constant offset is taken from one ``robot.fk`` call.
    """
    configs = np.asarray(configs, dtype=float)
    if not all(hasattr(robot, a) for a in ("model", "tip_frame_id", "to_pinocchio")) or len(configs) == 0:
        return np.array([robot.fk(q)[:3, 3] for q in configs]).reshape(-1, 3)
    import pinocchio as pin

    model, data, frame = robot.model, robot.model.createData(), robot.tip_frame_id
    out = np.empty((len(configs), 3))
    for k, q in enumerate(configs):
        pin.forwardKinematics(model, data, robot.to_pinocchio(q))
        out[k] = pin.updateFramePlacement(model, data, frame).translation
    pin.forwardKinematics(model, data, robot.to_pinocchio(configs[0]))
    offset = robot.fk(configs[0]) @ np.linalg.inv(pin.updateFramePlacement(model, data, frame).homogeneous)
    return out @ offset[:3, :3].T + offset[:3, 3]


def _planned_tip_curve(robot: Any, path: np.ndarray, cuts: int = 4) -> np.ndarray:
    """Tip positions along the plan's joint polyline, each step cut into ``cuts``, ((m·cuts)+1, 3), m."""
    frac = np.arange(cuts) / cuts
    configs = (path[:-1, None, :] + frac[None, :, None] * np.diff(path, axis=0)[:, None, :]).reshape(-1, path.shape[1])
    return tip_positions(robot, np.vstack([configs, path[-1:]]))


def _distances_to_curve(points: np.ndarray, curve: np.ndarray, first: np.ndarray, width: int) -> np.ndarray:
    """Distance of each point to the polyline ``curve``, over segments first[i] .. first[i] + width − 1, m."""
    width = int(max(1, min(width, len(curve) - 1)))
    count = len(curve) - 1
    idx = np.clip(first[:, None] + np.arange(width)[None, :], 0, count - 1)
    a, b = curve[idx], curve[idx + 1]
    ab = b - a
    rel = points[:, None, :] - a
    length2 = np.einsum("kij,kij->ki", ab, ab)
    u = np.clip(np.einsum("kij,kij->ki", rel, ab) / np.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    gap = rel - u[..., None] * ab
    return np.sqrt(np.einsum("kij,kij->ki", gap, gap)).min(axis=1)


_CUTS = 4  # each plan step is cut into this many chords for the planned tip curve
_MARGIN_STEPS = 2  # plan steps searched on each side of a sample's window


def _near_curve(points: np.ndarray, curve: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance of each point to the planned tip curve over the plan steps lo[i] .. hi[i] (and a margin), m."""
    lo, hi = np.asarray(lo) - _MARGIN_STEPS, np.asarray(hi) + _MARGIN_STEPS
    out = np.empty(len(points))
    for k in range(0, len(points), 256):  # chunks of neighbouring samples share a window width
        part = slice(k, k + 256)
        width = int(np.max(hi[part] - lo[part])) + 1
        out[part] = _distances_to_curve(points[part], curve, lo[part] * _CUTS, width * _CUTS)
    return out


def _corner_cuts(
    robot: Any, path: np.ndarray, curve: np.ndarray, splits: list[int], refine: dict[int, int], spacing: float
) -> dict[int, float]:
    """How far (m) each piece's B-spline strays from the planned tip path around each inner configuration.

    Both ways: the spline's tip at the configuration's place on it (:func:`_vertex_parameters`)
    from the planned tip path, and the configuration's own tip from the spline's tip curve
    around there (a reversal, where the curve turns back early, shows in the second only).
    """
    cuts: dict[int, float] = {}
    for a, b in zip(splits[:-1], splits[1:]):
        if b - a < 2:
            continue
        points, origin = _control_points(path, a, b, refine, spacing)
        spline = _BSplinePath(points, origin)
        params = _vertex_parameters(path, a, b, spline, points)[1:-1]
        inner = np.arange(a + 1, b)
        lo, hi = spline.steps_at(params)
        away = _near_curve(tip_positions(robot, spline(params)), curve, lo, hi)
        # the spline's tip curve around each configuration: 9 points over ± 1.5 spacing of parameter
        offsets = np.linspace(-1.5, 1.5, 9) * spacing
        around = np.clip(params[:, None] + offsets[None, :], 0.0, spline.length)
        ring = tip_positions(robot, spline(around.ravel())).reshape(len(params), len(offsets), 3)
        targets = tip_positions(robot, path[inner])
        missed = np.array(
            [
                _distances_to_curve(t[None], r, np.zeros(1, dtype=int), len(offsets) - 1)[0]
                for t, r in zip(targets, ring)
            ]
        )
        cuts.update({int(i): float(max(d, e)) for i, d, e in zip(inner, away, missed)})
    return cuts


#: Largest corner refinement (1/k of the neighbouring steps) before the motion stops at a corner instead.
MAX_REFINE = 4


def _shape_corners(
    robot: Any, path: np.ndarray, curve: np.ndarray, splits: list[int], limit: float, spacing: float
) -> tuple[list[int], dict[int, int]]:
    """Refine the corners the B-spline cuts by more than ``limit``; split (stop) where refining is not enough.

    Bounded: each round at least doubles a corner's refinement, up to :data:`MAX_REFINE`.
    """
    refine: dict[int, int] = {}
    splits = list(splits)
    for _ in range(2 + int(math.log2(MAX_REFINE))):
        bad = {i: d for i, d in _corner_cuts(robot, path, curve, splits, refine, spacing).items() if d > limit}
        if not bad:
            break
        for i, d in bad.items():
            k = refine.get(i, 1)
            if k >= MAX_REFINE:
                refine.pop(i)
                splits = sorted(set(splits) | {i})
            else:
                refine[i] = min(MAX_REFINE, max(2 * k, math.ceil(k * d / (0.5 * limit))))
    return splits, refine


# ----------------------------------------------------------------------------- the checks


def check_limits(traj: Trajectory, limits: JointLimits, rate_hz: float = CHECK_RATE) -> TrajectoryCheck:
    """The limit part of the verification: sampled at ``rate_hz`` through :meth:`Trajectory.sample`.

    Returns:
        A :class:`TrajectoryCheck` with ``tip_deviation`` nan (see :func:`verify_trajectory`).
    """
    times = sample_times(traj.duration, rate_hz)
    q, qd, qdd = traj.sample(times)
    v_ratio = np.max(np.abs(qd), axis=0) / limits.velocity
    a_ratio = np.max(np.abs(qdd), axis=0) / limits.acceleration
    margin = float(np.min(np.minimum(q - limits.lower, limits.upper - q)))
    ends = np.vstack([np.abs(qd[[0, -1]]) / limits.velocity, np.abs(qdd[[0, -1]]) / limits.acceleration])
    rv, ra, end = float(np.max(v_ratio)), float(np.max(a_ratio)), float(np.max(ends))
    problems = []
    if rv > 1.0 + LIMIT_SLACK:
        j = int(np.argmax(v_ratio))
        problems.append(f"|q̇| reaches {rv:.6g} × the velocity limit ({traj.joint_names[j]})")
    if ra > 1.0 + LIMIT_SLACK:
        j = int(np.argmax(a_ratio))
        problems.append(f"|q̈| reaches {ra:.6g} × the acceleration limit ({traj.joint_names[j]})")
    if margin < -POSITION_SLACK:
        problems.append(f"a position is {-margin:.3g} outside the joint limits")
    if end > 1e-9:
        problems.append(f"not at rest at an end (|q̇|/v or |q̈|/a = {end:.3g})")
    passed = not problems
    message = (
        f"within the limits at {len(times)} samples ({rate_hz:g} Hz): peak |q̇|/v {rv:.4f}, peak |q̈|/a {ra:.4f}, "
        "at rest at both ends"
        if passed
        else "; ".join(problems) + f" (sampled at {rate_hz:g} Hz)"
    )
    return TrajectoryCheck(
        rate_hz=float(rate_hz),
        samples=len(times),
        peak_velocity_ratio=rv,
        peak_acceleration_ratio=ra,
        velocity_ratios=v_ratio,
        acceleration_ratios=a_ratio,
        position_margin=margin,
        end_speed=end,
        tip_deviation=math.nan,
        tip_tolerance=math.nan,
        passed=passed,
        message=message,
    )


def _combine(limit: TrajectoryCheck, tip: float, tolerance: float, worst_time: float) -> TrajectoryCheck:
    ok = limit.passed and tip <= tolerance
    words = [limit.message] if limit.passed or not math.isnan(tip) else [limit.message]
    if math.isfinite(tip):
        if tip <= tolerance:
            words.append(f"tip within {tip * 1e3:.3f} mm of the planned tip path (tolerance {tolerance * 1e3:g} mm)")
        else:
            words.append(
                f"the tip strays {tip * 1e3:.3f} mm from the planned tip path at t = {worst_time:.3f} s "
                f"(tolerance {tolerance * 1e3:g} mm)"
            )
    return replace(
        limit,
        tip_deviation=tip,
        tip_tolerance=tolerance,
        passed=ok,
        message="; ".join(words),
        worst_tip_time=worst_time,
    )


def verify_trajectory(
    traj: Trajectory,
    robot: Any,
    plan: Plan | Any,
    limits: JointLimits | None = None,
    rate_hz: float = CHECK_RATE,
    tip_tolerance: float = TIP_TOLERANCE,
) -> TrajectoryCheck:
    """Check a trajectory against its limits and the planned motion, sampled at ``rate_hz``.

    Conditions: |q̇ᵢ| ≤ vᵢ and |q̈ᵢ| ≤ aᵢ at every sample (relative slack :data:`LIMIT_SLACK`),
    positions inside the joint limits, q̇ = q̈ = 0 at both ends, and every sample's tip
    (``robot.fk``) within ``tip_tolerance`` of the planned tip path: the polyline through FK of
    the plan's joint path with each step cut into 4 (searched near the sample's place on the path).

    Args:
        traj: the trajectory.
        robot: the :class:`planner.Robot` (FK of the samples and of the plan).
        plan: the :class:`~planner.result.Plan` or :class:`~planner.task.TaskPlan` it times.
        limits: the limits to check against (default ``traj.limits``).
        rate_hz: sampling rate, Hz.
        tip_tolerance: bound on the tip's distance from the planned tip path, m.

    Returns:
        A :class:`TrajectoryCheck` (``passed`` says whether every condition holds).
    """
    limits = limits if limits is not None else traj.limits
    if limits is None:
        raise InvalidOptionError("verify_trajectory needs limits: the trajectory records none")
    limit_check = check_limits(traj, limits, rate_hz)
    path = _deduplicated(np.asarray(plan.path, dtype=float))
    curve = _planned_tip_curve(robot, path, _CUTS)
    times = sample_times(traj.duration, rate_hz)
    q, _, _ = traj.sample(times)
    lo, hi = _nearest_steps(traj, times, path, q)
    tips = tip_positions(robot, q)
    dist = _near_curve(tips, curve, lo, hi)
    worst = int(np.argmax(dist))
    # and back: every planned configuration's tip near the timed tip curve (nothing skipped)
    missed, where = _missed_configurations(curve[::_CUTS], tips, lo, hi)
    if missed > dist[worst]:
        return _combine(limit_check, missed, tip_tolerance, float(times[where]))
    return _combine(limit_check, float(dist[worst]), tip_tolerance, float(times[worst]))


def _missed_configurations(
    planned: np.ndarray, tips: np.ndarray, first: np.ndarray, last: np.ndarray
) -> tuple[float, int]:
    """Largest distance of a planned configuration's tip from the timed tip polyline, and a sample near it.

    Sample k lies near the plan steps first[k] .. last[k]; configuration i is compared with the
    samples whose steps come within 2 of i (all samples when the steps do not increase along
    the trajectory).
    """
    monotone = bool(np.all(np.diff(first) >= 0) and np.all(np.diff(last) >= 0))
    worst, where = 0.0, 0
    for i, point in enumerate(planned):
        if monotone:
            lo, hi = int(np.searchsorted(last, i - 2)), int(np.searchsorted(first, i + 3))
        else:
            lo, hi = 0, len(tips)
        lo, hi = max(0, min(lo, len(tips) - 2)), max(min(hi, len(tips)), lo + 2)
        a, b = tips[lo : hi - 1], tips[lo + 1 : hi]
        ab, ap = b - a, point - a
        u = np.clip(np.einsum("ij,ij->i", ap, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0.0, 1.0)
        gap = np.linalg.norm(ap - u[:, None] * ab, axis=1)
        j = int(np.argmin(gap))
        if gap[j] > worst:
            worst, where = float(gap[j]), lo + j
    return worst, where


def _nearest_steps(
    traj: Trajectory, times: np.ndarray, path: np.ndarray, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For each sample, the plan steps (first, last) it lies near.

    From the B-spline's control points shaping it; for a trajectory read from a file (no
    pieces), the 3 steps on each side of the nearest configuration in joint space.
    """
    if traj._pieces:
        first, last = np.empty(len(times), dtype=int), np.empty(len(times), dtype=int)
        starts = np.array([p.start_time for p in traj._pieces])
        which = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(traj._pieces) - 1)
        for j, piece in enumerate(traj._pieces):
            mask = which == j
            if np.any(mask):
                s, _, _ = piece.timing(times[mask] - piece.start_time)
                first[mask], last[mask] = piece.path.steps_at(s)
        return first, last
    out = np.empty(len(q), dtype=int)
    for lo in range(0, len(q), 512):  # chunk by chunk
        chunk = q[lo : lo + 512]
        out[lo : lo + 512] = np.argmin(((chunk[:, None, :] - path[None]) ** 2).sum(axis=2), axis=1)
    return out - 3, out + 3


# ------------------------------------------------------------------------------- the clearance

#: Most chords :func:`_certify_piece` tries on one piece before it gives up (reason ``"budget"``).
MAX_CHORDS = 5000
#: Shortest chord (in the path parameter s, rad) tried before a piece is called ``"unresolved"``.
_MIN_CHORD = 1e-7
#: A chord whose deviation bound adds more than this (m) to the margin is halved without a query.
_MAX_EXTRA = 0.02
#: Rounds of the local search (9 points, ± spacing / 4^k) for the smallest distance of the closest pair.
_LOCAL_ROUNDS = 4
#: Rounds of corner refinement (then splits) that make the pieces keep the margin, before any timing.
CLEARANCE_ROUNDS = 3 * (1 + int(math.log2(MAX_REFINE)))


@dataclass(frozen=True)
class _Collisions:
    """What the timed motion is checked against: a checker (None: not checked), the margin (m), a phrase."""

    checker: Any
    margin: float
    what: str


@dataclass(frozen=True)
class _PieceClearance:
    """The clearance of one piece's B-spline q(s), s ∈ [0, L] (see :func:`_certify_piece`).

    ``ok``: every pair keeps ``margin`` over the whole curve. ``bound``: the certified lower
    bound (m) when ok, else the distance found below the margin. ``smallest`` / ``pair`` /
    ``at_s``: the smallest exact distance at the check's points, its pair and parameter
    (when not ok: the failure's pair and parameter).
    """

    ok: bool
    bound: float
    smallest: float
    pair: tuple[str, str]
    at_s: float
    reason: str
    queries: int
    chords: int


def _collision_setup(plan: Any, robot: Any, scene: Any) -> _Collisions:
    """The checker the timed motion is certified with: the plan's checks (and ``scene``), or None with the reason.

    The plan was checked when ``plan.collision_checked`` (a TaskPlan: every segment's); its
    options give ``collision_margin`` and ``self_collision``. A scene given for a plan that
    was not checked is checked all the same (with self-collision as the plan's options say).
    """
    from planner.errors import CollisionError
    from planner.plan import PlanOptions
    from planner.scene import Scene

    if scene is not None and not isinstance(scene, Scene):
        raise InvalidOptionError(f"scene must be a planner.Scene or None; got {type(scene).__name__}")
    segments = getattr(plan, "segments", None)
    if segments:
        checked, options = all(seg.collision_checked for seg in segments), dict(segments[0].options)
    else:
        checked, options = bool(getattr(plan, "collision_checked", False)), dict(getattr(plan, "options", {}) or {})
    margin = float(options.get("collision_margin", PlanOptions().collision_margin))
    self_collision = bool(options.get("self_collision", True))
    if not checked and scene is None:
        return _Collisions(None, margin, "the plan was not collision-checked")
    try:
        model = getattr(robot, "collision_model", None)
    except CollisionError:
        if scene is not None:
            raise
        return _Collisions(None, margin, "the robot has no collision model for this chain")
    if model is None or not model.has_geometry:
        if scene is not None and model is None:
            raise InvalidOptionError(f"a scene was given but {type(robot).__name__} has no collision model")
        if scene is None:
            return _Collisions(None, margin, "the robot has no collision geometry")
    checker = model.cached_checker(scene, self_collision)
    if checker.n_pairs == 0:
        return _Collisions(None, margin, "no pair of bodies to check")
    parts = (["self-collision"] if self_collision else []) + (
        [f"{len(scene.names)} obstacle(s)"] if scene is not None else ["no scene given"]
    )
    return _Collisions(checker, margin, ", ".join(parts))


def _max_curvature(spline: _BSplinePath, s0: float, s1: float) -> np.ndarray:
    """The maximum over s ∈ [s0, s1] of |q''ⱼ(s)|, (n,), exact.

    For a cubic B-spline q'' is linear on each knot span (constant for a quadratic one, zero
    for a polyline), so its extremes are at s0, s1 and on both sides of the knots between.
    """
    if spline.spline.k < 2:
        return np.zeros(spline.dof)
    inner = spline.knots[(spline.knots > s0) & (spline.knots < s1)]
    at = np.concatenate([[s0, s1], inner, np.nextafter(inner, -np.inf)])
    return np.max(np.abs(spline(at, 2)), axis=0)


def _certify_piece(checker: Any, spline: _BSplinePath, margin: float, spacing: float) -> _PieceClearance:
    r"""Certify that the curve q(s), s ∈ [0, L], keeps every pair of ``checker`` at ≥ ``margin`` (m).

    A march along s by chords [s₀, s₁] of adaptive length h = s₁ − s₀ (doubled after each
    certified chord, halved after each refused one). On a chord the curve deviates from the
    straight segment q(s₀) → q(s₁) (at the same fraction) by at most

    .. math:: \delta_j = \tfrac{h^2}{8} \max_{[s_0, s_1]} |q''_j|

    per joint (linear interpolation's error bound; the maximum is exact, :func:`_max_curvature`),
    and a pair's distance changes by at most (W δ)_p between two configurations that differ by
    ≤ δ (W: the checker's per-pair displacement weights, Schwarzer, Saha & Latombe 2005). So
    the chord is certified by :meth:`~planner.collision.CollisionChecker.motion_clearance` with
    margin + maxₚ (W δ)ₚ, and then the curve keeps the margin over [s₀, s₁]. Far from
    everything the checker's distance cache certifies long chords without a distance query.
    A refused chord whose end (a point of the curve) is below the margin itself is a violation.
    """
    length = spline.length
    s, h = 0.0, spacing
    q_s = spline(np.array([0.0]))[0]
    ends, bound, queries, chords = [0.0], math.inf, 0, 0

    def failed(reason: str, distance: float, pair: tuple[str, str], at: float) -> _PieceClearance:
        return _PieceClearance(False, float(distance), float(distance), tuple(pair), float(at), reason, queries, chords)

    while s < length:
        if chords >= MAX_CHORDS:
            return failed("budget", bound, ("", ""), s)
        chords += 1
        s1 = min(length, s + h)
        if length - s1 <= 1e-12 * max(length, 1.0):
            s1 = length
        q_e = spline(np.array([s1]))[0]
        deviation = (s1 - s) ** 2 / 8.0 * _max_curvature(spline, s, s1)
        weights = checker._weights_for(np.abs(q_s) + deviation, np.abs(q_e) + deviation)
        extra = float(np.max(weights @ deviation)) if len(weights) else 0.0
        if extra > _MAX_EXTRA and s1 - s > _MIN_CHORD:
            h = 0.5 * (s1 - s)
            continue
        check = checker.motion_clearance(q_s, q_e, margin + extra)
        queries += check.queries
        if check.clear:
            if check.min_distance - extra < bound:
                bound = check.min_distance - extra
            h = 2.0 * (s1 - s)
            s, q_s = s1, q_e
            ends.append(s1)
            continue
        if check.reason == "violated" and check.at in (0.0, 1.0) and check.min_distance < margin:
            return failed("violated", check.min_distance, check.pair, s if check.at == 0.0 else s1)
        if s1 - s <= _MIN_CHORD:
            return failed(check.reason, check.min_distance, check.pair, s + (check.at or 0.0) * (s1 - s))
        h = 0.5 * (s1 - s)
    # the smallest exact distance: at the chords' ends and the knots (about a plan step apart), the pairs
    # the cache cannot rule out; then that pair alone, finer, around the smallest
    smallest, index, at_s = math.inf, -1, 0.0
    points = np.union1d(np.asarray(ends), spline.knots)
    for s, q in zip(points, spline(points)):
        near = checker.near_pairs(q, smallest)
        if near.size:
            d = checker.distances(q, near)
            queries += len(near)
            k = int(np.argmin(d.distance))
            if d.distance[k] < smallest:
                smallest, index, at_s = float(d.distance[k]), int(d.pairs[k]), float(s)
    width = spacing
    for _ in range(_LOCAL_ROUNDS):
        around = np.clip(at_s + width * np.linspace(-1.0, 1.0, 9), 0.0, length)
        for s, q in zip(around, spline(around)):
            d = checker.distances(q, [index])
            queries += 1
            if d.distance[0] < smallest:
                smallest, at_s = float(d.distance[0]), float(s)
        width /= 4.0
    pair = checker.pair_names[index] if index >= 0 else ("", "")
    return _PieceClearance(True, bound, smallest, tuple(pair), at_s, "clear", queries, chords)


def _corner_near(path: np.ndarray, first: int, last: int, spline: _BSplinePath, s: float) -> int | None:
    """The inner configuration of the piece path[first..last] whose place on the spline is nearest s (None: none)."""
    if last - first < 2:
        return None
    params = _vertex_parameters(path, first, last, spline, spline.points)[1:-1]
    return first + 1 + int(np.argmin(np.abs(params - s)))


def _clear_corners(
    collisions: _Collisions,
    path: np.ndarray,
    splits: list[int],
    refine: dict[int, int],
    spacing: float,
    cache: dict[Any, _PieceClearance],
    stats: dict[str, Any],
) -> tuple[list[int], list[tuple[int, int, _BSplinePath, _PieceClearance | None]]]:
    """The pieces' B-splines, each certified to keep the margin; corners refined (then split) where one does not.

    Bounded: at most :data:`CLEARANCE_ROUNDS` rounds, each refining, per piece that fails, the
    configuration nearest the failure (k doubled up to :data:`MAX_REFINE`, then a split:
    the motion stops there and each side's B-spline passes through it). ``refine`` is
    updated in place; a piece that still fails is returned with its failure.
    """
    started = time.perf_counter()
    built: list[tuple[int, int, _BSplinePath, _PieceClearance | None]] = []
    for round_ in range(CLEARANCE_ROUNDS + 1):
        built = []
        for a, b in zip(splits[:-1], splits[1:]):
            spline = _BSplinePath(*_control_points(path, a, b, refine, spacing))
            result = None
            if collisions.checker is not None:
                key = (a, b, tuple(sorted((i, k) for i, k in refine.items() if a < i < b)))
                if key not in cache:
                    cache[key] = _certify_piece(collisions.checker, spline, collisions.margin, spacing)
                    stats["queries"] += cache[key].queries
                    stats["chords"] += cache[key].chords
                result = cache[key]
            built.append((a, b, spline, result))
        failures = [(a, b, spline, r) for a, b, spline, r in built if r is not None and not r.ok]
        if not failures or round_ == CLEARANCE_ROUNDS:
            break
        changed = False
        for a, b, spline, r in failures:
            i = _corner_near(path, a, b, spline, r.at_s)
            if i is None:
                continue
            changed = True
            if refine.get(i, 1) < MAX_REFINE:
                refine[i] = min(MAX_REFINE, 2 * refine.get(i, 1))
            else:
                refine.pop(i, None)
                splits = sorted(set(splits) | {i})
        stats["fixes"] += int(changed)
        if not changed:
            break
    stats["seconds"] += time.perf_counter() - started
    return splits, built


def _time_of(piece: _Piece, s: float) -> float:
    """The trajectory time (s) at which the piece's path parameter reaches s (bisection: s(t) does not decrease)."""
    lo, hi = 0.0, piece.timing.duration
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if piece.timing(np.array([mid]))[0][0] < s:
            lo = mid
        else:
            hi = mid
    return piece.start_time + 0.5 * (lo + hi)


def _with_clearance(
    check: TrajectoryCheck, collisions: _Collisions, pieces: Sequence[_Piece], results: Sequence[Any]
) -> TrajectoryCheck:
    """``check`` with the clearance of the pieces (their :class:`_PieceClearance`) added, and ``passed`` updated."""
    margin = collisions.margin
    if collisions.checker is None:
        return replace(
            check, collision_margin=margin, message=f"{check.message}; collisions not checked ({collisions.what})"
        )
    bad = [(p, r) for p, r in zip(pieces, results) if not r.ok]
    if bad:
        piece, r = bad[0]
        when = _time_of(piece, r.at_s)
        what = (
            f"{r.pair[0]} and {r.pair[1]} come within {r.bound:.4g} m" if r.reason == "violated"
            else f"the margin could not be certified ({r.reason}; {r.pair[0] or '?'} and {r.pair[1] or '?'})"
        )  # fmt: skip
        message = (
            f"{check.message}; the timed motion does not keep collision_margin = {margin:g} m: {what} at "
            f"t = {when:.3f} s (checked: {collisions.what})"
        )
        return replace(
            check, collision_checked=True, min_clearance=r.bound, closest_pair=r.pair, clearance_time=when,
            clearance_bound=r.bound, collision_margin=margin, passed=False, message=message,
        )  # fmt: skip
    k = int(np.argmin([r.smallest for r in results]))
    piece, r = pieces[k], results[k]
    when = _time_of(piece, r.at_s)
    bound = min(r.bound for r in results)
    message = (
        f"{check.message}; clearance >= {margin:g} m certified along the whole timed motion ({collisions.what}; "
        f"smallest {r.smallest:.4g} m, {r.pair[0]} and {r.pair[1]}, at t = {when:.3f} s)"
    )
    return replace(
        check, collision_checked=True, min_clearance=r.smallest, closest_pair=r.pair, clearance_time=when,
        clearance_bound=bound, collision_margin=margin, message=message,
    )  # fmt: skip


_CLEARANCE_CLAUSES = ("clearance >=", "the timed motion does not keep", "collisions not checked")


def _with_clearance_of(check: TrajectoryCheck, source: TrajectoryCheck) -> TrajectoryCheck:
    """``check`` (a re-measured limit and tip check) with ``source``'s clearance fields and clause."""
    if not source.collision_checked and math.isnan(source.collision_margin):
        return check
    starts = [source.message.find(f"; {c}") for c in _CLEARANCE_CLAUSES]
    starts = [i for i in starts if i >= 0]
    extra = [source.message[min(starts) + 2 :]] if starts else []
    fails = source.collision_checked and not source.clearance_bound >= source.collision_margin
    return replace(
        check,
        collision_checked=source.collision_checked,
        min_clearance=source.min_clearance,
        closest_pair=source.closest_pair,
        clearance_time=source.clearance_time,
        clearance_bound=source.clearance_bound,
        collision_margin=source.collision_margin,
        passed=check.passed and not fails,
        message="; ".join([check.message, *extra]),
    )


# --------------------------------------------------------------------------------- the API


def _deduplicated(path: np.ndarray) -> np.ndarray:
    """``path`` without repeated configurations (consecutive ones equal to 1e-12)."""
    keep = np.concatenate([[True], np.max(np.abs(np.diff(path, axis=0)), axis=1) > 1e-12])
    return path[keep]


def _waypoint_indices(plan: Any, path: np.ndarray) -> list[int]:
    """Indices into the deduplicated path of a task's waypoints between segments."""
    starts = getattr(plan, "segment_starts", None)
    if starts is None and isinstance(getattr(plan, "extra", None), dict):
        starts = (plan.extra.get("task") or {}).get("segment_starts")
    if not starts:
        return []
    full = np.asarray(plan.path, dtype=float)
    keep = np.concatenate([[True], np.max(np.abs(np.diff(full, axis=0)), axis=1) > 1e-12])
    position = np.cumsum(keep) - 1
    return sorted({int(position[i]) for i in starts[1:] if 0 < position[i] < len(path) - 1})


def _check_inputs(plan: Any, robot: Any) -> np.ndarray:
    path = getattr(plan, "path", None)
    if path is None or getattr(plan, "joint_names", None) is None:
        raise InvalidOptionError(f"time_parameterize needs a planner Plan or TaskPlan; got {type(plan).__name__}")
    if tuple(plan.joint_names) != tuple(robot.joint_names):
        raise InvalidOptionError(
            f"the plan's joints {list(plan.joint_names)} are not the robot's planned joints {list(robot.joint_names)}"
        )
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] != len(robot.joint_names) or not np.all(np.isfinite(path)):
        raise InvalidOptionError(f"the plan's path has shape {path.shape} or non-finite values; expected (m+1, n)")
    return path


def _positive(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise InvalidOptionError(f"{name} = {value!r} must be a positive number")
    return float(value)


def time_parameterize(
    plan_or_task: Plan | Any,
    robot: Any,
    max_velocity: Any = None,
    max_acceleration: Any = None,
    velocity_scale: float = 1.0,
    acceleration_scale: float = 1.0,
    stop_at_waypoints: bool = False,
    *,
    joint_limits_yaml: Any = None,
    limits: JointLimits | None = None,
    rate_hz: float = CHECK_RATE,
    ramp_time: float = 0.02,
    grid_density: int = 8,
    tip_tolerance: float = TIP_TOLERANCE,
    max_rounds: int = 4,
    scene: Any = None,
) -> Trajectory:
    """Time a planned joint path within velocity and acceleration limits (see the module docstring).

    Args:
        plan_or_task: a :class:`~planner.result.Plan` or :class:`~planner.task.TaskPlan` (or a
            Plan saved from a task, whose ``extra["task"]`` gives the waypoints).
        robot: the :class:`planner.Robot` it was planned for (limits, FK for the check).
        max_velocity: one number or one per joint, rad/s or m/s (default: the URDF's).
        max_acceleration: one number or one per joint, rad/s² or m/s² (default: the yaml
            file's, else :data:`planner.limits.DEFAULT_ACCELERATION`, which the result's
            ``limits`` reports as ``"default"``).
        velocity_scale: factor in (0, 1] on the velocity limits.
        acceleration_scale: factor in (0, 1] on the acceleration limits.
        stop_at_waypoints: come to rest at each waypoint of a task.
        joint_limits_yaml: a MoveIt ``joint_limits.yaml`` (:func:`planner.limits.read_joint_limits_yaml`).
        limits: ready-made limits (then the five limit arguments above must be left out).
        rate_hz: rate of the stored samples, Hz (:meth:`Trajectory.resample` changes it).
        ramp_time: window (s, ≥ 1 ms) of the moving average of the timing law: the time over
            which each jump of the path acceleration is spread, and over which the motion
            starts and stops (halved, down to 1 ms, where it raises a limit by more than 0.1 %).
        grid_density: toppra grid points per knot interval of the path spline (≥ 1).
        tip_tolerance: largest distance (m) of the timed tip from the planned tip path.
        max_rounds: bound on the rounds that split the path where the tip check fails.
        scene: the :class:`planner.Scene` the plan was planned in (None: none). When the plan
            was collision-checked, the timed motion is certified to keep its
            ``collision_margin`` against the same checks (self-collision as its options say,
            and this scene) between samples too (step 6 of the module docstring); a scene
            given for an unchecked plan is checked as well.

    Returns:
        The :class:`Trajectory`, with its :attr:`~Trajectory.check` passed.

    Raises:
        InvalidOptionError: bad limits, scales or options, or a plan for other joints.
        PlanFileError: a malformed joint_limits.yaml.
        TimingError: toppra finds no parameterization, or the verification still fails after
            ``max_rounds`` rounds (the message says which condition and by how much; for the
            clearance: the pair, the distance and the time).
    """
    _toppra()  # imported first (it takes a second or more: scipy, matplotlib), so that info["elapsed"] is the work
    started = time.perf_counter()
    path_full = _check_inputs(plan_or_task, robot)
    if limits is None:
        limits = joint_limits(
            robot, max_velocity, max_acceleration, yaml_path=joint_limits_yaml,
            velocity_scale=velocity_scale, acceleration_scale=acceleration_scale,
        )  # fmt: skip
    elif not (max_velocity is None and max_acceleration is None and joint_limits_yaml is None):
        raise InvalidOptionError("pass either limits= or max_velocity / max_acceleration / joint_limits_yaml, not both")
    if isinstance(grid_density, bool) or not isinstance(grid_density, int) or grid_density < 1:
        raise InvalidOptionError(f"grid_density = {grid_density!r} must be a whole number >= 1")
    if isinstance(max_rounds, bool) or not isinstance(max_rounds, int) or max_rounds < 1:
        raise InvalidOptionError(f"max_rounds = {max_rounds!r} must be a whole number >= 1")
    if isinstance(ramp_time, bool) or not isinstance(ramp_time, (int, float)) or not _MIN_RAMP <= ramp_time < math.inf:
        raise InvalidOptionError(f"ramp_time = {ramp_time!r} must be a number of seconds >= {_MIN_RAMP:g}")
    tip_tolerance = _positive(tip_tolerance, "tip_tolerance")
    sample_times(0.0, rate_hz)  # validates rate_hz
    collisions = _collision_setup(plan_or_task, robot, scene)
    path = _deduplicated(path_full)
    if len(path) < 2:  # nothing moves: a trajectory at rest
        return _at_rest(path[0], limits, plan_or_task, started, collisions)

    curve = _planned_tip_curve(robot, path, _CUTS)
    spacing = float(np.median(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    splits = sorted({0, len(path) - 1, *(_waypoint_indices(plan_or_task, path) if stop_at_waypoints else [])})
    splits, refine = _shape_corners(robot, path, curve, splits, CORNER_SHARE * tip_tolerance, spacing)
    rate = max(2.0 * CHECK_RATE, rate_hz)
    constraints = _constraints(limits)
    solve_time = 0.0
    traj: Trajectory | None = None
    pieces: list[_Piece] = []
    clearances: list[_PieceClearance | None] = []
    certified: dict[Any, _PieceClearance] = {}  # clearance of each piece shape met so far
    stats = {"checked": collisions.checker is not None, "seconds": 0.0, "queries": 0, "chords": 0, "fixes": 0}
    for round_ in range(1, max_rounds + 1):
        if not pieces:  # (re)shape for the clearance and (re)time every piece
            splits, built = _clear_corners(collisions, path, splits, refine, spacing, certified, stats)
            pieces, clearances = [], [r for _, _, _, r in built]
            for a, b, spline, _ in built:
                tick = time.perf_counter()
                timing = _time_piece(spline, limits, constraints, grid_density, float(ramp_time), rate)
                solve_time += time.perf_counter() - tick
                pieces.append(_Piece(spline, timing, a, b))
        traj = _assemble(pieces, limits, tuple(robot.joint_names), rate_hz, round_, refine)
        check = verify_trajectory(traj, robot, _PathOnly(path), limits, CHECK_RATE, tip_tolerance)
        check = _with_clearance(check, collisions, pieces, clearances)
        traj = replace(traj, check=check)
        if check.passed:
            break
        if check.collision_checked and not check.clearance_bound >= check.collision_margin:
            break  # the corners were refined and split as far as they go (_clear_corners)
        if check.tip_deviation > tip_tolerance:  # the spline cuts a corner: refine it, or split the path there
            worst = _split_point(traj, check.worst_tip_time, splits, len(path))
            if worst is None:
                break
            if refine.get(worst, 1) < MAX_REFINE:
                refine[worst] = min(MAX_REFINE, 2 * refine.get(worst, 1))
            else:
                refine.pop(worst, None)
                splits = sorted(set(splits) | {worst})
            pieces = []
        elif check.position_margin >= -POSITION_SLACK and check.end_speed <= 1e-9:
            # a peak between the dense samples the stretch was measured on: stretch by what the check saw
            factor = max(1.0, check.peak_velocity_ratio, math.sqrt(check.peak_acceleration_ratio)) * (
                1 + _STRETCH_MARGIN
            )
            for piece in pieces:
                piece.timing.stretch *= factor
        else:
            break
    assert traj is not None and traj.check is not None
    traj.info.update(solve_time=solve_time, elapsed=time.perf_counter() - started, clearance=stats)
    if not traj.check.passed:
        raise TimingError(f"the timed trajectory does not pass its verification: {traj.check.message}")
    logger.info("timed %d steps in %.3f s: %s", len(path) - 1, traj.info["elapsed"], traj.check.message)
    return traj


def _assemble(
    pieces: list[_Piece], limits: JointLimits, names: tuple[str, ...], rate_hz: float, round_: int, refine: dict
) -> Trajectory:
    """The trajectory of ``pieces`` one after the other, sampled at ``rate_hz``."""
    clock = 0.0
    for piece in pieces:
        piece.start_time = clock
        clock += piece.timing.duration
    evaluate = _evaluator(pieces)
    times = sample_times(clock, rate_hz)
    q, qd, qdd = evaluate(times)
    return Trajectory(
        times=times,
        positions=q,
        velocities=qd,
        accelerations=qdd,
        joint_names=names,
        limits=limits,
        stops=tuple(p.start_time for p in pieces[1:]),
        info={
            "pieces": len(pieces),
            "corners": [p.first for p in pieces[1:]],
            "refined": dict(refine),
            "grid_points": sum(len(p.timing.grid) for p in pieces),
            "ramp_time": [p.timing.ramp for p in pieces],
            "stretch": [p.timing.stretch for p in pieces],
            "rounds": round_,
        },
        _evaluate=evaluate,
        _pieces=tuple(pieces),
    )


@dataclass(frozen=True)
class _PathOnly:
    path: np.ndarray


def _split_point(traj: Trajectory, when: float, splits: list[int], count: int) -> int | None:
    """The plan configuration nearest the worst tip sample, if it is not a split already."""
    for piece in traj._pieces:
        if piece.start_time <= when <= piece.start_time + piece.timing.duration:
            s, _, _ = piece.timing(np.array([when - piece.start_time]))
            index = int(piece.path.origin[int(np.argmin(np.abs(piece.path.greville - s[0])))])
            index = min(max(index, 1), count - 2)
            return None if index in splits else index
    return None


def _at_rest(q: np.ndarray, limits: JointLimits, plan: Any, started: float, collisions: _Collisions) -> Trajectory:
    zeros = np.zeros((1, len(q)))
    traj = Trajectory(
        times=np.zeros(1),
        positions=q[None, :].copy(),
        velocities=zeros,
        accelerations=zeros.copy(),
        joint_names=tuple(limits.joint_names),
        limits=limits,
        info={"pieces": 0, "elapsed": time.perf_counter() - started},
    )
    check = _combine(check_limits(traj, limits), 0.0, TIP_TOLERANCE, 0.0)
    if collisions.checker is None:
        return replace(traj, check=_with_clearance(check, collisions, [], []))
    from planner.collision import certified

    distance, pair = collisions.checker.clearance(q)
    ok = certified(distance) >= collisions.margin
    clause = (
        f"clearance >= {collisions.margin:g} m at rest ({collisions.what}; {distance:.4g} m, {pair[0]} and {pair[1]})"
        if ok
        else f"the timed motion does not keep collision_margin = {collisions.margin:g} m: {pair[0]} and {pair[1]} "
        f"are {distance:.4g} m apart at rest"
    )
    check = replace(
        check, collision_checked=True, min_clearance=distance, closest_pair=pair, clearance_time=0.0,
        clearance_bound=certified(distance), collision_margin=collisions.margin,
        passed=check.passed and ok, message=f"{check.message}; {clause}",
    )  # fmt: skip
    return replace(traj, check=check)


def reference_duration(traj: Trajectory, limits: JointLimits | None = None, density: int = 64) -> float:
    """The time-optimal duration along ``traj``'s path pieces: toppra on a grid ``density`` per knot interval.

    No averaging and no stretch: the duration of toppra's own solution on the fine grid (its
    limits hold at the grid points only). The benchmark compares :attr:`Trajectory.duration`
    with it.

    Raises:
        InvalidOptionError: the trajectory has no path pieces (it was read from a file).
    """
    if not traj._pieces:
        raise InvalidOptionError("reference_duration needs a trajectory from time_parameterize (with its path pieces)")
    constraints = _constraints(limits if limits is not None else traj.limits)
    total = 0.0
    for piece in traj._pieces:
        grid = _grid(piece.path, density)
        total += _Timing(grid, _solve(piece.path, constraints, grid)).raw_duration
    return total


# --------------------------------------------------------------------------- interpolation


def _quintic_hermite(
    times: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic Hermite interpolation: on each interval, the quintic matching q, q̇, q̈ at both ends."""
    if len(times) == 1:
        return np.repeat(q, len(t), axis=0), np.repeat(qd, len(t), axis=0), np.repeat(qdd, len(t), axis=0)
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    h = (times[i + 1] - times[i])[:, None]
    x = ((t - times[i])[:, None]) / np.where(h > 0, h, 1.0)
    p0, v0, a0 = q[i], qd[i] * h, qdd[i] * h * h
    p1, v1, a1 = q[i + 1], qd[i + 1] * h, qdd[i + 1] * h * h
    # coefficients of p(x) = c0 + c1 x + ... + c5 x^5 on x ∈ [0, 1]
    c3 = 10 * (p1 - p0) - 6 * v0 - 4 * v1 - 1.5 * a0 + 0.5 * a1
    c4 = -15 * (p1 - p0) + 8 * v0 + 7 * v1 + 1.5 * a0 - a1
    c5 = 6 * (p1 - p0) - 3 * (v0 + v1) - 0.5 * (a0 - a1)
    c2 = 0.5 * a0
    pos = p0 + x * (v0 + x * (c2 + x * (c3 + x * (c4 + x * c5))))
    vel = v0 + x * (2 * c2 + x * (3 * c3 + x * (4 * c4 + x * 5 * c5)))
    acc = 2 * c2 + x * (6 * c3 + x * (12 * c4 + x * 20 * c5))
    safe = np.where(h > 0, h, 1.0)
    return pos, vel / safe, acc / (safe * safe)
