"""The default loop's bounds: time, iterations and memory for any option values, and honest endings.

Each check runs in a subprocess under an address-space limit, so a loop that allocates in
proportion to a huge segment count or joint-line length fails with MemoryError (or is killed)
instead of exhausting the machine.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import textwrap
import time

import numpy as np
import pinocchio as pin

from planner import Robot
from planner.plan import plan

MEMORY_LIMIT = 3 * 1024**3  # bytes of address space: far above a plan's needs, far below the old blow-ups


def _limited() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))


def _run_bounded(code: str, timeout: float) -> dict:
    """Run ``code`` (which prints one JSON line) in a fresh interpreter with a memory limit; its JSON."""
    started = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=_limited,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["wall"] = time.perf_counter() - started
    return out


PREAMBLE = """
import json, time, numpy as np
from planner import Robot, plan
robot = Robot.from_example("baxter")
q0 = np.array([0, -0.55, 0, 0.75, 0, 1.26, 0])
goal = robot.fk(np.array([0.3, -0.3, 0.2, 1.1, -0.2, 0.8, 0.4]))
"""


def test_tiny_pose_steps_are_bounded_by_max_time():
    """The smallest pose steps allowed (1e-4) on a long path: ~10⁴ targets made on demand; the time bound holds."""
    out = _run_bounded(
        PREAMBLE
        + """
started = time.perf_counter()
p = plan(robot, q0, goal, max_position_step=1e-4, max_rotation_step=1e-4, max_time=0.5, self_collision=False)
print(json.dumps({"status": p.status, "elapsed": time.perf_counter() - started, "n": len(p.path)}))
""",
        timeout=120,
    )
    assert out["elapsed"] < 3.0  # the bound (0.5 s) plus result assembly, not minutes


def test_tiny_joint_steps_never_make_an_unbounded_joint_line():
    """The smallest joint step allowed (1e-4 rad): a joint-space line longer than the iteration bound is refused
    before it is made, and the time bound holds."""
    out = _run_bounded(
        PREAMBLE
        + """
started = time.perf_counter()
p = plan(robot, q0, goal, max_joint_step=1e-4, max_time=1.0, self_collision=False)
print(json.dumps({"status": p.status, "elapsed": time.perf_counter() - started, "n": len(p.path),
                  "step": float(np.abs(np.diff(p.path, axis=0)).max()) if len(p.path) > 1 else 0.0}))
""",
        timeout=120,
    )
    assert out["status"] != "converged"
    assert out["n"] <= 5001  # never more configurations than max_iterations allows
    assert out["step"] <= 1e-4 + 1e-12  # (the joint line's rounding: q is ~1 rad, the step 1e-4)
    assert out["elapsed"] < 10.0


def test_iteration_bound_holds_for_the_whole_plan(baxter_left):
    """Whatever the passes and the join do, the path has at most max_iterations steps."""
    rng = np.random.default_rng(5)
    lengths = []
    for _ in range(12):
        q0 = baxter_left.random_configuration(rng, margin=0.05)
        goal = baxter_left.fk(baxter_left.random_configuration(rng, margin=0.05))
        p = plan(baxter_left, q0, goal, max_iterations=60, self_collision=False)
        assert len(p.path) - 1 <= 60
        assert float(np.abs(np.diff(p.path, axis=0)).max(initial=0.0)) <= 0.05 + 1e-12
        lengths.append(len(p.path) - 1)
    assert max(lengths) == 60  # some plans were cut by the bound (the test exercised it)


def test_a_pass_stopped_within_the_tolerances_is_converged():
    """A goal beyond a joint limit of a 6-joint chain: the pass stops pinned there; with tolerances that
    admit where it stopped, the plan is converged (FK in the test), not ``joint_limit``."""
    robot = Robot.from_example("baxter", joints=["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1"])
    rng = np.random.default_rng(3)
    q_goal = robot.random_configuration(rng, 0.1)
    q_goal[3] = robot.upper[3] + 0.1  # left_e1 0.1 rad past its upper limit
    q0 = np.clip(q_goal + rng.normal(size=6) * 0.2, robot.lower, robot.upper)
    q0[3] = robot.upper[3] - 0.2
    goal = robot.fk(q_goal)
    strict = plan(robot, q0, goal, leave_path=False, self_collision=False)
    T = robot.fk(strict.path[-1])
    e_p = float(np.linalg.norm(T[:3, 3] - goal[:3, 3]))
    e_r = float(np.linalg.norm(pin.log3(goal[:3, :3].T @ T[:3, :3])))  # angle θ; eq. (9) is 2 sin(θ/4) ≤ θ/2
    assert strict.status == "joint_limit" and e_p > 0.01
    for leave_path in (False, True):
        loose = plan(
            robot,
            q0,
            goal,
            leave_path=leave_path,
            position_tolerance=e_p + 0.01,
            rotation_tolerance=e_r,
            self_collision=False,
        )
        T = robot.fk(loose.path[-1])
        assert np.linalg.norm(T[:3, 3] - goal[:3, 3]) <= e_p + 0.01
        assert loose.status == "converged", loose.message
