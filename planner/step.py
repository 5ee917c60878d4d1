r"""Joint-step rules: turn a small pose step into a joint step.

Two rules live here, both without loops over iterations (the loop is in :mod:`planner.plan`):

* :func:`report_step`, the report's rule (Section 3.2, eqs. (2)–(7)):

  .. math:: \Delta\Theta = \beta\, J^T (J J^T)^{-1} J_2\, (\gamma(t+1) - \gamma(t)),
            \qquad J_2 = \begin{bmatrix} I & 2\hat p J_1 \\ 0 & 2 J_1 \end{bmatrix}

  with :math:`J_1` in its **spatial** form (:func:`spatial_quat_jacobian`): the matrix
  printed as eq. (2) is the body-frame map (``docs/method.md``, Section 3; checked by finite
  differences in ``tests/test_step.py``).

* :func:`limited_step`, the default rule: damped least squares with damping that grows only
  near singular configurations, a null-space term, and saturation of joints at their limits
  (the "saturation in the null space" idea of Flacco, De Luca, Khatib, ICRA 2012, in the
  simple form of clamping a joint and solving again for the others).

Conventions: Jacobians are spatial, (6, n), rows [v; ω] in the base frame; twists are (6,)
[v; ω] (m, rad); γ is (7,) [p; Q] with Q = (w, x, y, z).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import eigenpy  # (Pinocchio's own numpy–Eigen bindings: its small factorizations without numpy.linalg's wrappers)
import numpy as np

__all__ = [
    "body_quat_jacobian",
    "spatial_quat_jacobian",
    "gamma_jacobian",
    "report_step",
    "StepResult",
    "limited_step",
    "joint_step",
    "SingularJacobianError",
]


class SingularJacobianError(ArithmeticError):
    """J Jᵀ is not invertible (to working precision) in the report's rule."""


def body_quat_jacobian(Q: np.ndarray) -> np.ndarray:
    r"""The matrix printed as J₁ in the report's eq. (2): ``ω_b = 2 J₁ Q̇`` (body frame).

    .. math:: J_1 = \begin{bmatrix} -q_1 & q_0 & q_3 & -q_2 \\ -q_2 & -q_3 & q_0 & q_1 \\
                                   -q_3 & q_2 & -q_1 & q_0 \end{bmatrix}

    It is the vector part of ``Q* ⊗ Q̇``, i.e. the *body* angular velocity. Kept for
    reference and tests; the planner uses :func:`spatial_quat_jacobian`.

    Args:
        Q: unit quaternion (w, x, y, z), shape (4,).

    Returns:
        (3, 4) matrix.
    """
    q0, q1, q2, q3 = Q
    return np.array([[-q1, q0, q3, -q2], [-q2, -q3, q0, q1], [-q3, q2, -q1, q0]])


def spatial_quat_jacobian(Q: np.ndarray) -> np.ndarray:
    r"""J₁ such that ``ω_s = 2 J₁ Q̇``, the spatial angular velocity (vector part of ``Q̇ ⊗ Q*``).

    .. math:: J_1 = \begin{bmatrix} -q_1 & q_0 & -q_3 & q_2 \\ -q_2 & q_3 & q_0 & -q_1 \\
                                   -q_3 & -q_2 & q_1 & q_0 \end{bmatrix}

    This is the form eqs. (3)–(5) of the report need (they pair it with the spatial Jacobian).

    Args:
        Q: unit quaternion (w, x, y, z), shape (4,).

    Returns:
        (3, 4) matrix.
    """
    q0, q1, q2, q3 = Q
    return np.array([[-q1, q0, -q3, q2], [-q2, q3, q0, -q1], [-q3, -q2, q1, q0]])


def gamma_jacobian(gamma: np.ndarray, printed_j1: bool = False) -> np.ndarray:
    r"""J₂ of the report's eq. (4): the spatial twist ``[v^s; ω^s] = J₂ γ̇`` for γ = [p; Q].

    .. math:: J_2 = \begin{bmatrix} I_3 & 2\hat p J_1 \\ 0 & 2 J_1 \end{bmatrix}

    from eqs. (2) and (3): ``ω^s = 2 J₁ Q̇`` and ``v^s = ṗ + p̂ ω^s`` (= ṗ − ω^s × p), with
    J₁ from :func:`spatial_quat_jacobian` (or, with ``printed_j1``, the report's printed
    :func:`body_quat_jacobian`, which makes the rule diverge once the tool is rotated).

    Args:
        gamma: [p; Q], shape (7,), p in m, Q = (w, x, y, z).
        printed_j1: use eq. (2) as printed instead of the spatial J₁.

    Returns:
        (6, 7) matrix.
    """
    px, py, pz = gamma[:3]
    J1 = 2.0 * (body_quat_jacobian if printed_j1 else spatial_quat_jacobian)(gamma[3:])
    p_hat = np.array([[0.0, -pz, py], [pz, 0.0, -px], [-py, px, 0.0]])
    J2 = np.zeros((6, 7))
    J2[0, 0] = J2[1, 1] = J2[2, 2] = 1.0
    J2[:3, 3:] = p_hat @ J1
    J2[3:, 3:] = J1
    return J2


def report_step(
    J: np.ndarray, gamma: np.ndarray, gamma_next: np.ndarray, beta: float, printed_j1: bool = False
) -> np.ndarray:
    r"""The report's joint step (Section 3.3, step 5; eqs. (5)–(7)).

    .. math:: \Delta\Theta = \beta\, J^T (J J^T)^{-1} J_2(\gamma)\, (\gamma_{next} - \gamma)

    Args:
        J: spatial Jacobian, shape (6, n).
        gamma: current [p; Q], shape (7,).
        gamma_next: next [p; Q] on the ScLERP step, same quaternion hemisphere, shape (7,).
        beta: step length β (dimensionless, report: 0.1).
        printed_j1: use the report's printed (body-frame) J₁, for studies of the slip.

    Returns:
        ΔΘ, shape (n,), rad or m.

    Raises:
        SingularJacobianError: when J Jᵀ is singular (rank < 6 or condition number > 1e12).
    """
    JJt = J @ J.T
    if np.linalg.cond(JJt) > 1e12:
        raise SingularJacobianError(f"J Jᵀ has condition number {np.linalg.cond(JJt):.3g}")
    twist = gamma_jacobian(gamma, printed_j1) @ (gamma_next - gamma)
    return beta * (J.T @ np.linalg.solve(JJt, twist))


class StepResult(NamedTuple):
    """A joint step of :func:`limited_step`.

    Attributes:
        dq: the joint step, shape (n,), rad or m.
        saturated: joints clamped at a limit in this step, bool (n,).
        sigma_min: smallest singular value of the free columns of J, or a lower bound of it
            when that was enough to know no damping was needed (units mix m and rad: a
            conditioning cue).
        scale: factor (≤ 1) applied to respect the joint step bound.
        constrained: indices of the rows of ``G Δq ≤ h`` (the step's linear constraints, e.g.
            collision distances) that the step holds at their bound, () when none binds.
    """

    dq: np.ndarray
    saturated: np.ndarray
    sigma_min: float
    scale: float
    constrained: tuple[int, ...] = ()


def limited_step(
    J: np.ndarray,
    twist: np.ndarray,
    room_low: np.ndarray,
    room_high: np.ndarray,
    max_joint_step: float,
    singular_threshold: float = 0.04,
    max_damping: float = 0.04,
    null_velocity: np.ndarray | None = None,
    G: np.ndarray | None = None,
    h: np.ndarray | None = None,
    box_step: Callable[..., StepResult] | None = None,
    constrained_step: Callable[..., StepResult] | None = None,
) -> StepResult:
    r"""Damped least-squares step, saturating joints at their limits, bounded in size.

    Solves :math:`J\,\Delta q \approx \xi` with the damped pseudo-inverse

    .. math:: J^{\#} = V \operatorname{diag}\Big(\frac{\sigma_i}{\sigma_i^2 + \lambda^2}\Big) U^T,
              \quad \lambda^2 = \begin{cases} 0 & \sigma_{min} \ge \epsilon \\
              \big(1 - (\sigma_{min}/\epsilon)^2\big)\,\lambda_{max}^2 & \text{otherwise}\end{cases}

    (Nakamura–Hanafusa 1986; Chiaverini 1997 for the damping that only acts near
    singularities), computed as :math:`J^T (J J^T + \lambda^2 I)^{-1}` from the
    eigen-decomposition of :math:`A = J J^T` (eigenvalues :math:`\sigma_i^2`), plus
    :math:`(I - J^{\#}J)\,\dot q_0` for a null-space motion :math:`\dot q_0`.

    A joint whose step would cross its limit is clamped at the limit and the others solve
    again for the rest of the task (at most n rounds). Finally the whole step is scaled down
    so that no joint moves more than ``max_joint_step``; since ``room_low ≤ 0 ≤ room_high``,
    the scaled step still respects the limits. (Clamping before scaling holds a joint back
    as soon as the unscaled step would reach its limit, a little earlier than clamping the
    scaled step would; tried, clamping the scaled step saved no time and lost one Baxter
    plan in 150 benchmark cases.)

    Clamping joint i removes column j_i: :math:`A_f = A - j_i j_i^T`. Without damping its
    inverse is the Sherman–Morrison downdate :math:`A^{-1} + A^{-1}j_i j_i^T A^{-1} / (1 - c)`,
    :math:`c = j_i^T A^{-1} j_i`, and :math:`A_f \succeq (1 - c) A` bounds its smallest
    eigenvalue from below by :math:`(1 - c)\,\sigma_{min}^2`; while that bound stays ≥ ε²
    no damping is needed and no new decomposition is made. Otherwise (or with fewer free
    joints m than task rows, where the σ_i are those of the m free columns) the free
    columns are decomposed again. The steps are the same either way, to rounding.

    Args:
        J: task Jacobian, shape (rows, n), rows ≤ 6: the spatial one (rows [v; ω]) or the
            tip-point one (rows [ṗ; ω], as :mod:`planner.plan` uses).
        twist: desired task velocity ξ for this step in the same rows, shape (rows,), m and rad.
        room_low: lower limit minus q, shape (n,), ≤ 0 (−inf for unbounded joints).
        room_high: upper limit minus q, shape (n,), ≥ 0.
        max_joint_step: bound on |Δq_i|, rad or m.
        singular_threshold: ε, the σ_min below which damping starts.
        max_damping: λ_max, the damping at σ_min = 0.
        null_velocity: q̇₀ for the null space, shape (n,), or None.
        G: linear constraints ``G Δq ≤ h`` that come before the task (the collision
            distances of :mod:`planner.avoidance`), shape (m, n), or None; see
            :func:`_constrained_step`.
        h: their bounds, shape (m,).
        box_step: the implementation of the step without G (the joint limits only), with the
            signature of :func:`_box_step` (the default): ``planner.accel.Ops.box_step``.
        constrained_step: the implementation of the step with G, with the signature of
            :func:`_constrained_step` (the default): ``planner.accel.Ops.constrained_step``.

    Returns:
        A :class:`StepResult`.
    """
    step = (box_step or _box_step)(
        J, twist, room_low, room_high, max_joint_step, singular_threshold, max_damping, null_velocity
    )
    if G is not None:
        G, h = np.asarray(G, dtype=float), np.asarray(h, dtype=float)
    if G is None or len(G) == 0 or bool(np.all(G @ step.dq <= h + _ROW_TOLERANCE * (1.0 + np.abs(h)))):
        return step
    return (constrained_step or _constrained_step)(
        J, twist, room_low, room_high, max_joint_step, singular_threshold, max_damping, null_velocity, G, h
    )


_ROW_TOLERANCE = 1e-12  # relative slack when testing G Δq ≤ h


def joint_step(
    J: np.ndarray,
    task: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    max_joint_step: float,
    null_velocity: np.ndarray | None,
    singular_threshold: float = 0.04,
    max_damping: float = 0.04,
) -> tuple[np.ndarray, StepResult]:
    """The step of :func:`limited_step` without G from configuration q (n,) inside ``lower``/``upper`` (n,).

    Returns:
        ``(q_next, step)``: q + Δq clipped into the limits (against rounding), and the step.
    """
    step = _box_step(J, task, lower - q, upper - q, max_joint_step, singular_threshold, max_damping, null_velocity)
    return np.minimum(np.maximum(q + step.dq, lower), upper), step


def _box_step(
    J: np.ndarray,
    twist: np.ndarray,
    room_low: np.ndarray,
    room_high: np.ndarray,
    max_joint_step: float,
    singular_threshold: float,
    max_damping: float,
    null_velocity: np.ndarray | None,
) -> StepResult:
    """:func:`limited_step` without the linear constraints (the joint limits only)."""
    n = J.shape[1]
    z = null_velocity
    x, sigma2 = _damped_solve(J, twist if z is None else twist - J @ z, singular_threshold, max_damping)
    if z is not None:
        x += z
    xs = x.tolist()  # (Python floats: cheaper than numpy's reductions for a handful of numbers)
    lows, highs = room_low.tolist(), room_high.tolist()
    if all(low <= v <= high for v, low, high in zip(xs, lows, highs)):
        largest = max(map(abs, xs))
        scale = 1.0 if largest <= max_joint_step else max_joint_step / largest
        return StepResult(x * scale if scale < 1.0 else x, np.zeros(n, dtype=bool), math.sqrt(sigma2), scale)

    # Saturation: clamp the joint that crosses its limit the most; the free columns solve again
    # for what is left of the task.
    free = np.ones(n, dtype=bool)
    fixed = np.zeros(n)  # steps of the clamped joints, zero elsewhere
    clamped: list[int] = []
    for _ in range(n):
        worst = _most_over_limit(xs, clamped, lows, highs)
        if worst < 0:
            break
        fixed[worst] = highs[worst] if xs[worst] > highs[worst] else lows[worst]
        free[worst] = False
        clamped.append(worst)
        x = fixed.copy()
        if len(clamped) == n:
            break
        rhs = twist - J @ fixed
        if z is not None:
            rhs -= J @ (z * free)
        x[free], sigma2 = _damped_solve(J[:, free], rhs, singular_threshold, max_damping)
        if z is not None:
            x[free] += z[free]
        xs = x.tolist()
    dq = np.minimum(np.maximum(x, room_low), room_high)
    largest = float(np.abs(dq).max())  # (NaN kept, as the compiled step's)
    scale = 1.0 if largest <= max_joint_step else max_joint_step / largest
    return StepResult(dq * scale if scale < 1.0 else dq, ~free, math.sqrt(sigma2), scale)


def _most_over_limit(xs: list[float], clamped: list[int], lows: list[float], highs: list[float]) -> int:
    """The joint not in ``clamped`` whose step in xs crosses its limit the most, -1 when none does.

    numpy's ``argmax`` of ``maximum(x - high, low - x)`` over those joints: the first NaN first.
    """
    worst, over_worst = -1, 0.0
    for i, (v, low, high) in enumerate(zip(xs, lows, highs)):
        if i in clamped:
            continue
        above, below = v - high, low - v
        if above != above or below != below:
            return i
        over = above if above >= below else below
        if over > over_worst:
            worst, over_worst = i, over
    return worst


def _damping(sigma2: float, singular_threshold: float, max_damping: float) -> float:
    """λ² for the smallest eigenvalue σ² of J Jᵀ (Chiaverini's rule, see :func:`limited_step`)."""
    eps2 = singular_threshold * singular_threshold
    return (1.0 - sigma2 / eps2) * max_damping * max_damping if sigma2 < eps2 else 0.0


def _damped_solve(
    J: np.ndarray, rhs: np.ndarray, singular_threshold: float, max_damping: float
) -> tuple[np.ndarray, float]:
    r"""The damped least-squares solution of ``J x ≈ rhs`` and σ²_min(J), or ε² when σ_min(J) ≥ ε.

    :math:`x = J^T (J J^T + \lambda^2 I)^{-1} rhs` (or :math:`(J^T J + \lambda^2 I)^{-1} J^T rhs` with
    fewer columns than rows), λ from σ_min by :func:`_damping`. A Cholesky factorization of
    :math:`A - \epsilon^2 I` (A = J Jᵀ or JᵀJ) tests σ_min ≥ ε first: when it exists no damping is
    needed and one solve gives x; only otherwise is A eigen-decomposed for σ_min and λ.

    Args:
        J: (rows, cols) matrix.
        rhs: (rows,) right-hand side.
        singular_threshold: ε.
        max_damping: λ_max.

    Returns:
        ``(x (cols,), σ²_min)``, σ²_min replaced by its lower bound ε² when no damping was needed.
    """
    rows, cols = J.shape
    wide = cols >= rows
    A = J @ J.T if wide else J.T @ J
    b = rhs if wide else rhs @ J
    eps2 = singular_threshold * singular_threshold
    if eigenpy.LLT(A - _scaled_identity(len(A), eps2)).info() == _FACTORED:
        sigma2 = eps2
        y = eigenpy.LLT(A).solve(b).reshape(len(A))  # (eigenpy gives a size-1 vector as (1, 1))
    else:
        e, V = np.linalg.eigh(A)
        sigma2 = max(float(e[0]), 0.0)
        y = V @ ((b @ V) / (e + _damping(sigma2, singular_threshold, max_damping)))
    return (J.T @ y if wide else y), sigma2


#: Eigen's LLT succeeded: the matrix is positive definite to working precision (LAPACK potrf's test).
#: (eigenpy's LLT and its solve cost ~1.5 and ~2 µs on 6 × 6 against ~6 µs each for numpy.linalg's
#: cholesky and solve, whose Python wrappers dominate at this size.)
_FACTORED = eigenpy.ComputationInfo.Success


@functools.lru_cache(maxsize=32)
def _scaled_identity(size: int, scale: float) -> np.ndarray:
    """The matrix scale · I (size, size), read-only (made once per size and scale)."""
    out = scale * np.eye(size)
    out.setflags(write=False)
    return out


def _damped_inverse(A: np.ndarray, singular_threshold: float, max_damping: float) -> tuple[np.ndarray, float]:
    """``((A + λ²I)⁻¹, σ²_min)`` for A = J Jᵀ, from its eigen-decomposition."""
    e, V = np.linalg.eigh(A)
    sigma2 = max(float(e[0]), 0.0)
    lam2 = _damping(sigma2, singular_threshold, max_damping)
    return (V / (e + lam2)) @ V.T, sigma2


def _damped_columns(
    J: np.ndarray, rhs: np.ndarray, singular_threshold: float, max_damping: float
) -> tuple[np.ndarray, float]:
    """``((JᵀJ + λ²I)⁻¹ Jᵀ rhs, σ²_min)`` for fewer columns than rows."""
    e, V = np.linalg.eigh(J.T @ J)
    sigma2 = max(float(e[0]), 0.0)
    lam2 = _damping(sigma2, singular_threshold, max_damping)
    return V @ ((V.T @ (J.T @ rhs)) / (e + lam2)), sigma2


def _constrained_step(
    J: np.ndarray,
    twist: np.ndarray,
    room_low: np.ndarray,
    room_high: np.ndarray,
    max_joint_step: float,
    singular_threshold: float,
    max_damping: float,
    null_velocity: np.ndarray | None,
    G: np.ndarray,
    h: np.ndarray,
) -> StepResult:
    r"""The step with linear constraints ``G Δq ≤ h`` ahead of the task, and the joint limits.

    The same greedy active set as the joint limits' saturation, extended to general rows:
    the most violated row of ``G Δq ≤ h`` (relative to ‖G_i‖) is held at its bound as an
    equality, or, when no row is violated, the joint that crosses its limit the most is
    clamped; then the task is solved again in what is left — the null space of the held
    rows, over the free joints:

    .. math:: \Delta q = \Delta q_{fixed} + u_p + N y, \qquad
              E u_p = f \ (\text{min-norm}), \quad E N = 0,

    with E the held rows over the free joints, f their bounds less the clamped joints'
    share, and y the damped least-squares solution of :math:`J N y ≈ ξ − J(\Delta q_{fixed} +
    u_p)` about the null-space preference :math:`N^T(\dot q_0 − u_p)` (damping by the rule of
    :func:`limited_step` on the singular values of J N). A row held earlier is let go when the
    solution without it keeps it anyway (a later, more constraining row on nearly the same
    direction — two links near one obstacle — makes it needless; holding both would spend two
    joints on one constraint). The rows come first and the task second: with too few joints
    left the task is met in the least-squares sense (the tip strays) while the rows hold. At
    most 2 (m + n) rounds. Finally the step is scaled to
    ``max_joint_step`` like every step (a row with ``h ≥ 0`` still holds after scaling).
    """
    rows, n = J.shape
    z = np.zeros(n) if null_velocity is None else null_velocity
    norms = np.maximum(np.linalg.norm(G, axis=1), 1e-300)
    free = np.ones(n, dtype=bool)
    fixed = np.zeros(n)
    held: list[int] = []
    x, sigma2 = _solve_held(J, twist, z, free, fixed, G, h, held, singular_threshold, max_damping)
    for _ in range(2 * (len(G) + n)):
        if len(held) > 1:  # a row held earlier that the later ones make needless is let go
            for i in held[:-1]:
                rest = [k for k in held if k != i]
                x_rest, sigma2_rest = _solve_held(J, twist, z, free, fixed, G, h, rest, singular_threshold, max_damping)
                if G[i] @ x_rest <= h[i] + _ROW_TOLERANCE * (1.0 + abs(float(h[i]))):
                    held, x, sigma2 = rest, x_rest, sigma2_rest
                    break
        excess = (G @ x - h) / norms
        excess[held] = -np.inf
        worst_row = int(np.argmax(excess))
        if excess[worst_row] > _ROW_TOLERANCE * (1.0 + abs(float(h[worst_row]))):
            held.append(worst_row)
        else:
            over = np.where(free, np.maximum(x - room_high, room_low - x), -np.inf)
            worst = int(np.argmax(over))
            if over[worst] <= 0.0:
                break
            fixed[worst] = room_high[worst] if x[worst] > room_high[worst] else room_low[worst]
            free[worst] = False
        x, sigma2 = _solve_held(J, twist, z, free, fixed, G, h, held, singular_threshold, max_damping)
    dq = np.minimum(np.maximum(x, room_low), room_high)
    largest = float(np.abs(dq).max())
    scale = 1.0 if largest <= max_joint_step else max_joint_step / largest
    return StepResult(dq * scale if scale < 1.0 else dq, ~free, math.sqrt(sigma2), scale, tuple(sorted(held)))


def _solve_held(
    J: np.ndarray,
    twist: np.ndarray,
    z: np.ndarray,
    free: np.ndarray,
    fixed: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    held: list[int],
    singular_threshold: float,
    max_damping: float,
) -> tuple[np.ndarray, float]:
    """One solve of :func:`_constrained_step`: ``(Δq (n,), σ²_min of J N)`` for the held rows and clamps."""
    x = fixed.copy()
    if not free.any():
        return x, 0.0
    Jf = J[:, free]
    zf = z[free]
    rhs = twist - J @ fixed
    if held:
        E = G[held][:, free]
        f = h[held] - G[held] @ fixed
        U, S, Vt = np.linalg.svd(E)
        rank = int(np.sum(S > 1e-10 * max(float(S[0]), 1e-300))) if len(S) else 0
        u = Vt[:rank].T @ ((U[:, :rank].T @ f) / S[:rank])
        N = Vt[rank:].T
    else:
        u = np.zeros(len(zf))
        N = np.eye(len(zf))
    sigma2 = 0.0
    if N.shape[1]:
        JN = Jf @ N
        y0 = N.T @ (zf - u)
        residual = rhs - Jf @ u - JN @ y0
        if N.shape[1] >= len(rhs):
            inverse, sigma2 = _damped_inverse(JN @ JN.T, singular_threshold, max_damping)
            y = y0 + JN.T @ (inverse @ residual)
        else:
            dy, sigma2 = _damped_columns(JN, residual, singular_threshold, max_damping)
            y = y0 + dy
        u = u + N @ y
    x[free] = u
    return x, sigma2
