"""planner: ScLERP motion planning for URDF robot arms, on Pinocchio.

The entry point is :func:`plan` (:func:`plan_task` for several poses in a row, and
:func:`time_parameterize` to time the result within joint limits); :class:`Robot` loads a
URDF chain; :mod:`planner.dualquat`
holds the unit dual quaternion algebra (ScLERP); :mod:`planner.poe` the product-of-exponentials
twin of a robot. Visualization (:mod:`planner.replay`, :mod:`planner.plot`) is optional and
never imported here.
"""

# First, in the `planner` command only: Ctrl-C while it starts (these imports take ~1 s) exits
# with one line, not a traceback (importing planner._signals installs that; see its docstring).
from planner import _signals  # noqa: F401
from planner.batch import CaseResult, plan_many, random_cases  # issue 13; Dask and tqdm load only when used
from planner.batch_files import load_batch, read_cases
from planner.errors import (
    BatchError,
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
from planner.limits import JointLimits, joint_limits  # issue 10 (tasks, timing, trajectory files)
from planner.plan import PlanOptions, plan
from planner.poe import PoeRobot, report_baxter
from planner.result import STATUSES, Plan
from planner.robot import Robot
from planner.scene import Scene
from planner.task import TaskPlan, plan_task  # issue 10
from planner.trajectory import TimingError, Trajectory, time_parameterize  # issue 10 (toppra: imported when used)
from planner.trajectory_io import load_trajectory, save_trajectory  # issue 10 (rosbags: imported when used)

__all__ = [
    "STATUSES",
    "BatchError",
    "CaseResult",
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
    "load_batch",
    "load_plan",
    "plan",
    "plan_many",
    "random_cases",
    "read_cases",
    "report_baxter",
    "save_plan",
    # issue 10
    "JointLimits",
    "TaskPlan",
    "TimingError",
    "Trajectory",
    "joint_limits",
    "load_trajectory",
    "plan_task",
    "save_trajectory",
    "time_parameterize",
]

__version__ = "0.1.0"
