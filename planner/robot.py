"""A serial chain of a URDF robot, with Pinocchio kinematics.

:class:`Robot` reads and checks a URDF with :func:`planner.urdf.read_urdf` (clear errors with
the file, line and joint; the chain from ``base`` to ``tip``), then builds a Pinocchio model
reduced to the planned joints: every other joint (Baxter's head, other arm, grippers) is locked
at its neutral value or at a value the caller gives. A ``<mimic>`` joint on the chain follows
its leader (Pinocchio's mimic joints): it is not planned, and the leader's Jacobian column
carries both motions.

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

import contextlib
import difflib
import logging
import math
import numbers
import os
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from planner.errors import InvalidConfigurationError, RobotError
from planner.urdf import MOVABLE_TYPES, UrdfJoint, UrdfTree, read_urdf

logger = logging.getLogger(__name__)

__all__ = [
    "Robot",
    "JointSpace",
    "ExampleRobot",
    "example_names",
    "example_robots",
    "example_urdf_path",
    "example_srdf_path",
    "frame_id",
    "tip_jacobian",
    "DEFAULT_TIPS",
    "ARM_MIN_JOINTS",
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
    if not isinstance(name, str):
        raise RobotError(f"example robot name must be a str, like 'baxter'; got {name!r}")
    loader = erd.ROBOTS.get(name)
    if loader is None:
        names = sorted(erd.ROBOTS)
        examples = ", ".join(n for n in ("baxter", "panda", "ur5", "kinova", "xarm7") if n in erd.ROBOTS)
        raise RobotError(
            _not_found(f"unknown example robot {name!r}", name, names)
            + f" (`planner robots` lists the {len(names)} installed robots; arms include {examples})"
        )
    subpath = f"{loader.path}/{loader.urdf_subpath}/{loader.urdf_filename}"
    try:
        robots_dir = Path(erd.getModelPath(subpath))
    except OSError as err:
        raise RobotError(f"example robot {name!r}: {subpath} is not installed ({err})") from err
    urdf = (robots_dir / subpath).resolve()
    # Meshes are package://example-robot-data/robots/...: they resolve against <share>/,
    # the folder above example-robot-data/robots/<robot>/<subpath>/.
    return urdf, urdf.parents[len(Path(subpath).parts) + 1]


#: A fixed-base robot with a serial chain of at least this many joints counts as an arm.
ARM_MIN_JOINTS = 5


@dataclass(frozen=True)
class ExampleRobot:
    """One example-robot-data robot, as ``planner robots`` lists it.

    Attributes:
        name: the example name (``Robot.from_example(name)``).
        arm: True for an arm: a robot with a default tip in :data:`DEFAULT_TIPS`, or a fixed-base
            robot (example-robot-data adds no free-flyer joint) with a serial chain of at least
            :data:`ARM_MIN_JOINTS` movable joints from the root link to some link.
        default_tip: the tip ``from_example`` uses without ``tip=``, or None.
        fixed_base: False for robots that example-robot-data loads on a free-flyer joint (legged,
            flying, humanoid, floating robots).
        chain_joints, chain_tip: for an arm without a default tip, its longest serial chain (the
            number of movable joints and the link at its end: a ``tip=`` to start from); else None.
        problem: why the URDF could not be read (then ``arm`` is False), or None.
    """

    name: str
    arm: bool
    default_tip: str | None
    fixed_base: bool
    chain_joints: int | None = None
    chain_tip: str | None = None
    problem: str | None = None


def example_robots() -> list[ExampleRobot]:
    """Every robot of the installed example-robot-data package, sorted by name, with its arm mark.

    Only the fixed-base robots without a default tip have their URDF read (about a third of
    them), which keeps this fast.
    """
    erd = _example_package()
    out = []
    for name in sorted(erd.ROBOTS):
        fixed = not getattr(erd.ROBOTS[name], "free_flyer", False)
        tip = DEFAULT_TIPS.get(name)
        if tip is not None or not fixed:
            out.append(ExampleRobot(name, arm=tip is not None, default_tip=tip, fixed_base=fixed))
            continue
        try:
            chain_tip, joints = read_urdf(example_urdf_path(name)[0]).longest_chain()
        except RobotError as err:
            out.append(ExampleRobot(name, arm=False, default_tip=None, fixed_base=fixed, problem=str(err)))
            continue
        arm = joints >= ARM_MIN_JOINTS
        out.append(
            ExampleRobot(
                name,
                arm=arm,
                default_tip=None,
                fixed_base=fixed,
                chain_joints=joints if arm else None,
                chain_tip=chain_tip if arm else None,
            )
        )
    return out


# ---------------------------------------------------------------------------------------------
# loading helpers: argument checks, the Pinocchio model, mimic joints, locked values
# ---------------------------------------------------------------------------------------------
def _not_found(message: str, name: str, choices: Sequence[str]) -> str:
    """``message`` plus "; did you mean 'x'?" when some of ``choices`` are close to ``name``."""
    close = difflib.get_close_matches(name, list(choices), n=3, cutoff=0.6)
    if not close:
        return message
    others = f" (or {', '.join(repr(c) for c in close[1:])})" if len(close) > 1 else ""
    return f"{message}; did you mean {close[0]!r}{others}?"


def _names_argument(value, what: str) -> list[str] | None:
    """A list of names from ``None`` or a sequence of str (a lone str is refused: it is not a list)."""
    if value is None:
        return None
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise RobotError(f"{what} must be a list of names, like ['a', 'b']; got {value!r}")
    bad = [v for v in value if not isinstance(v, str)]
    if bad:
        raise RobotError(f"{what} must be names (str); got {bad[0]!r} in {list(value)!r}")
    return list(value)


def _check_arguments(urdf_path, tip, base, joints, package_dirs, locked, name):
    """Check the constructor's arguments' types; return (joints, locked values, package dirs)."""
    if not isinstance(urdf_path, (str, os.PathLike)):
        raise RobotError(f"the URDF path must be a file name (str or os.PathLike); got {urdf_path!r}")
    for what, value, optional in (("tip", tip, False), ("base", base, True), ("name", name, True)):
        if not (isinstance(value, str) and value) and not (optional and value is None):
            raise RobotError(f"{what} must be a frame name (a non-empty str); got {value!r}")
    joints = _names_argument(joints, "joints")
    if package_dirs is None:
        dirs: list[str] = []
    elif isinstance(package_dirs, (str, bytes)) or not isinstance(package_dirs, Sequence):
        raise RobotError(f"package_dirs must be a list of folders; got {package_dirs!r}")
    else:
        bad = [d for d in package_dirs if not isinstance(d, (str, os.PathLike))]
        if bad:
            raise RobotError(f"package_dirs must be folder names (str or os.PathLike); got {bad[0]!r}")
        dirs = [str(Path(d)) for d in package_dirs]
    if locked is None:
        values: dict[str, float] = {}
    elif not isinstance(locked, Mapping):
        raise RobotError(f"locked must be a dict of joint values, like {{'head_pan': 0.3}} (rad or m); got {locked!r}")
    else:
        values = {}
        for key, value in locked.items():
            if not isinstance(key, str):
                raise RobotError(f"locked: joint names must be str; got {key!r}")
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
                raise RobotError(f"locked value of joint {key!r} is {value!r}; expected a finite number (rad or m)")
            values[key] = float(value)
    return joints, values, dirs


def _check_chain_mimics(tree: UrdfTree, followers: Mapping[str, UrdfJoint]) -> None:
    """A mimic joint on the chain needs a one-coordinate leader that is not a mimic joint itself."""
    for follower in followers.values():
        rule = follower.mimic
        assert rule is not None
        where = f"{tree.where(follower.line)}: joint {follower.name!r} on the chain"
        leader = tree.joints.get(rule.joint)
        if leader is None:
            raise RobotError(f"{where} mimics joint {rule.joint!r}, which the URDF does not define")
        if not leader.plannable:
            kind = "a mimic joint itself" if leader.mimic is not None else f"a {leader.type} joint"
            raise RobotError(
                f"{where} mimics joint {rule.joint!r}, which is {kind}; a mimic joint must follow a revolute, "
                "continuous or prismatic joint"
            )


def _planned_joints(joints, chain_joints, followers, base: str, tip: str) -> list[str]:
    """The joints to plan, in base-to-tip order: ``joints`` checked against the chain, or the whole chain."""
    if joints is None:
        planned = list(chain_joints)
    else:
        named_followers = [j for j in joints if j in followers]
        if named_followers:
            rule = followers[named_followers[0]].mimic
            raise RobotError(
                f"joint {named_followers[0]!r} is a mimic joint (= {rule.multiplier:g} * {rule.joint!r} "
                f"+ {rule.offset:g}): it moves with {rule.joint!r} and cannot be planned on its own"
            )
        off_chain = [j for j in joints if j not in chain_joints]
        if off_chain:
            raise RobotError(
                f"joints {off_chain} are not movable joints on the chain {base!r} → {tip!r}; "
                f"chain joints are: {', '.join(chain_joints)}"
            )
        if len(set(joints)) != len(joints):
            raise RobotError(f"joints {joints} name a joint twice")
        planned = [j for j in chain_joints if j in joints]  # base-to-tip order
    if not planned:
        raise RobotError(f"no movable joint between {base!r} and {tip!r}")
    return planned


@contextlib.contextmanager
def _native_stderr() -> Iterator[list[str]]:
    """Capture what C++ code prints on file descriptor 2 (urdfdom's messages) into the yielded list.

    The list gets the captured text after the block. Descriptor 2 is the whole process's: while
    Pinocchio parses (milliseconds), other threads' native stderr output lands here too (and goes
    into the error or the debug log). Without a real descriptor 2 (some embedded interpreters)
    nothing is captured.
    """
    out: list[str] = []
    try:
        saved = os.dup(2)
    except OSError:
        yield out
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield out
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            out.append(sink.read(100_000).decode(errors="replace"))


def _pinocchio_model(path: Path, mimic: bool) -> pin.Model:
    """The full Pinocchio model of a checked URDF; urdfdom's own messages go into the error, not onto stderr."""
    with _native_stderr() as printed:
        try:
            model = pin.buildModelFromUrdf(str(path), mimic=mimic)
            error = None
        except (RuntimeError, ValueError) as err:
            error = err
    said = " ".join(" ".join(printed).split())
    if error is not None:
        detail = f" (urdfdom: {said[:500]})" if said else ""
        hint = "; its mimic joints could not be modelled" if mimic else ""
        raise RobotError(f"Pinocchio cannot build a model from {str(path)!r}{hint}: {error}{detail}") from error
    if said:
        logger.debug("Pinocchio's URDF parser printed: %s", said)
    return model


def _reduced_model(full: pin.Model, lock_ids: Sequence[int], q_ref: np.ndarray, tree: UrdfTree) -> pin.Model:
    """``pin.buildReducedModel``, its failures as a RobotError that names the likely cause."""
    try:
        return pin.buildReducedModel(full, list(lock_ids), q_ref)
    except (RuntimeError, ValueError) as err:
        shared = [full.names[jid] for jid in lock_ids if full.names[jid] in tree.link_lines]
        cause = (
            f": locked joint {shared[0]!r} has the name of a link too, which Pinocchio 4.1 cannot reduce "
            "(plan that joint, or rename it in the URDF)"
            if shared
            else ""
        )
        raise RobotError(
            f"Pinocchio cannot lock the joints off the chain of {str(tree.path)!r}{cause} ({err})"
        ) from err


def _mimic_rules(full: pin.Model, tree: UrdfTree) -> dict:
    """The ``<mimic>`` rule of each mimic joint of a Pinocchio model built with ``mimic=True``, by name."""
    return {
        full.names[jid]: tree.joints[full.names[jid]].mimic
        for jid in range(1, full.njoints)
        if full.nqs[jid] == 0 and tree.joints[full.names[jid]].mimic is not None
    }


def _locked_configuration(full: pin.Model, values: Mapping[str, float], planned: Sequence[str], mimics) -> np.ndarray:
    """Pinocchio's neutral configuration of ``full`` with the locked ``values`` set (checked)."""
    q_ref = pin.neutral(full)
    names = list(full.names)
    for jname, value in values.items():
        if jname not in names:
            raise RobotError(
                _not_found(f"locked joint {jname!r} not found", jname, names[1:])
                + f" (the URDF has {len(names) - 1} movable joints)"
            )
        if jname in planned:
            raise RobotError(f"joint {jname!r} is planned; it cannot also be locked")
        if jname in mimics:
            continue  # checked below, once the leaders are set
        jid = full.getJointId(jname)
        idx, nqj = full.idx_qs[jid], full.nqs[jid]
        q_ref[idx : idx + nqj] = _joint_to_pin(value, nqj)
    for jname, value in values.items():
        rule = mimics.get(jname)
        if rule is None:
            continue
        rule_text = f"{jname} = {rule.multiplier:g} * {rule.joint} + {rule.offset:g}"
        if rule.joint in planned:
            raise RobotError(
                f"joint {jname!r} is a mimic joint ({rule_text}) of planned joint {rule.joint!r}; it cannot be locked"
            )
        expected = _locked_value(full, q_ref, full.getJointId(jname), mimics)
        if abs(value - expected) > 1e-9 * max(1.0, abs(value)):
            raise RobotError(
                f"joint {jname!r} is a mimic joint ({rule_text}): with {rule.joint!r} at "
                f"{_locked_value(full, q_ref, full.getJointId(rule.joint), mimics):g} it is at {expected:g}, "
                f"not {value:g}; lock {rule.joint!r} instead"
            )
    return q_ref


def _locked_value(full: pin.Model, q_ref: np.ndarray, jid: int, mimics) -> float:
    """The value (rad or m) of joint ``jid`` in ``q_ref``; a mimic joint's from its leader's."""
    rule = mimics.get(full.names[jid])
    if rule is not None:
        leader = full.getJointId(rule.joint)
        return rule.multiplier * _locked_value(full, q_ref, leader, {}) + rule.offset
    idx, nqj = full.idx_qs[jid], full.nqs[jid]
    return _joint_from_pin(q_ref[idx : idx + nqj])


def _narrow_to_followers(robot: Robot, tree: UrdfTree, jids: Sequence[int], lower: list, upper: list) -> None:
    """Shrink each planned joint's limits so that its mimic followers stay within theirs.

    A follower f = m·q + o with limits [f_lo, f_hi] bounds the leader q to [(f_lo − o)/m,
    (f_hi − o)/m] (swapped for m < 0). The reduced model's limits are set to match.
    """
    index = {robot.model.names[jid]: k for k, jid in enumerate(jids)}
    for follower, (leader, m, o) in robot.mimic_joints.items():
        joint = tree.joints[follower]
        k = index.get(leader)
        if k is None or joint.type == "continuous" or m == 0.0:
            continue
        lo, hi = sorted(((joint.lower - o) / m, (joint.upper - o) / m))
        new_lo, new_hi = max(lower[k], lo), min(upper[k], hi)
        if new_lo > new_hi:
            raise RobotError(
                f"{tree.where(joint.line)}: no value of joint {leader!r} keeps its mimic joint {follower!r} "
                f"({follower} = {m:g} * {leader} + {o:g}) within [{joint.lower:g}, {joint.upper:g}]"
            )
        if (new_lo, new_hi) != (lower[k], upper[k]):
            logger.info("limits of %r narrowed to [%g, %g] by its mimic joint %r", leader, new_lo, new_hi, follower)
            lower[k], upper[k] = new_lo, new_hi
            i = robot.model.idx_qs[jids[k]]
            robot.model.lowerPositionLimit[i] = new_lo
            robot.model.upperPositionLimit[i] = new_hi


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
        locked: the value each locked joint is held at (rad or m), by name (a locked mimic
            joint's value follows from its locked leader's).
        mimic_joints: the mimic joints that move with a planned joint, by name:
            ``(leader, multiplier, offset)``, value = multiplier · leader + offset (empty for most robots).
        model: the reduced Pinocchio model (planned joints, and their mimic joints); ``data`` its workspace.
        base_pose: (4, 4) pose of the base link in Pinocchio's world (the URDF root).
        srdf_path: the SRDF whose disabled collision pairs the collision model skips, or None.
        collision_model: the collision geometry (``planner.collision``), built on first use;
            ``collisions(q, scene)`` and ``clearance(q, scene)`` query it.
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
        srdf_strict: bool = True,
    ) -> None:
        """Build the chain; see :meth:`from_urdf` for the arguments.

        ``srdf_strict=False`` skips SRDF entries naming links this URDF lacks (used for the SRDF an
        example robot ships, which may describe a larger robot); otherwise they are an error.
        """
        joints, locked_values, dirs = _check_arguments(urdf_path, tip, base, joints, package_dirs, locked, name)
        self.urdf_path = Path(urdf_path).resolve()
        tree = read_urdf(self.urdf_path)
        self.name = name or tree.name
        self.package_dirs = dirs or [str(self.urdf_path.parent)]
        robot_text = f"robot {name!r}" if name else f"URDF {str(urdf_path)!r}"
        frames_hint = f"`planner info --robot {name or str(urdf_path)} --frames` lists them"

        self.base = base if base is not None else tree.root
        if self.base not in tree.link_lines:
            raise RobotError(
                _not_found(f"base link {self.base!r} not found in {robot_text}", self.base, tree.links)
                + f" (its {len(tree.links)} links: {frames_hint})"
            )
        if tip in tree.link_lines:
            tip_link = tip
        elif tip in tree.joints:
            tip_link = tree.joints[tip].child
        else:
            raise RobotError(
                _not_found(f"frame {tip!r} not found in {robot_text}", tip, [*tree.links, *tree.joints])
                + f" (the frames are its {len(tree.links)} links and {len(tree.joints)} joints: {frames_hint})"
            )
        self.tip = tip
        chain = tree.chain(self.base, tip_link)
        chain_joints = [j.name for j in chain if j.plannable]
        followers = {j.name: j for j in chain if j.type in MOVABLE_TYPES and j.mimic is not None}
        _check_chain_mimics(tree, followers)

        planned = _planned_joints(joints, chain_joints, followers, self.base, tip)
        full = _pinocchio_model(self.urdf_path, mimic=bool(followers))
        mimics = _mimic_rules(full, tree)  # follower name -> its <mimic> (a mimic model only)

        # Lock everything else at neutral, or at the value asked for.
        q_ref = _locked_configuration(full, locked_values, planned, mimics)
        # A follower of a planned joint stays in the model and moves with it; every other joint is locked.
        kept = set(planned) | {f for f, rule in mimics.items() if rule.joint in planned}
        lock_ids = [jid for jid in range(1, full.njoints) if full.names[jid] not in kept]
        self.locked = {full.names[jid]: _locked_value(full, q_ref, jid, mimics) for jid in lock_ids}
        self.full_model = full
        self.full_q_reference = q_ref
        self.model = _reduced_model(full, lock_ids, q_ref, tree) if lock_ids else full
        #: Mimic joints that move with a planned joint: follower name → (leader, multiplier, offset).
        self.mimic_joints = {f: (r.joint, r.multiplier, r.offset) for f, r in mimics.items() if f in kept}
        if self.mimic_joints and self.model is full:  # its limits may be narrowed below: keep full_model's
            self.model = pin.Model(full)
        # Pinocchio 4.1 pickles mimic joints into a model that crashes: keep the text to rebuild from.
        try:
            self._mimic_urdf = self.urdf_path.read_text(encoding="utf-8") if mimics else None
        except (OSError, UnicodeError) as err:
            raise RobotError(f"cannot read URDF {str(self.urdf_path)!r} as UTF-8 text: {err}") from err
        self.data = self.model.createData()

        jids = [jid for jid in range(1, self.model.njoints) if self.model.nqs[jid] > 0]  # mimic joints have none
        self.joint_names = tuple(self.model.names[jid] for jid in jids)
        self.joint_types = tuple(tree.joints[j].type for j in self.joint_names)
        self.n = len(self.joint_names)
        self._nqs = np.array([self.model.nqs[jid] for jid in jids])
        self._simple = bool(np.all(self._nqs == 1))  # then q is Pinocchio's q (mimic joints add none)
        lower, upper = [], []
        for jid, jtype in zip(jids, self.joint_types):
            if jtype == "continuous":
                lower.append(-np.inf)
                upper.append(np.inf)
            else:
                i = self.model.idx_qs[jid]
                lower.append(self.model.lowerPositionLimit[i])
                upper.append(self.model.upperPositionLimit[i])
        _narrow_to_followers(self, tree, jids, lower, upper)
        for jname, lo, hi in zip(self.joint_names, lower, upper):
            if lo == hi:
                logger.warning("planned joint %r has no range (lower = upper = %g): it cannot move; lock it", jname, lo)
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
            from planner.srdf import read_srdf

            if not isinstance(srdf, (str, os.PathLike)):
                raise RobotError(f"srdf {srdf!r} is not a file name")
            self.srdf_path = Path(srdf).resolve()
            read_srdf(self.srdf_path, tree.links, strict=srdf_strict)
        self._collision = None

    def __getstate__(self) -> dict:
        """Pickled state: the attributes, without the collision model (rebuilt on first use).

        A robot with mimic joints also leaves out its Pinocchio models.

        Pinocchio 4.1 serializes mimic joints into a model whose forward kinematics crashes the
        process, so such a robot rebuilds its models from the URDF text on unpickling.
        """
        state = self.__dict__.copy()
        state["_collision"] = None  # the collision model is rebuilt on first use
        if state.get("_mimic_urdf") is not None:
            full, model = state.pop("full_model"), state.pop("model")
            del state["data"]
            kept = set(model.names)
            state["_pickled_lock_ids"] = [jid for jid in range(1, full.njoints) if full.names[jid] not in kept]
            state["_pickled_limits"] = (model.lowerPositionLimit.copy(), model.upperPositionLimit.copy())
        return state

    def __setstate__(self, state: dict) -> None:
        """Restore a pickled robot (see :meth:`__getstate__`)."""
        lock_ids = state.pop("_pickled_lock_ids", None)
        limits = state.pop("_pickled_limits", None)
        if lock_ids is not None and limits is not None:
            full = pin.buildModelFromXML(state["_mimic_urdf"], mimic=True)
            model = pin.buildReducedModel(full, lock_ids, state["full_q_reference"]) if lock_ids else pin.Model(full)
            model.lowerPositionLimit, model.upperPositionLimit = limits
            state.update(full_model=full, model=model, data=model.createData())
        self.__dict__.update(state)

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
        strict = srdf is not None  # the shipped SRDF may name links of a larger robot (talos_arm: Talos's)
        if srdf is None:
            srdf = example_srdf_path(name)
        return cls(
            urdf,
            tip=tip,
            base=base,
            joints=joints,
            package_dirs=[package_dir],
            locked=locked,
            name=name,
            srdf=srdf,
            srdf_strict=strict,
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
        return self._fk_unchecked(self._q(q))

    def _fk_unchecked(self, q: np.ndarray) -> np.ndarray:
        """:meth:`fk` without checking q: for the planner's loops, whose q is a finite float (n,) array."""
        pin.forwardKinematics(self.model, self.data, self.to_pinocchio(q))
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
        return self._fk_tip_jacobian_unchecked(self._q(q))

    def _fk_tip_jacobian_unchecked(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`fk_tip_jacobian` without checking q: for the planner's loops, whose q is a finite float (n,) array.

        The direct Pinocchio call when the base is Pinocchio's world frame and the model has
        more than one joint (the common case).
        """
        if self._simple and self._baseMo is None and self.n > 1:  # no conversion of q, J or the pose needed
            jac = pin.computeFrameJacobian(self.model, self.data, q, self.tip_frame_id, pin.LOCAL_WORLD_ALIGNED)
            return self.data.oMf[self.tip_frame_id].homogeneous, jac
        q_pin = self.to_pinocchio(q)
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
        if getattr(self, "_collision", None) is None:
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
