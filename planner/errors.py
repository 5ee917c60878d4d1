"""The library's exceptions: one family rooted at :class:`PlannerError`.

Each message names the bad value and, where there is a list, the valid choices.
"""

from __future__ import annotations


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


class BatchError(PlannerError):
    """A batch of plans cannot run or go on: a results folder that does not match, lost Dask workers."""
