"""Replays at the trajectory's speed, untimed replays at a followable speed, starting at frame 0; the timing plot.

References: the animation's keys against Pinocchio's FK of the trajectory sampled here; the
page's animation clock read in a real headless Chromium (tests/browser.py), against wall time;
the timing figure's curves against the trajectory's own samples divided by the limits.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from planner.robot import Robot
from planner.trajectory import time_parameterize

replay = pytest.importorskip("planner.replay")
pytest.importorskip("meshcat", reason="the replay tests need the [viz] extra: pip install 'sclerp-planner[viz]'")

sys.path.insert(0, str(Path(__file__).parent))
import browser  # noqa: E402
from timing_cases import DQ, Q0, reference_plan  # noqa: E402


@pytest.fixture(scope="module")
def baxter(baxter_left) -> Robot:
    return baxter_left


@pytest.fixture(scope="module")
def baxter_plan(baxter):
    return reference_plan(baxter)


@pytest.fixture(scope="module")
def traj(baxter, baxter_plan):
    return time_parameterize(baxter_plan, baxter, max_acceleration=2.0)


def _clip(scene, joint: str) -> dict:
    anim = next(c for c in scene.commands if c["type"] == "set_animation")
    return next(a["clip"] for a in anim["animations"] if a["path"].endswith(f"/{joint}"))


def test_timed_scene_plays_at_real_speed(baxter, baxter_plan, traj):
    scene = replay.scene_commands(baxter_plan, baxter, trajectory=traj, fps=30.0)
    assert scene.timed and scene.duration == pytest.approx(traj.duration, abs=1e-12)
    clip = _clip(scene, "left_w2")
    keys = {t["name"]: t["keys"] for t in clip["tracks"]}[".position"]
    seconds = np.array([k["time"] for k in keys]) / clip["fps"]
    np.testing.assert_allclose(np.diff(seconds)[:-1], 1 / 30, atol=1e-6)
    assert seconds[0] == 0.0 and seconds[-1] == pytest.approx(traj.duration, abs=1e-6)
    model, data = baxter.full_model, baxter.full_model.createData()
    for k in (0, len(keys) // 3, len(keys) - 1):
        q = traj.sample(seconds[k])[0]
        pin.forwardKinematics(model, data, baxter.full_configuration(q))
        np.testing.assert_allclose(keys[k]["value"], data.oMi[model.getJointId("left_w2")].translation, atol=2e-6)
    anim = next(c for c in scene.commands if c["type"] == "set_animation")
    assert anim["options"]["play"] is False  # started by the page once the robot is drawn


def test_untimed_scene_is_slow_enough_to_follow(baxter, baxter_plan):
    scene = replay.scene_commands(baxter_plan, baxter)
    steps = np.max(np.abs(np.diff(baxter_plan.path, axis=0)), axis=1)
    assert not scene.timed
    assert scene.duration == pytest.approx(max(2.0, steps.sum() / 0.5), abs=1e-9) and scene.duration >= 2.0
    # the fastest joint between frames never turns faster than 0.5 rad/s
    clip = _clip(scene, "left_w2")
    seconds = np.array([k["time"] for k in clip["tracks"][0]["keys"]]) / clip["fps"]
    frames = replay._frames(baxter_plan, None, 30.0, 3000)[1]
    speed = np.max(np.abs(np.diff(frames, axis=0)), axis=1) / np.diff(seconds)
    assert np.max(speed) <= max(0.5, steps.sum() / 2.0) + 1e-6


def test_max_frames_keeps_the_real_speed(baxter, baxter_plan, traj):
    scene = replay.scene_commands(baxter_plan, baxter, trajectory=traj, fps=30.0, max_frames=20)
    assert scene.frames <= 21 and scene.duration == pytest.approx(traj.duration, abs=1e-9)


def test_a_task_draws_each_screw_segment(baxter, tmp_path):
    from planner.path import screw_path
    from planner.task import plan_task

    q0 = np.clip(Q0, baxter.lower, baxter.upper)
    task = plan_task(baxter, q0, [baxter.fk(q0 + f * DQ) for f in (0.5, 1.0)])
    scene = replay.scene_commands(task.as_plan(), baxter, screw_samples=11)
    line = next(c for c in scene.commands if c.get("path") == "/planner/screw_path")
    pts = np.array(line["object"]["geometries"][0]["data"]["attributes"]["position"]["array"]).reshape(-1, 3)
    expected = np.vstack(
        [screw_path(task.poses[start], goal, 11)[:, :3, 3] for start, goal in zip(task.segment_starts, task.waypoints)]
    )
    np.testing.assert_allclose(pts, expected, atol=2e-6)  # the base is the world frame for Baxter
    assert any(c.get("path") == "/planner/waypoint_0" for c in scene.commands)


REASON = browser.missing()


@pytest.mark.browser
@pytest.mark.skipif(REASON is not None, reason=f"browser test: {REASON}")
def test_pages_open_at_the_start_and_play_at_real_speed(baxter, baxter_plan, tmp_path):
    slow = time_parameterize(baxter_plan, baxter, max_acceleration=0.2)  # a few seconds long
    assert slow.duration > 4.0
    timed = replay.save_html(baxter_plan, baxter, tmp_path / "timed.html", trajectory=slow)
    untimed = replay.save_html(baxter_plan, baxter, tmp_path / "untimed.html")
    clock = "Math.max.apply(null, viewer.animator.actions.map(function (a) { return a.time; }))"

    def session(driver):
        out = {}
        for name, info in (("timed", timed), ("untimed", untimed)):
            driver.get(info.path.resolve().as_uri())
            state = browser.wait_for(
                driver, "window.plannerReplay && (plannerReplay.ready || plannerReplay.error) && plannerReplay", 45
            )
            assert state and state["error"] is None, state
            at_ready = driver.execute_script(f"return {clock};")
            driver.execute_script(COUNT_FRAMES)
            browser.wait_for(driver, f"plannerReplay.playing && {clock} > 0", 30, poll=0.02)
            t0, a0, f0 = time.monotonic(), *driver.execute_script(f"return [{clock}, window.framesDrawn];")
            time.sleep(2.0 if name == "timed" else 0.5)
            t1, a1, f1 = time.monotonic(), *driver.execute_script(f"return [{clock}, window.framesDrawn];")
            duration = driver.execute_script("return viewer.animator.duration;")
            out[name] = (at_ready, a0, a1, t1 - t0, duration, f1 - f0, f0)
        return out

    result = browser.run(session, width=600, height=400, timeout=150)
    for name, info in (("timed", timed), ("untimed", untimed)):
        at_ready, a0, a1, wall, duration, _, before = result[name]
        assert duration == pytest.approx(info.duration, abs=1e-6)
        # the page opens on the start pose, not at the end (it may have drawn a frame of play since: ≤ 0.1 s)
        assert 0.0 <= at_ready <= 0.1, (name, at_ready)
        # playing from the start: at most 0.1 s of motion per frame drawn since the page was ready
        assert 0 < a0 <= 0.1 * (before + 1) and a0 <= a1 < duration, (name, a0, a1, duration, before)
    at_ready, a0, a1, wall, duration, frames, _ = result["timed"]
    # the motion's clock: wall time per frame, at most 0.1 s a frame; never ahead of real time
    assert a1 - a0 <= wall + 0.1
    if frames / wall >= 12:  # a browser that draws fast enough plays at real speed
        assert (a1 - a0) / wall > 0.8, (a0, a1, wall, frames)
    else:
        assert a1 - a0 <= 0.1 * (frames + 1) + 1e-9
    assert duration == pytest.approx(slow.duration, abs=1e-6) and result["untimed"][4] >= 2.0


COUNT_FRAMES = """
window.framesDrawn = 0;
(function tick() { window.framesDrawn += 1; requestAnimationFrame(tick); })();
"""


def test_timing_figure_shows_the_trajectory_against_its_limits(traj, tmp_path, baxter, baxter_plan):
    pytest.importorskip("matplotlib")
    from planner import plot

    fig = plot.timing_figure(traj, samples=500)
    ax_v, ax_a = fig.axes[:2]
    t = np.linspace(0, traj.duration, 500)
    _, qd, qdd = traj.sample(t)
    lines_v = [line for line in ax_v.get_lines() if line.get_label() in traj.joint_names]
    lines_a = [line for line in ax_a.get_lines() if line.get_label() in traj.joint_names]
    for i, (lv, la) in enumerate(zip(lines_v, lines_a, strict=True)):
        np.testing.assert_allclose(lv.get_ydata(), qd[:, i] / traj.limits.velocity[i])
        np.testing.assert_allclose(la.get_ydata(), qdd[:, i] / traj.limits.acceleration[i])
    written = plot.save_plots(baxter_plan, baxter, tmp_path / "run.png", trajectory=traj)
    names = ["run_path.png", "run_joints.png", "run_errors.png", "run_clearance.png", "run_timing.png"]
    assert [p.name for p in written] == names  # (clearance: the plan was checked for self-collision)
    assert written[-1].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
