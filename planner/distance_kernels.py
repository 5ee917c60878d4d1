r"""The motion guard's conservative advancement, compiled (numba): every query and every interval in one call.

:meth:`planner.collision.CollisionChecker._advance` certifies a joint-space segment
q(t) = q_a + t Δq for the pairs no cached bound could: it measures them at the ends and
bisects each one where its rate bound is not enough. In Python every interval is a few µs
of bookkeeping and every distance a coal call; :func:`advance` does the same bisection here,
its distances from :func:`planner.gjk.shape_distance` (a certified lower bound, so a
certificate stays one), its frames from :func:`planner.kernels.chain_frames` and its
speeds from :func:`planner.kernels.pair_rates`.

It only ever says *clear*, or hands the segment back: a distance below the margin, an
interval it cannot resolve, the query budget, its interval stack, or a shape
:mod:`planner.gjk` does not measure (a triangle mesh) make it return a status that sends the
checker to the Python version with coal, which then finds and reports the failure in coal's
numbers. So what a guard refuses, and why, is coal's decision; what it certifies, either
implementation may.

The interval bound (the Python version's): over [t₀, t₁] with distances e₀, e₁ at its ends
and speed bounds f₀, f₁ there, h = (t₁ − t₀)/2, B the pair's static bound and M its bound on
the speed's change (:func:`planner.bounds.pair_rates`),

.. math:: g_i = \min(hB,\ h f_i + h^2 M / 2), \qquad
          d \ge \max\big(\min(e_0 - g_0,\ e_1 - g_1),\ \min(e_0,\ e_1,\ (e_0 + e_1 - 2h \min(B, f_0 + 2hM))/2)\big)

(g₁ = hB while f₁ is not computed); an interval below the margin is split at its middle.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from planner import gjk
from planner.kernels import (
    _placed,
    _rigid_product_into,
    box_gap,
    carry_bounds,
    chain_frames,
    distance_rows,
    near_candidates,
    pair_rates,
)

__all__ = [
    "ASK_COAL",
    "CARRIED",
    "CLEAR",
    "NOT_CARRIED",
    "ROWS",
    "TOUCHING",
    "UNSUPPORTED_SHAPE",
    "advance",
    "clearance_candidates",
    "collision_rows",
    "guard_steps",
    "rows_or_carry",
    "verify_steps",
]

#: :func:`advance`'s statuses: certified; not certified here (coal decides); a shape gjk does not measure.
CLEAR, ASK_COAL, UNSUPPORTED_SHAPE = 0, 1, 2
#: :func:`rows_or_carry`'s outcomes: rows at q; no rows, bounds carried to q + Δq; no rows, nothing
#: carried (``carry`` False); two shapes touch (nothing is meaningful: the caller asks coal).
ROWS, CARRIED, NOT_CARRIED, TOUCHING = 0, 1, 2, 3
#: Intervals one pair's bisection may hold at once (a depth-first stack; deeper: coal decides).
STACK = 64

_jit = numba.njit(cache=True, nogil=True)


@_jit
def _scratch():
    """What :func:`_distance` and the rows' GJK runs write into: (gjk.workspace(), two 4 × 4 placements)."""
    return gjk.workspace(), np.empty((4, 4)), np.empty((4, 4))


@_jit
def _distance(frames, pair, shapes, scratch, above):
    """``(lower, upper)`` [m] of pair ``pair`` with the joints at ``frames`` (n + 1, 4, 4); scratch: ``_scratch()``.

    GJK stops once the lower bound exceeds ``above`` [m] (math.inf: exact to its gap).
    """
    pair_geometries, geometry_joint, kinds, params, local, vertices, graph_start, graph, starts, counts = shapes
    ws, Ma, Mb = scratch
    a, b = pair_geometries[pair, 0], pair_geometries[pair, 1]
    _rigid_product_into(frames[geometry_joint[a]], local[a], Ma)
    _rigid_product_into(frames[geometry_joint[b]], local[b], Mb)
    return gjk.shape_distance(
        kinds[a],
        params[a],
        Ma[:3, :3],
        Ma[:3, 3],
        kinds[b],
        params[b],
        Mb[:3, :3],
        Mb[:3, 3],
        vertices,
        graph_start,
        graph,
        starts[a],
        counts[a],
        starts[b],
        counts[b],
        above,
        ws,
    )


@_jit
def _speed(frames, J, dq, pair, rates):
    """The speed bound f [m] of pair ``pair`` at the configuration of ``frames``, J (pair_rates' f for Δq)."""
    mover_joint, frame_joint, mover_centre, mover_radius, reach_weights, weights = rates
    one = np.empty(1, dtype=np.int64)
    one[0] = pair
    return pair_rates(J, frames, dq, one, mover_joint, frame_joint, mover_centre, mover_radius, reach_weights, weights)[
        1
    ][0]


@_jit
def _bound(e0, e1, f0, f1, known_f1, h, b, m):
    """``(certified lower bound over the interval, the larger change bound g)`` (module docstring)."""
    g0 = min(h * b, h * f0 + 0.5 * h * h * m)
    g1 = min(h * b, h * f1 + 0.5 * h * h * m) if known_f1 else h * b
    change = 2.0 * h * min(b, f0 + 2.0 * h * m)
    return max(min(e0 - g0, e1 - g1), min(e0, e1, 0.5 * (e0 + e1 - change))), max(g0, g1)


@_jit
def advance(
    qa,
    qb,
    margin,
    resolution,
    max_queries,
    todo,
    d0,
    d0_exact,
    B,
    M,
    f,
    exact_gap,
    chain,
    shapes,
    rates,
):
    """Certify q_a → q_b for the pairs ``todo`` (p,): ``(status, bound, row, queries, e1 (p,), e1_exact (p,))``.

    d0 (p,): lower bounds at q_a, exact (a computed distance) where d0_exact; B, M, f (p,): the
    pairs' rates for the segment (:func:`planner.bounds.pair_rates` at q_a). ``exact_gap`` =
    (absolute m, relative): a distance whose GJK bounds are that close counts as exact in the
    checker's cache (coal's own slack). ``chain`` = (placements, axes, prismatic) for
    :func:`planner.kernels.chain_frames`; ``shapes`` = (pair_geometries, geometry_joint, kinds,
    params, local placements (G, 4, 4) in the joints' frames, vertices, graph_start, graph, starts,
    counts: :func:`planner.gjk.shape_distance`'s);
    ``rates`` = pair_rates' (mover_joint, frame_joint, mover_centre, mover_radius,
    reach_weights, weights).

    When status is CLEAR: ``bound`` ≥ margin is the smallest certified bound over the rows and
    ``row`` its row; e1 holds every row's lower bound at q_b. Otherwise nothing is certified
    (the checker asks coal).
    """
    pair_geometries, kinds = shapes[0], shapes[2]
    p = todo.size
    e1 = np.empty(p)
    e1_exact = np.zeros(p, dtype=np.bool_)
    for i in range(p):
        if kinds[pair_geometries[todo[i], 0]] < 0 or kinds[pair_geometries[todo[i], 1]] < 0:
            return UNSUPPORTED_SHAPE, 0.0, -1, 0, e1, e1_exact
    placements, axes, prismatic = chain
    dq = qb - qa
    frames_b, J_b = chain_frames(qb, placements, axes, prismatic)
    scratch = _scratch()
    queries = 0
    for i in range(p):
        lo, up = _distance(frames_b, todo[i], shapes, scratch, math.inf)
        e1[i] = lo
        e1_exact[i] = up - lo <= exact_gap[0] + exact_gap[1] * abs(up)
        queries += 1
        if lo < margin:
            return ASK_COAL, 0.0, -1, queries, e1, e1_exact
    e0 = d0.copy()
    frames_a = np.empty((0, 4, 4))
    for i in range(p):
        if d0_exact[i]:
            continue
        if e0[i] >= margin and _bound(e0[i], e1[i], f[i], 0.0, False, 0.5, B[i], M[i])[0] >= margin:
            continue
        if frames_a.shape[0] == 0:
            frames_a, _ = chain_frames(qa, placements, axes, prismatic)
        e0[i] = _distance(frames_a, todo[i], shapes, scratch, math.inf)[0]
        queries += 1
    for i in range(p):
        if e0[i] < margin:
            return ASK_COAL, 0.0, -1, queries, e1, e1_exact
    smallest, smallest_row = math.inf, -1
    # depth-first intervals of one row: (t0, t1, e0, e1, f0, f1, whether f1 is known)
    stack = np.empty((STACK, 6))
    known = np.zeros(STACK, dtype=np.bool_)
    q = np.empty(qa.size)
    for i in range(p):
        stack[0, 0], stack[0, 1], stack[0, 2], stack[0, 3], stack[0, 4], stack[0, 5] = 0.0, 1.0, e0[i], e1[i], f[i], 0.0
        known[0] = False
        top = 1
        while top > 0:
            top -= 1
            t0, t1, a0, a1, s0, s1 = (
                stack[top, 0],
                stack[top, 1],
                stack[top, 2],
                stack[top, 3],
                stack[top, 4],
                stack[top, 5],
            )
            k1 = known[top]
            h = 0.5 * (t1 - t0)
            bound, change = _bound(a0, a1, s0, s1, k1, h, B[i], M[i])
            if bound >= margin:
                if bound < smallest:
                    smallest, smallest_row = bound, i
                continue
            if not k1:  # (only the whole segment: its speed at q_b first)
                stack[top, 5] = _speed(frames_b, J_b, dq, todo[i], rates)
                known[top] = True
                top += 1
                continue
            if change <= resolution or top + 2 > STACK or queries >= max_queries:
                return ASK_COAL, 0.0, -1, queries, e1, e1_exact
            t = 0.5 * (t0 + t1)
            for j in range(q.size):
                q[j] = qa[j] + t * dq[j]
            frames, J = chain_frames(q, placements, axes, prismatic)
            dm = _distance(frames, todo[i], shapes, scratch, math.inf)[0]
            queries += 1
            if dm < margin:
                return ASK_COAL, 0.0, -1, queries, e1, e1_exact
            sm = _speed(frames, J, dq, todo[i], rates)
            stack[top, 0], stack[top, 1], stack[top, 2], stack[top, 3], stack[top, 4], stack[top, 5] = (
                t,
                t1,
                dm,
                a1,
                sm,
                s1,
            )
            known[top] = True
            top += 1
            stack[top, 0], stack[top, 1], stack[top, 2], stack[top, 3], stack[top, 4], stack[top, 5] = (
                t0,
                t,
                a0,
                dm,
                s0,
                sm,
            )
            known[top] = True
            top += 1
    return CLEAR, smallest, smallest_row, queries, e1, e1_exact


@_jit
def clearance_candidates(Q, bounds, best, slack, chain, shapes, proxies, radii):
    """The (configuration, pair) entries that may hold the smallest coal distance over a path's configurations Q.

    Q (k, n): configurations in the path's order; ``bounds`` (k,): a lower bound [m] on every
    pair's distance at each (inf: not to be looked at); ``best`` [m]: a coal distance already
    known (an upper bound on the smallest); slack = (absolute m, relative): how far above the
    true distance coal's may be. Returns ``(rows (m,), pairs (m,), measured)``: every entry
    whose GJK lower bound is within the slack of the smallest upper bound found (or of
    ``best``) — the entry with the smallest coal distance is among them, so coal measures only
    those — and how many distances GJK measured.

    Configurations are looked at lowest bound first, until a bound is above the smallest upper
    bound (+ slack). In each, a pair is skipped while its last lower bound (GJK's, or a proxy's),
    at configuration c', less how far its two bodies can have moved between c' and this one,
    stays above it: first along the path (a geometry moves at most Σ_j r_gj |Δq_j| over each
    straight step; ``radii`` (G', n): :class:`planner.collision._ChainBounds`' r_gj of the first
    G' geometries; the others are fixed). Else its proxy bound
    (:func:`planner.kernels.proxy_bounds`'s); else the bodies' direct moves since c' (no point
    of a body moves more than ‖x − x'‖ + ρ ‖R − R'‖_F: x its bounding sphere's centre, ρ the
    sphere's radius, R its joint's rotation); a pair's distance changes at most by both its
    bodies' moves. Else GJK, stopped as soon as its lower bound passes the smallest upper bound
    (+ slack).
    Needs every pair's shapes measurable (kinds ≥ 0). ``proxies``: the checker's proxy arrays
    (:func:`planner.kernels.proxy_bounds`' after ``pairs``).
    """
    placements, axes, prismatic = chain
    pair_geometries, geometry_joint, centre, radius, pair_box, pair_ball, box_rotation, box_position, box_half = proxies
    P = pair_geometries.shape[0]
    G = geometry_joint.size
    k, n = Q.shape
    scratch = _scratch()
    travel = np.zeros((k, G))  # travel[c, g]: how far geometry g can have moved along the path from Q[0] to Q[c]
    for c in range(1, k):
        for g in range(G):
            step = 0.0
            if g < radii.shape[0] and geometry_joint[g] > 0:
                for j in range(n):
                    step += radii[g, j] * abs(Q[c, j] - Q[c - 1, j])
            travel[c, g] = travel[c - 1, g] + step
    known = np.full(P, -np.inf)  # each pair's last lower bound, at configuration at[i]
    at = np.zeros(P, dtype=np.int64)
    upper = best
    size = 16
    rows = np.empty(size, dtype=np.int64)
    pairs = np.empty(size, dtype=np.int64)
    lows = np.empty(size)
    m = 0
    measured = 0
    centres_at = np.empty((k, G, 3))  # (at the configurations placed so far: the direct bound's)
    rotations_at = np.empty((k, n + 1, 3, 3))
    frames = np.empty((n + 1, 4, 4))
    for c in np.argsort(bounds, kind="mergesort"):  # (stable: equal bounds in the path's order)
        if bounds[c] > upper + slack[0] + slack[1] * abs(upper):
            break
        placed = False
        centres = centres_at[c]
        for i in range(P):
            reach = upper + slack[0] + slack[1] * abs(upper)
            a, b = pair_geometries[i, 0], pair_geometries[i, 1]
            moved = abs(travel[c, a] - travel[at[i], a]) + abs(travel[c, b] - travel[at[i], b])
            carried = known[i] - moved
            if carried > reach:
                continue
            if not placed:
                frames, _ = chain_frames(Q[c], placements, axes, prismatic)
                for g in range(G):  # every bounding sphere's centre in the world, once
                    centres[g, 0], centres[g, 1], centres[g, 2] = _placed(frames, geometry_joint[g], centre, g)
                rotations_at[c] = frames[:, :3, :3]
                placed = True
            g0, g1, g2 = centres[a, 0] - centres[b, 0], centres[a, 1] - centres[b, 1], centres[a, 2] - centres[b, 2]
            proxy = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2) - radius[a] - radius[b]
            if pair_box[i] >= 0 and proxy <= reach:  # (the box's own bound: planner.bounds.proxy_bounds)
                ball = pair_ball[i]
                gap = box_gap(centres[ball, 0], centres[ball, 1], centres[ball, 2], pair_box[i], box_rotation,
                              box_position, box_half)  # fmt: skip
                proxy = max(proxy, gap - radius[ball])
            if proxy > reach:
                if proxy > carried:
                    known[i], at[i] = proxy, c
                continue
            if known[i] > -np.inf:  # (placed at at[i]: the bodies' direct moves since)
                moved = _moved(centres_at, rotations_at, geometry_joint, radius, a, at[i], c)
                moved += _moved(centres_at, rotations_at, geometry_joint, radius, b, at[i], c)
                if known[i] - moved > reach:
                    continue
            lo, up = _distance(frames, i, shapes, scratch, reach)
            measured += 1
            known[i], at[i] = max(lo, proxy), c
            if up < upper:
                upper = up
            if lo <= upper + slack[0] + slack[1] * abs(upper):
                if m == size:
                    size *= 2
                    rows, pairs, lows = _grown(rows, size), _grown(pairs, size), _grown(lows, size)
                rows[m], pairs[m], lows[m] = c, i, lo
                m += 1
    keep = 0
    reach = upper + slack[0] + slack[1] * abs(upper)
    for j in range(m):
        if lows[j] <= reach:
            rows[keep], pairs[keep] = rows[j], pairs[j]
            keep += 1
    return rows[:keep], pairs[:keep], measured


@_jit
def _moved(centres_at, rotations_at, geometry_joint, radius, g, c0, c1):
    """How far [m] any point of geometry g moved from configuration c0 to c1: ‖x₁ − x₀‖ + ρ ‖R₁ − R₀‖_F.

    (A point x + R v, ‖v‖ ≤ ρ the bounding sphere's radius, moves by (x₁ − x₀) + (R₁ − R₀) v, and
    ‖R₁ − R₀‖₂ ≤ ‖R₁ − R₀‖_F; R: the rotation of the geometry's joint, the same difference in
    norm as the geometry's own, R L.)
    """
    j = geometry_joint[g]
    d0 = centres_at[c1, g, 0] - centres_at[c0, g, 0]
    d1 = centres_at[c1, g, 1] - centres_at[c0, g, 1]
    d2 = centres_at[c1, g, 2] - centres_at[c0, g, 2]
    turn = 0.0
    for r in range(3):
        for s in range(3):
            e = rotations_at[c1, j, r, s] - rotations_at[c0, j, r, s]
            turn += e * e
    return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) + radius[g] * math.sqrt(turn)


@_jit
def rows_or_carry(q, chain, frames, Js, J, p_tip, dq, lower, exact, reach, margin, tight_within, carry, proxies, shapes,
                  pair_joints, base, exact_gap, rows_args, movers, carried, groups, rows_out):  # fmt: skip
    """A step's frames, its rows at q and, when it has none, its guard's first check: one call where three were.

    The joints' placements and spatial Jacobian at q (:func:`planner.kernels.chain_frames` with
    chain = (placements, axes, prismatic)) are written into ``frames`` (n + 1, 4, 4) and Js
    (6, n); then :func:`collision_rows` at q (``lower``/``exact`` (P,) at q, J and p_tip the
    tip-point Jacobian and point), its rows written into ``rows_out`` = (pairs (P,), G (P, n),
    h (P,), push (n,)), the first m entries; when no pair is within ``reach`` and ``carry`` (the
    step q → q + Δq without rows is finite), :func:`planner.kernels.carry_bounds` over Δq (n,)
    with ``movers`` = (mover_joint, frame_joint, mover_centre, mover_radius, reach_weights,
    weights), its six output arrays ``carried`` and ``groups`` = (group, group_pair): the same
    calls, in the same order, on the same arrays as the checker makes them one by one. Returns
    ``(outcome, m, measured, lowest, count, smallest)``: ``outcome`` one of ROWS, CARRIED,
    NOT_CARRIED, TOUCHING; ``lowest`` = min(lower) after the rows (a bound on every pair's
    distance at q); ``count``, ``smallest``: carry_bounds' (pairs left to check, the pair with
    the smallest carried bound), 0 unless CARRIED. (Scalars only: numba returns each array through a Python call.)
    """
    placements, axes, prismatic = chain
    at_q, jacobian = chain_frames(q, placements, axes, prismatic)
    frames[:] = at_q
    Js[:] = jacobian
    pairs, G, h, push, measured, touching = collision_rows(frames, J, p_tip, lower, exact, reach, proxies, shapes,
                                                           pair_joints, base, exact_gap, rows_args)  # fmt: skip
    lowest = lower.min()
    m = pairs.size
    if touching:
        return TOUCHING, 0, measured, lowest, 0, 0
    if m:
        out_pairs, out_G, out_h, out_push = rows_out
        out_pairs[:m] = pairs
        out_G[:m] = G
        out_h[:m] = h
        out_push[:] = push
        return ROWS, m, measured, lowest, 0, 0
    if not carry:
        return NOT_CARRIED, 0, measured, lowest, 0, 0
    mover_joint, frame_joint, mover_centre, mover_radius, reach_weights, weights = movers
    todo, d0, d0_exact, B, f, M = carried
    count, smallest = carry_bounds(Js, frames, dq, lower, exact, margin, tight_within, mover_joint, frame_joint,
                                   mover_centre, mover_radius, reach_weights, weights, todo, d0, d0_exact, B, f,
                                   M, groups[0], groups[1])  # fmt: skip
    return CARRIED, 0, measured, lowest, count, smallest


@_jit
def verify_steps(configs, Js, p_tips, chain, frames, jacobian, lower, exact, reach, margin, tight_within,
                 proxies, shapes, pair_joints, base, exact_gap, rows_args, movers, carried, groups, rows_out, lowest,
                 measured):  # fmt: skip
    """:func:`rows_or_carry` over the steps configs[s] → configs[s + 1] (s = 0, 1, …) while each one is plain.

    A step is plain when it gets no rows at its start and the carried bounds certify it whole
    (CARRIED, no pair left to check): the planner then takes it as it is. configs (m + 1, n);
    Js (m, 6, n) and p_tips (m, 3): the tip-point Jacobian and point at each step's start; the
    other arguments as rows_or_carry's (``carry`` True), the same calls on the same arrays as
    the checker makes them one step at a time. Returns ``(s, outcome, rows, found, low, count,
    smallest)``: s the first step that is not plain (m when all are) and rows_or_carry's
    results for it, every array as that call left it; ``lowest[:s]``, ``measured[:s]``: the
    plain steps' ``lowest`` and ``measured``. (Scalars only: numba returns each array through a
    Python call.)
    """
    steps = configs.shape[0] - 1
    for s in range(steps):
        q = configs[s]
        dq = configs[s + 1] - q
        outcome, m, found, low, count, smallest = rows_or_carry(q, chain, frames, jacobian, Js[s], p_tips[s], dq, lower,
                                                                exact, reach, margin, tight_within, True, proxies,
                                                                shapes, pair_joints, base, exact_gap, rows_args,
                                                                movers, carried, groups, rows_out)  # fmt: skip
        if outcome != CARRIED or count > 0:
            return s, outcome, m, found, low, count, smallest
        lowest[s] = low
        measured[s] = found
    return steps, CARRIED, 0, 0, 0.0, 0, 0


@_jit
def guard_steps(configs, chain, lower, exact, margin, tight_within, movers, carried, groups, resolution,
                max_queries, exact_gap, shapes):  # fmt: skip
    """The guard of each step configs[s] → configs[s + 1] in order (s = 0, 1, …), while :func:`advance` certifies it.

    Each step as the checker guards a step whose every bound is at its start: the joints'
    frames there (:func:`planner.kernels.chain_frames`, chain = (placements, axes, prismatic)),
    :func:`planner.kernels.carry_bounds` over it (``lower``, ``exact`` (P,) carried in place to
    its end, ``movers`` = (mover_joint, frame_joint, mover_centre, mover_radius, reach_weights,
    weights), ``carried`` its six output arrays, ``groups`` its rate groups), then :func:`advance`
    for the pairs left, whose
    bounds at the end it writes back. Returns ``(s, status, count, k, smallest, pair, queries)``:
    s the steps certified (configs.shape[0] − 1: all); ``smallest`` [m] the least bound certified
    over them and its pair (inf, −1 when none); ``queries`` advance's distances for them. When s is not
    all, step s's bounds are carried and ``carried`` holds its pairs left (``count``, ``k``:
    carry_bounds'), advance's ``status`` not CLEAR: the caller decides that step (coal).
    """
    placements, axes, prismatic = chain
    mover_joint, frame_joint, mover_centre, mover_radius, reach_weights, weights = movers
    todo, d0, d0_exact, B, f, M = carried
    left = np.zeros(lower.size, dtype=np.bool_)  # (the pairs advance decides, a step at a time)
    smallest, pair, queries = math.inf, -1, 0
    steps = configs.shape[0] - 1
    for s in range(steps):
        q, q_next = configs[s], configs[s + 1]
        frames, J = chain_frames(q, placements, axes, prismatic)
        count, k = carry_bounds(J, frames, q_next - q, lower, exact, margin, tight_within, mover_joint, frame_joint,
                                mover_centre, mover_radius, reach_weights, weights, todo, d0, d0_exact, B, f,
                                M, groups[0], groups[1])  # fmt: skip
        if count == 0:
            if lower[k] < smallest:
                smallest, pair = lower[k], k
            continue
        status, bound, row, used, e1, e1_exact = advance(q, q_next, margin, resolution, max_queries, todo[:count],
                                                         d0[:count], d0_exact[:count], B[:count], M[:count],
                                                         f[:count], exact_gap, chain, shapes, movers)  # fmt: skip
        if status != CLEAR:  # (its distances not counted: the caller's check makes them again)
            return s, status, count, k, smallest, pair, queries
        queries += used
        for i in range(count):
            left[todo[i]] = True
        for i in range(lower.size):  # (the carried bounds of the others, as the checker's check reads them)
            if not left[i] and lower[i] < smallest:
                smallest, pair = lower[i], i
        if bound < smallest:
            smallest, pair = bound, todo[row]
        for i in range(count):
            lower[todo[i]] = e1[i]
            exact[todo[i]] = e1_exact[i]
            left[todo[i]] = False
    return steps, CLEAR, 0, 0, smallest, pair, queries


@_jit
def _grown(a, size):
    """A copy of the 1-d array a, ``size`` long (its first a.size entries those of a)."""
    out = np.empty(size, dtype=a.dtype)
    out[: a.size] = a
    return out


def warm() -> None:
    """Compile (or load from numba's cache) this module's kernels now.

    They are compiled for their callers' types on first use; this calls each once on a one-joint
    chain with a sphere on the joint and a fixed box, with the argument types the collision
    checker passes (C-contiguous, writable float64/int64/bool arrays), so a plan never pays it.
    """
    i8 = np.int64
    eye = np.eye(4)
    chain = (eye[None].copy(), np.array([[0.0, 0.0, 1.0]]), np.zeros(1, dtype=np.bool_))
    pairs = np.array([[0, 1]], dtype=i8)
    joints = np.array([1, 0], dtype=i8)
    local = np.stack([eye, eye])
    local[0, 0, 3] = 1.0
    shapes = (
        pairs,
        joints,
        np.array([gjk.SPHERE, gjk.BOX], dtype=i8),
        np.array([[0.1, 0.0, 0.0], [0.2, 0.2, 0.2]]),
        local,
        np.zeros((1, 3)),
        np.zeros(2, dtype=i8),
        np.zeros(1, dtype=i8),
        np.zeros(2, dtype=i8),
        np.zeros(2, dtype=i8),
    )
    weights = np.ones((1, 1))
    rates = (np.ones(1, dtype=i8), np.zeros(1, dtype=i8), np.zeros((1, 3)), np.full(1, 0.1), weights, weights.copy())
    todo = np.zeros(1, dtype=i8)
    qa, qb = np.zeros(1), np.full(1, 0.1)
    one = np.ones(1)
    advance(
        qa,
        qb,
        0.01,
        1e-4,
        100,
        todo,
        one,
        np.zeros(1, dtype=np.bool_),
        one,
        one,
        one,
        (1e-6, 3e-6),
        chain,
        shapes,
        rates,
    )
    proxies = (
        pairs,
        joints,
        np.zeros((2, 3)),
        np.array([0.1, 0.35]),
        np.array([0], dtype=i8),
        np.array([0], dtype=i8),
        np.eye(3)[None].copy(),
        np.zeros((1, 3)),
        np.full((1, 3), 0.2),
    )
    clearance_candidates(np.zeros((1, 1)), np.zeros(1), 1.0, (1e-6, 3e-6), chain, shapes, proxies, np.ones((1, 1)))
    frames, J = chain_frames(qa, *chain)
    collision_rows(frames, np.ascontiguousarray(J), np.zeros(3), np.zeros(1), np.zeros(1, dtype=np.bool_), 0.5,
                   proxies, shapes, np.array([[1, 0]], dtype=i8), (np.eye(3), np.zeros(3)), (1e-6, 3e-6),
                   (1.0, 0.012, 0.2))  # fmt: skip
    carried = (np.zeros(1, dtype=i8), np.zeros(1), np.zeros(1, dtype=np.bool_), np.zeros(1), np.zeros(1), np.zeros(1))
    rows_out = (np.zeros(1, dtype=i8), np.zeros((1, 1)), np.zeros(1), np.zeros(1))
    groups = (np.zeros(1, dtype=i8), np.zeros(1, dtype=i8))
    rows_or_carry(qa, chain, np.zeros((2, 4, 4)), np.zeros((6, 1)), np.ascontiguousarray(J), np.zeros(3),
                  np.full(1, 0.1), np.zeros(1), np.zeros(1, dtype=np.bool_), 0.5, 0.01, 0.15, True, proxies, shapes,
                  np.array([[1, 0]], dtype=i8), (np.eye(3), np.zeros(3)), (1e-6, 3e-6), (1.0, 0.012, 0.2), rates,
                  carried, groups, rows_out)  # fmt: skip
    configs = np.stack([qa, qa + 0.01])
    verify_steps(configs, np.zeros((1, 6, 1)), np.zeros((1, 3)), chain, np.zeros((2, 4, 4)), np.zeros((6, 1)),
                 np.full(1, 0.1), np.zeros(1, dtype=np.bool_), 0.5, 0.01, 0.15, proxies, shapes,
                 np.array([[1, 0]], dtype=i8), (np.eye(3), np.zeros(3)), (1e-6, 3e-6), (1.0, 0.012, 0.2), rates,
                 carried, groups, rows_out, np.zeros(1), np.zeros(1, dtype=i8))  # fmt: skip
    guard_steps(configs, chain, np.full(1, 0.1), np.zeros(1, dtype=np.bool_), 0.01, 0.15, rates, carried, groups,
                1e-4, 100, (1e-6, 3e-6), shapes)  # fmt: skip


@_jit
def collision_rows(frames, J, p_tip, lower, exact, reach, proxies, shapes, pair_joints, base, exact_gap, rows_args):
    """A step's distance rows in one call, when every cached bound is at its configuration (the next step).

    The pairs that may be within ``reach`` [m] (:func:`planner.kernels.near_candidates`:
    ``lower`` (P,) raised by the proxies in place) are measured with
    :func:`planner.gjk.shape_witness` (their bounds written into ``lower``, exact where GJK's gap
    is within ``exact_gap``); those nearer than reach give the rows
    (:func:`planner.kernels.distance_rows` with J (6, n), p_tip (3,) and rows_args = (gain, safe,
    push_limit); points and normals in the base frame: base = (R, t), world → base).
    Returns ``(pairs (m,), G (m, n), h (m,), push (n,), measured, touching)``; touching: a
    measured pair's cores meet (nothing else is then meaningful: the caller asks coal).
    """
    pair_geometries, geometry_joint, kinds, params, local, vertices, graph_start, graph, starts, counts = shapes
    near = near_candidates(frames, lower, exact, reach, *proxies)
    m = near.size
    pairs = np.empty(m, dtype=np.int64)
    distance = np.empty(m)
    point_a, point_b, normal = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3))
    joint_a, joint_b = np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64)
    pa, pb, nrm = np.empty(3), np.empty(3), np.empty(3)
    ws, Ma, Mb = _scratch()
    R, t = base
    k = 0
    for row in range(m):
        i = near[row]
        a, b = pair_geometries[i, 0], pair_geometries[i, 1]
        _rigid_product_into(frames[geometry_joint[a]], local[a], Ma)
        _rigid_product_into(frames[geometry_joint[b]], local[b], Mb)
        lo, up, touching = gjk.shape_witness(kinds[a], params[a], Ma[:3, :3], Ma[:3, 3], kinds[b], params[b],
                                                Mb[:3, :3], Mb[:3, 3], vertices, graph_start, graph, starts[a],
                                                counts[a], starts[b], counts[b], pa, pb, nrm, math.inf, ws)  # fmt: skip
        if touching:
            return pairs[:0], np.zeros((0, J.shape[1])), np.zeros(0), np.zeros(J.shape[1]), row + 1, True
        lower[i] = lo
        exact[i] = up - lo <= exact_gap[0] + exact_gap[1] * abs(up)
        if up < reach:  # (as coal's distance: the pair's nearest points, up to GJK's gap)
            pairs[k] = i
            distance[k] = up
            for d in range(3):
                point_a[k, d] = R[d, 0] * pa[0] + R[d, 1] * pa[1] + R[d, 2] * pa[2] + t[d]
                point_b[k, d] = R[d, 0] * pb[0] + R[d, 1] * pb[1] + R[d, 2] * pb[2] + t[d]
                normal[k, d] = R[d, 0] * nrm[0] + R[d, 1] * nrm[1] + R[d, 2] * nrm[2]
            joint_a[k], joint_b[k] = pair_joints[i, 0], pair_joints[i, 1]
            k += 1
    gain, safe, push_limit = rows_args
    G, h, push = distance_rows(J, p_tip, distance[:k], point_a[:k], point_b[:k], normal[:k], joint_a[:k],
                               joint_b[:k], gain, safe, reach, push_limit)  # fmt: skip
    return pairs[:k], G, h, push, m, False
