"""Reading and checking a URDF file: its links, joints and tree, with clear errors.

:func:`read_urdf` parses the file with the standard library's expat parser (no third-party
import, a few milliseconds for an arm) and checks what Pinocchio's URDF parser (urdfdom) would
reject or silently accept, *before* Pinocchio sees the file, so that each error names the file,
the line, the joint or link, the bad value and what was expected:

* the file: exists, is a regular file of at most :data:`MAX_URDF_BYTES`, is UTF-8 (urdfdom reads
  nothing else), is well-formed XML, declares no XML entities, nests at most
  :data:`MAX_XML_DEPTH` deep, has at most :data:`MAX_XML_ELEMENTS` elements, is a ``<robot>``
  with a name (not an unexpanded xacro file);
* the size: at most :data:`MAX_URDF_LINKS` links, :data:`MAX_URDF_JOINTS` joints and
  :data:`MAX_URDF_DOF` degrees of freedom;
* each link and joint: a unique name; a known joint type; parent and child links that exist;
  ``<origin>`` and ``<axis>`` of three finite numbers, a non-zero axis; ``<limit>`` present for
  revolute and prismatic joints (urdfdom requires it), finite, ``lower <= upper`` and
  non-negative ``effort`` and ``velocity``; ``<mimic>`` naming another joint, with a finite
  multiplier and offset (whether that joint exists is checked only where it matters, for a
  mimic joint on a planned chain: Pinocchio ignores mimic rules elsewhere);
* the tree: every link but one (the root) is the child of exactly one joint, and every link
  is reachable from the root (no cycle, no second tree).

Why the caps (measured on this project's 2-core VM with Pinocchio 4.1): Pinocchio's URDF
parser takes time that grows faster than linearly with the number of links (a chain of 2,000
links takes 0.7 s; a chain of 4,000 links, fixed joints or not, crashes the process with a stack
overflow; 10,000 fixed links take 3.5 s and 50,000 take 400 s), and its ``Data`` holds
second-order derivative tensors of size nv³ (``model.createData()`` for 100 degrees of freedom
takes 0.4 s and 60 MB, for 200 2.8 s and 0.5 GB, for 300 7.6 s and 1.7 GB). The largest robots
of example-robot-data have 130 links (tiago_dual) and 101 degrees of freedom (tiago_dual):
1,000 links keep Pinocchio's worst case (a chain) near 0.2 s, and 150 degrees of freedom a
``Data`` near 1 s and 0.3 GB. Real URDFs carry 1–2 kB per link (meshes are separate files), so
1,000 links fit in 2 MB; 10 MB leaves room for comments and long inertia blocks; 200,000 XML
elements bound the parse of such a file to well under a second. A file beyond a cap is refused as
soon as the cap is passed: a larger file before it is read, the 1,001st link or joint or the
200,001st element as the parser reaches it.
"""

from __future__ import annotations

import math
import os
import stat
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from xml.parsers import expat

from planner.errors import RobotError

__all__ = [
    "JOINT_TYPES",
    "MAX_URDF_BYTES",
    "MAX_URDF_DOF",
    "MAX_URDF_JOINTS",
    "MAX_URDF_LINKS",
    "MAX_XML_DEPTH",
    "MAX_XML_ELEMENTS",
    "MOVABLE_TYPES",
    "UrdfJoint",
    "UrdfMimic",
    "UrdfTree",
    "read_urdf",
]

#: The largest URDF file :func:`read_urdf` reads, in bytes (10 MB).
MAX_URDF_BYTES = 10_000_000
#: The most ``<link>`` elements a URDF may have.
MAX_URDF_LINKS = 1000
#: The most ``<joint>`` elements a URDF may have.
MAX_URDF_JOINTS = 1000
#: The most degrees of freedom the joints of a URDF may add up to (revolute, continuous and
#: prismatic 1, planar 3, floating 6; mimic joints count as Pinocchio builds them without the rule).
MAX_URDF_DOF = 150
#: The deepest XML element nesting accepted (a URDF nests about 6 deep).
MAX_XML_DEPTH = 64
#: The most XML elements a URDF may have (example-robot-data's largest, tiago_dual, has 3,851).
MAX_XML_ELEMENTS = 200_000

#: Joint types of the URDF specification.
JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")
#: The one-coordinate joint types a chain may plan.
MOVABLE_TYPES = ("revolute", "continuous", "prismatic")
_WITH_AXIS = ("revolute", "continuous", "prismatic", "planar")
_DOF = {"revolute": 1, "continuous": 1, "prismatic": 1, "planar": 3, "floating": 6, "fixed": 0}
_NEEDS_LIMIT = ("revolute", "prismatic")
#: The sub-elements of ``<joint>`` read here (urdfdom reads the first of each, as here).
_JOINT_PARTS = ("origin", "parent", "child", "axis", "limit", "mimic")


@dataclass(frozen=True)
class UrdfMimic:
    """A ``<mimic>`` rule: this joint's value = ``multiplier`` · value of ``joint`` + ``offset``."""

    joint: str
    multiplier: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class UrdfJoint:
    """One ``<joint>`` of a URDF, as written in the file (units: m and rad).

    Attributes:
        name: the joint name.
        type: one of :data:`JOINT_TYPES`.
        parent, child: link names.
        xyz, rpy: the ``<origin>``, parent link frame → joint frame (m; roll, pitch, yaw in rad).
        axis: the ``<axis>`` in the joint frame, as written (not normalized); (1, 0, 0) by default.
        lower, upper: position limits (rad or m), 0 when absent (as in urdfdom);
            ``has_limit`` says whether a ``<limit>`` element was there.
        effort, velocity: the ``<limit>`` effort (N or N·m) and velocity (rad/s or m/s); None when absent.
        mimic: the ``<mimic>`` rule, or None.
        line: the line of the ``<joint>`` element in the file.
    """

    name: str
    type: str
    parent: str
    child: str
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    lower: float = 0.0
    upper: float = 0.0
    has_limit: bool = False
    effort: float | None = None
    velocity: float | None = None
    mimic: UrdfMimic | None = None
    line: int = 0

    @property
    def plannable(self) -> bool:
        """True for a one-coordinate joint (revolute, continuous, prismatic) that is not a mimic follower."""
        return self.type in MOVABLE_TYPES and self.mimic is None


@dataclass(frozen=True)
class UrdfTree:
    """The checked kinematic tree of a URDF file.

    Attributes:
        path: the file.
        name: the ``<robot name=...>``.
        links: link names in file order.
        joints: joints by name, in file order.
        root: the root link (the one link that is no joint's child).
        link_lines: the line of each ``<link>`` element.
    """

    path: Path
    name: str
    links: tuple[str, ...]
    joints: Mapping[str, UrdfJoint]
    root: str
    link_lines: Mapping[str, int] = field(default_factory=dict)
    _parents: Mapping[str, UrdfJoint] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        """Index the joints by child link."""
        object.__setattr__(self, "_parents", {j.child: j for j in self.joints.values()})

    def parent_joint(self, link: str) -> UrdfJoint | None:
        """The joint whose child is ``link`` (None for the root)."""
        return self._parents.get(link)

    def where(self, line: int) -> str:
        """``"path:line"``, the place of an element in the file."""
        return f"{self.path}:{line}"

    def chain(self, base: str, tip_link: str) -> tuple[UrdfJoint, ...]:
        """The joints from link ``base`` down to link ``tip_link``, base first (all types).

        Raises:
            RobotError: ``tip_link`` is not below ``base`` in the tree.
        """
        joints: list[UrdfJoint] = []
        link = tip_link
        for _ in range(len(self.links)):  # the tree is checked: at most one step per link
            if link == base:
                return tuple(reversed(joints))
            joint = self.parent_joint(link)
            if joint is None:
                break
            joints.append(joint)
            link = joint.parent
        raise RobotError(f"link {tip_link!r} is not below link {base!r} in the URDF tree of {str(self.path)!r}")

    def leaf_chains(self) -> Iterator[tuple[str, int]]:
        """``(leaf link, number of movable joints from the root to it)`` for every leaf link.

        Movable joints are the one-coordinate joints that are not mimic followers
        (:attr:`UrdfJoint.plannable`). Iterative, one pass over the tree.
        """
        children: dict[str, list[UrdfJoint]] = {}
        for joint in self.joints.values():
            children.setdefault(joint.parent, []).append(joint)
        stack = [(self.root, 0)]
        while stack:
            link, depth = stack.pop()
            below = children.get(link, ())
            if not below:
                yield link, depth
            stack.extend((j.child, depth + j.plannable) for j in below)

    def longest_chain(self) -> tuple[str, int]:
        """The leaf link with the most movable joints above it, and that number (first in file order on ties)."""
        order = {name: i for i, name in enumerate(self.links)}
        return max(self.leaf_chains(), key=lambda item: (item[1], -order[item[0]]))


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------
@dataclass
class _Element:
    tag: str
    attrs: dict[str, str]
    line: int
    children: list[_Element] = field(default_factory=list)

    def first(self, tag: str) -> _Element | None:
        return next((c for c in self.children if c.tag == tag), None)


class _Stop(Exception):
    """Raised inside expat handlers to stop parsing with a message."""

    def __init__(self, message: str, line: int) -> None:
        super().__init__(message)
        self.line = line


def read_urdf(path: str | os.PathLike) -> UrdfTree:
    """Read and check a URDF file (see the module docstring for what is checked).

    Args:
        path: the ``.urdf`` file.

    Returns:
        The checked tree.

    Raises:
        RobotError: the file is missing, too large, not a URDF, or malformed; the message
            names the file and line (``path:line``), the element and the problem.
    """
    if path is None or not isinstance(path, (str, os.PathLike)):
        raise RobotError(f"URDF path must be a file name (str or os.PathLike); got {path!r}")
    path = Path(path)
    data = _read_bytes(path)
    robot = _parse_xml(data, path)
    return _build_tree(robot, path)


def _read_bytes(path: Path) -> bytes:
    try:
        info = path.stat()
    except FileNotFoundError:
        raise RobotError(f"URDF file {str(path)!r} does not exist") from None
    except OSError as err:
        raise RobotError(f"cannot read URDF {str(path)!r}: {err.strerror or err}") from err
    if stat.S_ISDIR(info.st_mode):
        raise RobotError(f"URDF {str(path)!r} is a folder, not a file")
    if not stat.S_ISREG(info.st_mode):
        raise RobotError(f"URDF {str(path)!r} is not a regular file (a device, pipe or socket)")
    if info.st_size > MAX_URDF_BYTES:
        raise RobotError(
            f"URDF {str(path)!r} is {info.st_size / 1e6:.1f} MB; the limit is {MAX_URDF_BYTES / 1e6:g} MB "
            f"(planner.urdf.MAX_URDF_BYTES: robots of at most {MAX_URDF_LINKS} links)"
        )
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_URDF_BYTES + 1)  # bounded even if the file grows meanwhile
    except OSError as err:
        raise RobotError(f"cannot read URDF {str(path)!r}: {err.strerror or err}") from err
    if len(data) > MAX_URDF_BYTES:
        raise RobotError(f"URDF {str(path)!r} is larger than {MAX_URDF_BYTES / 1e6:g} MB")
    if data.startswith((b"\xff\xfe", b"\xfe\xff")) or b"\x00" in data[:4]:
        raise RobotError(
            f"URDF {str(path)!r} is UTF-16 or UTF-32 encoded; Pinocchio reads UTF-8 only "
            "(convert it, e.g. iconv -f UTF-16 -t UTF-8 in.urdf > out.urdf)"
        )
    return data


def _parse_xml(data: bytes, path: Path) -> _Element:
    """Parse the XML, keeping only ``<robot>``, its ``<link>``/``<joint>`` children and their parts."""
    parser = expat.ParserCreate()
    stack: list[_Element | None] = []  # None for an element that is not kept
    top: list[_Element] = []
    counts = {"link": 0, "joint": 0, "element": 0}
    caps = {"link": MAX_URDF_LINKS, "joint": MAX_URDF_JOINTS}

    def line() -> int:
        return parser.CurrentLineNumber

    def start(tag: str, attrs: dict[str, str]) -> None:
        depth = len(stack)
        counts["element"] += 1
        if counts["element"] > MAX_XML_ELEMENTS:
            raise _Stop(f"more than {MAX_XML_ELEMENTS} XML elements (planner.urdf.MAX_XML_ELEMENTS)", line())
        if depth > 2:  # inside a part of a link or joint: nothing to keep (most elements of a URDF)
            if depth >= MAX_XML_DEPTH:
                raise _Stop(f"elements nest more than {MAX_XML_DEPTH} deep (planner.urdf.MAX_XML_DEPTH)", line())
            stack.append(None)
            return
        if tag.startswith("xacro:"):
            raise _Stop(
                f"<{tag}> is a xacro macro: this is a xacro file; expand it first (xacro in.urdf.xacro > out.urdf)",
                line(),
            )
        parent = stack[-1] if stack else None
        kept: _Element | None = None
        if depth == 0:
            kept = _Element(tag, attrs, line())
            top.append(kept)
        elif depth == 1 and parent is not None and tag in caps:
            counts[tag] += 1
            if counts[tag] > caps[tag]:
                raise _Stop(
                    f"more than {caps[tag]} <{tag}> elements (planner.urdf.MAX_URDF_{tag.upper()}S); "
                    "far beyond any robot arm",
                    line(),
                )
            kept = _Element(tag, attrs, line())
        elif depth == 2 and parent is not None and parent.tag == "joint" and tag in _JOINT_PARTS:
            kept = _Element(tag, attrs, line())
        if kept is not None and parent is not None:
            parent.children.append(kept)
        stack.append(kept)

    def end(tag: str) -> None:
        stack.pop()

    def entity(name, *args) -> None:
        raise _Stop(f"the file declares the XML entity {name!r}; URDF files use none", parser.CurrentLineNumber)

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.EntityDeclHandler = entity
    try:
        parser.Parse(data, True)
    except _Stop as stop:
        raise RobotError(f"{path}:{stop.line}: {stop}") from None
    except expat.ExpatError as err:
        reason = expat.ErrorString(err.code)
        raise RobotError(
            f"{path}:{err.lineno}: not a URDF file: the XML is malformed ({reason}, line {err.lineno}, "
            f"column {err.offset + 1})"
        ) from None
    except UnicodeError as err:  # an encoding declaration expat does not know
        raise RobotError(f"URDF {str(path)!r} cannot be decoded: {err}; Pinocchio reads UTF-8 only") from None
    robot = top[0]
    if robot.tag != "robot":
        raise RobotError(f"{path}:{robot.line}: not a URDF file: the root element is <{robot.tag}>, expected <robot>")
    return robot


def _build_tree(robot: _Element, path: Path) -> UrdfTree:
    def fail(line: int, message: str) -> RobotError:
        return RobotError(f"{path}:{line}: {message}")

    name = robot.attrs.get("name")
    if not name:
        raise fail(robot.line, "the <robot> element has no name attribute (urdfdom requires one)")
    link_lines: dict[str, int] = {}
    joints: dict[str, UrdfJoint] = {}
    for el in robot.children:
        if el.tag == "link":
            link = el.attrs.get("name")
            if not link:
                raise fail(el.line, "a <link> has no name attribute")
            if link in link_lines:
                raise fail(el.line, f"link {link!r} is defined twice (lines {link_lines[link]} and {el.line})")
            link_lines[link] = el.line
    if not link_lines:
        raise fail(robot.line, "the robot has no <link>")
    for el in robot.children:
        if el.tag == "joint":
            joint = _joint(el, fail)
            if joint.name in joints:
                raise fail(
                    el.line, f"joint {joint.name!r} is defined twice (lines {joints[joint.name].line} and {el.line})"
                )
            joints[joint.name] = joint
    dof = sum(_DOF[j.type] for j in joints.values())
    if dof > MAX_URDF_DOF:
        raise fail(
            robot.line,
            f"the joints have {dof} degrees of freedom; the limit is {MAX_URDF_DOF} (planner.urdf.MAX_URDF_DOF: "
            "Pinocchio's data grows with the cube of it)",
        )
    _check_references(joints, link_lines, fail)
    root = _check_tree(joints, link_lines, path, fail)
    return UrdfTree(path=path, name=name, links=tuple(link_lines), joints=joints, root=root, link_lines=link_lines)


def _joint(el: _Element, fail) -> UrdfJoint:
    name = el.attrs.get("name")
    if not name:
        raise fail(el.line, "a <joint> has no name attribute")
    what = f"joint {name!r}"
    jtype = el.attrs.get("type")
    if jtype not in JOINT_TYPES:
        shown = "no type attribute" if jtype is None else f"unknown type {jtype!r}"
        raise fail(el.line, f"{what} has {shown}; valid types are: {', '.join(JOINT_TYPES)}")
    ends = {}
    for tag in ("parent", "child"):
        part = el.first(tag)
        link = part.attrs.get("link") if part is not None else None
        if not link:
            raise fail(el.line, f'{what} has no <{tag} link="..."/>')
        ends[tag] = link
    xyz, rpy = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    origin = el.first("origin")
    if origin is not None:
        xyz = _vector(origin, "xyz", what, fail, (0.0, 0.0, 0.0))
        rpy = _vector(origin, "rpy", what, fail, (0.0, 0.0, 0.0))
    axis = (1.0, 0.0, 0.0)
    part = el.first("axis")
    if jtype in _WITH_AXIS and part is not None:
        axis = _vector(part, "xyz", what, fail, (1.0, 0.0, 0.0))
        if math.hypot(*axis) < 1e-12:
            raise fail(part.line, f'{what} has a zero <axis xyz="{part.attrs.get("xyz")}">; expected a direction')
    limits: dict[str, float | None] = {"lower": 0.0, "upper": 0.0, "effort": None, "velocity": None}
    limit = el.first("limit")
    if limit is None and jtype in _NEEDS_LIMIT:
        raise fail(el.line, f"{what} is {jtype} but has no <limit> (urdfdom requires lower, upper, effort, velocity)")
    if limit is not None:
        for key in limits:
            text = limit.attrs.get(key)
            if text is None:
                if key in ("effort", "velocity"):
                    raise fail(limit.line, f"{what}: <limit> has no {key} attribute (urdfdom requires it)")
                continue
            value = _number(text, f"{what}: <limit {key}>", limit.line, fail)
            if key in ("effort", "velocity") and value < 0:
                raise fail(limit.line, f'{what}: <limit {key}="{text}"> is negative; expected a value >= 0')
            limits[key] = value
        lower, upper = limits["lower"], limits["upper"]
        if jtype in _NEEDS_LIMIT and lower > upper:  # type: ignore[operator]
            raise fail(
                limit.line, f"{what}: lower limit {lower:g} is above upper limit {upper:g}; expected lower <= upper"
            )
    mimic = None
    part = el.first("mimic")
    if part is not None:
        leader = part.attrs.get("joint")
        if not leader:
            raise fail(part.line, f"{what}: <mimic> has no joint attribute")
        if leader == name:
            raise fail(part.line, f"{what}: <mimic> names the joint itself")
        multiplier = _number(part.attrs.get("multiplier", "1"), f"{what}: <mimic multiplier>", part.line, fail)
        offset = _number(part.attrs.get("offset", "0"), f"{what}: <mimic offset>", part.line, fail)
        mimic = UrdfMimic(leader, multiplier, offset)
    return UrdfJoint(
        name=name,
        type=jtype,
        parent=ends["parent"],
        child=ends["child"],
        xyz=xyz,
        rpy=rpy,
        axis=axis,
        lower=float(limits["lower"]),  # type: ignore[arg-type]
        upper=float(limits["upper"]),  # type: ignore[arg-type]
        has_limit=limit is not None,
        effort=limits["effort"],
        velocity=limits["velocity"],
        mimic=mimic,
        line=el.line,
    )


def _number(text: str, what: str, line: int, fail) -> float:
    try:
        value = float(text)
    except ValueError:
        raise fail(line, f"{what} = {text!r} is not a number") from None
    if not math.isfinite(value):
        raise fail(line, f"{what} = {text!r} is not finite; expected a finite number")
    return value


def _vector(el: _Element, key: str, what: str, fail, default: tuple[float, float, float]) -> tuple[float, float, float]:
    text = el.attrs.get(key)
    if text is None:
        return default
    words = text.split()
    if len(words) != 3:
        raise fail(el.line, f'{what}: <{el.tag} {key}="{text}"> must be three numbers separated by spaces')
    x, y, z = (_number(w, f"{what}: <{el.tag} {key}>", el.line, fail) for w in words)
    return x, y, z


def _check_references(joints: Mapping[str, UrdfJoint], link_lines: Mapping[str, int], fail) -> None:
    parent_of: dict[str, UrdfJoint] = {}
    for joint in joints.values():
        for role, link in (("parent", joint.parent), ("child", joint.child)):
            if link not in link_lines:
                raise fail(joint.line, f"joint {joint.name!r}: its {role} link {link!r} is not defined")
        if joint.parent == joint.child:
            raise fail(joint.line, f"joint {joint.name!r} has link {joint.child!r} as both parent and child")
        other = parent_of.get(joint.child)
        if other is not None:
            raise fail(
                joint.line,
                f"link {joint.child!r} is the child of two joints, {other.name!r} (line {other.line}) and "
                f"{joint.name!r}; a URDF is a tree",
            )
        parent_of[joint.child] = joint


def _check_tree(joints: Mapping[str, UrdfJoint], link_lines: Mapping[str, int], path: Path, fail) -> str:
    """The root link; raises for a second root or links that hang in a cycle."""
    parent_of = {j.child: j for j in joints.values()}
    roots = [link for link in link_lines if link not in parent_of]
    if len(roots) > 1:
        shown = ", ".join(f"{r!r} (line {link_lines[r]})" for r in roots[:5]) + (", ..." if len(roots) > 5 else "")
        raise RobotError(
            f"URDF {str(path)!r} has {len(roots)} root links, {shown}; expected one tree: every link but "
            "the root must be the child of a joint"
        )
    children: dict[str, list[str]] = {}
    for joint in joints.values():
        children.setdefault(joint.parent, []).append(joint.child)
    reached = set(roots)
    stack = list(roots)
    while stack:
        for child in children.get(stack.pop(), ()):
            if child not in reached:
                reached.add(child)
                stack.append(child)
    unreached = [link for link in link_lines if link not in reached]
    if unreached:  # each of these has one parent; going up from one must loop
        link, seen = unreached[0], []
        while link not in seen:
            seen.append(link)
            link = parent_of[link].parent
        loop = seen[seen.index(link) :]  # child → parent order
        cycle = [*reversed(loop), loop[-1]]  # parent → child, back to the start
        through = [parent_of[child] for child in cycle[1:]]
        names = ", ".join(repr(j.name) for j in through)
        raise fail(through[0].line, f"joints {names} form a cycle: {' → '.join(cycle)}; a URDF is a tree")
    return roots[0]
