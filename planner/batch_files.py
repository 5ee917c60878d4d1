"""Files of a batch: cases files in, a resumable results folder out (and back in).

Cases files (:func:`read_cases`), by suffix; numbers in rad or m, poses in the robot's base
frame, quaternions ``(w, x, y, z)``, real part first:

``.csv``
    A header row, then one case per row. Lines starting with ``#`` are comments. The columns
    are ``id`` (optional; default: the case's position, from 0), and either ``q0`` and
    ``goal``, each a cell of numbers separated by spaces and/or commas (quote the cell when it
    has commas: ``"0.1, 0.2"``; brackets are allowed), or one number per cell:
    ``q0_0 … q0_{n-1}`` and ``goal_0 … goal_6`` (x, y, z, qw, qx, qy, qz) or ``goal_0 …
    goal_15`` (a row-major 4x4). Other columns are ignored, so a batch's own ``results.csv``
    is a valid cases file. A quoted cell may not span lines.
``.jsonl``
    One JSON object per line: ``{"id": "a1", "q0": [n numbers], "goal": [7 or 16 numbers] or
    a 4x4 nested list}``; ``id`` optional; blank lines are skipped.
``.npz``
    Arrays ``q0`` (k, n), ``goal`` (k, 4, 4), (k, 7) or (k, 16), and optionally ``id`` (k,)
    (strings or whole numbers); read with ``allow_pickle=False``.

A bad row (not numbers, a wrong count of goal numbers, a line that is not JSON, a repeated id)
becomes a case with an error: the batch records it and plans the rest. A file that cannot be
read at all (missing, not UTF-8, no ``q0``/``goal`` columns, a bad npz) raises
:class:`~planner.errors.PlanFileError`.

A results folder (:class:`BatchWriter`, :func:`load_batch`)::

    DIR/manifest.json      robot spec, options, cases fingerprint, columns (written first, atomically)
    DIR/results.csv        one row per finished case (see COLUMNS), appended as cases finish
    DIR/results.parquet    the same table, rewritten when a run ends (when pyarrow is importable)
    DIR/paths/part-NNNNNN.npz   joint paths of a group of finished cases (with keep_paths):
                           ``index`` (k,) and ``case_<index>`` (m+1, n) per case
    DIR/.lock              held (flock) by the process writing the folder: a second one is refused

Crash safety: a part file is written to a temporary name, fsynced and renamed into place
*before* the rows that name it are appended to ``results.csv``; each row group is written with
one ``write`` and flushed to the operating system at once (so a SIGKILL loses nothing written),
and fsynced at least every :data:`FSYNC_SECONDS` and at the end (against power loss). A row
torn by a kill is the file's last line, without its newline: readers ignore it and a resume
cuts it off. Part files no row names (written just before a kill) are deleted on resume, so
no case is stored twice. A kill loses at most the cases in flight: those on the workers and
those buffered for the next part file (at most ``part_size`` cases or ``flush_seconds`` s).
``results.csv`` is the authoritative table; ``results.parquet`` is a copy made at the end.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import logging
import math
import os
import re
import time
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import IO, Any

import numpy as np

import planner
from planner import io as pio
from planner.batch import BatchSummary, Case, CaseResult, Tally, goal_matrix
from planner.errors import BatchError, PlanFileError, PlannerError
from planner.result import Plan

logger = logging.getLogger(__name__)

__all__ = [
    "CASE_FORMATS",
    "COLUMNS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "BatchResults",
    "BatchWriter",
    "batch_manifest",
    "cases_fingerprint",
    "load_batch",
    "read_cases",
    "table_columns",
]

#: Suffixes of the cases files :func:`read_cases` reads.
CASE_FORMATS: tuple[str, ...] = (".csv", ".jsonl", ".npz")
#: The ``format`` tag of a results folder's manifest.
FORMAT_NAME = "sclerp-planner/batch"
#: Version of the results folder layout.
FORMAT_VERSION = 1
#: Longest time between two fsyncs of ``results.csv`` while a batch runs, s.
FSYNC_SECONDS = 1.0

#: Columns of the results table and their kinds ("int" never missing, "int?" may be missing).
#: ``index``: the case's position in the batch; ``iterations`` … ``elapsed`` as in the Plan (m,
#: eq. 9, s); ``left_path_at``: the path index where the plan left the screw path to reconfigure
#: (missing when it did not); ``q0``: the start (n numbers); ``goal``: 16 numbers (row-major 4x4);
#: ``paths_file``: the part file holding the joint path ("" when not kept); ``error``: what the
#: case raised; ``message``: the plan's message.
COLUMNS: tuple[tuple[str, str], ...] = (
    ("index", "int"),
    ("id", "str"),
    ("status", "str"),
    ("iterations", "int?"),
    ("position_error", "float"),
    ("rotation_error", "float"),
    ("path_deviation", "float"),
    ("progress", "float"),
    ("max_joint_step", "float"),
    ("elapsed", "float"),
    ("left_path_at", "int?"),
    ("min_clearance", "float"),
    ("duration", "float"),
    ("q0", "numbers"),
    ("goal", "numbers"),
    ("paths_file", "str"),
    ("error", "str"),
    ("message", "str"),
)
#: Columns written only when :class:`~planner.result.Plan` has the attribute.
OPTIONAL_COLUMNS = ("min_clearance", "duration")

_MANIFEST = "manifest.json"
_TABLE = "results.csv"
_PARQUET = "results.parquet"
_PATHS = "paths"
_LOCK = ".lock"
_PART_RE = re.compile(r"part-(\d{6})\.npz")
#: Manifest entries a resume must match.
_IDENTITY = ("format", "version", "robot", "options", "cases", "keep_paths", "columns")


# ---------------------------------------------------------------------------------------- cases files
def read_cases(path: str | os.PathLike) -> list[Case]:
    """Read a cases file (``.csv``, ``.jsonl`` or ``.npz``; formats in the module docstring).

    Args:
        path: the file.

    Returns:
        One :class:`~planner.batch.Case` per row; a bad row is a case with an ``error``.

    Raises:
        PlanFileError: unknown suffix, a file that cannot be read, a CSV without the ``q0``
            and ``goal`` columns, an npz without ``q0`` and ``goal`` arrays of matching shapes.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in CASE_FORMATS:
        raise PlanFileError(
            f"cases file {str(path)!r} has suffix {suffix or '(none)'!r}; expected one of {', '.join(CASE_FORMATS)}"
        )
    if suffix == ".npz":
        return _read_npz(path)
    try:  # (a FIFO or a device is refused, not read; at most 1 GiB)
        text = pio.read_bounded(path, pio.PLAN_FILE_MAX_BYTES, "cases file").decode("utf-8")
    except UnicodeDecodeError as err:
        raise PlanFileError(f"cannot read cases file {str(path)!r}: {err}") from err
    return _read_jsonl(path, text) if suffix == ".jsonl" else _read_csv(path, text)


def _numbers(value: Any, what: str) -> np.ndarray:
    """A cell or JSON value as a float array; text is numbers split by spaces and/or commas."""
    if isinstance(value, str):
        words = [w for w in re.split(r"[\s,]+", value.strip().strip("[]()")) if w]
        if not words:
            raise ValueError(f"{what} is empty")
        value = words
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{what} {value!r} is not numbers") from err
    if arr.size == 0:
        raise ValueError(f"{what} is empty")
    return arr


def _goal_numbers(value: Any) -> np.ndarray:
    arr = _numbers(value, "goal")
    if arr.shape != (4, 4) and arr.size not in (7, 16):
        raise ValueError(
            f"goal has {arr.size} numbers; expected 7 (x, y, z, qw, qx, qy, qz), 16 (row-major 4x4) or a 4x4 list"
        )
    return arr


def _case_from(where: str, case_id: Any, q0: Any, goal: Any) -> Case:
    """A case from raw values; a value that is not numbers makes it an error case naming ``where``."""
    try:
        return Case(case_id, _numbers(q0, "q0").reshape(-1), _goal_numbers(goal))
    except ValueError as err:
        return Case(case_id, None, None, error=f"{where}: {err}")


def _read_csv(path: Path, text: str) -> list[Case]:
    lines = [(k, line) for k, line in enumerate(text.splitlines(), 1) if line.strip() and not line.startswith("#")]
    if not lines:
        raise PlanFileError(f"cases file {str(path)!r} has no header row (columns id, q0, goal)")
    header = [h.strip() for h in next(csv.reader([lines[0][1]]))]
    spread = _spread_columns(header)
    if not ({"q0", "goal"} <= set(header) or spread is not None):
        raise PlanFileError(
            f"cases file {str(path)!r} has columns {header}; expected q0 and goal (and optionally id), "
            "or q0_0 ... q0_{n-1} and goal_0 ... goal_6 (or goal_15)"
        )
    position = {name: k for k, name in enumerate(header)}
    cases = []
    for index, (lineno, line) in enumerate(lines[1:]):
        where = f"line {lineno}"
        row = next(csv.reader([line]))
        case_id: Any = row[position["id"]].strip() if "id" in position and len(row) > position["id"] else index
        if len(row) != len(header):
            cases.append(Case(case_id, None, None, error=f"{where}: {len(row)} cells; the header has {len(header)}"))
            continue
        if spread is not None and not {"q0", "goal"} <= set(header):
            q0_cols, goal_cols = spread
            cases.append(_case_from(where, case_id, [row[c] for c in q0_cols], [row[c] for c in goal_cols]))
        else:
            cases.append(_case_from(where, case_id, row[position["q0"]], row[position["goal"]]))
    return cases


def _spread_columns(header: Sequence[str]) -> tuple[list[int], list[int]] | None:
    """Positions of ``q0_0 …`` and ``goal_0 …`` columns (in numeric order), or None when absent."""
    found: dict[str, dict[int, int]] = {"q0": {}, "goal": {}}
    for k, name in enumerate(header):
        m = re.fullmatch(r"(q0|goal)_(\d+)", name)
        if m:
            found[m.group(1)][int(m.group(2))] = k
    q0, goal = found["q0"], found["goal"]
    if not q0 or len(goal) not in (7, 16):
        return None
    if sorted(q0) != list(range(len(q0))) or sorted(goal) != list(range(len(goal))):
        return None
    return [q0[i] for i in range(len(q0))], [goal[i] for i in range(len(goal))]


def _read_jsonl(path: Path, text: str) -> list[Case]:
    cases = []
    index = 0
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        where = f"line {lineno}"
        try:
            row = json.loads(line)
        except json.JSONDecodeError as err:
            cases.append(Case(index, None, None, error=f"{where}: not JSON ({err})"))
        else:
            if not isinstance(row, dict):
                cases.append(Case(index, None, None, error=f"{where}: a JSON {type(row).__name__}, not an object"))
            else:
                case_id = row.get("id", index)
                missing = [k for k in ("q0", "goal") if k not in row]
                if missing:
                    cases.append(Case(case_id, None, None, error=f"{where}: no {' and no '.join(missing)}"))
                else:
                    cases.append(_case_from(where, case_id, row["q0"], row["goal"]))
        index += 1
    if not cases:
        raise PlanFileError(f"cases file {str(path)!r} holds no case (one JSON object per line)")
    return cases


def _read_npz(path: Path) -> list[Case]:
    try:
        with open(path, "rb") as f, np.load(f, allow_pickle=False) as npz:
            arrays = {name: np.array(npz[name]) for name in npz.files if name in ("id", "q0", "goal")}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise PlanFileError(f"cannot read cases file {str(path)!r}: {type(err).__name__}: {err}") from err
    q0, goal, ids = arrays.get("q0"), arrays.get("goal"), arrays.get("id")
    if q0 is None or goal is None:
        raise PlanFileError(f"cases file {str(path)!r} has arrays {sorted(arrays)}; expected q0 and goal (and id)")
    k = len(q0) if q0.ndim else -1
    ok_goal = goal.ndim == 3 and goal.shape[1:] == (4, 4) or goal.ndim == 2 and goal.shape[1] in (7, 16)
    if q0.ndim != 2 or not ok_goal or len(goal) != k or (ids is not None and ids.shape != (k,)):
        raise PlanFileError(
            f"cases file {str(path)!r}: q0 {q0.shape}, goal {goal.shape}, id {None if ids is None else ids.shape}; "
            "expected q0 (k, n), goal (k, 4, 4), (k, 7) or (k, 16), id (k,)"
        )
    if q0.dtype.kind not in "iuf" or goal.dtype.kind not in "iuf":
        raise PlanFileError(f"cases file {str(path)!r}: q0 and goal must be numbers ({q0.dtype}, {goal.dtype})")
    out_ids = list(range(k)) if ids is None else [v.item() for v in ids]
    return [Case(out_ids[i], q0[i].astype(float), goal[i].astype(float)) for i in range(k)]


def cases_fingerprint(path: str | os.PathLike) -> dict[str, Any]:
    """What identifies a cases file in a manifest: its SHA-256 and size (not its name)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return {"sha256": digest.hexdigest(), "bytes": Path(path).stat().st_size}


# ---------------------------------------------------------------------------------------- results folder
def table_columns() -> list[str]:
    """The results table's columns for the installed planner (the optional ones when Plan has them)."""
    plan_names = {f.name for f in fields(Plan)}
    return [name for name, _ in COLUMNS if name not in OPTIONAL_COLUMNS or name in plan_names or hasattr(Plan, name)]


def batch_manifest(
    robot: Any, options: Mapping[str, Any], cases: Mapping[str, Any], count: int, keep_paths: bool
) -> dict[str, Any]:
    """The manifest of a results folder.

    Args:
        robot: the robot (its :func:`planner.io.robot_spec` is recorded).
        options: the planning options passed to every case.
        cases: what identifies the cases, e.g. :func:`cases_fingerprint` of the file, or
            ``{"random": N, "seed": S, "margin": m, "stream": name}``.
        count: number of cases.
        keep_paths: whether joint paths are stored.
    """
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "planner_version": planner.__version__,
        "robot": pio.robot_spec(robot),
        "options": {name: _manifest_value(value, name) for name, value in sorted(options.items())},
        "cases": dict(cases),
        "count": int(count),
        "keep_paths": bool(keep_paths),
        "columns": table_columns(),
    }


def _manifest_value(value: Any, name: str) -> Any:
    """An option as JSON, for the manifest.

    Numbers, strings, lists, dicts and arrays as plan files store them; a dataclass (e.g. a scene)
    by its type and fields; anything else by its repr.
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields_ = {f.name: _manifest_value(getattr(value, f.name), f"{name}.{f.name}") for f in fields(value)}
        return {"__dataclass__": type(value).__qualname__, **fields_}
    try:
        return pio._encode_free(value, f"option {name}")
    except PlanFileError:
        text = repr(value)
        if " at 0x" in text:
            logger.warning(
                "option %s is recorded by a repr with an address (%s): a resume will not match it", name, text
            )
        return {"__repr__": text}


def _json_identity(value: Any) -> str:
    return json.dumps(value, sort_keys=True, allow_nan=False)


class BatchWriter:
    """Write a batch's results into a folder, resumably; use :meth:`open`, then :meth:`add`, :meth:`close`.

    Attributes:
        folder: the results folder.
        manifest: its manifest.
        done: indices of the cases already on disk when it was opened (resume).
    """

    def __init__(
        self,
        folder: Path,
        manifest: dict[str, Any],
        done: frozenset[int],
        part_number: int,
        part_size: int,
        flush_seconds: float,
    ) -> None:
        """Use :meth:`open`."""
        self.folder = folder
        self.manifest = manifest
        self.done = done
        self._columns = list(manifest["columns"])
        self._keep_paths = bool(manifest["keep_paths"])
        self._part_number = part_number
        self._part_size = part_size
        self._flush_seconds = flush_seconds
        self._rows: list[list[str]] = []
        self._paths: dict[int, np.ndarray] = {}
        self._last_flush = self._last_fsync = time.monotonic()
        self._file: IO[str] | None = open(folder / _TABLE, "a", encoding="utf-8", newline="")  # noqa: SIM115
        self._lock: IO[bytes] | None = None
        self.written = 0

    @classmethod
    def open(
        cls,
        folder: str | os.PathLike,
        manifest: dict[str, Any],
        resume: bool = False,
        part_size: int = 50,
        flush_seconds: float = 2.0,
    ) -> BatchWriter:
        """Start a results folder, or reopen one to finish it.

        Args:
            folder: the folder; created when missing. It must be empty or hold this batch.
            manifest: from :func:`batch_manifest`.
            resume: reopen a folder that holds the same batch (same robot, options, cases,
                keep_paths, columns) and skip its finished cases; with an empty folder, start.
            part_size: cases per paths part file.
            flush_seconds: longest time buffered cases wait for their part file, s.

        Raises:
            BatchError: the folder holds another batch, holds this one without ``resume``,
                or is not empty and holds no batch.
            PlanFileError: the folder cannot be created or written.
        """
        folder = Path(folder)
        if folder.exists() and not folder.is_dir():
            raise PlanFileError(f"results folder {str(folder)!r} is a file")
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise PlanFileError(f"cannot create results folder {str(folder)!r}: {err}") from err
        lock = _lock_folder(folder)
        try:
            writer = cls._start(folder, manifest, resume, part_size, flush_seconds)
        except BaseException:
            lock.close()
            raise
        writer._lock = lock
        return writer

    @classmethod
    def _start(
        cls, folder: Path, manifest: dict[str, Any], resume: bool, part_size: int, flush_seconds: float
    ) -> BatchWriter:
        if (folder / _MANIFEST).is_file():
            if not resume:
                done = len(_table_rows(folder / _TABLE, _read_manifest(folder)["columns"])[0])
                raise BatchError(
                    f"results folder {str(folder)!r} already holds a batch ({done} cases done); pass --resume "
                    "(resume=True) to finish it, or choose another folder"
                )
            return cls._reopen(folder, manifest, part_size, flush_seconds)
        leftovers = sorted(p.name for p in folder.iterdir() if p.name != _LOCK)
        if leftovers:
            raise BatchError(
                f"results folder {str(folder)!r} is not empty and holds no batch manifest ({', '.join(leftovers[:5])}"
                f"{', ...' if len(leftovers) > 5 else ''}); choose an empty or new folder"
            )
        header = _csv_line(manifest["columns"]).encode("utf-8")
        pio.atomic_write(folder / _TABLE, lambda f: f.write(header), what="results table")
        if manifest["keep_paths"]:
            (folder / _PATHS).mkdir(exist_ok=True)
        text = (json.dumps(manifest, indent=2, allow_nan=False) + "\n").encode("utf-8")
        pio.atomic_write(folder / _MANIFEST, lambda f: f.write(text), what="batch manifest")
        return cls(folder, manifest, frozenset(), 1, part_size, flush_seconds)

    @classmethod
    def _reopen(cls, folder: Path, manifest: dict[str, Any], part_size: int, flush_seconds: float) -> BatchWriter:
        recorded = _read_manifest(folder)
        different = [k for k in _IDENTITY if _json_identity(recorded.get(k)) != _json_identity(manifest.get(k))]
        if different:
            details = "; ".join(
                f"{k}: recorded {_short(recorded.get(k))}, now {_short(manifest.get(k))}" for k in different
            )
            raise BatchError(
                f"results folder {str(folder)!r} holds a different batch, so it cannot be resumed with these "
                f"settings ({details}); use the same settings or another folder"
            )
        table = folder / _TABLE
        rows, good_bytes = _table_rows(table, recorded["columns"])
        with open(table, "r+b") as f:  # cut a row torn by a kill (the last line, without its newline)
            if good_bytes < f.seek(0, os.SEEK_END):
                f.truncate(good_bytes)
                f.flush()
                os.fsync(f.fileno())
                logger.info("cut a torn last row off %s", table)
        done = frozenset(int(r["index"]) for r in rows)
        named = {r["paths_file"] for r in rows if r.get("paths_file")}
        parts = folder / _PATHS
        numbers = [0]
        for stale in [*folder.glob(".*.tmp"), *(parts.glob(".*.tmp") if parts.is_dir() else [])]:
            stale.unlink()  # temporary files of writes cut by a kill
        with contextlib.suppress(FileNotFoundError):
            (folder / _PARQUET).unlink()  # rewritten when this run ends
        for part in sorted(parts.glob("part-*.npz")) if parts.is_dir() else []:
            if part.name not in named:
                part.unlink()  # written just before a kill: its cases are not in the table, they are redone
                logger.info("removed %s, which no row of %s names", part, table)
            else:
                numbers.append(int(_PART_RE.fullmatch(part.name).group(1)))  # type: ignore[union-attr]
        missing = sorted(named - {p.name for p in parts.glob("part-*.npz")}) if named else []
        if missing:
            raise BatchError(f"results folder {str(folder)!r}: rows name paths files that are missing: {missing[:5]}")
        if recorded["keep_paths"]:
            parts.mkdir(exist_ok=True)
        return cls(folder, recorded, done, max(numbers) + 1, part_size, flush_seconds)

    def add(self, index: int, case: Case, result: CaseResult) -> None:
        """Record the result of case ``index`` (its position in the batch)."""
        if self._file is None:
            raise BatchError("the batch writer is closed")
        path = getattr(result.plan, "path", None) if self._keep_paths else None
        if path is not None:
            self._paths[index] = np.asarray(path, dtype=float)
        self._rows.append(_row(self._columns, index, case, result, self._part_name() if path is not None else ""))
        full = len(self._paths) >= self._part_size
        if not self._keep_paths or full or time.monotonic() - self._last_flush >= self._flush_seconds:
            self.flush()

    def _part_name(self) -> str:
        return f"part-{self._part_number:06d}.npz"

    def flush(self) -> None:
        """Write the buffered part file, then append the buffered rows; fsync when one is due."""
        if self._file is None:
            return
        if self._paths:
            members = {f"case_{i}": p for i, p in self._paths.items()}
            index = np.array(sorted(self._paths), dtype=np.int64)
            pio.atomic_write(
                self.folder / _PATHS / self._part_name(),
                lambda f: np.savez_compressed(f, index=index, **members),
                what="paths part file",
            )
            self._part_number += 1
            self._paths = {}
        if self._rows:
            self._file.write("".join(_csv_line(r) for r in self._rows))
            self._file.flush()
            self.written += len(self._rows)
            self._rows = []
        now = time.monotonic()
        self._last_flush = now
        if now - self._last_fsync >= FSYNC_SECONDS:
            os.fsync(self._file.fileno())
            self._last_fsync = now

    def close(self) -> None:
        """Write what is buffered, fsync the table, and write ``results.parquet`` (when pyarrow is importable)."""
        if self._file is None:
            return
        try:
            self.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            self._file = None
            write_parquet(self.folder)
        finally:
            if self._file is not None:
                self._file.close()
                self._file = None
            if self._lock is not None:
                self._lock.close()  # releases the folder's lock
                self._lock = None

    def __enter__(self) -> BatchWriter:
        """The writer itself."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close (the buffered results are complete ones: they are kept even on an error)."""
        self.close()


def _lock_folder(folder: Path) -> IO[bytes]:
    """Hold an exclusive lock on ``folder/.lock`` (released on close, or when the process dies).

    Raises:
        BatchError: another process holds it (a batch is running into this folder).
    """
    try:
        handle = open(folder / _LOCK, "ab")  # noqa: SIM115 - held open while the batch runs
    except OSError as err:
        raise PlanFileError(f"cannot write into results folder {str(folder)!r}: {err}") from err
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock
        return handle
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        handle.close()
        raise BatchError(f"results folder {str(folder)!r} is in use by another running batch") from err
    return handle


def _short(value: Any, limit: int = 160) -> str:
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _read_manifest(folder: Path) -> dict[str, Any]:
    path = folder / _MANIFEST
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise PlanFileError(f"cannot read batch manifest {str(path)!r}: {err}") from err
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise PlanFileError(f"{str(path)!r} is not a batch manifest (format {FORMAT_NAME!r})")
    if manifest.get("version") != FORMAT_VERSION:
        raise PlanFileError(
            f"batch manifest {str(path)!r} has version {manifest.get('version')!r}; "
            f"this planner reads version {FORMAT_VERSION}"
        )
    return manifest


# ---------------------------------------------------------------------------------------- rows
def _csv_line(cells: Sequence[str]) -> str:
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerow(cells)
    return out.getvalue()


def _cell(value: Any) -> str:
    """A value as CSV text: floats exactly (repr; nan, inf), None as empty."""
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return " ".join(str(value).split())


def _numbers_cell(value: Any, shape: tuple[int, ...] | None = None) -> str:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return ""
    if shape is not None and arr.shape != shape:
        return ""
    return " ".join(repr(float(v)) for v in arr.reshape(-1))


def _row(columns: Sequence[str], index: int, case: Case, result: CaseResult, paths_file: str) -> list[str]:
    """The table row of one case (see :data:`COLUMNS`)."""
    p = result.plan
    values: dict[str, Any] = {
        "index": index,
        "id": case.id,
        "status": result.status,
        "q0": _numbers_cell(case.q0) if case.q0 is not None else "",
        "goal": _goal_cell(case.goal),
        "paths_file": paths_file,
        "error": result.error,
    }
    if p is not None:
        values.update(
            iterations=p.iterations,
            position_error=p.position_error,
            rotation_error=p.rotation_error,
            path_deviation=p.path_deviation,
            progress=p.progress,
            max_joint_step=p.max_joint_step,
            elapsed=p.elapsed,
            left_path_at=p.extra.get("left_path_at"),
            min_clearance=getattr(p, "min_clearance", None),
            duration=getattr(p, "duration", None),
            message=p.message,
        )
    return [_cell(values.get(name)) for name in columns]


def _goal_cell(goal: Any) -> str:
    try:
        return _numbers_cell(goal_matrix(goal), (4, 4))
    except PlannerError:
        return ""


def _table_rows(table: Path, columns: Sequence[str]) -> tuple[list[dict[str, str]], int]:
    """The complete rows of ``results.csv`` (first row of each index), and the byte length they span."""
    try:
        data = table.read_bytes()
    except OSError as err:
        raise PlanFileError(f"cannot read results table {str(table)!r}: {err}") from err
    good = data.rfind(b"\n") + 1  # a last line without its newline was torn by a kill
    lines = data[:good].decode("utf-8").splitlines()
    if not lines or next(csv.reader([lines[0]])) != list(columns):
        raise PlanFileError(f"results table {str(table)!r} does not start with the header {','.join(columns)}")
    rows: list[dict[str, str]] = []
    seen: set[str] = set()
    for cells in csv.reader(lines[1:]):
        if len(cells) != len(columns):
            raise PlanFileError(
                f"results table {str(table)!r} has a row of {len(cells)} cells; expected {len(columns)}"
            )
        row = dict(zip(columns, cells, strict=True))
        if row["index"] in seen:
            logger.warning("results table %s has case %s twice; the first row is used", table, row["index"])
            continue
        seen.add(row["index"])
        rows.append(row)
    return rows, good


# ---------------------------------------------------------------------------------------- loading
@dataclass(frozen=True, eq=False)
class BatchResults:
    """A results folder, loaded: the table in memory, the joint paths read on demand.

    Attributes:
        folder: the folder.
        manifest: its manifest (robot spec, options, cases, count, columns).
        table: column name → array, one entry per finished case, sorted by ``index``: int
            columns int64; nullable int columns (``iterations``, ``left_path_at``) and float
            columns float64 with nan for missing; ``q0``/``goal`` object arrays of float
            arrays (``goal`` (4, 4); None when missing); text columns object arrays of str.
    """

    folder: Path
    manifest: dict[str, Any]
    table: dict[str, np.ndarray]

    def __len__(self) -> int:
        """Number of finished cases."""
        return len(self.table["index"])

    @property
    def complete(self) -> bool:
        """True when every case of the batch is in the table."""
        return len(self) == int(self.manifest["count"])

    def row(self, position: int) -> dict[str, Any]:
        """Row ``position`` of the table (0 ≤ position < len) as a dict."""
        return {name: column[position] for name, column in self.table.items()}

    def position_of(self, case_id: Any) -> int:
        """The table row of the case with this id (ids are compared as text)."""
        matches = np.flatnonzero(self.table["id"] == str(case_id))
        if len(matches) != 1:
            raise BatchError(f"{len(matches)} cases have id {case_id!r} in {str(self.folder)!r}; expected one")
        return int(matches[0])

    def path(self, index: int) -> np.ndarray:
        """The joint path (m+1, n) of case ``index`` (its position in the batch), read from its part file."""
        rows = np.flatnonzero(self.table["index"] == index)
        if len(rows) != 1:
            raise BatchError(f"case {index} is not in the results of {str(self.folder)!r}")
        name = self.table["paths_file"][rows[0]]
        if not name:
            raise BatchError(
                f"case {index} has no stored path (status {self.table['status'][rows[0]]}; paths are "
                "stored with keep_paths / --keep-paths)"
            )
        with open(self.folder / _PATHS / name, "rb") as f, np.load(f, allow_pickle=False) as npz:
            return np.array(npz[f"case_{index}"])

    def iter_paths(self) -> Iterator[tuple[int, np.ndarray]]:
        """``(index, path)`` for every stored path, one part file open at a time."""
        names = self.table["paths_file"]
        for name in dict.fromkeys(n for n in names if n):
            with open(self.folder / _PATHS / name, "rb") as f, np.load(f, allow_pickle=False) as npz:
                for index in self.table["index"][names == name]:
                    yield int(index), np.array(npz[f"case_{index}"])

    def summary(self, wall_time: float = math.nan) -> BatchSummary:
        """Counts by status and median plan time of the table (throughput over ``wall_time`` if given)."""
        tally = Tally()
        columns = (self.table[name] for name in ("id", "status", "elapsed", "error"))
        for case_id, status, elapsed, error in zip(*columns, strict=True):
            tally.add(str(status), float(elapsed), case_id, error or None)
        return tally.summary(wall_time)


def load_batch(folder: str | os.PathLike) -> BatchResults:
    """Load a results folder written by :class:`BatchWriter` (also one cut short by a kill).

    Raises:
        PlanFileError: not a results folder, or an unreadable manifest or table.
    """
    folder = Path(folder)
    manifest = _read_manifest(folder)
    rows, _ = _table_rows(folder / _TABLE, manifest["columns"])
    rows.sort(key=lambda r: int(r["index"]))
    kinds = dict(COLUMNS)
    table = {name: _parse_column([r[name] for r in rows], kinds[name], name) for name in manifest["columns"]}
    return BatchResults(folder, manifest, table)


def _parse_column(cells: list[str], kind: str, name: str) -> np.ndarray:
    if kind == "int":
        return np.array([int(c) for c in cells], dtype=np.int64)
    if kind in ("int?", "float"):
        return np.array([float(c) if c else math.nan for c in cells], dtype=float)
    out = np.empty(len(cells), dtype=object)
    for k, c in enumerate(cells):
        if kind == "numbers":
            out[k] = np.array([float(v) for v in c.split()]).reshape((4, 4) if name == "goal" else -1) if c else None
        else:
            out[k] = c
    return out


def write_parquet(folder: str | os.PathLike) -> Path | None:
    """Write ``results.parquet`` from ``results.csv``, atomically; None (nothing written) without pyarrow."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        logger.info("pyarrow is not installed: no results.parquet (results.csv has the same table)")
        return None
    batch = load_batch(folder)
    kinds = dict(COLUMNS)
    arrays = {}
    for name, column in batch.table.items():
        kind = kinds[name]
        if kind == "int":
            arrays[name] = pa.array(column, type=pa.int64())
        elif kind == "int?":
            arrays[name] = pa.array([None if math.isnan(v) else int(v) for v in column], type=pa.int64())
        elif kind == "float":
            arrays[name] = pa.array(column, type=pa.float64())
        elif kind == "numbers":
            arrays[name] = pa.array(
                [None if v is None else v.reshape(-1).tolist() for v in column], type=pa.list_(pa.float64())
            )
        else:
            arrays[name] = pa.array([str(v) for v in column], type=pa.string())
    table = pa.table(arrays)
    path = Path(folder) / _PARQUET
    pio.atomic_write(path, lambda f: pq.write_table(table, f), what="results table")
    return path


# ---------------------------------------------------------------------------------------- running
@dataclass(frozen=True)
class BatchRun:
    """What one run of :func:`run_batch` did.

    Attributes:
        summary: this run's :class:`~planner.batch.BatchSummary` (the cases it planned).
        done_before: cases already in the folder when the run started (resume).
        folder: the results folder (None when nothing was written).
        written: files and folders written (table, Parquet copy, paths folder).
    """

    summary: BatchSummary
    done_before: int
    folder: Path | None
    written: tuple[Path, ...]


def run_batch(
    robot: Any,
    cases: Sequence[Case],
    folder: str | os.PathLike | None = None,
    cases_source: Mapping[str, Any] | None = None,
    resume: bool = False,
    keep_paths: bool = False,
    flush_seconds: float = 2.0,
    **plan_many_options: Any,
) -> BatchRun:
    """Plan ``cases`` with :func:`planner.batch.plan_many` and write them into a results folder.

    Args:
        robot: the robot.
        cases: the cases (e.g. from :func:`read_cases` or :func:`planner.batch.random_cases`).
        folder: the results folder (see the module docstring); None writes nothing.
        cases_source: what identifies the cases in the manifest (e.g. :func:`cases_fingerprint`);
            default: the count only.
        resume: finish the batch the folder holds, skipping its finished cases.
        keep_paths: store each plan's joint path in the folder's part files.
        flush_seconds: longest time buffered cases wait for their part file, s.
        **plan_many_options: ``workers``, ``scheduler``, ``progress``, ``chunk_size``, and the
            planning options, as :func:`planner.batch.plan_many` takes them.

    Returns:
        A :class:`BatchRun`.

    Raises:
        BatchError, PlanFileError: as :meth:`BatchWriter.open`; and what ``plan_many`` raises.
    """
    from planner.batch import plan_many

    cases = list(cases)
    if folder is None and resume:
        raise BatchError("resume needs a results folder")
    options = {
        k: v
        for k, v in plan_many_options.items()
        if k not in ("workers", "scheduler", "progress", "chunk_size", "window", "dashboard_address")
    }
    plan_many(robot, [], keep_paths=keep_paths, **plan_many_options)  # bad arguments raise before any folder is made
    writer = None
    if folder is not None:
        manifest = batch_manifest(robot, options, cases_source or {}, len(cases), keep_paths)
        writer = BatchWriter.open(folder, manifest, resume=resume, flush_seconds=flush_seconds)
    done = writer.done if writer is not None else frozenset()
    todo = [i for i in range(len(cases)) if i not in done]
    tally = Tally()
    started = time.perf_counter()
    with contextlib.ExitStack() as stack:
        if writer is not None:
            stack.enter_context(writer)
        results = stack.enter_context(
            contextlib.closing(plan_many(robot, [cases[i] for i in todo], keep_paths=keep_paths, **plan_many_options))
        )
        for index, result in zip(todo, results, strict=True):
            tally.add_result(result)
            if writer is not None:
                writer.add(index, cases[index], result)
    summary = tally.summary(time.perf_counter() - started)
    written: list[Path] = []
    if folder is not None:
        folder = Path(folder)
        written = [p for p in (folder / _TABLE, folder / _PARQUET, folder / _PATHS) if p.exists()]
    return BatchRun(summary, len(done), None if folder is None else Path(folder), tuple(written))
