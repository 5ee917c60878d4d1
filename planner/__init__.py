"""planner: ScLERP motion planning for URDF robot arms, on Pinocchio.

The entry point is :func:`plan`; :class:`Robot` loads a URDF chain; :mod:`planner.dualquat`
holds the unit dual quaternion algebra (ScLERP); :mod:`planner.poe` the product-of-exponentials
twin of a robot. Visualization (:mod:`planner.replay`, :mod:`planner.plot`) is optional and
never imported here.
"""

# First, in the `planner` command only: Ctrl-C while it starts (these imports take ~1 s) exits
# with one line, not a traceback (importing planner._signals installs that; see its docstring).
from planner import _signals  # noqa: F401
from planner.errors import (
    CollisionError,
    InvalidConfigurationError,
    InvalidOptionError,
    InvalidPoseError,
    MissingExtraError,
    PlanFileError,
    PlannerError,
    RobotError,
    SceneError,
)
from planner.io import load_plan, save_plan
from planner.plan import PlanOptions, plan
from planner.poe import PoeRobot, report_baxter
from planner.result import STATUSES, Plan
from planner.robot import Robot
from planner.scene import Scene

__all__ = [
    "STATUSES",
    "CollisionError",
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
    "Scene",
    "SceneError",
    "load_plan",
    "plan",
    "report_baxter",
    "save_plan",
]

__version__ = "0.1.0"
