r"""Certified distances between convex shapes, compiled (numba): GJK with a duality-gap lower bound.

The motion guard's compiled kernel (:mod:`planner.distance_kernelss`) measures the pairs it
bisects here instead of through coal, which costs a Python call (~1–3 µs) a pair. What a
guard needs is a *lower bound* it can trust, so every result is the pair
``(lower, upper)`` with ``lower ≤ distance ≤ upper``:

* GJK (Gilbert, Johnson & Keerthi 1988) walks a simplex of the Minkowski difference
  C = A − B toward the origin; its current point v ∈ C gives ``upper = ‖v‖``;
* for any direction u (‖u‖ = 1), every c ∈ C has u·c ≥ min_{c'∈C} u·c' = u·w, w the support
  point of C in −u, so ‖c‖ ≥ u·w: with u = v/‖v‖, ``lower = v·w/‖v‖`` (the duality gap
  ‖v‖ − v·w/‖v‖ is GJK's stopping test, van den Bergen 1999). This holds whatever the
  simplex solver's rounding: w is an actual support point.

Spheres and capsules are a point and a segment with a radius (their distance is the cores'
less both radii, exactly); boxes, cylinders (axis z, as coal's) and convex hulls (vertices)
are their support functions. Shapes in contact give ``lower = -radii`` (≤ the signed
distance's lower bound of 0 for the cores: the guard then asks coal). Shape kinds:
:data:`SPHERE`, :data:`BOX`, :data:`CYLINDER`, :data:`CAPSULE`, :data:`CONVEX`;
``params`` = (radius, 0, 0), (half sides), (radius, half length, 0), (radius, half length, 0),
(0, 0, 0) and vertices ``vertices[start : start + count]`` in the shape's frame, whose support
points GJK's iterations find by hill climbing the hull's vertex graph (coal's ``neighbors``);
the final lower bound takes every vertex, so it holds even for a wrong graph.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = [
    "SPHERE",
    "BOX",
    "CYLINDER",
    "CAPSULE",
    "CONVEX",
    "UNSUPPORTED",
    "shape_distance",
    "shape_witness",
    "workspace",
]

SPHERE, BOX, CYLINDER, CAPSULE, CONVEX = 0, 1, 2, 3, 4
#: A kind this module cannot measure (triangle meshes, …): coal measures it.
UNSUPPORTED = -1
#: GJK iterations before it stops with the bounds it has (polytopes converge in a few; a cylinder's rim can
#: take all of them, its bounds then up to ~1e-6 m apart: still bounds).
MAX_ITERATIONS = 64
#: Stop once upper − lower ≤ ABSOLUTE_GAP + RELATIVE_GAP·upper [m].
ABSOLUTE_GAP = 1e-7
RELATIVE_GAP = 1e-6

_jit = numba.njit(cache=True, nogil=True)


@_jit
def _support(kind, params, R, t, vertices, graph_start, graph, start, count, hint, d0, d1, d2, out):
    """The support point in world direction d of a shape's *core* (a sphere's centre, a capsule's axis) into out.

    A convex hull's is found by hill climbing its vertex graph from vertex ``hint`` (global row;
    every vertex when hint < 0). Returns the vertex taken (-1 for the other kinds).
    """
    # direction in the shape's frame: Rᵀ d
    l0 = R[0, 0] * d0 + R[1, 0] * d1 + R[2, 0] * d2
    l1 = R[0, 1] * d0 + R[1, 1] * d1 + R[2, 1] * d2
    l2 = R[0, 2] * d0 + R[1, 2] * d1 + R[2, 2] * d2
    s0 = s1 = s2 = 0.0
    taken = -1
    if kind == BOX:
        s0 = params[0] if l0 >= 0.0 else -params[0]
        s1 = params[1] if l1 >= 0.0 else -params[1]
        s2 = params[2] if l2 >= 0.0 else -params[2]
    elif kind == CYLINDER:
        rho = math.sqrt(l0 * l0 + l1 * l1)
        if rho > 0.0:
            s0 = params[0] * l0 / rho
            s1 = params[0] * l1 / rho
        s2 = params[1] if l2 >= 0.0 else -params[1]
    elif kind == CAPSULE:
        s2 = params[1] if l2 >= 0.0 else -params[1]
    elif kind == CONVEX:
        if hint < 0:
            best = -math.inf
            for k in range(start, start + count):
                x = vertices[k, 0] * l0 + vertices[k, 1] * l1 + vertices[k, 2] * l2
                if x > best:
                    best, taken = x, k
        else:
            taken = hint
            best = vertices[taken, 0] * l0 + vertices[taken, 1] * l1 + vertices[taken, 2] * l2
            for _ in range(count):  # (each move raises the value: at most count moves)
                moved = False
                for e in range(graph_start[taken], graph_start[taken + 1]):
                    k = graph[e]
                    x = vertices[k, 0] * l0 + vertices[k, 1] * l1 + vertices[k, 2] * l2
                    if x > best:
                        best, taken, moved = x, k, True
                if not moved:
                    break
        s0, s1, s2 = vertices[taken, 0], vertices[taken, 1], vertices[taken, 2]
    out[0] = R[0, 0] * s0 + R[0, 1] * s1 + R[0, 2] * s2 + t[0]
    out[1] = R[1, 0] * s0 + R[1, 1] * s1 + R[1, 2] * s2 + t[1]
    out[2] = R[2, 0] * s0 + R[2, 1] * s1 + R[2, 2] * s2 + t[2]
    return taken


@_jit
def _radius(kind, params):
    """The radius a sphere's or capsule's core is inflated by, m (0 for the other kinds)."""
    return params[0] if kind == SPHERE or kind == CAPSULE else 0.0


@_jit
def _workspace():
    """Scratch arrays of :func:`_closest`: (G, rhs, E, H, mu, idx, best_lam)."""
    return (np.empty((3, 3)), np.empty(3), np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty(4, dtype=np.int64),
            np.empty(4))  # fmt: skip


@_jit
def workspace():
    """The scratch arrays of one GJK run, for a caller that measures many distances (numba allocates each array).

    ``(W, A, B (4, 3), lam (4,), closest's (see _workspace), v, pa, pb, point_a, point_b (3,))``.
    """
    return (np.empty((4, 3)), np.empty((4, 3)), np.empty((4, 3)), np.empty(4), _workspace(), np.empty(3), np.empty(3),
            np.empty(3), np.empty(3), np.empty(3))  # fmt: skip


@_jit
def _closest(W, k, v, A, B, lam, work):
    """Reduce the simplex W[:k] (its last point the newest) to the face nearest the origin; v ← that point.

    A, B (4, 3): the shapes' support points of each simplex point (W = A − B), reduced the same
    way; lam (4,): the kept points' barycentric weights (v = Σ lam_i W_i); work: the scratch
    arrays :func:`_workspace` gives (allocated once by the caller, not once an iteration).
    Returns the new size (0: the origin is inside the simplex, v = 0). Tries every subset
    holding the newest point (GJK's newest point is in the next simplex): the nearest point of
    each subset's affine hull, kept when its barycentric weights are all ≥ 0; the smallest
    norm among those is the simplex's nearest point (it lies inside the face it comes from).
    """
    best = math.inf
    best_mask = 0
    b0 = b1 = b2 = 0.0
    G, rhs, E, H, mu, idx, best_lam = work
    best_lam[:] = 0.0
    newest = 1 << (k - 1)
    for mask in range(1, 1 << k):
        if not mask & newest:
            continue
        m = 0
        for i in range(k):
            if mask & (1 << i):
                idx[m] = i
                m += 1
        o = idx[0]
        # v = w_o + Σ_{i≥1} μ_i (w_i − w_o): (Eᵀ E) μ = −Eᵀ w_o
        for i in range(m - 1):
            for d in range(3):
                E[i, d] = W[idx[i + 1], d] - W[o, d]
        for i in range(m - 1):
            rhs[i] = -(E[i, 0] * W[o, 0] + E[i, 1] * W[o, 1] + E[i, 2] * W[o, 2])
            for j in range(m - 1):
                G[i, j] = E[i, 0] * E[j, 0] + E[i, 1] * E[j, 1] + E[i, 2] * E[j, 2]
        mu[0] = mu[1] = mu[2] = 0.0
        if m == 2:
            if not G[0, 0] > 1e-30:
                continue
            mu[0] = rhs[0] / G[0, 0]
        elif m == 3:
            det = G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]
            if not abs(det) > 1e-12 * G[0, 0] * G[1, 1]:  # (a flat triangle: its edges do)
                continue
            mu[0] = (rhs[0] * G[1, 1] - G[0, 1] * rhs[1]) / det
            mu[1] = (G[0, 0] * rhs[1] - rhs[0] * G[1, 0]) / det
        elif m == 4:
            det = (
                G[0, 0] * (G[1, 1] * G[2, 2] - G[1, 2] * G[2, 1])
                - G[0, 1] * (G[1, 0] * G[2, 2] - G[1, 2] * G[2, 0])
                + G[0, 2] * (G[1, 0] * G[2, 1] - G[1, 1] * G[2, 0])
            )
            if not abs(det) > 1e-10 * G[0, 0] * G[1, 1] * G[2, 2]:  # (a flat tetrahedron: its faces do)
                continue
            for c in range(3):  # Cramer's rule, column c replaced by rhs
                for r in range(3):
                    for cc in range(3):
                        H[r, cc] = rhs[r] if cc == c else G[r, cc]
                mu[c] = (
                    H[0, 0] * (H[1, 1] * H[2, 2] - H[1, 2] * H[2, 1])
                    - H[0, 1] * (H[1, 0] * H[2, 2] - H[1, 2] * H[2, 0])
                    + H[0, 2] * (H[1, 0] * H[2, 1] - H[1, 1] * H[2, 0])
                ) / det
        lam0 = 1.0
        ok = True
        for i in range(m - 1):
            lam0 -= mu[i]
            if mu[i] < 0.0:
                ok = False
        if not ok or lam0 < 0.0:
            continue
        x0, x1, x2 = W[o, 0], W[o, 1], W[o, 2]
        for i in range(m - 1):
            x0 += mu[i] * E[i, 0]
            x1 += mu[i] * E[i, 1]
            x2 += mu[i] * E[i, 2]
        if m == 4:  # (the origin is inside the tetrahedron)
            x0 = x1 = x2 = 0.0
        norm = x0 * x0 + x1 * x1 + x2 * x2
        if norm < best:
            best, best_mask = norm, mask
            b0, b1, b2 = x0, x1, x2
            best_lam[0] = lam0
            for i in range(m - 1):
                best_lam[i + 1] = mu[i]
    if best_mask == 0:  # (rounding left no face: keep the newest point alone)
        best_mask = newest
        b0, b1, b2 = W[k - 1, 0], W[k - 1, 1], W[k - 1, 2]
        best_lam[0] = 1.0
    v[0], v[1], v[2] = b0, b1, b2
    m = 0
    for i in range(k):
        if best_mask & (1 << i):
            for d in range(3):
                W[m, d] = W[i, d]
                A[m, d] = A[i, d]
                B[m, d] = B[i, d]
            lam[m] = best_lam[m]
            m += 1
    if m == 4:
        return 0
    return m


@_jit
def shape_distance(
    kind_a,
    params_a,
    R_a,
    t_a,
    kind_b,
    params_b,
    R_b,
    t_b,
    vertices,
    graph_start,
    graph,
    start_a,
    count_a,
    start_b,
    count_b,
    above,
    ws,
):
    """``(lower, upper)`` [m] on the distance between two placed convex shapes (module docstring).

    R (3, 3), t (3,): each shape's placement in the world; vertices (V, 3): the convex hulls'
    points, shape frames, rows start..start + count; graph_start (V + 1,), graph: each vertex's
    neighbours on its hull (rows graph[graph_start[k] : graph_start[k + 1]]), for hill climbing.
    The lower bound's support points are exact (every vertex, once at the end), whatever the
    graph. In contact: ``(−r_a − r_b, 0)``. ``above`` [m]: GJK stops as soon as its lower bound
    exceeds it (math.inf: at the gap; a caller that only needs "farther than x" passes x, and
    gets a valid but looser lower bound). ws: the scratch arrays (:func:`workspace`; one for
    many distances).
    """
    point_a, point_b = ws[8], ws[9]
    lower, upper, _ = _gjk(kind_a, params_a, R_a, t_a, kind_b, params_b, R_b, t_b, vertices, graph_start, graph,
                           start_a, count_a, start_b, count_b, point_a, point_b, above, ws)  # fmt: skip
    return lower, upper


@_jit
def shape_witness(
    kind_a,
    params_a,
    R_a,
    t_a,
    kind_b,
    params_b,
    R_b,
    t_b,
    vertices,
    graph_start,
    graph,
    start_a,
    count_a,
    start_b,
    count_b,
    point_a,
    point_b,
    normal,
    above,
    ws,
):
    """:func:`shape_distance`, and the nearest points (into point_a, point_b (3,)) and unit normal a → b (normal).

    The points are those of GJK's last simplex (on the shapes' surfaces: a sphere's or capsule's
    core point moved by its radius along the normal); normal = (p_b − p_a)/‖p_b − p_a‖ of the
    cores (with ``above`` finite and exceeded: those of GJK's simplex when it stopped). Returns
    ``(lower, upper, touching)``; when touching (the cores meet) the points and normal are not set.
    """
    lower, upper, touching = _gjk(kind_a, params_a, R_a, t_a, kind_b, params_b, R_b, t_b, vertices, graph_start,
                                  graph, start_a, count_a, start_b, count_b, point_a, point_b, above, ws)  # fmt: skip
    if touching:
        return lower, upper, True
    n0, n1, n2 = point_b[0] - point_a[0], point_b[1] - point_a[1], point_b[2] - point_a[2]
    norm = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    if not norm > 1e-12:
        return lower, upper, True
    normal[0], normal[1], normal[2] = n0 / norm, n1 / norm, n2 / norm
    ra, rb = _radius(kind_a, params_a), _radius(kind_b, params_b)
    for d in range(3):
        point_a[d] += ra * normal[d]
        point_b[d] -= rb * normal[d]
    return lower, upper, False


@_jit
def _gjk(
    kind_a,
    params_a,
    R_a,
    t_a,
    kind_b,
    params_b,
    R_b,
    t_b,
    vertices,
    graph_start,
    graph,
    start_a,
    count_a,
    start_b,
    count_b,
    point_a,
    point_b,
    above,
    ws,
):
    """GJK: ``(lower, upper, touching)``; the cores' nearest points into point_a, point_b (ws: :func:`workspace`).

    Stops at the duality gap, or once the lower bound (radii off) exceeds ``above`` [m].
    """
    ra, rb = _radius(kind_a, params_a), _radius(kind_b, params_b)
    W, A, B, lam, work, v, pa, pb = ws[0], ws[1], ws[2], ws[3], ws[4], ws[5], ws[6], ws[7]
    lam[:] = 0.0
    # start from the difference of the placements' origins (any point of C does)
    ha = _support(kind_a, params_a, R_a, t_a, vertices, graph_start, graph, start_a, count_a, -1,
                  t_b[0] - t_a[0], t_b[1] - t_a[1], t_b[2] - t_a[2], pa)  # fmt: skip
    hb = _support(kind_b, params_b, R_b, t_b, vertices, graph_start, graph, start_b, count_b, -1,
                  t_a[0] - t_b[0], t_a[1] - t_b[1], t_a[2] - t_b[2], pb)  # fmt: skip
    for d in range(3):
        v[d] = pa[d] - pb[d]
        W[0, d], A[0, d], B[0, d] = v[d], pa[d], pb[d]
    lam[0] = 1.0
    k = 1
    lower = 0.0
    upper = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    for _ in range(MAX_ITERATIONS):
        vv = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        norm = math.sqrt(vv)
        if norm < upper:
            upper = norm
        if not norm > 1e-12:  # the cores touch
            return -ra - rb, 0.0, True
        # w = s_A(−v) − s_B(v): the support point of C = A − B in −v
        ha = _support(kind_a, params_a, R_a, t_a, vertices, graph_start, graph, start_a, count_a, ha,
                      -v[0], -v[1], -v[2], pa)  # fmt: skip
        hb = _support(kind_b, params_b, R_b, t_b, vertices, graph_start, graph, start_b, count_b, hb,
                      v[0], v[1], v[2], pb)  # fmt: skip
        w0, w1, w2 = pa[0] - pb[0], pa[1] - pb[1], pa[2] - pb[2]
        bound = (v[0] * w0 + v[1] * w1 + v[2] * w2) / norm
        if bound > lower:
            lower = bound
        if upper - lower <= ABSOLUTE_GAP + RELATIVE_GAP * upper or lower - ra - rb > above:
            break
        # (a w already in the simplex would make no progress: the gap test above ends it first)
        W[k, 0], W[k, 1], W[k, 2] = w0, w1, w2
        for d in range(3):
            A[k, d], B[k, d] = pa[d], pb[d]
        k = _closest(W, k + 1, v, A, B, lam, work)
        if k == 0:
            return -ra - rb, 0.0, True
    for d in range(3):  # the nearest points of the cores: the simplex's weights on the shapes' points
        point_a[d] = 0.0
        point_b[d] = 0.0
        for i in range(k):
            point_a[d] += lam[i] * A[i, d]
            point_b[d] += lam[i] * B[i, d]
    if ha >= 0 or hb >= 0:  # (hill climbing: the bound again from exact support points, in the last direction)
        norm = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        if not norm > 1e-12:
            return -ra - rb, 0.0, True
        _support(
            kind_a, params_a, R_a, t_a, vertices, graph_start, graph, start_a, count_a, -1, -v[0], -v[1], -v[2], pa
        )
        _support(kind_b, params_b, R_b, t_b, vertices, graph_start, graph, start_b, count_b, -1, v[0], v[1], v[2], pb)
        lower = (v[0] * (pa[0] - pb[0]) + v[1] * (pa[1] - pb[1]) + v[2] * (pa[2] - pb[2])) / norm
    return lower - ra - rb, upper - ra - rb, False
