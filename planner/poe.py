r"""Product-of-exponentials (POE) kinematics, written out by hand, and a POE twin of :class:`Robot`.

This is the textbook model the report computes with (Section 4 and the Appendix:
``manipdkin(gst0, w, q_axis, Joint_Type, Theta)`` for the forward kinematics and
``SpatialmanipJac(...)`` for the spatial Jacobian), side by side with the URDF-driven
Pinocchio kinematics of :class:`planner.robot.Robot`.

Conventions (Murray, Li, Sastry, *A Mathematical Introduction to Robotic Manipulation*,
1994, "MLS" below — the report's conventions):

* A **twist** is a (6,) array ``ξ = [v; ω]``, linear part first (Pinocchio's order, and the
  order of :func:`Robot.jacobian`'s rows), expressed in the base frame at the reference
  configuration θ = 0.

  - revolute (and continuous) joint with unit axis ω through the point q:
    ``ξ = [−ω × q; ω]`` (MLS eq. 3.4);
  - prismatic joint sliding along the unit direction v: ``ξ = [v; 0]`` (MLS eq. 3.5).

  A twist given directly may have ``|ω| ≠ 1``; then ``exp(ξ̂θ)`` is exactly the matrix
  exponential of ``ξ̂θ`` (the joint turns by ``|ω|θ`` rad).
* ``gst0`` (the report's ``gst0``, MLS ``g_st(0)``) is the (4, 4) pose of the tool frame in the
  base frame at θ = 0.
* Forward kinematics (MLS eq. 3.3):

  .. math:: g_{st}(θ) = e^{\hat ξ_1 θ_1} e^{\hat ξ_2 θ_2} \cdots e^{\hat ξ_n θ_n}\, g_{st}(0)

  with the exponential of a unit-ω twist in closed form (Rodrigues' formula, MLS eq. 2.14
  and Prop. 2.8 / eq. 2.36):

  .. math::

     e^{\hat ξ θ} = \begin{bmatrix} e^{\hat ω θ} & (I − e^{\hat ω θ})(ω × v) + ω ω^T v θ \\
                    0 & 1\end{bmatrix},\qquad
     e^{\hat ω θ} = I + \hat ω \sin θ + \hat ω^2 (1 − \cos θ)

  and ``e^{ξ̂θ} = [[I, vθ], [0, 1]]`` for a prismatic twist (ω = 0).
* Spatial Jacobian (MLS eq. 3.54), (6, n), rows [v; ω], base frame:

  .. math:: J^s(θ) = [ξ_1, ξ_2', …, ξ_n'],\quad
            ξ_i' = \mathrm{Ad}_{e^{\hat ξ_1 θ_1} \cdots e^{\hat ξ_{i−1} θ_{i−1}}}\, ξ_i

  so that the spatial velocity ``V^s = (ġ g⁻¹)^∨ = J^s θ̇`` (v = ṗ − ω × p).
* Body Jacobian (MLS eq. 3.55): ``J^b(θ) = Ad_{g_st(θ)⁻¹} J^s(θ)``, so
  ``V^b = (g⁻¹ ġ)^∨ = J^b θ̇`` (tool frame).
* The adjoint of ``g = (R, p)`` for [v; ω] twists is ``Ad_g = [[R, p̂R], [0, R]]`` (MLS eq. 2.58,
  with the rows in [v; ω] order).

Units: metres and radians (metres for prismatic joint coordinates).

The free functions (:func:`forward_kinematics`, :func:`spatial_jacobian`,
:func:`body_jacobian`) take the twists each call; :class:`PoeRobot` precomputes everything
that does not depend on θ and offers the same kinematics interface as :class:`Robot`
(``fk``, ``jacobian``, ``fk_jacobian``, limits, joint names, ...), so the planner runs on
either backend. :meth:`PoeRobot.from_robot` extracts the POE twin of any :class:`Robot`,
and :func:`report_baxter` builds the report's Baxter model.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from planner.dualquat import check_transform
from planner.errors import InvalidConfigurationError, InvalidPoseError, RobotError
from planner.robot import JointSpace, tip_jacobian

if TYPE_CHECKING:  # pragma: no cover
    from planner.robot import Robot

logger = logging.getLogger(__name__)

__all__ = [
    "JOINT_TYPES",
    "REPORT_BAXTER_AXES",
    "REPORT_BAXTER_AXIS_1_AS_PRINTED",
    "BAXTER_LEFT_JOINTS",
    "PoeRobot",
    "adjoint",
    "body_jacobian",
    "exp_twist",
    "forward_kinematics",
    "hat",
    "joint_twist",
    "joint_twists",
    "report_baxter",
    "spatial_jacobian",
    "urdf_joint_axes",
]

#: Joint types a POE model accepts; ``"continuous"`` is a revolute joint without limits.
JOINT_TYPES: tuple[str, ...] = ("revolute", "continuous", "prismatic")

#: An axis (or ω of a twist) shorter than this is zero.
ZERO_AXIS = 1e-12

_S = 1.0 / math.sqrt(2.0)
#: The report's Baxter (left arm) axes ω₁…ω₇, base frame, θ = 0 (report Section 4), with the
#: extraction slip of ω₁ corrected to [0, 0, 1] (with it, FK(π/3) gives the report's printed rotation;
#: ``tests/test_poe.py``). Shape (7, 3).
REPORT_BAXTER_AXES: np.ndarray = np.array(
    [[0.0, 0.0, 1.0], [-_S, _S, 0.0], [_S, _S, 0.0], [-_S, _S, 0.0], [_S, _S, 0.0], [-_S, _S, 0.0], [_S, _S, 0.0]]
)
REPORT_BAXTER_AXES.setflags(write=False)
#: ω₁ as the report's text prints it (an extraction slip; it does not reproduce the report's FK).
REPORT_BAXTER_AXIS_1_AS_PRINTED: tuple[float, float, float] = (1.0, 0.0, 0.0)
#: Joint names of Baxter's left arm, base to tip (the report's S0, S1, E0, E1, W0, W1, W2).
BAXTER_LEFT_JOINTS: tuple[str, ...] = ("left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2")

_BOTTOM = np.array([0.0, 0.0, 0.0, 1.0])
#: hat(p).reshape(9) = p @ _HAT (a linear map; hat(p) = [[0, −z, y], [z, 0, −x], [−y, x, 0]]).
_HAT = np.zeros((3, 9))
_HAT[2, 1], _HAT[1, 2], _HAT[2, 3], _HAT[0, 5], _HAT[1, 6], _HAT[0, 7] = -1.0, 1.0, 1.0, -1.0, -1.0, 1.0


# ---------------------------------------------------------------------------- small helpers
def hat(w: npt.ArrayLike) -> np.ndarray:
    """Skew-symmetric matrix ŵ (3, 3) of a 3-vector, ``ŵ u = w × u`` (MLS eq. 2.4)."""
    x, y, z = _vector(w, 3, "vector")
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def adjoint(T: npt.ArrayLike) -> np.ndarray:
    """Adjoint ``Ad_g`` (6, 6) of a pose g = (R, p) acting on [v; ω] twists.

    ``Ad_g = [[R, p̂R], [0, R]]`` (MLS eq. 2.58, rows reordered to [v; ω]); it maps a twist in
    the frame of g to the same twist in the frame g is expressed in.

    Args:
        T: (4, 4) homogeneous matrix (metres).
    """
    T = _pose(T, "T")
    R, p = T[:3, :3], T[:3, 3]
    ad = np.zeros((6, 6))
    ad[:3, :3] = R
    ad[3:, 3:] = R
    ad[:3, 3:] = hat(p) @ R
    return ad


def _vector(x: npt.ArrayLike, n: int, what: str) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as err:
        raise RobotError(f"{what} {x!r} is not a list of {n} numbers") from err
    if arr.shape != (n,):
        raise RobotError(f"{what} {x!r} has shape {arr.shape}; expected ({n},)")
    if not np.all(np.isfinite(arr)):
        raise RobotError(f"{what} {arr.tolist()} has non-finite values")
    return arr


def _pose(T: npt.ArrayLike, what: str) -> np.ndarray:
    """``T`` checked as a rigid transform (:func:`planner.dualquat.check_transform`), as a RobotError."""
    try:
        return check_transform(T)
    except InvalidPoseError as err:
        raise RobotError(f"{what} is not a rigid transform: {err}") from err


def _joint_type(jtype: object, i: int) -> str:
    if not isinstance(jtype, str) or jtype.lower() not in JOINT_TYPES:
        raise RobotError(f"joint {i} has unknown type {jtype!r}; valid types are: {', '.join(JOINT_TYPES)}")
    return jtype.lower()


# ---------------------------------------------------------------------------- twists
def joint_twist(axis: npt.ArrayLike, point: npt.ArrayLike | None = None, joint_type: str = "revolute") -> np.ndarray:
    """Twist ξ = [v; ω] (6,) of one joint from its axis and a point on it (MLS eqs. 3.4, 3.5).

    Args:
        axis: (3,) axis direction in the base frame at θ = 0; normalised here, so the joint
            coordinate is in rad (revolute) or m (prismatic) whatever the axis length.
        point: (3,) a point on the axis, base frame, metres; needed for revolute and continuous
            joints, ignored for prismatic ones (may be None).
        joint_type: one of :data:`JOINT_TYPES`.

    Returns:
        ``[−ω × q; ω]`` for a revolute joint, ``[v; 0]`` for a prismatic one.

    Raises:
        RobotError: zero or non-finite axis, missing point, unknown joint type.
    """
    jtype = _joint_type(joint_type, 0)
    a = _vector(axis, 3, "axis")
    norm = float(np.linalg.norm(a))
    if norm < ZERO_AXIS:
        raise RobotError(f"axis {a.tolist()} is zero; a joint axis needs a direction")
    a = a / norm
    if jtype == "prismatic":
        return np.concatenate([a, np.zeros(3)])
    if point is None:
        raise RobotError(f"a {jtype} joint needs a point on its axis (got point=None)")
    q = _vector(point, 3, "point")
    return np.concatenate([-np.cross(a, q), a])


def joint_twists(
    axes: npt.ArrayLike, points: Sequence[npt.ArrayLike | None] | npt.ArrayLike | None, joint_types: Sequence[str]
) -> np.ndarray:
    """Twists (n, 6) of n joints from axes ω (n, 3), points q (n, 3) and joint types (n,).

    This is the input of the report's ``manipdkin(gst0, w, q_axis, Joint_Type, Theta)``
    turned into twists, one per row; see :func:`joint_twist`.

    Args:
        axes: (n, 3) axis directions, base frame, θ = 0.
        points: (n, 3) points on the axes (metres), or a sequence with None for prismatic
            joints; None when every joint is prismatic.
        joint_types: n entries of :data:`JOINT_TYPES`.

    Raises:
        RobotError: mismatched lengths, a zero axis, an unknown joint type.
    """
    types = list(joint_types) if not isinstance(joint_types, str) else [joint_types]
    try:
        ax = np.asarray(axes, dtype=float)
    except (TypeError, ValueError) as err:
        raise RobotError(f"axes {axes!r} are not an (n, 3) array of numbers") from err
    if ax.ndim != 2 or ax.shape[1] != 3:
        raise RobotError(f"axes have shape {ax.shape}; expected (n, 3)")
    pts = [None] * len(types) if points is None else list(points)
    if not (len(ax) == len(pts) == len(types)):
        raise RobotError(
            f"mismatched lengths: {len(ax)} axes, {len(pts)} points and {len(types)} joint types; "
            "give one of each per joint"
        )
    if not types:
        raise RobotError("a POE model needs at least one joint (got 0 axes)")
    rows = []
    for i, (a, q, t) in enumerate(zip(ax, pts, types, strict=True)):
        _joint_type(t, i)
        try:
            rows.append(joint_twist(a, q, t))
        except RobotError as err:
            raise RobotError(f"joint {i}: {err}") from err
    return np.array(rows)


# ---------------------------------------------------------------------------- precomputed screws
class _Screws:
    """Everything about n joint twists that does not depend on θ, for fast POE evaluation.

    For joint i with ``ξ_i = s_i ξ̂_i`` (s the norm of ω, or 1 for a prismatic joint) and
    ``θ'_i = s_i θ_i``, the exponential is, with K = hat(ω̂), a = ω̂ × v̂, b = ω̂ ω̂ᵀ v̂
    (revolute) or K = 0, a = 0, b = v (prismatic):

        R = I + sin θ' K + (1 − cos θ') K²,   p = −sin θ' K a − (1 − cos θ') K² a + b θ'

    which is MLS eq. 2.36 with (I − R) a expanded. Stacked as 3x4 blocks:
    ``[R | p] = M0 + sin θ' M1 + (1 − cos θ') M2 + θ' M3``.
    """

    def __init__(self, twists: npt.ArrayLike, joint_types: Sequence[str] | None = None) -> None:
        try:
            tw = np.array(twists, dtype=float)
        except (TypeError, ValueError) as err:
            raise RobotError(f"twists {twists!r} are not an (n, 6) array of numbers") from err
        if tw.ndim == 1 and tw.shape == (6,):
            tw = tw[None, :]
        if tw.ndim != 2 or tw.shape[1] != 6:
            raise RobotError(f"twists have shape {tw.shape}; expected (n, 6), one [v; ω] row per joint")
        n = len(tw)
        if n == 0:
            raise RobotError("a POE model needs at least one joint (got 0 twists)")
        if not np.all(np.isfinite(tw)):
            raise RobotError(f"twists have non-finite values: {tw.tolist()}")
        v, w = tw[:, :3], tw[:, 3:]
        wn = np.linalg.norm(w, axis=1)
        vn = np.linalg.norm(v, axis=1)
        rev = wn >= ZERO_AXIS
        for i in range(n):
            if not rev[i] and vn[i] < ZERO_AXIS:
                raise RobotError(f"twist {i} {tw[i].tolist()} is zero; a joint needs an axis")
        if joint_types is None:
            types = ["revolute" if r else "prismatic" for r in rev]
        else:
            types = [joint_types] if isinstance(joint_types, str) else list(joint_types)
            if len(types) != n:
                raise RobotError(
                    f"mismatched lengths: {n} twists and {len(types)} joint types; give one type per joint"
                )
            types = [_joint_type(t, i) for i, t in enumerate(types)]
            for i, (t, r) in enumerate(zip(types, rev, strict=True)):
                if t == "prismatic" and r:
                    raise RobotError(
                        f"joint {i} is prismatic but its twist {tw[i].tolist()} has ω ≠ 0; a prismatic twist is [v; 0]"
                    )
                if t != "prismatic" and not r:
                    raise RobotError(
                        f"joint {i} is {t} but its twist {tw[i].tolist()} has ω = 0; a revolute twist needs an axis ω"
                    )
        scale = np.where(rev, wn, 1.0)
        wu = w / scale[:, None]
        vu = v / scale[:, None]
        K = np.zeros((n, 3, 3))
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -wu[:, 2], wu[:, 1], -wu[:, 0]
        K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = wu[:, 2], -wu[:, 1], wu[:, 0]
        K2 = K @ K
        a = np.cross(wu, vu)
        b = np.where(rev[:, None], wu * np.sum(wu * vu, axis=1)[:, None], vu)
        self.n = n
        self.twists = tw
        self.revolute = rev
        self.joint_types = tuple(types)
        self.scale = scale
        self.v = v.copy()
        self.w = w.copy()
        M0 = np.zeros((n, 3, 4))
        M0[:, :, :3] = np.eye(3)
        M1 = np.concatenate([K, -(K @ a[:, :, None])], axis=2)
        M2 = np.concatenate([K2, -(K2 @ a[:, :, None])], axis=2)
        M3 = np.zeros((n, 3, 4))
        M3[:, :, 3] = b
        self.M = np.stack([M0, M1, M2, M3], axis=1).reshape(n, 4, 12)  # [R | p] = c @ M, c = (1, s, 1 − c, θ')
        self.VW = np.stack([v, w], axis=2)[1:].copy()  # (n − 1, 3, 2): columns v and ω of joints 2…n

    def exps(self, theta: np.ndarray) -> np.ndarray:
        """The n exponentials ``e^{ξ̂_i θ_i}`` as (n, 4, 4)."""
        n = self.n
        th = self.scale * theta
        c = np.empty((n, 1, 4))
        c[:, 0, 0] = 1.0
        c[:, 0, 1] = np.sin(th)
        c[:, 0, 2] = 1.0 - np.cos(th)
        c[:, 0, 3] = th
        E = np.empty((n, 4, 4))
        E[:, 3] = _BOTTOM
        E[:, :3] = (c @ self.M).reshape(n, 3, 4)
        return E

    def prefixes(self, theta: np.ndarray) -> list[np.ndarray]:
        """``G[i] = e^{ξ̂_1θ_1}…e^{ξ̂_{i+1}θ_{i+1}}`` for i = 0…n−1, each (4, 4); ``G[-1]`` is the full product."""
        E = list(self.exps(theta))
        acc = E[0]
        G = [acc]
        for e in E[1:]:  # bounded: n − 1 joints
            acc = acc @ e
            G.append(acc)
        return G

    def jacobian_from_prefixes(self, G: list[np.ndarray]) -> np.ndarray:
        """Spatial Jacobian (6, n) from the prefix products: column i = Ad_{G[i−1]} ξ_i, column 0 = ξ_1."""
        n = self.n
        J = np.empty((6, n))
        J[:, 0] = self.twists[0]
        if n == 1:
            return J
        P = np.array(G[:-1])  # (n − 1, 4, 4)
        RVW = P[:, :3, :3] @ self.VW  # R v and R ω of joints 2…n
        wp = RVW[:, :, 1]
        phat = (P[:, :3, 3] @ _HAT).reshape(n - 1, 3, 3)  # p̂ of each prefix
        J[:3, 1:] = (RVW[:, :, 0] + (phat @ wp[:, :, None])[:, :, 0]).T  # v' = R v + p × (R ω)
        J[3:, 1:] = wp.T
        return J


def _theta(theta: npt.ArrayLike, n: int) -> np.ndarray:
    try:
        arr = np.asarray(theta, dtype=float)
    except (TypeError, ValueError) as err:
        raise InvalidConfigurationError(f"joint values {theta!r} are not a list of numbers") from err
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.shape != (n,):
        raise InvalidConfigurationError(f"joint values have shape {arr.shape}; expected ({n},), one per twist")
    if not np.all(np.isfinite(arr)):
        raise InvalidConfigurationError(f"joint values {arr.tolist()} have non-finite values")
    return arr


# ---------------------------------------------------------------------------- free functions
def exp_twist(xi: npt.ArrayLike, theta: float) -> np.ndarray:
    """``exp(ξ̂ θ)`` (4, 4) of one twist ξ = [v; ω] (MLS Prop. 2.8, eq. 2.36; Rodrigues eq. 2.14).

    Args:
        xi: (6,) twist [v; ω]; ω may be zero (a pure translation) or of any length.
        theta: joint value (rad for ω ≠ 0 of unit length, m for ω = 0).
    """
    return _Screws(xi).exps(_theta(theta, 1))[0]


def forward_kinematics(
    gst0: npt.ArrayLike, twists: npt.ArrayLike, theta: npt.ArrayLike, joint_types: Sequence[str] | None = None
) -> np.ndarray:
    r"""POE forward kinematics ``g_st(θ) = e^{ξ̂_1θ_1} ⋯ e^{ξ̂_nθ_n} g_st(0)`` (MLS eq. 3.3).

    The report's ``manipdkin(gst0, w, q_axis, Joint_Type, Theta)``, with the axes, points and
    types turned into twists by :func:`joint_twists`.

    Args:
        gst0: (4, 4) tool pose in the base frame at θ = 0.
        twists: (n, 6) joint twists [v; ω], base frame, θ = 0.
        theta: (n,) joint values, rad or m.
        joint_types: optional n entries of :data:`JOINT_TYPES`, checked against the twists.

    Returns:
        (4, 4) tool pose in the base frame.
    """
    s = _Screws(twists, joint_types)
    g0 = _pose(gst0, "gst0")
    return s.prefixes(_theta(theta, s.n))[-1] @ g0


def spatial_jacobian(
    twists: npt.ArrayLike, theta: npt.ArrayLike, joint_types: Sequence[str] | None = None
) -> np.ndarray:
    """POE spatial Jacobian (6, n), rows [v; ω], base frame (MLS eq. 3.54; the report's ``SpatialmanipJac``).

    Column i is ``Ad_{e^{ξ̂_1θ_1}⋯e^{ξ̂_{i−1}θ_{i−1}}} ξ_i``: the twist of joint i in the current
    configuration. ``V^s = J^s(θ) θ̇`` with V^s = (ġ g⁻¹)^∨.

    Args:
        twists: (n, 6) joint twists [v; ω] at θ = 0.
        theta: (n,) joint values.
        joint_types: optional n entries of :data:`JOINT_TYPES`, checked against the twists.
    """
    s = _Screws(twists, joint_types)
    return s.jacobian_from_prefixes(s.prefixes(_theta(theta, s.n)))


def body_jacobian(
    gst0: npt.ArrayLike, twists: npt.ArrayLike, theta: npt.ArrayLike, joint_types: Sequence[str] | None = None
) -> np.ndarray:
    """POE body Jacobian (6, n), rows [v; ω], tool frame (MLS eq. 3.55): ``Ad_{g_st(θ)⁻¹} J^s(θ)``.

    ``V^b = J^b(θ) θ̇`` with V^b = (g⁻¹ ġ)^∨.

    Args:
        gst0: (4, 4) tool pose at θ = 0.
        twists: (n, 6) joint twists [v; ω] at θ = 0.
        theta: (n,) joint values.
        joint_types: optional n entries of :data:`JOINT_TYPES`, checked against the twists.
    """
    s = _Screws(twists, joint_types)
    G = s.prefixes(_theta(theta, s.n))
    T = G[-1] @ _pose(gst0, "gst0")
    return _to_body(T, s.jacobian_from_prefixes(G))


def _to_body(T: np.ndarray, Js: np.ndarray) -> np.ndarray:
    """``Ad_{T⁻¹} Js``: v_b = Rᵀ(v_s − p × ω_s), ω_b = Rᵀ ω_s."""
    R, p = T[:3, :3], T[:3, 3]
    ws = Js[3:]
    vs = Js[:3] - np.cross(p, ws, axis=0)
    return np.vstack([R.T @ vs, R.T @ ws])


# ---------------------------------------------------------------------------- URDF axes
def urdf_joint_axes(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """Axes and origins of a :class:`Robot`'s planned joints, read from its URDF file (yourdfpy).

    A second, Pinocchio-free extraction of the screws: compose the URDF joint origins from the
    robot's base link down to each planned joint, at θ = 0 (locked joints on the way at their
    locked values), and express each joint's ``<axis>`` in the base frame.

    Args:
        robot: the robot (its ``urdf_path``, ``base``, ``joint_names`` and ``locked`` are used).

    Returns:
        ``(axes, points)``: unit axes (n, 3) and joint origins (n, 3, metres), base frame.
    """
    import yourdfpy

    try:
        urdf = yourdfpy.URDF.load(
            str(robot.urdf_path), load_meshes=False, build_scene_graph=False, load_collision_meshes=False
        )
    except Exception as err:  # yourdfpy/lxml raise many kinds
        raise RobotError(f"cannot read URDF {str(robot.urdf_path)!r}: {err}") from err
    parent_joint = {j.child: j for j in urdf.robot.joints}
    by_name = {j.name: j for j in urdf.robot.joints}
    locked = dict(getattr(robot, "locked", {}) or {})

    def joint_motion(joint, value: float) -> np.ndarray:
        M = np.eye(4)
        if joint.type in ("revolute", "continuous", "prismatic") and value != 0.0:
            axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), dtype=float)
            axis = axis / np.linalg.norm(axis)
            if joint.type == "prismatic":
                M[:3, 3] = axis * value
            else:
                K = hat(axis)
                M[:3, :3] = np.eye(3) + math.sin(value) * K + (1.0 - math.cos(value)) * (K @ K)
        return M

    def pose_of_link(link: str) -> np.ndarray:
        chain = []
        while link != robot.base:  # bounded by the number of joints
            joint = parent_joint.get(link)
            if joint is None or len(chain) > len(urdf.robot.joints):
                raise RobotError(f"link {link!r} is not below the base link {robot.base!r}")
            chain.append(joint)
            link = joint.parent
        T = np.eye(4)
        for joint in reversed(chain):
            origin = joint.origin if joint.origin is not None else np.eye(4)
            T = T @ origin @ joint_motion(joint, float(locked.get(joint.name, 0.0)))
        return T

    axes, points = [], []
    for name in robot.joint_names:
        joint = by_name.get(name)
        if joint is None:
            raise RobotError(f"joint {name!r} is not in URDF {str(robot.urdf_path)!r}")
        origin = joint.origin if joint.origin is not None else np.eye(4)
        T = pose_of_link(joint.parent) @ origin
        axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), dtype=float)
        axis = T[:3, :3] @ (axis / np.linalg.norm(axis))
        axes.append(axis)
        points.append(T[:3, 3].copy())
    return np.array(axes), np.array(points)


# ---------------------------------------------------------------------------- the POE robot
class PoeRobot(JointSpace):
    """A serial chain with hand-coded POE kinematics and the kinematics interface of :class:`Robot`.

    ``fk``, ``jacobian``, ``fk_jacobian``, ``check_configuration``, ``neutral``,
    ``random_configuration``, ``within_limits``, ``joint_names``, ``joint_types``, ``lower``,
    ``upper``, ``n``/``nq`` behave as :class:`Robot`'s, so :func:`planner.plan.plan` runs on
    either one. Build it from twists (the constructor), from axes and points
    (:meth:`from_axes`), or as the twin of a :class:`Robot` (:meth:`from_robot`).

    Attributes:
        name: a short name.
        twists: (n, 6) joint twists [v; ω], base frame, θ = 0 (read-only).
        gst0: (4, 4) tool pose at θ = 0, base frame (read-only).
        joint_names, joint_types: n names and n types (:data:`JOINT_TYPES`).
        lower, upper: (n,) joint limits, rad or m (±inf when unlimited), read-only.
        base, tip: frame names (informative).
        source: the :class:`Robot` this model was extracted from, or None (replay draws it).
    """

    def __init__(
        self,
        twists: npt.ArrayLike,
        gst0: npt.ArrayLike,
        joint_types: Sequence[str] | None = None,
        *,
        joint_names: Sequence[str] | None = None,
        lower: npt.ArrayLike | None = None,
        upper: npt.ArrayLike | None = None,
        name: str = "poe",
        base: str = "base",
        tip: str = "tool",
        source: Robot | None = None,
    ) -> None:
        """Build the model.

        Args:
            twists: (n, 6) joint twists [v; ω] in the base frame at θ = 0.
            gst0: (4, 4) tool pose in the base frame at θ = 0.
            joint_types: n entries of :data:`JOINT_TYPES`; default inferred from the twists
                (ω = 0: prismatic, else revolute).
            joint_names: n names; default ``joint1 … jointn``.
            lower: (n,) lower limits, rad or m; default −inf.
            upper: (n,) upper limits, rad or m; default +inf.
            name: a short name.
            base: the base frame's name (label only).
            tip: the tool frame's name (label only).
            source: the Robot this model stands for, if any.

        Raises:
            RobotError: bad shapes, mismatched lengths, zero twists, unknown or inconsistent
                joint types, a gst0 that is not a rigid transform, lower > upper.
        """
        self._screws = _Screws(twists, joint_types)
        n = self._screws.n
        self.n = n
        self.twists = self._screws.twists.copy()
        self.twists.setflags(write=False)
        self.gst0 = _pose(gst0, "gst0").copy()
        self.gst0.setflags(write=False)
        self.joint_types = self._screws.joint_types
        names = tuple(f"joint{i + 1}" for i in range(n)) if joint_names is None else tuple(joint_names)
        if len(names) != n:
            raise RobotError(f"mismatched lengths: {n} twists and {len(names)} joint names")
        if len(set(names)) != n:
            raise RobotError(f"joint names {list(names)} name a joint twice")
        self.joint_names = names
        self.lower = self._limit(lower, -np.inf, "lower")
        self.upper = self._limit(upper, np.inf, "upper")
        bad = np.flatnonzero(self.lower > self.upper)
        if bad.size:
            raise RobotError(
                f"lower limit above upper limit for joints {[names[i] for i in bad]}: "
                f"{self.lower[bad].tolist()} > {self.upper[bad].tolist()}"
            )
        self.name = name
        self.base = base
        self.tip = tip
        self.source = source

    def _limit(self, value: npt.ArrayLike | None, default: float, what: str) -> np.ndarray:
        if value is None:
            arr = np.full(self.n, default)
        else:
            try:
                arr = np.array(value, dtype=float).reshape(-1)
            except (TypeError, ValueError) as err:
                raise RobotError(f"{what} limits {value!r} are not a list of numbers") from err
            if arr.shape != (self.n,) or np.any(np.isnan(arr)):
                raise RobotError(f"{what} limits {value!r}: expected {self.n} numbers (±inf allowed), one per joint")
        arr.setflags(write=False)
        return arr

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_axes(
        cls,
        axes: npt.ArrayLike,
        points: Sequence[npt.ArrayLike | None] | npt.ArrayLike | None,
        joint_types: Sequence[str],
        gst0: npt.ArrayLike,
        **kwargs,
    ) -> PoeRobot:
        """Build from axes ω (n, 3), points q (n, 3) and types, as the report's ``manipdkin`` takes them.

        Args:
            axes: (n, 3) axis directions, base frame, θ = 0 (see :func:`joint_twists`).
            points: (n, 3) points on the axes, metres (None allowed for prismatic joints).
            joint_types: n entries of :data:`JOINT_TYPES`.
            gst0: (4, 4) tool pose at θ = 0.
            **kwargs: ``joint_names``, ``lower``, ``upper``, ``name``, ``base``, ``tip``, ``source``.
        """
        types = [joint_types] if isinstance(joint_types, str) else list(joint_types)
        return cls(joint_twists(axes, points, types), gst0, types, **kwargs)

    @classmethod
    def from_robot(cls, robot: Robot) -> PoeRobot:
        """The POE twin of a :class:`Robot`: its joint screws and tip pose at q = 0.

        The twist of joint i at the reference configuration is column i of the spatial
        Jacobian at q = 0 (MLS eq. 3.54 with all θ = 0); the reference pose is ``robot.fk(0)``.
        q = 0 may lie outside the joint limits; it is only the POE reference. Limits, names,
        types and labels are copied; ``source`` keeps the robot.
        """
        q0 = np.zeros(robot.n)
        T0, J0 = robot.fk_jacobian(q0)
        twists = np.array(J0, dtype=float).T
        types = tuple(robot.joint_types)
        # Round-off can leave |ω| ~ 1e-17 on a prismatic column: clean it so the type check holds.
        for i, t in enumerate(types):
            if t == "prismatic":
                twists[i, 3:] = 0.0
        logger.debug("POE twin of %r: %d twists extracted at q = 0", robot, len(types))
        return cls(
            twists,
            T0,
            types,
            joint_names=robot.joint_names,
            lower=robot.lower,
            upper=robot.upper,
            name=f"{robot.name} (POE)",
            base=robot.base,
            tip=robot.tip,
            source=robot,
        )

    # ------------------------------------------------------------------ properties
    @property
    def nq(self) -> int:
        """Number of joints n (one coordinate each)."""
        return self.n

    @property
    def axes(self) -> np.ndarray:
        """(n, 3) unit joint axes in the base frame at θ = 0 (ω/|ω|, or v/|v| for prismatic joints)."""
        s = self._screws
        d = np.where(s.revolute[:, None], s.w, s.v)
        return d / np.linalg.norm(d, axis=1)[:, None]

    @property
    def points(self) -> np.ndarray:
        """(n, 3) point of each revolute axis closest to the base origin, ``ω × v / |ω|²``; NaN for prismatic joints."""
        s = self._screws
        rev = s.revolute
        out = np.full((self.n, 3), np.nan)
        out[rev] = np.cross(s.w[rev], s.v[rev]) / np.sum(s.w[rev] ** 2, axis=1)[:, None]
        return out

    # ------------------------------------------------------------------ kinematics
    def fk(self, q: npt.ArrayLike) -> np.ndarray:
        """Pose of the tool in the base frame, (4, 4), metres (MLS eq. 3.3)."""
        return self._screws.prefixes(self._q(q))[-1] @ self.gst0

    def jacobian(self, q: npt.ArrayLike) -> np.ndarray:
        """Spatial Jacobian (6, n) in the base frame, rows [v; ω] (MLS eq. 3.54; report's J^s)."""
        return self._screws.jacobian_from_prefixes(self._screws.prefixes(self._q(q)))

    def fk_jacobian(self, q: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(fk(q), jacobian(q))`` from one pass over the joints: (4, 4) and (6, n)."""
        G = self._screws.prefixes(self._q(q))
        return G[-1] @ self.gst0, self._screws.jacobian_from_prefixes(G)

    def fk_tip_jacobian(self, q: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(fk(q), J_tip)``: pose (4, 4) and Jacobian (6, n) of the tool point, rows [ṗ; ω], base frame."""
        T, Js = self.fk_jacobian(q)
        return T, tip_jacobian(Js, T[:3, 3])

    def body_jacobian(self, q: npt.ArrayLike) -> np.ndarray:
        """Body Jacobian (6, n) in the tool frame, rows [v; ω] (MLS eq. 3.55)."""
        T, Js = self.fk_jacobian(q)
        return _to_body(T, Js)

    def __repr__(self) -> str:
        """Short description: name, joint count and types."""
        kinds = "".join("P" if t == "prismatic" else "R" for t in self.joint_types)
        return f"PoeRobot({self.name!r}, n={self.n}, joints={kinds})"


# ---------------------------------------------------------------------------- the report's Baxter
def report_baxter(robot: Robot | None = None, axes: npt.ArrayLike | None = None) -> PoeRobot:
    """The report's POE model of Baxter's left arm (report Section 4).

    * axes ω₁…ω₇: :data:`REPORT_BAXTER_AXES` (the report's list, ω₁ = [0, 0, 1]), base frame, θ = 0;
    * points q on the axes: the URDF joint origins (:func:`urdf_joint_axes`), base frame, θ = 0;
    * ``gst0``: identity orientation (the report's tool frame) at the URDF's tip position at θ = 0.

    Hence the tool frame differs from the URDF's ``left_gripper`` by a constant rotation:
    ``R_report(θ) = R_urdf(θ) · R_urdf(0)ᵀ`` and equal positions (up to the URDF's rounding of
    its axes, about 1e-6 rad). The report's joint limits are none; the URDF's are copied.

    Args:
        robot: a Baxter left-arm :class:`Robot`; default ``Robot.from_example("baxter")``.
        axes: (7, 3) axes to use instead of the report's (e.g. with ω₁ as printed,
            :data:`REPORT_BAXTER_AXIS_1_AS_PRINTED`).

    Raises:
        RobotError: the robot's joints are not Baxter's left arm.
    """
    if robot is None:
        from planner.robot import Robot

        robot = Robot.from_example("baxter")
    if tuple(robot.joint_names) != BAXTER_LEFT_JOINTS:
        raise RobotError(
            f"the report's Baxter model needs Baxter's left arm {list(BAXTER_LEFT_JOINTS)}; "
            f"robot {robot.name!r} plans joints {list(robot.joint_names)}"
        )
    w = REPORT_BAXTER_AXES if axes is None else np.asarray(axes, dtype=float)
    _, points = urdf_joint_axes(robot)
    gst0 = np.eye(4)
    gst0[:3, 3] = robot.fk(np.zeros(robot.n))[:3, 3]
    return PoeRobot.from_axes(
        w,
        points,
        ["revolute"] * 7,
        gst0,
        joint_names=robot.joint_names,
        lower=robot.lower,
        upper=robot.upper,
        name="baxter (report POE)",
        base=robot.base,
        tip=f"{robot.tip} (report tool frame)",
        source=robot,
    )
