"""Trajectory files: CSV, ROS 2 ``trajectory_msgs/JointTrajectory`` as JSON, and rosbag2 (MCAP, SQLite).

Every file is written atomically (:func:`planner.io.atomic_write`): a failure leaves the old
file, or none. Units: s, rad (m), rad/s (m/s), rad/s² (m/s²).

``.csv``
    Comment lines first, each ``# key: <json>``: ``# format: "sclerp-planner/trajectory"``,
    ``# version: 1``, ``# limits: {...}`` (the :class:`~planner.limits.JointLimits` record,
    or null) and ``# check: {...}`` (the verification's numbers, or null). Then a header row
    ``time, pos_<joint>..., vel_<joint>..., acc_<joint>...`` and one row per sample, numbers
    written with ``repr`` (exact round trip). ``pandas.read_csv(path, comment="#")`` reads it.
``.json``
    The layout of a ROS 2 ``trajectory_msgs/msg/JointTrajectory`` message, as
    ``rosidl_runtime_py``'s message-to-dict conversion writes it::

        {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
         "joint_names": [...],
         "points": [{"positions": [...], "velocities": [...], "accelerations": [...],
                     "effort": [], "time_from_start": {"sec": 1, "nanosec": 250000000}}, ...]}

    (a zero stamp means "start now" to a joint trajectory controller). Times are rounded to
    the nanosecond. Nothing else is stored, so that ROS tools read it as a message.
``.mcap``, ``.db3``
    A rosbag2 storage file with one ``trajectory_msgs/msg/JointTrajectory`` message (the same
    fields) on ``topic`` (default ``/joint_trajectory_controller/joint_trajectory``), written
    with the pure-Python ``rosbags`` package (the ``[ros]`` extra) and readable with its
    ``rosbags.rosbag2.Reader`` or ``ros2 bag``.

:func:`load_trajectory` reads the ``.csv`` and ``.json`` files back; their trajectories have
samples only (:meth:`~planner.trajectory.Trajectory.sample` interpolates them).
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import shutil
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

from planner.errors import MissingExtraError, PlanFileError
from planner.io import atomic_write
from planner.limits import JointLimits
from planner.trajectory import Trajectory

logger = logging.getLogger(__name__)

__all__ = [
    "TRAJECTORY_FORMATS",
    "DEFAULT_TOPIC",
    "check_trajectory_path",
    "save_trajectory",
    "load_trajectory",
    "joint_trajectory_dict",
]

#: Suffixes :func:`save_trajectory` writes.
TRAJECTORY_FORMATS = (".csv", ".json", ".mcap", ".db3")
#: Suffixes :func:`load_trajectory` reads.
READABLE_FORMATS = (".csv", ".json")
#: Topic of the rosbag2 message (the command topic of ros2_control's joint trajectory controller).
DEFAULT_TOPIC = "/joint_trajectory_controller/joint_trajectory"
FORMAT_NAME = "sclerp-planner/trajectory"
FORMAT_VERSION = 1
_ROS_HINT = "pip install 'sclerp-planner[ros]'"
_MSGTYPE = "trajectory_msgs/msg/JointTrajectory"


def check_trajectory_path(path: str | os.PathLike, readable: bool = False) -> str:
    """The suffix of ``path`` if it is a trajectory format (one :func:`load_trajectory` reads, if ``readable``).

    Raises:
        PlanFileError: another suffix.
    """
    suffix = Path(path).suffix.lower()
    formats = READABLE_FORMATS if readable else TRAJECTORY_FORMATS
    if suffix not in formats:
        verb = "read" if readable else "written"
        raise PlanFileError(f"trajectory file {str(path)!r}: a trajectory is {verb} as {', '.join(formats)}")
    return suffix


# ---------------------------------------------------------------------------------- writing


def _split_time(t: float) -> tuple[int, int]:
    """(sec, nanosec) of a time, rounded to the nanosecond (builtin_interfaces/Duration)."""
    total = int(round(float(t) * 1e9))
    return total // 1_000_000_000, total % 1_000_000_000


def joint_trajectory_dict(traj: Trajectory) -> dict[str, Any]:
    """The trajectory as a ROS 2 ``trajectory_msgs/msg/JointTrajectory`` dict (see the module docstring)."""
    points = []
    for t, q, qd, qdd in zip(traj.times, traj.positions, traj.velocities, traj.accelerations, strict=True):
        sec, nanosec = _split_time(t)
        points.append(
            {
                "positions": [float(v) for v in q],
                "velocities": [float(v) for v in qd],
                "accelerations": [float(v) for v in qdd],
                "effort": [],
                "time_from_start": {"sec": sec, "nanosec": nanosec},
            }
        )
    return {
        "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
        "joint_names": list(traj.joint_names),
        "points": points,
    }


def _check_record(traj: Trajectory) -> dict[str, Any] | None:
    c = traj.check
    if c is None:
        return None

    def num(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    return {
        "passed": bool(c.passed),
        "rate_hz": c.rate_hz,
        "peak_velocity_ratio": num(c.peak_velocity_ratio),
        "peak_acceleration_ratio": num(c.peak_acceleration_ratio),
        "tip_deviation_m": num(c.tip_deviation),
        "tip_tolerance_m": num(c.tip_tolerance),
        "message": c.message,
    }


def _csv_bytes(traj: Trajectory) -> bytes:
    out = io.StringIO()
    out.write(f"# format: {json.dumps(FORMAT_NAME)}\n")
    out.write(f"# version: {FORMAT_VERSION}\n")
    out.write(f"# limits: {json.dumps(traj.limits.as_dict() if traj.limits else None, ensure_ascii=False)}\n")
    out.write(f"# check: {json.dumps(_check_record(traj), ensure_ascii=False)}\n")
    writer = csv.writer(out, lineterminator="\n")
    names = traj.joint_names
    writer.writerow(["time", *(f"pos_{n}" for n in names), *(f"vel_{n}" for n in names), *(f"acc_{n}" for n in names)])
    table = np.column_stack([traj.times, traj.positions, traj.velocities, traj.accelerations])
    for row in table:
        writer.writerow([repr(float(v)) for v in row])
    return out.getvalue().encode("utf-8")


def _rosbag_bytes(traj: Trajectory, suffix: str, topic: str) -> bytes:
    """A one-message rosbag2 storage file (.mcap or .db3), built in a scratch folder, as bytes."""
    try:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError as err:
        raise MissingExtraError(f"writing {suffix} files needs the rosbags package: {_ROS_HINT}") from err
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    points = []
    for t, q, qd, qdd in zip(traj.times, traj.positions, traj.velocities, traj.accelerations, strict=True):
        sec, nanosec = _split_time(t)
        points.append(
            types["trajectory_msgs/msg/JointTrajectoryPoint"](
                positions=np.asarray(q, dtype=np.float64),
                velocities=np.asarray(qd, dtype=np.float64),
                accelerations=np.asarray(qdd, dtype=np.float64),
                effort=np.zeros(0, dtype=np.float64),
                time_from_start=types["builtin_interfaces/msg/Duration"](sec=sec, nanosec=nanosec),
            )
        )
    header = types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="")
    message = types[_MSGTYPE](header=header, joint_names=list(traj.joint_names), points=points)
    plugin = StoragePlugin.MCAP if suffix == ".mcap" else StoragePlugin.SQLITE3
    scratch = Path(tempfile.mkdtemp(prefix="planner-rosbag-"))
    try:
        bag = scratch / "trajectory"
        with Writer(bag, version=9, storage_plugin=plugin) as writer:
            connection = writer.add_connection(topic, _MSGTYPE, typestore=store)
            writer.write(connection, time.time_ns(), store.serialize_cdr(message, _MSGTYPE))
        files = sorted(bag.glob(f"*{suffix}"))
        if len(files) != 1:  # pragma: no cover - rosbags writes one storage file per bag
            raise PlanFileError(f"rosbags wrote {[f.name for f in bag.iterdir()]}; expected one {suffix} file")
        return files[0].read_bytes()
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def save_trajectory(traj: Trajectory, path: str | os.PathLike, *, topic: str = DEFAULT_TOPIC) -> Path:
    """Write ``traj`` to ``path`` in the format its suffix names, atomically.

    Args:
        traj: the trajectory (its samples are written; :meth:`Trajectory.resample` first to
            change their rate).
        path: a ``.csv``, ``.json``, ``.mcap`` or ``.db3`` file (see the module docstring).
        topic: the rosbag2 topic (``.mcap``, ``.db3``).

    Returns:
        The path written.

    Raises:
        PlanFileError: unknown suffix or an OS error while writing (nothing is left behind).
        MissingExtraError: ``.mcap``/``.db3`` without the ``rosbags`` package (the ``[ros]`` extra).
    """
    path = Path(path)
    suffix = check_trajectory_path(path)
    if not all(np.all(np.isfinite(a)) for a in (traj.times, traj.positions, traj.velocities, traj.accelerations)):
        raise PlanFileError(f"cannot write trajectory {str(path)!r}: it has NaN or infinite values")
    if suffix == ".csv":
        data = _csv_bytes(traj)
    elif suffix == ".json":
        data = (json.dumps(joint_trajectory_dict(traj), indent=1, allow_nan=False) + "\n").encode("utf-8")
    else:
        data = _rosbag_bytes(traj, suffix, topic)

    def write(f: IO[bytes]) -> None:
        f.write(data)

    atomic_write(path, write, what="trajectory file")
    logger.info("wrote trajectory (%d samples, %.3f s) to %s", len(traj.times), traj.duration, path)
    return path


# ---------------------------------------------------------------------------------- reading


def load_trajectory(path: str | os.PathLike) -> Trajectory:
    """Read a ``.csv`` or ``.json`` trajectory written by :func:`save_trajectory` (or a ROS JointTrajectory JSON).

    Returns:
        A :class:`~planner.trajectory.Trajectory` with the file's samples (``limits`` from a
        CSV file's record; None for JSON); its ``sample`` interpolates them (quintic Hermite).

    Raises:
        PlanFileError: unknown suffix, unreadable file, or a file that is not such a trajectory
            (the message says what is missing or malformed, and where).
    """
    path = Path(path)
    suffix = check_trajectory_path(path, readable=True)
    from planner.io import PLAN_FILE_MAX_BYTES, read_bounded

    try:  # (a FIFO or a device is refused, not read; at most 1 GiB)
        text = read_bounded(path, PLAN_FILE_MAX_BYTES, "trajectory file").decode("utf-8")
    except UnicodeDecodeError as err:
        raise PlanFileError(f"cannot read trajectory file {str(path)!r}: {err}") from err
    where = f"trajectory file {str(path)!r}"
    times, q, qd, qdd, names, limits = _parse_csv(text, where) if suffix == ".csv" else _parse_json(text, where)
    _check_samples(times, q, qd, qdd, names, where)
    return Trajectory(times=times, positions=q, velocities=qd, accelerations=qdd, joint_names=names, limits=limits)


def _parse_csv(text: str, where: str) -> tuple[Any, ...]:
    header: dict[str, Any] = {}
    body = []
    for number, line in enumerate(text.splitlines(), start=1):
        if line.startswith("#"):
            key, sep, value = line[1:].partition(":")
            if sep:
                try:
                    header[key.strip()] = json.loads(value)
                except json.JSONDecodeError as err:
                    raise PlanFileError(
                        f"{where}, line {number}: the '# {key.strip()}:' record is not JSON ({err})"
                    ) from err
        elif line.strip():
            body.append(line)
    if header.get("format") != FORMAT_NAME:
        raise PlanFileError(f"{where} is not a trajectory CSV (no '# format: \"{FORMAT_NAME}\"' line)")
    if header.get("version") != FORMAT_VERSION:
        raise PlanFileError(f"{where} has version {header.get('version')!r}; this planner reads {FORMAT_VERSION}")
    rows = list(csv.reader(body))
    if not rows:
        raise PlanFileError(f"{where} has no column header row")
    columns = rows[0]
    if not columns or columns[0] != "time" or (len(columns) - 1) % 3:
        raise PlanFileError(f"{where}: columns must be time, pos_<joint>..., vel_<joint>..., acc_<joint>...")
    n = (len(columns) - 1) // 3
    names = tuple(c[4:] for c in columns[1 : n + 1])
    expected = [f"{kind}_{name}" for kind in ("pos", "vel", "acc") for name in names]
    if columns[1:] != expected or not all(c.startswith("pos_") for c in columns[1 : n + 1]):
        raise PlanFileError(f"{where}: columns {columns[1:]} are not pos_, vel_, acc_ of the same joints")
    values = []
    for k, row in enumerate(rows[1:]):
        if len(row) != len(columns):
            raise PlanFileError(f"{where}: sample {k} has {len(row)} values; expected {len(columns)}")
        try:
            values.append([float(v) for v in row])
        except ValueError as err:
            raise PlanFileError(f"{where}: sample {k} has a value that is not a number ({err})") from err
    if not values:
        raise PlanFileError(f"{where} has no samples")
    table = np.array(values, dtype=float)
    record = header.get("limits")
    limits = JointLimits.from_dict(record) if isinstance(record, Mapping) else None
    if limits is not None and limits.joint_names != names:
        raise PlanFileError(f"{where}: the limits record names joints {list(limits.joint_names)}, the columns {names}")
    return table[:, 0], table[:, 1 : n + 1], table[:, n + 1 : 2 * n + 1], table[:, 2 * n + 1 :], names, limits


def _parse_json(text: str, where: str) -> tuple[Any, ...]:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        raise PlanFileError(f"{where} is not JSON: {err}") from err
    if not isinstance(doc, Mapping) or "joint_names" not in doc or "points" not in doc:
        raise PlanFileError(f"{where} is not a JointTrajectory (an object with 'joint_names' and 'points')")
    names = doc["joint_names"]
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise PlanFileError(f"{where}: 'joint_names' must be a non-empty list of names; got {names!r}")
    points = doc["points"]
    if not isinstance(points, list) or not points:
        raise PlanFileError(f"{where}: 'points' must be a non-empty list")
    n = len(names)
    times, rows = [], {key: [] for key in ("positions", "velocities", "accelerations")}
    for k, point in enumerate(points):
        if not isinstance(point, Mapping):
            raise PlanFileError(f"{where}: point {k} is not an object")
        for key, store in rows.items():
            values = point.get(key)
            if not isinstance(values, list) or len(values) != n:
                got = "nothing" if values is None else f"{len(values) if isinstance(values, list) else values!r}"
                raise PlanFileError(
                    f"{where}: point {k} has {got} for {key!r}; expected {n} numbers (a planner trajectory has "
                    "positions, velocities and accelerations)"
                )
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
                raise PlanFileError(f"{where}: point {k} {key!r} has a value that is not a number: {values!r}")
            store.append(values)
        stamp = point.get("time_from_start")
        if not isinstance(stamp, Mapping) or not all(isinstance(stamp.get(f), int) for f in ("sec", "nanosec")):
            raise PlanFileError(
                f"{where}: point {k} needs 'time_from_start': {{'sec': int, 'nanosec': int}}; got {stamp!r}"
            )
        if not 0 <= stamp["nanosec"] < 1_000_000_000:
            raise PlanFileError(f"{where}: point {k} has nanosec = {stamp['nanosec']}; expected 0 to 999999999")
        times.append(stamp["sec"] + stamp["nanosec"] * 1e-9)
    arrays = [np.array(rows[key], dtype=float) for key in ("positions", "velocities", "accelerations")]
    return np.array(times, dtype=float), *arrays, tuple(names), None


def _check_samples(times: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, names: Any, where: str) -> None:
    if not all(np.all(np.isfinite(a)) for a in (times, q, qd, qdd)):
        raise PlanFileError(f"{where} has NaN or infinite values")
    if abs(times[0]) > 1e-9:
        raise PlanFileError(f"{where}: the first sample is at {times[0]} s; expected 0")
    if len(times) > 1 and np.any(np.diff(times) <= 0):
        k = int(np.argmax(np.diff(times) <= 0))
        raise PlanFileError(f"{where}: sample times must increase; sample {k + 1} ({times[k + 1]} s) is not after {k}")
    if len(set(names)) != len(names):
        raise PlanFileError(f"{where}: joint names repeat: {list(names)}")
