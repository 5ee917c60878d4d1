"""The Baxter motion the timing tests share: a start inside the limits and a goal a joint-space step away.

``reference_plan(robot)`` plans it (default mode) and checks it converged; the test modules
wrap it in their own module-scoped fixtures (``baxter_left`` comes from conftest.py).
"""

from __future__ import annotations

import numpy as np

from planner.plan import plan
from planner.result import Plan

Q0 = np.array([0.3, -0.5, -0.5, 1.2, 0.3, 0.8, 0.2])
DQ = np.array([0.4, 0.3, 0.3, -0.4, 0.3, -0.3, 0.4])


def start(robot) -> np.ndarray:
    """Q0 clipped into the robot's limits, rad."""
    return np.clip(Q0, robot.lower, robot.upper)


def reference_plan(robot) -> Plan:
    """The plan from :func:`start` to FK(start + DQ), converged."""
    q0 = start(robot)
    result = plan(robot, q0, robot.fk(q0 + DQ))
    assert result.converged, result.message
    return result
