"""A serial chain of a URDF robot, with Pinocchio kinematics.

:class:`Robot` reads a URDF with yourdfpy (to check it, find the chain from ``base`` to
``tip`` and give clear errors), then builds a Pinocchio model reduced to the planned joints:
every other joint (Baxter's head, other arm, grippers) is locked at its neutral value or at a
value the caller gives.

Conventions:
    * ``q`` has one coordinate per planned joint, in ``joint_names`` order: radians for
      revolute and continuous joints, metres for prismatic ones. Pinocchio stores a continuous
      joint as (cos, sin); the conversion happens here and nowhere else.
    * ``fk(q)`` is the pose of the tip frame in the base frame, a (4, 4) homogeneous matrix
      (Pinocchio's ``baseMtip``).
    * ``jacobian(q)`` is the (6, n) spatial Jacobian expressed in the base frame, rows
      [v; ω] (Pinocchio's ``WORLD`` convention = the report's J^s, Murray–Li–Sastry eq. 3.54):
      ``V^s = J(q) q̇`` with ω the angular velocity and v = ṗ − ω × p.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from planner.errors import InvalidConfigurationError, RobotError

logger = logging.getLogger(__name__)

__all__ = [
    "Robot",
    "JointSpace",
    "example_names",
    "example_urdf_path",
    "example_srdf_path",
    "frame_id",
    "tip_jacobian",
    "DEFAULT_TIPS",
]

#: Tip frames used by :meth:`Robot.from_example` when no ``tip`` is given.
DEFAULT_TIPS: dict[str, str] = {
    "baxter": "left_gripper",
    "panda": "panda_hand_tcp",
    "panda_collision": "panda_hand_tcp",
    "ur3": "tool0",
    "ur5": "tool0",
    "ur5_limited": "tool0",
    "ur10": "tool0",
    "ur10_limited": "tool0",
    "kinova": "j2s6s200_end_effector",
    "xarm7": "link_eef",
    "z1": "gripperStator",
    "so100": "gripper",
    "so101": "gripper",
}

_MOVABLE = ("revolute", "continuous", "prismatic")


def _example_package():
    try:
        import example_robot_data
    except ImportError as err:  # pragma: no cover - it is a runtime dependency
        raise RobotError(
            "example robots need the package example-robot-data-loaders: "
            "pip install example-robot-data example-robot-data-loaders"
        ) from err
    return example_robot_data


def example_srdf_path(name: str) -> Path | None:
    """The SRDF example-robot-data ships for robot ``name`` (``robots/<name>_description/srdf/``), or None."""
    erd = _example_package()
    loader = erd.ROBOTS.get(name)
    filename = getattr(loader, "srdf_filename", "") if loader is not None else ""
    if not filename:
        return None
    subpath = f"{loader.path}/{loader.srdf_subpath}/{filename}"
    try:
        path = Path(erd.getModelPath(subpath)) / subpath
    except OSError:
        return None
    return path.resolve() if path.is_file() else None


def example_names() -> list[str]:
    """Names of the robots in the installed example-robot-data package, sorted."""
    return sorted(_example_package().ROBOTS)


def example_urdf_path(name: str) -> tuple[Path, Path]:
    """Find an example-robot-data URDF by robot name, offline.

    Args:
        name: robot name as in ``example_robot_data.ROBOTS`` (``"baxter"``, ``"panda"``, ...).

    Returns:
        ``(urdf_path, package_dir)``: the URDF file and the folder that ``package://`` mesh
        paths are relative to.
    """
    erd = _example_package()
    loader = erd.ROBOTS.get(name)
    if loader is None:
        raise RobotError(f"unknown example robot {name!r}; known robots are: {', '.join(sorted(erd.ROBOTS))}")
    subpath = f"{loader.path}/{loader.urdf_subpath}/{loader.urdf_filename}"
    try:
        robots_dir = Path(erd.getModelPath(subpath))
    except OSError as err:
        raise RobotError(f"example robot {name!r}: {subpath} is not installed ({err})") from err
    urdf = (robots_dir / subpath).resolve()
    # Meshes are package://example-robot-data/robots/...: they resolve against <share>/,
    # the folder above example-robot-data/robots/<robot>/<subpath>/.
    return urdf, urdf.parents[len(Path(subpath).parts) + 1]


@dataclass(frozen=True)
class _Chain:
    links: tuple[str, ...]  # base ... tip link
    joints: tuple[str, ...]  # movable joints from base to tip


def _load_urdf(path: Path):
    import yourdfpy

    if not path.is_file():
        raise RobotError(f"URDF file {str(path)!r} does not exist")
    try:
        urdf = yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=False, load_collision_meshes=False)
    except Exception as err:  # yourdfpy/lxml raise many kinds
        raise RobotError(f"cannot read URDF {str(path)!r}: {err}") from err
    if not urdf.robot.links:
        raise RobotError(f"URDF {str(path)!r} has no links")
    return urdf


def _find_chain(urdf, base: str, tip_link: str) -> _Chain:
    parent_joint = {j.child: j for j in urdf.robot.joints}
    links = [tip_link]
    joints: list[str] = []
    while links[-1] != base:
        joint = parent_joint.get(links[-1])
        if joint is None:
            raise RobotError(f"link {tip_link!r} is not below link {base!r} in the URDF tree")
        if joint.type in _MOVABLE and joint.mimic is None:
            joints.append(joint.name)
        links.append(joint.parent)
        if len(links) > len(urdf.robot.links):  # a cycle: malformed URDF
            raise RobotError("the URDF's joints form a cycle")
    return _Chain(tuple(reversed(links)), tuple(reversed(joints)))


class JointSpace:
    """Configuration helpers shared by every kinematics backend (:class:`Robot`, ``PoeRobot``).

    Needs ``n``, ``joint_names``, ``lower`` and ``upper`` (rad or m, ±inf for unlimited joints).
    """

    n: int
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray

    def check_configuration(self, q) -> np.ndarray:
        """Return ``q`` as a float array of shape (n,), or raise InvalidConfigurationError."""
        try:
            arr = np.asarray(q, dtype=float)
        except (TypeError, ValueError) as err:
            raise InvalidConfigurationError(f"configuration {q!r} is not a list of numbers") from err
        if arr.shape != (self.n,):
            raise InvalidConfigurationError(
                f"configuration has shape {arr.shape}; expected ({self.n},) for joints {', '.join(self.joint_names)}"
            )
        if not np.all(np.isfinite(arr)):
            raise InvalidConfigurationError(f"configuration {arr.tolist()} has non-finite values")
        return arr

    def _q(self, q) -> np.ndarray:
        """``q`` checked: a float (n,) finite array passes at once, anything else gets the full check."""
        if isinstance(q, np.ndarray) and q.dtype == np.float64 and q.shape == (self.n,) and math.isfinite(q.sum()):
            return q
        return self.check_configuration(q)

    def neutral(self) -> np.ndarray:
        """The neutral configuration (zeros), clipped into the joint limits, shape (n,)."""
        return np.clip(np.zeros(self.n), self.lower, self.upper)

    def sampling_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The limits with unlimited (continuous) joints bounded to [−π, π], each (n,)."""
        return (
            np.where(np.isfinite(self.lower), self.lower, -np.pi),
            np.where(np.isfinite(self.upper), self.upper, np.pi),
        )

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """Uniform random configuration inside the limits shrunk by ``margin`` of each range.

        Continuous joints are drawn in [−π, π].

        Args:
            rng: the random generator.
            margin: fraction (0 to <0.5) of each joint's range left out at each side.
        """
        lo, hi = self.sampling_bounds()
        span = hi - lo
        return rng.uniform(lo + margin * span, hi - margin * span)

    def within_limits(self, q, tol: float = 1e-9) -> bool:
        """True when every joint of ``q`` (n,) is inside its limits (with ``tol`` slack)."""
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))


class Robot(JointSpace):
    """Kinematics of one serial chain of a URDF robot, backed by Pinocchio.

    Build it with :meth:`from_urdf` or :meth:`from_example`.

    Attributes:
        name: a short name (example name or URDF robot name).
        urdf_path: the URDF file.
        package_dirs: folders that ``package://`` paths resolve against.
        base: the base link; poses are expressed in its frame.
        tip: the tip frame (a link or a Pinocchio frame name).
        joint_names: the planned joints, base to tip, as a tuple of n names.
        joint_types: ``"revolute"``, ``"continuous"`` or ``"prismatic"`` for each joint.
        lower, upper: joint limits, shape (n,), rad or m (±inf for continuous joints).
        locked: the value each locked joint is held at (rad or m), by name.
        model: the reduced Pinocchio model (planned joints only); ``data`` its workspace.
    """

    def __init__(
        self,
        urdf_path: str | os.PathLike,
        tip: str,
        base: str | None = None,
        joints: Sequence[str] | None = None,
        package_dirs: Sequence[str | os.PathLike] | None = None,
        locked: Mapping[str, float] | None = None,
        name: str | None = None,
        srdf: str | os.PathLike | None = None,
    ) -> None:
        """Build the chain; see :meth:`from_urdf` for the arguments."""
        self.urdf_path = Path(urdf_path).resolve()
        urdf = _load_urdf(self.urdf_path)
        self.name = name or urdf.robot.name
        self.package_dirs = [str(Path(p)) for p in (package_dirs or [])] or [str(self.urdf_path.parent)]

        link_names = [link.name for link in urdf.robot.links]
        joint_by_name = {j.name: j for j in urdf.robot.joints}
        children = {j.child for j in urdf.robot.joints}
        roots = [name for name in link_names if name not in children]
        if len(roots) != 1:
            raise RobotError(f"URDF {str(self.urdf_path)!r} has {len(roots)} root links {roots}; expected one tree")
        self.base = base if base is not None else roots[0]
        if self.base not in link_names:
            raise RobotError(f"base link {self.base!r} not found; links are: {', '.join(link_names)}")

        # The full Pinocchio model, from the same file.
        try:
            full = pin.buildModelFromUrdf(str(self.urdf_path))
        except (RuntimeError, ValueError) as err:
            raise RobotError(f"Pinocchio cannot build a model from {str(self.urdf_path)!r}: {err}") from err
        frame_names = [f.name for f in full.frames]
        if tip not in frame_names:
            raise RobotError(f"frame {tip!r} not found; frames are: {', '.join(frame_names[1:])}")
        self.tip = tip
        if tip in link_names:
            tip_link = tip
        elif tip in joint_by_name:
            tip_link = joint_by_name[tip].child
        else:
            raise RobotError(f"frame {tip!r} is neither a URDF link nor a joint; links are: {', '.join(link_names)}")
        chain = _find_chain(urdf, self.base, tip_link)

        if joints is None:
            planned = list(chain.joints)
        else:
            planned = list(joints)
            off_chain = [j for j in planned if j not in chain.joints]
            if off_chain:
                raise RobotError(
                    f"joints {off_chain} are not movable joints on the chain {self.base!r} → {tip!r}; "
                    f"chain joints are: {', '.join(chain.joints)}"
                )
            if len(set(planned)) != len(planned):
                raise RobotError(f"joints {planned} name a joint twice")
            planned = [j for j in chain.joints if j in planned]  # base-to-tip order
        if not planned:
            raise RobotError(f"no movable joint between {self.base!r} and {tip!r}")

        # Lock everything else at neutral, or at the value asked for.
        locked = dict(locked or {})
        q_ref = pin.neutral(full)
        full_joint_names = list(full.names)
        for jname, value in locked.items():
            if jname not in full_joint_names:
                raise RobotError(f"locked joint {jname!r} not found; joints are: {', '.join(full_joint_names[1:])}")
            if jname in planned:
                raise RobotError(f"joint {jname!r} is planned; it cannot also be locked")
            jid = full.getJointId(jname)
            idx, nqj = full.idx_qs[jid], full.nqs[jid]
            q_ref[idx : idx + nqj] = _joint_to_pin(float(value), nqj)
        lock_ids = [jid for jid in range(1, full.njoints) if full.names[jid] not in planned]
        self.locked = {
            full.names[jid]: _joint_from_pin(q_ref[full.idx_qs[jid] : full.idx_qs[jid] + full.nqs[jid]])
            for jid in lock_ids
        }
        self.full_model = full
        self.full_q_reference = q_ref
        self.model = pin.buildReducedModel(full, lock_ids, q_ref) if lock_ids else full
        self.data = self.model.createData()

        self.joint_names = tuple(self.model.names[1:])
        self.joint_types = tuple(joint_by_name[j].type for j in self.joint_names)
        self.n = len(self.joint_names)
        self._nqs = np.array([self.model.nqs[j] for j in range(1, self.model.njoints)])
        self._simple = bool(np.all(self._nqs == 1))
        lower, upper = [], []
        for jid, jtype in zip(range(1, self.model.njoints), self.joint_types):
            if jtype == "continuous":
                lower.append(-np.inf)
                upper.append(np.inf)
            else:
                i = self.model.idx_qs[jid]
                lower.append(self.model.lowerPositionLimit[i])
                upper.append(self.model.upperPositionLimit[i])
        self.lower = np.array(lower, dtype=float)
        self.upper = np.array(upper, dtype=float)
        self.lower.setflags(write=False)
        self.upper.setflags(write=False)

        self.tip_frame_id = frame_id(self.model, tip)
        base_id = frame_id(self.model, self.base)
        pin.framesForwardKinematics(self.model, self.data, pin.neutral(self.model))
        oMbase = self.data.oMf[base_id].copy()
        # The base is above every planned joint, so its pose is constant.
        self._baseMo = None if oMbase.isIdentity(1e-14) else oMbase.inverse()
        self._baseAdo = None if self._baseMo is None else self._baseMo.action

        # ---- collision model (issue 9): the SRDF is checked now, the geometry read on first use.
        #: Pose (4, 4) of the base link in Pinocchio's world frame (the URDF root).
        self.base_pose = oMbase.homogeneous
        self.base_pose.setflags(write=False)
        #: The SRDF whose disabled collision pairs the collision model removes, or None.
        self.srdf_path: Path | None = None
        if srdf is not None:
            from planner.collision import read_srdf

            self.srdf_path = Path(srdf).resolve()
            read_srdf(self.srdf_path, link_names)
        self._collision = None

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_urdf(
        cls,
        path: str | os.PathLike,
        tip: str,
        base: str | None = None,
        joints: Sequence[str] | None = None,
        package_dirs: Sequence[str | os.PathLike] | None = None,
        locked: Mapping[str, float] | None = None,
        srdf: str | os.PathLike | None = None,
    ) -> Robot:
        """Build the chain from ``base`` to ``tip`` of a URDF file.

        Args:
            path: URDF file.
            tip: the end-effector frame: a URDF link (or joint) name.
            base: the link whose frame poses are expressed in; default the URDF root.
            joints: the joints to plan, a subset of the movable joints on the chain;
                default all of them. The others are locked.
            package_dirs: folders that ``package://`` mesh paths resolve against
                (for replay); default the URDF's folder.
            locked: values (rad or m) for locked joints, by name; default neutral (0).
            srdf: an SRDF file whose ``<disable_collisions>`` pairs the collision model skips
                (checked now: it must exist, parse and name links of the URDF); default none:
                the disabled pairs are computed (``planner.collision.disabled_pairs``).
        """
        return cls(path, tip=tip, base=base, joints=joints, package_dirs=package_dirs, locked=locked, srdf=srdf)

    @classmethod
    def from_example(
        cls,
        name: str,
        tip: str | None = None,
        base: str | None = None,
        joints: Sequence[str] | None = None,
        locked: Mapping[str, float] | None = None,
        srdf: str | os.PathLike | None = None,
    ) -> Robot:
        """Build a chain of a robot from the installed example-robot-data package (offline).

        Args:
            name: ``"baxter"``, ``"panda"``, ``"ur5"``, ... (see :func:`example_names`).
            tip: tip frame; default from :data:`DEFAULT_TIPS` (Baxter: ``"left_gripper"``).
            base: as in :meth:`from_urdf`.
            joints: as in :meth:`from_urdf`.
            locked: as in :meth:`from_urdf`.
            srdf: as in :meth:`from_urdf`; default the SRDF example-robot-data ships for this
                robot (``robots/<name>_description/srdf/``, see :func:`example_srdf_path`), if any.
        """
        urdf, package_dir = example_urdf_path(name)
        if tip is None:
            if name not in DEFAULT_TIPS:
                raise RobotError(f"example robot {name!r} has no default tip frame; name one with tip=")
            tip = DEFAULT_TIPS[name]
        if srdf is None:
            srdf = example_srdf_path(name)
        return cls(
            urdf, tip=tip, base=base, joints=joints, package_dirs=[package_dir], locked=locked, name=name, srdf=srdf
        )

    # ------------------------------------------------------------------ properties
    @property
    def nq(self) -> int:
        """Number of planned joints n (one coordinate each)."""
        return self.n

    @property
    def frame_names(self) -> list[str]:
        """Names of all Pinocchio frames of the reduced model."""
        return [f.name for f in self.model.frames]

    # ------------------------------------------------------------------ kinematics
    def to_pinocchio(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio configuration vector (nq_pin,) of the reduced model for ``q`` (n,)."""
        if self._simple:
            return q
        return np.concatenate([_joint_to_pin(v, k) for v, k in zip(q, self._nqs)])

    def full_configuration(self, q: np.ndarray) -> np.ndarray:
        """Configuration of the full (unreduced) Pinocchio model: ``q`` plus the locked joints."""
        q_full = self.full_q_reference.copy()
        for name, value in zip(self.joint_names, q):
            jid = self.full_model.getJointId(name)
            idx, nqj = self.full_model.idx_qs[jid], self.full_model.nqs[jid]
            q_full[idx : idx + nqj] = _joint_to_pin(value, nqj)
        return q_full

    def fk(self, q) -> np.ndarray:
        """Pose of the tip in the base frame, (4, 4) homogeneous matrix, metres."""
        pin.forwardKinematics(self.model, self.data, self.to_pinocchio(self._q(q)))
        return self._in_base(pin.updateFramePlacement(self.model, self.data, self.tip_frame_id)).homogeneous

    def jacobian(self, q) -> np.ndarray:
        """Spatial Jacobian (6, n) in the base frame, rows [v; ω] (report's J^s)."""
        return self.fk_jacobian(q)[1]

    def fk_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """``(fk(q), jacobian(q))`` from one kinematics pass: (4, 4) and (6, n)."""
        q_pin = self.to_pinocchio(self._q(q))
        pin.computeJointJacobians(self.model, self.data, q_pin)
        oMtip = pin.updateFramePlacement(self.model, self.data, self.tip_frame_id)
        # Pinocchio returns a flat (6,) array for a one-joint model.
        jac = pin.getFrameJacobian(self.model, self.data, self.tip_frame_id, pin.WORLD).reshape(6, self.n)
        if self._baseAdo is not None:
            jac = self._baseAdo @ jac
        return self._in_base(oMtip).homogeneous, jac

    def fk_tip_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """``(fk(q), J_tip)``: the pose (4, 4) and the Jacobian (6, n) of the tip *point*.

        Rows [ṗ; ω]: the velocity of the tip's origin and the angular velocity, both in the
        base frame (Pinocchio's LOCAL_WORLD_ALIGNED Jacobian, turned into the base frame);
        equal to ``tip_jacobian(jacobian(q), fk(q)[:3, 3])``, from one cheaper call.
        """
        q_pin = self.to_pinocchio(self._q(q))
        jac = pin.computeFrameJacobian(self.model, self.data, q_pin, self.tip_frame_id, pin.LOCAL_WORLD_ALIGNED)
        jac = jac.reshape(6, self.n)  # a flat (6,) array for a one-joint model
        if self._baseMo is not None:
            R = self._baseMo.rotation
            jac = np.vstack((R @ jac[:3], R @ jac[3:]))
        return self._in_base(self.data.oMf[self.tip_frame_id]).homogeneous, jac

    def _in_base(self, oMtip: pin.SE3) -> pin.SE3:
        return oMtip if self._baseMo is None else self._baseMo * oMtip

    # ------------------------------------------------------------------ collisions (planner.collision)
    @property
    def collision_model(self):
        """The :class:`planner.collision.CollisionModel` of this chain, built on first use and kept.

        Built by ``planner.collision.build_collision_model(robot)`` (meshes as convex hulls);
        assign another one (e.g. ``build_collision_model(robot, convex=False)``) to replace it.
        """
        if self._collision is None:
            from planner.collision import build_collision_model

            self._collision = build_collision_model(self)
        return self._collision

    @collision_model.setter
    def collision_model(self, model) -> None:
        if model is not None and getattr(model, "robot", None) is not self:
            raise RobotError("this collision model was built for another robot")
        self._collision = model

    def collisions(self, q, scene=None, margin: float = 0.0) -> list[tuple[str, str]]:
        """Body pairs (link or obstacle names) closer than ``margin`` [m] at ``q`` (n,); empty when free.

        Self-collision (minus the SRDF's pairs) and ``scene`` obstacles (a
        :class:`planner.Scene`, poses in the base frame); the checker is cached per scene.
        """
        return self.collision_model.cached_checker(scene).collisions(q, margin)

    def clearance(self, q, scene=None) -> tuple[float, tuple[str, str]]:
        """``(distance_m, (body_a, body_b))`` of the closest pair at ``q``; ``(inf, ("", ""))`` without pairs."""
        return self.collision_model.cached_checker(scene).clearance(q)

    def __getstate__(self) -> dict:
        """Pickle without the collision model (the copy rebuilds it on first use)."""
        state = self.__dict__.copy()
        state["_collision"] = None
        return state

    def __repr__(self) -> str:
        """Short description: name, chain and joint count."""
        return f"Robot({self.name!r}, base={self.base!r}, tip={self.tip!r}, n={self.n})"


def tip_jacobian(J: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Jacobian (6, n) of [ṗ; ω] of the tip point p from the spatial one [v; ω].

    ṗ = v + ω × p = v − p̂ ω (Murray–Li–Sastry eq. 2.55); both in the base frame.
    """
    px, py, pz = p
    Jt = J.copy()
    Jt[:3] -= np.array([[0.0, -pz, py], [pz, 0.0, -px], [-py, px, 0.0]]) @ J[3:]
    return Jt


def frame_id(model: pin.Model, name: str) -> int:
    """Id of the frame called ``name``, preferring the link (BODY) frame when names repeat."""
    ids = [i for i, f in enumerate(model.frames) if f.name == name]
    if not ids:
        raise RobotError(f"frame {name!r} not found; frames are: {', '.join(f.name for f in model.frames)}")
    bodies = [i for i in ids if model.frames[i].type == pin.FrameType.BODY]
    return (bodies or ids)[0]


def _joint_to_pin(value: float, nq: int) -> np.ndarray:
    """One joint coordinate → its Pinocchio coordinates ((cos, sin) for continuous joints)."""
    if nq == 1:
        return np.array([value])
    if nq == 2:
        return np.array([np.cos(value), np.sin(value)])
    raise RobotError(f"joints with {nq} configuration coordinates are not supported (only 1-dof joints)")


def _joint_from_pin(coords: np.ndarray) -> float:
    if len(coords) == 1:
        return float(coords[0])
    if len(coords) == 2:
        return float(np.arctan2(coords[1], coords[0]))
    raise RobotError(f"joints with {len(coords)} configuration coordinates are not supported")
