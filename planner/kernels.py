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
*Matrix Computations*, 4th ed., §8.5), so the kernels need no LAPACK binding. No
``fastmath``: the arithmetic is IEEE, as in numpy.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["box_step"]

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
    """y = (L Lᵀ)⁻¹ b for the lower Cholesky factor L (m, m): forward then back substitution."""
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
    """v clipped into [low, high], NaN kept (as numpy's minimum/maximum do)."""
    if v < low:
        v = low
    if v > high:
        v = high
    return v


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
        worst, over_worst = -1, -math.inf
        for i in range(n):
            if free[i]:
                over = _nan_max(x[i] - room_high[i], room_low[i] - x[i])
                if over != over:
                    worst, over_worst = i, over
                    break
                if over > over_worst:
                    worst, over_worst = i, over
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
