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
from planner.kernels import _rigid_product, chain_frames, pair_rates

__all__ = ["CLEAR", "ASK_COAL", "UNSUPPORTED_SHAPE", "advance"]

#: :func:`advance`'s statuses: certified; not certified here (coal decides); a shape gjk does not measure.
CLEAR, ASK_COAL, UNSUPPORTED_SHAPE = 0, 1, 2
#: Intervals one pair's bisection may hold at once (a depth-first stack; deeper: coal decides).
STACK = 64

_jit = numba.njit(cache=True, nogil=True)


@_jit
def _distance(frames, pair, shapes):
    """``(lower, upper)`` [m] of pair ``pair`` with the joints at ``frames`` (n + 1, 4, 4)."""
    pair_geometries, geometry_joint, kinds, params, local, vertices, starts, counts = shapes
    a, b = pair_geometries[pair, 0], pair_geometries[pair, 1]
    Ma = _rigid_product(frames[geometry_joint[a]], local[a])
    Mb = _rigid_product(frames[geometry_joint[b]], local[b])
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
        starts[a],
        counts[a],
        starts[b],
        counts[b],
    )


@_jit
def _speed(frames, J, dq, pair, rates):
    """The speed bound f [m] of pair ``pair`` at the configuration of ``frames``, J (pair_rates' f for Δq)."""
    mover_joint, frame_joint, mover_centre, mover_radius, reach_weights, weights = rates
    one = np.empty(1, dtype=np.int64)
    one[0] = pair
    J, frames = np.ascontiguousarray(J), np.ascontiguousarray(frames)  # (chain_frames' arrays are typed 'A')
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
    params, local placements (G, 4, 4) in the joints' frames, vertices, starts, counts);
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
    queries = 0
    for i in range(p):
        lo, up = _distance(frames_b, todo[i], shapes)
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
        e0[i] = _distance(frames_a, todo[i], shapes)[0]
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
            dm = _distance(frames, todo[i], shapes)[0]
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
