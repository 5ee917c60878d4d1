r"""Unit dual quaternions on numpy arrays: poses, products, power and ScLERP.

Conventions used by every function of this module:

* A **quaternion** is an array of shape ``(4,)`` ordered ``(w, x, y, z)``, real part
  first, multiplied with the Hamilton product (``i² = j² = k² = ijk = −1``). A unit
  quaternion ``r`` rotates a vector ``u`` as ``r ⊗ (0, u) ⊗ r*``.
* A **unit dual quaternion** is an array of shape ``(8,)``: the real part ``r`` then the
  dual part ``d``, each a quaternion ``(w, x, y, z)``. It represents the pose
  ``T = [[R, p], [0, 1]]`` (a 4x4 homogeneous matrix, metres and radians) with ``r`` the
  unit quaternion of ``R`` and

  .. math:: d = \tfrac{1}{2}\,(0, p) \otimes r.

  ``A`` and ``−A`` represent the same pose (double cover). Functions that must choose take
  the short way (real part ``w ≥ 0``, or the hemisphere of a reference).
* A **twist** is an array of shape ``(6,)`` ordered ``[v; ω]`` (linear part first, as in
  Pinocchio's ``Motion``), with ``T = expm([[ω^, v], [0, 0]])``; see :func:`log`.
* ``γ`` ("gamma", report Section 3.2) is the ``(7,)`` vector ``[p; Q]`` of position and
  unit quaternion ``(w, x, y, z)``.

The functions are written with plain Python float arithmetic on unpacked arrays: they run
several times per iteration of a planning loop, where numpy's per-call overhead on
4-vectors would dominate. Only numpy is imported (no robot or Pinocchio code).

References:
    * The report, "Design of a motion planning algorithm for robot manipulators" (MEC 529,
      2020), Section 3: eq. (1) ScLERP, eq. (9) quaternion metric (see ``docs/method.md``).
    * L. Kavan, S. Collins, C. O'Sullivan, J. Žára, "Dual quaternions for rigid
      transformation blending", Technical report TCD-CS-2006-46, Trinity College Dublin,
      2006 (screw parameters, power and ScLERP of unit dual quaternions).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from planner.errors import InvalidOptionError, InvalidPoseError, shorten

__all__ = [
    "check_transform",
    "conj",
    "exp",
    "from_matrix",
    "from_pose",
    "log",
    "mul",
    "power",
    "quat_conj",
    "quat_distance",
    "quat_from_matrix",
    "quat_mul",
    "quat_to_matrix",
    "rotation_angle",
    "sclerp",
    "to_gamma",
    "to_matrix",
    "to_pose",
]

#: Tolerance of :func:`check_transform` on ``‖RᵀR − I‖`` and on the bottom row.
RIGID_TOLERANCE = 1e-6

# Below this half angle [rad] the coefficient (cos φ − sin φ/φ)/φ² of exp/log is taken
# from its Taylor series; the series truncation error there is below 1e-17.
_SERIES_HALF_ANGLE = 1e-2


# ---------------------------------------------------------------------------------------
# Float kernels (no numpy): the shared core of the public functions.
# ---------------------------------------------------------------------------------------


def _dq_mul(a: list[float], b: list[float]) -> list[float]:
    """Dual quaternion product of two 8-sequences of floats, ``(ar ⊗ br, ar ⊗ bd + ad ⊗ br)``."""
    aw, ax, ay, az, ew, ex, ey, ez = a
    bw, bx, by, bz, fw, fx, fy, fz = b
    return [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        (aw * fw - ax * fx - ay * fy - az * fz) + (ew * bw - ex * bx - ey * by - ez * bz),
        (aw * fx + ax * fw + ay * fz - az * fy) + (ew * bx + ex * bw + ey * bz - ez * by),
        (aw * fy - ax * fz + ay * fw + az * fx) + (ew * by - ex * bz + ey * bw + ez * bx),
        (aw * fz + ax * fy - ay * fx + az * fw) + (ew * bz + ex * by - ey * bx + ez * bw),
    ]


def _c_coef(phi: float) -> float:
    """Return ``(cos φ − sin φ/φ)/φ²``, the derivative term of the quaternion exponential.

    Taylor series ``−1/3 + φ²/30 − φ⁴/840`` for small φ (no division by zero). The closed
    form loses relative accuracy ~1e-16/φ² there, but the term is always multiplied by a
    factor of order φ², so the absolute error of the result stays at round-off.
    """
    if phi < _SERIES_HALF_ANGLE:
        p2 = phi * phi
        return -1.0 / 3.0 + p2 * (1.0 / 30.0 - p2 / 840.0)
    return (math.cos(phi) - math.sin(phi) / phi) / (phi * phi)


def _log_half(a: list[float]) -> tuple[float, float, float, float, float, float]:
    """Logarithm of a unit dual quaternion as the halves ``(ω/2, v/2)`` of its twist.

    Takes the short way (``w < 0`` → ``−a``), so the rotation angle is in ``[0, π]``.
    """
    rw, rx, ry, rz, dw, dx, dy, dz = a
    if rw < 0.0:
        rw, rx, ry, rz, dw, dx, dy, dz = -rw, -rx, -ry, -rz, -dw, -dx, -dy, -dz
    s = math.sqrt(rx * rx + ry * ry + rz * rz)
    if s == 0.0:  # no rotation: φ/s → 1/w; w > 0 here for a (near) unit quaternion
        phi = 0.0
        k = 1.0 / rw if rw > 0.0 else 1.0
    else:
        phi = math.atan2(s, rw)  # half angle in [0, π/2]; accurate for tiny and near-π
        k = phi / s  # = 1/sinc(φ) ∈ [1, π/2] for a unit real part
    ax, ay, az = k * rx, k * ry, k * rz
    # dual part of exp((0,a) + ε(0,b)): (−sinc·(a·b), sinc·b + c·(a·b)·a); solve for b.
    ab = -dw * k
    cab = _c_coef(phi) * ab
    return ax, ay, az, k * (dx - cab * ax), k * (dy - cab * ay), k * (dz - cab * az)


def _exp_half(ax: float, ay: float, az: float, bx: float, by: float, bz: float) -> list[float]:
    """Exponential of the pure dual quaternion ``(0, a) + ε(0, b)`` (a = ω/2, b = v/2)."""
    phi = math.hypot(ax, ay, az)
    if phi == 0.0:
        return [1.0, 0.0, 0.0, 0.0, 0.0, bx, by, bz]
    if not math.isfinite(phi):  # (a scaled twist beyond float range: the callers report it)
        return [math.nan] * 8
    sinc = math.sin(phi) / phi  # accurate for every φ > 0 (no cancellation)
    ab = ax * bx + ay * by + az * bz
    cab = _c_coef(phi) * ab
    return [
        math.cos(phi),
        sinc * ax,
        sinc * ay,
        sinc * az,
        -sinc * ab,
        sinc * bx + cab * ax,
        sinc * by + cab * ay,
        sinc * bz + cab * az,
    ]


def _power(a: list[float], tau: float) -> list[float]:
    """``a^τ = exp(τ·log a)`` on an 8-list of floats, the short way."""
    ax, ay, az, bx, by, bz = _log_half(a)
    return _exp_half(tau * ax, tau * ay, tau * az, tau * bx, tau * by, tau * bz)


def _quat_from_rot(m: list[list[float]]) -> tuple[float, float, float, float]:
    """Unit quaternion ``(w, x, y, z)`` with ``w ≥ 0`` from the rows of a 3x3 rotation."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = m[0][:3], m[1][:3], m[2][:3]
    trace = r00 + r11 + r22
    # Shepperd (1978): divide by the largest of 4w², 4x², 4y², 4z² to stay well conditioned.
    if trace >= r00 and trace >= r11 and trace >= r22:
        s = 2.0 * math.sqrt(max(1.0 + trace, 0.0))  # s = 4w
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 >= r11 and r00 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r00 - r11 - r22, 0.0))  # s = 4x
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r11 - r00 - r22, 0.0))  # s = 4y
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + r22 - r00 - r11, 0.0))  # s = 4z
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return w / n, x / n, y / n, z / n


def _rot_rows(w: float, x: float, y: float, z: float) -> list[list[float]]:
    """Rows of the rotation matrix of the unit quaternion ``(w, x, y, z)``."""
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return [
        [1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)],
        [2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)],
        [2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)],
    ]


def _dq_from_rp(w: float, x: float, y: float, z: float, px: float, py: float, pz: float) -> list[float]:
    """Dual quaternion ``(r, ½ (0, p) ⊗ r)`` from a unit quaternion and a position."""
    hx, hy, hz = 0.5 * px, 0.5 * py, 0.5 * pz
    return [
        w,
        x,
        y,
        z,
        -hx * x - hy * y - hz * z,
        hx * w + hy * z - hz * y,
        -hx * z + hy * w + hz * x,
        hx * y - hy * x + hz * w,
    ]


def _position(a: list[float]) -> tuple[float, float, float]:
    """Translation ``p = 2 d ⊗ r*`` (vector part) of a unit dual quaternion."""
    rw, rx, ry, rz, dw, dx, dy, dz = a
    return (
        2.0 * (-dw * rx + dx * rw - dy * rz + dz * ry),
        2.0 * (-dw * ry + dx * rz + dy * rw - dz * rx),
        2.0 * (-dw * rz - dx * ry + dy * rx + dz * rw),
    )


def _floats(a: npt.ArrayLike, n: int, name: str) -> list[float]:
    """Return ``a`` as a flat list of ``n`` finite Python floats, or raise InvalidPoseError.

    A float64 array of shape ``(n,)`` takes the fast path (no copy through numpy); anything
    else goes through :func:`_real_array`, which refuses complex, non-numeric and ragged input.
    """
    if isinstance(a, np.ndarray) and a.shape == (n,) and a.dtype == np.float64:
        out = a.tolist()
    else:
        arr = _real_array(a, name, f"({n},)")
        if arr.shape != (n,):
            raise InvalidPoseError(f"{name} has shape {arr.shape}; expected ({n},)")
        out = arr.tolist()
    if not all(map(math.isfinite, out)):
        raise InvalidPoseError(f"{name} has NaN or infinite values: {shorten(out)}")
    return out


def _real_array(a: npt.ArrayLike, name: str, shape: str) -> np.ndarray:
    """``a`` as a float array; complex, non-numeric or ragged input raises InvalidPoseError (no warning)."""
    try:
        arr = np.asarray(a)
    except (TypeError, ValueError) as err:  # ragged nested lists
        raise InvalidPoseError(f"{name} = {shorten(a)} is not an array of numbers; expected shape {shape}") from err
    if arr.dtype.kind == "c":  # refused rather than cast (numpy would warn and drop the imaginary part)
        raise InvalidPoseError(f"{name} = {shorten(a)} has complex values; expected real numbers of shape {shape}")
    if arr.dtype.kind not in "iuf":  # bool, str, object
        raise InvalidPoseError(
            f"{name} = {shorten(a)} is not a numeric array (dtype {arr.dtype}); expected real numbers of shape {shape}"
        )
    return arr.astype(float, copy=False)


def _tau(tau: float, name: str = "tau") -> float:
    """The exponent τ as a finite float, or raise InvalidOptionError."""
    if isinstance(tau, (bool, np.bool_)) or isinstance(tau, (complex, np.complexfloating)):
        raise InvalidOptionError(f"{name} = {tau!r} must be a real number")
    try:
        value = float(tau)
    except (TypeError, ValueError, OverflowError) as err:
        raise InvalidOptionError(f"{name} = {shorten(tau)} is not a finite real number") from err
    if not math.isfinite(value):
        raise InvalidOptionError(f"{name} = {value!r} is not a finite real number")
    return value


def _finite(out: list[float], what: str) -> list[float]:
    """``out`` itself if every entry is finite; else InvalidOptionError naming ``what`` overflowed."""
    if not all(map(math.isfinite, out)):
        raise InvalidOptionError(f"{what} overflows: the result has infinite or NaN entries")
    return out


# ---------------------------------------------------------------------------------------
# Quaternions
# ---------------------------------------------------------------------------------------


def quat_mul(a: npt.ArrayLike, b: npt.ArrayLike) -> np.ndarray:
    r"""Hamilton product of two quaternions.

    .. math::
        a \otimes b = (a_w b_w - \vec a\cdot\vec b,\;
                       a_w \vec b + b_w \vec a + \vec a \times \vec b)

    Args:
        a: quaternion ``(w, x, y, z)``, shape ``(4,)``.
        b: quaternion ``(w, x, y, z)``, shape ``(4,)``.

    Returns:
        The product ``a ⊗ b``, shape ``(4,)``.

    Raises:
        InvalidPoseError: if an input does not have 4 elements, or has complex,
            non-numeric or non-finite values.
    """
    aw, ax, ay, az = _floats(a, 4, "a")
    bw, bx, by, bz = _floats(b, 4, "b")
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q: npt.ArrayLike) -> np.ndarray:
    """Conjugate ``q* = (w, −x, −y, −z)``: the inverse of a unit quaternion.

    Args:
        q: quaternion ``(w, x, y, z)``, shape ``(4,)``.

    Returns:
        The conjugate, shape ``(4,)``.

    Raises:
        InvalidPoseError: if ``q`` does not have 4 elements, or has complex,
            non-numeric or non-finite values.
    """
    w, x, y, z = _floats(q, 4, "q")
    return np.array([w, -x, -y, -z])


def quat_from_matrix(R: npt.ArrayLike) -> np.ndarray:
    """Unit quaternion of a rotation matrix, by Shepperd's largest-diagonal method.

    The square root is taken of the largest of ``4w², 4x², 4y², 4z²`` (from the trace or a
    diagonal element), so the result is accurate for every rotation, including angles near
    π where the trace formula alone fails (S. W. Shepperd, "Quaternion from rotation
    matrix", J. Guidance and Control 1(3), 1978). The result is normalised; the rotation is
    not validated (see :func:`check_transform`).

    Args:
        R: rotation matrix, shape ``(3, 3)`` (a ``(4, 4)`` pose is also accepted: its
            upper-left block is used).

    Returns:
        Unit quaternion ``(w, x, y, z)`` with ``w ≥ 0``, shape ``(4,)``.

    Raises:
        InvalidPoseError: if ``R`` is smaller than 3x3, or has complex, non-numeric or
            non-finite values.
    """
    m = _real_array(R, "R", "(3, 3)")
    if m.ndim != 2 or m.shape[0] < 3 or m.shape[1] < 3:
        raise InvalidPoseError(f"R has shape {m.shape}; expected (3, 3)")
    if not np.isfinite(m[:3, :3]).all():
        raise InvalidPoseError(f"R has NaN or infinite values: {shorten(m[:3, :3])}")
    return np.array(_quat_from_rot(m.tolist()))


def quat_to_matrix(q: npt.ArrayLike) -> np.ndarray:
    """Rotation matrix of a unit quaternion.

    Args:
        q: unit quaternion ``(w, x, y, z)``, shape ``(4,)`` (not renormalised).

    Returns:
        Rotation matrix ``R`` such that ``R u = q ⊗ (0, u) ⊗ q*``, shape ``(3, 3)``.

    Raises:
        InvalidPoseError: if ``q`` does not have 4 elements, or has complex,
            non-numeric or non-finite values.
    """
    return np.array(_rot_rows(*_floats(q, 4, "q")))


def rotation_angle(q: npt.ArrayLike) -> float:
    """Rotation angle of a unit quaternion, ``2·atan2(‖(x, y, z)‖, |w|)``.

    Args:
        q: unit quaternion ``(w, x, y, z)``, shape ``(4,)``; ``q`` and ``−q`` give the same.

    Returns:
        Angle in ``[0, π]`` [rad].

    Raises:
        InvalidPoseError: if ``q`` does not have 4 elements, or has complex,
            non-numeric or non-finite values.
    """
    w, x, y, z = _floats(q, 4, "q")
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), abs(w))


def quat_distance(q1: npt.ArrayLike, q2: npt.ArrayLike) -> float:
    r"""Distance between two rotations given as unit quaternions (report eq. (9)).

    .. math:: \phi(q_1, q_2) = \min\{\lVert q_1 - q_2 \rVert, \lVert q_1 + q_2 \rVert\}

    It is 0 for ``q`` and ``−q`` (the same rotation) and at most ``√2``. Both norms are
    computed from the differences directly, so small distances are accurate (the form
    ``√(2 − 2|q₁·q₂|)`` would lose them to cancellation).

    Args:
        q1: unit quaternion ``(w, x, y, z)``, shape ``(4,)``.
        q2: unit quaternion ``(w, x, y, z)``, shape ``(4,)``.

    Returns:
        The distance φ (dimensionless).

    Raises:
        InvalidPoseError: if an input does not have 4 elements, or has complex,
            non-numeric or non-finite values.
    """
    aw, ax, ay, az = _floats(q1, 4, "q1")
    bw, bx, by, bz = _floats(q2, 4, "q2")
    mw, mx, my, mz = aw - bw, ax - bx, ay - by, az - bz
    pw, px, py, pz = aw + bw, ax + bx, ay + by, az + bz
    minus = mw * mw + mx * mx + my * my + mz * mz  # (products, not ** 2: they overflow to inf, not an error)
    plus = pw * pw + px * px + py * py + pz * pz
    return math.sqrt(min(minus, plus))


# ---------------------------------------------------------------------------------------
# Poses
# ---------------------------------------------------------------------------------------


def check_transform(T: npt.ArrayLike, tol: float = RIGID_TOLERANCE) -> np.ndarray:
    """Validate a 4x4 homogeneous rigid transform and return it as a float array.

    Args:
        T: pose ``[[R, p], [0, 1]]``, shape ``(4, 4)``, position in [m].
        tol: tolerance on ``‖RᵀR − I‖`` (Frobenius norm) and on the bottom row.

    Returns:
        ``T`` as a new float array, shape ``(4, 4)``.

    Raises:
        InvalidPoseError: if ``T`` is not numeric, does not have shape ``(4, 4)``, has NaN or
            infinite entries, its rotation part is not orthonormal within ``tol``, its
            determinant is not +1 (a reflection), or its bottom row is not ``[0, 0, 0, 1]``.
    """
    M = np.array(_real_array(T, "pose", "(4, 4)"), dtype=float)
    if M.shape != (4, 4):
        raise InvalidPoseError(f"pose has shape {M.shape}; expected (4, 4)")
    if not np.isfinite(M).all():
        raise InvalidPoseError(f"pose has NaN or infinite entries:\n{M}")
    (r00, r01, r02, _), (r10, r11, r12, _), (r20, r21, r22, _), bottom = M.tolist()
    bottom_err = max(abs(bottom[0]), abs(bottom[1]), abs(bottom[2]), abs(bottom[3] - 1.0))
    if bottom_err > tol:
        raise InvalidPoseError(f"pose is not a rigid transform: bottom row is {bottom}; expected [0, 0, 0, 1]")
    # ‖RᵀR − I‖_F from the column dot products (float math: ~10x faster than np.linalg here)
    c00 = r00 * r00 + r10 * r10 + r20 * r20 - 1.0
    c11 = r01 * r01 + r11 * r11 + r21 * r21 - 1.0
    c22 = r02 * r02 + r12 * r12 + r22 * r22 - 1.0
    c01 = r00 * r01 + r10 * r11 + r20 * r21
    c02 = r00 * r02 + r10 * r12 + r20 * r22
    c12 = r01 * r02 + r11 * r12 + r21 * r22
    orth_err = math.sqrt(c00 * c00 + c11 * c11 + c22 * c22 + 2.0 * (c01 * c01 + c02 * c02 + c12 * c12))
    if orth_err > tol:
        raise InvalidPoseError(
            f"pose is not a rigid transform: rotation part is not orthonormal (‖RᵀR − I‖ = {orth_err:.3g} > {tol:g})"
        )
    det = r00 * (r11 * r22 - r12 * r21) - r01 * (r10 * r22 - r12 * r20) + r02 * (r10 * r21 - r11 * r20)
    if det < 0.0:
        raise InvalidPoseError(
            f"pose is not a rigid transform: rotation part has det = {det:.6g} (a reflection); expected +1"
        )
    return M


def from_matrix(T: npt.ArrayLike, check: bool = True) -> np.ndarray:
    r"""Unit dual quaternion of a 4x4 pose.

    .. math:: A = r + \epsilon\, \tfrac{1}{2} (0, p) \otimes r

    with ``r`` the unit quaternion of ``R`` (``w ≥ 0``, :func:`quat_from_matrix`).

    Args:
        T: pose ``[[R, p], [0, 1]]``, shape ``(4, 4)``, position in [m].
        check: validate ``T`` with :func:`check_transform` first. Pass ``False`` in a hot
            loop when ``T`` is known to be rigid (e.g. from forward kinematics).

    Returns:
        Unit dual quaternion ``(r, d)``, shape ``(8,)``, with ``r[0] ≥ 0``.

    Raises:
        InvalidPoseError: if ``check`` and ``T`` is not a rigid transform.
    """
    M = check_transform(T) if check else np.asarray(T, dtype=float)
    m = M.tolist()
    w, x, y, z = _quat_from_rot(m)
    return np.array(_dq_from_rp(w, x, y, z, m[0][3], m[1][3], m[2][3]))


def to_matrix(dq: npt.ArrayLike) -> np.ndarray:
    r"""4x4 pose of a unit dual quaternion.

    ``R`` is the rotation of the real part ``r`` and ``p`` the vector part of
    :math:`2\, d \otimes r^*`.

    Args:
        dq: unit dual quaternion ``(r, d)``, shape ``(8,)``.

    Returns:
        Pose ``[[R, p], [0, 1]]``, shape ``(4, 4)``, position in [m].

    Raises:
        InvalidPoseError: if ``dq`` does not have 8 elements, or has complex,
            non-numeric or non-finite values.
    """
    a = _floats(dq, 8, "dq")
    r0, r1, r2 = _rot_rows(a[0], a[1], a[2], a[3])
    px, py, pz = _position(a)
    return np.array([r0 + [px], r1 + [py], r2 + [pz], [0.0, 0.0, 0.0, 1.0]])


def from_pose(p: npt.ArrayLike, q: npt.ArrayLike) -> np.ndarray:
    """Unit dual quaternion of a position and a unit quaternion.

    The quaternion is normalised and its sign is kept (``from_pose(p, −q) = −from_pose(p, q)``,
    the same pose).

    Args:
        p: position, shape ``(3,)``, in [m].
        q: unit quaternion ``(w, x, y, z)``, shape ``(4,)``.

    Returns:
        Unit dual quaternion ``(q, ½ (0, p) ⊗ q)``, shape ``(8,)``.

    Raises:
        InvalidPoseError: if ``p`` or ``q`` has the wrong shape or non-finite values, or if
            ``‖q‖`` differs from 1 by more than 1e-6.
    """
    pa = _real_array(p, "position", "(3,)")
    qa = _real_array(q, "quaternion", "(4,)")
    if pa.shape != (3,):
        raise InvalidPoseError(f"position has shape {pa.shape}; expected (3,)")
    if qa.shape != (4,):
        raise InvalidPoseError(f"quaternion has shape {qa.shape}; expected (4,) (w, x, y, z)")
    px, py, pz = pa.tolist()
    w, x, y, z = qa.tolist()
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (math.isfinite(px + py + pz) and math.isfinite(n)):
        raise InvalidPoseError(f"pose has NaN or infinite entries: p = {pa}, q = {qa}")
    if abs(n - 1.0) > RIGID_TOLERANCE:
        raise InvalidPoseError(f"quaternion {qa.tolist()} is not unit (‖q‖ = {n:.9g})")
    return np.array(_dq_from_rp(w / n, x / n, y / n, z / n, px, py, pz))


def to_pose(dq: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Position and unit quaternion of a unit dual quaternion.

    Args:
        dq: unit dual quaternion ``(r, d)``, shape ``(8,)``.

    Returns:
        ``(p, q)``: position ``2 d ⊗ r*`` (vector part), shape ``(3,)`` in [m], and the
        real part ``q = r`` ``(w, x, y, z)``, shape ``(4,)``, with its sign as stored.

    Raises:
        InvalidPoseError: if ``dq`` does not have 8 elements, or has complex,
            non-numeric or non-finite values.
    """
    a = _floats(dq, 8, "dq")
    return np.array(_position(a)), np.array(a[:4])


def to_gamma(dq: npt.ArrayLike, reference: npt.ArrayLike | None = None) -> np.ndarray:
    """The ``(7,)`` vector ``γ = [p; Q]`` of the report (Section 3.2, algorithm step 4).

    ``Q`` and ``−Q`` are the same rotation, but the report's joint step uses the
    difference ``γ(t+1) − γ(t)``, which is only a small step if both quaternions lie in the
    same hemisphere. Pass the previous quaternion or γ as ``reference``: ``Q`` is negated
    when ``Q · Q_ref < 0``, so that ``‖Q − Q_ref‖ = quat_distance(Q, Q_ref)`` (eq. (9)).

    Args:
        dq: unit dual quaternion ``(r, d)``, shape ``(8,)``.
        reference: optional previous quaternion ``(w, x, y, z)``, shape ``(4,)``, or
            previous ``γ``, shape ``(7,)``. Without it, ``Q`` is the real part of ``dq``
            with its sign as stored.

    Returns:
        ``[px, py, pz, w, x, y, z]``, shape ``(7,)``, position in [m].

    Raises:
        InvalidPoseError: if ``dq`` does not have 8 elements, or has complex,
            non-numeric or non-finite values.
        InvalidPoseError: if ``reference`` has neither 4 nor 7 elements.
    """
    a = _floats(dq, 8, "dq")
    px, py, pz = _position(a)
    w, x, y, z = a[:4]
    if reference is not None:
        ref = _real_array(reference, "reference", "(4,) or (7,)")
        if ref.shape == (7,):
            ref = ref[3:]
        elif ref.shape != (4,):
            raise InvalidPoseError(f"reference has shape {ref.shape}; expected (4,) quaternion or (7,) gamma")
        rw, rx, ry, rz = ref.tolist()
        if w * rw + x * rx + y * ry + z * rz < 0.0:
            w, x, y, z = -w, -x, -y, -z
    return np.array([px, py, pz, w, x, y, z])


# ---------------------------------------------------------------------------------------
# Dual quaternion algebra
# ---------------------------------------------------------------------------------------


def mul(a: npt.ArrayLike, b: npt.ArrayLike) -> np.ndarray:
    r"""Dual quaternion product, the composition of poses: ``to_matrix(mul(a, b)) = Ta Tb``.

    .. math:: (a_r + \epsilon a_d)(b_r + \epsilon b_d)
              = a_r b_r + \epsilon (a_r b_d + a_d b_r)

    Args:
        a: dual quaternion, shape ``(8,)``.
        b: dual quaternion, shape ``(8,)``.

    Returns:
        The product ``a ⊗ b``, shape ``(8,)``.

    Raises:
        InvalidPoseError: if an input does not have 8 elements, or has complex,
            non-numeric or non-finite values.
    """
    return np.array(_dq_mul(_floats(a, 8, "a"), _floats(b, 8, "b")))


def conj(a: npt.ArrayLike) -> np.ndarray:
    r"""Quaternion conjugate of both parts, :math:`a^* = a_r^* + \epsilon a_d^*`.

    For a unit dual quaternion this is the inverse: ``to_matrix(conj(a)) = Ta⁻¹``.

    Args:
        a: dual quaternion, shape ``(8,)``.

    Returns:
        The conjugate, shape ``(8,)``.

    Raises:
        InvalidPoseError: if ``a`` does not have 8 elements, or has complex,
            non-numeric or non-finite values.
    """
    rw, rx, ry, rz, dw, dx, dy, dz = _floats(a, 8, "a")
    return np.array([rw, -rx, -ry, -rz, dw, -dx, -dy, -dz])


def log(dq: npt.ArrayLike) -> np.ndarray:
    r"""Twist ``ξ = [v; ω]`` with ``to_matrix(dq) = expm([[ω^, v], [0, 0]])``.

    This is Pinocchio's ``pin.log6`` convention (``pin.exp6`` is the matrix exponential of
    the twist matrix, linear part first). With the half twist as a pure dual quaternion,
    ``dq = exp(½ ((0, ω) + ε (0, v)))``; the real part gives ``ω = θ·axis`` and the dual
    part is solved for ``v`` from the derivative of the quaternion exponential (dual-number
    rule ``f(x + εy) = f(x) + ε f'(x) y``):

    .. math::
        d_w = -\operatorname{sinc}\varphi\,(a\cdot b), \quad
        \vec d = \operatorname{sinc}\varphi\, b
                 + \frac{\cos\varphi - \operatorname{sinc}\varphi}{\varphi^2} (a\cdot b)\, a,

    with ``a = ω/2``, ``b = v/2``, ``φ = ‖a‖ = θ/2`` (Kavan et al. 2006, Section 3). There is
    no singularity: the short way (``w ≥ 0``) keeps ``φ ≤ π/2`` and small angles use the
    Taylor series of the coefficients. At exactly ``θ = π`` both ``±ω`` are valid logs.

    Args:
        dq: unit dual quaternion ``(r, d)``, shape ``(8,)``; ``dq`` and ``−dq`` give the same.

    Returns:
        Twist ``[v; ω]``, shape ``(6,)``: ``v`` in [m], ``ω`` in [rad] with ``‖ω‖ ≤ π``.

    Raises:
        InvalidPoseError: if ``dq`` does not have 8 elements, or has complex,
            non-numeric or non-finite values.
    """
    ax, ay, az, bx, by, bz = _log_half(_floats(dq, 8, "dq"))
    return np.array([2.0 * bx, 2.0 * by, 2.0 * bz, 2.0 * ax, 2.0 * ay, 2.0 * az])


def exp(twist: npt.ArrayLike) -> np.ndarray:
    r"""Unit dual quaternion of ``expm([[ω^, v], [0, 0]])`` for a twist ``[v; ω]``.

    The inverse of :func:`log`; same convention as ``pin.exp6``. With ``a = ω/2``,
    ``b = v/2`` and ``φ = ‖a‖``:

    .. math::
        \exp((0, a) + \epsilon (0, b)) = (\cos\varphi, \operatorname{sinc}\varphi\, a)
        + \epsilon \Bigl(-\operatorname{sinc}\varphi\, (a\cdot b),\;
        \operatorname{sinc}\varphi\, b
        + \frac{\cos\varphi - \operatorname{sinc}\varphi}{\varphi^2} (a\cdot b)\, a\Bigr).

    Args:
        twist: ``[v; ω]``, shape ``(6,)``: ``v`` in [m], ``ω`` in [rad] (any norm).

    Returns:
        Unit dual quaternion, shape ``(8,)``.

    Raises:
        InvalidPoseError: if ``twist`` does not have 6 elements, or has complex,
            non-numeric or non-finite values.
        InvalidOptionError: if the result overflows (a twist near the float range).
    """
    vx, vy, vz, wx, wy, wz = _floats(twist, 6, "twist")
    if not math.isfinite(math.hypot(wx, wy, wz)):  # a rotation too large to take its sine
        raise InvalidPoseError(f"twist {shorten([vx, vy, vz, wx, wy, wz])} has a rotation too large to exponentiate")
    return np.array(_finite(_exp_half(0.5 * wx, 0.5 * wy, 0.5 * wz, 0.5 * vx, 0.5 * vy, 0.5 * vz), "exp(twist)"))


def power(a: npt.ArrayLike, tau: float) -> np.ndarray:
    r"""Power ``a^τ`` of a unit dual quaternion, the screw motion scaled by τ.

    .. math:: a^\tau = \exp(\tau \log a)

    equivalently, with the screw parameters (angle θ, pitch translation d, axis l, moment m)
    of ``a``: ``θ → τθ`` and ``d → τd`` (Kavan et al. 2006, Section 3.2). The short way is
    taken: if ``a``'s real part has ``w < 0``, ``−a`` (the same pose) is used, so the
    rotation angle scaled is in ``[0, π]``. Exact to round-off for the identity and pure
    translations (``power`` of a translation by ``p`` is the translation by ``τp``), for
    tiny rotations (series expansions, no division by ``sin(θ/2)``) and for angles near π.

    Args:
        a: unit dual quaternion, shape ``(8,)`` (not renormalised).
        tau: exponent (dimensionless); any real, ``[0, 1]`` for interpolation.

    Returns:
        Unit dual quaternion ``a^τ``, shape ``(8,)``; ``τ = 0`` gives exactly the identity.

    Raises:
        InvalidPoseError: if ``a`` does not have 8 elements, or has complex,
            non-numeric or non-finite values.
        InvalidOptionError: if ``tau`` is not a finite real number, or so large that
            ``τ·log a`` overflows.
    """
    return np.array(_finite(_power(_floats(a, 8, "a"), _tau(tau)), f"power(a, tau = {tau!r})"))


def sclerp(a: npt.ArrayLike, b: npt.ArrayLike, tau: float) -> np.ndarray:
    r"""Screw linear interpolation (ScLERP) between two poses (report eq. (1)).

    .. math:: C(\tau) = A \otimes (A^* \otimes B)^\tau

    (Kavan et al. 2006, Section 3.3). ``C(0) = A`` exactly and ``C(1) = ±B`` (the same pose
    as ``B``). The path is the screw motion from ``A`` to ``B`` with constant twist; as a
    matrix it equals ``Ta · expm(τ · log(Ta⁻¹ Tb))``. Double cover: ``B`` and ``−B`` give the
    same result, along the shorter screw (rotation angle ≤ π), because :func:`power` takes
    the short way of ``A* ⊗ B`` (its real part is ``A_r · B_r``).

    Args:
        a: start pose as a unit dual quaternion, shape ``(8,)``.
        b: end pose as a unit dual quaternion, shape ``(8,)``.
        tau: interpolation parameter (dimensionless); ``[0, 1]`` between the poses,
            any real extrapolates along the same screw.

    Returns:
        Unit dual quaternion ``C(τ)``, shape ``(8,)``, in the hemisphere continuous with
        ``a``.

    Raises:
        InvalidPoseError: if an input does not have 8 elements, or has complex,
            non-numeric or non-finite values.
        InvalidOptionError: if ``tau`` is not a finite real number, or so large that the
            power overflows.
    """
    fa = _floats(a, 8, "a")
    fb = _floats(b, 8, "b")
    rw, rx, ry, rz, dw, dx, dy, dz = fa
    a_conj = [rw, -rx, -ry, -rz, dw, -dx, -dy, -dz]
    return np.array(_finite(_dq_mul(fa, _power(_dq_mul(a_conj, fb), _tau(tau))), f"sclerp(a, b, tau = {tau!r})"))
