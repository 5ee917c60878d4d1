r"""The ideal screw path between two poses and how far a planned path strays from it.

The screw path from ``T_start`` to ``T_goal`` is ScLERP (report eq. (1)):

.. math:: T(s) = T_{start} \exp\big(s \log(T_{start}^{-1} T_{goal})\big), \quad s \in [0, 1],

computed with :func:`planner.dualquat.sclerp`. Poses are (4, 4) matrices in the base frame.
"""

from __future__ import annotations

import math

import numpy as np

from planner import dualquat
from planner.ik import tip_error

__all__ = [
    "ScrewTargets",
    "ScrewTwist",
    "advance_target",
    "position_task",
    "screw_path",
    "screw_positions",
    "screw_length",
    "path_deviation",
    "curve_distance",
    "beyond_curve",
]


def screw_path(start: np.ndarray, goal: np.ndarray, samples: int = 101) -> np.ndarray:
    r"""Poses along the screw path, shape (samples, 4, 4), at evenly spaced s ∈ [0, 1].

    ScLERP in closed form, vectorised over s: with the body twist ξ = (v, ω) =
    log(T_start⁻¹ T_goal) (:func:`planner.dualquat.log` of A_start* ⊗ A_goal), θ = ‖ω‖,

    .. math:: \exp(s\hat\xi) = \begin{bmatrix} I + \frac{\sin s\theta}{\theta}\hat\omega
              + \frac{1 - \cos s\theta}{\theta^2}\hat\omega^2 &
              (sI + \frac{1 - \cos s\theta}{\theta^2}\hat\omega
              + \frac{s\theta - \sin s\theta}{\theta^3}\hat\omega^2)\, v \\ 0 & 1 \end{bmatrix}

    (Rodrigues; Lynch–Park eq. 3.88), T(s) = T_start exp(s ξ̂), with series for small θ. The
    tests check it against :func:`planner.dualquat.sclerp` and Pinocchio's ``SE3.Interpolate``.
    """
    out = ScrewTwist(start, goal).poses(np.linspace(0.0, 1.0, samples))
    out[-1] = goal  # s = 1 is the goal itself (the closed form reaches it to round-off)
    return out


def screw_positions(start: np.ndarray, goal: np.ndarray, samples: int = 257) -> np.ndarray:
    """Tip positions along the screw path, shape (samples, 3), m (see :func:`screw_path`)."""
    return ScrewTwist(start, goal).positions(np.linspace(0.0, 1.0, samples))


class ScrewTargets:
    """The pose targets T(k / segments), k = 0 … segments, of the screw path, made on demand.

    ``targets[k]`` is :func:`screw_path`'s pose k with ``targets[0]`` the start pose and
    ``targets[segments]`` the goal pose, exactly; with ``reverse=True``, the same poses from the
    goal back to the start (``targets[k]`` is the forward ``targets[segments − k]``). Poses are
    computed in blocks of :attr:`BLOCK` and only the current block is kept, so memory does not
    grow with ``segments`` (a goal far away or tiny pose steps cost time, bounded by the
    planner's iteration and time bounds, not memory).
    """

    BLOCK = 64

    def __init__(
        self, start: np.ndarray, goal: np.ndarray, segments: int, reverse: bool = False, twist: ScrewTwist | None = None
    ) -> None:
        """Targets of the screw path from ``start`` to ``goal`` (4, 4) cut into ``segments`` (≥ 1) steps.

        ``twist``: their :class:`ScrewTwist`, when it is at hand.
        """
        self.start, self.goal, self.segments, self.reverse = start, goal, int(segments), reverse
        self._twist = ScrewTwist(start, goal) if twist is None else twist
        self._first = -1  # forward index of the first pose in the block held
        self._block = np.empty((0, 4, 4))

    def __len__(self) -> int:
        """The number of poses, segments + 1."""
        return self.segments + 1

    def __getitem__(self, k: int) -> np.ndarray:
        """The k-th target pose (4, 4), 0 ≤ k ≤ segments."""
        if not 0 <= k <= self.segments:
            raise IndexError(f"target {k} is not in 0..{self.segments}")
        i = self.segments - k if self.reverse else k
        if i == 0:
            return self.start
        if i == self.segments:
            return self.goal
        if not self._first <= i < self._first + len(self._block):
            first = max(0, i - self.BLOCK + 1) if self.reverse else i
            last = min(self.segments, first + self.BLOCK)
            # s = i · (1 / segments), as np.linspace computes it (the same poses as screw_path's)
            self._block = self._twist.poses(np.arange(first, last) * (1.0 / self.segments))
            self._first = first
        return self._block[i - self._first]

    def window(self, k: int) -> np.ndarray:
        """The targets k, k + 1, … (at most :attr:`BLOCK` of them, to the last), shape (w, 4, 4).

        Row j is ``self[k + j]``, the same poses (the ends exactly the start and goal poses).
        """
        if not 0 <= k <= self.segments:
            raise IndexError(f"target {k} is not in 0..{self.segments}")
        ks = np.arange(k, min(self.segments, k + self.BLOCK - 1) + 1)
        forward = self.segments - ks if self.reverse else ks
        out = self._twist.poses(forward * (1.0 / self.segments))
        out[forward == 0] = self.start
        out[forward == self.segments] = self.goal
        return out


def advance_target(
    T: np.ndarray, window: np.ndarray, k0: int, k: int, segments: int, step_limit: np.ndarray
) -> tuple[int, np.ndarray, float, bool]:
    """Which screw-path target the tip at pose T tracks next: the first from k on more than one pose step away.

    The target advances from k to k + 1 while the tip error to it (:func:`planner.ik.tip_error`,
    [Δp; Δθ], m and rad) is within ``step_limit`` (6,) in every component, up to the last
    target ``segments``; ``ratio`` is the largest ``|error_i| / step_limit_i`` (≤ 1: within one
    step). ``window`` (w, 4, 4) holds targets k0 … k0 + w − 1 (:meth:`ScrewTargets.window`).

    Returns:
        ``(k, error (6,), ratio, more)``: ``more`` when the advance reached the window's last
        target and could go on (call again with the window from that k).
    """
    j = k - k0
    limits = step_limit.tolist()
    err = tip_error(window[j], T)
    ratio = _step_ratio(err, limits)
    while k < segments and ratio <= 1.0:
        if j + 1 == len(window):
            return k, err, ratio, True
        k += 1
        j += 1
        err = tip_error(window[j], T)
        ratio = _step_ratio(err, limits)
    return k, err, ratio, False


def position_task(T: np.ndarray, curve: np.ndarray, s: float, max_position_step: float) -> np.ndarray:
    """The position error (3,) from the tip of pose T (4, 4) to the curve's point at s ∈ [0, 1], m.

    The point is linear between the samples of ``curve`` (samples, 3) on either side of
    s · (samples − 1); the error is scaled down to at most ``max_position_step`` (m) in each
    coordinate.
    """
    u = s * (len(curve) - 1)
    k = min(int(u), len(curve) - 2)
    error = curve[k] + (u - k) * (curve[k + 1] - curve[k]) - T[:3, 3]
    size = max(map(abs, error.tolist()))
    if size > max_position_step:
        error *= max_position_step / size
    return error


def _step_ratio(err: np.ndarray, limits: list[float]) -> float:
    """max_i |err_i| / limits_i, NaN when an entry is (on Python floats: cheaper than numpy for six numbers)."""
    ratios = [abs(e) / limit for e, limit in zip(err.tolist(), limits)]
    total = sum(ratios)
    return max(ratios) if total == total else math.nan


class ScrewTwist:
    """The constant terms of ScLERP from ``start`` to ``goal`` (see :func:`screw_path`), computed once.

    One plan uses them for its length, its curve of tip positions and its pose targets both ways.
    """

    def __init__(self, start: np.ndarray, goal: np.ndarray) -> None:
        a = dualquat.from_matrix(start, check=False)
        b = dualquat.from_matrix(goal, check=False)
        twist = dualquat.log(dualquat.mul(dualquat.conj(a), b))
        self.start = start
        self.v, w = twist[:3], twist[3:]
        self.theta = float(np.linalg.norm(w))
        self.w_hat = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
        self.w_hat2 = self.w_hat @ self.w_hat

    def _coefficients(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        theta = self.theta
        if theta < 1e-6:  # series: sin(sθ)/θ → s, (1−cos)/θ² → s²/2, (sθ − sin sθ)/θ³ → s³/6
            return s, s * s / 2.0, s**3 / 6.0
        st = s * theta
        return np.sin(st) / theta, (1.0 - np.cos(st)) / theta**2, (st - np.sin(st)) / theta**3

    def positions(self, s: np.ndarray) -> np.ndarray:
        """Tip positions (k, 3) at the path parameters s (k,)."""
        _, c1, c2 = self._coefficients(s)
        v = self.v
        local = s[:, None] * v + c1[:, None] * (self.w_hat @ v) + c2[:, None] * (self.w_hat2 @ v)
        return local @ self.start[:3, :3].T + self.start[:3, 3]

    def length(self, samples: int = 65) -> tuple[float, float]:
        """The tip position arc length (m, over ``samples`` points) and the rotation angle (rad), as in screw_length."""
        points = self.positions(np.linspace(0.0, 1.0, samples))
        return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1))), self.theta

    def poses(self, s: np.ndarray) -> np.ndarray:
        """Poses (k, 4, 4) at the path parameters s (k,)."""
        c0, c1, c2 = self._coefficients(s)
        rot = np.eye(3) + c0[:, None, None] * self.w_hat + c1[:, None, None] * self.w_hat2
        v = self.v
        local = s[:, None] * v + c1[:, None] * (self.w_hat @ v) + c2[:, None] * (self.w_hat2 @ v)
        out = np.zeros((len(s), 4, 4))
        out[:, :3, :3] = self.start[:3, :3] @ rot
        out[:, :3, 3] = local @ self.start[:3, :3].T + self.start[:3, 3]
        out[:, 3, 3] = 1.0
        return out


def screw_length(start: np.ndarray, goal: np.ndarray, samples: int = 65) -> tuple[float, float]:
    """Length of the screw path: (tip position arc length in m, rotation angle in rad)."""
    return ScrewTwist(start, goal).length(samples)


def path_deviation(positions: np.ndarray, start: np.ndarray, goal: np.ndarray, samples: int = 257) -> np.ndarray:
    """Distance from each position to the screw path's tip curve, m.

    The curve is sampled at ``samples`` points and the distance is to the polyline through
    them: for a half turn of radius 1 m and 257 samples the chords are within 0.02 mm of the
    curve.

    Args:
        positions: tip positions of a planned path, shape (k, 3), m.
        start: the screw path's start pose, (4, 4).
        goal: the screw path's end pose, (4, 4).
        samples: points on the ideal curve.

    Returns:
        Shape (k,) distances, m.
    """
    return curve_distance(positions, screw_positions(start, goal, samples))


def curve_distance(positions: np.ndarray, curve: np.ndarray) -> np.ndarray:
    """Distance from each position (k, 3) to the polyline through ``curve`` (samples, 3), m, shape (k,).

    Exact (the nearest of all segments), pruned: every point of a segment is within half the
    longest segment's length of one of its ends, so a segment whose both ends are farther
    from a position than the nearest sample is, plus that half length, cannot be nearer than
    that sample; the others (the two beside the nearest sample and a few more) are measured.
    """
    points = np.asarray(positions, dtype=float).reshape(-1, 3)
    if len(curve) == 1:
        return np.sqrt(((points - curve[0]) ** 2).sum(axis=1))
    d2 = _squared_sample_distances(points, curve)  # (k, samples)
    reach = np.sqrt(np.maximum(d2.min(axis=1), 0.0) + 1e-12)  # (≥ the nearest sample: d2 rounds)
    half = 0.5 * float(np.sqrt((np.diff(curve, axis=0) ** 2).sum(axis=1).max()))  # (the longest segment's)
    near = d2 <= ((reach + half) ** 2)[:, None]  # (k, samples): the ends of the segments that may be nearest
    rows, segments = np.divmod(np.flatnonzero(near[:, :-1] | near[:, 1:]), len(curve) - 1)
    out = np.full(len(points), np.inf)
    np.minimum.at(out, rows, _point_segment_distances(points[rows], curve, segments))
    return out


def beyond_curve(
    positions: np.ndarray, curve: np.ndarray, limit: float, near: tuple[int, int] | None = None
) -> np.ndarray:
    """Whether each position (k, 3) is farther than ``limit`` (m) from the polyline through ``curve``, bool (k,).

    Cheap when all are near: ``near``, a range (first, last) of sample indices the positions
    are expected near, is searched first: a position within ``limit`` of one of its samples, or
    of the two segments next to the nearest of them, is within it of the curve. Only the
    others get :func:`curve_distance`. The window does not change the answer.
    """
    points = np.asarray(positions, dtype=float).reshape(-1, 3)
    maybe = np.ones(len(points), dtype=bool)
    if near is not None:
        first, last = max(0, near[0]), min(len(curve) - 1, near[1])
        if first <= last:  # (a window with no sample in it gives no hint)
            d2 = _squared_sample_distances(points, curve[first : last + 1])
            nearest = d2.argmin(axis=1)
            # (the slack covers the rounding of |p|² − 2 p·c + |c|²)
            maybe = d2[np.arange(len(points)), nearest] >= limit * limit - 1e-12
            if maybe.any():
                at = first + nearest[maybe]
                starts = np.minimum(np.stack((np.maximum(at - 1, 0), at), axis=1), len(curve) - 2)
                maybe[maybe] = _segment_distances(points[maybe], curve, starts).min(axis=1) > limit
    out = np.zeros(len(points), dtype=bool)
    if maybe.any():
        out[maybe] = curve_distance(points[maybe], curve) > limit
    return out


def _point_segment_distances(points: np.ndarray, curve: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Distance (m,) from each point (m, 3) to the curve segment starting at its entry of ``starts`` (m,).

    The arithmetic of :func:`_segment_distances`, one segment a point.
    """
    a = curve[starts]
    ab = curve[starts + 1] - a
    rel = points - a
    length2 = (ab * ab).sum(axis=1)
    t = np.minimum(np.maximum((rel * ab).sum(axis=1) / np.where(length2 > 0.0, length2, 1.0), 0.0), 1.0)
    gap = rel - t[:, None] * ab
    return np.sqrt((gap * gap).sum(axis=1))


def _segment_distances(points: np.ndarray, curve: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Distance (k, m) from each point (k, 3) to the curve segments starting at ``starts`` (k, m)."""
    a = curve[starts]  # (k, m, 3)
    ab = curve[starts + 1] - a
    rel = points[:, None, :] - a
    length2 = (ab * ab).sum(axis=2)
    t = np.minimum(np.maximum((rel * ab).sum(axis=2) / np.where(length2 > 0.0, length2, 1.0), 0.0), 1.0)
    gap = rel - t[:, :, None] * ab
    return np.sqrt((gap * gap).sum(axis=2))


def _squared_sample_distances(points: np.ndarray, curve: np.ndarray) -> np.ndarray:
    """|p − c|² for every position p (k, 3) and curve sample c (samples, 3): shape (k, samples)."""
    return (points * points).sum(axis=1)[:, None] - 2.0 * points @ curve.T + (curve * curve).sum(axis=1)
