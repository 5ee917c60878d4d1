"""Reading goals and writing plans: ``.json``, ``.csv`` and ``.npz`` files, written atomically.

Every writer builds the file in a temporary file in the target's folder and moves it into
place with :func:`os.replace`, so a failure (a value that cannot be serialised, a full disk,
an interrupt) never leaves a half-written plan, nor the temporary file, and an existing file
of the same name is left untouched.

File formats (all carry the same information; quaternions are ``(w, x, y, z)``, real part
first; lengths in metres, angles in radians):

``.json``
    One object: ``"format": "sclerp-planner/plan"``, ``"version": 1``, ``"robot"`` (the
    :func:`robot_spec` of the robot, or ``null``), every :class:`~planner.result.Plan` field
    by name (``path`` (m+1, n), ``poses`` (m+1, 4, 4), ``goal`` (4, 4), ``position_errors``,
    ``rotation_errors``, ``status``, ``message``, ...) and, for readers' convenience only,
    ``converged``, ``iterations``, ``position_error`` and ``rotation_error`` (ignored on
    load). JSON has no NaN or infinity: in the numeric fields they are written as the
    strings ``"NaN"``, ``"Infinity"`` and ``"-Infinity"`` (what Python's ``float()`` and
    JavaScript's ``Number()`` read back). In the free-form dicts ``options`` and ``extra``
    a non-finite float is written as ``{"__float__": "NaN"}`` and a numpy array as
    ``{"__ndarray__": nested lists, "dtype": "float64"}``, so that strings stay strings and
    arrays come back as arrays. Tuples come back as lists.

``.npz``
    Float arrays ``path``, ``poses``, ``goal``, ``position_errors``, ``rotation_errors``, and
    two 0-d unicode arrays of JSON text: ``meta`` (the other Plan fields, encoded as in the
    json file) and ``robot`` (the robot spec or ``null``). Readable with
    ``np.load(path, allow_pickle=False)``.

``.csv``
    Comment lines first, each ``# key: <json>``: ``# format: "sclerp-planner/plan"``,
    ``# version: 1``, ``# robot: {...}``, ``# plan: {...}`` (every Plan field except the
    per-step arrays, as in the json file, including the goal) and ``# rows: N`` (the number
    of step rows, so that a file cut at a row boundary is detected). Then a header row and one row
    per step: ``step``, the n joint values, the tip pose ``x, y, z, qw, qx, qy, qz``, then
    ``position_error`` and ``rotation_error``. Numbers are written with ``repr`` (exact round
    trip; ``nan``/``inf`` for non-finite values). :func:`load_plan` rebuilds the poses from
    the position and quaternion columns (exact to rounding, ~1e-16).

Scene (optional, all formats): a plan saved with ``scene=`` also records the
:class:`planner.Scene` it was planned in, as the scene file's JSON document
(``{"obstacles": [...]}``, poses as 4x4 matrices, mesh paths relative to the plan file's
folder when below it): the json file's ``"scene"`` entry, the npz file's ``scene`` entry
(JSON text), the csv file's ``# scene: {...}`` line. :func:`load_plan_scene` reads it back
(equal obstacle by obstacle); a file without one gives None.

Reading is bounded: only regular files are read (a FIFO or a device such as ``/dev/zero``
is refused at once, never waited on), at most :data:`GOAL_FILE_MAX_BYTES` for a goal file
and :data:`PLAN_FILE_MAX_BYTES` for a plan file (an npz's unpacked size included), and a
loaded plan is checked: finite path and poses, at least one step, unit quaternions, fields
of the right types. :func:`verify_plan` (done by ``planner replay``) also checks that the
recorded poses are FK of the path on the robot the file records.

Temporary files are named ``.NAME.PID.XXXXXXXX.tmp``. They are removed on any error, on
Ctrl-C and on SIGTERM during the write; after a SIGKILL, the next write of the same file
removes those whose process is gone.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import math
import os
import re
import signal
import stat
import tempfile
import threading
import zipfile
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
import numpy.typing as npt

from planner import dualquat
from planner.errors import InvalidPoseError, PlanFileError, shorten
from planner.result import STATUSES, Plan

logger = logging.getLogger(__name__)

__all__ = [
    "PLAN_FORMATS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "GOAL_TOLERANCE",
    "check_plan_path",
    "save_plan",
    "load_plan",
    "load_plan_scene",
    "robot_spec",
    "robot_from_spec",
    "parse_goal",
    "load_goal",
    "verify_plan",
    "atomic_write",
    "GOAL_FILE_MAX_BYTES",
    "PLAN_FILE_MAX_BYTES",
    "POSE_MATCH_TOLERANCE",
    "load_waypoints",
]

#: File suffixes :func:`save_plan` and :func:`load_plan` understand.
PLAN_FORMATS: tuple[str, ...] = (".json", ".csv", ".npz")
#: The ``format`` tag every plan file carries.
FORMAT_NAME = "sclerp-planner/plan"
#: Version of the file layout.
FORMAT_VERSION = 1
#: How far a typed goal may be from a rigid transform and still be accepted (then projected
#: onto SE(3)): 1e-3 lets through a matrix or quaternion typed with 4 decimals, as printed in
#: the report (0.7071 for √2/2), and rejects anything visibly wrong.
GOAL_TOLERANCE = 1e-3
#: Largest goal file read, bytes (64 MiB: a saved json plan of ~100k steps is a goal file too).
GOAL_FILE_MAX_BYTES = 64 * 2**20
#: Largest plan file read, bytes (1 GiB; for an npz, also the bound on its unpacked size).
PLAN_FILE_MAX_BYTES = 2**30
#: How far (m, and rad for the rotation) a recorded pose may be from FK of its path row in
#: :func:`verify_plan`: far above round-off and a csv's quaternion encoding (~1e-15), far
#: below any real difference of robot.
POSE_MATCH_TOLERANCE = 1e-6

_SPEC_KEYS = ("example", "urdf", "tip", "base", "joints", "locked", "package_dirs")
_CSV_POSE_COLUMNS = ("x", "y", "z", "qw", "qx", "qy", "qz")
_CSV_ERROR_COLUMNS = ("position_error", "rotation_error")
_ARRAY_FIELDS = ("path", "poses", "goal", "position_errors", "rotation_errors")
_NONFINITE_NAMES = {"nan": "NaN", "inf": "Infinity", "-inf": "-Infinity"}
_NONFINITE_VALUES = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


# ---------------------------------------------------------------------------------------------
# robots
# ---------------------------------------------------------------------------------------------
def robot_spec(robot: Any) -> dict[str, Any]:
    """Describe how to rebuild ``robot``, as a JSON-friendly dict.

    Args:
        robot: a :class:`~planner.robot.Robot`.

    Returns:
        ``{"example": name or None, "urdf": absolute path or None, "tip": ..., "base": ...,
        "joints": [...], "locked": {name: value (rad or m)}, "package_dirs": [...]}``.
        ``example`` is set (and ``urdf`` None) when the robot's URDF is the installed
        example-robot-data file of that name, so the spec works on another machine.
    """
    from planner.robot import example_names, example_urdf_path

    example = None
    name = getattr(robot, "name", None)
    urdf_path = Path(robot.urdf_path)
    if name in example_names():
        with contextlib.suppress(Exception):
            if example_urdf_path(name)[0] == urdf_path.resolve():
                example = name
    return {
        "example": example,
        "urdf": None if example else str(urdf_path.resolve()),
        "tip": robot.tip,
        "base": robot.base,
        "joints": list(robot.joint_names),
        "locked": {k: float(v) for k, v in robot.locked.items()},
        "package_dirs": [] if example else [str(p) for p in robot.package_dirs],
    }


def robot_from_spec(spec: Mapping[str, Any]) -> Any:
    """Rebuild the robot a :func:`robot_spec` dict describes.

    Args:
        spec: as returned by :func:`robot_spec` (or read from a plan file).

    Returns:
        The :class:`~planner.robot.Robot`.

    Raises:
        PlanFileError: if ``spec`` is not such a dict (unknown keys, neither ``example`` nor
            ``urdf``, wrong types).
        RobotError: if the robot cannot be built (unknown example, missing URDF or frame).
    """
    from planner.robot import Robot

    if not isinstance(spec, Mapping):
        raise PlanFileError(f"robot spec must be a dict with keys {', '.join(_SPEC_KEYS)}; got {spec!r}")
    unknown = sorted(set(spec) - set(_SPEC_KEYS))
    if unknown:
        raise PlanFileError(f"robot spec has unknown keys {unknown}; valid keys are: {', '.join(_SPEC_KEYS)}")
    example, urdf = spec.get("example"), spec.get("urdf")
    if not example and not urdf:
        raise PlanFileError(f"robot spec names neither an example robot nor a URDF file: {dict(spec)!r}")
    joints = spec.get("joints")
    locked = spec.get("locked") or None
    if joints is not None and (not isinstance(joints, Sequence) or isinstance(joints, str)):
        raise PlanFileError(f"robot spec 'joints' must be a list of joint names; got {joints!r}")
    if locked is not None and not isinstance(locked, Mapping):
        raise PlanFileError(f"robot spec 'locked' must be a dict of joint values; got {locked!r}")
    if example:
        return Robot.from_example(
            str(example), tip=spec.get("tip"), base=spec.get("base"), joints=joints, locked=locked
        )
    if not spec.get("tip"):
        raise PlanFileError(f"robot spec for URDF {urdf!r} has no 'tip' frame")
    return Robot.from_urdf(
        urdf,
        tip=spec["tip"],
        base=spec.get("base"),
        joints=joints,
        package_dirs=spec.get("package_dirs") or None,
        locked=locked,
    )


# ---------------------------------------------------------------------------------------------
# goals
# ---------------------------------------------------------------------------------------------
def parse_goal(values: npt.ArrayLike, tol: float = GOAL_TOLERANCE) -> np.ndarray:
    """Turn 7 or 16 numbers into a goal pose.

    Accepted forms:
        * 7 numbers ``x, y, z, qw, qx, qy, qz``: position [m] and unit quaternion, real part
          first. A quaternion whose norm is within ``tol`` of 1 is normalised; otherwise it
          is rejected.
        * 16 numbers, a row-major 4x4 homogeneous matrix (or a (4, 4) array). It is checked
          with :func:`planner.dualquat.check_transform` at tolerance ``tol`` and its rotation
          block is then replaced by the nearest rotation matrix (polar decomposition by SVD),
          so a matrix typed with 4 decimals is accepted and made exactly rigid.

    Args:
        values: the numbers, any array-like of 7 or 16 elements (or shape (4, 4)).
        tol: accepted deviation from a rigid transform (quaternion norm, ‖RᵀR − I‖).

    Returns:
        The goal ``oMgoal``, shape (4, 4), in the robot's base frame.

    Raises:
        InvalidPoseError: wrong count, non-numeric, NaN or infinite values, a quaternion far
            from unit norm, or a matrix that is not a rigid transform.
    """
    expected = "expected 7 (x, y, z, qw, qx, qy, qz) or 16 (row-major 4x4)"
    try:
        raw = np.asarray(values)
    except (TypeError, ValueError, RecursionError) as err:  # ragged or absurdly nested lists
        raise InvalidPoseError(f"goal {shorten(values)} is not a list of numbers; {expected}") from err
    if raw.dtype.kind == "c":  # (numpy would warn and drop the imaginary part)
        raise InvalidPoseError(f"goal {shorten(values)} has complex numbers; {expected}")
    try:
        arr = raw.astype(float).reshape(-1)  # (numbers, or texts of numbers)
    except (TypeError, ValueError) as err:
        raise InvalidPoseError(f"goal {shorten(values)} is not a list of numbers; {expected}") from err
    if arr.size not in (7, 16):
        raise InvalidPoseError(
            f"goal has {arr.size} numbers {shorten(arr)}; expected 7 (x, y, z, qw, qx, qy, qz) "
            "or 16 (a row-major 4x4 matrix)"
        )
    if not np.all(np.isfinite(arr)):
        raise InvalidPoseError(f"goal has NaN or infinite values: {shorten(arr)}")
    if arr.size == 7:
        p, q = arr[:3], arr[3:]
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > tol:
            raise InvalidPoseError(
                f"goal quaternion (qw, qx, qy, qz) = {q.tolist()} has norm {norm:.6g}; expected a unit quaternion "
                f"(norm within {tol:g} of 1)"
            )
        T = np.eye(4)
        T[:3, :3] = dualquat.quat_to_matrix(q / norm)
        T[:3, 3] = p
    else:
        T = arr.reshape(4, 4)
        try:
            T = dualquat.check_transform(T, tol=tol)
        except InvalidPoseError as err:
            raise InvalidPoseError(f"goal {T.tolist()}: {err}") from err
        u, _, vt = np.linalg.svd(T[:3, :3])
        T[:3, :3] = u @ vt
        T[3] = (0.0, 0.0, 0.0, 1.0)
    return dualquat.check_transform(T)


def load_goal(path: str | os.PathLike) -> np.ndarray:
    """Read a goal pose from a file.

    The file is JSON (a list of 7 or 16 numbers, a 4x4 nested list, or an object whose
    ``"goal"`` entry is one of these, so a saved ``.json`` plan is a valid goal file), or
    plain text holding 7 or 16 numbers separated by commas and/or white space (``#``
    starts a comment).

    Args:
        path: the file.

    Returns:
        The goal, shape (4, 4), as :func:`parse_goal` makes it.

    Raises:
        PlanFileError: the file cannot be read or holds no goal.
        InvalidPoseError: the numbers are not a valid goal.
    """
    path = Path(path)
    data = read_bounded(path, GOAL_FILE_MAX_BYTES, "goal file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise PlanFileError(f"cannot read goal file {str(path)!r}: it is not UTF-8 text ({err})") from err
    if path.suffix.lower() == ".json" or text.lstrip().startswith(("[", "{")):
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as err:
            raise PlanFileError(f"goal file {str(path)!r} is not valid JSON: {err}") from err
        except RecursionError as err:
            raise PlanFileError(f"goal file {str(path)!r} nests brackets too deeply to be a goal") from err
        if isinstance(doc, dict):
            if "goal" not in doc:
                raise PlanFileError(f"goal file {str(path)!r} is a JSON object without a 'goal' entry")
            doc = doc["goal"]
        return parse_goal(_decode_numbers(doc))
    tokens = []
    for line in text.splitlines():
        tokens += line.split("#", 1)[0].replace(",", " ").split()
        if len(tokens) > 16:  # (no need to read a million numbers to know they are not a goal)
            raise InvalidPoseError(
                f"goal file {str(path)!r} holds more than 16 numbers; expected 7 (x, y, z, qw, qx, qy, qz) "
                "or 16 (a row-major 4x4 matrix)"
            )
    try:
        numbers = [float(t) for t in tokens]
    except ValueError as err:
        raise PlanFileError(f"goal file {str(path)!r} holds something other than numbers: {err}") from err
    return parse_goal(numbers)


def read_bounded(path: str | os.PathLike, limit: int, what: str = "file") -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes, or PlanFileError.

    The file is opened without blocking (``O_NONBLOCK``: a FIFO with no writer does not
    wait), then refused unless it is a regular file (FIFOs, devices such as ``/dev/zero``,
    sockets and folders are not read) or if it is larger than ``limit``; at most
    ``limit + 1`` bytes are ever read, so a file that grows meanwhile is caught too.

    Args:
        path: the file.
        limit: the largest size accepted, bytes.
        what: what the file is, for messages ("goal file", "plan file").

    Returns:
        The contents.
    """
    name = str(path)
    try:
        fd = os.open(name, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    except OSError as err:
        raise PlanFileError(f"cannot read {what} {name!r}: {err.strerror or err}") from err
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = _file_kind(info.st_mode)
            raise PlanFileError(f"cannot read {what} {name!r}: it is {kind}, not a regular file")
        if info.st_size > limit:
            raise PlanFileError(f"{what} {name!r} is {info.st_size} bytes; the limit is {limit} bytes")
        chunks, size = [], 0
        while size <= limit:  # bounded: at most limit + 1 bytes
            chunk = os.read(fd, min(1 << 20, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > limit:
            raise PlanFileError(f"{what} {name!r} grew past the limit of {limit} bytes while being read")
        return b"".join(chunks)
    except OSError as err:
        raise PlanFileError(f"cannot read {what} {name!r}: {err.strerror or err}") from err
    finally:
        os.close(fd)


def _file_kind(mode: int) -> str:
    """'a FIFO', 'a character device', ... for a file mode."""
    for test, kind in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return kind
    return "not a regular file"


# ---------------------------------------------------------------------------------------------
# saving
# ---------------------------------------------------------------------------------------------
def check_plan_path(path: str | os.PathLike) -> str:
    """Return the format (``".json"``, ``".csv"`` or ``".npz"``) of a plan file name.

    Raises:
        PlanFileError: if the suffix is none of :data:`PLAN_FORMATS`.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in PLAN_FORMATS:
        raise PlanFileError(
            f"plan file {str(path)!r} has suffix {suffix or '(none)'!r}; valid suffixes are: {', '.join(PLAN_FORMATS)}"
        )
    return suffix


def save_plan(plan: Plan, path: str | os.PathLike, robot: Any = None, scene: Any = None) -> Path:
    """Write a plan to ``path``, in the format its suffix names, atomically.

    Args:
        plan: the plan.
        path: ``.json``, ``.csv`` or ``.npz`` file (see the module docstring for the layouts).
        robot: the robot the plan is for; its :func:`robot_spec` is stored so that
            ``planner replay`` can rebuild it. Either a Robot or a spec dict; None stores none.
        scene: the :class:`planner.Scene` the plan was made in, recorded for
            :func:`load_plan_scene` (``planner replay`` draws it); None records none.

    Returns:
        The path written.

    Raises:
        PlanFileError: unknown suffix, a value in ``options``/``extra`` that cannot be
            serialised, or an OS error while writing. Nothing is left behind on failure.
    """
    path = Path(path)
    fmt = check_plan_path(path)
    spec = None if robot is None else (dict(robot) if isinstance(robot, Mapping) else robot_spec(robot))
    meta = _plan_meta(plan)
    if spec is not None:
        spec = _encode_free(spec, "robot spec")
    scene_doc = _scene_doc(scene, path)
    arrays = {name: np.asarray(getattr(plan, name), dtype=float) for name in _ARRAY_FIELDS}
    _check_shapes(f"cannot save plan to {str(path)!r}", arrays, len(plan.joint_names))
    if fmt == ".json":
        doc: dict[str, Any] = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "robot": spec}
        doc.update(
            {
                "converged": plan.converged,
                "iterations": plan.iterations,
                "position_error": _encode_numbers(plan.position_error),
                "rotation_error": _encode_numbers(plan.rotation_error),
            }
        )
        doc.update(meta)
        doc.update({name: _encode_numbers(arr) for name, arr in arrays.items()})
        if scene_doc is not None:
            doc["scene"] = scene_doc
        data = _dump_json(doc).encode("utf-8")
        atomic_write(path, lambda f: f.write(data))
    elif fmt == ".npz":
        meta_text = _json_line(meta)
        robot_text = _json_line(spec)
        extra = {} if scene_doc is None else {"scene": np.array(_json_line(scene_doc))}

        def write_npz(f: IO[bytes]) -> None:
            np.savez_compressed(
                f,
                format=np.array(FORMAT_NAME),
                version=np.array(FORMAT_VERSION),
                meta=np.array(meta_text),
                robot=np.array(robot_text),
                **extra,
                **arrays,
            )

        atomic_write(path, write_npz)
    else:
        data = _csv_text(plan, arrays, meta, spec, scene_doc).encode("utf-8")
        atomic_write(path, lambda f: f.write(data))
    logger.info("wrote plan (%d steps, status %s) to %s", plan.iterations, plan.status, path)
    return path


def _scene_doc(scene: Any, path: Path) -> dict[str, Any] | None:
    """The JSON document of ``scene`` for a plan file at ``path`` (mesh paths relative to its folder)."""
    if scene is None:
        return None
    from planner.scene import Scene

    if not isinstance(scene, Scene):
        raise PlanFileError(
            f"cannot save plan to {str(path)!r}: scene is a {type(scene).__name__}, not a planner.Scene"
        )
    return scene.to_dict(base_dir=path.resolve().parent)


def _plan_meta(plan: Plan) -> dict[str, Any]:
    """Every Plan field that is not a per-step array, JSON-encoded, plus the goal."""
    return {
        "status": plan.status,
        "message": plan.message,
        "mode": plan.mode,
        "joint_names": list(plan.joint_names),
        "elapsed": _encode_numbers(float(plan.elapsed)),
        "path_deviation": _encode_numbers(float(plan.path_deviation)),
        "progress": _encode_numbers(float(plan.progress)),
        "blocked_joints": list(plan.blocked_joints),
        "best_index": int(plan.best_index),
        "collision_checked": bool(plan.collision_checked),
        "min_clearance": _encode_numbers(float(plan.min_clearance)),
        "closest_pair": list(plan.closest_pair),
        "options": _encode_free(plan.options, "plan options"),
        "extra": _encode_free(plan.extra, "plan extra"),
    }


def atomic_write(
    path: str | os.PathLike, write: Callable[[IO[bytes]], Any], what: str = "plan file", make_parents: bool = False
) -> None:
    """Write through ``write(file)`` into a temp file beside ``path``, then rename it onto ``path``.

    The temp file, ``.NAME.PID.XXXXXXXX.tmp``, is fsynced, gets the mode a new file would get
    (0o666 minus the umask, or the replaced file's mode), and is removed on any failure, on
    Ctrl-C and on SIGTERM (while the write runs in the main thread with SIGTERM's default
    action, SIGTERM raises ``SystemExit(143)`` so that the cleanup runs), so ``path`` is
    either the old file or the complete new one. A SIGKILL cannot be caught: temp files of
    ``path`` left by processes that are gone are removed by the next write of ``path``. OS
    errors become :class:`PlanFileError` naming ``what``.

    Args:
        path: the file to write.
        write: called with the open binary temp file.
        what: what the file is, for error messages ("plan file", "replay page", "plot").
        make_parents: create missing parent folders first.
    """
    path = Path(path)
    directory = path.parent
    if path.is_dir():
        raise PlanFileError(f"cannot write {what} {str(path)!r}: it is a folder")
    with _sigterm_as_exit():
        try:
            if make_parents:
                directory.mkdir(parents=True, exist_ok=True)
            remove_stale_temps(path)
            fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=directory)
        except FileNotFoundError as err:
            raise PlanFileError(f"cannot write {what} {str(path)!r}: folder {str(directory)!r} does not exist") from err
        except OSError as err:
            raise PlanFileError(f"cannot write {what} {str(path)!r}: {err}") from err
        tmp = Path(tmp_name)
        try:
            with os.fdopen(fd, "wb") as f:
                write(f)
                f.flush()
                os.fsync(f.fileno())
            os.chmod(tmp, _file_mode(path))
            os.replace(tmp, path)
        except BaseException as err:
            with contextlib.suppress(OSError):
                tmp.unlink()
            if isinstance(err, OSError):
                raise PlanFileError(f"cannot write {what} {str(path)!r}: {err}") from err
            raise


@contextlib.contextmanager
def _sigterm_as_exit() -> Iterator[None]:
    """While inside, SIGTERM raises ``SystemExit(143)`` if its action was the default one (main thread only).

    The default action ends the process at once, leaving the temp file; the exception lets
    ``atomic_write`` remove it, then ends the process as SIGTERM would have (exit 128 + 15).
    A handler someone else installed (the ``planner`` command has its own) is left alone.
    """
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) != signal.SIG_DFL:
        yield
        return

    def terminate(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signal.SIGTERM)

    signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def remove_stale_temps(path: str | os.PathLike, prefix: str | None = None) -> list[Path]:
    """Remove the temp files ``.NAME.PID.*.tmp`` of ``path`` whose process PID has ended.

    Only on POSIX, where ``os.kill(pid, 0)`` asks whether a process exists without touching
    it. A temp file of a live process (another writer right now) is left alone.

    Args:
        path: the target file whose temp files are looked for (beside it).
        prefix: the name part before the PID (default ``"." + path.name``).

    Returns:
        The files removed.
    """
    if os.name != "posix":
        return []
    path = Path(path)
    head = prefix if prefix is not None else f".{path.name}"
    pattern = re.compile(re.escape(head) + r"\.(\d+)\.[^/]*\.tmp")
    removed = []
    try:
        candidates = [entry for entry in os.scandir(path.parent) if entry.name.startswith(head)]
    except OSError:
        return []
    for entry in candidates:
        match = pattern.fullmatch(entry.name)
        if match and not process_alive(int(match.group(1))):
            with contextlib.suppress(OSError):
                os.unlink(entry.path)
                removed.append(Path(entry.path))
    if removed:
        logger.info("removed %d stale temp file(s) of %s", len(removed), path)
    return removed


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` runs (POSIX; another user's counts as running, a zombie does not).

    A zombie has exited but is not reaped yet (in a container whose init does not reap,
    it may stay so): on Linux its ``/proc/PID/stat`` state is ``Z``.
    """
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True
    try:
        stat_line = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True  # (no /proc: assume it runs)
    return stat_line.rpartition(")")[2].split()[:1] != ["Z"]


def _file_mode(path: Path) -> int:
    """Mode for the new file: the existing file's, else 0o666 minus the umask."""
    with contextlib.suppress(OSError):
        return path.stat().st_mode & 0o7777
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


def _dump_json(doc: Mapping[str, Any]) -> str:
    """JSON text with one top-level entry per line and one row per line for 2-D+ arrays."""
    lines = []
    for key, value in doc.items():
        if isinstance(value, list) and value and isinstance(value[0], list):
            rows = ",\n    ".join(_json_line(row) for row in value)
            text = f"[\n    {rows}\n  ]"
        else:
            text = _json_line(value)
        lines.append(f"  {json.dumps(key)}: {text}")
    return "{\n" + ",\n".join(lines) + "\n}\n"


def _json_line(value: Any) -> str:
    try:
        return json.dumps(value, allow_nan=False, ensure_ascii=False, separators=(", ", ": "))
    except (TypeError, ValueError) as err:  # pragma: no cover - the encoders catch these first
        raise PlanFileError(f"cannot encode plan as JSON: {err}") from err


def _csv_text(
    plan: Plan, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any], spec: Any, scene_doc: Any = None
) -> str:
    path, poses = arrays["path"], arrays["poses"]
    header = dict(meta)
    header["goal"] = _encode_numbers(arrays["goal"])
    out = io.StringIO()
    out.write(f"# format: {_json_line(FORMAT_NAME)}\n")
    out.write(f"# version: {FORMAT_VERSION}\n")
    out.write(f"# robot: {_json_line(spec)}\n")
    if scene_doc is not None:
        out.write(f"# scene: {_json_line(scene_doc)}\n")
    out.write(f"# plan: {_json_line(header)}\n")
    out.write(f"# rows: {len(path)}\n")
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["step", *plan.joint_names, *_CSV_POSE_COLUMNS, *_CSV_ERROR_COLUMNS])
    for k, (q, T) in enumerate(zip(path, poses, strict=True)):
        quat = dualquat.quat_from_matrix(T[:3, :3]) if np.all(np.isfinite(T)) else np.full(4, np.nan)
        row = [*q, *T[:3, 3], *quat, arrays["position_errors"][k], arrays["rotation_errors"][k]]
        writer.writerow([k, *(repr(float(v)) for v in row)])
    return out.getvalue()


# ---------------------------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------------------------
def load_plan(path: str | os.PathLike, robot: Any = None) -> tuple[Plan, dict[str, Any] | None]:
    """Read a plan written by :func:`save_plan`.

    Args:
        path: a ``.json``, ``.csv`` or ``.npz`` plan file.
        robot: optional; the robot the plan is for. If given, :func:`verify_plan` checks that
            the recorded poses are its FK of the path.

    Returns:
        A pair ``(plan, robot_spec)``: the :class:`~planner.result.Plan` (json and npz give
        back every field; csv rebuilds the poses from the position and quaternion columns),
        and the :func:`robot_spec` dict the file records (rebuild the robot with
        :func:`robot_from_spec`), or None when it records none.

    Raises:
        PlanFileError: unknown suffix, unreadable or non-regular file, a file larger than
            :data:`PLAN_FILE_MAX_BYTES`, a file that is not a plan or is cut short (a csv's
            row count), non-finite path or poses, fields of the wrong type, or (with
            ``robot``) poses that are not the robot's FK of the path.
    """
    path = Path(path)
    fmt = check_plan_path(path)
    try:
        if fmt == ".json":
            plan, spec = _load_json(path)
        elif fmt == ".npz":
            plan, spec = _load_npz(path)
        else:
            plan, spec = _load_csv(path)
    except PlanFileError:
        raise
    except KeyError as err:
        raise PlanFileError(f"plan file {str(path)!r} has no field {err.args[0]!r}: it is incomplete") from err
    except (zipfile.BadZipFile, EOFError) as err:
        raise PlanFileError(f"cannot read plan file {str(path)!r}: not an npz (zip) file ({err})") from err
    except RecursionError as err:
        raise PlanFileError(f"cannot read plan file {str(path)!r}: it nests brackets too deeply") from err
    except (OSError, ValueError, TypeError, IndexError, AttributeError, zlib.error) as err:
        if fmt == ".npz" and "pickled" in str(err):
            raise PlanFileError(f"cannot read plan file {str(path)!r}: not an npz file written by planner") from err
        raise PlanFileError(f"cannot read plan file {str(path)!r}: {type(err).__name__}: {shorten(str(err))}") from err
    if robot is not None:
        verify_plan(plan, robot, where=f"plan file {str(path)!r}")
    return plan, spec


def verify_plan(plan: Plan, robot: Any, tolerance: float = POSE_MATCH_TOLERANCE, where: str = "the plan") -> None:
    """Check that ``plan`` is a plan for ``robot``: its joints, and its poses equal to FK(path).

    A plan file records the robot by name or URDF path; if that file changed (another robot,
    an edited URDF) the recorded errors and status would describe another motion. Every
    row is recomputed: FK(path[k]) against poses[k].

    Args:
        plan: the plan (e.g. from :func:`load_plan`).
        robot: the kinematics (``joint_names`` and ``fk``).
        tolerance: the largest position difference (m) and rotation angle (rad) accepted.
        where: what the plan is, for the message.

    Raises:
        PlanFileError: the joint names differ, or a row's pose is farther than ``tolerance``
            from FK of its configuration (the message names the worst row and the distance).
    """
    if tuple(plan.joint_names) != tuple(robot.joint_names):
        raise PlanFileError(
            f"{where} is for joints {shorten(list(plan.joint_names))}, not the robot's "
            f"{shorten(list(robot.joint_names))}"
        )
    worst, worst_at, worst_p, worst_r = -1.0, 0, 0.0, 0.0
    for k, (q, recorded) in enumerate(zip(plan.path, plan.poses)):
        T = robot.fk(q)
        dp = float(np.linalg.norm(T[:3, 3] - recorded[:3, 3]))
        cos = 0.5 * (float(np.trace(T[:3, :3].T @ recorded[:3, :3])) - 1.0)
        dr = math.acos(max(-1.0, min(1.0, cos)))  # (acos resolves ~1e-8 rad: ample against 1e-6)
        if max(dp, dr) > worst:
            worst, worst_at, worst_p, worst_r = max(dp, dr), k, dp, dr
    if worst > tolerance:
        raise PlanFileError(
            f"{where} does not match its robot: at step {worst_at} the recorded tip pose is {worst_p:.4g} m and "
            f"{worst_r:.4g} rad from FK of the recorded joints (tolerance {tolerance:g}); was it planned for "
            "another robot, or has the URDF changed?"
        )


def _check_format(path: Path, fmt: Any, version: Any) -> None:
    if fmt != FORMAT_NAME:
        raise PlanFileError(f"{str(path)!r} is not a plan file (format {shorten(fmt)}; expected {FORMAT_NAME!r})")
    if version != FORMAT_VERSION:
        raise PlanFileError(
            f"plan file {str(path)!r} has version {shorten(version)}; this planner reads version {FORMAT_VERSION}"
        )


def _load_json(path: Path) -> tuple[Plan, dict[str, Any] | None]:
    doc = json.loads(read_bounded(path, PLAN_FILE_MAX_BYTES, "plan file").decode("utf-8"))
    if not isinstance(doc, dict):
        raise PlanFileError(f"{str(path)!r} is not a plan file (a JSON {type(doc).__name__}, not an object)")
    _check_format(path, doc.get("format"), doc.get("version"))
    arrays = {name: _decode_numbers(doc[name]) for name in _ARRAY_FIELDS}
    return _make_plan(path, arrays, doc), _decode_spec(path, doc.get("robot"))


def _read_npz(path: Path) -> bytes:
    """The bytes of an npz plan file, refusing one that unpacks past the size limit."""
    data = read_bounded(path, PLAN_FILE_MAX_BYTES, "plan file")
    with zipfile.ZipFile(io.BytesIO(data)) as archive:  # refuse a zip that unpacks past the limit
        unpacked = sum(info.file_size for info in archive.infolist())
    if unpacked > PLAN_FILE_MAX_BYTES:
        raise PlanFileError(
            f"plan file {str(path)!r} unpacks to {unpacked} bytes; the limit is {PLAN_FILE_MAX_BYTES} bytes"
        )
    return data


def _load_npz(path: Path) -> tuple[Plan, dict[str, Any] | None]:
    data = _read_npz(path)
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        files = set(npz.files)
        if "format" not in files:
            raise PlanFileError(
                f"{str(path)!r} is not a plan file (no 'format' entry; it has {shorten(sorted(files))})"
            )
        _check_format(path, str(npz["format"].item()), int(npz["version"].item()))
        arrays = {name: np.array(npz[name], dtype=float) for name in _ARRAY_FIELDS}
        meta = json.loads(str(npz["meta"].item()))
        spec = json.loads(str(npz["robot"].item()))
    if not isinstance(meta, dict):
        raise PlanFileError(f"plan file {str(path)!r}: its 'meta' entry is not a JSON object")
    return _make_plan(path, arrays, meta), _decode_spec(path, spec)


def _load_csv(path: Path) -> tuple[Plan, dict[str, Any] | None]:
    text = read_bounded(path, PLAN_FILE_MAX_BYTES, "plan file").decode("utf-8")
    header: dict[str, Any] = {}
    body = []
    for line in text.splitlines():
        if line.startswith("#"):
            key, sep, value = line[1:].partition(":")
            if sep:
                header[key.strip()] = json.loads(value)
        elif line.strip():
            body.append(line)
    _check_format(path, header.get("format"), header.get("version"))
    meta = header.get("plan")
    if not isinstance(meta, dict):
        raise PlanFileError(f"plan file {str(path)!r} has no '# plan:' header line with a JSON object")
    names = meta.get("joint_names")
    if not isinstance(names, list):
        raise PlanFileError(f"plan file {str(path)!r}: 'joint_names' is not a list of joint names")
    n = len(names)
    rows = list(csv.reader(body))
    if not rows:
        raise PlanFileError(f"plan file {str(path)!r} has no column header row")
    count = header.get("rows")
    if not isinstance(count, int) or isinstance(count, bool):
        raise PlanFileError(f"plan file {str(path)!r} has no '# rows: N' line (the number of step rows)")
    if len(rows) - 1 != count:
        raise PlanFileError(
            f"plan file {str(path)!r} has {len(rows) - 1} step rows but records {count}: it is cut short or damaged"
        )
    if not text.endswith("\n"):
        raise PlanFileError(f"plan file {str(path)!r} does not end with a newline: its last row is cut short")
    expected = 1 + n + len(_CSV_POSE_COLUMNS) + len(_CSV_ERROR_COLUMNS)
    values = []
    for k, row in enumerate(rows[1:]):
        if len(row) != expected:
            raise PlanFileError(f"plan file {str(path)!r}: row {k} has {len(row)} columns; expected {expected}")
        values.append([float(v) for v in row[1:]])
    table = np.array(values, dtype=float).reshape(len(values), expected - 1)
    quats = table[:, n + 3 : n + 7]
    norms = np.linalg.norm(quats, axis=1)
    bad = np.flatnonzero(~(np.abs(norms - 1.0) <= 1e-9))  # (NaN rows too)
    if len(bad):
        raise PlanFileError(
            f"plan file {str(path)!r}: row {int(bad[0])} has a quaternion of norm {norms[bad[0]]:.12g}, "
            "not a unit quaternion (a damaged or edited row)"
        )
    poses = np.tile(np.eye(4), (len(table), 1, 1))
    for k, row in enumerate(table):
        poses[k, :3, 3] = row[n : n + 3]
        poses[k, :3, :3] = dualquat.quat_to_matrix(row[n + 3 : n + 7])
    arrays = {
        "path": table[:, :n],
        "poses": poses,
        "goal": _decode_numbers(meta["goal"]),
        "position_errors": table[:, n + 7],
        "rotation_errors": table[:, n + 8],
    }
    return _make_plan(path, arrays, meta), _decode_spec(path, header.get("robot"))


def load_plan_scene(path: str | os.PathLike) -> Any:
    """The :class:`planner.Scene` a plan file records (saved with ``save_plan(..., scene=)``), or None.

    Mesh paths resolve against the plan file's folder.

    Raises:
        PlanFileError: the file cannot be read or is not a plan file (as :func:`load_plan`).
        SceneError: the recorded scene is invalid (e.g. a mesh file that is no longer there).
    """
    path = Path(path)
    fmt = check_plan_path(path)
    try:
        if fmt == ".json":
            doc = json.loads(read_bounded(path, PLAN_FILE_MAX_BYTES, "plan file").decode("utf-8"))
            if not isinstance(doc, dict):
                raise PlanFileError(f"{str(path)!r} is not a plan file (a JSON {type(doc).__name__}, not an object)")
            _check_format(path, doc.get("format"), doc.get("version"))
            scene_doc = doc.get("scene")
        elif fmt == ".npz":
            with np.load(io.BytesIO(_read_npz(path)), allow_pickle=False) as npz:
                if "format" not in npz.files:
                    raise PlanFileError(f"{str(path)!r} is not a plan file (no 'format' entry)")
                _check_format(path, str(npz["format"].item()), int(npz["version"].item()))
                scene_doc = json.loads(str(npz["scene"].item())) if "scene" in npz.files else None
        else:
            header: dict[str, Any] = {}
            for line in read_bounded(path, PLAN_FILE_MAX_BYTES, "plan file").decode("utf-8").splitlines():
                if not line.startswith("#"):
                    break
                key, sep, value = line[1:].partition(":")
                if sep and key.strip() in ("format", "version", "scene"):
                    header[key.strip()] = json.loads(value)
            _check_format(path, header.get("format"), header.get("version"))
            scene_doc = header.get("scene")
    except PlanFileError:
        raise
    except (zipfile.BadZipFile, EOFError) as err:
        raise PlanFileError(f"cannot read plan file {str(path)!r}: not an npz (zip) file ({err})") from err
    except (OSError, ValueError, TypeError, KeyError, zlib.error, RecursionError) as err:
        raise PlanFileError(f"cannot read plan file {str(path)!r}: {type(err).__name__}: {shorten(str(err))}") from err
    if scene_doc is None:
        return None
    from planner.scene import Scene

    return Scene.from_dict(scene_doc, base_dir=path.resolve().parent, source=f"the scene of plan file {str(path)!r}")


def _decode_spec(path: Path, spec: Any) -> dict[str, Any] | None:
    """The robot record of a plan file: a dict or None."""
    spec = _decode_free(spec)
    if spec is not None and not isinstance(spec, dict):
        raise PlanFileError(f"plan file {str(path)!r}: its robot record is {shorten(spec)}, not an object or null")
    return spec


def _check_shapes(where: str, a: Mapping[str, np.ndarray], n: int) -> None:
    """Check the per-step arrays agree: path (m+1, n), poses (m+1, 4, 4), errors (m+1,), goal (4, 4)."""
    m1 = len(a["path"]) if a["path"].ndim else 0
    shapes = {
        "path": (m1, n),
        "poses": (m1, 4, 4),
        "goal": (4, 4),
        "position_errors": (m1,),
        "rotation_errors": (m1,),
    }
    for name, shape in shapes.items():
        if a[name].shape != shape:
            raise PlanFileError(
                f"{where}: {name} has shape {a[name].shape}; expected {shape} (path is {a['path'].shape})"
            )


#: Plan fields of a file and the type each must have (after decoding).
_META_TYPES: dict[str, type | tuple[type, ...]] = {
    "status": str,
    "message": str,
    "mode": str,
    "joint_names": list,
    "blocked_joints": list,
    "best_index": int,
    "collision_checked": bool,
    "closest_pair": list,
    "options": dict,
    "extra": dict,
}


def _make_plan(path: Path, arrays: Mapping[str, Any], meta: Mapping[str, Any]) -> Plan:
    where = f"plan file {str(path)!r}"
    for name, kind in _META_TYPES.items():
        if name in meta and (not isinstance(meta[name], kind) or (isinstance(meta[name], bool) and kind is not bool)):
            raise PlanFileError(f"{where}: {name!r} is {shorten(meta[name])}; expected a {_type_name(kind)}")
    if not all(isinstance(j, str) for j in meta["joint_names"]):
        raise PlanFileError(f"{where}: 'joint_names' must be a list of strings; got {shorten(meta['joint_names'])}")
    if meta["status"] not in STATUSES:
        raise PlanFileError(f"{where}: status {shorten(meta['status'])} is not one of {', '.join(STATUSES)}")
    a = {name: np.array(value, dtype=float) for name, value in arrays.items()}
    if a["path"].size == 0:
        raise PlanFileError(f"{where} has no steps (an empty path): a plan has at least its start configuration")
    _check_shapes(where, a, len(meta["joint_names"]))
    for name in ("path", "poses", "goal"):
        bad = np.argwhere(~np.isfinite(a[name]))
        if len(bad):
            at = "" if name == "goal" else f" at step {int(bad[0][0])}"
            raise PlanFileError(f"{where}: {name} has a NaN or infinite value{at}; a plan's {name} is finite")
    return Plan(
        path=a["path"],
        poses=a["poses"],
        goal=a["goal"],
        position_errors=a["position_errors"],
        rotation_errors=a["rotation_errors"],
        status=meta["status"],
        message=meta["message"],
        joint_names=tuple(meta["joint_names"]),
        mode=meta["mode"],
        options=_decode_free(meta.get("options", {})),
        elapsed=float(_decode_numbers(meta["elapsed"])),
        path_deviation=float(_decode_numbers(meta.get("path_deviation", "NaN"))),
        progress=float(_decode_numbers(meta.get("progress", "NaN"))),
        blocked_joints=tuple(meta.get("blocked_joints", ())),
        best_index=int(meta.get("best_index", -1)),
        collision_checked=bool(meta.get("collision_checked", False)),
        min_clearance=float(_decode_numbers(meta.get("min_clearance", "NaN"))),
        closest_pair=tuple(str(name) for name in meta.get("closest_pair", ())),
        extra=_decode_free(meta.get("extra", {})),
    )


def _type_name(kind: type | tuple[type, ...]) -> str:
    names = {str: "string", list: "list", int: "whole number", dict: "object (dict)", bool: "true or false"}
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join(names.get(k, k.__name__) for k in kinds)


# ---------------------------------------------------------------------------------------------
# JSON encoding of numbers and free-form values
# ---------------------------------------------------------------------------------------------
def _encode_numbers(value: Any) -> Any:
    """Numbers (scalar or array) → JSON-ready nested lists, non-finite floats as strings."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        x = float(arr)
        return x if math.isfinite(x) else _NONFINITE_NAMES[repr(x)]
    if np.all(np.isfinite(arr)):
        return arr.tolist()
    return [_encode_numbers(v) for v in arr]


def _decode_numbers(value: Any) -> Any:
    """Inverse of :func:`_encode_numbers` (strings ``"NaN"``, ``"Infinity"``, ``"-Infinity"``)."""
    if isinstance(value, list):
        return [_decode_numbers(v) for v in value]
    if isinstance(value, str):
        if value not in _NONFINITE_VALUES:
            raise PlanFileError(f"expected a number; got the string {value!r}")
        return _NONFINITE_VALUES[value]
    return value


def _encode_free(value: Any, where: str) -> Any:
    """Encode a free-form value (``options``, ``extra``) for JSON, tagging arrays and non-finite floats."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        x = float(value)
        return x if math.isfinite(x) else {"__float__": _NONFINITE_NAMES[repr(x)]}
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf":
            raise PlanFileError(f"cannot save {where}: numpy array of dtype {value.dtype} (only numbers are stored)")
        if value.dtype.kind == "f":
            data = _encode_numbers(value)
        else:
            data = value.tolist()
        return {"__ndarray__": data, "dtype": str(value.dtype)}
    if isinstance(value, Mapping):
        out = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise PlanFileError(f"cannot save {where}: key {key!r} is not a string")
            out[key] = _encode_free(item, f"{where}[{key!r}]")
        return out
    if isinstance(value, (list, tuple)):
        return [_encode_free(item, f"{where}[{i}]") for i, item in enumerate(value)]
    raise PlanFileError(
        f"cannot save {where}: a {type(value).__name__} is not serialisable "
        "(plan files store numbers, strings, booleans, None, lists, dicts and numpy arrays)"
    )


def _decode_free(value: Any) -> Any:
    """Inverse of :func:`_encode_free`."""
    if isinstance(value, list):
        return [_decode_free(v) for v in value]
    if isinstance(value, dict):
        if set(value) == {"__float__"}:
            return _NONFINITE_VALUES[value["__float__"]]
        if set(value) == {"__ndarray__", "dtype"}:
            data = value["__ndarray__"]
            dtype = np.dtype(value["dtype"])
            return np.array(_decode_numbers(data) if dtype.kind == "f" else data, dtype=dtype)
        return {k: _decode_free(v) for k, v in value.items()}
    return value


# ---------------------------------------------------------------------------------------------
# task waypoints (issue 10)
# ---------------------------------------------------------------------------------------------
def load_waypoints(path: str | os.PathLike) -> list[np.ndarray]:
    """Read a task's waypoints from a file, in order.

    The file is JSON (a list of poses, each 7 or 16 numbers or a 4x4 nested list, or an object
    whose ``"waypoints"`` entry is such a list; a plan saved from a task has it under
    ``extra.task.waypoints``), or plain text with one pose a line: 7 numbers (x, y, z, qw, qx,
    qy, qz; m, quaternion real part first) or 16 (a row-major 4x4), separated by commas and/or
    white space; ``#`` starts a comment, blank lines are skipped.

    Args:
        path: the file.

    Returns:
        The waypoints, each (4, 4), as :func:`parse_goal` makes them.

    Raises:
        PlanFileError: the file cannot be read, holds no pose, or a line is not numbers (the
            message names the line).
        InvalidPoseError: a pose is not a rigid transform (the message names it).
    """
    path = Path(path)
    where = f"waypoints file {str(path)!r}"
    try:  # (a FIFO or a device is refused, not read)
        text = read_bounded(path, GOAL_FILE_MAX_BYTES, "waypoints file").decode("utf-8")
    except UnicodeDecodeError as err:
        raise PlanFileError(f"cannot read {where}: {err}") from err
    items: list[Any] = []
    labels: list[str] = []
    if path.suffix.lower() == ".json" or text.lstrip().startswith(("[", "{")):
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as err:
            raise PlanFileError(f"{where} is not valid JSON: {err}") from err
        if isinstance(doc, dict):
            task = (doc.get("extra") or {}).get("task") if isinstance(doc.get("extra"), dict) else None
            found = doc.get("waypoints", task.get("waypoints") if isinstance(task, dict) else None)
            if found is None:
                raise PlanFileError(f"{where} is a JSON object without a 'waypoints' entry")
            doc = _decode_free(found)
        if isinstance(doc, np.ndarray):
            doc = doc.tolist()
        if not isinstance(doc, list):
            raise PlanFileError(f"{where}: expected a list of poses; got a JSON {type(doc).__name__}")
        items, labels = doc, [f"pose {k}" for k in range(len(doc))]
    else:
        for number, line in enumerate(text.splitlines(), start=1):
            words = line.split("#", 1)[0].replace(",", " ").split()
            if not words:
                continue
            try:
                items.append([float(w) for w in words])
            except ValueError as err:
                raise PlanFileError(f"{where}, line {number}: not a list of numbers ({err})") from err
            labels.append(f"line {number}")
    if not items:
        raise PlanFileError(f"{where} holds no pose")
    out = []
    for label, item in zip(labels, items, strict=True):
        try:
            out.append(parse_goal(_decode_numbers(item)))
        except InvalidPoseError as err:
            raise InvalidPoseError(f"{where}, {label}: {err}") from err
    return out
