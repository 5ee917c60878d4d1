"""planner: ScLERP motion planning for URDF robot arms, on Pinocchio.

The entry point is :func:`plan`; :class:`Robot` loads a URDF chain; :mod:`planner.dualquat`
holds the unit dual quaternion algebra (ScLERP). Visualization (:mod:`planner.replay`,
:mod:`planner.plot`) is optional and never imported here.
"""

from planner.errors import (
    InvalidConfigurationError,
    InvalidOptionError,
    InvalidPoseError,
    MissingExtraError,
    PlanFileError,
    PlannerError,
    RobotError,
)
from planner.robot import Robot

__all__ = [
    "InvalidConfigurationError",
    "InvalidOptionError",
    "InvalidPoseError",
    "MissingExtraError",
    "PlanFileError",
    "PlannerError",
    "Robot",
]

__version__ = "0.1.0"
