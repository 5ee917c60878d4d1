"""The library's exceptions: one family rooted at :class:`PlannerError`.

Each message names the bad value and, where there is a list, the valid choices. Values are
quoted with :func:`shorten`, so that a message stays one readable line however large the
value (a goal file of a million numbers gives a message of a few hundred characters).
"""

from __future__ import annotations

from typing import Any

#: Longest quoted value in a message, characters (see :func:`shorten`).
MAX_QUOTED = 200


class PlannerError(Exception):
    """Base class of every error the library raises on purpose."""


class RobotError(PlannerError):
    """A robot could not be built: unknown name, unreadable URDF, missing frame or joint."""


class InvalidPoseError(PlannerError, ValueError):
    """A pose is not a rigid transform (shape, NaN, non-orthonormal rotation, ...)."""


class InvalidConfigurationError(PlannerError, ValueError):
    """A joint configuration has the wrong length or non-finite values."""


class InvalidOptionError(PlannerError, ValueError):
    """A planner option is out of its valid range."""


class PlanFileError(PlannerError):
    """A plan or goal file cannot be read or written."""


class MissingExtraError(PlannerError, ImportError):
    """An optional dependency (an extra such as ``[viz]`` or ``[plot]``) is not installed."""


def shorten(value: Any, limit: int = MAX_QUOTED) -> str:
    """``repr``-like text of ``value`` cut to about ``limit`` characters, saying how long it was.

    Arrays and sequences are shown as lists; a long text keeps its head and says how many
    items it had, e.g. ``[0.1, 0.2, 0.3 ... (1000000 items)``. Used to quote user values in error messages.

    Args:
        value: anything; numpy arrays are turned into lists first.
        limit: the longest text returned, characters (≥ 20).

    Returns:
        The text.
    """
    size = getattr(value, "size", None)
    count = None
    if getattr(value, "ndim", 0) >= 1 and hasattr(value, "ravel") and isinstance(size, int):
        count = size
        flat = value.ravel()
        value = flat.tolist() if size <= limit else flat[:limit].tolist()  # never render more than `limit` items
    elif hasattr(value, "ndim") and hasattr(value, "item"):  # a numpy scalar or 0-d array
        value = value.item()
    elif isinstance(value, (list, tuple)):
        count = len(value)
        value = list(value[:limit])
    text = repr(value)
    limit = max(20, int(limit))
    if len(text) <= limit and (count is None or count <= limit):
        return text
    head = text[: (2 * limit) // 3].rstrip(", ")
    what = f"{count} items" if count is not None else f"{len(text)} characters"
    return f"{head} ... ({what})"


class SceneError(PlannerError, ValueError):
    """A scene or scene file is invalid: unknown shape, bad size or pose, duplicate name, bad JSON."""


class CollisionError(PlannerError):
    """The collision model cannot be built or queried: unreadable geometry, a name clash, a bad SRDF."""
