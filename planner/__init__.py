"""planner: ScLERP motion planning for URDF robot arms, on Pinocchio.

The entry point is :func:`plan`; :class:`Robot` loads a URDF chain; :mod:`planner.dualquat`
holds the unit dual quaternion algebra (ScLERP); :mod:`planner.poe` the product-of-exponentials
twin of a robot. Visualization (:mod:`planner.replay`, :mod:`planner.plot`) is optional and
never imported here.
"""

from planner.batch import CaseResult, plan_many, random_cases  # issue 13; Dask and tqdm load only when used
from planner.batch_files import load_batch, read_cases
from planner.errors import (
    BatchError,
    InvalidConfigurationError,
    InvalidOptionError,
    InvalidPoseError,
    MissingExtraError,
    PlanFileError,
    PlannerError,
    RobotError,
)
from planner.io import load_plan, save_plan
from planner.plan import PlanOptions, plan
from planner.poe import PoeRobot, report_baxter
from planner.result import STATUSES, Plan
from planner.robot import Robot

__all__ = [
    "STATUSES",
    "BatchError",
    "CaseResult",
    "InvalidConfigurationError",
    "InvalidOptionError",
    "InvalidPoseError",
    "MissingExtraError",
    "Plan",
    "PlanFileError",
    "PlanOptions",
    "PlannerError",
    "PoeRobot",
    "Robot",
    "RobotError",
    "load_batch",
    "load_plan",
    "plan",
    "plan_many",
    "random_cases",
    "read_cases",
    "report_baxter",
    "save_plan",
]

__version__ = "0.1.0"
