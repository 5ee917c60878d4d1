r"""Cheap lower bounds on the distances of a collision checker's pairs, without computing any distance.

Two bounds, used by :class:`planner.collision.CollisionChecker` to skip coal's distance
computations (each a few µs) for the pairs they show to be far enough:

* :func:`proxy_bounds` — *at a configuration*: each geometry lies inside its bounding sphere, so
  two geometries are at least ‖c_a − c_b‖ − ρ_a − ρ_b apart (also as a penetration depth, which is
  at most the spheres' overlap); a fixed box (half-sides h, frame R, t) is at least
  ‖max(|Rᵀ(c − t)| − h, 0)‖ − ρ from a sphere (c, ρ) whose centre is outside it, and
  −ρ − minᵢ (hᵢ − |Rᵀ(c − t)|ᵢ) (the way out) from one inside.
* :func:`pair_rates` — *along a joint-space segment* q(t) = q_a + t Δq, t ∈ [0, 1]: the pair's
  distance moves by at most ``min(t B, t f + t² M / 2)`` from t = 0 (see the function).

Both are numpy functions on whole arrays of pairs; :mod:`planner.kernels` has compiled twins
with the same signatures (:mod:`planner.accel` chooses). The arrays come from the checker:
pair rows index its pairs, geometry rows its geometries, joint rows 0..n (0: the world).
"""

from __future__ import annotations

import numpy as np

__all__ = ["candidates_at", "carry_bounds", "near_candidates", "pair_rates", "proxy_bounds", "rate_groups"]


def pair_rates(
    J: np.ndarray,
    frames: np.ndarray,
    dq: np.ndarray,
    pairs: np.ndarray,
    mover_joint: np.ndarray,
    frame_joint: np.ndarray,
    mover_centre: np.ndarray,
    mover_radius: np.ndarray,
    reach_weights: np.ndarray,
    weights: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""``(B, f, M)`` (each (p,), m) of the pairs ``pairs`` for the segment q_a → q_a + Δq.

    Seen from the pair's body nearer the base (the "frame", carried by joint k_f), a point x of
    the other body (the "mover", joint k_m > k_f; bounding sphere (c, ρ), c in joint k_m's
    frame) moves at q_a with the relative twist ξ = Σ_{k_f<j≤k_m} ξ_j Δq_j (ξ_j = [v_j; ω_j]
    the spatial Jacobian's columns), at speed at most f = ‖v + ω × c‖ + ‖ω‖ ρ (c in the world).
    Along the segment its acceleration is at most

    .. math:: M = \sum_j |Δq_j| \big(2 R_j \sum_{i<j} |Δq_i| + \sum_{i \ge j} |Δq_i| r_i\big)

    (R_j ≥ |x − p_j| and r_j ≥ the distance of x from joint j's axis, static bounds:
    ``reach_weights`` and ``weights``, zero outside the joints between the bodies):
    differentiating ẋ = Σ_j ω_j × (x − p_j) q̇_j once more gives Σ_j q̇_j (ω̇_j × (x − p_j)
    + ω_j × (ẋ − ṗ_j)), with ‖ω̇_j‖ ≤ Σ_{i<j} |q̇_i| and ‖ẋ − ṗ_j‖ ≤ Σ_{i<j} |q̇_i| R_j
    + Σ_{i≥j} |q̇_i| r_i. (The sums over i < j run from the first joint here: larger, so still
    bounds.) B = Σ_j r_j |Δq_j| is Schwarzer, Saha & Latombe's (2005) bound on the whole motion.
    So between t = 0 and t the distance changes by at most t B and by at most t f + t² M / 2.

    Args:
        J: (6, n) spatial Jacobian at q_a, world frame, rows [v; ω] (Pinocchio's ``data.J``).
        frames: (n + 1, 4, 4) the joints' placements at q_a (frames[0]: the world).
        dq: (n,) the segment's Δq.
        pairs: (p,) rows of the pair arrays.
        mover_joint: (P,) k_m of every pair.
        frame_joint: (P,) k_f of every pair.
        mover_centre: (P, 3) c in joint k_m's frame.
        mover_radius: (P,) ρ.
        reach_weights: (P, n) R.
        weights: (P, n) r.
    """
    n = dq.size
    adq = np.abs(dq)
    twists = np.zeros((n + 1, 6))  # twists[k] = Σ_{j≤k} ξ_j Δq_j
    np.cumsum((J * dq).T, axis=0, out=twists[1:])
    km, kf = mover_joint[pairs], frame_joint[pairs]
    xi = twists[km] - twists[kf]
    c = np.einsum("pij,pj->pi", frames[km, :3, :3], mover_centre[pairs]) + frames[km, :3, 3]
    w = xi[:, 3:]
    v = xi[:, :3] + np.cross(w, c)
    f = np.sqrt(np.einsum("pi,pi->p", v, v)) + np.sqrt(np.einsum("pi,pi->p", w, w)) * mover_radius[pairs]
    total = np.cumsum(adq)
    r = weights[pairs]
    B = r @ adq
    M = reach_weights[pairs] @ (2.0 * adq * (total - adq)) + r @ (adq * total)
    return B, f, M


def proxy_bounds(
    frames: np.ndarray,
    pairs: np.ndarray,
    pair_geometries: np.ndarray,
    geometry_joint: np.ndarray,
    centre: np.ndarray,
    radius: np.ndarray,
    pair_box: np.ndarray,
    pair_ball: np.ndarray,
    box_rotation: np.ndarray,
    box_position: np.ndarray,
    box_half: np.ndarray,
) -> np.ndarray:
    """(p,) lower bounds [m] on the distances of the pairs ``pairs`` at the configuration of ``frames``.

    Args:
        frames: (n + 1, 4, 4) the joints' placements (frames[0]: the world).
        pairs: (p,) rows of the pair arrays.
        pair_geometries: (P, 2) the two geometries of every pair.
        geometry_joint: (G,) the joint carrying every geometry (0: fixed).
        centre: (G, 3) bounding-sphere centres in their joint's frame.
        radius: (G,) their radii.
        pair_box: (P,) the row in the box arrays of the pair's fixed box, -1 for none.
        pair_ball: (P,) the pair's other geometry (the one taken as a sphere against the box).
        box_rotation: (K, 3, 3) the fixed boxes' world rotations.
        box_position: (K, 3) their centres.
        box_half: (K, 3) their half-sides.
    """
    a, b = pair_geometries[pairs, 0], pair_geometries[pairs, 1]
    ka, kb = geometry_joint[a], geometry_joint[b]
    ca = np.einsum("pij,pj->pi", frames[ka, :3, :3], centre[a]) + frames[ka, :3, 3]
    cb = np.einsum("pij,pj->pi", frames[kb, :3, :3], centre[b]) + frames[kb, :3, 3]
    gap = ca - cb
    lower = np.sqrt(np.einsum("pi,pi->p", gap, gap)) - radius[a] - radius[b]
    box = pair_box[pairs]
    rows = np.flatnonzero(box >= 0)
    if rows.size:
        i = box[rows]
        ball = pair_ball[pairs[rows]]
        c = np.where((ball == a[rows])[:, None], ca[rows], cb[rows])
        local = np.einsum("pji,pj->pi", box_rotation[i], c - box_position[i])
        excess = np.abs(local) - box_half[i]
        out = np.maximum(excess, 0.0)
        deepest = excess.max(axis=1)
        gap_box = np.where(deepest > 0.0, np.sqrt(np.einsum("pi,pi->p", out, out)), deepest)
        lower[rows] = np.maximum(lower[rows], gap_box - radius[ball])
    return lower


def carry_bounds(
    J: np.ndarray,
    frames: np.ndarray,
    dq: np.ndarray,
    lower: np.ndarray,
    exact: np.ndarray,
    margin: float,
    tight_within: float,
    mover_joint: np.ndarray,
    frame_joint: np.ndarray,
    mover_centre: np.ndarray,
    mover_radius: np.ndarray,
    reach_weights: np.ndarray,
    weights: np.ndarray,
    todo: np.ndarray,
    d0: np.ndarray,
    d0_exact: np.ndarray,
    B_todo: np.ndarray,
    f_todo: np.ndarray,
    M_todo: np.ndarray,
    group: np.ndarray | None = None,
    group_pair: np.ndarray | None = None,
) -> tuple[int, int]:
    """Carry every pair's lower bound at q_a over the segment q_a → q_a + Δq, in place; what is left to check.

    ``lower`` (P,) holds lower bounds [m] at q_a (``exact`` (P,) where they are computed
    distances); on return it holds bounds over the whole segment (so at its end, too):
    lower − min(B, f + M / 2) (:func:`pair_rates`) where lower − B < ``tight_within`` [m],
    lower − B elsewhere (pairs that far need no tight bound: f = M = inf there), and ``exact``
    is all False. Returns ``(m, k)``: the m pairs whose carried bound is below ``margin`` are
    written to the first m entries of the (P,) buffers ``todo`` (their indices, in order),
    ``d0`` and ``d0_exact`` (their bounds at q_a before, and whether those were exact),
    ``B_todo``, ``f_todo``, ``M_todo`` (their rates); k is the pair with the smallest carried
    bound. (Buffers, not new arrays: the compiled twin's returned arrays cost ~0.5 µs each to
    hand back to Python, and most steps leave nothing to check.) ``group``, ``group_pair``
    (:func:`rate_groups`): which pairs' rates are the same computation, for the compiled twin,
    which makes each once; here every pair's is computed (the same numbers).
    """
    B = weights @ np.abs(dq)
    before, was_exact = lower.copy(), exact.copy()
    lower -= B
    exact[:] = False
    close = np.flatnonzero(lower < tight_within)
    f, M = np.full(lower.size, np.inf), np.full(lower.size, np.inf)
    if close.size:
        _, f[close], M[close] = pair_rates(
            J, frames, dq, close, mover_joint, frame_joint, mover_centre, mover_radius, reach_weights, weights
        )
        lower[close] = before[close] - np.minimum(B[close], f[close] + 0.5 * M[close])
    rows = np.flatnonzero(lower < margin)
    m = rows.size
    todo[:m], d0[:m], d0_exact[:m] = rows, before[rows], was_exact[rows]
    B_todo[:m], f_todo[:m], M_todo[:m] = B[rows], f[rows], M[rows]
    return m, int(np.argmin(lower))


def rate_groups(*rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(group (P,), group_pair (G,))``: the pairs whose rows are equal in every array of ``rows``, grouped.

    Each array has P rows (1-d arrays: one value a pair); pairs i and k are in one group when all
    their rows are equal, and ``group_pair[group[i]]`` is a pair of i's group. For
    :func:`carry_bounds`, given the rates' inputs (weights, reach weights, mover and frame joints,
    mover centre and radius): pairs of one group have the same rates, to the bit.
    """
    P = len(rows[0]) if rows else 0
    if P == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    keys = np.hstack([np.asarray(r, dtype=float).reshape(P, -1) for r in rows])
    _, first, group = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    return np.ascontiguousarray(group.reshape(-1), dtype=np.int64), np.ascontiguousarray(first, dtype=np.int64)


def near_candidates(
    frames: np.ndarray,
    lower: np.ndarray,
    exact: np.ndarray,
    distance: float,
    pair_geometries: np.ndarray,
    geometry_joint: np.ndarray,
    centre: np.ndarray,
    radius: np.ndarray,
    pair_box: np.ndarray,
    pair_ball: np.ndarray,
    box_rotation: np.ndarray,
    box_position: np.ndarray,
    box_half: np.ndarray,
) -> np.ndarray:
    """The pairs that may be closer than ``distance`` at the configuration of ``frames``, their bounds raised in place.

    ``lower`` (P,) holds lower bounds [m] at that configuration; each one below ``distance``
    is raised to its :func:`proxy_bounds` where that is larger (``exact`` cleared there), and
    the pairs still below are returned (P,) int64 indices, in order.
    """
    near = np.flatnonzero(lower < distance)
    if near.size:
        proxy = proxy_bounds(
            frames,
            near,
            pair_geometries,
            geometry_joint,
            centre,
            radius,
            pair_box,
            pair_ball,
            box_rotation,
            box_position,
            box_half,
        )
        better = proxy > lower[near]
        lower[near[better]] = proxy[better]
        exact[near[better]] = False
        near = near[proxy < distance]
    return near


def candidates_at(
    frames: np.ndarray,
    q: np.ndarray,
    anchors: np.ndarray,
    anchor_lower: np.ndarray,
    weights: np.ndarray,
    distance: float,
    pair_geometries: np.ndarray,
    geometry_joint: np.ndarray,
    centre: np.ndarray,
    radius: np.ndarray,
    pair_box: np.ndarray,
    pair_ball: np.ndarray,
    box_rotation: np.ndarray,
    box_position: np.ndarray,
    box_half: np.ndarray,
) -> np.ndarray:
    """The pairs that may be closer than ``distance`` [m] at q (n,), from bounds cached elsewhere; nothing written.

    A pair's bound at q is ``anchor_lower − Σ_j weights_j |q_j − anchors_j|`` (its lower bound
    at its anchor configuration (P, n), carried by the static bound, which holds between any two
    configurations of a revolute chain), raised to its :func:`proxy_bounds` at q (``frames``)
    where that bound is below ``distance``. Returns the (p,) int64 pairs still below, in order.
    """
    lower = anchor_lower - np.einsum("pn,pn->p", weights, np.abs(q - anchors))
    exact = np.zeros(lower.size, dtype=bool)  # (near_candidates' flags, here unused: the cache is not written)
    return near_candidates(
        frames,
        lower,
        exact,
        distance,
        pair_geometries,
        geometry_joint,
        centre,
        radius,
        pair_box,
        pair_ball,
        box_rotation,
        box_position,
        box_half,
    )
