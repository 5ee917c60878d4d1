"""Tests of planner.step against independent references.

References: central finite differences of quaternion and pose curves built from our own
Hamilton product and Pinocchio's exp6; ``np.linalg.pinv`` / ``np.linalg.svd`` for the
pseudo-inverse and the damped least-squares formula.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from planner.step import (
    SingularJacobianError,
    body_quat_jacobian,
    gamma_jacobian,
    limited_step,
    report_step,
    spatial_quat_jacobian,
)

H = 1e-6


def _unit(rng, n=4):
    v = rng.normal(size=n)
    return v / np.linalg.norm(v)


def _matrix_with_singular_values(rng, sigmas, n):
    """A (6, n) matrix U diag(σ) Vᵀ with random orthonormal U, V."""
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    S = np.zeros((6, n))
    S[: len(sigmas), : len(sigmas)] = np.diag(sigmas)
    return U @ S @ V.T


def test_reference_quaternion_product_matches_pinocchio(ref):
    rng = np.random.default_rng(0)
    for _ in range(10):
        a, b = _unit(rng), _unit(rng)
        p = pin.Quaternion(*a) * pin.Quaternion(*b)  # (w, x, y, z) constructor
        np.testing.assert_allclose(ref.qmul(a, b), [p.w, p.x, p.y, p.z], atol=1e-14)


def test_spatial_quat_jacobian_by_finite_differences(ref):
    """Q(t) = exp(ω t) ⊗ Q rotates with spatial angular velocity ω: 2 J₁(Q) Q̇ = ω."""
    rng = np.random.default_rng(1)
    for _ in range(50):
        Q, w = _unit(rng), rng.normal(size=3)
        Qdot = (ref.qmul(ref.qexp(w * H), Q) - ref.qmul(ref.qexp(-w * H), Q)) / (2 * H)
        np.testing.assert_allclose(2 * spatial_quat_jacobian(Q) @ Qdot, w, atol=1e-8)
        # and the rotation matrix agrees: Ṙ Rᵀ = ω̂ (pin.exp3 is independent of quaternions)
        R = pin.Quaternion(*Q).toRotationMatrix()
        Rdot = (pin.exp3(w * H) @ R - pin.exp3(-w * H) @ R) / (2 * H)
        np.testing.assert_allclose(Rdot @ R.T, ref.hat(w), atol=1e-8)


def test_body_quat_jacobian_is_the_body_velocity_map(ref):
    """The report's printed eq. (2) matrix maps Q̇ to the *body* angular velocity."""
    rng = np.random.default_rng(2)
    mismatch = []
    for _ in range(50):
        Q, w = _unit(rng), rng.normal(size=3)
        Qdot_body = (ref.qmul(Q, ref.qexp(w * H)) - ref.qmul(Q, ref.qexp(-w * H))) / (2 * H)
        np.testing.assert_allclose(2 * body_quat_jacobian(Q) @ Qdot_body, w, atol=1e-8)
        Qdot_spatial = (ref.qmul(ref.qexp(w * H), Q) - ref.qmul(ref.qexp(-w * H), Q)) / (2 * H)
        mismatch.append(np.linalg.norm(2 * body_quat_jacobian(Q) @ Qdot_spatial - w))
    # the slip: with a rotated tool the printed J₁ does not give the spatial ω
    assert min(mismatch) > 1e-3


def test_quat_jacobians_annihilate_q(ref):
    rng = np.random.default_rng(3)
    for _ in range(10):
        Q = _unit(rng)
        np.testing.assert_allclose(spatial_quat_jacobian(Q) @ Q, 0, atol=1e-15)
        np.testing.assert_allclose(body_quat_jacobian(Q) @ Q, 0, atol=1e-15)
        np.testing.assert_allclose(spatial_quat_jacobian(Q), ref.spatial_J1(Q), atol=1e-15)


def test_gamma_jacobian_by_finite_differences(ref):
    """A pose moving with spatial twist ξ: T(t) = exp6(ξ t) T₀ ⇒ J₂(γ) γ̇ = ξ = twist of Ṫ T⁻¹."""
    rng = np.random.default_rng(4)
    for _ in range(30):
        T0 = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3)).homogeneous
        xi = rng.normal(size=6)

        def pose(t, T0=T0, xi=xi):
            return pin.exp6(xi * t).homogeneous @ T0

        Q0 = ref.quat_of(T0[:3, :3])

        def gamma(T, Q0=Q0):
            return np.concatenate([T[:3, 3], ref.quat_of(T[:3, :3], Q0)])

        gdot = (gamma(pose(H)) - gamma(pose(-H))) / (2 * H)
        twist = ref.twist_from_dT((pose(H) - pose(-H)) / (2 * H), T0)
        np.testing.assert_allclose(twist, xi, atol=1e-7)
        J2 = gamma_jacobian(gamma(T0))
        assert J2.shape == (6, 7)
        np.testing.assert_allclose(J2 @ gdot, xi, atol=1e-7)


def test_report_step_equals_pinv_formula(ref):
    rng = np.random.default_rng(5)
    for n in (6, 7):
        for _ in range(10):
            J = rng.normal(size=(6, n))
            gamma = np.concatenate([rng.normal(size=3), _unit(rng)])
            nxt = gamma + 1e-2 * rng.normal(size=7)
            beta = rng.uniform(0.05, 1.0)
            expected = beta * np.linalg.pinv(J) @ ref.J2(gamma) @ (nxt - gamma)
            np.testing.assert_allclose(report_step(J, gamma, nxt, beta), expected, atol=1e-10)


def test_report_step_printed_j1_equals_pinv_formula(ref):
    rng = np.random.default_rng(15)
    for _ in range(10):
        J = rng.normal(size=(6, 7))
        gamma = np.concatenate([rng.normal(size=3), _unit(rng)])
        nxt = gamma + 1e-2 * rng.normal(size=7)
        expected = 0.1 * np.linalg.pinv(J) @ ref.J2(gamma, body=True) @ (nxt - gamma)
        np.testing.assert_allclose(report_step(J, gamma, nxt, 0.1, printed_j1=True), expected, atol=1e-10)
        np.testing.assert_allclose(body_quat_jacobian(gamma[3:]), ref.body_J1(gamma[3:]), atol=1e-15)


def test_report_step_rank_deficient_raises():
    rng = np.random.default_rng(6)
    J = rng.normal(size=(6, 7))
    J[5] = J[4]  # two equal rows: rank 5
    gamma = np.array([0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0])
    with pytest.raises(SingularJacobianError, match="condition number"):
        report_step(J, gamma, gamma + 0.01, 0.1)
    with pytest.raises(SingularJacobianError):
        report_step(rng.normal(size=(6, 5)), gamma, gamma + 0.01, 0.1)  # fewer joints than 6


# ---------------------------------------------------------------------------------------
# limited_step
# ---------------------------------------------------------------------------------------

WIDE = 10.0


def test_limited_step_is_pinv_when_well_conditioned():
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(40):
        n = int(rng.integers(6, 9))
        J = rng.normal(size=(6, n))
        if np.linalg.svd(J, compute_uv=False).min() < 0.1:
            continue
        twist = 0.01 * rng.normal(size=6)
        res = limited_step(J, twist, -WIDE * np.ones(n), WIDE * np.ones(n), max_joint_step=WIDE)
        np.testing.assert_allclose(res.dq, np.linalg.pinv(J) @ twist, atol=1e-12)
        np.testing.assert_allclose(J @ res.dq, twist, atol=1e-12)
        assert res.scale == 1.0 and not res.saturated.any()
        # σ_min ≥ ε: the step reports ε, a lower bound of σ_min that says no damping was needed
        assert 0.04 <= res.sigma_min <= np.linalg.svd(J, compute_uv=False).min() + 1e-12
        checked += 1
    assert checked >= 20


def test_limited_step_bounds_random_batch():
    """Whatever J (even singular), the step stays in the room and under max_joint_step."""
    rng = np.random.default_rng(8)
    for trial in range(300):
        n = int(rng.integers(6, 8))
        rank = int(rng.integers(3, 7))
        J = rng.normal(size=(6, rank)) @ rng.normal(size=(rank, n)) * rng.uniform(0.01, 3)
        twist = rng.normal(size=6) * 10.0 ** rng.uniform(-4, 0)
        low = -rng.uniform(0, 0.2, size=n) * (rng.random(n) > 0.2)  # some rooms exactly 0
        high = rng.uniform(0, 0.2, size=n) * (rng.random(n) > 0.2)
        max_step = rng.uniform(0.001, 0.1)
        null = rng.normal(size=n) * 0.05 if trial % 2 else None
        res = limited_step(J, twist, low, high, max_step, null_velocity=null)
        assert np.all(np.isfinite(res.dq))
        assert np.all(res.dq >= low - 1e-12) and np.all(res.dq <= high + 1e-12)
        assert np.max(np.abs(res.dq)) <= max_step + 1e-12
        assert 0 < res.scale <= 1.0


def test_limited_step_scales_whole_step():
    rng = np.random.default_rng(9)
    J = rng.normal(size=(6, 7))
    twist = rng.normal(size=6)  # big: needs a big joint step
    full = limited_step(J, twist, -WIDE * np.ones(7), WIDE * np.ones(7), WIDE)
    res = limited_step(J, twist, -WIDE * np.ones(7), WIDE * np.ones(7), 0.01)
    assert res.scale < 1.0
    assert np.max(np.abs(res.dq)) == pytest.approx(0.01)
    np.testing.assert_allclose(res.dq, full.dq * (0.01 / np.max(np.abs(full.dq))), atol=1e-14)


def test_null_space_term():
    """dq = J⁺ξ + (I − J⁺J) q̇₀ when nothing saturates or is damped: J dq is unchanged."""
    rng = np.random.default_rng(10)
    checked = 0
    for _ in range(30):
        J = rng.normal(size=(6, 7))
        if np.linalg.svd(J, compute_uv=False).min() < 0.1:
            continue
        twist = 0.01 * rng.normal(size=6)
        z = 0.02 * rng.normal(size=7)
        room = WIDE * np.ones(7)
        res = limited_step(J, twist, -room, room, WIDE, null_velocity=z)
        P = np.linalg.pinv(J)
        np.testing.assert_allclose(res.dq, P @ twist + (np.eye(7) - P @ J) @ z, atol=1e-12)
        np.testing.assert_allclose(J @ res.dq, twist, atol=1e-12)
        assert np.linalg.norm(res.dq - P @ twist) > 1e-4  # the null-space motion did something
        checked += 1
    assert checked >= 10


def test_damping_only_below_threshold():
    rng = np.random.default_rng(11)
    eps, lam_max = 0.04, 0.04
    room = WIDE * np.ones(7)
    for s_min in (0.2, 0.05, 0.041, 0.039, 0.02, 0.005, 0.0):
        sigmas = np.array([2.0, 1.5, 1.0, 0.7, 0.4, s_min])
        J = _matrix_with_singular_values(rng, sigmas, 7)
        twist = 0.01 * rng.normal(size=6)
        res = limited_step(J, twist, -room, room, WIDE, singular_threshold=eps, max_damping=lam_max)
        U, s, Vt = np.linalg.svd(J, full_matrices=False)
        lam2 = 0.0 if s.min() >= eps else (1 - (s.min() / eps) ** 2) * lam_max**2
        expected = Vt.T @ ((s / (s**2 + lam2)) * (U.T @ twist))
        np.testing.assert_allclose(res.dq, expected, atol=1e-10)
        if s_min >= eps:  # no damping: σ_min or its lower bound ε
            assert eps <= res.sigma_min <= s_min + 1e-9
        else:
            assert res.sigma_min == pytest.approx(s_min, abs=1e-7)
        if s_min >= eps:
            np.testing.assert_allclose(J @ res.dq, twist, atol=1e-12)
        else:
            assert np.linalg.norm(J @ res.dq - twist) > 1e-9  # damped: not the exact solution


def test_saturated_joint_is_clamped_and_others_compensate():
    rng = np.random.default_rng(12)
    done = 0
    for _ in range(50):
        J = rng.normal(size=(6, 7))
        twist = 0.05 * rng.normal(size=6)
        dq_free = np.linalg.pinv(J) @ twist
        j = int(np.argmax(np.abs(dq_free)))
        J_rest = np.delete(J, j, axis=1)
        if np.linalg.svd(J_rest, compute_uv=False).min() < 0.2:
            continue
        low, high = -WIDE * np.ones(7), WIDE * np.ones(7)
        bound = 0.3 * dq_free[j]  # the joint may only go 30 % of the way
        if bound > 0:
            high[j] = bound
        else:
            low[j] = bound
        res = limited_step(J, twist, low, high, WIDE)
        if np.any(np.abs(np.delete(res.dq, j)) >= WIDE - 1e-9):
            continue
        assert res.saturated[j] and res.saturated.sum() == 1
        assert res.dq[j] == pytest.approx(bound)
        # the other six joints solve the rest exactly: J dq = ξ
        np.testing.assert_allclose(J @ res.dq, twist, atol=1e-10)
        expected_rest = np.linalg.solve(J_rest, twist - J[:, j] * bound)
        np.testing.assert_allclose(np.delete(res.dq, j), expected_rest, atol=1e-10)
        done += 1
    assert done >= 10


def test_limited_step_fewer_than_six_joints():
    rng = np.random.default_rng(13)
    J = _matrix_with_singular_values(rng, [1.5, 1.0, 0.5], 3)  # (6, 3), well conditioned
    twist = J @ (0.01 * rng.normal(size=3))  # reachable twist
    room = WIDE * np.ones(3)
    res = limited_step(J, twist, -room, room, WIDE)
    assert 0.04 <= res.sigma_min <= 0.5 + 1e-12  # σ_min = 0.5 ≥ ε: no damping, a lower bound is reported
    np.testing.assert_allclose(res.dq, np.linalg.pinv(J) @ twist, atol=1e-12)


def _reference_limited_step(J, twist, low, high, bound, z=None, eps=0.04, lam_max=0.04):
    """limited_step's rule written plainly with SVDs and a fresh solve per clamped joint."""
    rows, n = J.shape

    def dls(columns, rhs):
        U, S, Vt = np.linalg.svd(columns, full_matrices=False)
        s2 = S.min() ** 2
        lam2 = (1 - s2 / eps**2) * lam_max**2 if s2 < eps**2 else 0.0
        return Vt.T @ ((S / (S**2 + lam2)) * (U.T @ rhs))

    z = np.zeros(n) if z is None else z
    x = dls(J, twist - J @ z) + z
    free, fixed = np.ones(n, dtype=bool), np.zeros(n)
    for _ in range(n):
        over = np.where(free, np.maximum(x - high, low - x), -np.inf)
        worst = int(np.argmax(over))
        if over[worst] <= 0:
            break
        fixed[worst] = high[worst] if x[worst] > high[worst] else low[worst]
        free[worst] = False
        if not free.any():
            x = fixed.copy()
            break
        x = fixed.copy()
        x[free] = dls(J[:, free], twist - J @ fixed - J @ (z * free)) + z[free]
    dq = np.clip(x, low, high)
    return dq * min(1.0, bound / np.abs(dq).max())


def test_limited_step_matches_a_plain_svd_implementation():
    """The downdated inverses of the saturation rounds give the same steps as fresh SVD solves."""
    rng = np.random.default_rng(8)
    saturated = 0
    for _ in range(1500):
        n = int(rng.integers(6, 8))
        rows = 6 if rng.random() < 0.8 else 3
        J = rng.normal(size=(rows, n)) * rng.uniform(0.05, 1.0, size=n)
        if rng.random() < 0.2:
            J[:, 0] = 0.999 * J[:, 1]  # nearly dependent columns: damping after a clamp
        twist = 0.05 * rng.normal(size=rows)
        near = rng.random(n) < 0.5  # half the joints close to a limit
        low = np.where(near, -rng.uniform(0, 0.1, n), -1.0)
        high = np.where(near, rng.uniform(0, 0.1, n), 1.0)
        z = 0.01 * rng.normal(size=n) if rng.random() < 0.5 else None
        step = limited_step(J, twist, low, high, 0.05, null_velocity=z)
        saturated += bool(step.saturated.any())
        np.testing.assert_allclose(step.dq, _reference_limited_step(J, twist, low, high, 0.05, z), atol=1e-10)
    assert saturated > 500  # the saturation rounds were exercised


# ---------------------------------------------------------------------------------------
# limited_step with linear constraints G Δq ≤ h (collision distances)
# ---------------------------------------------------------------------------------------


def _kkt_min_norm(J, twist, E, f, z):
    """min ‖x − z‖ subject to J x = ξ and E x = f, from the KKT system (an independent solve)."""
    A = np.vstack([J, E])
    b = np.concatenate([twist, f])
    n, m = A.shape[1], A.shape[0]
    K = np.block([[np.eye(n), A.T], [A, np.zeros((m, m))]])
    return np.linalg.solve(K, np.concatenate([z, b]))[:n]


def test_constraint_row_held_at_its_bound_matches_kkt():
    """One violated row, wide limits, no damping: the step is the equality-constrained minimum-norm solution."""
    rng = np.random.default_rng(21)
    checked = 0
    for _ in range(60):
        n = int(rng.integers(7, 9))
        J = rng.normal(size=(6, n))
        twist = 0.01 * rng.normal(size=6)
        z = 0.005 * rng.normal(size=n) if rng.random() < 0.5 else None
        free = limited_step(J, twist, -WIDE * np.ones(n), WIDE * np.ones(n), WIDE, null_velocity=z)
        g = rng.normal(size=n)
        h = float(g @ free.dq) - 0.003  # the free step violates the row by 3 mm
        res = limited_step(J, twist, -WIDE * np.ones(n), WIDE * np.ones(n), WIDE, null_velocity=z, G=g[None], h=[h])
        A = np.vstack([J, g])
        if np.linalg.svd(A, compute_uv=False).min() < 0.1 or np.linalg.svd(J, compute_uv=False).min() < 0.1:
            continue
        # With the row held, the rest of J N keeps σ_min ≥ ε here, so no damping: exact KKT.
        expected = _kkt_min_norm(J, twist, g[None], np.array([h]), np.zeros(n) if z is None else z)
        if np.abs(expected).max() >= WIDE:
            continue
        assert res.constrained == (0,)
        np.testing.assert_allclose(res.dq, expected, atol=1e-10)
        assert g @ res.dq == pytest.approx(h, abs=1e-12)
        np.testing.assert_allclose(J @ res.dq, twist, atol=1e-10)
        checked += 1
    assert checked >= 20


def test_constraints_hold_and_bounds_hold_on_random_cases():
    """Rows with h ≥ 0 hold after clamping and scaling; limits and the step bound hold; slack rows change nothing."""
    rng = np.random.default_rng(22)
    binding = 0
    for trial in range(400):
        n = int(rng.integers(6, 8))
        J = rng.normal(size=(6, n)) * rng.uniform(0.1, 1.0, size=n)
        twist = 0.05 * rng.normal(size=6)
        low = -rng.uniform(0.0, 0.2, size=n)
        high = rng.uniform(0.0, 0.2, size=n)
        z = 0.01 * rng.normal(size=n) if trial % 2 else None
        m = int(rng.integers(1, 4))
        G = rng.normal(size=(m, n))
        h = rng.uniform(0.0, 0.01, size=m)
        res = limited_step(J, twist, low, high, 0.05, null_velocity=z, G=G, h=h)
        plain = limited_step(J, twist, low, high, 0.05, null_velocity=z)
        assert np.all(res.dq >= low - 1e-12) and np.all(res.dq <= high + 1e-12)
        assert np.abs(res.dq).max() <= 0.05 + 1e-12
        if np.all(G @ plain.dq <= h):
            np.testing.assert_array_equal(res.dq, plain.dq)  # nothing binds: the same step
            assert res.constrained == ()
            continue
        binding += 1
        # Feasible here (Δq = 0 satisfies every row since h ≥ 0); the greedy set holds them unless
        # clamped joints leave a held row without free columns.
        if not res.saturated.any():
            assert np.all(G @ res.dq <= h + 1e-10), G @ res.dq - h
    assert binding > 100


def test_constraint_comes_before_the_task_with_too_few_joints():
    """6 joints, 6 task rows, one violated row: the row holds and the task is met only in least squares."""
    rng = np.random.default_rng(23)
    J = _matrix_with_singular_values(rng, [2.0, 1.5, 1.2, 1.0, 0.8, 0.6], 6)
    twist = 0.01 * rng.normal(size=6)
    exact = np.linalg.solve(J, twist)
    g = rng.normal(size=6)
    h = float(g @ exact) - 0.002
    res = limited_step(J, twist, -WIDE * np.ones(6), WIDE * np.ones(6), WIDE, G=g[None], h=[h])
    assert g @ res.dq == pytest.approx(h, abs=1e-12)
    assert np.linalg.norm(J @ res.dq - twist) > 1e-5
    # Among the steps on the row, it is the (damped) least-squares one: compare with a direct
    # parametrisation of the row's null space and an SVD least-squares solve.
    U, S, Vt = np.linalg.svd(g[None])
    N = Vt[1:].T
    xp = g * (h / (g @ g))
    y, *_ = np.linalg.lstsq(J @ N, twist - J @ xp, rcond=None)
    # σ_min(J N) decides whether the solver damped; here it is well conditioned
    assert np.linalg.svd(J @ N, compute_uv=False).min() > 0.04
    np.testing.assert_allclose(res.dq, xp + N @ y, atol=1e-10)


def test_most_over_limit_is_numpys_argmax_of_the_excess():
    """The saturation's choice on Python floats against the array formula it replaced: argmax of
    where(free, maximum(x − high, low − x), −inf), clamped only when that excess is > 0 or NaN (NaN first)."""
    from planner.step import _most_over_limit

    rng = np.random.default_rng(31)
    special = [np.nan, np.inf, -np.inf, 0.0]
    checked = nan_cases = 0
    for _ in range(3000):
        n = int(rng.integers(1, 8))
        x = rng.normal(scale=0.1, size=n)
        low, high = -rng.uniform(0.0, 0.1, n), rng.uniform(0.0, 0.1, n)
        for values in (x, low, high):
            hit = rng.random(n) < 0.1
            values[hit] = rng.choice(special, size=int(hit.sum()))
        free = rng.random(n) < 0.8
        clamped = [int(i) for i in np.flatnonzero(~free)]
        if not free.any():
            continue
        with np.errstate(invalid="ignore"):
            over = np.where(free, np.maximum(x - high, low - x), -np.inf)
        worst = int(np.argmax(over))
        expected = worst if (over[worst] > 0.0 or np.isnan(over[worst])) else -1
        assert _most_over_limit(x.tolist(), clamped, low.tolist(), high.tolist()) == expected, (x, low, high, free)
        checked += 1
        nan_cases += bool(np.isnan(over[worst]))
    assert checked > 2000 and nan_cases > 50
