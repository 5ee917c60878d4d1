r"""Collision avoidance as a part of the default step: distance rows ahead of the task, and a guard on every motion.

Two things, for one :class:`planner.collision.CollisionChecker` (self-collision and a scene):

* **Rows.** Each pair of bodies closer than ``margin + influence`` gets a linear constraint on the
  joint step, the discrete form of a velocity damper (Faverjon & Tournassoud 1987; Kanehiro et
  al. 2008) or of a control barrier function with h = d − d_s:

  .. math:: \Delta d \approx n^T \big(J_b(x_b) - J_a(x_a)\big)\,\Delta q \;\ge\; -\gamma\,(d - d_s),

  with d the pair's distance, x_a, x_b its nearest points, n the unit normal from a to b, J(x) the
  Jacobian of a point carried by its body, d_s = margin + a small buffer and γ ∈ (0, 1] the gain: a
  step may close at most the fraction γ of what is left to d_s, so the linear model never crosses
  it, and a pair already inside d_s is pushed apart. :func:`planner.step.limited_step` holds these
  rows *before* the task: on a redundant arm the null space keeps the links away while the tip stays
  on the screw path; when the joints left are too few, the tip gives way (the pass then strays from
  the path and is blocked there).
* **Guard.** Every motion the planner takes — each step, the join's joint-space line — is certified
  by conservative advancement (:meth:`CollisionChecker.motion_clearance`): no pair comes closer than
  the margin anywhere between the two configurations, not only at them. A step the guard refuses is
  halved (a few times) before the pass is blocked by the collision.

Points are in the base frame; the tip-point Jacobian has rows [ṗ; ω] (:meth:`planner.Robot.fk_tip_jacobian`).
On a serial chain a point x of a body carried by planned joint k moves with column j ≤ k of
:math:`\dot p_{tip,j} + \omega_j \times (x - p_{tip})` (Murray–Li–Sastry eq. 2.55) and not with the others.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from planner.collision import DISTANCE_SLACK, CollisionChecker, MotionCheck, RowsOrCheck, certified
from planner.errors import CollisionError, InvalidConfigurationError, InvalidOptionError

logger = logging.getLogger(__name__)

__all__ = ["CollisionAvoidance", "SAFETY_BUFFER", "distance_rows", "plan_avoidance"]

#: d_s − margin, m: the rows aim this far outside the margin, for the linear model's error.
SAFETY_BUFFER = 2e-3
#: Largest null-space push of one pair, rad (‖Δq‖₂, before the step is scaled to max_joint_step).
PUSH_LIMIT = 0.2


class CollisionAvoidance:
    """Distance rows and the motion guard for one plan (stateful: the checker's distance cache, counters).

    Args:
        checker: the collision checker of the robot and scene.
        margin: the distance to keep between every checked pair, m (≥ 0).
        influence: how far beyond the margin a pair starts to get a row, m (> 0).
        gain: γ ∈ (0, 1], the fraction of the remaining gap to d_s a step may close.
        start_clearance: the exact clearance at q0 and its pair (:meth:`CollisionChecker.clearance`).
    """

    def __init__(
        self,
        checker: CollisionChecker,
        margin: float,
        influence: float,
        gain: float,
        start_clearance: tuple[float, tuple[str, str]],
    ) -> None:
        self.checker = checker
        self.start_clearance = start_clearance  # exact (distance, pair) at q0
        self.margin = margin
        self.safe = margin + SAFETY_BUFFER
        self.reach = margin + influence  # pairs closer than this get a row
        self.gain = gain
        self.queries = 0  # distance computations (rows and guard)
        self.guards = 0  # motions certified or refused
        self.seconds = 0.0  # time spent here
        self._row_pairs = np.zeros(0, dtype=int)  # the pair of each row of the last rows()
        self.row_steps = 0  # rows() calls that returned rows (steps with distance constraints)
        # q.tobytes() ↦ (smallest exact distance m of the pairs rows() computed at q, that pair's index,
        # a lower bound m on every pair's distance at q): lets path_clearance skip queries (_record).
        self._nearest: dict[bytes, tuple[float, int, float]] = {}
        self._distance_rows = distance_rows  # or its compiled twin (plan_avoidance: the plan's planner.accel.Ops)

    # ---------------------------------------------------------------------------- rows
    def rows(self, q: np.ndarray, T: np.ndarray, J: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The rows ``G Δq ≤ h`` at configuration q (n,), tip pose T (4, 4), tip-point Jacobian J (6, n).

        Returns ``(G (m, n), h (m,), push (n,))`` for the m pairs within ``margin + influence``,
        or None. ``push`` is a joint motion that opens every such pair (Δd_i = γ (reach − d_i)
        for each alone: Δq = Σ −G_iᵀ Δd_i / ‖G_i‖²), for the step's null space: on a redundant
        arm it moves the links away before a row has to stop them (Maciejewski & Klein 1985).
        """
        started = time.perf_counter()
        checker = self.checker
        compiled = checker._rows_compiled(q, J, T[:3, 3].copy(), self.reach, self.gain, self.safe, PUSH_LIMIT)
        # (compiled: GJK's distances and points, no coal distance at q, so its clearance is searched later)
        if compiled is not None:
            pairs, G, h, push, measured = compiled
            self.queries += measured
            self._nearest[q.tobytes()] = (math.inf, -1, float(checker._anchor_d.min()))
            self._row_pairs = pairs
            self.seconds += time.perf_counter() - started
            if not pairs.size:
                return None
            self.row_steps += 1
            return G, h, push
        return self._coal_rows(q, T, J, started)

    def rows_and_guard(
        self, q: np.ndarray, T: np.ndarray, J: np.ndarray, q_next: np.ndarray, finite: bool
    ) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray] | None, MotionCheck | None]:
        """``(rows(q, T, J), check)``: the rows at q and, without rows, :meth:`guard` (q, q_next) — one compiled call.

        ``q_next``: the step's end without rows; ``finite``: that step is finite (else it is not
        checked). ``check`` is None when there are rows, when the step is not finite, when two
        shapes touch at q (coal then measures the rows), or where the compiled call does not
        apply (then this is :meth:`rows`); the guard is then the caller's. The same rows,
        bounds and checks as the separate calls.
        """
        started = time.perf_counter()
        checker = self.checker
        found = checker._rows_or_carry(
            q, q_next, J, T[:3, 3].copy(), (self.reach, self.gain, self.safe, PUSH_LIMIT), self.margin, finite
        )
        if found is None:
            return self.rows(q, T, J), None
        return self._found(q, T, J, found, started)

    def verify(
        self, configs: list[np.ndarray], poses: list[np.ndarray], jacobians: list[np.ndarray]
    ) -> tuple[int, tuple[tuple[np.ndarray, np.ndarray, np.ndarray] | None, MotionCheck | None] | None] | None:
        """Check steps already taken, configs[s] → configs[s + 1], as :meth:`rows_and_guard` does one by one.

        One compiled call (:meth:`CollisionChecker._verify_steps`) over the steps while each is
        plain: no rows at its start, certified whole by the carried bounds. ``poses`` and
        ``jacobians`` (m,): the tip pose (4, 4) and tip-point Jacobian (6, n) at each step's start.
        Returns ``(s, outcome)``: the first s steps are plain, ``outcome`` is what
        :meth:`rows_and_guard` gives for step s, ``(rows, check)`` (None when s = m); None where
        the compiled call does not apply at configs[0] (the caller checks step by step).
        """
        started = time.perf_counter()
        out = self.checker._verify_steps(
            np.array(configs),
            np.array(jacobians),
            np.array([T[:3, 3] for T in poses]),
            (self.reach, self.gain, self.safe, PUSH_LIMIT),
            self.margin,
        )
        if out is None:
            return None
        s, lowest, measured, found = out
        self.queries += int(measured.sum())
        self.guards += s
        for q, low in zip(configs, lowest.tolist()):
            self._nearest[q.tobytes()] = (math.inf, -1, low)
        self._row_pairs = self.checker._every_pair[:0]
        if found is None:
            self.seconds += time.perf_counter() - started
            return s, None
        return s, self._found(configs[s], poses[s], jacobians[s], found, started)

    def _found(
        self, q: np.ndarray, T: np.ndarray, J: np.ndarray, found: RowsOrCheck, started: float
    ) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray] | None, MotionCheck | None]:
        """:meth:`rows_and_guard`'s ``(rows, check)`` from what the checker found at q (``started``: perf_counter)."""
        if found.touching:  # (as rows: coal measures them, GJK's work not counted)
            return self._coal_rows(q, T, J, started), None
        self.queries += found.measured
        self._nearest[q.tobytes()] = (math.inf, -1, found.lowest)
        self._row_pairs = found.pairs
        check = found.check
        if found.rows is not None:
            self.row_steps += 1
        elif check is not None:
            self.queries += check.queries
            self.guards += 1
        self.seconds += time.perf_counter() - started
        return found.rows, check

    def _coal_rows(
        self, q: np.ndarray, T: np.ndarray, J: np.ndarray, started: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """:meth:`rows` measured with coal (``started``: the call's perf_counter, for ``seconds``)."""
        checker = self.checker
        near = checker._near(q, self.reach)  # (q: the planner's own float (n,) array)
        self._row_pairs = near[:0]
        details = checker._near_details(q, near, self.reach) if near.size else None  # (points, normals: within reach)
        self.queries += len(near)
        self._record(q, near)
        if details is None:  # (every pair is at least reach apart)
            self.seconds += time.perf_counter() - started
            return None
        pairs, distance, point_a, point_b, normal, joint_a, joint_b = details
        self.row_steps += 1
        G, h, push = self._distance_rows(
            J,
            T[:3, 3].copy(),
            distance,
            point_a,
            point_b,
            normal,
            joint_a,
            joint_b,
            self.gain,
            self.safe,
            self.reach,
            PUSH_LIMIT,
        )
        self._row_pairs = pairs
        self.seconds += time.perf_counter() - started
        return G, h, push

    def _record(self, q: np.ndarray, computed: np.ndarray) -> None:
        """Remember at q the smallest exact distance of the pairs ``computed`` there, and a bound on every pair's.

        ``self._nearest[q] = (d, pair, lower)``: d the smallest computed distance [m] (inf when
        none) and its pair; lower ≤ every pair's distance at q (the checker's cache, where the
        computed pairs hold their distances): where lower ≥ d − slack, d is q's clearance.
        """
        lower = float(self.checker._lower_at(q).min())
        if computed.size:
            d, k = self.checker.smallest  # (of _near_details)
            self._nearest[q.tobytes()] = (d, k, lower)
        else:
            self._nearest[q.tobytes()] = (math.inf, -1, lower)

    def bound_at(self, configurations: list[np.ndarray], lower: float) -> None:
        """Remember ``lower`` [m], a certified segment's bound, as a bound on every pair at ``configurations``."""
        for q in configurations:
            self._nearest.setdefault(q.tobytes(), (math.inf, -1, lower))

    def pair_names_of(self, rows: tuple[int, ...]) -> list[tuple[str, str]]:
        """The body pairs of rows (indices into the last :meth:`rows`' G)."""
        return [self.checker.pair_names[int(self._row_pairs[i])] for i in rows]

    def clear(self, q: np.ndarray) -> bool:
        """Whether configuration q keeps the margin (exact distances of the pairs that may be near)."""
        started = time.perf_counter()
        distance, _, queries = self.checker.nearest(q, self.margin)
        self.queries += queries
        ok = distance >= self.margin
        self.seconds += time.perf_counter() - started
        return ok

    # ---------------------------------------------------------------------------- guard
    def guard(self, q_from: np.ndarray, q_to: np.ndarray) -> MotionCheck:
        """Certify the straight joint-space motion q_from → q_to keeps the margin (conservative advancement)."""
        started = time.perf_counter()
        check = self.checker._motion(q_from, q_to, self.margin)  # (the planner's own float (n,) arrays)
        self.queries += check.queries
        self.guards += 1
        self.seconds += time.perf_counter() - started
        return check

    def guard_steps(self, configs: np.ndarray) -> MotionCheck:
        """Certify the joint-space polyline configs (m + 1, n) keeps the margin, step by step (m ≥ 1)."""
        started = time.perf_counter()
        check = self.checker._motion_steps(configs, self.margin)
        self.queries += check.queries
        self.guards += configs.shape[0] - 1
        self.seconds += time.perf_counter() - started
        return check

    def clear_at(self, q: np.ndarray) -> tuple[float, tuple[str, str]]:
        """The exact clearance at q (all pairs): ``(distance m, pair names)``."""
        started = time.perf_counter()
        distance, pair = self.checker.clearance(q)
        self.queries += self.checker.n_pairs
        self.seconds += time.perf_counter() - started
        return distance, pair

    def path_clearance(self, path: np.ndarray) -> tuple[float, tuple[str, str]]:
        """The smallest exact pair distance over the configurations of ``path`` (k, n; path[0] = q0), and that pair.

        What :meth:`rows` measured at a configuration is used as it is: its smallest computed
        distance, exact, and a lower bound on all the others (``_record``). Only configurations
        whose bound is below the smallest distance found so far are looked at again, lowest bound
        first (so the search stops early), and there only the pairs whose bound is below it are
        computed (the checker's distance cache and proxies; with the compiled kernels, GJK's bounds
        and each pair's last bound carried along the path: ``_smallest_over``): a path far from
        everything costs few queries.
        """
        started = time.perf_counter()
        best, pair = self.start_clearance
        Q = np.array(path[1:], dtype=float)
        bounds = np.full(len(Q), math.inf)  # a bound at each configuration whose clearance is not known exactly
        for c, q in enumerate(Q):
            d, k, lower = self._nearest.get(q.tobytes(), (math.inf, -1, -math.inf))
            if d < best:
                best, pair = d, self.checker.pair_names[k]
            if d == math.inf or lower < certified(d) - DISTANCE_SLACK:  # (then d may not be q's clearance)
                bounds[c] = lower
        distance, index, queries = self.checker._smallest_over(Q, bounds, best)  # (lowest bound first)
        self.queries += queries
        if index >= 0:
            best, pair = distance, self.checker.pair_names[index]
        self.seconds += time.perf_counter() - started
        return best, pair


def distance_rows(
    J: np.ndarray,
    p_tip: np.ndarray,
    distance: np.ndarray,
    point_a: np.ndarray,
    point_b: np.ndarray,
    normal: np.ndarray,
    joint_a: np.ndarray,
    joint_b: np.ndarray,
    gain: float,
    safe: float,
    reach: float,
    push_limit: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(G (m, n), h (m,), push (n,))``: the rows ``G Δq ≤ h`` of m pairs and the null-space push (module docstring).

    G_i = −n_iᵀ (J_b(x_b) − J_a(x_a)) column by column: n·ṗ_tip,j + ω_j·((x − p_tip) × n) for
    the joints j that carry x (J the tip-point Jacobian (6, n) [ṗ; ω], p_tip (3,) its point,
    points and unit normals (m, 3) in the same frame, joints 1..n, 0 fixed);
    h = γ (d − d_s); push = Σ −G_iᵀ Δd_i / ‖G_i‖² with Δd_i = γ (reach − d_i), each pair's
    part at most ``push_limit`` rad: a pair whose distance barely changes with the joints
    (‖G_i‖ → 0, e.g. a body turning about its own axis of symmetry) would otherwise ask for an
    unbounded motion, which damping near a singularity lets leak into the task.
    """
    n = J.shape[1]
    lin = normal @ J[:3]  # (m, n): n·ṗ_tip,j
    ang_a = _cross_rows(point_a - p_tip, normal) @ J[3:]
    ang_b = _cross_rows(point_b - p_tip, normal) @ J[3:]
    columns = np.arange(1, n + 1)
    carried_a = columns[None, :] <= joint_a[:, None]
    carried_b = columns[None, :] <= joint_b[:, None]
    G = np.where(carried_a, lin + ang_a, 0.0) - np.where(carried_b, lin + ang_b, 0.0)
    h = gain * (distance - safe)
    opening = gain * (reach - distance)  # m, per pair
    norms2 = np.maximum(np.einsum("ij,ij->i", G, G), (opening / push_limit) ** 2 + 1e-24)
    push = -(G.T @ (opening / norms2))
    return G, h, push


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of two (m, 3) arrays (np.cross's axis handling costs ~10× more at this size)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def plan_avoidance(
    robot: object,
    q0: np.ndarray,
    scene: object,
    self_collision: bool,
    margin: float,
    influence: float,
    gain: float,
    ops: object = None,
) -> CollisionAvoidance | None:
    """The avoidance part of one plan, or None when nothing is checked.

    Nothing is checked when the robot has no collision geometry (a URDF without
    ``<collision>``, or kinematics without a collision model such as ``PoeRobot``) and no scene
    is given, or when ``self_collision`` is off and there is no scene. ``ops`` (a
    :class:`planner.accel.Ops`) computes the checker's distance bounds. A collision model that
    cannot be built for this chain (mimic joints on it) is a warning without a scene, the
    ``CollisionError`` with one.

    Raises:
        InvalidOptionError: a scene is given for a robot without a collision model.
        InvalidConfigurationError: q0 is in collision, or closer than ``margin`` (pair named).
    """
    if scene is None and not self_collision:
        return None
    try:
        model = getattr(robot, "collision_model", None)
    except CollisionError as err:  # geometry this checker cannot handle (a chain with mimic joints)
        if scene is not None:
            raise
        logger.warning("planning %s without self-collision checks: %s", getattr(robot, "name", "the robot"), err)
        return None
    if model is None or not model.has_geometry:
        if scene is not None and model is None:
            raise InvalidOptionError(
                f"a scene was given but {type(robot).__name__} has no collision model; plan with a planner.Robot"
            )
        if scene is None:
            return None
    checker = model.cached_checker(scene, self_collision)
    if checker.n_pairs == 0:
        return None
    checker.reset()  # the plan depends on its inputs only, not on earlier queries
    if ops is not None:
        checker.use_kernels(ops)  # (planner.accel's choice for this plan: the distance bounds compiled or numpy)
    distance, pair = checker.clearance(q0)
    if distance < margin:
        where = f"{distance:.4g} m apart, closer than collision_margin = {margin:g} m"
        where = "in collision" if distance < 0 else where
        raise InvalidConfigurationError(
            f"q0 is {where}: {pair[0]} and {pair[1]} (plan from a configuration clear of everything, or lower "
            f"collision_margin)"
        )
    avoidance = CollisionAvoidance(checker, margin, influence, gain, (distance, pair))
    if ops is not None:
        avoidance._distance_rows = ops.distance_rows
    return avoidance
