"""Tests of planner.dualquat against independent references.

References: 4x4 matrix products and inverses, Pinocchio (``pin.exp6``, ``pin.log6``,
``pin.SE3.Interpolate``, ``pin.Quaternion``, ``pin.AngleAxis``) and a Taylor-series matrix
exponential. Random poses are drawn from seeded generators, never from ``pin.SE3.Random``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from planner import dualquat as dq
from planner.errors import InvalidPoseError, PlannerError

SEEDS = [0, 1, 2]
N = 50  # random samples per seed


# ---------------------------------------------------------------------------------------
# Independent helpers (Pinocchio / numpy only; nothing from planner.dualquat)
# ---------------------------------------------------------------------------------------


def random_quat(rng: np.random.Generator) -> np.ndarray:
    """Uniform random unit quaternion (w, x, y, z) from a normalised Gaussian 4-vector."""
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def pin_quat(q: np.ndarray) -> pin.Quaternion:
    """Pinocchio quaternion from (w, x, y, z) (its 4-vector constructor is xyzw)."""
    return pin.Quaternion(float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def wxyz(q: pin.Quaternion) -> np.ndarray:
    """(w, x, y, z) of a Pinocchio quaternion (``coeffs()`` is xyzw)."""
    x, y, z, w = q.coeffs()
    return np.array([w, x, y, z])


def random_pose(rng: np.random.Generator, scale: float = 2.0) -> pin.SE3:
    """Random rigid transform with a uniform rotation and a position in [m]."""
    R = pin_quat(random_quat(rng)).toRotationMatrix()
    return pin.SE3(R, scale * rng.normal(size=3))


def random_axis(rng: np.random.Generator) -> np.ndarray:
    """Random unit vector."""
    u = rng.normal(size=3)
    return u / np.linalg.norm(u)


def rot(angle: float, axis: np.ndarray) -> np.ndarray:
    """Rotation matrix of ``angle`` [rad] about ``axis`` (Pinocchio AngleAxis)."""
    return pin.AngleAxis(angle, np.asarray(axis, dtype=float)).toRotationMatrix()


def same_rotation(q1: np.ndarray, q2: np.ndarray) -> float:
    """min(‖q1 − q2‖, ‖q1 + q2‖) computed directly with numpy."""
    return min(np.linalg.norm(q1 - q2), np.linalg.norm(q1 + q2))


def dq_of(M: pin.SE3) -> np.ndarray:
    """Dual quaternion of a Pinocchio pose via the library's from_matrix (the object under test)."""
    return dq.from_matrix(M.homogeneous)


def expm_taylor(X: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a 30-term Taylor series."""
    k = max(0, int(np.ceil(np.log2(max(np.abs(X).max(), 1e-300)))) + 1)
    A = X / 2.0**k
    E = np.eye(X.shape[0])
    term = np.eye(X.shape[0])
    for i in range(1, 30):
        term = term @ A / i
        E = E + term
    for _ in range(k):
        E = E @ E
    return E


def twist_matrix(xi: np.ndarray) -> np.ndarray:
    """4x4 matrix [[ω^, v], [0, 0]] of a twist [v; ω]."""
    v, w = xi[:3], xi[3:]
    X = np.zeros((4, 4))
    X[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    X[:3, 3] = v
    return X


def assert_close(actual: object, desired: object, atol: float) -> None:
    """Element-wise ``|actual − desired| ≤ atol`` (no relative slack, unlike numpy's rtol=1e-7)."""
    np.testing.assert_allclose(actual, desired, rtol=0.0, atol=atol)


def assert_unit(a: np.ndarray, atol: float = 1e-12) -> None:
    """Real part has unit norm and is orthogonal to the dual part."""
    assert a.shape == (8,)
    assert abs(np.linalg.norm(a[:4]) - 1.0) < atol
    assert abs(np.dot(a[:4], a[4:])) < atol


# ---------------------------------------------------------------------------------------
# Quaternions
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_quat_from_matrix_matches_pinocchio(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(N):
        R = pin_quat(random_quat(rng)).toRotationMatrix()
        q = dq.quat_from_matrix(R)
        ref = wxyz(pin.Quaternion(R))
        assert q[0] >= 0.0
        assert same_rotation(q, ref) < 1e-14
        assert abs(np.linalg.norm(q) - 1.0) < 1e-15


@pytest.mark.parametrize(
    "angle",
    [0.0, 1e-12, 1e-6, 0.5, math.pi / 2, math.pi - 1e-6, math.pi - 1e-9, math.pi],
)
def test_quat_from_matrix_every_branch(angle: float) -> None:
    """Rotations about the axes and random axes exercise all four Shepperd branches."""
    rng = np.random.default_rng(7)
    axes = [np.eye(3)[i] for i in range(3)] + [random_axis(rng) for _ in range(5)]
    for axis in axes:
        R = rot(angle, axis)
        q = dq.quat_from_matrix(R)
        ref = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])
        assert q[0] >= 0.0
        assert same_rotation(q, ref) < 1e-13
        assert_close(dq.quat_to_matrix(q), R, atol=1e-14)


def test_quat_from_matrix_accepts_pose() -> None:
    M = random_pose(np.random.default_rng(3))
    ref = wxyz(pin.Quaternion(M.rotation))
    assert same_rotation(dq.quat_from_matrix(M.homogeneous), ref) < 1e-14


@pytest.mark.parametrize("seed", SEEDS)
def test_quat_to_matrix_mul_conj_match_pinocchio(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(N):
        a, b = random_quat(rng), random_quat(rng)
        assert_close(dq.quat_to_matrix(a), pin_quat(a).toRotationMatrix(), atol=1e-14)
        assert_close(dq.quat_mul(a, b), wxyz(pin_quat(a) * pin_quat(b)), atol=1e-15)
        assert_close(dq.quat_conj(a), wxyz(pin_quat(a).conjugate()), atol=0.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_rotation_angle_matches_log3(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(N):
        q = random_quat(rng)
        ref = pin.AngleAxis(pin_quat(q)).angle
        assert abs(dq.rotation_angle(q) - ref) < 1e-14
        assert abs(dq.rotation_angle(-q) - ref) < 1e-14
        # log3 of the matrix: a looser reference (it loses digits near π)
        log3 = np.linalg.norm(pin.log3(pin_quat(q).toRotationMatrix()))
        assert abs(dq.rotation_angle(q) - log3) < 1e-9
    assert dq.rotation_angle([1.0, 0.0, 0.0, 0.0]) == 0.0
    assert dq.rotation_angle([0.0, 0.0, 0.0, 1.0]) == pytest.approx(math.pi, abs=1e-15)
    assert dq.rotation_angle([math.cos(5e-13), math.sin(5e-13), 0.0, 0.0]) == pytest.approx(1e-12, rel=1e-12)


# ---------------------------------------------------------------------------------------
# quat_distance (report eq. 9)
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_quat_distance_properties(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(N):
        q1, q2 = random_quat(rng), random_quat(rng)
        d = dq.quat_distance(q1, q2)
        direct = min(np.linalg.norm(q1 - q2), np.linalg.norm(q1 + q2))
        assert d == pytest.approx(direct, abs=1e-15)
        assert d == dq.quat_distance(q2, q1)
        assert d == pytest.approx(dq.quat_distance(-q1, q2), abs=1e-15)
        assert 0.0 <= d <= math.sqrt(2.0) + 1e-15
        assert dq.quat_distance(q1, -q1) == 0.0
        assert dq.quat_distance(q1, q1) == 0.0
        # φ = 2 sin(θ/4) with θ the angle of the relative rotation (Pinocchio log3).
        R1, R2 = pin_quat(q1).toRotationMatrix(), pin_quat(q2).toRotationMatrix()
        theta = np.linalg.norm(pin.log3(R1.T @ R2))
        assert d == pytest.approx(2.0 * math.sin(theta / 4.0), abs=1e-12)


def test_quat_distance_small_is_accurate() -> None:
    """Tiny distances are not lost to cancellation."""
    q1 = np.array([1.0, 0.0, 0.0, 0.0])
    eps = 1e-10
    q2 = np.array([math.cos(eps / 2), math.sin(eps / 2), 0.0, 0.0])
    assert dq.quat_distance(q1, q2) == pytest.approx(2.0 * math.sin(eps / 4), rel=1e-6)


# ---------------------------------------------------------------------------------------
# Poses: from/to matrix and pose, mul, conj
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_matrix_round_trip_and_pose_encoding(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(N):
        M = random_pose(rng)
        a = dq.from_matrix(M.homogeneous)
        assert_unit(a)
        assert a[0] >= 0.0
        assert_close(dq.to_matrix(a), M.homogeneous, atol=1e-14)
        # Encoding d = ½ (0, p) ⊗ r, checked with Pinocchio's quaternion product.
        r = wxyz(pin.Quaternion(M.rotation))
        if np.dot(r, a[:4]) < 0:
            r = -r
        d_ref = 0.5 * wxyz(pin.Quaternion(0.0, *M.translation) * pin_quat(r))
        assert_close(a[:4], r, atol=1e-14)
        assert_close(a[4:], d_ref, atol=1e-14)
        # same without validation
        np.testing.assert_array_equal(dq.from_matrix(M.homogeneous, check=False), a)


@pytest.mark.parametrize("seed", SEEDS)
def test_from_pose_to_pose(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(N):
        q, p = random_quat(rng), rng.normal(size=3)
        a = dq.from_pose(p, q)
        assert_unit(a)
        ref = pin.SE3(pin_quat(q).toRotationMatrix(), p).homogeneous
        assert_close(dq.to_matrix(a), ref, atol=1e-14)
        p2, q2 = dq.to_pose(a)
        assert_close(p2, p, atol=1e-14)
        assert_close(q2, q, atol=1e-15)  # sign kept
        assert_close(dq.from_pose(p, -q), -a, atol=0.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_mul_is_matrix_product_and_conj_is_inverse(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(N):
        Ma, Mb = random_pose(rng), random_pose(rng)
        a, b = dq_of(Ma), dq_of(Mb)
        ab = dq.mul(a, b)
        assert_unit(ab)
        assert_close(dq.to_matrix(ab), Ma.homogeneous @ Mb.homogeneous, atol=1e-13)
        assert_close(dq.to_matrix(dq.conj(a)), np.linalg.inv(Ma.homogeneous), atol=1e-13)
        assert_close(dq.mul(a, dq.conj(a)), [1, 0, 0, 0, 0, 0, 0, 0], atol=1e-14)


# ---------------------------------------------------------------------------------------
# log / exp against Pinocchio (and Pinocchio's convention itself)
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_pinocchio_exp6_is_matrix_exponential_of_v_omega(seed: int) -> None:
    """Documents the convention: pin.exp6([v; ω]) = expm([[ω^, v], [0, 0]])."""
    rng = np.random.default_rng(seed)
    for _ in range(10):
        xi = rng.normal(size=6)
        E = expm_taylor(twist_matrix(xi))
        assert_close(pin.exp6(xi).homogeneous, E, atol=1e-12)
        assert_close(dq.to_matrix(dq.exp(xi)), E, atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_exp_log_match_pinocchio(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(N):
        # twists with |ω| < π so that log is unique
        omega = random_axis(rng) * rng.uniform(0.0, math.pi - 1e-3)
        xi = np.concatenate([2.0 * rng.normal(size=3), omega])
        e = dq.exp(xi)
        assert_unit(e)
        assert_close(dq.to_matrix(e), pin.exp6(xi).homogeneous, atol=1e-13)
        M = random_pose(rng)
        assert_close(dq.log(dq_of(M)), pin.log6(M).vector, atol=1e-11)
        assert_close(dq.log(-dq_of(M)), pin.log6(M).vector, atol=1e-11)


@pytest.mark.parametrize("angle", [1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2])
def test_tiny_rotations_relative_accuracy(angle: float) -> None:
    rng = np.random.default_rng(11)
    for _ in range(10):
        omega = angle * random_axis(rng)
        xi = np.concatenate([rng.normal(size=3), omega])
        M = pin.exp6(xi)
        # exp: rotation part relative to the (tiny) angle, translation absolute
        e = dq.exp(xi)
        ref_q = wxyz(pin.Quaternion(M.rotation))
        assert np.linalg.norm(e[1:4] - ref_q[1:]) <= 1e-12 * np.linalg.norm(ref_q[1:])
        assert_close(dq.to_pose(e)[0], M.translation, atol=1e-14)
        # log of the matrix: ω relative, v absolute
        lg = dq.log(dq.from_matrix(M.homogeneous))
        assert np.linalg.norm(lg[3:] - omega) <= 1e-12 * angle
        assert_close(lg[:3], xi[:3], atol=1e-14)
        # power: a^τ vs pin.exp6(τ ξ) (rotation, relative) and the Taylor expm (translation:
        # pin.exp6 itself is only good to ~5e-13 for angles around 3e-4, see test below)
        for tau in (0.1, 0.5, 2.0):
            Mt = pin.exp6(tau * xi)
            pw = dq.power(e, tau)
            qt = wxyz(pin.Quaternion(Mt.rotation))
            assert np.linalg.norm(pw[1:4] - qt[1:]) <= 1e-11 * np.linalg.norm(qt[1:])
            assert_close(dq.to_pose(pw)[0], expm_taylor(twist_matrix(tau * xi))[:3, 3], atol=1e-14)
            assert_close(dq.to_pose(pw)[0], Mt.translation, atol=1e-12)


SWEEP_ANGLES = [
    0.0, 1e-12, 1e-8, 1e-5, 1e-4, 2e-4, 3e-4, 1e-3, 1e-2, 0.5, 1.0, 2.0, 3.0,
    math.pi - 1e-2, math.pi - 5e-3, math.pi - 1e-3, math.pi - 1e-6,
]  # fmt: skip


@pytest.mark.parametrize("angle", SWEEP_ANGLES)
def test_exp_log_power_sclerp_vs_matrix_exponential(angle: float) -> None:
    """Tight checks against a Taylor-series expm of [[ω^, v], [0, 0]] at every angle.

    These need the independent expm: Pinocchio's own exp6/log6 lose digits in places
    (``pin.exp6`` ~5e-13 near |ω| = 3e-4, ``pin.log6`` ~1e-11 near |ω| = π − 0.01).
    """
    rng = np.random.default_rng(21)
    for _ in range(10):
        xi = np.concatenate([rng.normal(size=3), angle * random_axis(rng)])
        T = expm_taylor(twist_matrix(xi))
        assert_close(dq.to_matrix(dq.exp(xi)), T, atol=1e-14)
        a = dq.from_matrix(T)
        assert_close(dq.log(a), xi, atol=1e-13)
        assert_close(pin.exp6(dq.log(a)).homogeneous, T, atol=1e-12)  # pin.exp6's own accuracy
        Ta = random_pose(rng).homogeneous
        b = dq.from_matrix(Ta @ T)
        for tau in (0.3, 0.5, 1.7):
            assert_close(dq.to_matrix(dq.power(a, tau)), expm_taylor(twist_matrix(tau * xi)), atol=1e-13)
            ref = Ta @ expm_taylor(twist_matrix(tau * xi))
            assert_close(dq.to_matrix(dq.sclerp(dq.from_matrix(Ta), b, tau)), ref, atol=1e-13)


@pytest.mark.parametrize("delta", [1e-3, 1e-6, 1e-9])
def test_rotations_near_pi(delta: float) -> None:
    rng = np.random.default_rng(5)
    for _ in range(10):
        omega = (math.pi - delta) * random_axis(rng)
        xi = np.concatenate([rng.normal(size=3), omega])
        M = pin.exp6(xi)
        a = dq.from_matrix(M.homogeneous)
        assert_close(dq.to_matrix(a), M.homogeneous, atol=1e-13)
        assert_close(dq.log(a), xi, atol=1e-12)
        assert_close(dq.log(a), pin.log6(M).vector, atol=1e-12)
        for tau in (0.25, 0.5, 0.9):
            assert_close(dq.to_matrix(dq.power(a, tau)), pin.exp6(tau * xi).homogeneous, atol=1e-12)


def test_rotation_exactly_pi() -> None:
    rng = np.random.default_rng(6)
    axes = [np.eye(3)[i] for i in range(3)] + [random_axis(rng) for _ in range(5)]
    for axis in axes:
        T = np.eye(4)
        T[:3, :3] = rot(math.pi, axis)
        T[:3, 3] = rng.normal(size=3)
        a = dq.from_matrix(T)
        xi = dq.log(a)
        assert np.linalg.norm(xi[3:]) == pytest.approx(math.pi, abs=1e-12)
        assert_close(pin.exp6(xi).homogeneous, T, atol=1e-12)
        # half way: a rotation by π/2 whose square is the original pose
        h = dq.power(a, 0.5)
        assert dq.rotation_angle(h[:4]) == pytest.approx(math.pi / 2, abs=1e-12)
        Th = dq.to_matrix(h)
        assert_close(Th @ Th, T, atol=1e-12)


# ---------------------------------------------------------------------------------------
# power
# ---------------------------------------------------------------------------------------


def test_power_identity_and_pure_translation_exact() -> None:
    ident = np.array([1.0, 0, 0, 0, 0, 0, 0, 0])
    for tau in (0.0, 0.3, 1.0, -2.5):
        np.testing.assert_array_equal(dq.power(ident, tau), ident)
    rng = np.random.default_rng(8)
    for _ in range(N):
        p = rng.normal(size=3)
        T = np.eye(4)
        T[:3, 3] = p
        a = dq.from_matrix(T)
        for tau in (0.0, 0.1, 0.5, 1.0, 3.0):
            Tt = dq.to_matrix(dq.power(a, tau))
            np.testing.assert_array_equal(Tt[:3, :3], np.eye(3))
            np.testing.assert_array_equal(Tt[:3, 3], tau * p)


@pytest.mark.parametrize("seed", SEEDS)
def test_power_matches_pinocchio_and_composes(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(N):
        M = random_pose(rng)
        a = dq_of(M)
        s, t = rng.uniform(-1.5, 1.5, size=2)
        ps, pt = dq.power(a, s), dq.power(a, t)
        assert_unit(ps)
        # pin.log6 is only good to ~1e-11 for angles near π − 0.01 (see the sweep test)
        assert_close(dq.to_matrix(ps), pin.exp6(s * pin.log6(M)).homogeneous, atol=1e-10)
        assert_close(dq.to_matrix(dq.mul(ps, pt)), dq.to_matrix(dq.power(a, s + t)), atol=1e-12)
        np.testing.assert_array_equal(dq.power(a, 0.0), [1, 0, 0, 0, 0, 0, 0, 0])
        assert_close(dq.to_matrix(dq.power(a, 1.0)), M.homogeneous, atol=1e-13)
        assert_close(dq.to_matrix(dq.power(a, -1.0)), M.inverse().homogeneous, atol=1e-12)
        # double cover: −a is the same motion, and the short way is taken
        assert_close(dq.to_matrix(dq.power(-a, s)), dq.to_matrix(ps), atol=1e-13)


# ---------------------------------------------------------------------------------------
# sclerp (report eq. 1)
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_sclerp_matches_se3_screw_interpolation(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(N):
        Ma, Mb = random_pose(rng), random_pose(rng)
        a, b = dq_of(Ma), dq_of(Mb)
        rel_log = pin.log6(Ma.inverse() * Mb)
        for tau in (*rng.uniform(0.0, 1.0, size=3), -0.5, 1.5):
            c = dq.sclerp(a, b, tau)
            assert_unit(c)
            ref = (Ma * pin.exp6(tau * rel_log)).homogeneous
            assert_close(dq.to_matrix(c), ref, atol=1e-10)  # pin.log6 accuracy, see sweep test
            assert_close(dq.to_matrix(c), pin.SE3.Interpolate(Ma, Mb, tau).homogeneous, atol=1e-10)


@pytest.mark.parametrize("seed", SEEDS)
def test_sclerp_endpoints_and_double_cover(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(N):
        Ma, Mb = random_pose(rng), random_pose(rng)
        a, b = dq_of(Ma), dq_of(Mb)
        np.testing.assert_array_equal(dq.sclerp(a, b, 0.0), a)
        assert_close(dq.to_matrix(dq.sclerp(a, b, 1.0)), Mb.homogeneous, atol=1e-12)
        assert_close(dq.to_matrix(dq.sclerp(a, a, 0.7)), Ma.homogeneous, atol=1e-13)
        for tau in rng.uniform(0.0, 1.0, size=3):
            c = dq.to_matrix(dq.sclerp(a, b, tau))
            assert_close(dq.to_matrix(dq.sclerp(a, -b, tau)), c, atol=1e-13)
            assert_close(dq.to_matrix(dq.sclerp(-a, b, tau)), c, atol=1e-13)
            assert_close(dq.to_matrix(dq.sclerp(-a, -b, tau)), c, atol=1e-13)


def test_sclerp_takes_the_short_way() -> None:
    """Between rotations of ±0.9π about z the short path passes through π, not 0."""
    Ta, Tb = np.eye(4), np.eye(4)
    Ta[:3, :3] = rot(0.9 * math.pi, np.array([0.0, 0.0, 1.0]))
    Tb[:3, :3] = rot(-0.9 * math.pi, np.array([0.0, 0.0, 1.0]))
    mid = dq.to_matrix(dq.sclerp(dq.from_matrix(Ta), dq.from_matrix(Tb), 0.5))
    assert_close(mid[:3, :3], rot(math.pi, np.array([0.0, 0.0, 1.0])), atol=1e-14)


def test_sclerp_tiny_steps_near_goal() -> None:
    """Goal a tiny screw away: every step lies on Pinocchio's screw, relative accuracy."""
    rng = np.random.default_rng(9)
    for eps in (1e-12, 1e-9, 1e-6):
        Ma = random_pose(rng)
        xi = eps * np.concatenate([random_axis(rng), random_axis(rng)])
        Mb = Ma * pin.exp6(xi)
        a, b = dq_of(Ma), dq_of(Mb)
        for tau in (0.1, 0.5, 0.9):
            c = dq.to_matrix(dq.sclerp(a, b, tau))
            ref = (Ma * pin.exp6(tau * xi)).homogeneous
            # the step from a: relative to its size
            step = np.linalg.inv(Ma.homogeneous) @ c
            step_ref = np.linalg.inv(Ma.homogeneous) @ ref
            assert_close(step, step_ref, atol=1e-14 + 1e-6 * tau * eps)
            assert_close(c, ref, atol=1e-14)


# ---------------------------------------------------------------------------------------
# gamma
# ---------------------------------------------------------------------------------------


def test_to_gamma_values_and_hemisphere() -> None:
    rng = np.random.default_rng(10)
    for _ in range(N):
        M = random_pose(rng)
        a = dq_of(M)
        g = dq.to_gamma(a)
        assert_close(g[:3], M.translation, atol=1e-14)
        assert same_rotation(g[3:], wxyz(pin.Quaternion(M.rotation))) < 1e-14
        np.testing.assert_array_equal(g[3:], a[:4])
        ref_q = random_quat(rng)
        for ref in (ref_q, np.concatenate([rng.normal(size=3), ref_q])):
            gr = dq.to_gamma(a, reference=ref)
            assert np.dot(gr[3:], ref_q) >= 0.0
            np.testing.assert_array_equal(gr[:3], g[:3])
            assert np.linalg.norm(gr[3:] - ref_q) == pytest.approx(same_rotation(gr[3:], ref_q), abs=1e-15)
            np.testing.assert_array_equal(dq.to_gamma(-a, reference=ref), gr)


def test_to_gamma_reference_keeps_steps_small() -> None:
    """A path that crosses w = 0: canonical (w ≥ 0) quaternions jump, referenced ones don't."""
    z = np.array([0.0, 0.0, 1.0])
    Ta, Tb = np.eye(4), np.eye(4)
    Ta[:3, :3], Ta[:3, 3] = rot(0.8 * math.pi, z), [0.1, 0.2, 0.3]
    Tb[:3, :3], Tb[:3, 3] = rot(-0.8 * math.pi, z), [0.2, 0.2, 0.1]
    a, b = dq.from_matrix(Ta), dq.from_matrix(Tb)
    taus = np.linspace(0.0, 1.0, 41)
    canonical = [dq.to_gamma(dq.from_matrix(dq.to_matrix(dq.sclerp(a, b, t)))) for t in taus]
    jumps = [np.linalg.norm(g1 - g0) for g0, g1 in zip(canonical, canonical[1:], strict=False)]
    assert max(jumps) > 1.0  # the sign flip the reference is there to prevent
    prev = dq.to_gamma(a)
    for t in taus[1:]:
        g = dq.to_gamma(dq.from_matrix(dq.to_matrix(dq.sclerp(a, b, t))), reference=prev)
        assert np.linalg.norm(g - prev) < 0.1
        assert np.linalg.norm(g[3:] - prev[3:]) == pytest.approx(dq.quat_distance(g[3:], prev[3:]), abs=1e-15)
        prev = g


def test_to_gamma_bad_reference() -> None:
    a = dq.from_matrix(np.eye(4))
    with pytest.raises(InvalidPoseError, match=r"reference has shape \(5,\)"):
        dq.to_gamma(a, reference=np.zeros(5))


# ---------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------


def _bad_poses() -> list[tuple[object, str]]:
    good = random_pose(np.random.default_rng(12)).homogeneous
    nan = good.copy()
    nan[1, 2] = np.nan
    inf = good.copy()
    inf[0, 3] = np.inf
    scaled = good.copy()
    scaled[:3, :3] *= 1.3
    sheared = good.copy()
    sheared[0, 1] += 1e-4
    reflection = good.copy()
    reflection[:3, 0] *= -1.0
    bottom = good.copy()
    bottom[3] = [0.0, 0.0, 0.1, 1.0]
    projective = good.copy()
    projective[3, 3] = 2.0
    return [
        (good[:3], r"pose has shape \(3, 4\); expected \(4, 4\)"),
        (np.eye(3), r"pose has shape \(3, 3\)"),
        (np.zeros(16), r"pose has shape \(16,\)"),
        (nan, "NaN or infinite"),
        (inf, "NaN or infinite"),
        (scaled, r"rotation part is not orthonormal \(‖RᵀR − I‖ = "),
        (sheared, "not orthonormal"),
        (reflection, r"det = -1 \(a reflection\)"),
        (bottom, r"bottom row is \[0.0, 0.0, 0.1, 1.0\]"),
        (projective, "bottom row"),
        ([["a"] * 4] * 4, "not a numeric array"),
    ]


@pytest.mark.parametrize(("T", "match"), _bad_poses())
def test_check_transform_rejects(T: object, match: str) -> None:
    with pytest.raises(InvalidPoseError, match=match) as info:
        dq.check_transform(T)
    assert isinstance(info.value, PlannerError)
    assert isinstance(info.value, ValueError)
    with pytest.raises(InvalidPoseError, match=match):
        dq.from_matrix(T)


def test_check_transform_accepts_rigid_within_tolerance() -> None:
    M = random_pose(np.random.default_rng(13)).homogeneous
    noisy = M + 1e-9 * np.random.default_rng(14).normal(size=(4, 4)) * [[1], [1], [1], [0]]
    out = dq.check_transform(noisy.tolist())
    assert out.dtype == np.float64
    assert out.shape == (4, 4)
    np.testing.assert_array_equal(out, noisy)
    out[0, 0] = 5.0  # a copy, not a view of the input
    assert noisy[0, 0] != 5.0
    assert_close(dq.to_matrix(dq.from_matrix(noisy)), noisy, atol=1e-8)


def test_from_pose_rejects() -> None:
    with pytest.raises(InvalidPoseError, match=r"position has shape \(2,\)"):
        dq.from_pose([0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
    with pytest.raises(InvalidPoseError, match=r"quaternion has shape \(3,\)"):
        dq.from_pose([0.0, 1.0, 2.0], [1.0, 0.0, 0.0])
    with pytest.raises(InvalidPoseError, match="not unit"):
        dq.from_pose([0.0, 1.0, 2.0], [2.0, 0.0, 0.0, 0.0])
    with pytest.raises(InvalidPoseError, match="NaN"):
        dq.from_pose([np.nan, 1.0, 2.0], [1.0, 0.0, 0.0, 0.0])


def test_wrong_sizes_raise_value_error() -> None:
    with pytest.raises(ValueError, match=r"a has shape \(7,\); expected \(8,\)"):
        dq.mul(np.zeros(7), np.zeros(8))
    with pytest.raises(ValueError, match=r"q has shape \(3,\); expected \(4,\)"):
        dq.quat_conj([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"twist has shape \(5,\)"):
        dq.exp(np.zeros(5))
    with pytest.raises(ValueError, match=r"R has shape \(2, 2\)"):
        dq.quat_from_matrix(np.eye(2))


def test_accepts_lists() -> None:
    a = dq.from_matrix(np.eye(4).tolist())
    np.testing.assert_array_equal(a, [1, 0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(dq.sclerp(a.tolist(), a.tolist(), 0.5), a)


def test_module_imports_numpy_only() -> None:
    """planner.dualquat itself imports only math, numpy and planner.errors (no Pinocchio, no robot).

    Checked on the source, since ``planner/__init__.py`` may import other modules.
    """
    import ast

    tree = ast.parse(Path(dq.__file__).read_text(encoding="utf-8"))
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module)
    assert imported <= {"__future__", "math", "numpy", "numpy.typing", "planner.errors"}, imported
