"""The benchmarks' own collision check of joint paths: coal on a geometry model the script builds itself.

The benchmarks do not trust a method's word (nor the planner's checker) that a path is
collision-free. :class:`CollisionAudit` builds its own ``pin.GeometryModel`` with Pinocchio
directly, from the same files the robot was built from:

* the URDF's ``<collision>`` elements (``pin.buildGeomFromUrdf``), reduced to the planned chain
  exactly as :class:`planner.Robot` reduces its kinematic model (``pin.buildReducedModel`` with
  ``robot.full_model``, the locked joints at ``robot.full_q_reference``), so bodies of locked
  joints (Baxter's right arm, head, torso, pedestal) are fixed obstacles;
* every pair of geometries on different joints (``addAllCollisionPairs``), minus the pairs the
  robot's SRDF disables (``pin.removeCollisionPairs``). A robot without an SRDF that disables
  anything uses the disabled-pair *list* the planner computed (MoveIt's rule; the geometry and
  the checks stay the script's own);
* a :class:`planner.Scene`'s obstacles as coal shapes fixed to the universe, at
  ``oMbase · pose`` (scene poses are in the robot's base frame), each paired with every moving
  robot geometry (obstacles are not checked against fixed robot bodies nor against each other:
  those pairs cannot change).

:meth:`CollisionAudit.audit` interpolates a joint path linearly so that no joint changes by more
than ``max_joint_change`` (rad or m) between samples. At every sample, coal's collision test
(``pin.computeCollisions``) with a security margin of ``cap`` (5 cm) finds the pairs that may be
that close; those are tested with a security margin of 0 (contact or penetration: a
*collision*) and, separately, of ``margin`` (closer than the planner's margin: a *margin
violation*), and their distances are computed (``pin.computeDistance``). So the path's clearance
is exact over the dense samples whenever it is below ``cap``; a path that never comes within
``cap`` gets the smallest of every pair's distance (``pin.computeDistances``) at its own
configurations instead (computing every distance at every sample costs 5–10× more here:
Baxter's torso and pedestal are meshes).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

__all__ = ["CollisionAudit", "PathAudit", "SampleCheck", "dense_path", "MAX_JOINT_CHANGE", "MARGIN", "CLEARANCE_CAP"]

#: Largest change of any joint between two checked samples, rad (or m).
MAX_JOINT_CHANGE = 0.005
#: The distance the planner keeps (its default ``collision_margin``), m.
MARGIN = 0.01
#: Below this distance (m) a pair's distance is computed at every dense sample (see ``audit``).
CLEARANCE_CAP = 0.05
#: Bound on the samples of one path (a path that needs more is refused, not checked in part).
MAX_SAMPLES = 2_000_000


@dataclass(frozen=True)
class PathAudit:
    """What the dense check found along one joint path.

    Attributes:
        samples: configurations checked (the path's own and the interpolated ones).
        collides: a pair is in contact or penetrating at some sample (coal, security margin 0).
        collision_pair: the first colliding pair's body names (``("", "")`` when none).
        collision_at: where it first collides, as a fractional index into the path
            (``i + t``: a fraction t of the way from configuration i to i + 1); nan when none.
        collision_joints: the planned joint (1..n) carrying each body of that pair, 0 for a
            fixed body or an obstacle; ``(0, 0)`` when none.
        margin_violation: a pair is closer than the margin at some sample.
        min_distance: the smallest distance of any pair along the path, m (coal's distance;
            negative: penetration); exact over the dense samples when below the audit's ``cap``,
            else the smallest at the path's own configurations; inf without pairs.
        min_pair: the pair at ``min_distance``.
    """

    samples: int
    collides: bool
    collision_pair: tuple[str, str]
    collision_at: float
    collision_joints: tuple[int, int]
    margin_violation: bool
    min_distance: float
    min_pair: tuple[str, str]


@dataclass(frozen=True)
class SampleCheck:
    """What :meth:`CollisionAudit.check` found at one configuration.

    Attributes:
        contact: index of a pair in contact or penetrating (security margin 0), -1 when none.
        within_margin: a pair is closer than the margin.
        distance: the smallest distance found, m (inf when no pair is within ``cap`` and not
            every distance was computed).
        pair: its pair index, -1 when none.
    """

    contact: int
    within_margin: bool
    distance: float
    pair: int


def dense_path(path: np.ndarray, max_joint_change: float = MAX_JOINT_CHANGE) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate a joint path linearly so no joint moves more than ``max_joint_change`` between samples.

    Args:
        path: (m+1, n) configurations.
        max_joint_change: the largest change of any joint between consecutive samples, > 0.

    Returns:
        ``(samples (k, n), where (k,))``: the samples, first and last included, and each
        sample's fractional index into ``path`` (``i + t``).

    Raises:
        ValueError: a non-finite path, a bad ``max_joint_change``, or more than ``MAX_SAMPLES`` samples.
    """
    path = np.atleast_2d(np.asarray(path, dtype=float))
    if not np.all(np.isfinite(path)):
        raise ValueError("the path has non-finite configurations; it cannot be checked")
    if not (math.isfinite(max_joint_change) and max_joint_change > 0):
        raise ValueError(f"max_joint_change {max_joint_change!r} must be a positive number (rad)")
    if len(path) == 1:
        return path.copy(), np.zeros(1)
    pieces = np.maximum(1, np.ceil(np.max(np.abs(np.diff(path, axis=0)), axis=1) / max_joint_change)).astype(int)
    total = int(pieces.sum()) + 1
    if total > MAX_SAMPLES:
        raise ValueError(f"the path needs {total} samples at {max_joint_change} rad; more than {MAX_SAMPLES}")
    where = np.concatenate([i + np.arange(k) / k for i, k in enumerate(pieces)] + [[len(path) - 1.0]])
    i = np.minimum(np.floor(where).astype(int), len(path) - 2)
    t = (where - i)[:, None]
    return (1.0 - t) * path[i] + t * path[i + 1], where


def _coal_shape(obstacle: Any):
    """The coal shape of a scene obstacle (in its own frame, centred as in the scene)."""
    import coal

    kind = obstacle.kind
    if kind == "box":
        return coal.Box(*np.asarray(obstacle.size, dtype=float))
    if kind == "sphere":
        return coal.Sphere(float(obstacle.radius))
    if kind == "cylinder":
        return coal.Cylinder(float(obstacle.radius), float(obstacle.length))
    if kind == "mesh":
        return coal.MeshLoader().load(str(obstacle.path), np.asarray(obstacle.scale, dtype=float))
    raise ValueError(f"obstacle {obstacle.name!r} has shape {kind!r}; expected box, sphere, cylinder or mesh")


class CollisionAudit:
    """Dense collision checks of joint paths of one robot in one scene, on the script's own geometry.

    Args:
        robot: a :class:`planner.Robot` (its URDF, package folders, SRDF, full model, locked values).
        scene: a :class:`planner.Scene` (poses in the base frame), or None.
        self_collision: check the robot against itself (minus the SRDF's pairs).
        margin: the margin whose violations are reported, m.
        max_joint_change: the sampling step along a path, rad (or m).
        cap: the distance below which the clearance is computed at every sample, m (> margin).
    """

    def __init__(
        self,
        robot: Any,
        scene: Any = None,
        self_collision: bool = True,
        margin: float = MARGIN,
        max_joint_change: float = MAX_JOINT_CHANGE,
        cap: float = CLEARANCE_CAP,
    ) -> None:
        """Build the reduced model, its geometry with the obstacles, and the pairs."""
        self.robot = robot
        self.margin = float(margin)
        self.max_joint_change = float(max_joint_change)
        self.cap = float(cap)
        if not (0.0 <= self.margin < self.cap):
            raise ValueError(f"margin {margin!r} and cap {cap!r} must satisfy 0 <= margin < cap (m)")
        full = robot.full_model
        geometry = pin.buildGeomFromUrdf(
            full, str(robot.urdf_path), pin.GeometryType.COLLISION, package_dirs=list(robot.package_dirs)
        )
        lock = [j for j in range(1, full.njoints) if full.names[j] not in robot.joint_names]
        if lock:
            model, geometry = pin.buildReducedModel(full, geometry, lock, robot.full_q_reference)
        else:
            model = full
        if tuple(model.names[1:]) != tuple(robot.joint_names):
            raise ValueError(f"the reduced model's joints {list(model.names[1:])} differ from {robot.joint_names}")
        self.model = model
        self.data = model.createData()
        geometry.addAllCollisionPairs()
        self.srdf_source = self._remove_disabled(geometry)
        if not self_collision:
            geometry.removeAllCollisionPairs()
        robot_count = geometry.ngeoms
        names = [model.frames[g.parentFrame].name for g in geometry.geometryObjects]
        base = model.getFrameId(robot.base)
        pin.framesForwardKinematics(model, self.data, pin.neutral(model))
        oMbase = self.data.oMf[base].copy()  # the base is above every planned joint: constant
        self.scene_names: tuple[str, ...] = ()
        if scene is not None:
            for obstacle in scene:
                placement = oMbase * pin.SE3(np.asarray(obstacle.pose, dtype=float))
                geometry.addGeometryObject(
                    pin.GeometryObject(f"obstacle/{obstacle.name}", 0, 0, placement, _coal_shape(obstacle))
                )
                names.append(obstacle.name)
            self.scene_names = tuple(scene.names)
        moving = [i for i in range(robot_count) if geometry.geometryObjects[i].parentJoint != 0]
        for i in moving:
            for o in range(robot_count, geometry.ngeoms):
                geometry.addCollisionPair(pin.CollisionPair(i, o))
        self.geometry_model = geometry
        self.pair_names = [(names[cp.first], names[cp.second]) for cp in geometry.collisionPairs]
        joints = [g.parentJoint for g in geometry.geometryObjects]
        self.pair_joints = [(joints[cp.first], joints[cp.second]) for cp in geometry.collisionPairs]
        self.obstacle_pairs = len(moving) * len(self.scene_names)
        self._contact = pin.GeometryData(geometry)  # security margin 0
        self._margin = pin.GeometryData(geometry)  # security margin = margin
        self._capped = pin.GeometryData(geometry)  # security margin = cap; and the distances
        for data, distance in ((self._margin, self.margin), (self._capped, self.cap)):
            for request in data.collisionRequests:
                request.security_margin = distance

    def _remove_disabled(self, geometry: pin.GeometryModel) -> str:
        """Remove the SRDF's disabled pairs; say where they came from."""
        srdf = getattr(self.robot, "srdf_path", None)
        if srdf is not None:
            before = len(geometry.collisionPairs)
            pin.removeCollisionPairs(self.model, geometry, str(srdf))
            if len(geometry.collisionPairs) < before:
                return f"SRDF {srdf.name}"
        from planner.collision import srdf_text  # the planner's computed list of disabled pairs, as XML

        disabled = self.robot.collision_model.disabled
        if disabled:
            pin.removeCollisionPairsFromXML(self.model, geometry, srdf_text(self.robot.name, disabled))
            return f"{len(disabled)} pairs disabled by MoveIt's rule (computed by the planner)"
        return "none"

    @property
    def n_pairs(self) -> int:
        """Number of pairs checked (self-collision and robot-obstacle)."""
        return len(self.pair_names)

    def summary(self) -> str:
        """One line: geometries, pairs, obstacles, where the disabled pairs came from."""
        return (
            f"{self.geometry_model.ngeoms} geometries, {self.n_pairs} pairs "
            f"({self.n_pairs - self.obstacle_pairs} self, {self.obstacle_pairs} with {len(self.scene_names)} "
            f"obstacles); disabled pairs from {self.srdf_source}"
        )

    def geometry_copy(self) -> pin.GeometryModel:
        """A copy of the geometry model with its pairs (for a method that needs one, e.g. pink)."""
        return self.geometry_model.copy()

    def _q_pin(self, q: np.ndarray) -> np.ndarray:
        out = np.empty(self.model.nq)
        for k in range(1, self.model.njoints):
            i = self.model.idx_qs[k]
            if self.model.nqs[k] == 1:
                out[i] = q[k - 1]
            else:  # continuous joint: (cos, sin)
                out[i], out[i + 1] = math.cos(q[k - 1]), math.sin(q[k - 1])
        return out

    def _place(self, geometry_data: pin.GeometryData) -> None:
        """Geometry placements from the joint placements of the last forward kinematics."""
        pin.updateGeometryPlacements(self.model, self.data, self.geometry_model, geometry_data)

    def check(self, q: Sequence[float], all_distances: bool = False) -> SampleCheck:
        """Check one configuration q (n,); see :class:`SampleCheck`.

        ``pin.computeCollisions`` with security margin ``cap`` finds the pairs that may be
        within ``cap``; only those are tested at the margin and at 0 (``pin.computeCollision``)
        and get a distance (``pin.computeDistance``). With ``all_distances``,
        ``pin.computeDistances`` gives every pair's distance.
        """
        pin.forwardKinematics(self.model, self.data, self._q_pin(np.asarray(q, dtype=float)))
        gm = self.geometry_model
        self._place(self._capped)
        near: list[int] = []
        if pin.computeCollisions(gm, self._capped, False):
            near = [k for k, result in enumerate(self._capped.collisionResults) if result.isCollision()]
        inside = contact = []
        if near:
            self._place(self._margin)
            inside = [k for k in near if pin.computeCollision(gm, self._margin, k)]
        if inside:
            self._place(self._contact)
            contact = [k for k in inside if pin.computeCollision(gm, self._contact, k)]
        distance, pair = math.inf, -1
        if all_distances and self.n_pairs:
            pair = int(pin.computeDistances(gm, self._capped))
            distance = float(self._capped.distanceResults[pair].min_distance)
        else:
            for k in near:
                d = pin.computeDistance(gm, self._capped, k).min_distance
                if d < distance:
                    distance, pair = float(d), k
        return SampleCheck(contact[0] if contact else -1, bool(inside), distance, pair)

    def first_collision(self, path: np.ndarray) -> tuple[float, tuple[str, str]] | None:
        """Where a joint path (m+1, n) first collides (security margin 0), or None: the cheap check alone.

        Returns:
            ``(at, pair)``: the fractional index into the path (``i + t``) and the pair's names.
        """
        samples, where = dense_path(path, self.max_joint_change)
        gm = self.geometry_model
        for q, at in zip(samples, where):
            pin.forwardKinematics(self.model, self.data, self._q_pin(q))
            self._place(self._contact)
            if pin.computeCollisions(gm, self._contact, True):
                k = next(i for i, r in enumerate(self._contact.collisionResults) if r.isCollision())
                return float(at), self.pair_names[k]
        return None

    def audit(self, path: np.ndarray) -> PathAudit:
        """Check a joint path (m+1, n) densely; see the module docstring."""
        samples, where = dense_path(path, self.max_joint_change)
        if self.n_pairs == 0:
            return PathAudit(len(samples), False, ("", ""), math.nan, (0, 0), False, math.inf, ("", ""))
        collides, violation = False, False
        first, first_at = -1, math.nan
        best, best_pair = math.inf, -1
        for q, at in zip(samples, where):
            sample = self.check(q)
            violation |= sample.within_margin
            if sample.contact >= 0 and not collides:
                collides, first, first_at = True, sample.contact, float(at)
            if sample.pair >= 0 and sample.distance < best:
                best, best_pair = sample.distance, sample.pair
        if best_pair < 0:  # nothing within cap anywhere: the clearance at the path's own configurations
            for q in np.atleast_2d(np.asarray(path, dtype=float)):
                sample = self.check(q, all_distances=True)
                if sample.distance < best:
                    best, best_pair = sample.distance, sample.pair
        return PathAudit(
            samples=len(samples),
            collides=collides,
            collision_pair=self.pair_names[first] if collides else ("", ""),
            collision_at=first_at,
            collision_joints=self.pair_joints[first] if collides else (0, 0),
            margin_violation=violation,
            min_distance=best,
            min_pair=self.pair_names[best_pair] if best_pair >= 0 else ("", ""),
        )
