"""MeshCat replay: the scene against Pinocchio, the HTML file's contents, the live server, a real browser."""

from __future__ import annotations

import base64
import gzip
import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
import urllib.request
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from planner.errors import InvalidOptionError, MissingExtraError, PlannerError
from planner.plan import plan as make_plan
from planner.result import Plan
from planner.robot import Robot

# Skip only when the third-party extra is missing; a broken planner.replay must fail, not skip.
pytest.importorskip("meshcat", reason="the replay tests need the [viz] extra: pip install 'sclerp-planner[viz]'")
from planner import replay  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import browser  # noqa: E402

Q0 = np.array([0.3, -0.5, -0.5, 1.2, 0.3, 0.8, 0.2])
DQ = np.array([0.4, 0.3, 0.3, -0.4, 0.3, -0.3, 0.4])

TWO_LINK_URDF = """<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"><visual><geometry><box size="0.2 0.2 0.1"/></geometry>
    <material name="grey"><color rgba="0.4 0.4 0.4 1"/></material></visual></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.05"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <link name="l1"><visual><origin xyz="0 0 0.2"/><geometry><cylinder radius="0.04" length="0.4"/></geometry>
    <material name="red"><color rgba="0.8 0.1 0.1 1"/></material></visual></link>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.4"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <link name="l2"><visual><origin xyz="0.15 0 0"/><geometry><box size="0.3 0.05 0.05"/></geometry>
    <material name="blue"><color rgba="0.1 0.2 0.8 1"/></material></visual></link>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <link name="l3"><visual><origin xyz="0.1 0 0"/><geometry><box size="0.2 0.04 0.04"/></geometry>
    <material name="blue"/></visual></link>
  <joint name="tip_joint" type="fixed"><parent link="l3"/><child link="tip"/><origin xyz="0.2 0 0"/></joint>
  <link name="tip"><visual><geometry><sphere radius="0.03"/></geometry>
    <material name="green"><color rgba="0.1 0.8 0.1 1"/></material></visual></link>
</robot>
"""


@pytest.fixture(scope="module")
def baxter() -> Robot:
    return Robot.from_example("baxter")


@pytest.fixture(scope="module")
def baxter_plan(baxter: Robot) -> Plan:
    q0 = np.clip(Q0, baxter.lower, baxter.upper)
    result = make_plan(baxter, q0, baxter.fk(q0 + DQ), mode="default")
    assert result.converged, result.message
    return result


@pytest.fixture(scope="module")
def two_link(tmp_path_factory) -> Robot:
    path = tmp_path_factory.mktemp("urdf") / "two_link.urdf"
    path.write_text(TWO_LINK_URDF)
    return Robot.from_urdf(path, tip="tip")


@pytest.fixture(scope="module")
def two_link_plan(two_link: Robot) -> Plan:
    q0 = np.array([0.2, 0.3, 0.4])
    result = make_plan(two_link, q0, two_link.fk(np.array([1.2, -0.3, 0.9])), mode="default")
    assert len(result.path) > 5, result.message
    return result


@pytest.fixture(scope="module")
def baxter_html(baxter, baxter_plan, tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "baxter.html"
    started = time.perf_counter()
    info = replay.save_html(baxter_plan, baxter, out, fps=30.0)
    return info, time.perf_counter() - started


def _embedded(html: str, element_id: str):
    match = re.search(rf'<script id="{element_id}" type="application/json">(.*?)</script>', html, re.S)
    assert match, element_id
    return json.loads(match.group(1))


def _commands(scene) -> dict[str, dict]:
    return {(c["type"], c.get("path", "")): c for c in scene.commands}


def _matrix(cmd) -> np.ndarray:
    return np.array(cmd["matrix"], dtype=float).reshape(4, 4).T  # column-major


def _quat_xyzw_to_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# ------------------------------------------------------------------------------- the scene


def test_scene_tip_path_matches_full_model_fk(baxter, baxter_plan):
    """The drawn tip path is FK of the tip frame in the *full* model at every configuration."""
    scene = replay.scene_commands(baxter_plan, baxter)
    line = _commands(scene)[("set_object", "/planner/tip_path")]
    pts = np.array(line["object"]["geometries"][0]["data"]["attributes"]["position"]["array"]).reshape(-1, 3)
    model = baxter.full_model
    data = model.createData()
    fid = model.getFrameId(baxter.tip)
    expected = []
    for q in baxter_plan.path:
        pin.framesForwardKinematics(model, data, baxter.full_configuration(q))
        expected.append(data.oMf[fid].translation.copy())
    np.testing.assert_allclose(pts, np.array(expected), atol=2e-6)


def test_scene_animates_planned_joints_only(baxter, baxter_plan):
    scene = replay.scene_commands(baxter_plan, baxter)
    anim = _commands(scene)[("set_animation", "")]
    animated = {a["path"].rsplit("/", 1)[1] for a in anim["animations"]}
    # the seven left-arm joints move (and the left gripper fingers ride along); nothing of the right arm or head
    assert set(baxter.joint_names) <= animated
    assert not any(name.startswith(("right_", "r_gripper", "head")) for name in animated), animated
    assert scene.frames == len(baxter_plan.path)
    # the last key of left_w2 is Pinocchio's oMi at q_final
    model = baxter.full_model
    data = model.createData()
    pin.forwardKinematics(model, data, baxter.full_configuration(baxter_plan.q_final))
    oMi = data.oMi[model.getJointId("left_w2")]
    clip = next(a["clip"] for a in anim["animations"] if a["path"].endswith("/left_w2"))
    tracks = {t["name"]: t["keys"] for t in clip["tracks"]}
    assert clip["fps"] == 30.0 and tracks[".position"][-1]["time"] == len(baxter_plan.path) - 1
    np.testing.assert_allclose(tracks[".position"][-1]["value"], oMi.translation, atol=1e-5)
    np.testing.assert_allclose(_quat_xyzw_to_matrix(tracks[".quaternion"][-1]["value"]), oMi.rotation, atol=1e-5)


def test_scene_locked_joints_at_their_values(tmp_path):
    locked = {"right_s0": 0.6, "right_e1": 1.1, "head_pan": -0.4}
    robot = Robot.from_example("baxter", locked=locked)
    q0 = np.clip(Q0, robot.lower, robot.upper)
    path = np.linspace(q0, q0 + 0.2, 5)
    plan = _interpolated_plan(robot, path)
    scene = replay.scene_commands(plan, robot)
    cmds = _commands(scene)
    model = robot.full_model
    data = model.createData()
    q_full = pin.neutral(model)
    for name, value in locked.items():
        q_full[model.idx_qs[model.getJointId(name)]] = value
    for name, value in zip(robot.joint_names, q0, strict=True):
        q_full[model.idx_qs[model.getJointId(name)]] = value
    pin.forwardKinematics(model, data, q_full)
    for name in ("right_e1", "right_w2", "head_pan"):
        drawn = _matrix(cmds[("set_transform", f"/planner/robot/{name}")])
        np.testing.assert_allclose(drawn, data.oMi[model.getJointId(name)].homogeneous, atol=1e-6)


def test_scene_primitives_and_frame_subsampling(two_link, two_link_plan):
    scene = replay.scene_commands(two_link_plan, two_link, max_frames=4)
    kinds = sorted(
        c["object"]["geometries"][0]["type"]
        for c in scene.commands
        if c["type"] == "set_object" and c["path"].startswith("/planner/robot/")
    )
    assert kinds == ["BoxGeometry", "BoxGeometry", "BoxGeometry", "CylinderGeometry", "SphereGeometry"]
    assert scene.meshes == {} and scene.frames == 4
    anim = _commands(scene)[("set_animation", "")]
    tip = next(a["clip"] for a in anim["animations"] if a["path"] == "/planner/tip")
    last = tip["tracks"][0]["keys"][-1]["value"]
    np.testing.assert_allclose(last, two_link.fk(two_link_plan.q_final)[:3, 3], atol=1e-6)  # base = world here


# ------------------------------------------------------------------------------- the HTML file


def test_html_file_is_self_contained_and_deduplicated(baxter, baxter_plan, baxter_html):
    info, seconds = baxter_html
    html = info.path.read_text(encoding="utf-8")
    assert info.size_bytes == os.path.getsize(info.path)
    # One frame per plan configuration at 30 frames per second: the plan's own length fixes both.
    assert info.frames == len(baxter_plan.path) > 10
    assert info.duration == pytest.approx((len(baxter_plan.path) - 1) / 30.0, rel=1e-12)
    # no external resources: every script is inline, no stylesheet links, no http(s) src/href
    assert re.search(r"<script[^>]*\bsrc=", html) is None
    assert re.search(r"<link\b", html) is None
    assert re.search(r"""(src|href)\s*=\s*["']https?://""", html) is None
    # each distinct mesh file is embedded once, and decompresses to the file's bytes
    visual = pin.buildGeomFromUrdf(
        baxter.full_model, str(baxter.urdf_path), pin.VISUAL, package_dirs=replay._package_dirs(baxter)
    )
    files = {g.meshPath for g in visual.geometryObjects if g.meshPath.lower().endswith(".dae")}
    uses = sum(g.meshPath.lower().endswith(".dae") for g in visual.geometryObjects)
    meshes = _embedded(html, "planner-meshes")
    assert info.meshes == len(meshes) == len(files) < uses == info.mesh_uses
    digests = {hashlib.sha256(Path(f).read_bytes()).hexdigest()[:20]: f for f in files}
    assert set(meshes) == set(digests)
    for key, mesh in meshes.items():
        assert gzip.decompress(base64.b64decode(mesh["data"])) == Path(digests[key]).read_bytes()
        assert html.count(mesh["data"][1000:1100]) == 1
    # far smaller than the meshes embedded once per use, uncompressed
    naive = sum(os.path.getsize(g.meshPath) for g in visual.geometryObjects if g.meshPath.lower().endswith(".dae"))
    assert info.size_bytes < 0.4 * naive
    assert seconds < 60
    # no temporary files left behind
    assert sorted(p.name for p in info.path.parent.iterdir()) == [info.path.name]


def test_html_uncompressed_option(two_link, two_link_plan, tmp_path):
    info = replay.save_html(two_link_plan, two_link, tmp_path / "sub" / "r.html", compress=False, autoplay=False)
    html = info.path.read_text()
    commands = _embedded(html, "planner-commands")
    anim = next(c for c in commands if c["type"] == "set_animation")
    assert anim["options"]["play"] is False
    assert info.meshes == 0 and info.size_bytes < 1.2e6
    umask = os.umask(0o022)
    os.umask(umask)
    assert (info.path.stat().st_mode & 0o777) == 0o666 & ~umask  # shareable, like any new file


def test_save_html_errors(baxter, baxter_plan, two_link, two_link_plan, tmp_path, monkeypatch):
    with pytest.raises(InvalidOptionError, match="must end in .html"):
        replay.save_html(baxter_plan, baxter, tmp_path / "replay.txt")
    with pytest.raises(InvalidOptionError, match=r"plan's joints \['left_s0'"):
        replay.save_html(baxter_plan, two_link, tmp_path / "r.html")
    with pytest.raises(InvalidOptionError, match="fps = 0"):
        replay.save_html(two_link_plan, two_link, tmp_path / "r.html", fps=0)
    with pytest.raises(InvalidOptionError, match="max_frames = 1"):
        replay.save_html(two_link_plan, two_link, tmp_path / "r.html", max_frames=1)
    with pytest.raises(InvalidOptionError, match="must be a planner.result.Plan"):
        replay.save_html("plan.json", two_link, tmp_path / "r.html")
    with pytest.raises(InvalidOptionError, match="has no 'full_model'"):
        replay.save_html(two_link_plan, object(), tmp_path / "r.html")
    real = replay.importlib.util.find_spec
    monkeypatch.setattr(replay.importlib.util, "find_spec", lambda name: None if name == "meshcat" else real(name))
    with pytest.raises(MissingExtraError, match=r"pip install 'sclerp-planner\[viz\]'"):
        replay.save_html(two_link_plan, two_link, tmp_path / "r.html")
    with pytest.raises(PlannerError, match=r"\[viz\]"):
        replay.LiveViewer()
    assert not list(tmp_path.iterdir())


def test_missing_mesh_is_a_replay_error(tmp_path, two_link_plan):
    urdf = TWO_LINK_URDF.replace('<box size="0.2 0.2 0.1"/>', '<mesh filename="package://nowhere/base.dae"/>')
    path = tmp_path / "broken.urdf"
    path.write_text(urdf)
    robot = Robot.from_urdf(path, tip="tip")
    with pytest.raises(replay.ReplayError, match="cannot load the visual geometry"):
        replay.save_html(two_link_plan, robot, tmp_path / "r.html")


def _interpolated_plan(robot: Robot, path: np.ndarray) -> Plan:
    poses = np.array([robot.fk(q) for q in path])
    zeros = np.zeros(len(path))
    return Plan(
        path=path,
        poses=poses,
        goal=poses[-1],
        position_errors=zeros,
        rotation_errors=zeros,
        status="converged",
        message="",
        joint_names=robot.joint_names,
        mode="default",
        options={},
        elapsed=0.0,
    )


# ------------------------------------------------------------------------------- live viewer


def _listening(port: int) -> set[str]:
    """Local addresses listening on ``port`` (from /proc/net/tcp and tcp6)."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not os.path.exists(table):
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            addr, state = fields[1], fields[3]
            host, hexport = addr.rsplit(":", 1)
            if state == "0A" and int(hexport, 16) == port:
                found.add(host)
    return found


def _gone(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] == "Z"


def _wait_gone(pid: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if _gone(pid):
            return True
        time.sleep(0.1)
    return _gone(pid)


def test_live_viewer_binds_loopback_and_stops(two_link, two_link_plan, tmp_path):
    log = tmp_path / "server.log"
    with replay.show(two_link_plan, two_link, log_path=log) as viewer:
        pid = viewer.pid
        web_port = int(viewer.url.rsplit(":", 1)[1].split("/")[0])
        zmq_port = int(viewer.zmq_url.rsplit(":", 1)[1])
        assert viewer.url.startswith("http://127.0.0.1:")
        assert _listening(web_port) == {"0100007F"}, "the web server must listen on 127.0.0.1 only"
        assert _listening(zmq_port) == {"0100007F"}, "the command socket must listen on 127.0.0.1 only"
        assert viewer.ping() == viewer.url
        with urllib.request.urlopen(viewer.url, timeout=5) as page:
            assert b"MeshCat.Viewer" in page.read()
    assert _wait_gone(pid, 5.0), f"server {pid} still running after close()"
    assert not viewer.alive
    with pytest.raises(replay.ReplayError, match="is not running"):
        viewer.ping()


def test_live_server_dies_with_its_parent(tmp_path):
    """SIGKILL the process that started the server: the server must not stay behind as an orphan."""
    script = textwrap.dedent("""
        import sys, time
        from planner.replay import LiveViewer
        v = LiveViewer()
        print(v.pid, flush=True)
        time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        line = parent.stdout.readline()
        server_pid = int(line)
        assert not _gone(server_pid)
    finally:
        parent.kill()
        parent.wait(timeout=10)
        parent.stdout.close()
    assert _wait_gone(server_pid, 5.0), f"server {server_pid} outlived its parent"
    _assert_workdir_cleaned_up_next_time(parent.pid)


def _assert_workdir_cleaned_up_next_time(parent_pid: int) -> None:
    """A killed viewer's ``planner-meshcat-PID-*`` folder is removed by the next viewer's start."""
    import tempfile

    left = list(Path(tempfile.gettempdir()).glob(f"planner-meshcat-{parent_pid}-*"))
    assert len(left) == 1, left  # SIGKILL/SIGTERM without a handler: nothing could remove it
    assert left[0] in replay.remove_stale_workdirs()  # what LiveViewer() does first
    assert not left[0].exists()


# ------------------------------------------------------------------------------- real browser

REASON = browser.missing()
needs_browser = pytest.mark.skipif(REASON is not None, reason=f"browser test: {REASON}")


def _robot_pixels(img: np.ndarray) -> np.ndarray:
    """Mask of Baxter's red links (URDF colour 0.5 0.1 0.1, lit) — never in the blue background."""
    rgb = img[..., :3].astype(int)
    return (rgb[..., 0] > rgb[..., 1] + 40) & (rgb[..., 0] > rgb[..., 2] + 40)


_PROJECT = """
var names = arguments[0], out = {};
var canvas = viewer.renderer.domElement;
names.forEach(function (n) {
  var v = new MeshCat.THREE.Vector3();
  viewer.scene_tree.find(["planner", "robot", n]).object.getWorldPosition(v);
  v.project(viewer.camera);
  out[n] = [(v.x + 1) / 2 * canvas.width, (1 - v.y) / 2 * canvas.height];
});
return out;
"""


@pytest.mark.browser
@needs_browser
def test_html_replay_draws_and_moves_in_chromium(baxter_html):
    info, _ = baxter_html

    def session(driver):
        t0 = time.monotonic()
        driver.get(info.path.resolve().as_uri())
        state = browser.wait_for(
            driver, "window.plannerReplay && (plannerReplay.ready || plannerReplay.error) && plannerReplay", timeout=45
        )
        assert state and state["error"] is None and state["ready"], state
        driver.execute_script("viewer.animator.pause(); viewer.animator.seek(0);")
        start = browser.data_url_to_array(driver.execute_script("return viewer.capture_image();"))
        at_start = driver.execute_script(_PROJECT, ["left_w2", "right_w2"])
        driver.execute_script("viewer.animator.seek(viewer.animator.duration);")
        end = browser.data_url_to_array(driver.execute_script("return viewer.capture_image();"))
        at_end = driver.execute_script(_PROJECT, ["left_w2", "right_w2"])
        duration = driver.execute_script("return viewer.animator.duration;")
        return start, end, at_start, at_end, duration, time.monotonic() - t0

    start, end, at_start, at_end, duration, seconds = browser.run(session, width=900, height=700, timeout=80)
    assert duration == pytest.approx(info.duration, abs=1e-6)
    h, w = start.shape[:2]
    assert h > 300 and w > 600
    # the canvas is not blank: the background gradient is there, and so are the robot's red links
    background = start[5, w // 2, :3].astype(int)
    assert background[2] > background[0] + 50, f"expected MeshCat's blue background, got {background}"
    assert _robot_pixels(start).sum() > 2000 and _robot_pixels(end).sum() > 2000
    # the planned arm moved: its wrist moved on screen, and pixels changed around it ...
    (x0, y0), (x1, y1) = at_start["left_w2"], at_end["left_w2"]
    assert np.hypot(x1 - x0, y1 - y0) > 10
    changed = np.abs(start[..., :3].astype(int) - end[..., :3].astype(int)).sum(axis=2) > 40
    rows = slice(int(max(min(y0, y1) - 60, 0)), int(max(y0, y1) + 60))
    cols = slice(int(max(min(x0, x1) - 60, 0)), int(max(x0, x1) + 60))
    box = changed[rows, cols]
    assert box.sum() > 300, f"only {box.sum()} pixels changed around the left wrist"
    # ... while the locked right arm stayed where it was
    assert at_start["right_w2"] == pytest.approx(at_end["right_w2"], abs=1e-6)
    xr, yr = (int(v) for v in at_start["right_w2"])
    still = changed[max(yr - 25, 0) : yr + 25, max(xr - 25, 0) : xr + 25]
    assert still.sum() < 0.05 * still.size
    assert seconds < 80


@pytest.mark.browser
@needs_browser
def test_live_viewer_survives_browser_disconnects(two_link, two_link_plan):
    with replay.show(two_link_plan, two_link) as viewer:

        def session(driver):
            driver.get(viewer.url)
            ok = browser.wait_for(
                driver,
                "window.viewer && viewer.scene_tree.children.planner !== undefined"
                " && viewer.scene_tree.children.planner.children.robot !== undefined",
                timeout=30,
            )
            return bool(ok), driver.execute_script("return viewer.animator.duration;")

        for _ in range(3):  # open, receive the scene, disconnect (the driver quits)
            ok, duration = browser.run(session, timeout=45)
            assert ok and duration == pytest.approx((len(two_link_plan.path) - 1) / 30.0, abs=1e-6)
        started = time.monotonic()
        assert viewer.ping() == viewer.url
        with urllib.request.urlopen(viewer.url, timeout=5) as page:
            assert page.status == 200
        assert time.monotonic() - started < 5
        scene = viewer.display(two_link_plan, two_link)  # still takes commands
        assert scene.frames == len(two_link_plan.path)
        pid = viewer.pid
    assert _wait_gone(pid, 5.0)


def test_sigterm_kills_server_via_parent_watch(tmp_path):
    """A parent stopped by SIGTERM (no atexit) does not leave its server behind either."""
    script = textwrap.dedent("""
        import time
        from planner.replay import LiveViewer
        v = LiveViewer()
        print(v.pid, flush=True)
        time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        server_pid = int(parent.stdout.readline())
    finally:
        parent.send_signal(signal.SIGTERM)
        parent.wait(timeout=10)
        parent.stdout.close()
    assert _wait_gone(server_pid, 5.0)
    _assert_workdir_cleaned_up_next_time(parent.pid)
