"""URDF loading: malformed and huge files, mimic joints, argument checks, the example robots.

References, independent of ``planner.urdf`` and ``planner.robot``:
    * the line of a bad element is found by searching the test's own URDF text;
    * forward kinematics of a URDF is composed here from the file read with ``xml.etree``
      (origin · joint motion, rpy = Rz·Ry·Rx, Rodrigues' formula), with each ``<mimic>`` rule
      q = multiplier · q_leader + offset applied; Jacobians are finite differences of it;
    * Pinocchio's own URDF parser (``pin.buildModelFromUrdf``) for the joints, limits and
      links of every example-robot-data URDF, and its joint tree for the arms' chain lengths;
    * ``sys.modules`` of a fresh process for what loading a robot imports.
"""

from __future__ import annotations

import math
import pickle
import re
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from planner import Robot, plan
from planner.errors import PlannerError, RobotError
from planner.robot import ARM_MIN_JOINTS, DEFAULT_TIPS, example_names, example_robots, example_urdf_path
from planner.urdf import MAX_URDF_BYTES, MAX_URDF_DOF, MAX_URDF_LINKS, read_urdf

MIMIC_URDF = Path(__file__).resolve().parents[1] / "urdf" / "mimic_arm.urdf"


# ---------------------------------------------------------------------------------------
# An independent URDF forward kinematics (xml.etree + numpy), with mimic joints
# ---------------------------------------------------------------------------------------
def _rpy(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _motion(jtype: str, axis: np.ndarray, value: float) -> np.ndarray:
    M = np.eye(4)
    u = axis / np.linalg.norm(axis)
    if jtype == "prismatic":
        M[:3, 3] = value * u
    elif jtype in ("revolute", "continuous"):
        K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
        M[:3, :3] = np.eye(3) + math.sin(value) * K + (1 - math.cos(value)) * K @ K
    return M


def etree_fk(path: Path, tip: str, values: dict[str, float], mimic: bool = True) -> np.ndarray:
    """Pose (4, 4) of link ``tip`` in the root frame; ``values`` by joint name (others 0).

    Mimic joints follow their rule, or with ``mimic=False`` take ``values`` like the others.
    """
    root = ET.parse(path).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    by_child = {j.find("child").get("link"): j for j in joints.values()}

    def value(joint: ET.Element) -> float:
        rule = joint.find("mimic")
        if rule is not None and mimic:
            leader = joints[rule.get("joint")]
            return float(rule.get("multiplier", "1")) * value(leader) + float(rule.get("offset", "0"))
        return float(values.get(joint.get("name"), 0.0))

    chain = []
    link = tip
    while link in by_child:
        chain.append(by_child[link])
        link = by_child[link].find("parent").get("link")
    T = np.eye(4)
    for joint in reversed(chain):
        origin = joint.find("origin")
        xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()] if origin is not None else [0, 0, 0]
        rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()] if origin is not None else [0, 0, 0]
        offset = np.eye(4)
        offset[:3, :3], offset[:3, 3] = _rpy(*rpy), xyz
        axis_el = joint.find("axis")
        axis = (
            np.array([float(v) for v in axis_el.get("xyz").split()]) if axis_el is not None else np.array([1.0, 0, 0])
        )
        T = T @ offset @ _motion(joint.get("type"), axis, value(joint))
    return T


def _twist(dT: np.ndarray, T: np.ndarray) -> np.ndarray:
    M = dT @ np.linalg.inv(T)
    return np.array([M[0, 3], M[1, 3], M[2, 3], M[2, 1], M[0, 2], M[1, 0]])


# ---------------------------------------------------------------------------------------
# Mimic joints
# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def mimic_arm() -> Robot:
    return Robot.from_urdf(MIMIC_URDF, tip="tool")


def test_mimic_joints_follow_their_leaders_in_fk(mimic_arm):
    assert mimic_arm.joint_names == ("j1_yaw", "j2_shoulder", "j4_slide", "j6_roll")
    assert mimic_arm.mimic_joints == {"j3_elbow": ("j2_shoulder", -0.5, 0.2), "j5_extend": ("j4_slide", 2.0, 0.01)}
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = rng.uniform([-3, -2, -0.3, -4], [3, 2, 0.5, 4])  # beyond the limits too: FK must not care
        expected = etree_fk(MIMIC_URDF, "tool", dict(zip(mimic_arm.joint_names, q)))
        np.testing.assert_allclose(mimic_arm.fk(q), expected, atol=1e-12)
        np.testing.assert_allclose(mimic_arm.fk_jacobian(q)[0], expected, atol=1e-12)


def test_a_model_without_the_mimic_rule_would_be_far_off(mimic_arm):
    """What the loader did before (the followers held at 0) is what the independent FK tells apart."""
    q = np.array([0.3, 1.0, 0.15, 0.2])
    values = dict(zip(mimic_arm.joint_names, q))
    with_rule = etree_fk(MIMIC_URDF, "tool", values)
    frozen = etree_fk(MIMIC_URDF, "tool", values, mimic=False)
    assert np.linalg.norm(with_rule[:3, 3] - frozen[:3, 3]) > 0.05
    np.testing.assert_allclose(mimic_arm.fk(q), with_rule, atol=1e-12)


def test_mimic_jacobian_matches_finite_differences_of_the_independent_fk(mimic_arm):
    rng = np.random.default_rng(4)
    h = 1e-6
    for _ in range(5):
        q = rng.uniform(mimic_arm.sampling_bounds()[0], mimic_arm.sampling_bounds()[1])

        def fk(x):
            return etree_fk(MIMIC_URDF, "tool", dict(zip(mimic_arm.joint_names, x)))

        T = fk(q)
        cols = []
        for i in range(mimic_arm.n):
            e = np.zeros(mimic_arm.n)
            e[i] = h
            cols.append(_twist((fk(q + e) - fk(q - e)) / (2 * h), T))
        J_fd = np.column_stack(cols)
        np.testing.assert_allclose(mimic_arm.jacobian(q), J_fd, atol=1e-8)
        J_tip = mimic_arm.fk_tip_jacobian(q)[1]
        np.testing.assert_allclose(J_tip[3:], J_fd[3:], atol=1e-8)


def test_leader_limits_keep_the_follower_inside_its_own(mimic_arm):
    # j3_elbow = -0.5 j2 + 0.2 must stay in its URDF limits [-0.3, 0.5]: j2 in [-0.6, 1.0], inside j2's [-1.5, 1.5].
    k = mimic_arm.joint_names.index("j2_shoulder")
    lo, hi = mimic_arm.lower[k], mimic_arm.upper[k]
    assert sorted([-0.5 * lo + 0.2, -0.5 * hi + 0.2]) == pytest.approx([-0.3, 0.5], abs=1e-12)
    assert -1.5 <= lo and hi <= 1.5
    # j5_extend = 2 j4 + 0.01 in [0, 0.5] allows j4 in [-0.005, 0.245]: j4's own [0, 0.2] is tighter and stays.
    k4 = mimic_arm.joint_names.index("j4_slide")
    assert (mimic_arm.lower[k4], mimic_arm.upper[k4]) == (0.0, 0.2)
    # the full model keeps the URDF's limits
    full = mimic_arm.full_model
    i = full.idx_qs[full.getJointId("j2_shoulder")]
    assert (full.lowerPositionLimit[i], full.upperPositionLimit[i]) == (-1.5, 1.5)


def test_locked_leader_locks_its_follower():
    robot = Robot.from_urdf(
        MIMIC_URDF, tip="tool", joints=["j1_yaw", "j4_slide", "j6_roll"], locked={"j2_shoulder": 0.3}
    )
    assert robot.joint_names == ("j1_yaw", "j4_slide", "j6_roll")
    assert robot.locked["j3_elbow"] == pytest.approx(-0.5 * 0.3 + 0.2, abs=1e-15)
    q = np.array([0.4, 0.1, -0.7])
    expected = etree_fk(MIMIC_URDF, "tool", {"j1_yaw": 0.4, "j2_shoulder": 0.3, "j4_slide": 0.1, "j6_roll": -0.7})
    np.testing.assert_allclose(robot.fk(q), expected, atol=1e-12)
    # a consistent follower value is accepted (as robot.locked, saved in a plan file, gives back)
    again = Robot.from_urdf(MIMIC_URDF, tip="tool", joints=list(robot.joint_names), locked=robot.locked)
    np.testing.assert_allclose(again.fk(q), expected, atol=1e-12)


def test_mimic_joint_errors():
    with pytest.raises(RobotError, match=r"'j3_elbow' is a mimic joint .*moves with 'j2_shoulder'"):
        Robot.from_urdf(MIMIC_URDF, tip="tool", joints=["j1_yaw", "j3_elbow"])
    with pytest.raises(RobotError, match=r"'j3_elbow' is a mimic joint .* of planned joint 'j2_shoulder'"):
        Robot.from_urdf(MIMIC_URDF, tip="tool", locked={"j3_elbow": 0.1})
    with pytest.raises(RobotError, match=r"'j3_elbow' is a mimic joint .*it is at 0.05, not 0.4; lock 'j2_shoulder'"):
        Robot.from_urdf(MIMIC_URDF, tip="tool", joints=["j1_yaw"], locked={"j2_shoulder": 0.3, "j3_elbow": 0.4})


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (('<mimic joint="j2_shoulder"', '<mimic joint="nowhere"'), r"'j3_elbow' on the chain mimics joint 'nowhere'"),
        (('<mimic joint="j2_shoulder"', '<mimic joint="tool_joint"'), r"mimics joint 'tool_joint', which is a fixed"),
        (('<mimic joint="j2_shoulder"', '<mimic joint="j5_extend"'), r"which is a mimic joint itself"),
    ],
)
def test_chain_mimic_needs_a_real_leader(tmp_path, change, message):
    text = MIMIC_URDF.read_text().replace(*change)
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    line = _line_of(text, '<joint name="j3_elbow"')
    with pytest.raises(RobotError, match=message) as info:
        Robot.from_urdf(path, tip="tool")
    assert f"{path}:{line}:" in str(info.value)


def test_mimic_robot_pickles(mimic_arm):
    """Pinocchio 4.1 pickles mimic joints into a model that crashes; the robot rebuilds instead."""
    copy = pickle.loads(pickle.dumps(mimic_arm))
    q = np.array([0.2, 0.5, 0.1, 1.0])
    np.testing.assert_allclose(
        copy.fk(q), etree_fk(MIMIC_URDF, "tool", dict(zip(mimic_arm.joint_names, q))), atol=1e-12
    )
    np.testing.assert_array_equal(copy.jacobian(q), mimic_arm.jacobian(q))
    np.testing.assert_array_equal(copy.upper, mimic_arm.upper)
    k = copy.model.idx_qs[copy.model.getJointId("j2_shoulder")]
    assert copy.model.upperPositionLimit[k] == pytest.approx(1.0)


def test_plan_on_the_mimic_arm_reaches_an_independent_goal(mimic_arm):
    q0 = np.array([0.1, 0.2, 0.05, 0.0])
    q_goal = np.array([0.6, 0.7, 0.15, 0.5])
    goal = etree_fk(MIMIC_URDF, "tool", dict(zip(mimic_arm.joint_names, q_goal)))
    result = plan(mimic_arm, q0, goal)
    assert result.converged, result.message
    final = etree_fk(MIMIC_URDF, "tool", dict(zip(mimic_arm.joint_names, result.path[-1])))
    assert np.linalg.norm(final[:3, 3] - goal[:3, 3]) <= result.options["position_tolerance"]
    elbow = -0.5 * result.path[:, 1] + 0.2  # the follower, by the URDF's rule, inside its own limits
    assert np.all(elbow >= -0.3 - 1e-9) and np.all(elbow <= 0.5 + 1e-9)


# ---------------------------------------------------------------------------------------
# Malformed URDFs: what is wrong and where
# ---------------------------------------------------------------------------------------
GOOD = """<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"/>
  <link name="l1"/>
  <link name="l2"/>
  <joint name="j1" type="revolute">
    <parent link="base"/>
    <child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/>
    <child link="l2"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/>
  </joint>
</robot>
"""


def _line_of(text: str, marker: str, nth: int = 0) -> int:
    """1-based line of the ``nth`` occurrence of ``marker`` in ``text``."""
    start = -1
    for _ in range(nth + 1):
        start = text.index(marker, start + 1)
    return text[:start].count("\n") + 1


# (name, replacements in GOOD, marker of the bad line, which occurrence of it, message fragments)
MALFORMED = [
    (
        "nan limit",
        [('upper="2"', 'upper="nan"')],
        'upper="nan"',
        0,
        ["joint 'j2'", "<limit upper> = 'nan' is not finite"],
    ),
    ("inf limit", [('lower="-1"', 'lower="-inf"')], 'lower="-inf"', 0, ["joint 'j1'", "'-inf' is not finite"]),
    (
        "inverted limits",
        [('lower="-2" upper="2"', 'lower="2" upper="-2"')],
        'lower="2"',
        0,
        ["joint 'j2'", "lower limit 2 is above upper limit -2"],
    ),
    ("zero axis", [('<axis xyz="0 1 0"/>', '<axis xyz="0 0 0"/>')], 'xyz="0 0 0"', 0, ["joint 'j2'", "zero <axis"]),
    (
        "negative velocity",
        [('upper="2" effort="1" velocity="1"', 'upper="2" effort="1" velocity="-3"')],
        'velocity="-3"',
        0,
        ["joint 'j2'", 'velocity="-3"> is negative'],
    ),
    ("negative effort", [('effort="1"', 'effort="-1"')], 'effort="-1"', 0, ["joint 'j1'", "is negative"]),
    (
        "duplicate link",
        [('<link name="l2"/>', '<link name="l1"/>')],
        '<link name="l1"/>',
        1,
        ["link 'l1' is defined twice (lines 4 and 5)"],
    ),
    (
        "duplicate joint",
        [('<joint name="j2"', '<joint name="j1"')],
        '<joint name="j1"',
        1,
        ["joint 'j1' is defined twice"],
    ),
    (
        "missing child",
        [('<child link="l2"/>', '<child link="l9"/>')],
        '<joint name="j2"',
        0,
        ["joint 'j2': its child link 'l9' is not defined"],
    ),
    ("no child element", [('<child link="l2"/>', "")], '<joint name="j2"', 0, ["joint 'j2' has no <child"]),
    (
        "unknown type",
        [('name="j2" type="revolute"', 'name="j2" type="hinge"')],
        '<joint name="j2"',
        0,
        ["joint 'j2' has unknown type 'hinge'; valid types are: revolute, continuous"],
    ),
    (
        "revolute without limit",
        [('<limit lower="-2" upper="2" effort="1" velocity="1"/>', "")],
        '<joint name="j2"',
        0,
        ["joint 'j2' is revolute but has no <limit>"],
    ),
    (
        "limit without velocity",
        [('upper="2" effort="1" velocity="1"', 'upper="2" effort="1"')],
        'upper="2"',
        0,
        ["<limit> has no velocity attribute"],
    ),
    ("origin of two numbers", [('xyz="0.3 0 0"', 'xyz="0.3 0"')], 'xyz="0.3 0"', 0, ["must be three numbers"]),
    (
        "origin not a number",
        [('xyz="0.3 0 0"', 'xyz="0.3 a 0"')],
        'xyz="0.3 a 0"',
        0,
        ["joint 'j2': <origin xyz> = 'a' is not a number"],
    ),
    (
        "cycle",
        [('<parent link="base"/>', '<parent link="l2"/>')],
        '<joint name="j1"',
        0,
        ["joints 'j1', 'j2' form a cycle: l2 → l1 → l2"],
    ),
    (
        "child of two joints",
        [('<parent link="l1"/>', '<parent link="base"/>'), ('<child link="l2"/>', '<child link="l1"/>')],
        '<joint name="j2"',
        0,
        ["link 'l1' is the child of two joints, 'j1' (line 6) and 'j2'"],
    ),
    (
        "parent is child",
        [('<parent link="l1"/>', '<parent link="l2"/>')],
        '<joint name="j2"',
        0,
        ["joint 'j2' has link 'l2' as both parent and child"],
    ),
    ("no robot name", [('<robot name="two_link">', "<robot>")], "<robot>", 0, ["<robot> element has no name"]),
    (
        "not a robot",
        [('<robot name="two_link">', '<sdf name="two_link">'), ("</robot>", "</sdf>")],
        "<sdf",
        0,
        ["not a URDF file: the root element is <sdf>, expected <robot>"],
    ),
    (
        "xacro",
        [('<link name="l2"/>', '<xacro:property name="x" value="1"/><link name="l2"/>')],
        "<xacro:",
        0,
        ["this is a xacro file; expand it first"],
    ),
    (
        "entity",
        [('<?xml version="1.0"?>', '<?xml version="1.0"?>\n<!DOCTYPE r [<!ENTITY a "aaaa">]>')],
        "<!ENTITY",
        0,
        ["declares the XML entity 'a'"],
    ),
    (
        "broken xml",
        [('<link name="l2"/>', '<link name="l2">')],
        "</robot>",
        0,
        ["the XML is malformed (mismatched tag"],
    ),
]


@pytest.mark.parametrize(
    ("changes", "marker", "nth", "fragments"), [c[1:] for c in MALFORMED], ids=[c[0] for c in MALFORMED]
)
def test_malformed_urdf_says_what_and_where(tmp_path, capfd, changes, marker, nth, fragments):
    text = GOOD
    for old, new in changes:
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "bad.urdf"
    path.write_text(text)
    with pytest.raises(RobotError) as info:
        Robot.from_urdf(path, tip="l2")
    message = str(info.value)
    assert f"{path}:{_line_of(text, marker, nth)}:" in message, message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
    assert capfd.readouterr().err == ""  # nothing from urdfdom on the native stderr


def test_second_root_and_encoding_and_non_xml(tmp_path, capfd):
    path = tmp_path / "bad.urdf"
    path.write_text(GOOD.replace('<link name="l2"/>', '<link name="l2"/>\n  <link name="stray"/>'))
    with pytest.raises(RobotError, match=r"has 2 root links, 'base' \(line 3\), 'stray' \(line 6\); expected one tree"):
        Robot.from_urdf(path, tip="l2")
    path.write_bytes(GOOD.encode("utf-16"))
    with pytest.raises(RobotError, match=r"UTF-16 or UTF-32 encoded; Pinocchio reads UTF-8 only"):
        Robot.from_urdf(path, tip="l2")
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(1, 256)) * 4)
    with pytest.raises(RobotError, match=rf"{re.escape(str(path))}:1: not a URDF file: the XML is malformed"):
        Robot.from_urdf(path, tip="l2")
    path.write_text("")
    with pytest.raises(RobotError, match=r"malformed \(no element found"):
        Robot.from_urdf(path, tip="l2")
    with pytest.raises(RobotError, match=r"is a folder"):
        Robot.from_urdf(tmp_path, tip="l2")
    assert capfd.readouterr().err == ""


def test_what_only_urdfdom_checks_is_reported_with_its_words(tmp_path, capfd):
    """A <dynamics> damping that is not a number: planner.urdf does not read it; urdfdom's reason is in the error."""
    path = tmp_path / "bad.urdf"
    path.write_text(GOOD.replace('<axis xyz="0 1 0"/>', '<axis xyz="0 1 0"/><dynamics damping="soft"/>'))
    with pytest.raises(RobotError, match=r"Pinocchio cannot build a model .*urdfdom: .*damping"):
        Robot.from_urdf(path, tip="l2")
    assert capfd.readouterr().err == ""


def test_cli_malformed_urdf_is_one_line_with_the_place(tmp_path):
    path = tmp_path / "bad.urdf"
    text = GOOD.replace('upper="2"', 'upper="nan"')
    path.write_text(text)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "planner.cli",
            "plan",
            "--robot",
            str(path),
            "--tip",
            "l2",
            "--goal",
            "0.3,0,0.1,1,0,0,0",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("planner: error: "), proc.stderr
    line = _line_of(text, 'upper="nan"')
    assert f"{path}:{line}: joint 'j2'" in lines[0]


# ---------------------------------------------------------------------------------------
# Huge files: refused at once, bounded time
# ---------------------------------------------------------------------------------------
def _links_urdf(n: int, chain: bool = False, revolute_every: int = 1) -> str:
    """A URDF of ``n`` links: a star around l0, or a chain; every ``revolute_every``-th joint revolute, others fixed."""
    parts = ['<?xml version="1.0"?>\n<robot name="huge">\n<link name="l0"/>\n']
    for i in range(1, n):
        parent = f"l{i - 1}" if chain else "l0"
        jtype = "revolute" if i % revolute_every == 0 else "fixed"
        parts.append(
            f'<link name="l{i}"/><joint name="j{i}" type="{jtype}"><parent link="{parent}"/><child link="l{i}"/>'
            f'<origin xyz="0 0 0.01"/><axis xyz="0 {i % 2} {1 - i % 2}"/>'
            '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>\n'
        )
    parts.append("</robot>\n")
    return "".join(parts)


def test_file_over_the_size_cap_is_refused_without_reading(tmp_path):
    path = tmp_path / "huge.urdf"
    with open(path, "w") as f:
        f.write('<?xml version="1.0"?>\n<robot name="huge">\n<link name="l0"/>\n<!--')
        f.write("x" * (MAX_URDF_BYTES + 1000))
        f.write("-->\n</robot>\n")
    start = time.perf_counter()
    with pytest.raises(RobotError, match=r"is 10.0 MB; the limit is 10 MB"):
        Robot.from_urdf(path, tip="l0")
    assert time.perf_counter() - start < 1.0


def test_too_many_links_are_refused_early(tmp_path):
    """Issue 11's 238k-link URDF: refused at the first link beyond the cap (the file is 48 MB there; here 9 MB)."""
    path = tmp_path / "many.urdf"
    text = _links_urdf(40_000, revolute_every=10**9)
    assert len(text) < MAX_URDF_BYTES
    path.write_text(text)
    start = time.perf_counter()
    with pytest.raises(RobotError) as info:
        Robot.from_urdf(path, tip="l5")
    assert time.perf_counter() - start < 2.0
    line = _line_of(text, f'<link name="l{MAX_URDF_LINKS}"/>')
    assert f"{path}:{line}: more than {MAX_URDF_LINKS} <link> elements" in str(info.value)


def test_deep_nesting_is_refused(tmp_path):
    path = tmp_path / "deep.urdf"
    path.write_text(
        '<robot name="d"><link name="a">' + "<visual>" * 100_000 + "</visual>" * 100_000 + "</link></robot>"
    )
    start = time.perf_counter()
    with pytest.raises(RobotError, match=r"deep.urdf:1: elements nest more than 64 deep"):
        Robot.from_urdf(path, tip="a")
    assert time.perf_counter() - start < 2.0


def test_a_chain_at_the_link_cap_loads_in_bounded_time(tmp_path):
    """1,000 links in one serial chain (Pinocchio's worst case below the cap), 9 of them revolute: FK is right."""
    path = tmp_path / "long.urdf"
    tip = f"l{MAX_URDF_LINKS - 1}"
    path.write_text(_links_urdf(MAX_URDF_LINKS, chain=True, revolute_every=100))
    start = time.perf_counter()
    robot = Robot.from_urdf(path, tip=tip)
    elapsed = time.perf_counter() - start
    assert robot.joint_names == tuple(f"j{i}" for i in range(100, MAX_URDF_LINKS, 100))
    assert elapsed < 30.0  # about 0.3 s here; the bound only catches a hang or a blow-up
    q = np.random.default_rng(5).uniform(-1, 1, robot.n)
    np.testing.assert_allclose(robot.fk(q), etree_fk(path, tip, dict(zip(robot.joint_names, q))), atol=1e-9)


def test_too_many_degrees_of_freedom_are_refused(tmp_path):
    """Pinocchio's Data is nv³ in size (300 joints: 1.7 GB): more than MAX_URDF_DOF is refused before it is built."""
    path = tmp_path / "dof.urdf"
    path.write_text(_links_urdf(MAX_URDF_DOF + 2))
    start = time.perf_counter()
    with pytest.raises(RobotError, match=rf"dof.urdf:2: the joints have {MAX_URDF_DOF + 1} degrees of freedom"):
        Robot.from_urdf(path, tip="l1")
    assert time.perf_counter() - start < 2.0
    path.write_text(_links_urdf(MAX_URDF_DOF + 1))  # at the cap: loads
    assert Robot.from_urdf(path, tip="l1").n == 1


# ---------------------------------------------------------------------------------------
# Arguments of the wrong type
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"locked": {"left_w2": float("nan")}}, r"locked value of joint 'left_w2' is nan; expected a finite number"),
        ({"locked": {"head_pan": "0.3"}}, r"locked value of joint 'head_pan' is '0.3'; expected a finite number"),
        ({"locked": "abc"}, r"locked must be a dict of joint values.*got 'abc'"),
        ({"locked": {3: 0.1}}, r"locked: joint names must be str; got 3"),
        ({"locked": {"left_w22": 0.1}}, r"locked joint 'left_w22' not found; did you mean 'left_w2'"),
        ({"joints": "left_s0"}, r"joints must be a list of names.*got 'left_s0'"),
        ({"joints": ["left_s0", 1]}, r"joints must be names \(str\); got 1"),
        ({"tip": 3}, r"tip must be a frame name \(a non-empty str\); got 3"),
        ({"tip": ""}, r"tip must be a frame name"),
        ({"base": ["torso"]}, r"base must be a frame name.*\['torso'\]"),
    ],
)
def test_wrong_argument_types_are_robot_errors(kwargs, message):
    kwargs = {"tip": "left_gripper"} | kwargs
    urdf, package_dir = example_urdf_path("baxter")
    with pytest.raises(RobotError, match=message):
        Robot.from_urdf(urdf, **kwargs)


def test_a_joint_named_like_a_link_is_a_clear_error():
    """so100's jaw joint and its gripper link are both 'gripper': Pinocchio 4.1 cannot lock that joint."""
    names = read_urdf(example_urdf_path("so100")[0])
    assert "gripper" in names.joints and "gripper" in names.link_lines
    with pytest.raises(RobotError, match=r"locked joint 'gripper' has the name of a link too"):
        Robot.from_example("so100")
    robot = Robot.from_example("so100", tip="jaw")  # planning that joint too works
    assert robot.joint_names[-1] == "gripper"


def test_a_planned_joint_without_range_is_warned_about(tmp_path, caplog):
    path = tmp_path / "arm.urdf"
    path.write_text(GOOD.replace('lower="-2" upper="2"', 'lower="0.5" upper="0.5"'))
    with caplog.at_level("WARNING", logger="planner.robot"):
        robot = Robot.from_urdf(path, tip="l2")
    assert robot.lower[1] == robot.upper[1] == 0.5
    assert "planned joint 'j2' has no range (lower = upper = 0.5)" in caplog.text


def test_wrong_path_and_package_dirs_types():
    with pytest.raises(RobotError, match=r"URDF path must be a file name .*got None"):
        Robot.from_urdf(None, tip="a")
    with pytest.raises(RobotError, match=r"package_dirs must be a list of folders; got 'pkg'"):
        Robot.from_urdf(MIMIC_URDF, tip="tool", package_dirs="pkg")
    with pytest.raises(RobotError, match=r"example robot name must be a str"):
        Robot.from_example(None)
    for bad in (None, 3, ["a"]):
        with pytest.raises(PlannerError):
            read_urdf(bad)


# ---------------------------------------------------------------------------------------
# Every example robot: planner.urdf agrees with Pinocchio's parser
# ---------------------------------------------------------------------------------------
def _example_files() -> list[tuple[str, Path]]:
    out = []
    for name in example_names():
        try:
            path = example_urdf_path(name)[0]
        except RobotError:
            continue
        if path.is_file():
            out.append((name, path))
    return out


def test_every_example_urdf_reads_like_pinocchio_reads_it():
    files = _example_files()
    assert len(files) >= 60
    for name, path in files:
        tree = read_urdf(path)
        model = pin.buildModelFromUrdf(str(path))
        movable = [j for j in tree.joints.values() if j.type != "fixed"]
        assert sorted(j.name for j in movable) == sorted(model.names[1:]), name
        bodies = {f.name for f in model.frames if f.type == pin.FrameType.BODY}
        assert set(tree.links) == bodies, name
        for joint in movable:
            if joint.type in ("revolute", "prismatic"):
                i = model.idx_qs[model.getJointId(joint.name)]
                assert (joint.lower, joint.upper) == (model.lowerPositionLimit[i], model.upperPositionLimit[i]), name
        text = path.read_text(errors="replace")
        for joint in movable[:3]:  # the <joint> tag that has this name and a type (ros2_control's have none)
            tags = re.finditer(r"<joint\b[^>]*>", text)
            m = next(t for t in tags if f'name="{joint.name}"' in t.group() and "type=" in t.group())
            assert text[: m.start()].count("\n") + 1 == joint.line, (name, joint.name)


def _longest_chain_by_pinocchio(path: Path) -> int:
    """Most non-mimic joints from the root to any joint, from Pinocchio's joint tree (parents)."""
    model = pin.buildModelFromUrdf(str(path))
    mimics = {j.get("name") for j in ET.parse(path).getroot().findall("joint") if j.find("mimic") is not None}
    depth = [0] * model.njoints
    for jid in range(1, model.njoints):
        depth[jid] = depth[model.parents[jid]] + (model.names[jid] not in mimics and model.nvs[jid] == 1)
    return max(depth)


def test_example_robots_marks_the_arms():
    import example_robot_data as erd

    robots = {r.name: r for r in example_robots()}
    assert sorted(robots) == example_names()
    for name, path in _example_files():
        robot = robots[name]
        fixed = not erd.ROBOTS[name].free_flyer
        assert robot.fixed_base == fixed
        if name in DEFAULT_TIPS:
            assert robot.arm and robot.default_tip == DEFAULT_TIPS[name]
        elif fixed:
            longest = _longest_chain_by_pinocchio(path)
            assert robot.arm == (longest >= ARM_MIN_JOINTS), name
            if robot.arm:
                assert robot.chain_joints == longest, name
                chain = Robot.from_example(name, tip=robot.chain_tip)
                assert chain.n == longest, name  # the suggested tip is at the end of that chain
        else:
            assert not robot.arm, name
    assert {"baxter", "panda", "ur5", "tiago", "talos_arm"} <= {n for n, r in robots.items() if r.arm}
    assert not {"allegro_left_hand", "anymal", "solo12", "talos", "double_pendulum"} & {
        n for n, r in robots.items() if r.arm
    }


def test_cli_robots_arms_filter(capsys):
    from planner.cli import main

    assert main(["robots", "--arms"]) == 0
    out = capsys.readouterr().out
    listed = [n for n in re.findall(r"^  (\S+)\s+arm\b", out, re.MULTILINE) if n != "name"]
    assert sorted(listed) == sorted(r.name for r in example_robots() if r.arm)
    assert re.search(r"^  tiago\s+arm\s+-\s+15 joints to hand_index_flex_3_link$", out, re.MULTILINE)
    assert main(["robots"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^  anymal\s+-\s+-$", out, re.MULTILINE)


# ---------------------------------------------------------------------------------------
# Start-up: loading a robot imports no mesh library
# ---------------------------------------------------------------------------------------
def test_loading_a_robot_does_not_import_yourdfpy_or_trimesh():
    code = (
        "import sys\nfrom planner import Robot, plan\nr = Robot.from_example('baxter')\n"
        "heavy = ('yourdfpy', 'trimesh', 'scipy', 'lxml', 'matplotlib', 'meshcat')\n"
        "print(sorted(m for m in heavy if m in sys.modules))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def test_startup_benchmark_table_agrees_with_its_numbers(tmp_path):
    """One round of scripts/benchmark_startup.py: its printed ratio is the ratio of its own medians."""
    import json
    import statistics

    out = tmp_path / "startup.json"
    script = Path(__file__).resolve().parents[1] / "scripts" / "benchmark_startup.py"
    proc = subprocess.run(
        [sys.executable, str(script), "--runs", "1", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    times = doc["times_s"]
    assert set(times) >= {"bare script", "planner plan (README main job)", "planner --help", "planner robots"}
    ratio = statistics.median(times["planner plan (README main job)"]) / statistics.median(times["bare script"])
    assert f"planner plan / bare script = {ratio:.2f}" in proc.stdout
    assert doc["bytecode_cached"] is True and "machine: " in proc.stdout


def test_too_many_xml_elements_are_refused(tmp_path):
    """A 10 MB file of empty elements inside one link: refused at the element cap, not parsed to the end."""
    from planner.urdf import MAX_XML_ELEMENTS

    path = tmp_path / "flat.urdf"
    path.write_text('<robot name="f">\n<link name="a">\n' + "<x/>" * (2 * MAX_XML_ELEMENTS) + "\n</link>\n</robot>\n")
    start = time.perf_counter()
    with pytest.raises(RobotError, match=rf"flat.urdf:3: more than {MAX_XML_ELEMENTS} XML elements"):
        Robot.from_urdf(path, tip="a")
    assert time.perf_counter() - start < 5.0
