r"""A certified joint-space detour between two configurations, where the straight line between them collides.

:func:`find_detour` looks for a collision-free path in joint space from ``q_from`` to ``q_to``,
inside the joint limits, in three stages:

1. **RRT-Connect** (Kuffner & LaValle 2000, "RRT-Connect: an efficient approach to single-query
   path planning", ICRA): two trees, rooted at the two ends, take turns; one grows a step of at
   most ``extend_step`` (Euclidean, rad or m) from its nearest node toward a uniform random
   sample (EXTEND), then the other grows toward that new node step after step until it reaches
   it or is stopped (CONNECT). The trees meet when CONNECT reaches; the path is the two
   branches through that node.
2. **Shortcutting** (random shortcuts, as in Geraerts & Overmars 2007, "Creating high-quality
   paths for motion planning", IJRR; Hauser & Ng-Thow-Hing 2010): two random points on the
   path, by arc length, are joined by a straight edge where it is certified, and the path
   between them is dropped.
3. **Densifying**: each straight edge is cut into equal pieces so that no joint moves more than
   ``max_step`` between consecutive configurations.

Every edge of the trees and every shortcut is a straight joint-space segment certified by
``certify(q_a, q_b)`` — in the planner, :meth:`planner.avoidance.CollisionAvoidance.guard`, the
checker's conservative advancement (:meth:`planner.collision.CollisionChecker.motion_clearance`)
with the plan's margin: no pair closer than the margin anywhere on the segment, not only at
sampled points. A piece of a certified segment lies on it, so the shortcut's ends and the
densified configurations need no check of their own.

Limits: samples are drawn inside ``[lower, upper]`` (the box is convex, so every edge between
two configurations inside it stays inside); a joint with an infinite limit (a continuous joint)
is sampled within ±π of the two ends. The search is bounded by ``max_samples`` random samples
(each EXTEND and CONNECT is bounded by its distance over ``extend_step``), by a deadline
(``time.perf_counter`` seconds) and by the number of densified configurations the caller can
still take. It is seeded and deterministic: the same inputs and checker give the same detour.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from planner.errors import InvalidConfigurationError, InvalidOptionError

__all__ = ["Detour", "find_detour", "densify", "path_length", "DEFAULT_SAMPLES", "EXTEND_STEP", "SHORTCUTS"]

#: Random samples the trees may draw before the search gives up.
DEFAULT_SAMPLES = 300
#: Longest tree edge, Euclidean in joint space (rad or m).
EXTEND_STEP = 0.5
#: Random shortcut attempts on the path found.
SHORTCUTS = 60
#: Slack (rad or m) allowed on the ends' joint limits (round-off of the caller's clipping).
LIMIT_SLACK = 1e-9


class _Certificate(Protocol):
    clear: bool


#: ``certify(q_a, q_b)``: whether the straight segment q_a → q_b keeps the margin (an object with ``clear``).
Certify = Callable[[np.ndarray, np.ndarray], _Certificate]


@dataclass(frozen=True)
class Detour:
    """What :func:`find_detour` found.

    Attributes:
        found: True when ``path`` joins the two ends by certified edges.
        path: when found, (k + 1, n) configurations, ``path[0] = q_from``, ``path[-1] = q_to``,
            no joint moving more than ``max_step`` between rows; else (1, n), ``q_from`` alone.
        waypoints: the corners of the path (after shortcutting), (w, n); each consecutive pair
            is a certified straight edge. (1, n) when not found.
        samples: random samples drawn.
        nodes: configurations in the two trees together (the two roots included).
        edges_checked: segments given to ``certify`` (tree edges, the direct line, shortcuts).
        seconds: wall time spent, s.
        length: joint-space length of ``path``, Σ ‖q_{i+1} − q_i‖₂ (rad or m); 0 when not found.
        reason: ``"found"``, or why not: ``"samples"`` (``max_samples`` drawn), ``"time"``
            (deadline), ``"configurations"`` (the densified path is longer than allowed).
    """

    found: bool
    path: np.ndarray
    waypoints: np.ndarray
    samples: int
    nodes: int
    edges_checked: int
    seconds: float
    length: float
    reason: str

    def summary(self) -> dict[str, Any]:
        """The counters as plain values (for ``Plan.extra["detour"]``)."""
        return {
            "found": self.found,
            "reason": self.reason,
            "samples": self.samples,
            "nodes": self.nodes,
            "edges_checked": self.edges_checked,
            "seconds": self.seconds,
            "configurations": max(0, len(self.path) - 1) if self.found else 0,
            "waypoints": len(self.waypoints) if self.found else 0,
            "length": self.length,
        }


class _Tree:
    """Nodes (growing array, (m, n)) and the parent of each (-1 at the root)."""

    def __init__(self, root: np.ndarray, capacity: int = 64) -> None:
        self.q = np.empty((capacity, root.size))
        self.q[0] = root
        self.parent = np.full(capacity, -1, dtype=int)
        self.size = 1

    def nearest(self, q: np.ndarray) -> int:
        d = self.q[: self.size] - q
        return int(np.argmin(np.einsum("ij,ij->i", d, d)))

    def add(self, q: np.ndarray, parent: int) -> int:
        if self.size == len(self.q):
            self.q = np.concatenate([self.q, np.empty_like(self.q)])
            self.parent = np.concatenate([self.parent, np.full(len(self.parent), -1, dtype=int)])
        self.q[self.size], self.parent[self.size] = q, parent
        self.size += 1
        return self.size - 1

    def branch(self, node: int) -> list[np.ndarray]:
        """Configurations from ``node`` back to the root (bounded by the tree's size)."""
        out = []
        for _ in range(self.size):
            out.append(self.q[node].copy())
            node = int(self.parent[node])
            if node < 0:
                break
        return out


def path_length(path: np.ndarray) -> float:
    """Σ ‖q_{i+1} − q_i‖₂ over a path (k, n), rad or m."""
    path = np.asarray(path, dtype=float)
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


def densify(waypoints: np.ndarray, max_step: float) -> np.ndarray:
    """The polyline ``waypoints`` (w, n) cut so that no joint moves more than ``max_step`` (rad or m) per row.

    Each edge a → b becomes ``ceil(max|b − a| / max_step)`` equal pieces, a + (t/k)(b − a);
    the corners are kept exactly. Returns (k + 1, n).
    """
    waypoints = np.asarray(waypoints, dtype=float)
    rows = [waypoints[:1]]
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        k = max(1, math.ceil(float(np.max(np.abs(b - a))) / max_step))
        t = np.arange(1, k + 1)[:, None] / k
        piece = a + t * (b - a)
        piece[-1] = b
        rows.append(piece)
    return np.concatenate(rows)


def _densified_count(waypoints: list[np.ndarray], max_step: float) -> int:
    return sum(max(1, math.ceil(float(np.max(np.abs(b - a))) / max_step)) for a, b in zip(waypoints, waypoints[1:]))


def _sampling_box(
    q_from: np.ndarray, q_to: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """[lo, hi] (n,) to sample in: the limits, or within ±π of the two ends where a limit is infinite."""
    lo = np.where(np.isfinite(lower), lower, np.minimum(q_from, q_to) - math.pi)
    hi = np.where(np.isfinite(upper), upper, np.maximum(q_from, q_to) + math.pi)
    return np.maximum(lo, lower), np.minimum(hi, upper)


def _check_inputs(q_from: Any, q_to: Any, lower: Any, upper: Any) -> tuple[np.ndarray, ...]:
    arrays = [np.array(a, dtype=float).reshape(-1) for a in (q_from, q_to, lower, upper)]
    n = arrays[0].size
    for name, a in zip(("q_from", "q_to", "lower", "upper"), arrays):
        if a.size != n:
            raise InvalidConfigurationError(f"{name} has {a.size} values; expected {n}, as q_from")
    q_from, q_to, lower, upper = arrays
    if not (np.all(np.isfinite(q_from)) and np.all(np.isfinite(q_to))):
        raise InvalidConfigurationError("q_from and q_to must be finite (rad or m)")
    if np.any(np.isnan(lower)) or np.any(np.isnan(upper)) or np.any(lower > upper):
        raise InvalidOptionError("the joint limits must be numbers with lower <= upper")
    for name, q in (("q_from", q_from), ("q_to", q_to)):
        outside = np.flatnonzero((q < lower - LIMIT_SLACK) | (q > upper + LIMIT_SLACK))
        if outside.size:
            i = int(outside[0])
            raise InvalidConfigurationError(
                f"{name}[{i}] = {q[i]:.6g} is outside the joint limits [{lower[i]:.6g}, {upper[i]:.6g}]"
            )
    return q_from, q_to, lower, upper


def find_detour(
    certify: Certify,
    q_from: Any,
    q_to: Any,
    lower: Any,
    upper: Any,
    max_step: float,
    *,
    seed: int = 0,
    max_samples: int = DEFAULT_SAMPLES,
    extend_step: float = EXTEND_STEP,
    shortcuts: int = SHORTCUTS,
    max_configurations: float = math.inf,
    deadline: float = math.inf,
) -> Detour:
    """A collision-free joint-space path from q_from to q_to: RRT-Connect, shortcut, densified (module docstring).

    Args:
        certify: ``certify(q_a, q_b)`` → an object whose ``clear`` says whether the straight
            segment q_a → q_b (each (n,)) keeps the margin, e.g. ``CollisionAvoidance.guard``.
        q_from: the start (n,), rad or m, inside the limits.
        q_to: the end (n,), inside the limits.
        lower: lower joint limits (n,), rad or m (−inf for a continuous joint).
        upper: upper joint limits (n,) (inf for a continuous joint).
        max_step: largest joint move between consecutive configurations of the result, rad or m (> 0).
        seed: seed of the random samples and shortcuts.
        max_samples: random samples the trees may draw (≥ 0).
        extend_step: longest tree edge, Euclidean, rad or m (> 0).
        shortcuts: random shortcut attempts on the path found (≥ 0).
        max_configurations: most configurations the densified path may add after q_from.
        deadline: ``time.perf_counter()`` value past which the search stops (the shortcuts too).

    Returns:
        A :class:`Detour`; ``found`` False when no path was found within the bounds.

    Raises:
        InvalidConfigurationError: the ends are not finite, not of one size, or outside the limits.
        InvalidOptionError: a bound is out of range.
    """
    started = time.perf_counter()
    q_from, q_to, lower, upper = _check_inputs(q_from, q_to, lower, upper)
    if not (math.isfinite(max_step) and max_step > 0):
        raise InvalidOptionError(f"max_step = {max_step!r} must be a positive joint move (rad or m)")
    if not (math.isfinite(extend_step) and extend_step > 0):
        raise InvalidOptionError(f"extend_step = {extend_step!r} must be a positive joint distance (rad or m)")
    if int(max_samples) != max_samples or max_samples < 0 or int(shortcuts) != shortcuts or shortcuts < 0:
        raise InvalidOptionError(
            f"max_samples = {max_samples!r} and shortcuts = {shortcuts!r} must be whole numbers >= 0"
        )
    lo, hi = _sampling_box(q_from, q_to, lower, upper)
    rng = np.random.default_rng(seed)
    checked = 0

    def clear(a: np.ndarray, b: np.ndarray) -> bool:
        nonlocal checked
        checked += 1
        return bool(certify(a, b).clear)

    def ended(reason: str, samples: int, nodes: int) -> Detour:
        alone = q_from[None].copy()
        return Detour(False, alone, alone, samples, nodes, checked, time.perf_counter() - started, 0.0, reason)

    waypoints: list[np.ndarray] | None = None
    trees = [_Tree(q_from), _Tree(q_to)]
    samples = 0
    reason = "samples"
    if clear(q_from, q_to):
        waypoints = [q_from, q_to]
    while waypoints is None and samples < max_samples:
        if time.perf_counter() > deadline:
            reason = "time"
            break
        q_rand = rng.uniform(lo, hi)
        samples += 1
        grow, other = trees[(samples - 1) % 2], trees[samples % 2]
        new = _extend(grow, q_rand, extend_step, clear)
        if new is None:
            continue
        met = _connect(other, grow.q[new], extend_step, clear, deadline)
        if met is not None:
            ends = grow.branch(new)[::-1] + other.branch(met)[1:]  # root of grow → new, then → root of other
            waypoints = ends if grow is trees[0] else ends[::-1]
    nodes = trees[0].size + trees[1].size
    if waypoints is None:
        return ended(reason, samples, nodes)
    waypoints = _shortcut(waypoints, shortcuts, rng, clear, deadline)
    if _densified_count(waypoints, max_step) > max_configurations:
        return ended("configurations", samples, nodes)
    corners = np.array(waypoints)
    path = np.clip(densify(corners, max_step), lower, upper)
    path[0], path[-1] = q_from, q_to
    for a in (path, corners):
        a.setflags(write=False)
    return Detour(
        True, path, corners, samples, nodes, checked, time.perf_counter() - started, path_length(path), "found"
    )


def _extend(tree: _Tree, target: np.ndarray, extend_step: float, clear: Callable[..., bool]) -> int | None:
    """EXTEND (Kuffner & LaValle 2000): a certified step of ≤ extend_step from the nearest node toward target."""
    near = tree.nearest(target)
    q_near = tree.q[near]
    gap = target - q_near
    distance = float(np.linalg.norm(gap))
    if distance < 1e-12:
        return None
    q_new = target if distance <= extend_step else q_near + gap * (extend_step / distance)
    if not clear(q_near, q_new):
        return None
    return tree.add(q_new, near)


def _connect(
    tree: _Tree, target: np.ndarray, extend_step: float, clear: Callable[..., bool], deadline: float
) -> int | None:
    """CONNECT (Kuffner & LaValle 2000): certified steps toward target until it is reached (its node) or not (None).

    Bounded: each step brings the tree's end ``extend_step`` closer to the fixed target.
    """
    node = tree.nearest(target)
    q = tree.q[node]
    steps = math.ceil(float(np.linalg.norm(target - q)) / extend_step) + 1
    for _ in range(steps):
        gap = target - q
        distance = float(np.linalg.norm(gap))
        if distance < 1e-12:
            return node
        q_new = target if distance <= extend_step else q + gap * (extend_step / distance)
        if time.perf_counter() > deadline or not clear(q, q_new):
            return None
        node = tree.add(q_new, node)
        q = tree.q[node]
        if q_new is target:
            return node
    return None


def _shortcut(
    waypoints: list[np.ndarray],
    attempts: int,
    rng: np.random.Generator,
    clear: Callable[..., bool],
    deadline: float,
) -> list[np.ndarray]:
    """Random shortcuts: join two random points of the polyline (by arc length) where the straight edge is certified.

    The points lie on certified edges, so the pieces of those edges kept are certified too.
    Only shortcuts that shorten the path are tried; a point within 1e-9 of a corner is that corner.
    """
    path = [np.asarray(w, dtype=float) for w in waypoints]
    for _ in range(attempts):
        if len(path) < 3 or time.perf_counter() > deadline:
            break
        edges = np.array([np.linalg.norm(b - a) for a, b in zip(path, path[1:])])
        total = float(edges.sum())
        if total <= 0.0:
            break
        cumulative = np.concatenate([[0.0], np.cumsum(edges)])
        s = np.sort(rng.uniform(0.0, total, size=2))
        i, j = (min(int(np.searchsorted(cumulative, v, side="right")) - 1, len(edges) - 1) for v in s)
        if i == j:
            continue
        a = path[i] + (s[0] - cumulative[i]) / max(edges[i], 1e-300) * (path[i + 1] - path[i])
        b = path[j] + (s[1] - cumulative[j]) / max(edges[j], 1e-300) * (path[j + 1] - path[j])
        a_is_corner = float(np.linalg.norm(a - path[i])) < 1e-9
        b_is_corner = float(np.linalg.norm(b - path[j + 1])) < 1e-9
        a, b = (path[i] if a_is_corner else a), (path[j + 1] if b_is_corner else b)  # (snapped before the check)
        if float(np.linalg.norm(b - a)) >= s[1] - s[0] - 1e-12 or not clear(a, b):
            continue
        middle = ([] if a_is_corner else [a]) + ([] if b_is_corner else [b])
        path = path[: i + 1] + middle + path[j + 1 :]
    return path
