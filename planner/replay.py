"""Replay a plan in MeshCat: a self-contained HTML file, or a live viewer on loopback.

The scene is the whole robot with its URDF visual geometry (meshes from the URDF's
``package://`` folders, e.g. Baxter's DAE files from example-robot-data), the planned joints
moving along ``plan.path`` and the locked joints held at their values, the tip path as a line,
the ideal ScLERP screw path (:func:`planner.path.screw_path`) as a second line, and triads
for the start pose, the goal pose and the moving tip.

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

Frames: MeshCat's world is the full Pinocchio model's world frame. Plan poses are in the
robot's base frame and are drawn at ``oMbase @ pose``. MeshCat keys are time in frames; the
animation runs at ``fps`` frames per second, one frame per plan configuration.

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
    "Scene",
    "remove_stale_workdirs",
]

_VIZ_HINT = "pip install 'sclerp-planner[viz]'"
_ROOT = "/planner"
_UUID_NS = uuid.UUID("5b0c3f7e-6a51-4c1e-9d7a-2f1c8e0b9a44")

#: Colours (0xRRGGBB) of the overlay lines.
PATH_COLOR = 0xFF7F0E  # orange: the planned tip path
SCREW_COLOR = 0x2CA02C  # green: the ideal ScLERP screw path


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
    """

    path: Path
    size_bytes: int
    frames: int
    mesh_bytes: int = 0
    meshes: int = 0
    mesh_uses: int = 0
    duration: float = 0.0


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
    """

    commands: list[dict[str, Any]]
    meshes: dict[str, dict[str, Any]]
    frames: int
    fps: float
    mesh_uses: int = 0
    camera: tuple[list[float], list[float]] = field(default_factory=lambda: ([2.0, 1.5, 1.2], [0.0, 0.0, 0.5]))

    @property
    def duration(self) -> float:
        """Animation length, s."""
        return max(self.frames - 1, 0) / self.fps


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


def _quat_xyzw(R: np.ndarray) -> list[float]:
    q = pin.Quaternion(np.asarray(R, dtype=float)).normalized()
    return [float(q.x), float(q.y), float(q.z), float(q.w)]


def _frame_indices(count: int, max_frames: int | None) -> np.ndarray:
    if max_frames is None or count <= max_frames:
        return np.arange(count)
    return np.unique(np.round(np.linspace(0, count - 1, max_frames)).astype(int))


def scene_commands(
    plan: Plan,
    robot: Any,
    *,
    fps: float = 30.0,
    max_frames: int | None = 3000,
    triad_scale: float = 0.1,
    autoplay: bool = True,
    screw_samples: int = 101,
) -> Scene:
    """Build the MeshCat commands that draw and animate ``plan`` on ``robot``.

    Args:
        plan: the plan to replay (joint path ``plan.path``, shape (m+1, n)).
        robot: the :class:`planner.Robot` it was planned for (its URDF gives the visuals).
        fps: animation frames per second; one frame per configuration.
        max_frames: at most this many frames (evenly subsampled, first and last kept); None for all.
        triad_scale: length of the start, goal and tip triad axes, m.
        autoplay: start playing when the scene is loaded.
        screw_samples: points on the ideal screw path line.

    Returns:
        A :class:`Scene`.

    Raises:
        InvalidOptionError: bad ``plan``/``robot``/``fps``/``max_frames``.
        ReplayError: the URDF's visual geometry cannot be loaded.
    """
    _check_inputs(plan, robot, fps)
    if max_frames is not None and (not isinstance(max_frames, int) or max_frames < 2):
        raise InvalidOptionError(f"max_frames = {max_frames!r} must be an integer >= 2 or None")
    from planner.path import screw_path

    model = robot.full_model
    data = model.createData()
    visual = _visual_model(robot)
    indices = _frame_indices(len(plan.path), max_frames)
    configs = [robot.full_configuration(plan.path[i]) for i in indices]

    # Joint placements oMi (world frame) for every frame.
    joints_used = sorted({g.parentJoint for g in visual.geometryObjects})
    placements = np.empty((len(configs), len(joints_used), 4, 4))
    base_id = frame_id(model, robot.base)
    oMbase = None
    for k, q in enumerate(configs):
        pin.forwardKinematics(model, data, q)
        for j, jid in enumerate(joints_used):
            placements[k, j] = data.oMi[jid].homogeneous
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
    screw_world = np.einsum("ij,kjl->kil", oMbase, screw_path(plan.poses[0], plan.goal, screw_samples))
    commands.append(_line_command(f"{_ROOT}/tip_path", tip_world[:, :3, 3], PATH_COLOR))
    commands.append(_line_command(f"{_ROOT}/screw_path", screw_world[:, :3, 3], SCREW_COLOR))
    for name, T in (("start", tip_world[0]), ("goal", goal_world), ("tip", tip_world[indices[0]])):
        commands.append(_triad_command(f"{_ROOT}/{name}", triad_scale * (0.6 if name == "tip" else 1.0)))
        commands.append(_set_transform(f"{_ROOT}/{name}", T))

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

    # Animation: the moving joint nodes and the tip triad, one key per frame.
    if len(indices) > 1:
        anims = []
        tracks_of: list[tuple[str, np.ndarray]] = [(node_of[joints_used[j]], placements[:, j]) for j in moving]
        tracks_of.append((f"{_ROOT}/tip", tip_world[indices]))
        for path, Ts in tracks_of:
            pos = [{"time": k, "value": [round(float(v), 6) for v in T[:3, 3]]} for k, T in enumerate(Ts)]
            rot = [{"time": k, "value": [round(v, 7) for v in _quat_xyzw(T[:3, :3])]} for k, T in enumerate(Ts)]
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
                "options": {"play": bool(autoplay), "repetitions": 1},
            }
        )
    return Scene(
        commands=commands,
        meshes=meshes,
        frames=len(indices),
        fps=float(fps),
        mesh_uses=int(mesh_uses),
        camera=(position.tolist(), target.tolist()),
    )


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
#planner-error {{ color: #b00; white-space: pre-wrap; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="planner-info">
<b>{title}</b><br>
<span class="k">status</span> {status} &middot; <span class="k">iterations</span> {iterations}
&middot; <span class="k">final error</span> {pos_err:.3g} m, &phi; {rot_err:.3g}<br>
<span class="path">&mdash;</span> planned tip path &nbsp; <span class="screw">&mdash;</span> ideal screw path
&nbsp; triads: start, goal, tip (x red, y green, z blue)<br>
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
                                      duration: %(duration)s, loadSeconds: null};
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
    state.ready = true;
  }
  main().catch(fail);
})();
"""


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
        autoplay: start playing when the page has loaded.
        title: page title; default names the robot, status and iterations.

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
    scene = scene_commands(plan, robot, fps=fps, max_frames=max_frames, autoplay=autoplay)
    viewer_js = (dist / "main.min.js").read_text(encoding="utf-8")
    if "</script" in viewer_js.lower():  # pragma: no cover - meshcat's bundle has none
        raise ReplayError("meshcat's main.min.js contains '</script' and cannot be inlined")
    encoded = _encode_meshes(scene.meshes, compress)
    meshes_json = _json_for_script(encoded)
    title = title or (
        f"{getattr(robot, 'name', 'robot')}: {plan.status} in {plan.iterations} iterations ({plan.mode} mode)"
    )
    import html as _html

    page = _PAGE.format(
        title=_html.escape(title),
        path_color=PATH_COLOR,
        screw_color=SCREW_COLOR,
        status=_html.escape(plan.status),
        iterations=plan.iterations,
        pos_err=plan.position_error,
        rot_err=plan.rotation_error,
        viewer_js=viewer_js,
        meshes_json=meshes_json,
        commands_json=_json_for_script(scene.commands),
        loader_js=_LOADER_JS
        % {
            "frames": scene.frames,
            "fps": json.dumps(scene.fps),
            "duration": json.dumps(scene.duration),
            "camera": json.dumps(scene.camera),
        },
    )
    atomic_write(target, lambda f: f.write(page.encode("utf-8")), what="replay page", make_parents=True)
    size = target.stat().st_size
    mesh_bytes = sum(len(m.get("data", "")) for m in encoded.values())
    logger.info(
        "wrote %s: %.1f MB (%d frames, %d distinct meshes for %d uses, %.1f MB of meshes) in %.1f s",
        target,
        size / 1e6,
        scene.frames,
        len(scene.meshes),
        scene.mesh_uses,
        mesh_bytes / 1e6,
        time.perf_counter() - started,
    )
    return ReplayFile(
        path=target,
        size_bytes=size,
        frames=scene.frames,
        mesh_bytes=mesh_bytes,
        meshes=len(scene.meshes),
        mesh_uses=scene.mesh_uses,
        duration=scene.duration,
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

    def display(self, plan: Plan, robot: Any, *, fps: float = 30.0, max_frames: int | None = 3000) -> Scene:
        """Replace the scene with a replay of ``plan`` on ``robot``; returns the scene sent."""
        scene = scene_commands(plan, robot, fps=fps, max_frames=max_frames)
        for cmd in scene.commands:
            self.send(cmd, scene.meshes)
        return scene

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

    Raises:
        MissingExtraError: meshcat is not installed.
        ReplayError: the server cannot be started or does not answer.
    """
    _check_inputs(plan, robot, fps)
    own = viewer is None
    viewer = viewer or LiveViewer(port=port, log_path=log_path)
    try:
        viewer.display(plan, robot, fps=fps, max_frames=max_frames)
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
