"""World obstacles: boxes, spheres, cylinders and meshes, posed in the robot's base frame.

A :class:`Scene` is an ordered set of named obstacles. Each obstacle is a frozen value
(:class:`Box`, :class:`Sphere`, :class:`Cylinder`, :class:`Mesh`) whose ``pose`` (4, 4) places
the shape in the robot's *base* frame (``robot.base``, the frame ``robot.fk`` answers in), in
metres. Shapes are centred on their pose like URDF and coal shapes: a box's ``size`` is its
three full edge lengths along the pose's x, y, z; a cylinder's axis is the pose's z, its
``length`` the full length.

Scene files are JSON::

    {"obstacles": [
      {"type": "box", "name": "table", "size": [1.2, 0.8, 0.05], "pose": [0.8, 0, -0.3, 1, 0, 0, 0]},
      {"type": "sphere", "name": "ball", "radius": 0.06, "position": [0.7, 0.3, 0.1]},
      {"type": "cylinder", "name": "post", "radius": 0.03, "length": 0.5, "pose": [[1, 0, 0, 0.6], ...]},
      {"type": "mesh", "name": "bin", "path": "bin.stl", "scale": 0.001, "pose": [0.6, 0.4, -0.2, 1, 0, 0, 0]}
    ]}

A ``pose`` is 7 numbers ``x, y, z, qw, qx, qy, qz`` (metres; unit quaternion, real part
first, as the CLI's goals) or a 4x4 homogeneous matrix (nested or 16 numbers, row-major);
it may be left out (identity). :meth:`Scene.save` writes 4x4 matrices (exact round trip). A
mesh ``path`` relative to the scene file resolves against the file's folder; ``scale`` is one
number or three (per axis). Any mistake raises :class:`~planner.errors.SceneError` naming the
obstacle (index and name) and the field.
"""

from __future__ import annotations

import functools
import json
import math
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from planner import dualquat
from planner.errors import InvalidPoseError, SceneError

__all__ = ["Scene", "Obstacle", "Box", "Sphere", "Cylinder", "Mesh", "parse_pose", "load_mesh", "POSE_TOLERANCE"]

#: Largest scene file read, bytes (64 MiB; a FIFO or a device is refused, not read).
SCENE_FILE_MAX_BYTES = 64 * 2**20

#: How far a typed pose may be from a rigid transform and still be accepted (then projected
#: onto SE(3)); the same rule as the CLI's goals (``planner.io.GOAL_TOLERANCE``).
POSE_TOLERANCE = 1e-3

_MESH_SUFFIXES = (".stl", ".dae", ".obj", ".ply", ".off", ".3ds", ".fbx", ".glb", ".gltf")


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _identity() -> np.ndarray:
    return _frozen(np.eye(4))


def parse_pose(value: Any, tol: float = POSE_TOLERANCE) -> np.ndarray:
    """Turn 7 numbers ``x, y, z, qw, qx, qy, qz`` or a 4x4 matrix (nested or 16 numbers) into a pose.

    A quaternion within ``tol`` of unit norm is normalised; a matrix within ``tol`` of a rigid
    transform (:func:`planner.dualquat.check_transform`) gets its rotation replaced by the
    nearest rotation matrix (SVD), unless it is already rigid to 1e-12 (then it is kept as is).

    Args:
        value: the numbers; ``None`` means the identity.
        tol: accepted deviation from a rigid transform.

    Returns:
        A new (4, 4) float array.

    Raises:
        InvalidPoseError: wrong count, non-numeric or non-finite values, a quaternion far from
            unit norm, or a matrix that is not a rigid transform.
    """
    if value is None:
        return np.eye(4)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise InvalidPoseError(f"{value!r} is not numbers; expected x,y,z,qw,qx,qy,qz or a 4x4 matrix") from err
    if arr.size == 7 and arr.ndim == 1:
        if not np.all(np.isfinite(arr)):
            raise InvalidPoseError(f"{arr.tolist()} has NaN or infinite values")
        q = arr[3:]
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > tol:
            raise InvalidPoseError(
                f"quaternion (qw, qx, qy, qz) = {q.tolist()} has norm {norm:.6g}; expected a unit quaternion"
            )
        T = np.eye(4)
        T[:3, :3] = dualquat.quat_to_matrix(q / norm)
        T[:3, 3] = arr[:3]
        return T
    if arr.size == 16 and arr.ndim in (1, 2):
        T = dualquat.check_transform(arr.reshape(4, 4), tol=tol)
        try:
            dualquat.check_transform(T, tol=1e-12)
        except InvalidPoseError:
            u, _, vt = np.linalg.svd(T[:3, :3])
            T[:3, :3] = u @ vt
            T[3] = (0.0, 0.0, 0.0, 1.0)
        return T
    raise InvalidPoseError(
        f"has shape {arr.shape}; expected 7 numbers x,y,z,qw,qx,qy,qz or a 4x4 matrix (nested or 16 numbers)"
    )


@functools.lru_cache(maxsize=64)
def _cached_mesh(path: str, mtime_ns: int, scale: tuple[float, float, float]):
    import coal

    try:
        mesh = coal.MeshLoader().load(path, np.array(scale))
    except (ValueError, RuntimeError) as err:
        reason = " ".join(line for line in str(err).splitlines() if line.startswith(("message:", "No suitable")))
        raise SceneError(f"mesh file {path!r} cannot be read by coal/assimp ({reason or err})") from err
    if mesh.num_tris == 0:
        raise SceneError(f"mesh file {path!r} has no triangles")
    mesh.computeLocalAABB()
    return mesh


def load_mesh(path: str | os.PathLike, scale: npt.ArrayLike = (1.0, 1.0, 1.0)):
    """Read a mesh file into a coal ``BVHModelOBBRSS`` (cached by path, modification time and scale).

    Args:
        path: a file assimp reads (.stl, .dae, .obj, ...).
        scale: (3,) scale factors applied to the vertices.

    Raises:
        SceneError: the file is missing or cannot be read.
    """
    p = Path(path)
    try:
        mtime = p.stat().st_mtime_ns
    except OSError as err:
        raise SceneError(f"mesh file {str(p)!r} does not exist or cannot be read ({err.strerror})") from err
    s = np.asarray(scale, dtype=float).reshape(3)
    return _cached_mesh(str(p), mtime, (float(s[0]), float(s[1]), float(s[2])))


# ---------------------------------------------------------------------------------------------
# obstacles
# ---------------------------------------------------------------------------------------------
def _positive(value: Any, what: str, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as err:
        raise SceneError(f"obstacle {name!r}: {what} {value!r} is not a number; expected a length (m)") from err
    if not (math.isfinite(x) and x > 0.0):
        raise SceneError(f"obstacle {name!r}: {what} {value!r} must be a positive finite length (m)")
    return x


def _vector(value: Any, what: str, name: str, positive: bool) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as err:
        raise SceneError(f"obstacle {name!r}: {what} {value!r} is not 3 numbers") from err
    if arr.size == 1 and what == "scale":
        arr = np.repeat(arr, 3)
    if arr.size != 3 or not np.all(np.isfinite(arr)) or (positive and not np.all(arr > 0.0)):
        kind = "3 positive finite numbers" if positive else "3 finite numbers"
        raise SceneError(f"obstacle {name!r}: {what} {np.asarray(value).tolist()!r} must be {kind}")
    return _frozen(arr)


def _pose_field(value: Any, name: str) -> np.ndarray:
    try:
        return _frozen(parse_pose(value))
    except InvalidPoseError as err:
        raise SceneError(f"obstacle {name!r}: pose {err}") from err


def _check_name(name: Any) -> str:
    if not isinstance(name, str) or not name.strip():
        raise SceneError(f"obstacle name {name!r} must be a non-empty string")
    return name


class Obstacle:
    """Base of the obstacle values: a ``name``, shape fields and a ``pose`` (4, 4) in the base frame.

    Obstacles compare equal when they have the same type and equal fields (arrays compared
    element by element).
    """

    kind: ClassVar[str] = ""
    name: str
    pose: np.ndarray

    def __eq__(self, other: object) -> bool:
        """Same type and equal fields."""
        if type(other) is not type(self):
            return NotImplemented
        for f in fields(self):  # type: ignore[arg-type]
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self, base_dir: Path | None = None) -> dict[str, Any]:
        """The JSON object of this obstacle (see the module docstring); ``base_dir`` for mesh paths."""
        raise NotImplementedError


@dataclass(frozen=True, eq=False)
class Box(Obstacle):
    """A box: ``size`` (3,) full edge lengths [m] along the pose's x, y, z, centred on the pose."""

    name: str
    size: np.ndarray
    pose: np.ndarray = field(default_factory=_identity)
    kind: ClassVar[str] = "box"

    def __post_init__(self) -> None:
        """Validate and freeze the fields."""
        _check_name(self.name)
        object.__setattr__(self, "size", _vector(self.size, "size", self.name, positive=True))
        object.__setattr__(self, "pose", _pose_field(self.pose, self.name))

    def to_dict(self, base_dir: Path | None = None) -> dict[str, Any]:
        """The JSON object of this box."""
        return {"type": self.kind, "name": self.name, "size": self.size.tolist(), "pose": self.pose.tolist()}


@dataclass(frozen=True, eq=False)
class Sphere(Obstacle):
    """A sphere of ``radius`` [m] centred at ``position`` (3,) [m]."""

    name: str
    radius: float
    position: np.ndarray

    kind: ClassVar[str] = "sphere"

    def __post_init__(self) -> None:
        """Validate and freeze the fields."""
        _check_name(self.name)
        object.__setattr__(self, "radius", _positive(self.radius, "radius", self.name))
        object.__setattr__(self, "position", _vector(self.position, "position", self.name, positive=False))

    @property
    def pose(self) -> np.ndarray:  # type: ignore[override]
        """The translation to ``position``, (4, 4)."""
        T = np.eye(4)
        T[:3, 3] = self.position
        return _frozen(T)

    def to_dict(self, base_dir: Path | None = None) -> dict[str, Any]:
        """The JSON object of this sphere."""
        return {"type": self.kind, "name": self.name, "radius": self.radius, "position": self.position.tolist()}


@dataclass(frozen=True, eq=False)
class Cylinder(Obstacle):
    """A solid cylinder of ``radius`` and full ``length`` [m] along the pose's z, centred on the pose."""

    name: str
    radius: float
    length: float
    pose: np.ndarray = field(default_factory=_identity)
    kind: ClassVar[str] = "cylinder"

    def __post_init__(self) -> None:
        """Validate and freeze the fields."""
        _check_name(self.name)
        object.__setattr__(self, "radius", _positive(self.radius, "radius", self.name))
        object.__setattr__(self, "length", _positive(self.length, "length", self.name))
        object.__setattr__(self, "pose", _pose_field(self.pose, self.name))

    def to_dict(self, base_dir: Path | None = None) -> dict[str, Any]:
        """The JSON object of this cylinder."""
        return {
            "type": self.kind,
            "name": self.name,
            "radius": self.radius,
            "length": self.length,
            "pose": self.pose.tolist(),
        }


@dataclass(frozen=True, eq=False)
class Mesh(Obstacle):
    """A triangle mesh read from ``path`` (absolute), its vertices scaled by ``scale`` (3,), then posed.

    The mesh is a surface, as in coal, MoveIt and the URDF's own meshes: an obstacle wholly
    inside a closed mesh, touching none of its triangles, is not in collision with it.
    """

    name: str
    path: Path
    pose: np.ndarray = field(default_factory=_identity)
    scale: np.ndarray = field(default_factory=lambda: _frozen(np.ones(3)))
    kind: ClassVar[str] = "mesh"

    def __post_init__(self) -> None:
        """Validate and freeze the fields; check that coal can read the file."""
        _check_name(self.name)
        if not isinstance(self.path, (str, os.PathLike)):
            raise SceneError(f"obstacle {self.name!r}: path {self.path!r} is not a file name")
        path = Path(self.path).expanduser().resolve()
        if path.suffix.lower() not in _MESH_SUFFIXES:
            raise SceneError(
                f"obstacle {self.name!r}: path {str(path)!r} has suffix {path.suffix or '(none)'!r}; "
                f"expected a mesh file ({', '.join(_MESH_SUFFIXES)})"
            )
        if not path.is_file():
            raise SceneError(f"obstacle {self.name!r}: mesh file {str(path)!r} does not exist")
        object.__setattr__(self, "path", path)
        object.__setattr__(self, "scale", _vector(self.scale, "scale", self.name, positive=True))
        object.__setattr__(self, "pose", _pose_field(self.pose, self.name))
        try:
            load_mesh(path, self.scale)
        except SceneError as err:
            raise SceneError(f"obstacle {self.name!r}: {err}") from err

    def geometry(self):
        """The coal ``BVHModelOBBRSS`` of the scaled mesh, in the mesh's own frame (cached)."""
        return load_mesh(self.path, self.scale)

    def to_dict(self, base_dir: Path | None = None) -> dict[str, Any]:
        """The JSON object of this mesh; ``path`` relative to ``base_dir`` when it is below it."""
        path = self.path
        if base_dir is not None:
            try:
                path = self.path.relative_to(Path(base_dir).resolve())
            except ValueError:
                path = self.path
        scale: Any = float(self.scale[0]) if np.all(self.scale == self.scale[0]) else self.scale.tolist()
        return {"type": self.kind, "name": self.name, "path": str(path), "scale": scale, "pose": self.pose.tolist()}


#: Obstacle classes by their JSON ``type``.
SHAPES: dict[str, type[Obstacle]] = {cls.kind: cls for cls in (Box, Sphere, Cylinder, Mesh)}
_REQUIRED = {"box": ("size",), "sphere": ("radius", "position"), "cylinder": ("radius", "length"), "mesh": ("path",)}
_OPTIONAL = {"box": ("pose",), "sphere": (), "cylinder": ("pose",), "mesh": ("pose", "scale")}


def _obstacle_from_dict(doc: Any, base_dir: Path | None) -> Obstacle:
    if not isinstance(doc, Mapping):
        raise SceneError(f"is {type(doc).__name__} {doc!r}; expected an object with 'type' and 'name'")
    kind = doc.get("type")
    if kind not in SHAPES:
        raise SceneError(f"unknown shape type {kind!r}; expected one of: {', '.join(SHAPES)}")
    if "name" not in doc:
        raise SceneError("has no 'name'")
    name = _check_name(doc["name"])
    missing = [k for k in _REQUIRED[kind] if k not in doc]
    if missing:
        needs = ", ".join(_REQUIRED[kind])
        raise SceneError(f"{kind} {name!r} is missing field {missing[0]!r}; a {kind} needs {needs}")
    allowed = ("type", "name", *_REQUIRED[kind], *_OPTIONAL[kind])
    unknown = [k for k in doc if k not in allowed]
    if unknown:
        raise SceneError(f"{kind} {name!r} has unknown field {unknown[0]!r}; valid fields are: {', '.join(allowed)}")
    args = {k: doc[k] for k in allowed[1:] if k in doc}
    if kind == "mesh":
        path = args["path"]
        if not isinstance(path, str):
            raise SceneError(f"mesh {name!r}: path {path!r} is not a file name")
        path = Path(path).expanduser()
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        args["path"] = path
    return SHAPES[kind](**args)


# ---------------------------------------------------------------------------------------------
# the scene
# ---------------------------------------------------------------------------------------------
class Scene:
    """An ordered collection of uniquely named obstacles, posed in the robot's base frame.

    Build it with the ``add_*`` methods (each returns the scene, so calls chain) or
    :meth:`load` a JSON file. Obstacles are immutable values; the scene itself only grows or
    shrinks (:meth:`remove`), and ``scene.obstacles`` is a new tuple after each change, which
    is how a cached collision checker knows it must be rebuilt.

    Example:
        >>> scene = Scene().add_box("table", [1.2, 0.8, 0.05], [0.8, 0, -0.3, 1, 0, 0, 0])
        >>> scene = scene.add_sphere("ball", 0.06, [0.7, 0.3, 0.1])
        >>> scene.names
        ('table', 'ball')
    """

    def __init__(self, obstacles: Iterable[Obstacle] = ()) -> None:
        """Start with ``obstacles`` (checked for unique names)."""
        self._obstacles: tuple[Obstacle, ...] = ()
        for obstacle in obstacles:
            self.add(obstacle)

    # -------------------------------------------------------------------- contents
    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        """The obstacles, in the order they were added."""
        return self._obstacles

    @property
    def names(self) -> tuple[str, ...]:
        """The obstacle names, in order."""
        return tuple(o.name for o in self._obstacles)

    def __len__(self) -> int:
        """Number of obstacles."""
        return len(self._obstacles)

    def __iter__(self) -> Iterator[Obstacle]:
        """Iterate over the obstacles."""
        return iter(self._obstacles)

    def __contains__(self, name: object) -> bool:
        """True when an obstacle is called ``name``."""
        return name in self.names

    def __getitem__(self, name: str) -> Obstacle:
        """The obstacle called ``name``."""
        for o in self._obstacles:
            if o.name == name:
                return o
        raise KeyError(f"no obstacle {name!r}; obstacles are: {', '.join(self.names) or '(none)'}")

    def __repr__(self) -> str:
        """``Scene(box 'table', sphere 'ball')``."""
        return f"Scene({', '.join(f'{o.kind} {o.name!r}' for o in self._obstacles)})"

    # -------------------------------------------------------------------- building
    def add(self, obstacle: Obstacle) -> Scene:
        """Add an obstacle value; its name must be new.

        Raises:
            SceneError: not an obstacle, or the name is taken.
        """
        if not isinstance(obstacle, Obstacle):
            raise SceneError(f"{obstacle!r} is not an obstacle (Box, Sphere, Cylinder or Mesh)")
        if obstacle.name in self.names:
            raise SceneError(f"duplicate obstacle name {obstacle.name!r}; names must be unique")
        self._obstacles = (*self._obstacles, obstacle)
        return self

    def add_box(self, name: str, size: npt.ArrayLike, pose: Any = None) -> Scene:
        """Add a box of full edge lengths ``size`` (3,) [m] centred on ``pose`` (4x4 or 7 numbers; default identity)."""
        return self.add(Box(name, size, _identity() if pose is None else pose))

    def add_sphere(self, name: str, radius: float, position: npt.ArrayLike) -> Scene:
        """Add a sphere of ``radius`` [m] centred at ``position`` (3,) [m]."""
        return self.add(Sphere(name, radius, position))

    def add_cylinder(self, name: str, radius: float, length: float, pose: Any = None) -> Scene:
        """Add a cylinder of ``radius`` and full ``length`` [m] along the z axis of ``pose``, centred on it."""
        return self.add(Cylinder(name, radius, length, _identity() if pose is None else pose))

    def add_mesh(self, name: str, path: str | os.PathLike, pose: Any = None, scale: Any = 1.0) -> Scene:
        """Add the mesh in file ``path`` (.stl/.dae/.obj/...), vertices scaled by ``scale`` (1 or 3 numbers), posed."""
        return self.add(Mesh(name, Path(path), _identity() if pose is None else pose, scale))

    def remove(self, name: str) -> Scene:
        """Remove the obstacle called ``name``."""
        self[name]  # KeyError with the list of names
        self._obstacles = tuple(o for o in self._obstacles if o.name != name)
        return self

    # -------------------------------------------------------------------- files
    def to_dict(self, base_dir: str | os.PathLike | None = None) -> dict[str, Any]:
        """The JSON document ``{"obstacles": [...]}``; mesh paths relative to ``base_dir`` when below it."""
        base = Path(base_dir) if base_dir is not None else None
        return {"obstacles": [o.to_dict(base) for o in self._obstacles]}

    @classmethod
    def from_dict(cls, doc: Any, base_dir: str | os.PathLike | None = None, source: str = "scene") -> Scene:
        """Build a scene from a ``{"obstacles": [...]}`` document.

        Args:
            doc: the parsed JSON.
            base_dir: the folder relative mesh paths resolve against (default: the working folder).
            source: what to call the document in error messages (the file name).

        Raises:
            SceneError: naming the obstacle (index and name) and the bad field.
        """
        if not isinstance(doc, Mapping) or "obstacles" not in doc:
            raise SceneError(f"{source}: expected a JSON object with an 'obstacles' list")
        unknown = [k for k in doc if k != "obstacles"]
        if unknown:
            raise SceneError(f"{source}: unknown top-level key {unknown[0]!r}; expected only 'obstacles'")
        items = doc["obstacles"]
        if not isinstance(items, list):
            raise SceneError(f"{source}: 'obstacles' is {type(items).__name__}; expected a list")
        base = Path(base_dir) if base_dir is not None else None
        scene = cls()
        for i, item in enumerate(items):
            label = item.get("name") if isinstance(item, Mapping) else None
            where = f"{source}: obstacle {i}" + (f" ({label!r})" if isinstance(label, str) else "")
            try:
                scene.add(_obstacle_from_dict(item, base))
            except SceneError as err:
                message = str(err)
                if isinstance(label, str) and message.startswith(f"obstacle {label!r}: "):
                    message = message[len(f"obstacle {label!r}: ") :]  # the prefix names it already
                raise SceneError(f"{where}: {message}") from err
        return scene

    @classmethod
    def load(cls, path: str | os.PathLike) -> Scene:
        """Read a JSON scene file (see the module docstring).

        Raises:
            SceneError: unreadable file, invalid JSON, or an invalid obstacle (named with its index).
        """
        from planner.errors import PlanFileError
        from planner.io import read_bounded  # (planner.io imports this module)

        path = Path(path)
        try:
            text = read_bounded(path, SCENE_FILE_MAX_BYTES, "scene file").decode("utf-8")
        except PlanFileError as err:  # missing, not a regular file (a FIFO, /dev/zero), too large
            raise SceneError(str(err)) from err
        except UnicodeDecodeError as err:
            raise SceneError(f"cannot read scene file {str(path)!r}: {err}") from err
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as err:
            raise SceneError(f"scene file {str(path)!r} is not valid JSON: {err}") from err
        return cls.from_dict(doc, base_dir=path.resolve().parent, source=f"scene file {str(path)!r}")

    def save(self, path: str | os.PathLike) -> Path:
        """Write the scene as JSON, atomically; mesh paths below the file's folder are written relative.

        Returns:
            The path written.
        """
        from planner.io import atomic_write

        path = Path(path)
        doc = self.to_dict(base_dir=path.resolve().parent)
        lines = ",\n".join("    " + json.dumps(o, separators=(", ", ": ")) for o in doc["obstacles"])
        text = '{\n  "obstacles": [\n' + lines + ("\n" if lines else "") + "  ]\n}\n"
        atomic_write(path, lambda f: f.write(text.encode("utf-8")), what="scene file")
        return path
