"""Collision model of a :class:`~planner.robot.Robot`: geometry, disabled pairs, checks, distances, motion bounds.

The geometry is the URDF's ``<collision>`` elements, read by Pinocchio into a coal
``GeometryModel`` and reduced exactly as ``Robot`` reduces its kinematic model
(``pin.buildReducedModel`` with the locked joints at their values): bodies of locked joints
(Baxter's right arm, head, torso, pedestal) become fixed obstacles, and bodies below a planned
joint move with it. Pairs that can never change are not checked: geometries fixed to the same
joint (two fixed bodies, or two bodies rigidly attached), and the pairs the robot's SRDF
disables (``pin.removeCollisionPairs``). A robot without an SRDF (or whose SRDF disables
nothing) gets its disabled pairs computed as MoveIt's setup assistant does
(:func:`disabled_pairs`); :func:`planner.srdf.write_srdf` saves them.

:class:`CollisionChecker` binds the model to a :class:`~planner.scene.Scene` and answers, for
planned-joint configurations ``q`` (n,) like ``robot.fk`` takes, in the robot's *base* frame
(metres): which pairs collide, the clearance, per-pair distances with nearest points and
normals, how far each body can move along a joint-space segment, and whether a whole segment
keeps a margin (conservative advancement, guaranteed between samples).

By default the robot's collision meshes are replaced by their convex hulls
(:func:`build_collision_model`): conservative, and ~100× cheaper to measure.

Bodies are named by their URDF *link* (a link with several collision elements appears in
several pairs under the same name) and obstacles by their scene name. Distances are coal's:
signed for pairs of convex shapes (boxes, spheres, cylinders, capsules, convex hulls: a
negative value is the penetration depth, from GJK/EPA); a triangle mesh (a scene's mesh
obstacle, or the robot's with ``convex=False``) is a surface, so for a pair with one the
distance is to its triangles (negative, but not the depth, when a shape crosses them; a shape
wholly inside a closed mesh is not in contact) and two meshes in contact report 0. (coal 3.0.3
reports a sphere whose centre is inside a cylinder as leaving through the side even where a cap
is nearer: a depth too large, by up to the sphere's radius; distances outside contact are right.)
With the compiled kernels (:mod:`planner.accel`), the checks the planner makes at every step —
a step's distance rows, the motion guard's bisection, the search for a path's clearance — measure
shapes with :mod:`planner.gjk` (certified lower bounds, no Python call a pair; in
:mod:`planner.distance_kernels`); a guard's refusal and the clearance a plan reports are still
coal's numbers.
"""

from __future__ import annotations

import logging
import math
import time
import warnings
import weakref
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import coal
import numpy as np
import pinocchio as pin

from planner import bounds as bounds_numpy
from planner.errors import CollisionError, InvalidOptionError, SceneError
from planner.scene import Box, Cylinder, Mesh, Obstacle, Scene, Sphere
from planner.srdf import REASONS, DisabledPair, read_srdf, srdf_text, write_srdf

if TYPE_CHECKING:
    from planner.robot import Robot

logger = logging.getLogger(__name__)

__all__ = [
    "CollisionModel",
    "CollisionChecker",
    "Distances",
    "MotionCheck",
    "DisabledPair",
    "build_collision_model",
    "disabled_pairs",
    "read_srdf",
    "srdf_text",
    "write_srdf",
    "point_jacobian",
    "DEFAULT_SAMPLES",
]

#: Random configurations :func:`disabled_pairs` samples for the "Never" test (MoveIt's setup
#: assistant uses 10000; 1000 keeps a robot without SRDF usable in about a second).
DEFAULT_SAMPLES = 1000
#: Samples of the "Always" test and the fraction of them in collision it needs (MoveIt's values).
ALWAYS_SAMPLES = 100
ALWAYS_FRACTION = 0.95
#: Slack [m] taken off every computed distance before it certifies anything (GJK's tolerance),
#: plus RELATIVE_SLACK of the distance: coal's default GJK criterion is relative (1e-6), and on
#: Baxter its distances of pairs 1–3 m apart were up to 3.3e-6 m above the converged ones.
DISTANCE_SLACK = 1e-6
RELATIVE_SLACK = 3e-6
#: Pairs whose cached bound, carried over a step by the static bound alone, stays above this [m]
#: keep that bound; the others get the tighter rate (:func:`planner.bounds.carry_bounds`).
TIGHT_WITHIN = 0.15
#: The planner's motion guard (:meth:`CollisionChecker._motion`): the smallest motion bound [m] an
#: interval is split to, and its budget of distance computations.
GUARD_RESOLUTION = 1e-4
GUARD_MAX_QUERIES = 20_000


def certified(distance: Any) -> Any:
    """A lower bound [m] on the true distance from coal's computed one ``distance`` (finite float or array).

    d − DISTANCE_SLACK − RELATIVE_SLACK·|d|.
    """
    return distance - DISTANCE_SLACK - RELATIVE_SLACK * abs(distance)


@dataclass(frozen=True)
class Distances:
    """Distances of some active pairs at one configuration; arrays are over those pairs (P).

    Attributes:
        pairs: (P,) indices into the checker's ``pair_names``.
        distance: (P,) coal's distance [m] (negative: penetration, see the module docstring).
        point_a, point_b: (P, 3) nearest points on body a and body b, base frame [m].
        normal: (P, 3) unit vector from a to b (``point_b ≈ point_a + distance * normal``),
            also in penetration; where coal gives none (two meshes in contact) the direction
            between the bodies' bounding-box centres.
        joint_a, joint_b: (P,) the planned joint (1..n, ``robot.joint_names[k - 1]``) whose
            motion carries each body, 0 for a fixed body or an obstacle.
    """

    pairs: np.ndarray
    distance: np.ndarray
    point_a: np.ndarray
    point_b: np.ndarray
    normal: np.ndarray
    joint_a: np.ndarray
    joint_b: np.ndarray


class MotionCheck(NamedTuple):
    """Whether the straight joint-space segment q_a → q_b keeps every active pair at ≥ margin.

    (A named tuple: the planner makes one a step, and a frozen dataclass costs 1.5 µs to make.)

    Attributes:
        clear: True when certified: no pair comes closer than the margin anywhere on the segment.
        min_distance: when clear, a certified lower bound [m] on every pair's distance over the
            segment (≥ margin; often well below the true clearance, which ``clearance`` gives);
            when not clear, the distance found below the margin, or the best lower bound where
            the margin could not be certified within the resolution or the query budget.
        pair: names of the pair that sets ``min_distance`` (``("", "")`` without pairs).
        pair_index: its index in the checker's ``pair_names`` (-1 without pairs).
        at: when not clear, the fraction of the segment (0..1) where the margin fails; else None.
        queries: coal distance computations done by this call.
        reason: ``"clear"``, ``"violated"`` (a distance below the margin was found),
            ``"unresolved"`` (not certified within the resolution) or ``"budget"`` (query limit).
    """

    clear: bool
    min_distance: float
    pair: tuple[str, str]
    pair_index: int
    at: float | None
    queries: int
    reason: str


class RowsOrCheck(NamedTuple):
    """What :meth:`CollisionChecker._rows_or_carry` found at a step's configuration q.

    Attributes:
        touching: two shapes touch at q: nothing else is meaningful (coal measures the rows).
        pairs: (m,) the pairs of the rows (indices into the checker's pairs).
        rows: ``(G, h, push)`` of those pairs (:func:`planner.avoidance.distance_rows`), None when m = 0.
        measured: distances GJK computed.
        lowest: a lower bound [m] on every pair's distance at q.
        check: without rows, the first check of the step (None: not made).
    """

    touching: bool
    pairs: np.ndarray
    rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    measured: int
    lowest: float
    check: MotionCheck | None


#: :func:`planner.distance_kernels.rows_or_carry`'s outcomes this module reads (tested equal to them).
_CARRIED, _TOUCHING = 1, 3


# ---------------------------------------------------------------------------------------------
# geometry
# ---------------------------------------------------------------------------------------------
def _urdf_geometry(robot: Robot) -> pin.GeometryModel:
    """The URDF's collision geometry on the full model."""
    try:
        return pin.buildGeomFromUrdf(
            robot.full_model, str(robot.urdf_path), pin.GeometryType.COLLISION, package_dirs=list(robot.package_dirs)
        )
    except (RuntimeError, ValueError, OSError) as err:
        first = str(err).strip().splitlines()[-1] if str(err).strip() else type(err).__name__
        raise CollisionError(
            f"cannot read the collision geometry of {str(robot.urdf_path)!r} (package dirs {robot.package_dirs}): "
            f"{first}"
        ) from err


def _convex_hulls(gm: pin.GeometryModel) -> int:
    """Replace every triangle mesh of ``gm`` by its convex hull (qhull via coal); return how many.

    A mesh qhull cannot wrap (flat or degenerate) stays a triangle mesh, with a warning.
    """
    import coal

    count = 0
    for g in gm.geometryObjects:
        if isinstance(g.geometry, coal.BVHModelBase):
            mesh = g.geometry
            try:
                mesh.buildConvexHull(True, "Qt")
            except (RuntimeError, ValueError) as err:
                logger.warning("collision mesh %s kept as triangles: no convex hull (%s)", g.name, err)
                continue
            g.geometry = mesh.convex
            count += 1
    return count


def _link_of(model: pin.Model, geom: pin.GeometryObject) -> str:
    return model.frames[geom.parentFrame].name


def _bounding_sphere(geometry: Any) -> tuple[np.ndarray, float]:
    """Centre (3,) and radius [m] of a sphere holding the shape, in the shape's own frame."""
    import coal

    if isinstance(geometry, coal.Sphere):
        return np.zeros(3), float(geometry.radius)
    if isinstance(geometry, coal.Box):
        return np.zeros(3), float(np.linalg.norm(geometry.halfSide))
    if isinstance(geometry, (coal.Cylinder, coal.Cone)):
        return np.zeros(3), math.hypot(geometry.radius, geometry.halfLength)
    if isinstance(geometry, coal.Capsule):
        return np.zeros(3), float(geometry.radius + geometry.halfLength)
    vertices = None
    if hasattr(geometry, "vertices") and getattr(geometry, "num_vertices", 0):
        vertices = np.asarray(geometry.vertices(), dtype=float).reshape(-1, 3)
    elif hasattr(geometry, "points") and getattr(geometry, "num_points", 0):
        vertices = np.asarray(geometry.points(), dtype=float).reshape(-1, 3)
    geometry.computeLocalAABB()
    centre = np.array(geometry.aabb_center, dtype=float)
    if vertices is not None and len(vertices):
        return centre, float(np.max(np.linalg.norm(vertices - centre, axis=1)))
    return centre, float(geometry.aabb_radius)


class _ChainBounds:
    """Per-geometry radii r_gj for the displacement bound of Schwarzer, Saha & Latombe (2005).

    A point x of a geometry carried by planned joint k moves, along a joint-space path, at
    ‖ẋ‖ ≤ Σ_{j≤k} r_j |q̇_j| with r_j an upper bound on x's distance from joint j's axis
    (revolute) and r_j = 1 (prismatic). With p_j joint j's origin (on its axis),
    |x − p_j| ≤ Σ_{i=j+1..k} |p_i − p_{i−1}| + |x − p_k|, where |p_i − p_{i−1}| ≤ ‖t_i‖ (+ |q_i|
    if joint i is prismatic), t_i the joint placement's translation, and |x − p_k| ≤ ‖c‖ + ρ for
    the geometry's bounding sphere (c, ρ) in joint k's frame. For j = k (revolute) the distance
    from the axis itself is used: ‖c − (c·a)a‖ + ρ. Integrating over the straight segment gives
    ‖x(q_b) − x(q_a)‖ ≤ Σ_j r_j |q_b,j − q_a,j| for every point of the path.
    The radii hold in every configuration, so the bound holds between any two configurations.
    """

    def __init__(self, model: pin.Model, geometries: Sequence[pin.GeometryObject], n: int) -> None:
        self.n = n
        self.joint = np.zeros(0, dtype=int)
        self.has_prismatic = False
        self._radii = self._reach_radii = np.zeros((0, n))
        self.centre, self.radius = np.zeros((0, 3)), np.zeros(0)
        if not geometries:  # nothing moves
            return
        if model.njoints - 1 != n:
            raise CollisionError(
                f"collision bounds need one model joint per planned joint; the model has {model.njoints - 1}, not {n}"
            )
        for i in range(1, model.njoints):
            if model.parents[i] != i - 1 or model.nvs[i] != 1:
                raise CollisionError(
                    f"collision bounds need a serial chain of 1-dof joints; joint {model.names[i]!r} has parent "
                    f"{model.names[model.parents[i]]!r} and {model.nvs[i]} dof"
                )
        data = model.createData()
        q0 = pin.neutral(model)
        pin.computeJointJacobians(model, data, q0)
        self.prismatic = np.zeros(n, dtype=bool)
        axes = np.zeros((n, 3))
        for i in range(1, model.njoints):
            # [v; ω] in joint i's frame (a flat (6,) array for a one-joint model)
            S = pin.getJointJacobian(model, data, i, pin.LOCAL).reshape(6, -1)[:, model.idx_vs[i]]
            self.prismatic[i - 1] = np.linalg.norm(S[3:]) < 1e-12
            axes[i - 1] = S[:3] if self.prismatic[i - 1] else S[3:]
        self.axes = axes  # (n, 3) each joint's unit axis in its own frame
        self.link_length = np.array([np.linalg.norm(model.jointPlacements[i].translation) for i in range(1, n + 1)])
        lower = np.array([model.lowerPositionLimit[model.idx_qs[i]] for i in range(1, n + 1)])
        upper = np.array([model.upperPositionLimit[model.idx_qs[i]] for i in range(1, n + 1)])
        self.limit_extent = np.where(self.prismatic, np.maximum(np.abs(lower), np.abs(upper)), 0.0)
        G = len(geometries)
        self.joint = np.array([g.parentJoint for g in geometries], dtype=int)
        self.reach = np.zeros(G)  # ‖c‖ + ρ in the joint frame
        self.own_radius = np.zeros(G)  # distance from the own (revolute) axis
        self.centre = np.zeros((G, 3))  # bounding-sphere centre c in the carrying joint's frame
        self.radius = np.zeros(G)  # its radius ρ
        for gi, g in enumerate(geometries):
            k = self.joint[gi]
            if k == 0:
                continue
            centre, radius = _bounding_sphere(g.geometry)
            c = g.placement.act(centre)
            self.centre[gi], self.radius[gi] = c, radius
            a = axes[k - 1]
            self.reach[gi] = np.linalg.norm(c) + radius
            self.own_radius[gi] = np.linalg.norm(c - np.dot(c, a) * a) + radius
        self.has_prismatic = bool(self.prismatic.any())
        self._radii = self.radii(self.limit_extent)
        self._reach_radii = self.radii(self.limit_extent, own_axis=False)

    def radii(self, extent: np.ndarray, own_axis: bool = True) -> np.ndarray:
        """(G, n) radii for prismatic joints whose |q| stays within ``extent`` (n,) [m].

        With ``own_axis=False`` the carrying joint's entry is the distance from its origin
        (‖c‖ + ρ) instead of from its axis: R_j ≥ |x − p_j| for every j, as the second-order
        bound of :meth:`CollisionChecker._rates` needs.
        """
        seg = self.link_length + np.where(self.prismatic, extent, 0.0)  # bound on |p_i − p_{i−1}|
        cum = np.concatenate(([0.0], np.cumsum(seg)))  # cum[i] = Σ_{m≤i} seg_m (joint i = 1..n)
        R = np.zeros((len(self.joint), self.n))
        for gi, k in enumerate(self.joint):
            if k == 0:
                continue
            j = np.arange(1, k + 1)
            r = cum[k] - cum[j] + self.reach[gi]  # Σ_{i=j+1..k} seg_i + ‖c‖ + ρ
            if own_axis:
                r[k - 1] = self.own_radius[gi]
            r[self.prismatic[:k]] = 1.0
            R[gi, :k] = r
        return R

    def matrix(self, *configurations: np.ndarray, own_axis: bool = True) -> np.ndarray:
        """Static radii (G, n) valid between any of ``configurations`` ((n,) or (m, n) arrays)."""
        if self.has_prismatic:
            reach = np.max([np.abs(np.atleast_2d(c)[:, self.prismatic]).max(axis=0) for c in configurations], axis=0)
            if np.any(reach > self.limit_extent[self.prismatic]):
                extent = self.limit_extent.copy()
                extent[self.prismatic] = np.maximum(extent[self.prismatic], reach)
                return self.radii(extent, own_axis)
        return self._radii if own_axis else self._reach_radii


# ---------------------------------------------------------------------------------------------
# disabled pairs, as MoveIt's setup assistant computes them
# ---------------------------------------------------------------------------------------------
def _random_full_configurations(model: pin.Model, rng: np.random.Generator, count: int) -> np.ndarray:
    """(count, nq) uniform configurations of a model of 1-dof joints (continuous ones in [−π, π])."""
    out = np.empty((count, model.nq))
    for j in range(1, model.njoints):
        i, nq = model.idx_qs[j], model.nqs[j]
        if nq == 0:  # a mimic joint: it follows its leader
            continue
        if nq == 1:
            lo, hi = model.lowerPositionLimit[i], model.upperPositionLimit[i]
            lo, hi = (lo if math.isfinite(lo) else -math.pi), (hi if math.isfinite(hi) else math.pi)
            out[:, i] = rng.uniform(lo, hi, count)
        elif nq == 2 and model.nvs[j] == 1:
            angle = rng.uniform(-math.pi, math.pi, count)
            out[:, i], out[:, i + 1] = np.cos(angle), np.sin(angle)
        else:
            raise CollisionError(f"joint {model.names[j]!r} has {nq} coordinates; only 1-dof joints can be sampled")
    return out


def _adjacent_links(robot: Robot, geometry_links: set[str], model: pin.Model, gm: pin.GeometryModel) -> set:
    """Adjacent link pairs: parent and child in the URDF tree, or rigidly attached.

    Links without collision geometry are skipped (their parent and children become adjacent,
    as in MoveIt); links on the same joint of the full model are rigidly attached.
    """
    from planner.urdf import read_urdf

    parent = {j.child: j.parent for j in read_urdf(robot.urdf_path).joints.values()}
    adjacent = set()
    for link in geometry_links:
        up = parent.get(link)
        while up is not None and up not in geometry_links:
            up = parent.get(up)
        if up is not None:
            adjacent.add(frozenset((link, up)))
    by_joint: dict[int, set[str]] = {}
    for g in gm.geometryObjects:
        by_joint.setdefault(g.parentJoint, set()).add(_link_of(model, g))
    for links in by_joint.values():
        ordered = sorted(links)
        adjacent.update(frozenset((a, b)) for i, a in enumerate(ordered) for b in ordered[i + 1 :])
    return adjacent


def disabled_pairs(
    robot: Robot, samples: int = DEFAULT_SAMPLES, seed: int = 0, convex: bool = False
) -> list[DisabledPair]:
    """Compute the link pairs not worth checking, the way MoveIt's setup assistant does.

    Over the *whole* robot (every joint of the URDF, not only the planned chain, so the result
    describes the robot and serves any chain of it), in this order:

    * ``Adjacent``: parent and child links in the URDF tree, skipping links without collision
      geometry (their parent and children become adjacent), and links rigidly attached to
      each other (connected by fixed joints only);
    * ``Default``: in collision at the neutral configuration (zeros, clipped into the limits);
    * ``Always``: in collision in at least 95 % of the first 100 random configurations;
    * ``Never``: in collision in none of ``samples`` random configurations.

    Configurations are uniform within the URDF limits (continuous joints in [−π, π]), from a
    seeded generator, so the result is reproducible. The time is bounded by ``samples`` times
    the pairs still undecided (pairs are dropped from the sampling once decided); measured
    0.3–1.5 s per robot for 1000 samples (see ``scripts/collision_benchmark.py``).

    Args:
        robot: the robot (its URDF and full model are used).
        samples: random configurations for the "Never" test, 1 to 1,000,000.
        seed: seed of the generator.
        convex: test the convex hulls of the meshes instead of the meshes (as the collision
            model checks them by default); MoveIt tests the meshes.

    Returns:
        The disabled pairs, each ``(link_a, link_b, reason)``, adjacent first.

    Raises:
        InvalidOptionError: ``samples`` is not a whole number in range.
        CollisionError: the geometry cannot be read.
    """
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or not 1 <= samples <= 1_000_000:
        raise InvalidOptionError(f"samples {samples!r} must be a whole number from 1 to 1000000")
    start = time.perf_counter()
    model = robot.full_model
    gm = _urdf_geometry(robot)
    if gm.ngeoms == 0:
        return []
    if convex:
        _convex_hulls(gm)
    gm.addAllCollisionPairs()
    links = [_link_of(model, g) for g in gm.geometryObjects]
    adjacent = _adjacent_links(robot, set(links), model, gm)
    # Candidate link pairs (in a stable order) and the geometry pairs behind each.
    order: dict[frozenset, int] = {}
    names: list[tuple[str, str]] = []
    geometry_pairs: list[list[int]] = []
    for index, cp in enumerate(gm.collisionPairs):
        a, b = links[cp.first], links[cp.second]
        if a == b:
            continue
        key = frozenset((a, b))
        if key not in order:
            order[key] = len(names)
            names.append((a, b) if a < b else (b, a))
            geometry_pairs.append([])
        geometry_pairs[order[key]].append(index)
    reason: dict[int, str] = {}
    for key in adjacent:
        if len(key) == 2:
            a, b = sorted(key)
            if key not in order:
                order[key] = len(names)
                names.append((a, b))
                geometry_pairs.append([])
            reason[order[key]] = "Adjacent"

    data = model.createData()
    gd = pin.GeometryData(gm)

    def colliding(q: np.ndarray, candidates: Iterable[int]) -> list[int]:
        pin.computeCollisions(model, data, gm, gd, q, False)
        results = gd.collisionResults
        return [p for p in candidates if any(results[i].isCollision() for i in geometry_pairs[p])]

    def deactivate(p: int) -> None:
        for i in geometry_pairs[p]:
            gd.deactivateCollisionPair(i)

    for p in reason:
        deactivate(p)
    neutral = np.clip(pin.neutral(model), model.lowerPositionLimit, model.upperPositionLimit)
    undecided = [p for p in range(len(names)) if p not in reason]
    for p in colliding(neutral, undecided):
        reason[p] = "Default"
        deactivate(p)
    undecided = [p for p in undecided if p not in reason]

    rng = np.random.default_rng(seed)
    always_samples = min(ALWAYS_SAMPLES, samples)
    allowed_misses = int(math.floor((1.0 - ALWAYS_FRACTION) * always_samples + 1e-9))
    hits = dict.fromkeys(undecided, 0)
    active = set(undecided)
    for s, q in enumerate(_random_full_configurations(model, rng, samples)):
        if not active:
            break
        for p in colliding(q, active):
            hits[p] += 1
        if s < always_samples:
            done = [p for p in active if hits[p] > 0 and (s + 1 - hits[p]) > allowed_misses]
        else:
            done = [p for p in active if hits[p] > 0]
        if s + 1 == always_samples:
            for p in list(active):
                if hits[p] >= always_samples - allowed_misses:
                    reason[p] = "Always"
                    done.append(p)
        for p in set(done):
            active.discard(p)
            deactivate(p)
    for p in active:
        if hits[p] == 0:
            reason[p] = "Never"
    result = [DisabledPair(*names[p], reason[p]) for p in sorted(reason, key=lambda p: (REASONS.index(reason[p]), p))]
    logger.info(
        "disabled pairs of %s: %s in %.2f s (%d samples)",
        robot.name,
        ", ".join(f"{sum(1 for r in result if r.reason == k)} {k}" for k in REASONS),
        time.perf_counter() - start,
        samples,
    )
    return result


# ---------------------------------------------------------------------------------------------
# the model
# ---------------------------------------------------------------------------------------------
class CollisionModel:
    """The collision geometry of a robot's planned chain, with the pairs worth checking.

    Build it with :func:`build_collision_model` (``robot.collision_model`` does, lazily).

    Attributes:
        robot: the robot it belongs to.
        geometry_model: the reduced ``pin.GeometryModel``; its ``collisionPairs`` are the
            self-collision pairs checked (after the SRDF).
        srdf_path: the SRDF used, or None when the disabled pairs were computed.
        source: ``"srdf"``, ``"computed"`` or ``"none"`` (no collision geometry).
        convex: True when the URDF's meshes were replaced by their convex hulls.
        disabled: the computed disabled pairs (empty when an SRDF was used).
        candidate_pairs: pairs of geometries on different joints, before the SRDF.
        build_time: seconds taken to build it.
    """

    def __init__(
        self,
        robot: Robot,
        geometry_model: pin.GeometryModel,
        srdf_path: Path | None,
        source: str,
        disabled: Sequence[DisabledPair],
        candidate_pairs: int,
        build_time: float,
        convex: bool = False,
    ) -> None:
        """Wrap a built geometry model; use :func:`build_collision_model`."""
        self.robot = robot
        self.convex = convex
        self.geometry_model = geometry_model
        self.srdf_path = srdf_path
        self.source = source
        self.disabled = tuple(disabled)
        self.candidate_pairs = candidate_pairs
        self.build_time = build_time
        self.link_names = tuple(_link_of(robot.model, g) for g in geometry_model.geometryObjects)
        self.bounds = _ChainBounds(robot.model, list(geometry_model.geometryObjects), robot.n)
        self._checkers: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
        self._self_checkers: dict[bool, CollisionChecker] = {}

    @property
    def has_geometry(self) -> bool:
        """True when the URDF has collision geometry."""
        return self.geometry_model.ngeoms > 0

    @property
    def n_geometries(self) -> int:
        """Number of collision geometries of the whole robot (fixed ones included)."""
        return self.geometry_model.ngeoms

    @property
    def n_pairs(self) -> int:
        """Number of self-collision pairs checked."""
        return len(self.geometry_model.collisionPairs)

    def shape_counts(self) -> dict[str, int]:
        """How many geometries of each coal type (``Box``, ``Cylinder``, ``BVHModelOBBRSS``, ...)."""
        counts: dict[str, int] = {}
        for g in self.geometry_model.geometryObjects:
            kind = type(g.geometry).__name__
            counts[kind] = counts.get(kind, 0) + 1
        return counts

    def checker(self, scene: Scene | None = None, self_collision: bool = True) -> CollisionChecker:
        """A new :class:`CollisionChecker` for ``scene``.

        The scene's obstacles are copied: later changes to the scene do not reach this checker.
        """
        return CollisionChecker(self, scene=scene, self_collision=self_collision)

    def cached_checker(self, scene: Scene | None = None, self_collision: bool = True) -> CollisionChecker:
        """The checker of ``scene``, built once and reused until the scene changes."""
        if scene is None:
            checker = self._self_checkers.get(self_collision)
            if checker is None:
                checker = self._self_checkers[self_collision] = self.checker(None, self_collision)
            return checker
        entry = self._checkers.get(scene)
        if entry is not None and entry[0] is scene.obstacles and entry[1] == self_collision:
            return entry[2]
        checker = self.checker(scene, self_collision)
        self._checkers[scene] = (scene.obstacles, self_collision, checker)
        return checker

    def __repr__(self) -> str:
        """Counts and source."""
        return (
            f"CollisionModel({self.robot.name!r}, {self.n_geometries} geometries, {self.n_pairs} pairs, "
            f"source={self.source!r}, convex={self.convex})"
        )


def build_collision_model(
    robot: Robot, convex: bool = True, samples: int = DEFAULT_SAMPLES, seed: int = 0
) -> CollisionModel:
    """Read the robot's collision geometry, reduce it like the robot's model, remove the disabled pairs.

    By default (``convex=True``) each collision mesh is replaced by its convex hull: the hull
    contains the mesh, so every distance is a lower bound on the mesh's (collisions are never
    missed; a concave part may report contact early), distances are signed (GJK/EPA) and
    ~100× cheaper than between triangle meshes (measured on panda and UR5: 0.1–0.3 ms against
    20–27 ms for all pairs). ``convex=False`` keeps the triangle meshes. Obstacle meshes of a
    scene are never replaced.

    Args:
        robot: the robot; its ``srdf_path`` (if any) names the disabled pairs.
        convex: replace the robot's collision meshes by their convex hulls.
        samples: for :func:`disabled_pairs`, used when there is no SRDF or it disables nothing.
        seed: for :func:`disabled_pairs`.

    Raises:
        CollisionError: unreadable geometry, or a reduced model that differs from the robot's.
    """
    start = time.perf_counter()
    full = robot.full_model
    gm_full = _urdf_geometry(robot)
    if gm_full.ngeoms == 0:
        model = CollisionModel(robot, pin.GeometryModel(), None, "none", (), 0, time.perf_counter() - start, convex)
        logger.info("collision model of %s: no collision geometry", robot.name)
        return model
    followers = [robot.model.names[j] for j in range(1, robot.model.njoints) if robot.model.nqs[j] == 0]
    if followers:  # mimic joints of a planned joint (they have no coordinate of their own)
        raise CollisionError(
            f"collision checking of a chain with mimic joints ({', '.join(followers)}) is not supported yet; "
            "plan a chain without them, or lock their leader"
        )
    kept = set(robot.model.names)
    lock_ids = [j for j in range(1, full.njoints) if full.names[j] not in kept]
    if lock_ids:
        reduced, gm = pin.buildReducedModel(full, gm_full, lock_ids, robot.full_q_reference)
    else:
        reduced, gm = full, gm_full
    if list(reduced.names) != list(robot.model.names) or reduced.nq != robot.model.nq:
        raise CollisionError(
            f"the reduced collision model's joints {list(reduced.names)[1:]} differ from the robot's "
            f"{list(robot.model.names)[1:]}"
        )
    if convex:
        _convex_hulls(gm)
    gm.addAllCollisionPairs()  # pairs of geometries on different joints only
    candidates = len(gm.collisionPairs)
    srdf = getattr(robot, "srdf_path", None)
    # (entries naming links this URDF lacks are skipped, as Pinocchio does)
    srdf_pairs = read_srdf(srdf, (f.name for f in full.frames), strict=False) if srdf is not None else []
    disabled: list[DisabledPair] = []
    if srdf_pairs:
        source = "srdf"
        pin.removeCollisionPairsFromXML(robot.model, gm, srdf_text(robot.name, srdf_pairs))
    else:
        if srdf is not None:
            logger.info("SRDF %s disables no pair: computing the disabled pairs", srdf)
        source, srdf = "computed", None
        disabled = disabled_pairs(robot, samples=samples, seed=seed, convex=convex)
        pin.removeCollisionPairsFromXML(robot.model, gm, srdf_text(robot.name, disabled))
    model = CollisionModel(robot, gm, srdf, source, disabled, candidates, time.perf_counter() - start, convex)
    logger.info("collision model of %s: %s in %.3f s", robot.name, model, model.build_time)
    return model


# ---------------------------------------------------------------------------------------------
# the checker
# ---------------------------------------------------------------------------------------------
def _obstacle_geometry(obstacle: Obstacle):
    import coal

    if isinstance(obstacle, Box):
        return coal.Box(*obstacle.size)
    if isinstance(obstacle, Sphere):
        return coal.Sphere(obstacle.radius)
    if isinstance(obstacle, Cylinder):
        return coal.Cylinder(obstacle.radius, obstacle.length)
    if isinstance(obstacle, Mesh):
        return obstacle.geometry()
    raise SceneError(f"obstacle {obstacle.name!r}: unknown shape {type(obstacle).__name__}")


def _margin(margin: float) -> float:
    try:
        m = float(margin)
    except (TypeError, ValueError) as err:
        raise InvalidOptionError(f"margin {margin!r} is not a number; expected a distance >= 0 (m)") from err
    if not (math.isfinite(m) and m >= 0.0):
        raise InvalidOptionError(f"margin {margin!r} must be a finite distance >= 0 (m)")
    return m


class CollisionChecker:
    """Collision queries of one robot in one scene; stateful (it caches distances between calls).

    It owns a copy of the robot's geometry model with the scene's obstacles added as fixed
    geometries (placed at ``oMbase · pose``: Pinocchio's world is the URDF root, scene poses are
    in ``robot.base``'s frame), its own Pinocchio and geometry data, and the active pairs:
    the robot's self-collision pairs (when ``self_collision``) and every moving robot geometry
    against every obstacle. Obstacles are never checked against each other nor against fixed
    robot bodies. Not thread-safe: use one checker per thread.

    Attributes:
        pair_names: (body_a, body_b) of each active pair: link names, obstacles by scene name;
            body a is always a robot link.
        geometry_names: name of each geometry (robot geometries, then ``scene/<name>``).
        geometry_joints: (G,) the planned joint (1..n) carrying each geometry, 0 when fixed.
    """

    def __init__(self, model: CollisionModel, scene: Scene | None = None, self_collision: bool = True) -> None:
        """Bind ``model`` to ``scene``; see :meth:`CollisionModel.checker`."""
        robot = model.robot
        self.robot = robot
        self.collision_model = model
        self.scene_names = scene.names if scene is not None else ()
        self.self_collision = bool(self_collision)
        self._model = robot.model
        self._data = robot.model.createData()
        gm = model.geometry_model.copy()
        gm.removeAllCollisionPairs()
        robot_count = gm.ngeoms
        names = list(model.link_names)
        clash = sorted(set(self.scene_names) & {f.name for f in robot.model.frames})
        if clash:
            raise SceneError(f"obstacle name {clash[0]!r} is also a robot link or frame name; rename the obstacle")
        oMbase = pin.SE3(robot.base_pose)
        for obstacle in scene or ():
            placement = oMbase * pin.SE3(np.asarray(obstacle.pose))
            geom = pin.GeometryObject(f"scene/{obstacle.name}", 0, 0, placement, _obstacle_geometry(obstacle))
            gm.addGeometryObject(geom)
            names.append(obstacle.name)
        pairs = []
        if self_collision:
            pairs = [(cp.first, cp.second) for cp in model.geometry_model.collisionPairs]
        moving = [i for i in range(robot_count) if gm.geometryObjects[i].parentJoint != 0]
        pairs += [(i, o) for i in moving for o in range(robot_count, gm.ngeoms)]
        for a, b in pairs:
            gm.addCollisionPair(pin.CollisionPair(a, b))
        self._gm = gm
        for g in gm.geometryObjects:
            g.geometry.computeLocalAABB()  # (for GJK's bounding-volume initial guess, _geometry_data)
        self._names = names
        self.geometry_names = tuple(g.name for g in gm.geometryObjects)
        self.geometry_joints = np.array([g.parentJoint for g in gm.geometryObjects], dtype=int)
        self.geometry_joints.setflags(write=False)
        self._geometry_joint = self.geometry_joints.copy()  # (writable: the compiled kernels take no read-only arrays)
        self._pairs = np.array([(cp.first, cp.second) for cp in gm.collisionPairs], dtype=int).reshape(-1, 2)
        self._gd = self._geometry_data()
        self.pair_names: list[tuple[str, str]] = [(names[a], names[b]) for a, b in self._pairs]
        self._pair_joints = self._geometry_joint[self._pairs]  # (P, 2)
        self._centres = np.array([_bounding_sphere(g.geometry)[0] for g in gm.geometryObjects]).reshape(-1, 3)
        bounds = model.bounds
        self._bounds = bounds
        shared = self.geometry_joints[self._pairs].min(axis=1) if len(self._pairs) else np.zeros(0, dtype=int)
        self._relative_mask = (np.arange(1, robot.n + 1)[None, :] > shared[:, None]).astype(float)
        self._weights = self._pair_weights(bounds._radii)
        self._reach_weights = self._pair_weights(bounds._reach_radii)
        # For the first-order bound (_rates): the pair's "mover" is its body farther down the chain
        # (a robot link; the other may be fixed), seen moving in the other body's frame.
        pj = self.geometry_joints[self._pairs] if len(self._pairs) else np.zeros((0, 2), dtype=int)
        swap = pj[:, 1] > pj[:, 0]
        self._mover = np.where(swap, self._pairs[:, 1], self._pairs[:, 0])
        self._mover_joint = pj.max(axis=1)
        self._frame_joint = pj.min(axis=1)
        joints = np.arange(1, robot.n + 1)[None, :]
        self._between_mask = ((joints > self._frame_joint[:, None]) & (joints <= self._mover_joint[:, None])).astype(
            float
        )
        R = len(bounds.joint)
        self._mover_centre = np.zeros((len(self._pairs), 3))  # in the mover's joint frame
        self._mover_radius = np.zeros(len(self._pairs))
        robot_movers = self._mover < R
        self._mover_centre[robot_movers] = bounds.centre[self._mover[robot_movers]]
        self._mover_radius[robot_movers] = bounds.radius[self._mover[robot_movers]]
        # Proxies for a cheap lower bound at a configuration (_proxy_bounds): each geometry's bounding
        # sphere (centre in its joint's frame; fixed ones in the world), and fixed boxes as boxes.
        spheres = [_bounding_sphere(g.geometry) for g in gm.geometryObjects]
        self._proxy_centre = np.array([g.placement.act(c) for g, (c, _) in zip(gm.geometryObjects, spheres)]).reshape(
            -1, 3
        )
        self._proxy_radius = np.array([r for _, r in spheres])
        fixed_box = [g.parentJoint == 0 and isinstance(g.geometry, coal.Box) for g in gm.geometryObjects]
        box_index = np.cumsum(fixed_box) - 1
        self._box_rotation = np.array(
            [g.placement.rotation for g, b in zip(gm.geometryObjects, fixed_box) if b]
        ).reshape(-1, 3, 3)
        self._box_position = np.array(
            [g.placement.translation for g, b in zip(gm.geometryObjects, fixed_box) if b]
        ).reshape(-1, 3)
        self._box_half = np.array([g.geometry.halfSide for g, b in zip(gm.geometryObjects, fixed_box) if b]).reshape(
            -1, 3
        )
        is_box = np.array(fixed_box, dtype=bool)
        a_box, b_box = is_box[self._pairs[:, 0]], is_box[self._pairs[:, 1]]
        self._pair_box = np.where(
            b_box, box_index[self._pairs[:, 1]], np.where(a_box, box_index[self._pairs[:, 0]], -1)
        )
        self._pair_ball = np.where(b_box, self._pairs[:, 0], self._pairs[:, 1])  # the other body, as a sphere
        # the proxies' arrays, in the order planner.bounds' functions take them after the pairs
        self._proxies = (
            self._pairs,
            self._geometry_joint,
            self._proxy_centre,
            self._proxy_radius,
            self._pair_box,
            self._pair_ball,
            self._box_rotation,
            self._box_position,
            self._box_half,
        )
        self._every_pair = np.arange(len(self._pairs))
        self._kernels: Any = bounds_numpy  # planner.bounds, or the compiled twins (use_kernels)
        self._kernel_shapes: tuple | None = None  # the compiled guard's geometry (_shape_table), once asked for
        self._measurable = False  # whether planner.gjk measures every pair (then a path's clearance is compiled too)
        self._frames_key: bytes | None = None
        self._frames = np.zeros((robot.n + 1, 4, 4))
        self._jacobian = np.zeros((6, robot.n))
        # the chain for the compiled forward kinematics: each joint's placement in its parent and its axis
        chain = [pin.SE3.Identity()] * robot.n
        if model.robot.model.njoints - 1 == robot.n:
            chain = [robot.model.jointPlacements[j] for j in range(1, robot.n + 1)]
        self._chain_placements = np.array([M.homogeneous for M in chain]).reshape(robot.n, 4, 4)
        self._chain_axes = self._bounds.axes.copy() if len(self._bounds.joint) else np.zeros((robot.n, 3))
        self._chain_prismatic = (
            self._bounds.prismatic.copy() if len(self._bounds.joint) else np.zeros(robot.n, dtype=bool)
        )
        P, n = len(self._pairs), robot.n
        self._anchor_q = np.zeros((P, n))
        self._anchor_d = np.full(P, -np.inf)  # a lower bound on the pair's distance at _anchor_q; -inf: unknown
        self._anchor_exact = np.zeros(P, dtype=bool)  # whether _anchor_d is a computed distance (less the slack)
        self._anchor_key: bytes | None = None  # q.tobytes() when every pair's anchor is that q
        self._anchor_all = np.zeros(n)  # that q
        self._anchor_pending = False  # whether _anchor_q still has to be set to it (_anchors)
        # carry_bounds' outputs (the pairs left to check, their bounds and rates), reused step to step
        self._carried = (np.empty(P, np.int64), np.empty(P), np.empty(P, bool), np.empty(P), np.empty(P), np.empty(P))
        # the pairs whose rates are one computation (carry_bounds makes it once); none shared where a
        # prismatic joint makes the weights depend on the segment
        if self._bounds.has_prismatic:
            self._groups = (np.arange(P, dtype=np.int64), np.arange(P, dtype=np.int64))
        else:
            self._groups = bounds_numpy.rate_groups(
                self._weights,
                self._reach_weights,
                self._mover_joint,
                self._frame_joint,
                self._mover_centre,
                self._mover_radius,
            )
        # _rows_or_carry's frames and Jacobian, its rows' buffers and its static arguments (made on first use)
        self._step_buffers: tuple | None = None
        self._row_buffers: tuple = ()
        self._chain: tuple = ()
        self._movers: tuple = ()
        self._security_margin = 0.0
        self._placed: bytes | None = None
        baseMo = oMbase.inverse()
        self._base_rot = baseMo.rotation.copy()
        self._base_pos = baseMo.translation.copy()
        self._base_is_world = bool(np.array_equal(self._base_rot, np.eye(3)) and not self._base_pos.any())

    # ---------------------------------------------------------------- basics
    def _geometry_data(self) -> pin.GeometryData:
        """A ``pin.GeometryData`` whose distance queries start GJK from the shapes' bounding boxes.

        Pinocchio's default warm-starts each pair from its last query (GJK's cached guess and
        support hints), so the same configuration gave distances up to ~2e-6 m apart after other
        queries; with the bounding-volume guess a distance depends on the configuration only
        (checked bit for bit on Baxter, panda and UR5), and the queries were as fast or faster
        (1.4, 3.9, 5.9 µs against 1.6, 6.1, 13.9 µs). A pair with a triangle mesh starts from
        GJK's fixed default guess instead.
        """
        gd = pin.GeometryData(self._gm)
        objects = self._gm.geometryObjects
        for request, (a, b) in zip(gd.distanceRequests, self._pairs.tolist()):
            mesh = isinstance(objects[a].geometry, coal.BVHModelBase) or isinstance(
                objects[b].geometry, coal.BVHModelBase
            )
            # (a triangle mesh's leaf triangles have no bounding box for the guess: GJK's fixed default there)
            request.gjk_initial_guess = (
                coal.GJKInitialGuess.DefaultGuess if mesh else coal.GJKInitialGuess.BoundingVolumeGuess
            )
            with warnings.catch_warnings():  # (deprecated; gjk_initial_guess supersedes it, but it is still read)
                warnings.simplefilter("ignore", DeprecationWarning)
                request.enable_cached_gjk_guess = False
        return gd

    def reset(self) -> None:
        """Forget every earlier query: the distance cache (coal's queries keep no state: ``_geometry_data``).

        A plan resets its checker first, so that it depends on its inputs only, not on what
        was queried before.
        """
        self._anchor_d[:] = -np.inf
        self._anchor_exact[:] = False
        self._anchor_key = None
        self._anchor_pending = False
        self._security_margin = 0.0
        self._placed = None

    def use_kernels(self, ops: Any) -> None:
        """Compute the distance bounds with ``ops.pair_rates`` / ``ops.proxy_bounds`` (a :class:`planner.accel.Ops`).

        With ``ops.advance`` (the compiled guard, :mod:`planner.distance_kernels`) the motion
        checks bisect in one compiled call, their distances from :mod:`planner.gjk`.
        """
        if ops is not self._kernels:
            self._kernels = ops
            self._frames_key = None  # (the frames are the implementation's own: recompute them)
            if getattr(ops, "advance", None) is not None and self._kernel_shapes is None:
                self._kernel_shapes = self._shape_table()
                kinds = self._kernel_shapes[2]
                self._measurable = bool((kinds[self._pairs] >= 0).all())  # (every pair: gjk's)

    def _shape_table(self) -> tuple:
        """The geometries for :mod:`planner.distance_kernels`, as one tuple.

        ``(pair_geometries, geometry_joint, kinds, params, local (G, 4, 4), vertices, graph_start,
        graph, starts, counts)`` (:func:`planner.gjk.shape_distance`); kinds
        :data:`planner.gjk.UNSUPPORTED` for what gjk does not measure.
        """
        from planner import gjk  # (numba's: the compiled kernels are loaded when this is asked for)

        G = self._gm.ngeoms
        kinds = np.full(G, gjk.UNSUPPORTED, dtype=np.int64)
        params = np.zeros((G, 3))
        local = np.array([g.placement.homogeneous for g in self._gm.geometryObjects]).reshape(G, 4, 4)
        starts, counts = np.zeros(G, dtype=np.int64), np.zeros(G, dtype=np.int64)
        vertices = [np.zeros((1, 3))]
        graph_start, graph = [0, 0], []  # (CSR rows of every vertex's hull neighbours; row 0: the unused vertex)
        total = 1
        for i, g in enumerate(self._gm.geometryObjects):
            shape = g.geometry
            swept = getattr(shape, "getSweptSphereRadius", None)  # (triangle meshes have none: unsupported)
            if swept is None or swept() != 0.0:  # (an inflated shape: coal's)
                continue
            if isinstance(shape, coal.Sphere):
                kinds[i], params[i, 0] = gjk.SPHERE, shape.radius
            elif isinstance(shape, coal.Box):
                kinds[i], params[i] = gjk.BOX, shape.halfSide
            elif isinstance(shape, coal.Cylinder):
                kinds[i], params[i, :2] = gjk.CYLINDER, (shape.radius, shape.halfLength)
            elif isinstance(shape, coal.Capsule):
                kinds[i], params[i, :2] = gjk.CAPSULE, (shape.radius, shape.halfLength)
            elif isinstance(shape, coal.Convex):
                points = np.array(shape.points(), dtype=float).reshape(-1, 3)
                kinds[i], starts[i], counts[i] = gjk.CONVEX, total, len(points)
                vertices.append(points)
                for k in range(len(points)):
                    graph += [total + j for j in shape.neighbors(k)]
                    graph_start.append(len(graph))
                total += len(points)
        return (
            self._pairs.astype(np.int64),
            self._geometry_joint.astype(np.int64),
            kinds,
            params,
            np.ascontiguousarray(local),
            np.ascontiguousarray(np.vstack(vertices)),
            np.array(graph_start, dtype=np.int64),
            np.array(graph, dtype=np.int64).reshape(-1),
            starts,
            counts,
        )

    @property
    def n_pairs(self) -> int:
        """Number of active pairs."""
        return len(self._pairs)

    @property
    def geometry_model(self) -> pin.GeometryModel:
        """The checker's own ``pin.GeometryModel`` (robot geometries, then obstacles)."""
        return self._gm

    @property
    def geometry_data(self) -> pin.GeometryData:
        """The checker's ``pin.GeometryData`` (placements of the last configuration queried)."""
        return self._gd

    def __repr__(self) -> str:
        """Counts."""
        return (
            f"CollisionChecker({self.robot.name!r}, {len(self.scene_names)} obstacles, {self.n_pairs} pairs, "
            f"self_collision={self.self_collision})"
        )

    def _pair_weights(self, radii: np.ndarray) -> np.ndarray:
        """(P, n) weights w_pj: the pair's distance changes by at most Σ_j w_pj |Δq_j|.

        The joints that carry *both* bodies (j ≤ min(k_a, k_b) on the serial chain) move them
        rigidly together and leave their distance unchanged, so only the joints between them
        count: w_pj = r_aj + r_bj for j > min(k_a, k_b), else 0.
        """
        G = self._gm.ngeoms
        full = np.zeros((G, radii.shape[1]))
        full[: radii.shape[0]] = radii
        return (full[self._pairs[:, 0]] + full[self._pairs[:, 1]]) * self._relative_mask

    def _place(self, q: np.ndarray) -> None:
        key = q.tobytes()
        if key != self._placed:
            pin.forwardKinematics(self._model, self._data, self.robot.to_pinocchio(q))
            pin.updateGeometryPlacements(self._model, self._data, self._gm, self._gd)
            self._placed = key

    def _distance(self, index: int) -> float:
        return pin.computeDistance(self._gm, self._gd, int(index)).min_distance

    def _distances(self, indices: np.ndarray) -> np.ndarray:
        """Coal distances [m] of the pairs ``indices`` at the placed configuration."""
        compute, gm, gd = pin.computeDistance, self._gm, self._gd
        return np.array([compute(gm, gd, i).min_distance for i in indices.tolist()])

    # ---------------------------------------------------------------- single configurations
    def collisions(self, q: Any, margin: float = 0.0) -> list[tuple[str, str]]:
        """Pairs closer than ``margin`` [m] at ``q`` (in contact or penetrating when 0); empty when free.

        Each name pair appears once, in pair order. Uses coal's collision test with a
        security margin (a pair collides when its distance is below the margin).
        """
        q = self.robot._q(q)
        margin = _margin(margin)
        if not self.n_pairs:
            return []
        if margin != self._security_margin:
            for request in self._gd.collisionRequests:
                request.security_margin = margin
            self._security_margin = margin
        hit = pin.computeCollisions(self._model, self._data, self._gm, self._gd, self.robot.to_pinocchio(q), False)
        self._placed = q.tobytes()
        out: list[tuple[str, str]] = []
        if not hit:
            return out
        for i, result in enumerate(self._gd.collisionResults):
            if result.isCollision() and self.pair_names[i] not in out:
                out.append(self.pair_names[i])
        return out

    def clearance(self, q: Any) -> tuple[float, tuple[str, str]]:
        """The smallest distance [m] over the active pairs at ``q`` and that pair's names.

        Negative is a penetration (see the module docstring); ``(inf, ("", ""))`` without pairs.
        Exact, without computing every pair: pairs are computed in the order of their proxy
        bounds (:func:`planner.bounds.proxy_bounds`) until the next bound is no smaller than the
        smallest distance found; every pair's bound at q is left in the cache.
        """
        q = self.robot._q(q)
        if not self.n_pairs:
            return math.inf, ("", "")
        proxy = self._proxy_bounds(q, self._every_pair)
        self._set_anchors(slice(None), q, proxy, False)
        self._place(q)
        compute, gm, gd = pin.computeDistance, self._gm, self._gd
        best, index = math.inf, -1
        for p in np.argsort(proxy, kind="stable").tolist():
            if proxy[p] >= best:
                break
            d = compute(gm, gd, p).min_distance
            self._anchor_d[p] = certified(d)
            self._anchor_exact[p] = True
            if d < best:
                best, index = d, p
        return float(best), self.pair_names[index]

    def distances(self, q: Any, pairs: Sequence[int] | np.ndarray | None = None, within: float = math.inf) -> Distances:
        """Distances, nearest points and normals of the active pairs ``pairs`` (indices; default all) at ``q``.

        Points and normals are in the base frame. Only the pairs closer than ``within`` [m] are
        returned (all by default); every pair computed refreshes the distance cache
        :meth:`motion_clearance` uses.
        """
        q = self.robot._q(q)
        P = self.n_pairs
        if pairs is None:
            idx = np.arange(P)
        else:
            idx = np.asarray(pairs, dtype=int).reshape(-1)
            if idx.size and (idx.min() < 0 or idx.max() >= P):
                raise InvalidOptionError(f"pair indices {idx.tolist()} must be in 0..{P - 1}")
        m = idx.size
        gm, gd = self._gm, self._gd
        if pairs is None:  # all pairs: one C++ loop
            pin.computeDistances(self._model, self._data, gm, gd, self.robot.to_pinocchio(q))
            self._placed = q.tobytes()
            results = list(gd.distanceResults)
        else:
            self._place(q)
            compute = pin.computeDistance
            results = [compute(gm, gd, i) for i in idx.tolist()]
        if within < math.inf or within != within:
            dist = np.array([r.min_distance for r in results], dtype=float).reshape(m)
            self._set_anchors(idx, q, certified(dist), True)
            keep = np.flatnonzero(dist < within)
            idx, m = idx[keep], keep.size
            results = [results[k] for k in keep.tolist()]
        # one array (m, 10) of [distance, point_a, point_b, normal] (fewer numpy calls than four)
        table = np.array(
            [
                [r.min_distance, *r.getNearestPoint1().tolist(), *r.getNearestPoint2().tolist(), *r.normal.tolist()]
                for r in results
            ],
            dtype=float,
        ).reshape(m, 10)
        dist, pa, pb, nrm = table[:, 0], table[:, 1:4], table[:, 4:7], table[:, 7:10]
        # Where coal gives no normal (meshes in contact), use the points, else the bodies' centres.
        weak = np.abs(np.einsum("ij,ij->i", nrm, nrm) - 1.0) > 2e-6
        for row in np.flatnonzero(weak).tolist():
            nrm[row] = self._fallback_normal(int(idx[row]), dist[row], pa[row], pb[row])
        if not self._base_is_world:
            R, t = self._base_rot, self._base_pos
            pa, pb, nrm = pa @ R.T + t, pb @ R.T + t, nrm @ R.T
        self._set_anchors(idx, q, certified(dist), True)
        joints = self._pair_joints[idx] if m else np.zeros((0, 2), dtype=int)
        arrays = [idx, dist, pa, pb, nrm, joints[:, 0], joints[:, 1]]
        for a in arrays:
            a.setflags(write=False)
        return Distances(*arrays)

    def _near_details(self, q: np.ndarray, near: np.ndarray, within: float) -> tuple[np.ndarray, ...] | None:
        """``(pairs, distance, point_a, point_b, normal, joint_a, joint_b)`` of ``near`` within ``within``, or None.

        What :meth:`distances` returns, without its checks and its frozen value: the planner's
        rows ask for it at every step (a handful of pairs). Refreshes the cache of every pair
        computed; ``self.smallest`` is then (the smallest distance computed, its pair), or (inf, -1).
        """
        self._place(q)
        compute, gm, gd = pin.computeDistance, self._gm, self._gd
        rows = []
        smallest = math.inf, -1
        for i in near.tolist():
            r = compute(gm, gd, i)
            d = r.min_distance
            self._anchor_d[i] = certified(d)
            self._anchor_exact[i] = True
            smallest = min(smallest, (d, i))
            if d < within:
                rows.append((i, d, *r.getNearestPoint1().tolist(), *r.getNearestPoint2().tolist(), *r.normal.tolist()))
        self.smallest = smallest
        if self._anchor_key != q.tobytes():  # (the anchors of the pairs computed are q now)
            self._anchors()[near] = q
            self._anchor_key = None
        if not rows:
            return None
        table = np.array(rows, dtype=float)
        idx = table[:, 0].astype(np.int64)
        dist, pa, pb, nrm = table[:, 1], table[:, 2:5], table[:, 5:8], table[:, 8:11]
        for row, (x, y, z) in enumerate(nrm.tolist()):  # (coal gives no normal for two meshes in contact)
            if abs(x * x + y * y + z * z - 1.0) > 2e-6:
                nrm[row] = self._fallback_normal(int(idx[row]), dist[row], pa[row], pb[row])
        if not self._base_is_world:
            R, t = self._base_rot, self._base_pos
            pa, pb, nrm = pa @ R.T + t, pb @ R.T + t, nrm @ R.T
        joints = self._pair_joints[idx]
        return idx, dist, pa, pb, nrm, joints[:, 0].copy(), joints[:, 1].copy()

    def _fallback_normal(self, pair: int, distance: float, point_a: np.ndarray, point_b: np.ndarray) -> np.ndarray:
        """A unit normal from a to b where coal gives none: along the nearest points, else between the centres."""
        gap = point_b - point_a
        if abs(distance) > 1e-9 and np.linalg.norm(gap) > 1e-9:
            normal = gap / distance
        else:
            a, b = (int(g) for g in self._pairs[pair])
            gap = self._gd.oMg[b].act(self._centres[b]) - self._gd.oMg[a].act(self._centres[a])
            norm = np.linalg.norm(gap)
            normal = gap / norm if norm > 1e-12 else np.array([0.0, 0.0, 1.0])
        return normal / np.linalg.norm(normal)

    def nearest(self, q: Any, distance: float) -> tuple[float, int, int]:
        """``(d, pair, queries)``: the smallest distance d [m] at q of the pairs that may be closer than ``distance``.

        Exact (coal's distance) when it is below ``distance``: every other pair is certified at
        least ``distance`` apart by the cache (:meth:`near_pairs`); ``pair`` is its index in
        ``pair_names``, ``queries`` the distances computed; ``(inf, -1, 0)`` when no pair may be
        that close. Computes only those pairs' distances (no points or normals) and refreshes the
        cache with them.
        """
        q = self.robot._q(q)
        if not self.n_pairs:
            return math.inf, -1, 0
        if self._anchor_key != q.tobytes() and self._compiled_candidates():
            near = self._kernels.candidates_at(  # (the cache's bounds carried to q and raised by proxies, in one call)
                self._frames_at(q),
                q,
                self._anchors(),
                self._anchor_d,
                self._weights,
                distance,
                *self._proxies,
            )
        else:
            near = self._near(q, distance)
        if not near.size:
            return math.inf, -1, 0
        self._place(q)
        d = self._distances(near)
        self._set_anchors(near, q, certified(d), True)
        k = int(np.argmin(d))
        return float(d[k]), int(near[k]), int(near.size)

    def _rows_compiled(
        self, q: np.ndarray, J: np.ndarray, p_tip: np.ndarray, reach: float, gain: float, safe: float, push_limit: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int] | None:
        """``(pairs, G, h, push, measured)``: a step's distance rows at q from the compiled kernels, or None.

        :func:`planner.distance_kernels.collision_rows` (GJK's distances, nearest points and
        normals) when it applies: the compiled kernels, shapes gjk measures, and every cached
        bound at q (the planner's next step, after its guard). None otherwise, and where two
        shapes touch: the caller then measures with coal (:meth:`_near_details`).
        """
        kernel = getattr(self._kernels, "collision_rows", None)
        if kernel is None or not self._measurable or self._anchor_key != q.tobytes():
            return None
        pairs, G, h, push, measured, touching = kernel(
            self._frames_at(q),
            J,
            p_tip,
            self._anchor_d,
            self._anchor_exact,
            reach,
            *self._rows_inputs(gain, safe, push_limit),
        )
        if touching:
            return None
        return pairs, G, h, push, measured

    def _rows_inputs(self, gain: float, safe: float, push_limit: float) -> tuple:
        """The compiled rows' arguments after ``reach``: shapes, pairs' joints, base, slack and gains."""
        base, slack = (self._base_rot, self._base_pos), (DISTANCE_SLACK, RELATIVE_SLACK)
        return self._proxies, self._kernel_shapes, self._pair_joints, base, slack, (gain, safe, push_limit)

    def _smallest_over(self, Q: np.ndarray, bounds: np.ndarray, best: float) -> tuple[float, int, int]:
        """``(d, pair, queries)``: the smallest coal distance d below ``best`` [m] over a path's configurations.

        Q (k, n): the configurations, in the path's order; ``bounds`` (k,): a lower bound [m] on
        every pair's distance at each (inf: its clearance is known, not looked at). ``(best, -1,
        queries)`` when no pair at any of them is closer than ``best``. With the compiled kernels
        (and shapes :mod:`planner.gjk` measures), GJK's bounds over the configurations in one call
        leave coal only the entries that may hold the minimum
        (:func:`planner.distance_kernels.clearance_candidates`: the same minimum); else
        :meth:`nearest` at each configuration, lowest bound first.
        """
        found, index, queries = best, -1, 0
        kernel = getattr(self._kernels, "clearance_candidates", None)
        if kernel is not None and self._measurable and len(Q):
            chain = (self._chain_placements, self._chain_axes, self._chain_prismatic)
            slack = (DISTANCE_SLACK, RELATIVE_SLACK)
            radii = self._bounds.matrix(Q)  # (valid over every configuration of the path)
            rows, pairs, measured = kernel(Q, bounds, best, slack, chain, self._kernel_shapes, self._proxies, radii)
            queries = measured + rows.size
            compute, gm, gd = pin.computeDistance, self._gm, self._gd
            for row, pair in zip(rows.tolist(), pairs.tolist()):
                self._place(Q[row])
                d = compute(gm, gd, pair).min_distance
                if d < found:
                    found, index = d, pair
            return found, index, queries
        for c in np.argsort(bounds, kind="stable").tolist():
            if bounds[c] >= found:
                break
            d, k, n = self.nearest(Q[c], found)
            queries += n
            if d < found:
                found, index = d, k
        return found, index, queries

    def near_pairs(self, q: Any, distance: float) -> np.ndarray:
        """Indices of the active pairs that may be closer than ``distance`` [m] at ``q``.

        From the distance cache (the last exact distance of each pair, less how far its two
        bodies can have moved since: ``displacement_bounds``): a pair left out is certified at
        least ``distance`` apart; a pair never computed is always included. Costs no distance
        computation.
        """
        q = self.robot._q(q)
        if not self.n_pairs:
            return np.zeros(0, dtype=int)
        return self._near(q, distance)

    def _near(self, q: np.ndarray, distance: float) -> np.ndarray:
        """:meth:`near_pairs` for a checked q (n,) float array and a checker with pairs."""
        if self._anchor_key == q.tobytes():  # every bound is at q (the planner's next step): one pass over all pairs
            if not self._anchor_d.min() < distance:
                return self._every_pair[:0]
            if self._tight_within() == -math.inf:  # (numpy: its proxies cost more than the queries they save)
                return np.flatnonzero(self._anchor_d < distance)
            return self._kernels.near_candidates(
                self._frames_at(q),
                self._anchor_d,
                self._anchor_exact,
                distance,
                *self._proxies,
            )
        lower = self._lower_at(q)
        near = np.flatnonzero(lower < distance)
        if near.size:
            proxy = self._proxy_bounds(q, near)
            better = proxy > lower[near]
            if better.any():
                self._set_anchors(near[better], q, proxy[better], False)
            near = near[proxy < distance]
        return near

    def _frames_at(self, q: np.ndarray) -> np.ndarray:
        """(n + 1, 4, 4) the joints' placements at q; ``self._jacobian`` is then (6, n) the spatial Jacobian (world)."""
        key = q.tobytes()
        if key != self._frames_key:
            chain = getattr(self._kernels, "chain_frames", None)
            if (
                chain is not None
            ):  # the compiled forward kinematics (one call; Pinocchio's data.oMi costs ~1 µs a joint to read)
                self._frames, self._jacobian = chain(q, self._chain_placements, self._chain_axes, self._chain_prismatic)
            else:
                pin.computeJointJacobians(self._model, self._data, self.robot.to_pinocchio(q))
                self._frames = np.array([M.homogeneous for M in self._data.oMi])
                self._jacobian = np.asarray(self._data.J).reshape(6, -1)  # (flat for a one-joint model)
            self._frames_key = key
        return self._frames

    def _proxy_bounds(self, q: np.ndarray, pairs: np.ndarray) -> np.ndarray:
        """(p,) lower bounds [m] on the distances of ``pairs`` at q (:func:`planner.bounds.proxy_bounds`)."""
        return self._kernels.proxy_bounds(
            self._frames_at(q),
            pairs,
            *self._proxies,
        )

    def _lower_at(self, q: np.ndarray) -> np.ndarray:
        """(P,) the cached lower bounds [m] on every pair's distance at q (D − W |q − A|)."""
        if self._anchor_key == q.tobytes():
            return self._anchor_d
        A = self._anchors()
        W = self._weights_for(q, A)
        return self._anchor_d - np.einsum("pn,pn->p", W, np.abs(q - A))

    def _anchors(self) -> np.ndarray:
        """(P, n) every pair's anchor configuration (written out when they all sit at one, lazily)."""
        if self._anchor_pending:
            self._anchor_q[:] = self._anchor_all
            self._anchor_pending = False
        return self._anchor_q

    def _anchors_carried_to(self, q: np.ndarray) -> None:
        """Every pair's anchor at q, its bound and exactness already carried there in place (``carry_bounds``).

        ``_set_anchors(slice(None), q, self._anchor_d, False)`` without rewriting the arrays.
        """
        self._anchor_all = q.copy()
        self._anchor_pending = True
        self._anchor_key = q.tobytes()

    def _set_anchors(self, idx: Any, q: np.ndarray, d: Any, exact: bool) -> None:
        """Cache lower bounds ``d`` at q for the pairs ``idx`` (a slice(None): all of them)."""
        key = q.tobytes()
        if isinstance(idx, slice):  # all pairs at q: the (P, n) anchors are written when read
            self._anchor_all = q.copy()
            self._anchor_pending = True
            self._anchor_key = key
        elif self._anchor_key != key:
            self._anchors()[idx] = q
            self._anchor_key = None
        self._anchor_d[idx] = d
        self._anchor_exact[idx] = exact

    # ---------------------------------------------------------------- segments
    def displacement_bounds(self, q_a: Any, q_b: Any) -> np.ndarray:
        """(G,) upper bounds [m] on how far any point of each geometry moves along q_a → q_b.

        Σ_j r_j |q_b,j − q_a,j| (Schwarzer, Saha & Latombe 2005; see ``_ChainBounds``); 0 for
        fixed bodies and obstacles. Geometries in ``geometry_names`` order.
        """
        qa, qb = self.robot._q(q_a), self.robot._q(q_b)
        radii = self._bounds.matrix(qa, qb)
        out = np.zeros(self._gm.ngeoms)
        out[: radii.shape[0]] = radii @ np.abs(qb - qa)
        return out

    def _weights_for(self, *configurations: np.ndarray) -> np.ndarray:
        radii = self._bounds.matrix(*configurations)
        if radii is self._bounds._radii:
            return self._weights
        return self._pair_weights(radii)

    def motion_clearance(
        self,
        q_a: Any,
        q_b: Any,
        margin: float = 0.0,
        resolution: float = 1e-4,
        max_queries: int = 20_000,
    ) -> MotionCheck:
        """Certify that the straight joint-space segment q_a → q_b keeps every active pair ≥ ``margin``.

        Conservative advancement (Schwarzer, Saha & Latombe 2005) with a tighter rate: along
        q(t) = q_a + t Δq a pair's distance changes by at most δ(t₀, t₁) ≤ (t₁ − t₀) L(t₁) between
        t₀ and t₁, L(t) = min(B, f + t M) (:meth:`_rates`: B the static bound Σ_j w_j |Δq_j|, f the
        relative speed of the pair's bodies at q_a, M a bound on its change), so from distances
        d₀ at t₀ and d₁ at t₁ it stays ≥ (d₀ + d₁ − (t₁ − t₀) L(t₁))/2 in between. A pair is
        first tried against its cached lower bound (from an earlier call, at another
        configuration: B holds between any two configurations), then against its bound at q_a
        less δ(0, 1); only the pairs still not certified are computed at the ends, then bisected
        where the bound is not enough, until an interval's bound falls below ``resolution``
        (then: not clear, ``reason="unresolved"``) or ``max_queries`` distance computations are
        spent. Every pair's bound at q_b is left in the cache (the next step's queries start from
        it).

        Args:
            q_a: the segment's start (n,).
            q_b: the segment's end (n,).
            margin: the distance [m] to keep, ≥ 0.
            resolution: [m] the smallest motion bound an interval is split to.
            max_queries: bound on distance computations.

        Returns:
            A :class:`MotionCheck`.
        """
        qa, qb = self.robot._q(q_a), self.robot._q(q_b)
        margin = _margin(margin)
        if not (math.isfinite(resolution) and resolution > 0):
            raise InvalidOptionError(f"resolution {resolution!r} must be a positive distance (m)")
        if self.n_pairs == 0:
            return MotionCheck(True, math.inf, ("", ""), -1, None, 0, "clear")
        return self._motion(qa, qb, margin, resolution, max_queries)

    def _motion(
        self,
        qa: np.ndarray,
        qb: np.ndarray,
        margin: float,
        resolution: float = GUARD_RESOLUTION,
        max_queries: int = GUARD_MAX_QUERIES,
    ) -> MotionCheck:
        """:meth:`motion_clearance` for checked arguments ((n,) float arrays, margin ≥ 0) and a checker with pairs."""
        D = self._anchor_d
        if self._anchor_key == qa.tobytes():  # every bound is at q_a (the planner's next step): all pairs at once
            R, r = self._segment_weights(qa, qb)
            tight = self._tight_within()
            J = self._jacobian_at(qa) if tight > -math.inf else self._jacobian  # (unread without the tight rate)
            count, k = self._kernels.carry_bounds(
                J,
                self._frames,
                qb - qa,
                D,
                self._anchor_exact,
                margin,
                tight,
                self._mover_joint,
                self._frame_joint,
                self._mover_centre,
                self._mover_radius,
                R,
                r,
                *self._carried,
                *self._groups,
            )
            return self._carried_check(qa, qb, margin, resolution, max_queries, count, k)
        # Bounds cached at other configurations (after a jump: another pass, an IK solution, a detour).
        A = self._anchors()
        W = self._weights_for(qa, qb, A)
        from_a, from_b = np.abs(qa - A), np.abs(qb - A)
        lower = D - np.einsum("pn,pn->p", W, np.maximum(from_a, from_b))  # certified over the whole segment
        d0 = D - np.einsum("pn,pn->p", W, from_a)  # lower bounds at q_a
        d0_exact = self._anchor_exact & ~from_a.any(axis=1)
        B, f, M = self._rates(qa, qb)
        through = d0 - np.minimum(B, f + 0.5 * M)
        lower = np.maximum(lower, through)
        at_b = D - np.einsum("pn,pn->p", W, from_b)
        exact_b = self._anchor_exact & ~from_b.any(axis=1) & (at_b >= through)
        self._set_anchors(slice(None), qb, np.maximum(at_b, through), False)
        self._anchor_exact[:] = exact_b
        todo = np.flatnonzero(lower < margin)
        if todo.size == 0:
            k = int(np.argmin(lower))
            return MotionCheck(True, float(lower[k]), self.pair_names[k], k, None, 0, "clear")
        d0, d0_exact, B, f, M = d0[todo], d0_exact[todo], B[todo], f[todo], M[todo]
        return self._advance(qa, qb, margin, resolution, max_queries, lower, todo, d0, d0_exact, B, f, M)

    def _motion_steps(self, configs: np.ndarray, margin: float) -> MotionCheck:
        """:meth:`_motion` of each step configs[s] → configs[s + 1] in turn: the polyline (m + 1, n) keeps the margin.

        With the compiled kernels and every bound at a step's start, one call
        (:func:`planner.distance_kernels.guard_steps`) for the steps it certifies; a step it
        leaves to coal, and each step otherwise, is :meth:`_motion`'s. Returns the first step's
        check that is not clear (``at``: the fraction of the polyline's steps), or a clear check
        whose min_distance is the least bound certified over the steps; ``queries``: them all.
        """
        kernel = getattr(self._kernels, "guard_steps", None)
        compiled = kernel is not None and self._measurable and not self._bounds.has_prismatic
        smallest, pair, queries = math.inf, -1, 0
        done, m = 0, configs.shape[0] - 1
        while done < m:
            if compiled and self._anchor_key == configs[done].tobytes():
                s, status, count, k, low, p, used = kernel(
                    configs[done:],
                    (self._chain_placements, self._chain_axes, self._chain_prismatic),
                    self._anchor_d,
                    self._anchor_exact,
                    margin,
                    TIGHT_WITHIN,
                    (self._mover_joint, self._frame_joint, self._mover_centre, self._mover_radius)
                    + (self._reach_weights, self._weights),
                    self._carried,
                    self._groups,
                    GUARD_RESOLUTION,
                    GUARD_MAX_QUERIES,
                    (DISTANCE_SLACK, RELATIVE_SLACK),
                    self._kernel_shapes,
                )
                queries += used
                if low < smallest:
                    smallest, pair = low, p
                done += s
                if done == m:
                    self._anchors_carried_to(configs[m])
                    break
                # (step ``done``'s bounds carried, its pairs left in self._carried: coal decides them)
                check = self._carried_check(
                    configs[done], configs[done + 1], margin, GUARD_RESOLUTION, GUARD_MAX_QUERIES, count, k
                )
            else:
                check = self._motion(configs[done], configs[done + 1], margin)
            queries += check.queries
            if not check.clear:
                at = (done + (check.at or 0.0)) / m
                return check._replace(at=at, queries=queries)
            if check.min_distance < smallest:
                smallest, pair = check.min_distance, check.pair_index
            done += 1
        return MotionCheck(True, float(smallest), self.pair_names[pair], pair, None, queries, "clear")

    def _carried_check(
        self, qa: np.ndarray, qb: np.ndarray, margin: float, resolution: float, max_queries: int, count: int, k: int
    ) -> MotionCheck:
        """The check of q_a → q_b once ``carry_bounds`` carried every bound to q_b (``count`` left, k the smallest)."""
        D = self._anchor_d
        self._anchors_carried_to(qb)
        if count == 0:
            return MotionCheck(True, float(D[k]), self.pair_names[k], k, None, 0, "clear")
        todo, d0, d0_exact, B, f, M = (a[:count] for a in self._carried)  # (views, read before the next carry)
        return self._advance(qa, qb, margin, resolution, max_queries, D.copy(), todo, d0, d0_exact, B, f, M)

    def _rows_or_carry(
        self,
        q: np.ndarray,
        q_next: np.ndarray,
        J: np.ndarray,
        p_tip: np.ndarray,
        rows_args: tuple[float, float, float, float],
        margin: float,
        carry: bool,
    ) -> RowsOrCheck | None:
        """:meth:`_rows_compiled` at q and, without rows, the first check of q → q_next (``_motion``'s), in one call.

        :func:`planner.distance_kernels.rows_or_carry`; ``rows_args`` = (reach, gain, safe,
        push_limit); ``carry``: check q → q_next when there are no rows. The rows are views of
        this checker's buffers, valid until its next call. None where :meth:`_rows_compiled`
        would not apply (or a prismatic joint makes the weights configuration-dependent): the
        caller takes the separate calls.
        """
        kernel = getattr(self._kernels, "rows_or_carry", None)
        key = q.tobytes()
        if kernel is None or not self._measurable or self._bounds.has_prismatic or self._anchor_key != key:
            return None
        frames, jacobian = self._step_buffers_made()
        reach, gain, safe, push_limit = rows_args
        outcome, m, measured, lowest, count, k = kernel(
            q if q.flags.writeable else q.copy(),  # (one compiled type: writable arrays, as warm() gives)
            self._chain,
            frames,
            jacobian,
            J,
            p_tip,
            q_next - q,
            self._anchor_d,
            self._anchor_exact,
            reach,
            margin,
            TIGHT_WITHIN,
            carry,
            *self._rows_inputs(gain, safe, push_limit),
            (*self._movers, self._reach_weights, self._weights),
            self._carried,
            self._groups,
            self._row_buffers,
        )
        self._frames, self._jacobian, self._frames_key = frames, jacobian, key
        return self._rows_or_check(q, q_next, margin, outcome, m, measured, lowest, count, k)

    def _verify_steps(
        self,
        configs: np.ndarray,
        jacobians: np.ndarray,
        tips: np.ndarray,
        rows_args: tuple[float, float, float, float],
        margin: float,
    ) -> tuple[int, np.ndarray, np.ndarray, RowsOrCheck | None] | None:
        """:meth:`_rows_or_carry` over steps already taken, configs[s] → configs[s + 1], one call while each is plain.

        :func:`planner.distance_kernels.verify_steps`. configs (m + 1, n), jacobians (m, 6, n) and
        tips (m, 3): the tip-point Jacobian and point at each step's start (C-contiguous, writable).
        Returns ``(s, lowest (s,), measured (s,), found)``: the first s steps are plain (no rows at
        their start, certified whole by the carried bounds, which are then at configs[s]; lowest
        and measured as :class:`RowsOrCheck`'s), ``found`` what :meth:`_rows_or_carry` finds for
        step s (None when s = m). None where :meth:`_rows_or_carry` would not apply at configs[0].
        """
        kernel = getattr(self._kernels, "verify_steps", None)
        if kernel is None or not self._measurable or self._bounds.has_prismatic:
            return None
        if self._anchor_key != configs[0].tobytes():
            return None
        frames, jacobian = self._step_buffers_made()
        reach, gain, safe, push_limit = rows_args
        m = configs.shape[0] - 1
        lowest, measured = np.empty(m), np.empty(m, dtype=np.int64)
        s, outcome, rows, found, low, count, k = kernel(
            configs,
            jacobians,
            tips,
            self._chain,
            frames,
            jacobian,
            self._anchor_d,
            self._anchor_exact,
            reach,
            margin,
            TIGHT_WITHIN,
            *self._rows_inputs(gain, safe, push_limit),
            (*self._movers, self._reach_weights, self._weights),
            self._carried,
            self._groups,
            self._row_buffers,
            lowest,
            measured,
        )
        last = configs[min(s, m - 1)]  # (the frames computed last)
        self._frames, self._jacobian, self._frames_key = frames, jacobian, last.tobytes()
        if s:
            self._anchors_carried_to(configs[s])
        if s == m:
            return s, lowest, measured, None
        q, q_next = configs[s], configs[s + 1]
        return s, lowest[:s], measured[:s], self._rows_or_check(q, q_next, margin, outcome, rows, found, low, count, k)

    def _step_buffers_made(self) -> tuple[np.ndarray, np.ndarray]:
        """(frames (n + 1, 4, 4), jacobian (6, n)): the compiled step calls' buffers (their others made with them)."""
        if self._step_buffers is None:
            P, n = self.n_pairs, self.robot.n
            self._step_buffers = (np.zeros((n + 1, 4, 4)), np.zeros((6, n)))
            self._row_buffers = (np.zeros(P, dtype=np.int64), np.zeros((P, n)), np.zeros(P), np.zeros(n))
            self._chain = (self._chain_placements, self._chain_axes, self._chain_prismatic)
            self._movers = (self._mover_joint, self._frame_joint, self._mover_centre, self._mover_radius)
        return self._step_buffers

    def _rows_or_check(
        self,
        q: np.ndarray,
        q_next: np.ndarray,
        margin: float,
        outcome: int,
        m: int,
        measured: int,
        lowest: float,
        count: int,
        k: int,
    ) -> RowsOrCheck:
        """The :class:`RowsOrCheck` of ``rows_or_carry``'s results for the step q → q_next (its guard's check made)."""
        if outcome == _TOUCHING:
            return RowsOrCheck(True, self._every_pair[:0], None, measured, lowest, None)
        if m:
            pairs, G, h, push = self._row_buffers
            return RowsOrCheck(False, pairs[:m].copy(), (G[:m], h[:m], push), measured, lowest, None)
        check = None
        if outcome == _CARRIED:
            check = self._carried_check(q, q_next, margin, GUARD_RESOLUTION, GUARD_MAX_QUERIES, count, k)
        return RowsOrCheck(False, self._every_pair[:0], None, measured, lowest, check)

    def _compiled_candidates(self) -> bool:
        """Whether :meth:`nearest` away from the anchors takes the compiled ``candidates_at`` (revolute chains).

        (A prismatic joint's weights depend on the two configurations: the general path then.)
        """
        return self._tight_within() > -math.inf and not self._bounds.has_prismatic

    def _tight_within(self) -> float:
        """TIGHT_WITHIN with the compiled kernels; −inf (the static bound alone) with numpy's, whose rates cost more."""
        return TIGHT_WITHIN if getattr(self._kernels, "chain_frames", None) is not None else -math.inf

    def _segment_weights(self, qa: np.ndarray, qb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P, n) the static radii R (from each joint's origin) and r (from its axis) of every pair, on q_a → q_b."""
        if self._bounds.has_prismatic:
            return tuple(self._pair_weights(self._bounds.matrix(qa, qb, own_axis=flag)) for flag in (False, True))
        return self._reach_weights, self._weights

    def _jacobian_at(self, q: np.ndarray) -> np.ndarray:
        """(6, n) the spatial Jacobian at q (world frame, columns [v; ω]); ``self._frames`` then holds q's."""
        self._frames_at(q)
        return self._jacobian

    def _rates(
        self, qa: np.ndarray, qb: np.ndarray, pairs: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(B, f, M)`` of ``pairs`` (default all) for the segment q_a → q_b (:func:`planner.bounds.pair_rates`)."""
        R, r = self._segment_weights(qa, qb)
        J = self._jacobian_at(qa)
        return self._kernels.pair_rates(
            J,
            self._frames,
            qb - qa,
            self._every_pair if pairs is None else pairs,
            self._mover_joint,
            self._frame_joint,
            self._mover_centre,
            self._mover_radius,
            R,
            r,
        )

    def _advance(
        self,
        qa: np.ndarray,
        qb: np.ndarray,
        margin: float,
        resolution: float,
        max_queries: int,
        lower: np.ndarray,
        todo: np.ndarray,
        d0: np.ndarray,
        d0_exact: np.ndarray,
        B: np.ndarray,
        f: np.ndarray,
        M: np.ndarray,
    ) -> MotionCheck:
        """Conservative advancement for the pairs ``todo`` no bound certified (d0: bounds at q_a, exact where d0_exact).

        ``lower`` (P,) holds every pair's certified bound over the segment (below the margin for
        ``todo``); the anchors are at q_b. An interval [t₀, t₁] with distances e₀, e₁ at its ends
        and speeds f₀, f₁ there (:func:`planner.bounds.pair_rates` at q(t₀), q(t₁): the same Δq)
        keeps at least min(e₀ − g₀, e₁ − g₁), g = min(hB, hf + h²M/2) over each half h = (t₁ − t₀)/2
        (M bounds the change of speed along the whole segment), and at least
        (e₀ + e₁ − (t₁ − t₀) min(B, f₀ + (t₁ − t₀) M))/2; it is split at its middle, where the
        distance and the speed are computed, until one of them certifies it. A handful of
        pairs, usually: plain Python floats.
        """
        advance = getattr(self._kernels, "advance", None)
        if advance is not None:  # the compiled guard: it certifies, or hands the segment to coal below
            if not (qa.flags.writeable and qb.flags.writeable):  # (one compiled type: writable arrays, as warm() gives)
                qa, qb = qa.copy(), qb.copy()
            status, bound, row, queries, e1, e1_exact = advance(
                qa,
                qb,
                margin,
                resolution,
                max_queries,
                todo,
                d0,
                d0_exact,
                B,
                M,
                f,
                (DISTANCE_SLACK, RELATIVE_SLACK),
                (self._chain_placements, self._chain_axes, self._chain_prismatic),
                self._kernel_shapes,
                (self._mover_joint, self._frame_joint, self._mover_centre, self._mover_radius)
                + self._segment_weights(qa, qb),
            )
            if status == 0:  # (planner.distance_kernels.CLEAR: certified)
                self._set_anchors(todo, qb, e1, e1_exact)
                best = lower.copy()
                best[todo] = np.inf
                k = int(np.argmin(best))
                if bound < best[k]:
                    k = int(todo[row])
                    return MotionCheck(True, float(bound), self.pair_names[k], k, None, queries, "clear")
                return MotionCheck(True, float(best[k]), self.pair_names[k], k, None, queries, "clear")
        dq = qb - qa
        queries = 0
        pairs, e0s, known = todo.tolist(), d0.tolist(), d0_exact.tolist()
        Bs, Ms = B.tolist(), M.tolist()

        def fail(kind: str, i: int, distance: float, at: float) -> MotionCheck:
            p = pairs[i]
            return MotionCheck(False, float(distance), self.pair_names[p], p, float(at), queries, kind)

        def kept(
            i: int, t0: float, t1: float, e0: float, e1: float, f0: float, f1: float | None
        ) -> tuple[float, float]:
            """(certified lower bound over [t0, t1], the largest change bound used) of row i (f1 None: not known)."""
            h = 0.5 * (t1 - t0)
            b, m = Bs[i], Ms[i]
            g0 = min(h * b, h * f0 + 0.5 * h * h * m)
            g1 = h * b if f1 is None else min(h * b, h * f1 + 0.5 * h * h * m)
            change = 2.0 * h * min(b, f0 + 2.0 * h * m)
            return max(min(e0 - g0, e1 - g1), min(e0, e1, 0.5 * (e0 + e1 - change))), max(g0, g1)

        compiled = getattr(self._kernels, "chain_frames", None) is not None

        def speeds(t: float, rows: list[int]) -> list[float]:
            """The rows' speed bounds at q(t): computed with the compiled kernels, f(0) + tM without.

            (f(0) + tM is a bound too, and free: numpy's rates cost ~0.4 ms a call.)
            """
            if not compiled:
                return [f0s[i] + t * Ms[i] for i in rows]
            q = qa + t * dq
            return self._kernels.pair_rates(
                self._jacobian_at(q),
                self._frames,
                dq,
                todo[rows],
                self._mover_joint,
                self._frame_joint,
                self._mover_centre,
                self._mover_radius,
                self._reach_weights,
                self._weights,
            )[1].tolist()

        compute, gm, gd = pin.computeDistance, self._gm, self._gd
        self._place(qb)
        e1s = [certified(compute(gm, gd, p).min_distance) for p in pairs]
        queries += len(pairs)
        self._set_anchors(todo, qb, e1s, True)
        f0s = f.tolist()
        rows = list(range(len(pairs)))
        need = [
            i
            for i in rows
            if not known[i] and (e0s[i] < margin or kept(i, 0.0, 1.0, e0s[i], e1s[i], f0s[i], None)[0] < margin)
        ]
        if need:
            self._place(qa)
            for i in need:
                e0s[i] = certified(compute(gm, gd, pairs[i]).min_distance)
            queries += len(need)
        i = min(rows, key=e0s.__getitem__)
        if e0s[i] < margin:  # (every d0 below the margin is exact here: cached at q_a, or just computed)
            return fail("violated", i, e0s[i], 0.0)
        i = min(rows, key=e1s.__getitem__)
        if e1s[i] < margin:
            return fail("violated", i, e1s[i], 1.0)
        best = lower.copy()
        best[todo] = np.inf
        smallest = math.inf, -1  # (certified bound, row) over the rows of todo
        # Intervals still to certify: (row, t0, t1, d0, d1, f0, f1); the speed at q_b (None: not
        # computed yet, then only the static bound counts on that side) is computed when needed.
        intervals = [(i, 0.0, 1.0, e0s[i], e1s[i], f0s[i], None) for i in rows]
        while intervals:
            split: dict[float, list[tuple[int, float, float, float, float, float, float]]] = {}
            slow = []
            for item in intervals:
                i, t0, t1, e0, e1, f0, f1 = item
                # kept(*item), written out: this loop runs for every interval of every pair
                h = 0.5 * (t1 - t0)
                b, m = Bs[i], Ms[i]
                g0 = min(h * b, h * f0 + 0.5 * h * h * m)
                g1 = h * b if f1 is None else min(h * b, h * f1 + 0.5 * h * h * m)
                bound = max(min(e0 - g0, e1 - g1), min(e0, e1, 0.5 * (e0 + e1 - 2.0 * h * min(b, f0 + 2.0 * h * m))))
                if bound >= margin:
                    if bound < smallest[0]:
                        smallest = bound, i
                    continue
                if f1 is None:  # (the speed at q_b first)
                    slow.append(item)
                    continue
                if max(g0, g1) <= resolution:
                    return fail("unresolved", i, bound, 0.5 * (t0 + t1))
                split.setdefault(0.5 * (t0 + t1), []).append(item)
            if slow:
                f1s = speeds(1.0, [item[0] for item in slow])
                intervals = [(*item[:6], f1) for item, f1 in zip(slow, f1s)]
                for items in split.values():
                    intervals += items  # (split next round, with the others)
                continue
            if queries + sum(len(v) for v in split.values()) > max_queries and split:
                t, items = min(split.items())
                return fail("budget", items[0][0], kept(*items[0])[0], t)
            intervals = []
            for t in sorted(split):
                items = split[t]
                self._place(qa + t * dq)
                fm = speeds(t, [item[0] for item in items])
                for (i, t0, t1, e0, e1, f0, f1), f_mid in zip(items, fm):
                    dm = certified(compute(gm, gd, pairs[i]).min_distance)
                    queries += 1
                    if dm < margin:
                        return fail("violated", i, dm, t)
                    intervals += [(i, t0, t, e0, dm, f0, f_mid), (i, t, t1, dm, e1, f_mid, f1)]
        k = int(np.argmin(best))
        if smallest[0] < best[k]:
            k = pairs[smallest[1]]
            return MotionCheck(True, float(smallest[0]), self.pair_names[k], k, None, queries, "clear")
        return MotionCheck(True, float(best[k]), self.pair_names[k], k, None, queries, "clear")


def point_jacobian(J: np.ndarray, x: np.ndarray, k: int) -> np.ndarray:
    """Jacobian (3, n) of a point ``x`` (3,) rigidly carried by planned joint ``k`` (1..n; 0: fixed).

    On a serial chain, ẋ = Σ_{j≤k} (v_j + ω_j × x) q̇_j from the spatial Jacobian's columns
    [v_j; ω_j] (Murray–Li–Sastry eq. 2.55), e.g. ``robot.jacobian(q)``; ``x`` in the same (base)
    frame, e.g. a ``Distances.point_a``.

    Args:
        J: (6, n) spatial Jacobian, rows [v; ω].
        x: (3,) the point [m].
        k: the joint that moves the point's body.
    """
    J = np.asarray(J, dtype=float)
    out = np.zeros((3, J.shape[1]))
    if k > 0:
        out[:, :k] = J[:3, :k] + np.cross(J[3:, :k].T, np.asarray(x, dtype=float)).T
    return out
