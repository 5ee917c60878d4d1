"""Replay a plan in MeshCat: a self-contained HTML file, or a live viewer on loopback.

The scene is the whole robot with its URDF visual geometry (meshes from the URDF's
``package://`` folders, e.g. Baxter's DAE files from example-robot-data), the planned joints
moving along ``plan.path`` and the locked joints held at their values, the tip path as a line,
the ideal ScLERP screw path (:func:`planner.path.screw_path`) as a second line, triads
for the start pose, the goal pose and the moving tip, and — given a :class:`planner.Scene` —
its obstacles, semi-transparent, under ``/planner/scene/<name>``.

Two ways to show it:

* :func:`save_html` writes one HTML file that opens offline from ``file://``: MeshCat's
  viewer script is inlined and the scene is embedded as MeshCat commands. No server, no port.
  Each distinct mesh file is embedded once (gzip + base64) however many links use it, and
  decompressed in the browser (``DecompressionStream``, Chrome 80+, Firefox 113+, Safari 16.4+;
  ``compress=False`` embeds plain text for older browsers).
* :func:`show` starts a MeshCat server (:class:`LiveViewer`) bound to 127.0.0.1 only, with
  its output sent to a log file or ``/dev/null`` (never to a pipe nobody reads), every
  request to it bounded by a timeout, and stopped on :meth:`LiveViewer.close`, at interpreter
  exit, or by itself within a second when its parent process dies.

Frames: MeshCat's world is the full Pinocchio model's world frame. Plan poses and obstacle
poses are in the robot's base frame and are drawn at ``oMbase @ pose``. Boxes, spheres and
cylinders are three.js primitives (a scene cylinder's axis is its pose's z, three.js's is y:
the drawn object carries the rotation between them); a mesh obstacle is drawn from the
triangles coal reads (its scale applied), so the picture is the geometry that was checked.

Speed: the animation has ``fps`` frames per second of motion. A timed trajectory
(``trajectory=``, from :func:`planner.time_parameterize`) plays at its own, real speed. An
untimed plan is played at a speed a person can follow: the fastest-moving joint turns at
:data:`UNTIMED_JOINT_SPEED` (0.5 rad/s, linear in joint space between configurations), and
the whole motion lasts at least :data:`MIN_UNTIMED_DURATION` (2 s). The HTML page shows the
start pose when it opens and starts playing half a second after the robot is drawn (it does
not play while the meshes load, so it never opens on the last frame); each drawn frame
advances the motion by its wall time, at most 0.1 s, so a browser drawing fewer than 10
frames per second plays it slower than real time instead of skipping ahead.

Needs the ``[viz]`` extra (``pip install 'sclerp-planner[viz]'``, which brings meshcat);
this module imports meshcat only inside the functions that need it.
"""

from __future__ import annotations

import argparse
import base64
import gzip
import hashlib
import importlib.util
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from planner.errors import InvalidOptionError, MissingExtraError, PlannerError
from planner.io import atomic_write, process_alive
from planner.result import Plan
from planner.robot import frame_id

logger = logging.getLogger(__name__)

__all__ = [
    "ReplayFile",
    "ReplayError",
    "LiveViewer",
    "save_html",
    "show",
    "scene_commands",
    "obstacle_commands",
    "Scene",
    "remove_stale_workdirs",
]

_VIZ_HINT = "pip install 'sclerp-planner[viz]'"
_ROOT = "/planner"
_UUID_NS = uuid.UUID("5b0c3f7e-6a51-4c1e-9d7a-2f1c8e0b9a44")

#: Speed (rad/s, or m/s) of the fastest-moving joint when an untimed plan is replayed.
UNTIMED_JOINT_SPEED = 0.5
#: Shortest replay of an untimed plan, s.
MIN_UNTIMED_DURATION = 2.0

#: Colours (0xRRGGBB) of the overlay lines.
PATH_COLOR = 0xFF7F0E  # orange: the planned tip path
SCREW_COLOR = 0x2CA02C  # green: the ideal ScLERP screw path
#: Colour and opacity of the scene's obstacles.
OBSTACLE_COLOR = 0x9467BD  # purple
OBSTACLE_OPACITY = 0.45


class ReplayError(PlannerError):
    """The replay cannot be built or the MeshCat viewer cannot be started or reached."""


@dataclass(frozen=True)
class ReplayFile:
    """An HTML replay written by :func:`save_html`.

    Attributes:
        path: the file written.
        size_bytes: its size, bytes.
        frames: number of animation frames (plan configurations shown).
        mesh_bytes: bytes of embedded mesh payload (after compression and base64).
        meshes: number of distinct mesh files embedded.
        mesh_uses: number of geometries drawn with those meshes (``mesh_uses - meshes`` copies saved).
        duration: animation length, s.
        obstacles: number of scene obstacles drawn.
    """

    path: Path
    size_bytes: int
    frames: int
    mesh_bytes: int = 0
    meshes: int = 0
    mesh_uses: int = 0
    duration: float = 0.0
    obstacles: int = 0


@dataclass
class Scene:
    """MeshCat commands for one replay, with meshes kept apart so each is stored once.

    Attributes:
        commands: MeshCat command dicts (``set_object``, ``set_transform``, ``set_property``,
            ``set_animation``), in order. A mesh's contents appear as ``{"$mesh": key}``.
        meshes: mesh files by key: ``{"format": "dae" | "obj" | "stl", "data": bytes}``.
        frames: number of animation frames.
        fps: frames per second of the animation.
        mesh_uses: number of geometries that reference a mesh.
        camera: ``(position, target)`` in MeshCat's world frame (z up), m.
        duration: animation length, s.
        timed: True when the frames follow a timed trajectory (real speed).
        obstacles: number of scene obstacles drawn.
        obstacle_meshes: how many of ``meshes`` are obstacle meshes (the others are the robot's).
    """

    commands: list[dict[str, Any]]
    meshes: dict[str, dict[str, Any]]
    frames: int
    fps: float
    mesh_uses: int = 0
    camera: tuple[list[float], list[float]] = field(default_factory=lambda: ([2.0, 1.5, 1.2], [0.0, 0.0, 0.5]))
    duration: float = 0.0
    timed: bool = False
    obstacles: int = 0
    obstacle_meshes: int = 0


# ---------------------------------------------------------------------------------- the scene


def _meshcat_dist() -> Path:
    """Folder of MeshCat's viewer files (``main.min.js``), found without importing meshcat."""
    spec = importlib.util.find_spec("meshcat")
    if spec is None or spec.origin is None:
        raise MissingExtraError(f"the MeshCat replay needs the meshcat package: {_VIZ_HINT}")
    dist = Path(spec.origin).parent / "viewer" / "dist"
    if not (dist / "main.min.js").is_file():
        raise MissingExtraError(
            f"meshcat at {dist.parent.parent} has no viewer/dist/main.min.js; reinstall: {_VIZ_HINT}"
        )
    return dist


def _check_inputs(plan: Plan, robot: Any, fps: float) -> None:
    if not isinstance(plan, Plan):
        raise InvalidOptionError(f"plan must be a planner.result.Plan, got {type(plan).__name__}")
    for attr in ("full_model", "urdf_path", "package_dirs", "full_configuration", "base", "joint_names"):
        if not hasattr(robot, attr):
            raise InvalidOptionError(
                f"robot {robot!r} has no {attr!r}: the replay needs a planner.Robot (a URDF with visual geometry)"
            )
    if tuple(plan.joint_names) != tuple(robot.joint_names):
        raise InvalidOptionError(
            f"the plan's joints {list(plan.joint_names)} are not the robot's planned joints {list(robot.joint_names)}"
        )
    if not (isinstance(fps, (int, float)) and np.isfinite(fps) and fps > 0):
        raise InvalidOptionError(f"fps = {fps!r} must be a positive number of frames per second")
    if len(plan.path) == 0:
        raise InvalidOptionError("the plan has an empty path: nothing to replay")


def _package_dirs(robot: Any) -> list[str]:
    """The robot's package folders and their parents (``package://NAME/...`` resolves in the parent)."""
    dirs: list[str] = []
    for d in robot.package_dirs:
        for cand in (Path(d), Path(d).parent):
            if str(cand) not in dirs:
                dirs.append(str(cand))
    return dirs


_VISUAL_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _visual_model(robot: Any) -> pin.GeometryModel:
    """The URDF's visual geometry for ``robot.full_model`` (loaded once per robot object)."""
    try:
        cached = _VISUAL_CACHE.get(robot)
    except TypeError:  # not weak-referenceable
        cached = None
    if cached is not None:
        return cached
    try:
        visual = pin.buildGeomFromUrdf(
            robot.full_model, str(robot.urdf_path), pin.VISUAL, package_dirs=_package_dirs(robot)
        )
    except (ValueError, RuntimeError) as err:
        raise ReplayError(
            f"cannot load the visual geometry of {str(robot.urdf_path)!r} "
            f"(package folders {_package_dirs(robot)}): {err}"
        ) from err
    try:
        _VISUAL_CACHE[robot] = visual
    except TypeError:
        pass
    return visual


def _uid(*parts: str) -> str:
    return str(uuid.uuid5(_UUID_NS, "/".join(parts)))


def _matrix_list(T: np.ndarray) -> list[float]:
    """Column-major flattening of a 4x4 matrix, as three.js and MeshCat expect."""
    return [round(float(v), 7) for v in np.asarray(T, dtype=float).T.flatten()]


def _color(rgba: Sequence[float]) -> tuple[int, float]:
    r, g, b = (int(round(255 * min(max(float(c), 0.0), 1.0))) for c in rgba[:3])
    return (r << 16) + (g << 8) + b, float(rgba[3]) if len(rgba) > 3 else 1.0


def _phong(uid: str, rgba: Sequence[float]) -> dict[str, Any]:
    color, opacity = _color(rgba)
    return {
        "uuid": uid,
        "type": "MeshPhongMaterial",
        "color": color,
        "reflectivity": 0.5,
        "side": 2,
        "transparent": opacity < 1.0,
        "opacity": opacity,
    }


def _object_json(path: str, geometry: dict[str, Any] | None, material: dict[str, Any] | None, obj: dict) -> dict:
    return {
        "metadata": {"version": 4.5, "type": "Object"},
        "geometries": [geometry] if geometry else [],
        "materials": [material] if material else [],
        "object": {"uuid": _uid(path, "object"), **obj},
    }


_Y_TO_Z = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])  # three.js cylinders lie along y


def _geometry_command(
    gobj: pin.GeometryObject, node: str, meshes: dict[str, dict[str, Any]], digests: dict[str, str]
) -> dict[str, Any] | None:
    """A ``set_object`` command for one visual geometry, or None if the shape is not drawable."""
    shape = gobj.geometry
    kind = type(shape).__name__
    path = f"{node}/{gobj.name}"
    local = gobj.placement.homogeneous @ np.diag([*np.asarray(gobj.meshScale, dtype=float), 1.0])
    mesh_path = str(gobj.meshPath) if gobj.meshPath else ""
    suffix = Path(mesh_path).suffix.lower().lstrip(".")
    material = _phong(_uid(path, "material"), gobj.meshColor)
    gid = _uid(path, "geometry")
    if suffix in ("dae", "stl", "obj") and Path(mesh_path).is_file():
        digest = digests.get(mesh_path)
        if digest is None:
            data = Path(mesh_path).read_bytes()
            digest = hashlib.sha256(data).hexdigest()[:20]
            digests[mesh_path] = digest
            meshes.setdefault(digest, {"format": suffix, "data": data, "file": mesh_path})
        ref = {"$mesh": digest}
        if gobj.overrideMaterial or suffix == "stl":
            # the URDF gives a colour: a plain geometry with a Phong material of that colour
            geom = {"uuid": gid, "type": "_meshfile_geometry", "format": suffix, "data": ref}
            obj = {"type": "Mesh", "geometry": gid, "material": material["uuid"], "matrix": _matrix_list(local)}
            return _set_object(path, _object_json(path, geom, material, obj))
        # keep the mesh file's own materials
        obj = {
            "type": "_meshfile_object",
            "format": suffix,
            "data": ref,
            "resources": {},
            "matrix": _matrix_list(local),
        }
        return _set_object(path, _object_json(path, None, None, obj))
    if kind == "Box":
        w, h, d = (2.0 * np.asarray(shape.halfSide, dtype=float)).tolist()
        geom = {"uuid": gid, "type": "BoxGeometry", "width": w, "height": h, "depth": d}
    elif kind == "Sphere":
        geom = {
            "uuid": gid,
            "type": "SphereGeometry",
            "radius": float(shape.radius),
            "widthSegments": 24,
            "heightSegments": 16,
        }
    elif kind in ("Cylinder", "Capsule", "Cone"):
        radius = float(shape.radius)
        geom = {
            "uuid": gid,
            "type": "CylinderGeometry",
            "radiusTop": 0.0 if kind == "Cone" else radius,
            "radiusBottom": radius,
            "height": 2.0 * float(shape.halfLength),
            "radialSegments": 24,
        }
        local = local @ _Y_TO_Z
    else:
        logger.warning("visual geometry %r (%s, %r) is not drawn: unsupported shape", gobj.name, kind, mesh_path)
        return None
    obj = {"type": "Mesh", "geometry": gid, "material": material["uuid"], "matrix": _matrix_list(local)}
    return _set_object(path, _object_json(path, geom, material, obj))


def _set_object(path: str, obj: dict) -> dict[str, Any]:
    return {"type": "set_object", "path": path, "object": obj}


def _set_transform(path: str, T: np.ndarray) -> dict[str, Any]:
    return {"type": "set_transform", "path": path, "matrix": _matrix_list(T)}


def _line_command(path: str, points: np.ndarray, color: int, segments: bool = False, colors=None) -> dict[str, Any]:
    gid = _uid(path, "geometry")
    attrs: dict[str, Any] = {
        "position": {
            "itemSize": 3,
            "type": "Float32Array",
            "array": [round(float(v), 6) for v in np.asarray(points, dtype=float).flatten()],
            "normalized": False,
        }
    }
    if colors is not None:
        attrs["color"] = {
            "itemSize": 3,
            "type": "Float32Array",
            "array": np.asarray(colors, float).flatten().tolist(),
            "normalized": False,
        }
    geom = {"uuid": gid, "type": "BufferGeometry", "data": {"attributes": attrs}}
    mat = {
        "uuid": _uid(path, "material"),
        "type": "LineBasicMaterial",
        "color": 0xFFFFFF if colors is not None else color,
        "linewidth": 2.0,
        "vertexColors": 2 if colors is not None else 0,
    }
    obj = {"type": "LineSegments" if segments else "Line", "geometry": gid, "material": mat["uuid"]}
    return _set_object(path, _object_json(path, geom, mat, obj))


def _triad_command(path: str, scale: float) -> dict[str, Any]:
    pts = np.array([[0, 0, 0], [scale, 0, 0], [0, 0, 0], [0, scale, 0], [0, 0, 0], [0, 0, scale]], dtype=float)
    colors = np.array([[1, 0, 0], [1, 0.6, 0], [0, 0.8, 0], [0.6, 1, 0], [0, 0, 1], [0, 0.6, 1]], dtype=float)
    return _line_command(path, pts, 0xFFFFFF, segments=True, colors=colors)


def _binary_stl(vertices: np.ndarray, triangles: np.ndarray) -> bytes:
    """A binary STL file of a triangle mesh: vertices (V, 3) [m], triangles (T, 3) vertex indices."""
    corners = np.asarray(vertices, dtype=float)[np.asarray(triangles, dtype=int).reshape(-1, 3)]  # (T, 3, 3)
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0)
    rows = np.zeros(len(corners), dtype=[("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attr", "<u2")])
    rows["normal"], rows["corners"] = normals, corners
    header = b"planner scene obstacle".ljust(80, b" ")
    return header + np.uint32(len(rows)).tobytes() + rows.tobytes()


def _mesh_triangles(geometry: Any) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), triangles (T, 3)) of a coal BVH model."""
    vertices = np.array(geometry.vertices(), dtype=float).reshape(-1, 3)
    tri = geometry.tri_indices
    triangles = np.array([[t[0], t[1], t[2]] for t in map(tri, range(geometry.num_tris))], dtype=np.int64)
    return vertices, triangles.reshape(-1, 3)


def _node_name(name: str, taken: set[str]) -> str:
    """A MeshCat path segment for an obstacle name ('/' would start a new level), unique in ``taken``."""
    base = name.replace("/", "_").strip() or "obstacle"
    node, k = base, 1
    while node in taken and k < 10_000:
        k += 1
        node = f"{base}_{k}"
    taken.add(node)
    return node


def obstacle_commands(scene: Any, oMbase: np.ndarray, meshes: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """MeshCat commands drawing a scene's obstacles in the world frame, under ``/planner/scene``.

    Each obstacle gets a ``set_object`` at ``/planner/scene/<name>`` (its geometry, a
    semi-transparent material, and the object's own matrix: identity, or for a cylinder the
    rotation taking three.js's y axis to the scene's z axis) and a ``set_transform`` of that
    node to ``oMbase @ obstacle.pose`` (world frame). Mesh obstacles are embedded in ``meshes``
    as binary STL of coal's (scaled) triangles, once per distinct mesh.

    Args:
        scene: a :class:`planner.Scene` (poses in the robot's base frame), or None.
        oMbase: (4, 4) pose of the robot's base frame in the world frame.
        meshes: the replay's mesh store, extended in place.

    Returns:
        The commands, in the scene's order (empty for None or an empty scene).
    """
    from planner.scene import Box, Cylinder, Mesh, Sphere

    commands: list[dict[str, Any]] = []
    taken: set[str] = set()
    rgba = [((OBSTACLE_COLOR >> s) & 0xFF) / 255.0 for s in (16, 8, 0)] + [OBSTACLE_OPACITY]
    for obstacle in scene or ():
        path = f"{_ROOT}/scene/{_node_name(obstacle.name, taken)}"
        gid = _uid(path, "geometry")
        local = np.eye(4)
        if isinstance(obstacle, Box):
            w, h, d = (float(v) for v in obstacle.size)
            geom: dict[str, Any] = {"uuid": gid, "type": "BoxGeometry", "width": w, "height": h, "depth": d}
        elif isinstance(obstacle, Sphere):
            geom = {
                "uuid": gid,
                "type": "SphereGeometry",
                "radius": float(obstacle.radius),
                "widthSegments": 32,
                "heightSegments": 20,
            }
        elif isinstance(obstacle, Cylinder):
            geom = {
                "uuid": gid,
                "type": "CylinderGeometry",
                "radiusTop": float(obstacle.radius),
                "radiusBottom": float(obstacle.radius),
                "height": float(obstacle.length),
                "radialSegments": 32,
            }
            local = _Y_TO_Z
        elif isinstance(obstacle, Mesh):
            data = _binary_stl(*_mesh_triangles(obstacle.geometry()))
            digest = hashlib.sha256(data).hexdigest()[:20]
            meshes.setdefault(digest, {"format": "stl", "data": data, "file": str(obstacle.path)})
            geom = {"uuid": gid, "type": "_meshfile_geometry", "format": "stl", "data": {"$mesh": digest}}
        else:
            raise InvalidOptionError(f"obstacle {obstacle.name!r}: cannot draw a {type(obstacle).__name__}")
        material = _phong(_uid(path, "material"), rgba)
        material["depthWrite"] = False  # see the robot through it
        obj = {
            "type": "Mesh",
            "name": obstacle.name,
            "geometry": gid,
            "material": material["uuid"],
            "matrix": _matrix_list(local),
        }
        commands.append(_set_object(path, _object_json(path, geom, material, obj)))
        commands.append(_set_transform(path, np.asarray(oMbase, dtype=float) @ np.asarray(obstacle.pose)))
    return commands


def _check_scene(scene: Any) -> None:
    from planner.scene import Scene as WorldScene

    if scene is not None and not isinstance(scene, WorldScene):
        raise InvalidOptionError(f"scene must be a planner.Scene or None, got {type(scene).__name__}")


def _quat_xyzw(R: np.ndarray) -> list[float]:
    q = pin.Quaternion(np.asarray(R, dtype=float)).normalized()
    return [float(q.x), float(q.y), float(q.z), float(q.w)]


def untimed_times(path: np.ndarray) -> np.ndarray:
    """Replay times (s) of an untimed plan's configurations (k,).

    The fastest-moving joint at :data:`UNTIMED_JOINT_SPEED` between configurations, the whole
    stretched to at least :data:`MIN_UNTIMED_DURATION`.
    """
    path = np.asarray(path, dtype=float)
    steps = np.max(np.abs(np.diff(path, axis=0)), axis=1) if len(path) > 1 else np.zeros(0)
    times = np.concatenate([[0.0], np.cumsum(steps)]) / UNTIMED_JOINT_SPEED
    if len(times) > 1 and times[-1] < MIN_UNTIMED_DURATION:
        if times[-1] > 0:
            return times * (MIN_UNTIMED_DURATION / times[-1])
        return np.linspace(0.0, MIN_UNTIMED_DURATION, len(times))
    return times


def _frames(plan: Plan, trajectory: Any, fps: float, max_frames: int | None) -> tuple[np.ndarray, np.ndarray, float]:
    """(frame times (s), planned-joint configurations (k, n), animation fps) of a replay."""
    if trajectory is not None:
        duration = float(trajectory.duration)
    else:
        times = untimed_times(plan.path)
        duration = float(times[-1])
    if max_frames is not None and duration * fps + 1 > max_frames:
        fps = (max_frames - 1) / duration  # fewer frames, same real speed
    count = int(np.floor(duration * fps + 1e-9))
    frame_times = np.arange(count + 1) / fps
    if duration - frame_times[-1] > 1e-9:
        frame_times = np.append(frame_times, duration)
    if trajectory is not None:
        configs = trajectory.sample(frame_times)[0]
    elif len(plan.path) == 1:
        configs = np.repeat(np.asarray(plan.path, dtype=float), len(frame_times), axis=0)
    else:  # linear in joint space between the plan's configurations
        path = np.asarray(plan.path, dtype=float)
        configs = np.column_stack([np.interp(frame_times, times, path[:, j]) for j in range(path.shape[1])])
    return frame_times, np.atleast_2d(configs), float(fps)


def _check_trajectory(plan: Plan, trajectory: Any) -> None:
    if trajectory is None:
        return
    if not hasattr(trajectory, "sample") or not hasattr(trajectory, "duration"):
        raise InvalidOptionError(f"trajectory must be a planner Trajectory, got {type(trajectory).__name__}")
    if tuple(trajectory.joint_names) != tuple(plan.joint_names):
        raise InvalidOptionError(
            f"the trajectory's joints {list(trajectory.joint_names)} are not the plan's {list(plan.joint_names)}"
        )


def scene_commands(
    plan: Plan,
    robot: Any,
    *,
    fps: float = 30.0,
    max_frames: int | None = 3000,
    triad_scale: float = 0.1,
    autoplay: bool = True,
    screw_samples: int = 101,
    trajectory: Any = None,
    scene: Any = None,
) -> Scene:
    """Build the MeshCat commands that draw and animate ``plan`` on ``robot``.

    Args:
        plan: the plan to replay (joint path ``plan.path``, shape (m+1, n)).
        robot: the :class:`planner.Robot` it was planned for (its URDF gives the visuals).
        fps: animation frames per second of motion.
        max_frames: at most this many frames (fewer frames per second, same speed); None for all.
        triad_scale: length of the start, goal and tip triad axes, m.
        autoplay: start playing when the scene is loaded.
        screw_samples: points on the ideal screw path line.
        trajectory: a :class:`~planner.trajectory.Trajectory` of the plan: the replay follows its
            timing (real speed). None: the untimed speed (module docstring).
        scene: a :class:`planner.Scene` whose obstacles are drawn (see :func:`obstacle_commands`).

    Returns:
        A :class:`Scene`.

    Raises:
        InvalidOptionError: bad ``plan``/``robot``/``fps``/``max_frames``.
        ReplayError: the URDF's visual geometry cannot be loaded.
    """
    _check_inputs(plan, robot, fps)
    _check_trajectory(plan, trajectory)
    _check_scene(scene)
    if max_frames is not None and (not isinstance(max_frames, int) or max_frames < 2):
        raise InvalidOptionError(f"max_frames = {max_frames!r} must be an integer >= 2 or None")
    from planner.path import screw_path

    model = robot.full_model
    data = model.createData()
    visual = _visual_model(robot)
    frame_times, frame_q, fps = _frames(plan, trajectory, float(fps), max_frames)
    configs = [robot.full_configuration(q) for q in frame_q]

    # Joint placements oMi and the tip's pose (world frame) for every frame.
    joints_used = sorted({g.parentJoint for g in visual.geometryObjects})
    placements = np.empty((len(configs), len(joints_used), 4, 4))
    tip_frames = np.empty((len(configs), 4, 4))
    base_id, tip_id = frame_id(model, robot.base), frame_id(model, robot.tip)
    oMbase = None
    for k, q in enumerate(configs):
        pin.forwardKinematics(model, data, q)
        for j, jid in enumerate(joints_used):
            placements[k, j] = data.oMi[jid].homogeneous
        tip_frames[k] = pin.updateFramePlacement(model, data, tip_id).homogeneous
        if oMbase is None:
            pin.updateFramePlacements(model, data)
            oMbase = data.oMf[base_id].homogeneous.copy()
    moving = [j for j in range(len(joints_used)) if np.max(np.abs(placements[:, j] - placements[0, j])) > 1e-9]

    commands: list[dict[str, Any]] = [{"type": "delete", "path": _ROOT}]
    meshes: dict[str, dict[str, Any]] = {}
    digests: dict[str, str] = {}
    mesh_uses = 0
    node_of = {jid: f"{_ROOT}/robot/{model.names[jid]}" for jid in joints_used}
    for gobj in visual.geometryObjects:
        cmd = _geometry_command(gobj, node_of[gobj.parentJoint], meshes, digests)
        if cmd is not None:
            commands.append(cmd)
            mesh_uses += "$mesh" in json.dumps(cmd["object"]["object"]) or "$mesh" in json.dumps(
                cmd["object"]["geometries"]
            )
    for j, jid in enumerate(joints_used):
        commands.append(_set_transform(node_of[jid], placements[0, j]))

    # Tip path, screw path, triads.
    tip_world = np.einsum("ij,kjl->kil", oMbase, np.asarray(plan.poses, dtype=float))
    goal_world = oMbase @ np.asarray(plan.goal, dtype=float)
    legs = _screw_legs(plan)
    screw = np.vstack([screw_path(a, b, screw_samples) for a, b in legs])
    screw_world = np.einsum("ij,kjl->kil", oMbase, screw)
    commands.append(_line_command(f"{_ROOT}/tip_path", tip_world[:, :3, 3], PATH_COLOR))
    commands.append(_line_command(f"{_ROOT}/screw_path", screw_world[:, :3, 3], SCREW_COLOR))
    for name, T in (("start", tip_world[0]), ("goal", goal_world), ("tip", tip_frames[0])):
        commands.append(_triad_command(f"{_ROOT}/{name}", triad_scale * (0.6 if name == "tip" else 1.0)))
        commands.append(_set_transform(f"{_ROOT}/{name}", T))
    for k, (_, waypoint) in enumerate(legs[:-1]):  # a task's intermediate waypoints
        commands.append(_triad_command(f"{_ROOT}/waypoint_{k}", 0.7 * triad_scale))
        commands.append(_set_transform(f"{_ROOT}/waypoint_{k}", oMbase @ waypoint))
    mesh_count = len(meshes)
    commands += obstacle_commands(scene, oMbase, meshes)
    mesh_uses += sum(1 for o in scene or () if o.kind == "mesh")

    # Camera: look at the middle of the tip path from the front-left, far enough to see the arm.
    pts = np.vstack([tip_world[:, :3, 3], goal_world[None, :3, 3]] + [placements[0, j, None, :3, 3] for j in moving])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    target = 0.5 * (lo + hi)
    dist = max(0.9, 1.3 * float(np.linalg.norm(hi - lo)))
    direction = np.array([1.0, 0.9, 0.55]) / np.linalg.norm([1.0, 0.9, 0.55])
    position = target + dist * direction
    commands.append(
        {
            "type": "set_property",
            "path": "/Cameras/default/rotated/<object>",
            "property": "position",
            "value": [float(position[0] - 0.0), float(position[2]), float(-position[1])],
        }
    )

    # Animation: the moving joint nodes and the tip triad, one key per frame (key times in frames).
    if len(frame_times) > 1:
        anims = []
        tracks_of: list[tuple[str, np.ndarray]] = [(node_of[joints_used[j]], placements[:, j]) for j in moving]
        tracks_of.append((f"{_ROOT}/tip", tip_frames))
        keys = [round(float(t) * fps, 6) for t in frame_times]
        for path, Ts in tracks_of:
            pos = [{"time": k, "value": [round(float(v), 6) for v in T[:3, 3]]} for k, T in zip(keys, Ts)]
            rot = [{"time": k, "value": [round(v, 7) for v in _quat_xyzw(T[:3, :3])]} for k, T in zip(keys, Ts)]
            anims.append(
                {
                    "path": path,
                    "clip": {
                        "fps": float(fps),
                        "name": "default",
                        "tracks": [
                            {"name": ".position", "type": "vector3", "keys": pos},
                            {"name": ".quaternion", "type": "quaternion", "keys": rot},
                        ],
                    },
                }
            )
        commands.append(
            {
                "type": "set_animation",
                "path": "",
                "animations": anims,
                "options": {"play": False, "repetitions": 1},  # the page (or show()) starts it
            }
        )
    return Scene(
        commands=commands,
        meshes=meshes,
        frames=len(frame_times),
        fps=float(fps),
        mesh_uses=int(mesh_uses),
        camera=(position.tolist(), target.tolist()),
        duration=float(frame_times[-1]),
        timed=trajectory is not None,
        obstacles=len(scene or ()),
        obstacle_meshes=len(meshes) - mesh_count,
    )


def _screw_legs(plan: Plan) -> list[tuple[np.ndarray, np.ndarray]]:
    """(start, goal) poses of each screw segment: one for a plan, one per waypoint for a task's plan."""
    poses = np.asarray(plan.poses, dtype=float)
    task = plan.extra.get("task") if isinstance(plan.extra, dict) else None
    if isinstance(task, dict) and task.get("waypoints") is not None and task.get("segment_starts"):
        waypoints = np.asarray(task["waypoints"], dtype=float).reshape(-1, 4, 4)
        starts = [int(i) for i in task["segment_starts"]]
        return [(poses[min(i, len(poses) - 1)], waypoints[k]) for k, i in enumerate(starts) if k < len(waypoints)]
    return [(poses[0], np.asarray(plan.goal, dtype=float))]


# ---------------------------------------------------------------------------------- HTML file

_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
body {{ margin: 0; font-family: sans-serif; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#planner-info {{ position: absolute; left: 8px; top: 8px; padding: 6px 9px; max-width: 42em;
  background: rgba(255,255,255,0.82); border-radius: 4px; font-size: 13px; line-height: 1.35; }}
#planner-info .k {{ color: #555; }}
#planner-info .path {{ color: #{path_color:06x}; font-weight: bold; }}
#planner-info .screw {{ color: #{screw_color:06x}; font-weight: bold; }}
#planner-info .obstacle {{ color: #{obstacle_color:06x}; font-weight: bold; }}
#planner-error {{ color: #b00; white-space: pre-wrap; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="planner-info">
<b>{title}</b><br>
<span class="k">status</span> {status} &middot; <span class="k">iterations</span> {iterations}
&middot; <span class="k">motion</span> {speed}
&middot; <span class="k">final error</span> {pos_err:.3g} m, &phi; {rot_err:.3g}<br>
<span class="path">&mdash;</span> planned tip path &nbsp; <span class="screw">&mdash;</span> ideal screw path
&nbsp; triads: start, goal, tip (x red, y green, z blue)<br>
{collision_html}
<span class="k">Drag to orbit, scroll to zoom. Open Controls &rarr; Animations to play, pause and scrub.</span>
<span id="planner-status">Loading&hellip;</span>
<div id="planner-error"></div>
</div>
<script>
{viewer_js}
</script>
<script id="planner-meshes" type="application/json">{meshes_json}</script>
<script id="planner-commands" type="application/json">{commands_json}</script>
<script>
{loader_js}
</script>
</body>
</html>
"""

_LOADER_JS = r"""
(function () {
  "use strict";
  var state = window.plannerReplay = {ready: false, error: null, frames: %(frames)d, fps: %(fps)s,
                                      duration: %(duration)s, timed: %(timed)s, loadSeconds: null,
                                      playing: false};
  var t0 = performance.now();
  function fail(err) {
    state.error = String((err && err.stack) || err);
    document.getElementById("planner-error").textContent = "Could not load the replay: " + state.error;
    document.getElementById("planner-status").textContent = "";
  }
  async function decode(m) {
    if (m.encoding === "text") { return m.data; }
    var response = await fetch("data:application/octet-stream;base64," + m.data);
    var stream = response.body;
    if (m.gzip) {
      if (typeof DecompressionStream === "undefined") {
        throw new Error("this browser has no DecompressionStream; write the replay with compress=False");
      }
      stream = stream.pipeThrough(new DecompressionStream("gzip"));
    }
    var buffer = await new Response(stream).arrayBuffer();
    return m.binary ? new Uint8Array(buffer) : new TextDecoder().decode(buffer);
  }
  function resolve(node, meshes) {
    if (Array.isArray(node)) { return node.map(function (x) { return resolve(x, meshes); }); }
    if (node && typeof node === "object") {
      if (Object.prototype.hasOwnProperty.call(node, "$mesh")) { return meshes[node["$mesh"]]; }
      var out = {};
      for (var key in node) { out[key] = resolve(node[key], meshes); }
      return out;
    }
    return node;
  }
  async function main() {
    var viewer = window.viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
    var spec = JSON.parse(document.getElementById("planner-meshes").textContent);
    var keys = Object.keys(spec);
    var decoded = await Promise.all(keys.map(function (k) { return decode(spec[k]); }));
    var meshes = {};
    keys.forEach(function (k, i) { meshes[k] = decoded[i]; });
    var commands = JSON.parse(document.getElementById("planner-commands").textContent);
    commands.forEach(function (cmd) {
      if (cmd.type === "delete") { return; }
      viewer.handle_command(resolve(cmd, meshes));
    });
    var cam = %(camera)s;
    viewer.camera.position.set(cam[0][0], cam[0][2], -cam[0][1]);
    viewer.controls.target.set(cam[1][0], cam[1][2], -cam[1][1]);
    viewer.controls.update();
    viewer.set_dirty();
    state.loadSeconds = (performance.now() - t0) / 1000;
    document.getElementById("planner-status").textContent = "";
    // Show the start pose, and play only once the robot has been drawn: a clock started while
    // the meshes load would jump to the end at the first frame. A frame advances the motion by
    // its wall time, at most 0.1 s: real speed at 10 frames per second or more; slower, never
    // skipping ahead, on a machine that draws fewer.
    var clock = viewer.animator.clock, delta = clock.getDelta.bind(clock);
    clock.getDelta = function () { return Math.min(delta(), 0.1); };
    viewer.animator.reset();
    state.ready = true;
    if (%(autoplay)s) {
      requestAnimationFrame(function () { requestAnimationFrame(function () {
        setTimeout(function () { viewer.animator.reset(); viewer.animator.play(); state.playing = true; }, 500);
      }); });
    }
  }
  main().catch(fail);
})();
"""


def _collision_html(plan: Plan, obstacles: int) -> str:
    """The info panel's line on obstacles and clearance ('' when neither applies)."""
    import html as _html

    parts = []
    if obstacles:
        parts.append(f'<span class="obstacle">&#9632;</span> {obstacles} obstacle{"s" if obstacles > 1 else ""}')
    if plan.collision_checked and np.isfinite(plan.min_clearance):
        pair = " &ndash; ".join(_html.escape(name) for name in plan.closest_pair)
        parts.append(f'<span class="k">min clearance</span> {plan.min_clearance:.3g} m ({pair})')
    return " &middot; ".join(parts) + "<br>" if parts else ""


def _json_for_script(value: Any) -> str:
    """JSON that is safe inside a ``<script>`` element (no ``</script>`` or ``<!--``)."""
    return json.dumps(value, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")


def _encode_meshes(meshes: dict[str, dict[str, Any]], compress: bool) -> dict[str, dict[str, Any]]:
    out = {}
    for key, mesh in meshes.items():
        raw: bytes = mesh["data"]
        binary = mesh["format"] == "stl"
        if compress:
            payload = base64.b64encode(gzip.compress(raw, compresslevel=6, mtime=0)).decode("ascii")
            out[key] = {"encoding": "base64", "gzip": True, "binary": binary, "data": payload}
        elif binary:
            out[key] = {"encoding": "base64", "gzip": False, "binary": True, "data": base64.b64encode(raw).decode()}
        else:
            out[key] = {"encoding": "text", "data": raw.decode("utf-8", errors="replace")}
    return out


def check_extra() -> None:
    """Raise MissingExtraError now (naming the ``[viz]`` extra) if meshcat is not installed."""
    _meshcat_dist()


def check_html_path(path: str | os.PathLike) -> Path:
    """``path`` as a Path if it names an .html/.htm file, else InvalidOptionError."""
    target = Path(path)
    if target.suffix.lower() not in (".html", ".htm"):
        raise InvalidOptionError(f"replay file {str(target)!r} must end in .html or .htm")
    return target


def save_html(
    plan: Plan,
    robot: Any,
    path: str | os.PathLike,
    *,
    fps: float = 30.0,
    compress: bool = True,
    max_frames: int | None = 3000,
    autoplay: bool = True,
    title: str | None = None,
    trajectory: Any = None,
    scene: Any = None,
) -> ReplayFile:
    """Write a self-contained HTML replay of ``plan`` (opens offline from ``file://``).

    The page inlines MeshCat's viewer (``main.min.js``, ~0.85 MB), embeds each distinct mesh
    file once, and records the plan as a MeshCat animation (play, pause and scrub under
    Controls → Animations). It needs no server and no network.

    Args:
        plan: the plan (``plan.path`` (m+1, n) in ``robot.joint_names`` order).
        robot: the :class:`planner.Robot` the plan is for.
        path: the HTML file to write (written atomically; parent folders are created).
        fps: animation frames per second, one frame per configuration.
        compress: gzip the embedded meshes (about 3.5x smaller for DAE); the browser
            decompresses them with ``DecompressionStream``. False embeds plain text.
        max_frames: at most this many frames (evenly subsampled), None for all.
        autoplay: start playing half a second after the robot is drawn (the page opens on
            the start pose either way).
        title: page title; default names the robot, status and iterations.
        trajectory: the plan's :class:`~planner.trajectory.Trajectory`: play at its real speed
            (default: the untimed replay speed, see the module docstring).
        scene: a :class:`planner.Scene`: draw its obstacles (semi-transparent, world frame =
            ``oMbase @ pose``), under ``/planner/scene/<name>``.

    Returns:
        A :class:`ReplayFile` with the size written (also logged at INFO).

    Raises:
        MissingExtraError: meshcat is not installed (``pip install 'sclerp-planner[viz]'``).
        InvalidOptionError: bad arguments.
        ReplayError: the robot's visual geometry cannot be loaded.
        OSError: the file cannot be written.
    """
    dist = _meshcat_dist()
    target = Path(path)
    check_html_path(target)
    started = time.perf_counter()
    built = scene_commands(
        plan, robot, fps=fps, max_frames=max_frames, autoplay=autoplay, trajectory=trajectory, scene=scene
    )
    viewer_js = (dist / "main.min.js").read_text(encoding="utf-8")
    if "</script" in viewer_js.lower():  # pragma: no cover - meshcat's bundle has none
        raise ReplayError("meshcat's main.min.js contains '</script' and cannot be inlined")
    encoded = _encode_meshes(built.meshes, compress)
    meshes_json = _json_for_script(encoded)
    title = title or (
        f"{getattr(robot, 'name', 'robot')}: {plan.status} in {plan.iterations} iterations ({plan.mode} mode)"
    )
    import html as _html

    page = _PAGE.format(
        title=_html.escape(title),
        path_color=PATH_COLOR,
        screw_color=SCREW_COLOR,
        obstacle_color=OBSTACLE_COLOR,
        collision_html=_collision_html(plan, built.obstacles),
        status=_html.escape(plan.status),
        iterations=plan.iterations,
        speed=_html.escape(
            f"{built.duration:.2f} s, real speed (timed trajectory)"
            if built.timed
            else f"{built.duration:.2f} s, untimed (fastest joint at {UNTIMED_JOINT_SPEED:g} rad/s)"
        ),
        pos_err=plan.position_error,
        rot_err=plan.rotation_error,
        viewer_js=viewer_js,
        meshes_json=meshes_json,
        commands_json=_json_for_script(built.commands),
        loader_js=_LOADER_JS
        % {
            "frames": built.frames,
            "fps": json.dumps(built.fps),
            "duration": json.dumps(built.duration),
            "timed": json.dumps(built.timed),
            "autoplay": json.dumps(bool(autoplay)),
            "camera": json.dumps(built.camera),
        },
    )
    atomic_write(target, lambda f: f.write(page.encode("utf-8")), what="replay page", make_parents=True)
    size = target.stat().st_size
    mesh_bytes = sum(len(m.get("data", "")) for m in encoded.values())
    logger.info(
        "wrote %s: %.1f MB (%d frames, %d distinct meshes for %d uses, %.1f MB of meshes) in %.1f s",
        target,
        size / 1e6,
        built.frames,
        len(built.meshes),
        built.mesh_uses,
        mesh_bytes / 1e6,
        time.perf_counter() - started,
    )
    return ReplayFile(
        path=target,
        size_bytes=size,
        frames=built.frames,
        mesh_bytes=mesh_bytes,
        meshes=len(built.meshes),
        mesh_uses=built.mesh_uses,
        duration=built.duration,
        obstacles=built.obstacles,
    )


# -------------------------------------------------------------------------------- live viewer


_WORKDIR_PREFIX = "planner-meshcat-"


def remove_stale_workdirs(root: str | os.PathLike | None = None) -> list[Path]:
    """Remove the ``planner-meshcat-PID-*`` folders of viewers whose process and server are gone.

    A :class:`LiveViewer` removes its folder when it closes, at exit and when the ``planner``
    command gets SIGTERM; after a SIGKILL it cannot, so each new viewer removes the folders
    left by earlier ones: those whose owner process PID has ended and whose server (the pid in
    its ``ready.json``) has too. POSIX only (elsewhere nothing is removed).

    Args:
        root: the folder to look in (default: the system temp folder).

    Returns:
        The folders removed.
    """
    if os.name != "posix":
        return []
    removed = []
    try:
        entries = list(os.scandir(root or tempfile.gettempdir()))
    except OSError:
        return []
    for entry in entries:
        owner, _, rest = entry.name[len(_WORKDIR_PREFIX) :].partition("-")
        if not (entry.name.startswith(_WORKDIR_PREFIX) and owner.isdigit() and rest and entry.is_dir()):
            continue
        if process_alive(int(owner)) or _server_alive(Path(entry.path)):
            continue
        shutil.rmtree(entry.path, ignore_errors=True)
        removed.append(Path(entry.path))
    if removed:
        logger.info("removed %d stale MeshCat work folder(s)", len(removed))
    return removed


def _server_alive(workdir: Path) -> bool:
    """Whether the server whose pid a work folder's ``ready.json`` records still runs."""
    try:
        pid = json.loads((workdir / "ready.json").read_text())["pid"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return isinstance(pid, int) and process_alive(pid)


def _stop_process(proc: subprocess.Popen, workdir: str | None) -> None:
    """Terminate ``proc`` (then kill it), bounded; remove its work folder."""
    try:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=3.0)
    except (OSError, subprocess.TimeoutExpired):  # pragma: no cover - best effort at exit
        pass
    if workdir:
        shutil.rmtree(workdir, ignore_errors=True)


class LiveViewer:
    """A MeshCat server of our own, bound to 127.0.0.1, and a bounded connection to it.

    Start it as a context manager (or call :meth:`close`): the server process is stopped on
    close, when this object is garbage-collected, at interpreter exit, and — if this process
    is killed — by the server itself within about a second (it watches its parent).

    Attributes:
        url: the page to open in a browser (``http://127.0.0.1:PORT/static/``).
        zmq_url: the server's command socket (``tcp://127.0.0.1:PORT``).
        pid: the server's process id.
        log_path: where the server's output goes (None: ``/dev/null``).
    """

    def __init__(
        self,
        *,
        port: int | None = None,
        timeout: float = 15.0,
        log_path: str | os.PathLike | None = None,
        start_timeout: float = 20.0,
    ) -> None:
        """Start the server and wait (at most ``start_timeout`` s) until it is ready.

        Args:
            port: the web port (default: the first free one from 7000); the command port is
                the first free one from 6000.
            timeout: bound on each command sent to the server, s.
            log_path: file that receives the server's output; default none (``/dev/null``).
            start_timeout: bound on the server's start, s.

        Raises:
            MissingExtraError: meshcat (or pyzmq) is not installed.
            ReplayError: the server did not start in time.
        """
        if importlib.util.find_spec("meshcat") is None or importlib.util.find_spec("zmq") is None:
            raise MissingExtraError(f"the live MeshCat viewer needs meshcat and pyzmq: {_VIZ_HINT}")
        if not (timeout > 0 and start_timeout > 0):
            raise InvalidOptionError(f"timeout = {timeout!r} and start_timeout = {start_timeout!r} must be > 0")
        self.timeout = float(timeout)
        self.log_path = Path(log_path) if log_path is not None else None
        remove_stale_workdirs()
        self._workdir = tempfile.mkdtemp(prefix=f"{_WORKDIR_PREFIX}{os.getpid()}-")
        ready = Path(self._workdir) / "ready.json"
        args = [sys.executable, "-m", "planner.replay", "--ready-file", str(ready), "--parent-pid", str(os.getpid())]
        if port is not None:
            args += ["--port", str(int(port))]
        out = open(self.log_path, "ab") if self.log_path is not None else subprocess.DEVNULL  # noqa: SIM115
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        try:
            self._proc = subprocess.Popen(
                args, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True
            )
        finally:
            if out is not subprocess.DEVNULL:
                out.close()
        self.pid = self._proc.pid
        self._finalizer = weakref.finalize(self, _stop_process, self._proc, self._workdir)
        deadline = time.monotonic() + start_timeout
        info = None
        while time.monotonic() < deadline:
            if ready.is_file():
                info = json.loads(ready.read_text())
                break
            if self._proc.poll() is not None:
                break
            time.sleep(0.05)
        if info is None:
            code = self._proc.poll()
            self.close()
            where = f"; see {self.log_path}" if self.log_path else "; pass log_path= to see its output"
            state = f"exited with code {code}" if code is not None else f"did not start within {start_timeout} s"
            raise ReplayError(f"the MeshCat server {state}{where}")
        self.url: str = info["web_url"]
        self.zmq_url: str = info["zmq_url"]
        self._socket = None
        logger.info("MeshCat viewer at %s (server pid %d)", self.url, self.pid)

    # -- connection ---------------------------------------------------------------------------
    def _connect(self):
        import zmq

        if self._socket is None:
            ctx = zmq.Context.instance()
            sock = ctx.socket(zmq.REQ)
            ms = int(self.timeout * 1000)
            sock.setsockopt(zmq.LINGER, 0)
            sock.setsockopt(zmq.RCVTIMEO, ms)
            sock.setsockopt(zmq.SNDTIMEO, ms)
            sock.connect(self.zmq_url)
            self._socket = sock
        return self._socket

    def _request(self, frames: list[bytes]) -> bytes:
        import zmq

        if not self.alive:
            raise ReplayError(f"the MeshCat server (pid {self.pid}) is not running")
        sock = self._connect()
        try:
            sock.send_multipart(frames)
            return sock.recv()
        except zmq.error.Again as err:
            sock.close(linger=0)
            self._socket = None
            raise ReplayError(f"the MeshCat server at {self.zmq_url} did not answer within {self.timeout} s") from err

    def send(self, command: dict[str, Any], meshes: dict[str, dict[str, Any]] | None = None) -> None:
        """Send one MeshCat command dict (``{"$mesh": key}`` values are replaced from ``meshes``)."""
        import umsgpack

        cmd = _resolve_for_msgpack(command, meshes or {})
        reply = self._request([cmd["type"].encode(), cmd.get("path", "").encode(), umsgpack.packb(cmd)])
        if reply != b"ok":
            raise ReplayError(f"the MeshCat server refused {cmd['type']} {cmd.get('path', '')!r}: {reply[:200]!r}")

    def ping(self) -> str:
        """Ask the server for its URL (a bounded round trip); returns it."""
        return self._request([b"url"]).decode()

    def display(
        self,
        plan: Plan,
        robot: Any,
        *,
        fps: float = 30.0,
        max_frames: int | None = 3000,
        trajectory: Any = None,
        scene: Any = None,
    ) -> Scene:
        """Replace the scene with a replay of ``plan`` on ``robot`` (at ``trajectory``'s speed); returns it.

        ``scene`` (a :class:`planner.Scene`) adds its obstacles. The animation starts playing
        once the commands are sent (a browser that connects later gets them from the server's
        state, at the start).
        """
        built = scene_commands(plan, robot, fps=fps, max_frames=max_frames, trajectory=trajectory, scene=scene)
        for cmd in built.commands:
            if cmd["type"] == "set_animation":
                cmd = {**cmd, "options": {**cmd["options"], "play": True}}
            self.send(cmd, built.meshes)
        return built

    # -- lifetime ------------------------------------------------------------------------------
    @property
    def alive(self) -> bool:
        """True while the server process runs."""
        return self._proc.poll() is None

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the server exits or ``timeout`` s pass (None: until interrupted).

        Returns:
            True if the server has exited.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.alive and (deadline is None or time.monotonic() < deadline):
            time.sleep(0.2)
        return not self.alive

    def close(self) -> None:
        """Stop the server (terminate, then kill after 3 s) and close the connection."""
        if getattr(self, "_socket", None) is not None:
            self._socket.close(linger=0)
            self._socket = None
        self._finalizer()

    def __enter__(self) -> LiveViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        """URL and state."""
        return f"LiveViewer({getattr(self, 'url', '?')!r}, pid={self.pid}, alive={self.alive})"


def _resolve_for_msgpack(node: Any, meshes: dict[str, dict[str, Any]]) -> Any:
    if isinstance(node, dict):
        if "$mesh" in node:
            mesh = meshes[node["$mesh"]]
            if mesh["format"] == "stl":
                import umsgpack

                return umsgpack.Ext(0x12, mesh["data"])  # Uint8Array, as meshcat.geometry.StlMeshGeometry
            return mesh["data"].decode("utf-8", errors="replace")
        return {k: _resolve_for_msgpack(v, meshes) for k, v in node.items()}
    if isinstance(node, list):
        return [_resolve_for_msgpack(v, meshes) for v in node]
    return node


def show(
    plan: Plan,
    robot: Any,
    *,
    open_browser: bool = False,
    viewer: LiveViewer | None = None,
    fps: float = 30.0,
    port: int | None = None,
    log_path: str | os.PathLike | None = None,
    max_frames: int | None = 3000,
    trajectory: Any = None,
    scene: Any = None,
) -> LiveViewer:
    """Replay ``plan`` in a live MeshCat viewer (server on 127.0.0.1) and return the viewer.

    The caller owns the returned :class:`LiveViewer`: print ``viewer.url``, then
    ``viewer.wait()`` or ``viewer.close()`` (or use it as a context manager). Reusing a viewer
    (``viewer=``) replaces its scene.

    Args:
        plan: the plan to replay.
        robot: the :class:`planner.Robot` it is for.
        open_browser: also open ``viewer.url`` with :mod:`webbrowser`.
        viewer: an existing viewer to draw into; default start a new server.
        fps: animation frames per second.
        port: web port for a new server (default: first free from 7000).
        log_path: file for the server's output (default ``/dev/null``).
        max_frames: at most this many animation frames.
        trajectory: the plan's :class:`~planner.trajectory.Trajectory`, to play at real speed.
        scene: a :class:`planner.Scene` whose obstacles are drawn (as in :func:`save_html`).

    Raises:
        MissingExtraError: meshcat is not installed.
        ReplayError: the server cannot be started or does not answer.
    """
    _check_inputs(plan, robot, fps)
    _check_trajectory(plan, trajectory)
    _check_scene(scene)
    own = viewer is None
    viewer = viewer or LiveViewer(port=port, log_path=log_path)
    try:
        viewer.display(plan, robot, fps=fps, max_frames=max_frames, trajectory=trajectory, scene=scene)
    except BaseException:
        if own:
            viewer.close()
        raise
    if open_browser:
        import webbrowser

        webbrowser.open(viewer.url)
    return viewer


# ----------------------------------------------------------------------- the server process


def _serve_main(argv: Sequence[str] | None = None) -> int:
    """Run a MeshCat server on loopback (the process :class:`LiveViewer` starts)."""
    parser = argparse.ArgumentParser(prog="python -m planner.replay", description="MeshCat server on 127.0.0.1")
    parser.add_argument("--ready-file", required=True, help="JSON file to write the URLs to once listening")
    parser.add_argument("--parent-pid", type=int, default=None, help="exit when this process is gone")
    parser.add_argument("--port", type=int, default=None, help="web port (default: first free from 7000)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    for name in ("tornado.access", "tornado.application", "tornado.general"):
        logging.getLogger(name).setLevel(logging.ERROR)

    import tornado.ioloop
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class _LoopbackBridge(ZMQWebSocketBridge):
        def make_app(self):  # noqa: D102 - bind the web server to loopback only
            app = super().make_app()
            listen = app.listen

            def listen_loopback(port: int, address: str = "", **kwargs: Any):
                return listen(port, address="127.0.0.1", **kwargs)

            app.listen = listen_loopback
            return app

    bridge = _LoopbackBridge(host="127.0.0.1", port=args.port)
    ready = Path(args.ready_file)
    tmp = ready.with_suffix(".tmp")
    tmp.write_text(json.dumps({"web_url": bridge.web_url, "zmq_url": bridge.zmq_url, "pid": os.getpid()}))
    os.replace(tmp, ready)

    def watch_parent() -> None:
        if args.parent_pid is not None and os.getppid() != args.parent_pid:
            tornado.ioloop.IOLoop.current().stop()

    tornado.ioloop.PeriodicCallback(watch_parent, 500).start()
    bridge.run()
    return 0


if __name__ == "__main__":
    sys.exit(_serve_main())
