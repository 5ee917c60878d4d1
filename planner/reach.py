r"""How far the tip of a chain can get from a fixed point: a cheap, sound reach bound.

The planner uses it to call a goal ``unreachable`` before any iteration when no
configuration can bring the tip that far (:func:`planner.plan.plan`).

The bound follows the chain of joint frames of the Pinocchio model from the first joint to
the tip. Let o_j⁻ be the origin of joint j's frame before its motion and o_j⁺ after it:

* o_j⁻ is fixed in the frame of the parent joint, at ``jointPlacements[j]``, so
  ‖o_j⁻ − o_parent⁺‖ = ‖jointPlacements[j].translation‖ for every configuration;
* a revolute (or continuous, or spherical) joint turns about an axis through its origin:
  o_j⁺ = o_j⁻;
* a prismatic joint slides its origin along a unit axis by q_j: ‖o_j⁺ − o_j⁻‖ = |q_j| ≤
  max(|lower|, |upper|);
* the tip is fixed in its joint's frame: ‖p_tip − o_last⁺‖ = ‖frame.placement.translation‖.

By the triangle inequality the tip is never farther than the sum R of these lengths from
o_first⁻, a point fixed in the base (the first joint's parent is the universe). Any other
joint type (free-flyer, planar, mimic, ...), or a prismatic joint without finite limits,
makes the bound infinite: no decision.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

__all__ = ["Reach", "reach_bound"]

_TURNING = ("JointModelR", "JointModelSpherical")  # RX/RY/RZ, RUB*, RevoluteUnaligned, Spherical, SphericalZYX
_SLIDING = ("JointModelP",)  # PX/PY/PZ, PrismaticUnaligned (but not planar: "JointModelPlanar")


@dataclass(frozen=True)
class Reach:
    """A ball that holds the tip in every configuration.

    Attributes:
        center: a point fixed in the base, shape (3,), base frame, m (the first joint's origin).
        radius: the ball's radius, m; ``inf`` when the chain has no such bound.
    """

    center: np.ndarray
    radius: float

    def excess(self, point: np.ndarray) -> float:
        """How far (m) ``point`` (3,), base frame, lies outside the ball (≤ 0 inside)."""
        dx, dy, dz = (np.asarray(point, dtype=float) - self.center).tolist()
        return math.hypot(dx, dy, dz) - self.radius  # (hypot: no overflow for goals up to 1e308 m)


def reach_bound(robot: Any, q: np.ndarray, limits: bool = True) -> Reach | None:
    """A sound bound on the distance of the tip from the first joint's origin (module docstring).

    Args:
        robot: a :class:`planner.Robot` (needs ``model``, ``tip_frame_id``, ``to_pinocchio``
            and ``fk``); other kinematics give None.
        q: a configuration, shape (n,); used only to place the model's world frame in the
            robot's base frame (the bound itself holds for every configuration).
        limits: whether prismatic joints keep to their limits (False in the report's mode,
            which ignores limits: a prismatic joint then makes the radius infinite).

    Returns:
        The :class:`Reach` in the base frame, or None for kinematics without a Pinocchio model.
    """
    model = getattr(robot, "model", None)
    if not isinstance(model, pin.Model) or not hasattr(robot, "tip_frame_id") or not hasattr(robot, "to_pinocchio"):
        return None
    # The bound is the robot's, not q's: kept per robot (it cost ~0.3 ms a plan, a tenth of a plan),
    # under what it depends on (the tip, the limits, the model's prismatic travel).
    key = (limits, robot.tip_frame_id, model.lowerPositionLimit.tobytes(), model.upperPositionLimit.tobytes())
    try:
        kept = _KEPT.setdefault(robot, {})
    except TypeError:  # (kinematics that cannot be weakly referenced or hashed: computed every time)
        kept = {}
    if key not in kept:
        kept[key] = _reach_bound(robot, model, q, limits)
    return kept[key]


#: robot ↦ {(limits, tip, lower, upper): Reach}, forgotten with the robot.
_KEPT: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _reach_bound(robot: Any, model: pin.Model, q: np.ndarray, limits: bool) -> Reach:
    """:func:`reach_bound` computed."""
    frame = model.frames[robot.tip_frame_id]
    radius = float(np.linalg.norm(frame.placement.translation))
    joint = frame.parentJoint
    first = joint
    while joint > 0:
        radius += _travel(model, joint, limits)
        if model.parents[joint] > 0:
            radius += float(np.linalg.norm(model.jointPlacements[joint].translation))
        first = joint
        joint = model.parents[joint]
    if first == 0:  # the tip is fixed in the world: it stays where it is
        center_world = frame.placement.translation.copy()
    else:
        center_world = model.jointPlacements[first].translation.copy()
    # The robot's base frame and the model's world frame differ by a constant pose: find it at q.
    data = model.createData()
    pin.framesForwardKinematics(model, data, robot.to_pinocchio(np.asarray(q, dtype=float)))
    baseMtip = robot.fk(q)
    oMtip = data.oMf[robot.tip_frame_id].homogeneous
    baseMo = baseMtip @ np.linalg.inv(oMtip)
    center = baseMo[:3, :3] @ center_world + baseMo[:3, 3]
    center.setflags(write=False)  # (kept and shared by the robot's plans)
    return Reach(center=center, radius=radius)


def _travel(model: pin.Model, joint: int, limits: bool) -> float:
    """How far joint ``joint`` can move its own origin, m (0 for turning joints, inf if unknown)."""
    jm = model.joints[joint]
    name = jm.shortname()
    if name.startswith(_TURNING):
        return 0.0
    if not name.startswith(_SLIDING) or name.startswith("JointModelPlanar") or jm.nq != 1 or not limits:
        return math.inf
    i = jm.idx_q
    lo, hi = float(model.lowerPositionLimit[i]), float(model.upperPositionLimit[i])
    axis = getattr(jm.extract(), "axis", None)
    scale = float(np.linalg.norm(axis)) if axis is not None else 1.0
    return max(abs(lo), abs(hi)) * scale  # (inf for unlimited joints)
