r"""Compiled kernels for the planner's hot loops (numba, the optional ``[fast]`` extra).

Each kernel computes what a numpy function of the planner computes, in one compiled call
instead of dozens of numpy calls on arrays of six or seven numbers (whose per-call cost, not
their arithmetic, is what a step costs in numpy). The results are the same to rounding; the
tests compare every kernel with its numpy twin and whole plans with each other.

This module imports numba: only :mod:`planner.accel` imports it, when the kernels are used
(see there for when). The kernels are compiled on first import and cached on disk
(``cache=True``: next to this file, or in numba's user cache folder when that is read-only);
``planner warmup`` fills the cache.

Small dense linear algebra is written out here (a Cholesky factorization, triangular solves,
and the cyclic Jacobi eigenvalue method for the near-singular case, Golub & Van Loan,
*Matrix Computations*, 4th ed., §8.5; its one-sided form for the SVD of held collision rows,
§8.6), so the kernels need no LAPACK binding. No
``fastmath``: the arithmetic is IEEE, as in numpy.
"""

from __future__ import annotations

import math

# python -m planner.kernels: compile the kernels into numba's cache (before this module's body runs)
if __name__ == "__main__":
    from planner import accel

    report = accel.warmup()
    print(f"planner kernels ready in {report.seconds:.2f} s")
    raise SystemExit(0)

import numba  # noqa: E402
import numpy as np  # noqa: E402

__all__ = [
    "box_step",
    "constrained_step",
    "joint_step",
    "advance_target",
    "position_task",
    "ik_iteration",
    "curve_distance",
    "beyond_curve",
    "pair_rates",
    "proxy_bounds",
    "chain_frames",
    "distance_rows",
    "near_candidates",
    "carry_bounds",
]

_jit = numba.njit(cache=True, nogil=True)  # helpers, compiled for the types their callers give

#: Sweeps of the Jacobi eigenvalue method before it gives up (it converges in 5–10 for 6×6).
_JACOBI_SWEEPS = 60


# ------------------------------------------------------------------------------------ linear algebra


@_jit
def _cholesky(A: np.ndarray, L: np.ndarray) -> bool:
    """Lower Cholesky factor L of the symmetric A (m, m) into L; False when A is not positive definite."""
    m = A.shape[0]
    for j in range(m):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:  # (NaN too)
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, m):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@_jit
def _cholesky_solve(L: np.ndarray, b: np.ndarray, y: np.ndarray) -> None:
    """Solve (L Lᵀ) y = b into y, for the lower Cholesky factor L (m, m): forward then back substitution."""
    m = L.shape[0]
    for i in range(m):
        t = b[i]
        for k in range(i):
            t -= L[i, k] * y[k]
        y[i] = t / L[i, i]
    for i in range(m - 1, -1, -1):
        t = y[i]
        for k in range(i + 1, m):
            t -= L[k, i] * y[k]
        y[i] = t / L[i, i]


@_jit
def _jacobi_eigh(A: np.ndarray, e: np.ndarray, V: np.ndarray) -> None:
    """Eigenvalues e (ascending) and eigenvectors V (columns) of the symmetric A (m, m), A left unchanged.

    Cyclic Jacobi: rotate away each off-diagonal entry that is not negligible next to its
    diagonal pair (|a_pq| > 1e-17·√|a_pp a_qq|, or any nonzero one next to a zero diagonal),
    until a sweep rotates nothing (at most ``_JACOBI_SWEEPS`` sweeps).
    """
    m = A.shape[0]
    B = A.copy()
    for i in range(m):
        for j in range(m):
            V[i, j] = 1.0 if i == j else 0.0
    for _ in range(_JACOBI_SWEEPS):
        rotated = False
        for p in range(m - 1):
            for q in range(p + 1, m):
                apq = B[p, q]
                if apq == 0.0 or abs(apq) <= 1e-17 * math.sqrt(abs(B[p, p] * B[q, q])):
                    continue
                rotated = True
                theta = (B[q, q] - B[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + math.sqrt(1.0 + theta * theta))
                if theta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = t * c
                for k in range(m):  # B ← B Jᵀ… columns p, q
                    bkp, bkq = B[k, p], B[k, q]
                    B[k, p] = c * bkp - s * bkq
                    B[k, q] = s * bkp + c * bkq
                for k in range(m):  # rows p, q
                    bpk, bqk = B[p, k], B[q, k]
                    B[p, k] = c * bpk - s * bqk
                    B[q, k] = s * bpk + c * bqk
                B[p, q] = 0.0
                B[q, p] = 0.0
                for k in range(m):
                    vkp, vkq = V[k, p], V[k, q]
                    V[k, p] = c * vkp - s * vkq
                    V[k, q] = s * vkp + c * vkq
        if not rotated:
            break
    for i in range(m):
        e[i] = B[i, i]
    for i in range(1, m):  # insertion sort, ascending, with the vectors
        j = i
        while j > 0 and e[j - 1] > e[j]:
            e[j - 1], e[j] = e[j], e[j - 1]
            for k in range(m):
                V[k, j - 1], V[k, j] = V[k, j], V[k, j - 1]
            j -= 1


@_jit
def _damped_solve(
    J: np.ndarray, free: np.ndarray, rhs: np.ndarray, eps: float, max_damping: float, x: np.ndarray
) -> float:
    """``planner.step._damped_solve`` on the free columns of J (rows, n): writes x[free], returns σ²_min (or ε²)."""
    rows, n = J.shape
    cols = np.flatnonzero(free)
    m = cols.size
    wide = m >= rows
    size = rows if wide else m
    A = np.empty((size, size))
    b = np.empty(size)
    if wide:  # A = J_f J_fᵀ, b = rhs
        for i in range(rows):
            b[i] = rhs[i]
            for j in range(i + 1):
                s = 0.0
                for c in cols:
                    s += J[i, c] * J[j, c]
                A[i, j] = s
                A[j, i] = s
    else:  # A = J_fᵀ J_f, b = J_fᵀ rhs
        for a in range(m):
            s = 0.0
            for r in range(rows):
                s += J[r, cols[a]] * rhs[r]
            b[a] = s
            for c in range(a + 1):
                s = 0.0
                for r in range(rows):
                    s += J[r, cols[a]] * J[r, cols[c]]
                A[a, c] = s
                A[c, a] = s
    eps2 = eps * eps
    L = np.empty((size, size))
    S = A.copy()
    for i in range(size):
        S[i, i] -= eps2
    y = np.empty(size)
    if _cholesky(S, L) and _cholesky(A, L):  # σ²_min ≥ ε²: no damping
        sigma2 = eps2
        _cholesky_solve(L, b, y)
    else:
        e = np.empty(size)
        V = np.empty((size, size))
        _jacobi_eigh(A, e, V)
        sigma2 = max(e[0], 0.0)
        lam2 = (1.0 - sigma2 / eps2) * max_damping * max_damping if sigma2 < eps2 else 0.0
        w = np.empty(size)
        for j in range(size):  # (Vᵀ b) / (e + λ²)
            s = 0.0
            for i in range(size):
                s += V[i, j] * b[i]
            w[j] = s / (e[j] + lam2)
        for i in range(size):
            s = 0.0
            for j in range(size):
                s += V[i, j] * w[j]
            y[i] = s
    if wide:
        for c in cols:
            s = 0.0
            for r in range(rows):
                s += J[r, c] * y[r]
            x[c] = s
    else:
        for a in range(m):
            x[cols[a]] = y[a]
    return sigma2


@_jit
def _nan_max(a: float, b: float) -> float:
    """The larger of a and b, NaN if either is (numpy's ``maximum``)."""
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


@_jit
def _clip(v: float, low: float, high: float) -> float:
    """The number v clipped into [low, high], NaN kept (as numpy's minimum/maximum do)."""
    if v < low:
        v = low
    if v > high:
        v = high
    return v


@_jit
def _most_over_limit(x: np.ndarray, free: np.ndarray, room_low: np.ndarray, room_high: np.ndarray) -> tuple[int, float]:
    """``(joint, excess)``: the free joint of step x that crosses its limit the most.

    The first NaN first, as numpy's argmax does; (-1, -inf) when no joint is free.
    """
    worst, over_worst = -1, -math.inf
    for i in range(x.size):
        if free[i]:
            over = _nan_max(x[i] - room_high[i], room_low[i] - x[i])
            if over != over:
                return i, over
            if over > over_worst:
                worst, over_worst = i, over
    return worst, over_worst


@_jit
def _scale_to(dq: np.ndarray, max_joint_step: float) -> float:
    """Scale dq in place so that no entry exceeds max_joint_step in size; the factor (≤ 1; NaN kept)."""
    largest = 0.0
    for v in dq:
        a = abs(v)
        if a > largest or a != a:
            largest = a
    scale = 1.0 if largest <= max_joint_step else max_joint_step / largest
    if scale < 1.0:
        for i in range(dq.size):
            dq[i] *= scale
    return scale


# ------------------------------------------------------------------------------------ the step


@_jit
def _box_step(
    J: np.ndarray,
    twist: np.ndarray,
    room_low: np.ndarray,
    room_high: np.ndarray,
    max_joint_step: float,
    singular_threshold: float,
    max_damping: float,
    null_velocity: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """``planner.step._box_step``: ``(dq (n,), saturated (n,), σ_min, scale)``; null_velocity zeros for none."""
    rows, n = J.shape
    z = null_velocity
    free = np.ones(n, dtype=np.bool_)
    rhs = np.empty(rows)
    for r in range(rows):
        s = twist[r]
        t = 0.0
        for c in range(n):
            t += J[r, c] * z[c]
        rhs[r] = s - t
    x = np.zeros(n)
    sigma2 = _damped_solve(J, free, rhs, singular_threshold, max_damping, x)
    inside = True
    for i in range(n):
        x[i] += z[i]
        if not (x[i] <= room_high[i] and x[i] >= room_low[i]):
            inside = False
    if inside:
        scale = _scale_to(x, max_joint_step)
        return x, ~free, math.sqrt(sigma2), scale

    # Saturation: clamp the joint that crosses its limit the most (the first NaN first, as
    # numpy's argmax does); the free columns solve again for what is left of the task.
    fixed = np.zeros(n)
    for _ in range(n):
        worst, over_worst = _most_over_limit(x, free, room_low, room_high)
        if over_worst <= 0.0:
            break
        fixed[worst] = room_high[worst] if x[worst] > room_high[worst] else room_low[worst]
        free[worst] = False
        x[:] = fixed
        if not free.any():
            break
        for r in range(rows):
            t = 0.0
            for c in range(n):
                t += J[r, c] * (fixed[c] if not free[c] else z[c])
            rhs[r] = twist[r] - t
        sigma2 = _damped_solve(J, free, rhs, singular_threshold, max_damping, x)
        for i in range(n):
            if free[i]:
                x[i] += z[i]
    for i in range(n):
        x[i] = _clip(x[i], room_low[i], room_high[i])
    scale = _scale_to(x, max_joint_step)
    return x, ~free, math.sqrt(sigma2), scale


# ------------------------------------------------------------------------------------ poses


@_jit
def _log3(R: np.ndarray, out: np.ndarray) -> None:
    """The rotation vector ω (rad) with exp(ω̂) = R (3, 3), into out (3,); ‖ω‖ ≤ π.

    v = vee(R − Rᵀ)/2 = sin θ · a and cos θ = (tr R − 1)/2 give θ = atan2(‖v‖, cos θ) to full
    precision at every angle; ω = (θ / sin θ) v, except near θ = π (cos θ < −0.9), where v
    is small and the axis comes from the symmetric part (R + Rᵀ)/2 − cos θ I = (1 − cos θ) a aᵀ
    (its largest diagonal entry first), with the sign of v.
    """
    vx = 0.5 * (R[2, 1] - R[1, 2])
    vy = 0.5 * (R[0, 2] - R[2, 0])
    vz = 0.5 * (R[1, 0] - R[0, 1])
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    theta = math.atan2(s, c)
    if c > -0.9:
        f = 1.0 + s * s / 6.0 if s < 1e-8 else theta / s  # θ / sin θ
        out[0], out[1], out[2] = f * vx, f * vy, f * vz
        return
    one_c = 1.0 - c
    i = 0
    for k in range(1, 3):
        if R[k, k] > R[i, i]:
            i = k
    a = np.empty(3)
    a[i] = math.sqrt(max(R[i, i] - c, 0.0) / one_c)
    for k in range(3):
        if k != i:
            a[k] = 0.5 * (R[i, k] + R[k, i]) / (one_c * a[i])
    if a[0] * vx + a[1] * vy + a[2] * vz < 0.0:
        theta = -theta
    out[0], out[1], out[2] = theta * a[0], theta * a[1], theta * a[2]


@_jit
def _tip_error(target: np.ndarray, current: np.ndarray, err: np.ndarray) -> None:
    """``planner.ik.tip_error`` into err (6,): [p_target − p_current; log(R_target R_currentᵀ)]."""
    R = np.empty((3, 3))
    for i in range(3):
        err[i] = target[i, 3] - current[i, 3]
        for j in range(3):
            R[i, j] = target[i, 0] * current[j, 0] + target[i, 1] * current[j, 1] + target[i, 2] * current[j, 2]
    _log3(R, err[3:])


@_jit
def _step_ratio(err: np.ndarray, step_limit: np.ndarray) -> float:
    """max_i |err_i| / step_limit_i (NaN kept)."""
    ratio = 0.0
    for i in range(err.size):
        r = abs(err[i]) / step_limit[i]
        if r > ratio or r != r:
            ratio = r
    return ratio


@numba.njit("Tuple((i8, f8[:], f8, b1))(f8[:, :], f8[:, :, :], i8, i8, i8, f8[:])", cache=True, nogil=True)
def advance_target(
    T: np.ndarray, window: np.ndarray, k0: int, k: int, segments: int, step_limit: np.ndarray
) -> tuple[int, np.ndarray, float, bool]:
    """``planner.path.advance_target``: ``(k, error (6,), ratio, more)``."""
    err = np.empty(6)
    j = k - k0
    _tip_error(window[j], T, err)
    ratio = _step_ratio(err, step_limit)
    while k < segments and ratio <= 1.0:
        if j + 1 == window.shape[0]:
            return k, err, ratio, True
        k += 1
        j += 1
        _tip_error(window[j], T, err)
        ratio = _step_ratio(err, step_limit)
    return k, err, ratio, False


# ------------------------------------------------------------------------------------ inverse kinematics


@numba.njit(
    "Tuple((f8, f8, f8[:], b1[:], f8))(f8[:, :], f8[:, :], f8[:, :], f8[:], f8[:], f8[:], b1[:], f8, f8, f8)",
    cache=True,
    nogil=True,
)
def ik_iteration(
    T: np.ndarray,
    J: np.ndarray,
    goal: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    held: np.ndarray,
    lam2: float,
    max_joint_step: float,
    min_damping2: float,
) -> tuple[float, float, np.ndarray, np.ndarray, float]:
    """``planner.ik.ik_iteration``: ``(e_p, e_r, q_next (n,), held_next (n,), λ²_next)``."""
    n = q.size
    err = np.empty(6)
    _tip_error(goal, T, err)
    e_p = math.sqrt(err[0] * err[0] + err[1] * err[1] + err[2] * err[2])
    e_r = math.sqrt(err[3] * err[3] + err[4] * err[4] + err[5] * err[5])
    cost = e_p + e_r
    held_next = held.copy()
    if not math.isfinite(cost):
        return e_p, e_r, q.copy(), held_next, lam2
    for c in range(n):  # release the held joints that the error gradient Jᵀe pulls back inside
        if held_next[c]:
            pull = 0.0
            for r in range(6):
                pull += J[r, c] * err[r]
            held_next[c] = (q[c] <= lower[c] and pull < 0.0) or (q[c] >= upper[c] and pull > 0.0)
    A = np.empty((6, 6))
    for i in range(6):
        for j in range(i + 1):
            s = 0.0
            for c in range(n):
                if not held_next[c]:
                    s += J[i, c] * J[j, c]
            A[i, j] = s
            A[j, i] = s
    damping = max(lam2, min(min_damping2, 0.01 * cost * cost)) + 1e-12
    for i in range(6):
        A[i, i] += damping
    L = np.empty((6, 6))
    y = np.empty(6)
    if not _cholesky(A, L):  # (A is positive definite, but NaN entries can still come in)
        return e_p, e_r, q.copy(), held_next, lam2
    _cholesky_solve(L, err, y)
    dq = np.zeros(n)
    for c in range(n):
        if not held_next[c]:
            s = 0.0
            for r in range(6):
                s += J[r, c] * y[r]
            dq[c] = s
    largest = 0.0
    for v in dq:
        a = abs(v)
        if a > largest or a != a:
            largest = a
    if largest > 2.0 * max_joint_step:
        lam2 = min(4.0 * lam2, 1.0)
    elif largest < max_joint_step:
        lam2 = max(0.25 * lam2, 1e-10)
    if largest > max_joint_step:
        f = max_joint_step / largest
        for c in range(n):
            dq[c] *= f
    q_next = np.empty(n)
    for c in range(n):
        v = q[c] + dq[c]
        if v < lower[c] or v > upper[c]:  # stop at the limit and hold the joint there
            v = _clip(v, lower[c], upper[c])
            held_next[c] = True
        q_next[c] = v
    return e_p, e_r, q_next, held_next, lam2


# ------------------------------------------------------------------------------------ distances to a curve


@_jit
def _segment_distance(p: np.ndarray, curve: np.ndarray, i: int) -> float:
    """Distance (m) from point p (3,) to the curve segment from sample i to i + 1."""
    ax, ay, az = curve[i, 0], curve[i, 1], curve[i, 2]
    bx, by, bz = curve[i + 1, 0] - ax, curve[i + 1, 1] - ay, curve[i + 1, 2] - az
    rx, ry, rz = p[0] - ax, p[1] - ay, p[2] - az
    length2 = bx * bx + by * by + bz * bz
    t = (rx * bx + ry * by + rz * bz) / (length2 if length2 > 0.0 else 1.0)
    t = min(max(t, 0.0), 1.0)
    gx, gy, gz = rx - t * bx, ry - t * by, rz - t * bz
    return math.sqrt(gx * gx + gy * gy + gz * gz)


#: Segments per bounding sphere in :func:`curve_distance` (the spheres prune the exact search).
_CHUNK = 16


@_jit
def _chunk_spheres(curve: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres (c, 3) and radii (c,) of spheres that hold each run of ``_CHUNK`` segments of curve (samples, 3)."""
    segments = curve.shape[0] - 1
    count = (segments + _CHUNK - 1) // _CHUNK
    centres = np.empty((count, 3))
    radii = np.empty(count)
    for c in range(count):
        first, last = c * _CHUNK, min((c + 1) * _CHUNK, segments)  # samples first … last
        for d in range(3):
            lo, hi = curve[first, d], curve[first, d]
            for i in range(first + 1, last + 1):
                lo, hi = min(lo, curve[i, d]), max(hi, curve[i, d])
            centres[c, d] = 0.5 * (lo + hi)
        r = 0.0
        for i in range(first, last + 1):  # the segments lie in the convex hull of their samples
            dx, dy, dz = curve[i, 0] - centres[c, 0], curve[i, 1] - centres[c, 1], curve[i, 2] - centres[c, 2]
            r = max(r, math.sqrt(dx * dx + dy * dy + dz * dz))
        radii[c] = r
    return centres, radii


@_jit
def _distance_to_curve(p: np.ndarray, curve: np.ndarray, centres: np.ndarray, radii: np.ndarray, hint: int) -> tuple:
    """Exact distance (m) from p (3,) to the polyline through curve, and the nearest segment.

    The segments near ``hint`` first give an upper bound; a run of segments whose bounding
    sphere is farther than it is skipped.
    """
    segments = curve.shape[0] - 1
    best, best_at = math.inf, 0
    for i in range(max(0, hint - 1), min(segments, hint + 2)):
        d = _segment_distance(p, curve, i)
        if d < best:
            best, best_at = d, i
    for c in range(radii.size):
        dx, dy, dz = p[0] - centres[c, 0], p[1] - centres[c, 1], p[2] - centres[c, 2]
        if math.sqrt(dx * dx + dy * dy + dz * dz) - radii[c] >= best:
            continue
        for i in range(c * _CHUNK, min((c + 1) * _CHUNK, segments)):
            d = _segment_distance(p, curve, i)
            if d < best:
                best, best_at = d, i
    return best, best_at


@numba.njit("f8[:](f8[:, :], f8[:, :])", cache=True, nogil=True)
def curve_distance(points: np.ndarray, curve: np.ndarray) -> np.ndarray:
    """``planner.path.curve_distance``: the distance (k,) from each point (k, 3) to the polyline through curve."""
    out = np.empty(points.shape[0])
    if curve.shape[0] == 1:
        for k in range(points.shape[0]):
            dx, dy, dz = points[k, 0] - curve[0, 0], points[k, 1] - curve[0, 1], points[k, 2] - curve[0, 2]
            out[k] = math.sqrt(dx * dx + dy * dy + dz * dz)
        return out
    centres, radii = _chunk_spheres(curve)
    hint = 0
    for k in range(points.shape[0]):  # (consecutive points are near each other: the last nearest segment is a hint)
        out[k], hint = _distance_to_curve(points[k], curve, centres, radii, hint)
    return out


@numba.njit("b1[:](f8[:, :], f8[:, :], f8, i8, i8)", cache=True, nogil=True)
def beyond_curve(points: np.ndarray, curve: np.ndarray, limit: float, first: int, last: int) -> np.ndarray:
    """``planner.path.beyond_curve``: whether each point (k, 3) is farther than limit (m) from the polyline.

    The segments next to samples ``first`` … ``last`` (a window where the points are expected)
    are tried first: a point within ``limit`` of one of them is within it of the curve; the
    others get the exact distance.
    """
    out = np.zeros(points.shape[0], dtype=np.bool_)
    if curve.shape[0] == 1:
        for k in range(points.shape[0]):
            dx, dy, dz = points[k, 0] - curve[0, 0], points[k, 1] - curve[0, 1], points[k, 2] - curve[0, 2]
            out[k] = math.sqrt(dx * dx + dy * dy + dz * dz) > limit
        return out
    segments = curve.shape[0] - 1
    first, last = max(0, first - 1), min(segments, last + 1)  # segments first … last − 1
    centres, radii = _chunk_spheres(curve)
    hint = first
    for k in range(points.shape[0]):
        near = False
        for i in range(first, last):
            if _segment_distance(points[k], curve, i) <= limit:
                near = True
                break
        if not near:
            d, hint = _distance_to_curve(points[k], curve, centres, radii, hint)
            out[k] = d > limit
    return out


@numba.njit("Tuple((f8[:], b1[:], f8, f8))(f8[:, :], f8[:], f8[:], f8[:], f8, f8, f8, f8[:])", cache=True, nogil=True)
def box_step(
    J: np.ndarray,
    twist: np.ndarray,
    room_low: np.ndarray,
    room_high: np.ndarray,
    max_joint_step: float,
    singular_threshold: float,
    max_damping: float,
    null_velocity: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """``planner.step._box_step``: ``(dq (n,), saturated (n,), σ_min, scale)``; null_velocity zeros for none."""
    return _box_step(J, twist, room_low, room_high, max_joint_step, singular_threshold, max_damping, null_velocity)


@numba.njit(
    "Tuple((f8[:], f8[:], b1[:], f8, f8))(f8[:, :], f8[:], f8[:], f8[:], f8[:], f8, f8[:], f8, f8)",
    cache=True,
    nogil=True,
)
def joint_step(
    J: np.ndarray,
    task: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    max_joint_step: float,
    null_velocity: np.ndarray,
    singular_threshold: float,
    max_damping: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """``planner.step.joint_step``: ``(q_next (n,), dq (n,), saturated (n,), σ_min, scale)`` (null_velocity: zeros)."""
    n = q.size
    room_low = np.empty(n)
    room_high = np.empty(n)
    for i in range(n):
        room_low[i] = lower[i] - q[i]
        room_high[i] = upper[i] - q[i]
    dq, saturated, sigma_min, scale = _box_step(
        J, task, room_low, room_high, max_joint_step, singular_threshold, max_damping, null_velocity
    )
    q_next = np.empty(n)
    for i in range(n):
        q_next[i] = _clip(q[i] + dq[i], lower[i], upper[i])
    return q_next, dq, saturated, sigma_min, scale


@numba.njit(
    "Tuple((i8, f8, b1, b1, f8, f8))"
    "(f8[:, :], f8[:, :], f8[:, :, :], i8, i8, i8, f8[:], f8[:], f8[:], f8[:], f8, f8[:], f8[:], b1, f8, f8,"
    " f8[:], f8[:], f8[:], b1[:])",
    cache=True,
    nogil=True,
)
def track_step(
    T: np.ndarray,
    J: np.ndarray,
    window: np.ndarray,
    k0: int,
    k: int,
    segments: int,
    step_limit: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    max_joint_step: float,
    pull: np.ndarray,
    middle: np.ndarray,
    pulled: bool,
    singular_threshold: float,
    max_damping: float,
    err_out: np.ndarray,
    q_next_out: np.ndarray,
    dq_out: np.ndarray,
    saturated_out: np.ndarray,
):
    """One tracking iteration without collision rows: :func:`advance_target`, then :func:`joint_step` toward it.

    ``(k, ratio, more, finite, σ_min, scale)``, the target's advance from the pose T (4, 4) as
    ``advance_target`` gives it, its error (6,) written into ``err_out``; when ``more`` (the
    window's last target reached) nothing else is computed. Else the step of ``joint_step`` for
    the tip-point Jacobian J (6, n) and the task error / max(1, ratio), with the null-space
    velocity pull ⊙ (q − middle) when ``pulled`` (:meth:`PositionLimits.pull`), zeros
    otherwise: q_next, Δq and the saturated joints written into ``q_next_out``, ``dq_out``,
    ``saturated_out`` (n,); ``finite``: every Δq_j is. The planner's ``_track`` loop without
    collision rows: one call per iteration instead of two, no step object built in Python, and
    no array handed back (numba boxes each returned array through a Python call, ~0.5 µs).
    """
    k, err, ratio, more = advance_target(T, window, k0, k, segments, step_limit)
    err_out[:] = err
    n = q.size
    if more:
        return k, ratio, more, False, 0.0, 0.0
    task = err / ratio if ratio > 1.0 else err.copy()
    null = np.empty(n)
    for i in range(n):
        null[i] = pull[i] * (q[i] - middle[i]) if pulled else 0.0
    q_next, dq, saturated, sigma_min, scale = joint_step(
        J, task, q, lower, upper, max_joint_step, null, singular_threshold, max_damping
    )
    finite = True
    for i in range(n):
        q_next_out[i], dq_out[i], saturated_out[i] = q_next[i], dq[i], saturated[i]
        if not math.isfinite(dq[i]):
            finite = False
    return k, ratio, more, finite, sigma_min, scale


@numba.njit("f8[:](f8[:, :], f8[:, :], f8, f8)", cache=True, nogil=True)
def position_task(T: np.ndarray, curve: np.ndarray, s: float, max_position_step: float) -> np.ndarray:
    """``planner.path.position_task``: the position error (3,) from T's tip to the curve's point at s, bounded."""
    u = s * (curve.shape[0] - 1)
    k = min(int(u), curve.shape[0] - 2)
    error = np.empty(3)
    size = 0.0
    for d in range(3):
        error[d] = curve[k, d] + (u - k) * (curve[k + 1, d] - curve[k, d]) - T[d, 3]
        size = max(size, abs(error[d]))
    if size > max_position_step:
        f = max_position_step / size
        for d in range(3):
            error[d] *= f
    return error


@numba.njit(
    "Tuple((f8[:], b1, f8, f8))(f8[:, :], f8[:, :], f8[:, :], f8, f8, f8[:], f8[:], f8, f8[:], f8[:], f8, f8, f8)",
    cache=True,
    nogil=True,
)
def reconfigure_step(
    T: np.ndarray,
    J: np.ndarray,
    curve: np.ndarray,
    s: float,
    max_position_step: float,
    q: np.ndarray,
    q_to: np.ndarray,
    distance: float,
    lower: np.ndarray,
    upper: np.ndarray,
    max_joint_step: float,
    singular_threshold: float,
    max_damping: float,
):
    """One reconfiguration iteration without collision rows: :func:`position_task`, then :func:`joint_step`.

    ``(q_next, finite, moved, distance_next)``: the next configuration by the step of
    ``joint_step`` for the position rows J[:3] of the tip-point Jacobian (6, n), the position
    error to the curve's point at s, and the null-space pull (q_to − q) · max_joint_step /
    distance toward the reconfiguration's goal (distance = max |q_to − q|); whether the step is
    finite, max |q_next − q| and max |q_to − q_next|. The planner's reconfiguration loop
    without collision rows: one call per iteration, and none of numpy's small operations.
    """
    error = position_task(T, curve, s, max_position_step)
    n = q.size
    pull = np.empty(n)
    for i in range(n):
        pull[i] = (q_to[i] - q[i]) * (max_joint_step / distance)
    q_next, dq, _, _, _ = joint_step(
        J[:3], error, q, lower, upper, max_joint_step, pull, singular_threshold, max_damping
    )
    finite = True
    moved = 0.0
    left = 0.0
    for i in range(n):
        if not math.isfinite(dq[i]):
            finite = False
        moved = max(moved, abs(q_next[i] - q[i]))
        left = max(left, abs(q_to[i] - q_next[i]))
    return q_next, finite, moved, left


# ------------------------------------------------------------------------------------ distance bounds

# (read-only arrays are taken too: a Plan's rows, a Distances' arrays)
_RO_F1 = numba.types.Array(numba.float64, 1, "A", readonly=True)
_RO_F2 = numba.types.Array(numba.float64, 2, "A", readonly=True)
_RO_I1 = numba.types.Array(numba.int64, 1, "A", readonly=True)


@_jit
def _placed(frames: np.ndarray, k: int, points: np.ndarray, row: int) -> tuple[float, float, float]:
    """frames[k] · points[row]: a point (3,) given in joint k's frame, in the world."""
    x, y, z = points[row, 0], points[row, 1], points[row, 2]
    return (
        frames[k, 0, 0] * x + frames[k, 0, 1] * y + frames[k, 0, 2] * z + frames[k, 0, 3],
        frames[k, 1, 0] * x + frames[k, 1, 1] * y + frames[k, 1, 2] * z + frames[k, 1, 3],
        frames[k, 2, 0] * x + frames[k, 2, 1] * y + frames[k, 2, 2] * z + frames[k, 2, 3],
    )


# (inlined in numba's IR: as an ordinary compiled call, carry_bounds measured 3 % slower)
@numba.njit(cache=True, nogil=True, inline="always")
def _segment_terms(J, dq):
    """What the rates of every pair share over the segment Δq (n,), J (6, n) the spatial Jacobian at its start.

    ``(twists (n + 1, 6), |Δq| (n,), before (n,), upto (n,))``: twists[k] = Σ_{j<k} J_j Δq_j, the
    joints' accumulated twists [v; ω]; before_j = 2 |Δq_j| Σ_{i<j} |Δq_i|, upto_j = |Δq_j| Σ_{i≤j} |Δq_i|.
    """
    n = dq.size
    twists = np.zeros((n + 1, 6))
    for k in range(n):
        for d in range(6):
            twists[k + 1, d] = twists[k, d] + J[d, k] * dq[k]
    adq = np.abs(dq)
    before = np.empty(n)
    upto = np.empty(n)
    total = 0.0
    for j in range(n):
        before[j] = 2.0 * adq[j] * total
        total += adq[j]
        upto[j] = adq[j] * total
    return twists, adq, before, upto


@numba.njit(cache=True, nogil=True, inline="always")
def _speed_bound(twists, frames, km, kf, mover_centre, mover_radius, i):
    """Pair i's speed bound f [m]: ‖v‖ + ‖ω‖ ρ of its mover (joint km) relative to its frame (joint kf).

    ω, v: the twist of joints kf+1..km (``_segment_terms``' twists[km] − twists[kf]), v taken at
    the mover's centre (``mover_centre[i]`` in joint km's frame, placed by ``frames``), ρ its radius.
    """
    c0, c1, c2 = _placed(frames, km, mover_centre, i)
    w0 = twists[km, 3] - twists[kf, 3]
    w1 = twists[km, 4] - twists[kf, 4]
    w2 = twists[km, 5] - twists[kf, 5]
    v0 = twists[km, 0] - twists[kf, 0] + w1 * c2 - w2 * c1
    v1 = twists[km, 1] - twists[kf, 1] + w2 * c0 - w0 * c2
    v2 = twists[km, 2] - twists[kf, 2] + w0 * c1 - w1 * c0
    return math.sqrt(v0 * v0 + v1 * v1 + v2 * v2) + math.sqrt(w0 * w0 + w1 * w1 + w2 * w2) * mover_radius[i]


@numba.njit(
    "Tuple((f8[:], f8[:], f8[:]))"
    "(f8[:, ::1], f8[:, :, ::1], f8[::1], i8[::1], i8[::1], i8[::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[:, ::1])",
    cache=True,
    nogil=True,
)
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
    """``planner.bounds.pair_rates``: ``(B, f, M)`` (each (p,)) of the pairs ``pairs`` for the segment Δq."""
    n = dq.size
    twists, adq, before, upto = _segment_terms(J, dq)
    p = pairs.size
    B = np.empty(p)
    f = np.empty(p)
    M = np.empty(p)
    for row in range(p):
        i = pairs[row]
        f[row] = _speed_bound(twists, frames, mover_joint[i], frame_joint[i], mover_centre, mover_radius, i)
        b = 0.0
        m = 0.0
        for j in range(n):
            b += weights[i, j] * adq[j]
            m += reach_weights[i, j] * before[j] + weights[i, j] * upto[j]
        B[row] = b
        M[row] = m
    return B, f, M


@_jit
def _proxy_bound(
    frames,
    i,
    pair_geometries,
    geometry_joint,
    centre,
    radius,
    pair_box,
    pair_ball,
    box_rotation,
    box_position,
    box_half,
) -> float:
    """``planner.bounds.proxy_bounds`` of one pair i."""
    a, b = pair_geometries[i, 0], pair_geometries[i, 1]
    a0, a1, a2 = _placed(frames, geometry_joint[a], centre, a)
    b0, b1, b2 = _placed(frames, geometry_joint[b], centre, b)
    g0, g1, g2 = a0 - b0, a1 - b1, a2 - b2
    lower = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2) - radius[a] - radius[b]
    k = pair_box[i]
    if k >= 0:
        ball = pair_ball[i]
        c0, c1, c2 = (a0, a1, a2) if ball == a else (b0, b1, b2)
        lower = max(lower, box_gap(c0, c1, c2, k, box_rotation, box_position, box_half) - radius[ball])
    return lower


@_jit
def box_gap(c0, c1, c2, k, box_rotation, box_position, box_half) -> float:
    """Signed distance [m] of the world point c from fixed box k: outside, to its surface; inside, −the way out."""
    deepest = -math.inf
    outside = 0.0
    for d in range(3):
        local = (
            box_rotation[k, 0, d] * (c0 - box_position[k, 0])
            + box_rotation[k, 1, d] * (c1 - box_position[k, 1])
            + box_rotation[k, 2, d] * (c2 - box_position[k, 2])
        )
        excess = abs(local) - box_half[k, d]
        deepest = max(deepest, excess)
        if excess > 0.0:
            outside += excess * excess
    return math.sqrt(outside) if deepest > 0.0 else deepest


@numba.njit(
    "f8[:](f8[:, :, :], i8[:], i8[:, :], i8[:], f8[:, :], f8[:], i8[:], i8[:], f8[:, :, :], f8[:, :], f8[:, :])",
    cache=True,
    nogil=True,
)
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
    """``planner.bounds.proxy_bounds``: (p,) lower bounds on the distances of ``pairs`` at ``frames``."""
    out = np.empty(pairs.size)
    for row in range(pairs.size):
        out[row] = _proxy_bound(
            frames,
            pairs[row],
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
    return out


@_jit
def _rigid_product(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A · B of two 4×4 rigid transforms (the last rows [0, 0, 0, 1]), written out (no BLAS)."""
    return _rigid_product_into(A, B, np.zeros((4, 4)))


@_jit
def _rigid_product_into(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> np.ndarray:
    """:func:`_rigid_product` into out (4, 4), returned."""
    for r in range(3):
        for c in range(4):
            out[r, c] = A[r, 0] * B[0, c] + A[r, 1] * B[1, c] + A[r, 2] * B[2, c]
        out[r, 3] += A[r, 3]
        out[3, r] = 0.0
    out[3, 3] = 1.0
    return out


@numba.njit(
    numba.types.Tuple((numba.float64[:, :, ::1], numba.float64[:, ::1]))(
        _RO_F1, numba.float64[:, :, :], numba.float64[:, :], numba.boolean[:]
    ),
    cache=True,
    nogil=True,
)
def chain_frames(
    q: np.ndarray, placements: np.ndarray, axes: np.ndarray, prismatic: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics of a serial chain of 1-dof joints: ``(frames (n + 1, 4, 4), J (6, n))``.

    frames[k] = frames[k − 1] · placements[k − 1] · exp(axis_k q_k) (frames[0] the world; a
    revolute joint turns about its unit axis through its origin (Rodrigues), a prismatic one
    slides along it), as Pinocchio's ``forwardKinematics`` gives ``data.oMi``; J the spatial
    Jacobian in the world frame, columns [p × ω; ω] (revolute, p the joint's origin, ω its
    world axis) or [a; 0] (prismatic), as ``computeJointJacobians`` gives ``data.J``.
    """
    n = q.size
    frames = np.zeros((n + 1, 4, 4))
    J = np.zeros((6, n))
    for d in range(4):
        frames[0, d, d] = 1.0
    local = np.zeros((4, 4))
    for k in range(n):
        a0, a1, a2 = axes[k, 0], axes[k, 1], axes[k, 2]
        for r in range(4):
            for c in range(4):
                local[r, c] = 0.0
        local[3, 3] = 1.0
        if prismatic[k]:
            for d in range(3):
                local[d, d] = 1.0
            local[0, 3], local[1, 3], local[2, 3] = a0 * q[k], a1 * q[k], a2 * q[k]
        else:
            s, c_ = math.sin(q[k]), math.cos(q[k])
            v = 1.0 - c_
            local[0, 0] = c_ + a0 * a0 * v
            local[0, 1] = a0 * a1 * v - a2 * s
            local[0, 2] = a0 * a2 * v + a1 * s
            local[1, 0] = a1 * a0 * v + a2 * s
            local[1, 1] = c_ + a1 * a1 * v
            local[1, 2] = a1 * a2 * v - a0 * s
            local[2, 0] = a2 * a0 * v - a1 * s
            local[2, 1] = a2 * a1 * v + a0 * s
            local[2, 2] = c_ + a2 * a2 * v
        parent = _rigid_product(frames[k], placements[k])
        frames[k + 1] = _rigid_product(parent, local)
        w = np.empty(3)
        for d in range(3):
            w[d] = parent[d, 0] * a0 + parent[d, 1] * a1 + parent[d, 2] * a2
        if prismatic[k]:
            for d in range(3):
                J[d, k] = w[d]
        else:
            p = parent[:3, 3]
            J[0, k] = p[1] * w[2] - p[2] * w[1]
            J[1, k] = p[2] * w[0] - p[0] * w[2]
            J[2, k] = p[0] * w[1] - p[1] * w[0]
            for d in range(3):
                J[3 + d, k] = w[d]
    return frames, J


@numba.njit(
    numba.types.Tuple((numba.float64[:, :], numba.float64[:], numba.float64[:]))(
        _RO_F2,
        _RO_F1,
        _RO_F1,
        _RO_F2,
        _RO_F2,
        _RO_F2,
        _RO_I1,
        _RO_I1,
        numba.float64,
        numba.float64,
        numba.float64,
        numba.float64,
    ),
    cache=True,
    nogil=True,
)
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
    """``planner.avoidance.distance_rows``: ``(G (m, n), h (m,), push (n,))`` (the pairs' arrays may be read-only)."""
    m, n = distance.size, J.shape[1]
    G = np.zeros((m, n))
    h = np.empty(m)
    push = np.zeros(n)
    for i in range(m):
        n0, n1, n2 = normal[i, 0], normal[i, 1], normal[i, 2]
        for side in range(2):
            if side == 0:
                x0, x1, x2, k, sign = point_a[i, 0], point_a[i, 1], point_a[i, 2], joint_a[i], 1.0
            else:
                x0, x1, x2, k, sign = point_b[i, 0], point_b[i, 1], point_b[i, 2], joint_b[i], -1.0
            r0, r1, r2 = x0 - p_tip[0], x1 - p_tip[1], x2 - p_tip[2]
            c0, c1, c2 = r1 * n2 - r2 * n1, r2 * n0 - r0 * n2, r0 * n1 - r1 * n0  # (x − p_tip) × n
            for j in range(min(k, n)):
                G[i, j] += sign * (
                    n0 * J[0, j] + n1 * J[1, j] + n2 * J[2, j] + c0 * J[3, j] + c1 * J[4, j] + c2 * J[5, j]
                )
        h[i] = gain * (distance[i] - safe)
        opening = gain * (reach - distance[i])
        norm2 = 0.0
        for j in range(n):
            norm2 += G[i, j] * G[i, j]
        norm2 = max(norm2, (opening / push_limit) ** 2 + 1e-24)
        for j in range(n):
            push[j] -= G[i, j] * (opening / norm2)
    return G, h, push


@numba.njit(
    "i8[:]"
    "(f8[:, :, :], f8[:], b1[:], f8, i8[:, :], i8[:], f8[:, :], f8[:], i8[:], i8[:], f8[:, :, :], f8[:, :], f8[:, :])",
    cache=True,
    nogil=True,
)
def near_candidates(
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
) -> np.ndarray:
    """``planner.bounds.near_candidates``: the pairs that may be closer than ``distance``; ``lower`` raised in place."""
    out = np.empty(lower.size, dtype=np.int64)
    k = 0
    for i in range(lower.size):
        if lower[i] < distance:
            proxy = _proxy_bound(
                frames,
                i,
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
            if proxy > lower[i]:
                lower[i] = proxy
                exact[i] = False
            if proxy < distance:
                out[k] = i
                k += 1
    return out[:k]


@numba.njit(
    numba.int64[:](
        numba.float64[:, :, :],
        _RO_F1,  # (q: a plan's row too)
        numba.float64[:, :],
        numba.float64[:],
        numba.float64[:, :],
        numba.float64,
        numba.int64[:, :],
        numba.int64[:],
        numba.float64[:, :],
        numba.float64[:],
        numba.int64[:],
        numba.int64[:],
        numba.float64[:, :, :],
        numba.float64[:, :],
        numba.float64[:, :],
    ),
    cache=True,
    nogil=True,
)
def candidates_at(
    frames,
    q,
    anchors,
    anchor_lower,
    weights,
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
) -> np.ndarray:
    """``planner.bounds.candidates_at``: the pairs that may be closer than ``distance`` at q; nothing written."""
    P, n = anchor_lower.size, q.size
    lower = np.empty(P)
    for i in range(P):
        b = anchor_lower[i]
        for j in range(n):
            b -= weights[i, j] * abs(q[j] - anchors[i, j])
        lower[i] = b
    return near_candidates(
        frames,
        lower,
        np.zeros(P, dtype=np.bool_),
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


@numba.njit(
    "Tuple((i8, i8))"
    "(f8[:, ::1], f8[:, :, ::1], f8[::1], f8[::1], b1[::1], f8, f8, i8[::1], i8[::1],"
    " f8[:, ::1], f8[::1], f8[:, ::1], f8[:, ::1], i8[::1], f8[::1], b1[::1], f8[::1], f8[::1], f8[::1],"
    " i8[::1], i8[::1])",
    cache=True,
    nogil=True,
)
def carry_bounds(
    J,
    frames,
    dq,
    lower,
    exact,
    margin,
    tight_within,
    mover_joint,
    frame_joint,
    mover_centre,
    mover_radius,
    reach_weights,
    weights,
    todo,
    d0,
    d0_exact,
    B_todo,
    f_todo,
    M_todo,
    group,
    group_pair,
):
    """``planner.bounds.carry_bounds``: every pair's bound carried over the segment, in place; what is left to check.

    One pass over the pairs: the static bound B of each, and the speed bound f and its change M
    of :func:`pair_rates` (the same helpers) for those the static bound leaves within
    ``tight_within`` of zero. Pairs whose rates are the same computation (the same weights,
    mover and frame joints, mover sphere) share it: pair i's are those of ``group_pair[group[i]]``
    (``planner.bounds.rate_groups``; on Baxter 439 pairs, 63 groups: a body against each fixed
    one), the static bound made once a group, the speed bound once a group that needs it.
    """
    P, n = lower.size, dq.size
    twists, adq, before, upto = _segment_terms(J, dq)
    G = group_pair.size
    group_b = np.empty(G)
    for g in range(G):
        r = group_pair[g]
        b = 0.0
        for j in range(n):
            b += weights[r, j] * adq[j]
        group_b[g] = b
    group_f = np.full(G, -1.0)  # (−1: not computed yet; a speed bound is ≥ 0, or nan)
    group_m = np.empty(G)
    k = 0
    smallest = 0
    for i in range(P):
        g = group[i]
        b = group_b[g]
        f = np.inf
        m = np.inf
        if lower[i] - b < tight_within:
            if group_f[g] < 0.0:
                r = group_pair[g]
                group_f[g] = _speed_bound(twists, frames, mover_joint[r], frame_joint[r], mover_centre, mover_radius, r)
                change = 0.0
                for j in range(n):
                    change += reach_weights[r, j] * before[j] + weights[r, j] * upto[j]
                group_m[g] = change
            f = group_f[g]
            m = group_m[g]
        previous = lower[i]
        lower[i] = previous - min(b, f + 0.5 * m)
        if lower[i] < margin:
            todo[k], d0[k], d0_exact[k] = i, previous, exact[i]
            B_todo[k], f_todo[k], M_todo[k] = b, f, m
            k += 1
        exact[i] = False
        if lower[i] < lower[smallest]:
            smallest = i
    return k, smallest


# ------------------------------------------------------------------------------------ constrained step (collision rows)


@_jit
def _column_svd(E: np.ndarray, U: np.ndarray, S: np.ndarray, W: np.ndarray) -> int:
    """The SVD E = U diag(S) Wᵀ of E (k, m) by one-sided Jacobi (Hestenes): U (k, m), S (m,), W (m, m), E unchanged.

    Plane rotations of E's columns (accumulated in the orthogonal W) until every pair of
    columns of B = E W is orthogonal to working precision (|b_pᵀb_q| ≤ 1e-15 ‖b_p‖ ‖b_q‖), or
    one of the two is rounding noise (‖b‖ ≤ 1e-15 ‖E‖_F: leaving it is a backward error of
    that size), at most ``_JACOBI_SWEEPS`` sweeps; then S_j = ‖b_j‖ and U's columns are
    b_j / S_j. W holds all m right singular vectors, those of the (numerically) zero S_j
    spanning E's null space; with m > k, m − k of the S_j are zero to rounding (without the
    noise test, rotating such columns would shrink them by ~1e-16 a sweep down to underflow).
    Works on E itself, not EᵀE: a small singular value (two nearly parallel rows) keeps its
    accuracy relative to ‖E‖, as LAPACK's. The rotation is that of :func:`_jacobi_eigh` on the
    Gram matrix's 2 × 2 block. Returns the sweeps made.
    """
    k, m = E.shape
    B = E.copy()
    total = 0.0
    for i in range(k):
        for j in range(m):
            total += E[i, j] * E[i, j]
    noise = 1e-30 * total  # (1e-15 ‖E‖_F)²
    sweeps = 0
    for i in range(m):
        for j in range(m):
            W[i, j] = 1.0 if i == j else 0.0
    for _ in range(_JACOBI_SWEEPS):
        rotated = False
        for p in range(m - 1):
            for q in range(p + 1, m):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for i in range(k):
                    alpha += B[i, p] * B[i, p]
                    beta += B[i, q] * B[i, q]
                    gamma += B[i, p] * B[i, q]
                if alpha <= noise or beta <= noise:
                    continue
                if abs(gamma) <= 1e-15 * math.sqrt(alpha) * math.sqrt(beta):
                    continue
                rotated = True
                theta = (beta - alpha) / (2.0 * gamma)
                t = 1.0 / (abs(theta) + math.sqrt(1.0 + theta * theta))
                if theta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = t * c
                for i in range(k):
                    bp, bq = B[i, p], B[i, q]
                    B[i, p] = c * bp - s * bq
                    B[i, q] = s * bp + c * bq
                for i in range(m):
                    wp, wq = W[i, p], W[i, q]
                    W[i, p] = c * wp - s * wq
                    W[i, q] = s * wp + c * wq
        sweeps += 1
        if not rotated:
            break
    for j in range(m):
        s = 0.0
        for i in range(k):
            s += B[i, j] * B[i, j]
        S[j] = math.sqrt(s)
    for j in range(m):
        for i in range(k):
            U[i, j] = B[i, j] / S[j] if S[j] > 0.0 else 0.0
    return sweeps


@_jit
def _damped_eigen_solve(A: np.ndarray, b: np.ndarray, eps: float, max_damping: float, out: np.ndarray) -> float:
    """``(A + λ²I)⁻¹ b`` into out, by the eigen-decomposition of the symmetric A (s, s); returns max(e_min, 0).

    ``planner.step._damped_inverse`` (applied to b) and ``_damped_columns``: always decomposed,
    λ² by Chiaverini's rule (``planner.step._damping``).
    """
    size = A.shape[0]
    e = np.empty(size)
    V = np.empty((size, size))
    _jacobi_eigh(A, e, V)
    sigma2 = max(e[0], 0.0)
    eps2 = eps * eps
    lam2 = (1.0 - sigma2 / eps2) * max_damping * max_damping if sigma2 < eps2 else 0.0
    w = np.empty(size)
    for j in range(size):  # (Vᵀ b) / (e + λ²)
        s = 0.0
        for i in range(size):
            s += V[i, j] * b[i]
        w[j] = s / (e[j] + lam2)
    for i in range(size):
        s = 0.0
        for j in range(size):
            s += V[i, j] * w[j]
        out[i] = s
    return sigma2


@_jit
def _solve_held(
    J: np.ndarray,
    twist: np.ndarray,
    z: np.ndarray,
    free: np.ndarray,
    fixed: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    held: np.ndarray,
    count: int,
    eps: float,
    max_damping: float,
    x: np.ndarray,
) -> float:
    """``planner.step._solve_held`` for the rows ``held[:count]``: Δq into x (n,), returns σ²_min of J N.

    E = G[held][:, free] = U S Wᵀ by :func:`_column_svd`; its rank counts S_j > 1e-10 · S_max
    (numpy's rule), u = E⁺ f, and the null space N is the rest of W's columns. The damped
    solve on J N is basis-free (N enters as N Nᵀ), so another orthonormal N than numpy's
    gives the same step.
    """
    rows, n = J.shape
    for i in range(n):
        x[i] = fixed[i]
    cols = np.flatnonzero(free)
    m = cols.size
    if m == 0:
        return 0.0
    rhs = np.empty(rows)
    for r in range(rows):
        t = 0.0
        for c in range(n):
            t += J[r, c] * fixed[c]
        rhs[r] = twist[r] - t
    u = np.zeros(m)
    if count > 0:
        E = np.empty((count, m))
        f = np.empty(count)
        for a in range(count):
            i = held[a]
            t = 0.0
            for c in range(n):
                t += G[i, c] * fixed[c]
            f[a] = h[i] - t
            for b in range(m):
                E[a, b] = G[i, cols[b]]
        U = np.empty((count, m))
        S = np.empty(m)
        W = np.empty((m, m))
        _column_svd(E, U, S, W)
        largest = 0.0
        for j in range(m):
            largest = max(largest, S[j])
        cut = 1e-10 * max(largest, 1e-300)
        d = 0
        for j in range(m):
            if S[j] > cut:
                t = 0.0
                for a in range(count):
                    t += U[a, j] * f[a]
                t /= S[j]
                for b in range(m):
                    u[b] += W[b, j] * t
            else:
                d += 1
        N = np.empty((m, d))
        d = 0
        for j in range(m):
            if not S[j] > cut:
                for b in range(m):
                    N[b, d] = W[b, j]
                d += 1
    else:
        d = m
        N = np.zeros((m, m))
        for b in range(m):
            N[b, b] = 1.0
    sigma2 = 0.0
    if d > 0:
        JN = np.empty((rows, d))
        for r in range(rows):
            for j in range(d):
                t = 0.0
                for b in range(m):
                    t += J[r, cols[b]] * N[b, j]
                JN[r, j] = t
        y = np.empty(d)  # y0 = Nᵀ (z_f − u)
        for j in range(d):
            t = 0.0
            for b in range(m):
                t += N[b, j] * (z[cols[b]] - u[b])
            y[j] = t
        residual = np.empty(rows)  # rhs − J_f u − J N y0
        for r in range(rows):
            t = 0.0
            for b in range(m):
                t += J[r, cols[b]] * u[b]
            s = 0.0
            for j in range(d):
                s += JN[r, j] * y[j]
            residual[r] = rhs[r] - t - s
        if d >= rows:  # y = y0 + (J N)ᵀ (J N (J N)ᵀ + λ²I)⁻¹ residual
            A = np.empty((rows, rows))
            for i in range(rows):
                for j in range(i + 1):
                    t = 0.0
                    for c in range(d):
                        t += JN[i, c] * JN[j, c]
                    A[i, j] = t
                    A[j, i] = t
            w = np.empty(rows)
            sigma2 = _damped_eigen_solve(A, residual, eps, max_damping, w)
            for j in range(d):
                t = 0.0
                for r in range(rows):
                    t += JN[r, j] * w[r]
                y[j] += t
        else:  # y = y0 + ((J N)ᵀ J N + λ²I)⁻¹ (J N)ᵀ residual
            A = np.empty((d, d))
            b_ = np.empty(d)
            for i in range(d):
                t = 0.0
                for r in range(rows):
                    t += JN[r, i] * residual[r]
                b_[i] = t
                for j in range(i + 1):
                    t = 0.0
                    for r in range(rows):
                        t += JN[r, i] * JN[r, j]
                    A[i, j] = t
                    A[j, i] = t
            w = np.empty(d)
            sigma2 = _damped_eigen_solve(A, b_, eps, max_damping, w)
            for j in range(d):
                y[j] += w[j]
        for b in range(m):  # u + N y
            t = 0.0
            for j in range(d):
                t += N[b, j] * y[j]
            u[b] += t
    for b in range(m):
        x[cols[b]] = u[b]
    return sigma2


#: ``planner.step._ROW_TOLERANCE``: relative slack when testing G Δq ≤ h.
_ROW_TOLERANCE = 1e-12


@numba.njit(
    numba.types.Tuple((numba.float64[:], numba.boolean[:], numba.float64, numba.float64, numba.int64[:]))(
        _RO_F2, _RO_F1, _RO_F1, _RO_F1, numba.float64, numba.float64, numba.float64, _RO_F1, _RO_F2, _RO_F1
    ),
    cache=True,
    nogil=True,
)
def constrained_step(
    J: np.ndarray,
    twist: np.ndarray,
    room_low: np.ndarray,
    room_high: np.ndarray,
    max_joint_step: float,
    singular_threshold: float,
    max_damping: float,
    null_velocity: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float, float, np.ndarray]:
    """``planner.step._constrained_step``: ``(dq (n,), saturated (n,), σ_min, scale, held rows (sorted))``.

    The same greedy active set, round for round (null_velocity zeros for none; the arrays may
    be read-only).
    """
    rows, n = J.shape
    m = G.shape[0]
    z = null_velocity
    norms = np.empty(m)
    for i in range(m):
        s = 0.0
        for c in range(n):
            s += G[i, c] * G[i, c]
        norms[i] = max(math.sqrt(s), 1e-300)
    free = np.ones(n, dtype=np.bool_)
    fixed = np.zeros(n)
    held = np.empty(m, dtype=np.int64)
    count = 0
    rest = np.empty(m, dtype=np.int64)
    x = np.empty(n)
    x_rest = np.empty(n)
    sigma2 = _solve_held(J, twist, z, free, fixed, G, h, held, count, singular_threshold, max_damping, x)
    for _ in range(2 * (m + n)):
        if count > 1:  # a row held earlier that the later ones make needless is let go
            for a in range(count - 1):
                i = held[a]
                k = 0
                for b in range(count):
                    if b != a:
                        rest[k] = held[b]
                        k += 1
                sigma2_rest = _solve_held(
                    J, twist, z, free, fixed, G, h, rest, k, singular_threshold, max_damping, x_rest
                )
                t = 0.0
                for c in range(n):
                    t += G[i, c] * x_rest[c]
                if t <= h[i] + _ROW_TOLERANCE * (1.0 + abs(h[i])):
                    for b in range(k):
                        held[b] = rest[b]
                    count = k
                    x[:] = x_rest
                    sigma2 = sigma2_rest
                    break
        worst_row, excess_worst = 0, -math.inf  # (numpy's argmax: the first largest, the first NaN first)
        for i in range(m):
            is_held = False
            for a in range(count):
                if held[a] == i:
                    is_held = True
                    break
            if is_held:
                continue
            t = 0.0
            for c in range(n):
                t += G[i, c] * x[c]
            excess = (t - h[i]) / norms[i]
            if excess != excess:
                worst_row, excess_worst = i, excess
                break
            if excess > excess_worst:
                worst_row, excess_worst = i, excess
        if excess_worst > _ROW_TOLERANCE * (1.0 + abs(h[worst_row])):
            held[count] = worst_row
            count += 1
        else:
            worst, over_worst = _most_over_limit(x, free, room_low, room_high)
            if over_worst <= 0.0:
                break
            fixed[worst] = room_high[worst] if x[worst] > room_high[worst] else room_low[worst]
            free[worst] = False
        sigma2 = _solve_held(J, twist, z, free, fixed, G, h, held, count, singular_threshold, max_damping, x)
    for i in range(n):
        x[i] = _clip(x[i], room_low[i], room_high[i])
    scale = _scale_to(x, max_joint_step)
    return x, ~free, math.sqrt(sigma2), scale, np.sort(held[:count])


@numba.njit(
    numba.types.Tuple(
        (numba.float64[:], numba.float64[:], numba.boolean[:], numba.float64, numba.float64, numba.int64[:])
    )(_RO_F2, _RO_F1, _RO_F1, _RO_F1, _RO_F1, numba.float64, _RO_F1, _RO_F2, _RO_F1, numba.float64, numba.float64),
    cache=True,
    nogil=True,
)
def row_step(
    J: np.ndarray,
    twist: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    max_joint_step: float,
    null_velocity: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    singular_threshold: float,
    max_damping: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float, np.ndarray]:
    """``planner.step.limited_step`` with rows ``G Δq ≤ h`` from configuration q, and the next configuration.

    ``(q_next (n,), dq (n,), saturated (n,), σ_min, scale, held rows)``: the box step, kept when
    it meets every row (to the relative slack of ``limited_step``), else :func:`constrained_step`;
    q_next = clip(q + dq) into [lower, upper]. The planner's step with collision rows in one call
    (the numpy glue between the two kernels cost more than either).
    """
    n = q.size
    room_low = np.empty(n)
    room_high = np.empty(n)
    for i in range(n):
        room_low[i] = lower[i] - q[i]
        room_high[i] = upper[i] - q[i]
    dq, saturated, sigma_min, scale = _box_step(
        J, twist, room_low, room_high, max_joint_step, singular_threshold, max_damping, null_velocity
    )
    held = np.empty(0, dtype=np.int64)
    for r in range(G.shape[0]):
        s = 0.0
        for j in range(n):
            s += G[r, j] * dq[j]
        if not s <= h[r] + _ROW_TOLERANCE * (1.0 + abs(h[r])):
            dq, saturated, sigma_min, scale, held = constrained_step(
                J, twist, room_low, room_high, max_joint_step, singular_threshold, max_damping, null_velocity, G, h
            )
            break
    q_next = np.empty(n)
    for i in range(n):
        q_next[i] = _clip(q[i] + dq[i], lower[i], upper[i])
    return q_next, dq, saturated, sigma_min, scale, held
