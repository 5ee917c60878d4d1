"""Shared fixtures for the kinematics and planner tests.

Robots are loaded once per test module. ``ref`` is a namespace of *independent* reference
math (numpy and Pinocchio only, nothing from ``planner``) that the tests compare the
library against: Hamilton quaternion product, the spatial quaternion rate map, the report's
J₂, eq. (9), twists from finite differences of poses, the adjoint of a pose.
"""

from __future__ import annotations

import functools
import os
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest

# The numpy implementation throughout (also in the Dask workers and commands the tests start, which
# inherit it): tests compare plans bitwise across processes, and 'auto' would switch a long test
# process to the compiled kernels midway (equal to 1e-9, not bitwise). tests/test_kernels.py
# compares the two implementations explicitly.
os.environ.setdefault("PLANNER_KERNELS", "numpy")

from planner import Robot  # noqa: E402

# ---------------------------------------------------------------------------------------
# Robots
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def baxter_left() -> Robot:
    return Robot.from_example("baxter")


@pytest.fixture(scope="module")
def baxter_right() -> Robot:
    return Robot.from_example("baxter", tip="right_gripper")


@pytest.fixture(scope="module")
def panda() -> Robot:
    return Robot.from_example("panda")


@pytest.fixture(scope="module")
def ur5() -> Robot:
    return Robot.from_example("ur5")


@pytest.fixture(scope="module")
def kinova() -> Robot:
    """Kinova j2s6s200: joints 1, 4 and 6 are continuous."""
    return Robot.from_example("kinova")


SMALL_ARM_URDF = """<?xml version="1.0"?>
<robot name="small_arm">
  <link name="base"/>
  <link name="l1"/>
  <link name="l2"/>
  <link name="l3"/>
  <link name="tool"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="1" velocity="1"/>
  </joint>
  <joint name="j3" type="prismatic">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.2" effort="1" velocity="1"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="l3"/><child link="tool"/>
    <origin xyz="0.05 0 0" rpy="0 0 0"/>
  </joint>
</robot>
"""


def thin_sheet_across(robot: Robot, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Pose (4, 4, base frame) of a 1 cm sheet that the tip crosses midway between qa and qb, across its travel.

    A 0.01 x 0.4 x 0.4 m box at the tip's midway position, its thin side along the travel: the two
    ends can be clear of it while the motion between them goes through it.
    """
    mid = robot.fk(0.5 * (qa + qb))
    travel = robot.fk(qb)[:3, 3] - robot.fk(qa)[:3, 3]
    x = travel / np.linalg.norm(travel)
    z = np.cross(x, [0, 0, 1.0])
    z /= np.linalg.norm(z)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    pose[:3, 3] = mid[:3, 3]
    return pose


@pytest.fixture
def small_arm_urdf(tmp_path):
    """A 3-joint arm (revolute, revolute, prismatic) written to a file; its path."""
    path = tmp_path / "small_arm.urdf"
    path.write_text(SMALL_ARM_URDF)
    return path


@functools.cache
def _yourdfpy_urdf(path: str):
    import yourdfpy

    return yourdfpy.URDF.load(path, build_scene_graph=True, load_meshes=False, load_collision_meshes=False)


@pytest.fixture(scope="session")
def urdf_fk():
    """``urdf_fk(path, tip, base, cfg) -> (4, 4)``: yourdfpy's chain of URDF joint transforms.

    Joints not named in ``cfg`` are at 0. Independent of Pinocchio.
    """

    def fk(path, tip: str, base: str, cfg: dict[str, float]) -> np.ndarray:
        urdf = _yourdfpy_urdf(str(path))
        full = {name: 0.0 for name in urdf.actuated_joint_names}
        full.update({k: float(v) for k, v in cfg.items()})
        urdf.update_cfg(full)
        return np.array(urdf.get_transform(tip, base))

    return fk


@pytest.fixture(scope="session")
def urdf_joints():
    """``urdf_joints(path) -> {name: yourdfpy joint}``."""
    return lambda path: _yourdfpy_urdf(str(path)).joint_map


# ---------------------------------------------------------------------------------------
# Independent reference math
# ---------------------------------------------------------------------------------------


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (w, x, y, z) quaternions."""
    aw, av = a[0], np.asarray(a[1:])
    bw, bv = b[0], np.asarray(b[1:])
    return np.concatenate([[aw * bw - av @ bv], aw * bv + bw * av + np.cross(av, bv)])


def _qconj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def _qexp(w: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector w (rad): (cos(θ/2), sin(θ/2) w/θ)."""
    theta = float(np.linalg.norm(w))
    if theta < 1e-300:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.concatenate([[np.cos(theta / 2)], np.sin(theta / 2) * np.asarray(w) / theta])


def _quat_of(R: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix via pin.Quaternion, in the hemisphere of ``reference``."""
    c = pin.Quaternion(np.asarray(R, dtype=float)).coeffs()  # x, y, z, w
    q = np.array([c[3], c[0], c[1], c[2]])
    if reference is not None and q @ reference < 0:
        q = -q
    return q


def _spatial_J1(Q: np.ndarray) -> np.ndarray:
    """(3, 4) map Q̇ ↦ vec(Q̇ ⊗ Q*): ω_s = 2 J₁ Q̇. Built column by column from the product."""
    return np.column_stack([_qmul(e, _qconj(Q))[1:] for e in np.eye(4)])


def _body_J1(Q: np.ndarray) -> np.ndarray:
    """(3, 4) map Q̇ ↦ vec(Q* ⊗ Q̇): ω_b = 2 J₁ Q̇ (the report's printed eq. (2))."""
    return np.column_stack([_qmul(_qconj(Q), e)[1:] for e in np.eye(4)])


def _hat(p: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])


def _J2(gamma: np.ndarray, body: bool = False) -> np.ndarray:
    """The report's eq. (4) matrix [[I, 2 p̂ J₁], [0, 2 J₁]] with the spatial J₁ (or the printed body one)."""
    J1 = (_body_J1 if body else _spatial_J1)(gamma[3:])
    out = np.zeros((6, 7))
    out[:3, :3] = np.eye(3)
    out[:3, 3:] = 2.0 * _hat(gamma[:3]) @ J1
    out[3:, 3:] = 2.0 * J1
    return out


def _eq9(q1: np.ndarray, q2: np.ndarray) -> float:
    """Report eq. (9): min(‖q₁ − q₂‖, ‖q₁ + q₂‖)."""
    return float(min(np.linalg.norm(q1 - q2), np.linalg.norm(q1 + q2)))


def _twist_from_dT(dT: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Spatial twist [v; ω] from Ṫ T⁻¹ = [[ω̂, v], [0, 0]]."""
    M = dT @ np.linalg.inv(T)
    return np.array([M[0, 3], M[1, 3], M[2, 3], M[2, 1], M[0, 2], M[1, 0]])


def _fd_jacobian(fk, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Spatial Jacobian (6, n) by central differences of fk: column i = twist of ∂T/∂q_i."""
    q = np.asarray(q, dtype=float)
    T = fk(q)
    cols = []
    for i in range(len(q)):
        e = np.zeros(len(q))
        e[i] = h
        cols.append(_twist_from_dT((fk(q + e) - fk(q - e)) / (2 * h), T))
    return np.column_stack(cols)


def _adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint (6, 6) of T for twists ordered [v; ω]: [[R, p̂R], [0, R]] (Murray–Li–Sastry 2.58)."""
    R, p = T[:3, :3], T[:3, 3]
    out = np.zeros((6, 6))
    out[:3, :3] = R
    out[:3, 3:] = _hat(p) @ R
    out[3:, 3:] = R
    return out


def _screw_pose(Ta: np.ndarray, Tb: np.ndarray, s: float) -> np.ndarray:
    """Ta · exp6(s · log6(Ta⁻¹ Tb)) with Pinocchio."""
    rel = pin.log6(pin.SE3(np.linalg.inv(Ta) @ Tb)).vector
    return Ta @ pin.exp6(s * rel).homogeneous


@pytest.fixture(scope="session")
def ref() -> SimpleNamespace:
    """Independent reference helpers (see the module docstring)."""
    return SimpleNamespace(
        qmul=_qmul,
        qconj=_qconj,
        qexp=_qexp,
        quat_of=_quat_of,
        spatial_J1=_spatial_J1,
        body_J1=_body_J1,
        hat=_hat,
        J2=_J2,
        eq9=_eq9,
        twist_from_dT=_twist_from_dT,
        fd_jacobian=_fd_jacobian,
        adjoint=_adjoint,
        screw_pose=_screw_pose,
    )


# ---------------------------------------------------------------------------------------
# Collision geometry (issue 9)
# ---------------------------------------------------------------------------------------
PRISMATIC_ARM_URDF = Path(__file__).resolve().parents[1] / "urdf" / "prismatic_arm.urdf"


def _with_collisions(urdf_text: str) -> str:
    """The URDF with a <collision> copy (origin and geometry) of every <visual> element."""

    def collision(match: re.Match) -> str:
        body = re.sub(r"\s*<material[^>]*/>", "", match.group(1))
        return f"{match.group(0)}\n    <collision>{body}</collision>"

    return re.sub(r"<visual>(.*?)</visual>", collision, urdf_text, flags=re.S)


@pytest.fixture(scope="session")
def prismatic_collision_urdf(tmp_path_factory) -> Path:
    """``urdf/prismatic_arm.urdf`` (RPRPRR, primitives only) with collision = visual geometry, as a file."""
    path = tmp_path_factory.mktemp("urdf") / "prismatic_arm_collision.urdf"
    path.write_text(_with_collisions(PRISMATIC_ARM_URDF.read_text()))
    return path
