"""Joint velocity and acceleration limits for time parameterization, and where each came from.

Velocity limits come from the URDF (``<limit velocity="...">``, which Pinocchio keeps in
``model.velocityLimit``, one entry per joint velocity — also for continuous joints, whose
position is a (cos, sin) pair). A URDF has no acceleration limits, so they come from the user:
one number for all joints, one per joint, or a MoveIt ``joint_limits.yaml`` file (the
convention MoveIt configuration packages ship)::

    joint_limits:
      left_s0:
        has_velocity_limits: true
        max_velocity: 1.0
        has_acceleration_limits: true
        max_acceleration: 1.0

Precedence, per joint and per quantity: a value given as an argument, then the yaml file
(where ``has_*_limits`` is true), then the URDF (velocity only), then the default:
:data:`DEFAULT_ACCELERATION` (and :data:`DEFAULT_VELOCITY` for a URDF joint without a velocity
limit). Then the scale factors multiply (MoveIt's ``max_velocity_scaling_factor`` and
``max_acceleration_scaling_factor``). The yaml file's ``default_velocity_scaling_factor`` and
``default_acceleration_scaling_factor`` are read and recorded but not applied: pass the
scales explicitly. Units: rad/s and rad/s² (m/s, m/s² for prismatic joints).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import InvalidOptionError, PlanFileError

logger = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_ACCELERATION",
    "DEFAULT_VELOCITY",
    "JointLimits",
    "MoveItLimits",
    "joint_limits",
    "read_joint_limits_yaml",
]

#: Acceleration limit (rad/s², or m/s²) used when none is given: the value Rethink's
#: ``baxter_moveit_config`` sets for every Baxter joint, and well below the published limits
#: of the other example arms (Franka Panda 7.5–20 rad/s²), so conservative for all of them.
DEFAULT_ACCELERATION = 1.0
#: Velocity limit (rad/s, or m/s) for a joint whose URDF gives none (``velocity="0"`` or absent).
DEFAULT_VELOCITY = 1.0


@dataclass(frozen=True)
class JointLimits:
    """The limits a trajectory is timed with, per joint, and where each came from.

    Attributes:
        joint_names: the n joints.
        lower: lower position limits, shape (n,), rad or m (−inf for continuous joints).
        upper: upper position limits, shape (n,).
        velocity: velocity limits after ``velocity_scale``, shape (n,), rad/s or m/s.
        acceleration: acceleration limits after ``acceleration_scale``, (n,), rad/s² or m/s².
        velocity_source: per joint, ``"urdf"``, ``"user"``, ``"yaml"`` or ``"default"``.
        acceleration_source: per joint, ``"user"``, ``"yaml"`` or ``"default"``.
        velocity_scale: the factor applied to the velocity limits, in (0, 1].
        acceleration_scale: the factor applied to the acceleration limits, in (0, 1].
        yaml_path: the joint_limits.yaml file read, or None.
    """

    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    velocity_source: tuple[str, ...]
    acceleration_source: tuple[str, ...]
    velocity_scale: float = 1.0
    acceleration_scale: float = 1.0
    yaml_path: str | None = None

    @property
    def uses_default_acceleration(self) -> bool:
        """True when some joint's acceleration limit is :data:`DEFAULT_ACCELERATION` (none was given)."""
        return "default" in self.acceleration_source

    def summary(self) -> str:
        """One line per kind: the limits and their sources, e.g. for the CLI."""

        def line(kind: str, values: np.ndarray, sources: Sequence[str], scale: float, unit: str) -> str:
            groups: dict[str, list[str]] = {}
            for name, value, source in zip(self.joint_names, values, sources, strict=True):
                groups.setdefault(source, []).append(f"{name} {value:.4g}")
            parts = []
            for source, items in groups.items():
                note = f" (none given: default {DEFAULT_ACCELERATION:g})" if source == "default" and kind == "a" else ""
                parts.append(f"{source}{note}: " + ", ".join(items))
            scaled = f" x scale {scale:g}" if scale != 1.0 else ""
            return f"{kind}_max [{unit}]{scaled}: " + "; ".join(parts)

        return "\n".join(
            [
                line("v", self.velocity, self.velocity_source, self.velocity_scale, "rad/s"),
                line("a", self.acceleration, self.acceleration_source, self.acceleration_scale, "rad/s^2"),
            ]
        )

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly record (lists and strings; ±inf position limits as None)."""

        def finite(values: np.ndarray) -> list[float | None]:
            return [float(v) if math.isfinite(v) else None for v in values]

        return {
            "joint_names": list(self.joint_names),
            "lower": finite(self.lower),
            "upper": finite(self.upper),
            "velocity": [float(v) for v in self.velocity],
            "acceleration": [float(v) for v in self.acceleration],
            "velocity_source": list(self.velocity_source),
            "acceleration_source": list(self.acceleration_source),
            "velocity_scale": self.velocity_scale,
            "acceleration_scale": self.acceleration_scale,
            "yaml_path": self.yaml_path,
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> JointLimits:
        """Inverse of :meth:`as_dict` (a trajectory file's record).

        Raises:
            PlanFileError: a missing key or a value of the wrong shape.
        """
        try:
            names = tuple(str(n) for n in doc["joint_names"])
            n = len(names)

            def array(key: str, fill: float) -> np.ndarray:
                out = np.array([fill if v is None else float(v) for v in doc[key]], dtype=float)
                if out.shape != (n,):
                    raise PlanFileError(f"joint limits record: {key!r} has {out.size} values for {n} joints")
                return out

            return cls(
                joint_names=names,
                lower=array("lower", -math.inf),
                upper=array("upper", math.inf),
                velocity=array("velocity", math.nan),
                acceleration=array("acceleration", math.nan),
                velocity_source=tuple(str(s) for s in doc["velocity_source"]),
                acceleration_source=tuple(str(s) for s in doc["acceleration_source"]),
                velocity_scale=float(doc.get("velocity_scale", 1.0)),
                acceleration_scale=float(doc.get("acceleration_scale", 1.0)),
                yaml_path=doc.get("yaml_path"),
            )
        except KeyError as err:
            raise PlanFileError(f"joint limits record has no {err.args[0]!r}") from err
        except (TypeError, ValueError) as err:
            raise PlanFileError(f"joint limits record is malformed: {err}") from err


@dataclass(frozen=True)
class MoveItLimits:
    """What a MoveIt ``joint_limits.yaml`` says, for the joints it lists.

    Attributes:
        path: the file.
        velocity: max_velocity of each joint with ``has_velocity_limits: true``, by name.
        acceleration: max_acceleration of each joint with ``has_acceleration_limits: true``.
        joints: every joint the file lists.
        default_velocity_scaling_factor: the file's value, or None (recorded, not applied).
        default_acceleration_scaling_factor: the file's value, or None (recorded, not applied).
    """

    path: str
    velocity: dict[str, float]
    acceleration: dict[str, float]
    joints: tuple[str, ...]
    default_velocity_scaling_factor: float | None = None
    default_acceleration_scaling_factor: float | None = None


def read_joint_limits_yaml(path: str | os.PathLike) -> MoveItLimits:
    """Read a MoveIt ``joint_limits.yaml``.

    Each entry under ``joint_limits`` is a mapping; ``has_velocity_limits`` and
    ``has_acceleration_limits`` must be booleans when present, and when true the matching
    ``max_velocity`` / ``max_acceleration`` must be a positive finite number. Other keys
    (position, jerk and effort limits) are allowed and ignored.

    Args:
        path: the file.

    Returns:
        A :class:`MoveItLimits`.

    Raises:
        PlanFileError: the file cannot be read, is not YAML, has no ``joint_limits`` mapping,
            or an entry is malformed (the message names the file, the joint and the key).
    """
    import yaml

    where = str(path)
    from planner.io import GOAL_FILE_MAX_BYTES, read_bounded

    try:  # (a FIFO or a device is refused, not read; at most 64 MiB)
        text = read_bounded(path, GOAL_FILE_MAX_BYTES, "joint limits file").decode("utf-8")
    except UnicodeDecodeError as err:
        raise PlanFileError(f"cannot read joint limits file {where!r}: {err}") from err
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise PlanFileError(f"joint limits file {where!r} is not valid YAML: {' '.join(str(err).split())}") from err
    if not isinstance(doc, Mapping) or not isinstance(doc.get("joint_limits"), Mapping):
        raise PlanFileError(
            f"joint limits file {where!r} has no 'joint_limits:' mapping of joint names "
            "(MoveIt's joint_limits.yaml layout: joint_limits: {NAME: {has_velocity_limits: true, max_velocity: V, "
            "has_acceleration_limits: true, max_acceleration: A}})"
        )
    velocity: dict[str, float] = {}
    acceleration: dict[str, float] = {}
    for name, entry in doc["joint_limits"].items():
        if not isinstance(entry, Mapping):
            raise PlanFileError(
                f"joint limits file {where!r}: joint {name!r} must be a mapping of has_*_limits / max_* keys; "
                f"got {entry!r}"
            )
        for kind, store in (("velocity", velocity), ("acceleration", acceleration)):
            flag = entry.get(f"has_{kind}_limits", False)
            if not isinstance(flag, bool):
                raise PlanFileError(
                    f"joint limits file {where!r}: joint {name!r} has has_{kind}_limits = {flag!r}; "
                    "expected true or false"
                )
            if not flag:
                continue
            if f"max_{kind}" not in entry:
                raise PlanFileError(
                    f"joint limits file {where!r}: joint {name!r} has has_{kind}_limits: true but no max_{kind}"
                )
            value = entry[f"max_{kind}"]
            if not _positive_number(value):
                raise PlanFileError(
                    f"joint limits file {where!r}: joint {name!r} has max_{kind} = {value!r}; "
                    "expected a positive number"
                )
            store[str(name)] = float(value)

    def factor(key: str) -> float | None:
        value = doc.get(key)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= 1:
            raise PlanFileError(f"joint limits file {where!r}: {key} = {value!r}; expected a number in (0, 1]")
        return float(value)

    return MoveItLimits(
        path=where,
        velocity=velocity,
        acceleration=acceleration,
        joints=tuple(str(k) for k in doc["joint_limits"]),
        default_velocity_scaling_factor=factor("default_velocity_scaling_factor"),
        default_acceleration_scaling_factor=factor("default_acceleration_scaling_factor"),
    )


def _positive_number(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value) and value > 0


def urdf_velocity_limits(robot: Any) -> np.ndarray:
    """The URDF velocity limit of each planned joint, (n,), rad/s or m/s (0 where the URDF has none).

    Read from the reduced Pinocchio model's ``velocityLimit`` at each joint's velocity index
    (continuous joints have two position coordinates but one velocity).
    """
    model = robot.model
    return np.array([float(model.velocityLimit[model.idx_vs[j]]) for j in range(1, model.njoints)], dtype=float)


def _per_joint(value: Any, n: int, what: str, names: Sequence[str]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise InvalidOptionError(f"{what} = {value!r} is not a number or a list of {n} numbers") from err
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise InvalidOptionError(
            f"{what} has {arr.size} values {arr.ravel().tolist()}; expected one number or {n} "
            f"(joints {', '.join(names)})"
        )
    bad = [f"{name} = {v!r}" for name, v in zip(names, arr.tolist(), strict=True) if not (math.isfinite(v) and v > 0)]
    if bad:
        raise InvalidOptionError(f"{what} must be positive and finite; got {', '.join(bad)}")
    return arr


def _scale(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not 0 < value <= 1:
        raise InvalidOptionError(f"{what} = {value!r} is out of range; expected a number in (0, 1]")
    return float(value)


def joint_limits(
    robot: Any,
    max_velocity: Any = None,
    max_acceleration: Any = None,
    *,
    yaml_path: str | os.PathLike | None = None,
    velocity_scale: float = 1.0,
    acceleration_scale: float = 1.0,
) -> JointLimits:
    """The velocity and acceleration limits of ``robot``'s planned joints (see the module docstring).

    Args:
        robot: a :class:`planner.Robot` (its reduced Pinocchio model gives the URDF velocity
            limits; ``lower``/``upper`` the position limits).
        max_velocity: one number or one per joint (rad/s or m/s); default from yaml / URDF.
        max_acceleration: one number or one per joint (rad/s² or m/s²); default from yaml,
            else :data:`DEFAULT_ACCELERATION`.
        yaml_path: a MoveIt ``joint_limits.yaml`` (see :func:`read_joint_limits_yaml`).
        velocity_scale: factor in (0, 1] on every velocity limit.
        acceleration_scale: factor in (0, 1] on every acceleration limit.

    Returns:
        A :class:`JointLimits`.

    Raises:
        InvalidOptionError: a limit that is not positive and finite, the wrong count, or a
            scale outside (0, 1].
        PlanFileError: a malformed yaml file, or one that names none of the planned joints.
    """
    names = tuple(robot.joint_names)
    n = len(names)
    v_scale = _scale(velocity_scale, "velocity_scale")
    a_scale = _scale(acceleration_scale, "acceleration_scale")
    urdf = urdf_velocity_limits(robot)
    velocity = np.where(urdf > 0, urdf, DEFAULT_VELOCITY)
    v_source = ["urdf" if u > 0 else "default" for u in urdf]
    acceleration = np.full(n, DEFAULT_ACCELERATION)
    a_source = ["default"] * n
    moveit = None
    if yaml_path is not None:
        moveit = read_joint_limits_yaml(yaml_path)
        if not set(moveit.joints) & set(names):
            raise PlanFileError(
                f"joint limits file {moveit.path!r} names none of the planned joints ({', '.join(names)}); "
                f"it lists: {', '.join(moveit.joints) or 'nothing'}"
            )
        for i, name in enumerate(names):
            if name in moveit.velocity:
                velocity[i], v_source[i] = moveit.velocity[name], "yaml"
            if name in moveit.acceleration:
                acceleration[i], a_source[i] = moveit.acceleration[name], "yaml"
    if max_velocity is not None:
        velocity, v_source = _per_joint(max_velocity, n, "max_velocity", names), ["user"] * n
    if max_acceleration is not None:
        acceleration, a_source = _per_joint(max_acceleration, n, "max_acceleration", names), ["user"] * n
    above = [f"{a} {v:g} > {u:g}" for a, v, u, s in zip(names, velocity, urdf, v_source) if s != "urdf" and 0 < u < v]
    if above:
        logger.warning("velocity limits above the URDF's: %s", ", ".join(above))
    if "default" in v_source:
        missing = [name for name, s in zip(names, v_source) if s == "default"]
        logger.warning("no velocity limit in the URDF for %s: using %g", ", ".join(missing), DEFAULT_VELOCITY)
    if "default" in a_source:
        logger.info("no acceleration limit given for some joints: using the default %g", DEFAULT_ACCELERATION)
    lower, upper = np.array(robot.lower, dtype=float), np.array(robot.upper, dtype=float)
    out = JointLimits(
        joint_names=names,
        lower=lower,
        upper=upper,
        velocity=velocity * v_scale,
        acceleration=acceleration * a_scale,
        velocity_source=tuple(v_source),
        acceleration_source=tuple(a_source),
        velocity_scale=v_scale,
        acceleration_scale=a_scale,
        yaml_path=None if moveit is None else moveit.path,
    )
    for array in (out.lower, out.upper, out.velocity, out.acceleration):
        array.setflags(write=False)
    return out
