"""The distance bounds of planner.bounds (and their compiled twins) against independent references.

What is checked: the segment bound (pair_rates) against coal's distances densely sampled along
random segments; the proxies (proxy_bounds) against coal's and analytic signed distances, in
and out of collision; motion_clearance, with its bounds carried from step to step, against dense
sampling of planner-like walks and of steps that graze an obstacle; the compiled twins against
the numpy functions and Pinocchio; the collision rows (distance_rows) against finite differences.

References: coal's distances computed here, through ``pin.computeDistances`` on the checker's own
geometry model with a fresh ``GeometryData`` whose GJK tolerance is 1e-9 (coal's default, 1e-6
relative, shows as ~1e-6 m of noise between nearby configurations); analytic signed distances of
spheres, boxes and cylinders; central finite differences of those distances; Pinocchio's
``computeJointJacobians`` (``data.oMi``, ``data.J``). The numpy functions are the reference of
the compiled ones (those tests are skipped without numba).

Two deviations found here, allowed for where they matter:

* coal 3's sphere–cylinder distance, when the sphere's centre is inside the cylinder, is always
  the way out through the side, −(R + r − ρ) (ρ the centre's distance from the axis), even where
  the way out through a cap is shorter (the true signed distance is then −(R + h − |z|)): coal
  reports a deeper penetration than the true one, and a valid lower bound can exceed coal's
  value. The proxy test compares those pairs with the analytic signed distance.
* the checker's own distances (coal's default tolerance, less ``collision.DISTANCE_SLACK`` =
  1e-6 m) can exceed the converged distance by a few 1e-6 m on pairs far apart
  (``test_distance_slack_covers_coal_error``, an expected failure): values derived from them are
  compared with ``COAL_ERROR`` of room.
"""

from __future__ import annotations

from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest

from planner import Robot, Scene, accel, avoidance, bounds

ROOT = Path(__file__).resolve().parents[1]
Q_TYPICAL = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])  # Baxter's left arm, a usual pose
STEP_SIZES = (0.002, 0.003, 0.01, 0.05, 0.3)  # rad per joint, at most
TOLERANCE = 1e-9  # m: the slack of every bound check (the reference distances are converged to ~1e-9)
# m: the checker's own distances use coal's default GJK tolerance (1e-6, relative) less a fixed
# 1e-6 m (collision.DISTANCE_SLACK); they exceed the converged distance by up to ~2.5e-6 m on pairs
# far apart (test_distance_slack_covers_coal_error), so values built from them get this much room.
COAL_ERROR = 5e-6

BALL_ARM_URDF = """<?xml version="1.0"?>
<robot name="ball_arm">
  <link name="base">
    <collision><origin xyz="0 0 0.05"/><geometry><box size="0.2 0.2 0.1"/></geometry></collision>
  </link>
  <link name="l1">
    <collision><origin xyz="0 0 0.1"/><geometry><cylinder radius="0.03" length="0.2"/></geometry></collision>
  </link>
  <link name="l2">
    <collision><origin xyz="0.15 0 0"/><geometry><box size="0.3 0.04 0.04"/></geometry></collision>
  </link>
  <link name="l3">
    <collision><origin xyz="0.06 0 0"/><geometry><sphere radius="0.04"/></geometry></collision>
  </link>
  <link name="tool"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="1" velocity="1"/>
  </joint>
  <joint name="j3" type="prismatic">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.2" effort="1" velocity="1"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="l3"/><child link="tool"/>
    <origin xyz="0.06 0 0" rpy="0 0 0"/>
  </joint>
</robot>
"""


# ---------------------------------------------------------------------------------------------
# robots, scenes, the reference distances
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def prismatic(prismatic_collision_urdf) -> Robot:
    return Robot.from_urdf(prismatic_collision_urdf, tip="tool")


@pytest.fixture(scope="module")
def ball_arm(tmp_path_factory) -> Robot:
    """A revolute-revolute-prismatic arm whose last link is a sphere (r = 0.04), on a fixed box base."""
    path = tmp_path_factory.mktemp("urdf") / "ball_arm.urdf"
    path.write_text(BALL_ARM_URDF)
    return Robot.from_urdf(path, tip="tool")


def _tabletop(name: str) -> Scene:
    return Scene.load(ROOT / "scripts" / "scenes" / f"{name}_tabletop.json")


def _prismatic_scene() -> Scene:
    """A lid over the prismatic arm's reach and a ball beside it (both hit by some configurations)."""
    return (
        Scene().add_box("lid", [0.3, 0.3, 0.02], [0.0, 0.0, 0.3, 1, 0, 0, 0]).add_sphere("ball", 0.05, [0.2, 0.1, 0.3])
    )


def _arm(name: str, request) -> tuple[Robot, Scene]:
    if name == "baxter":
        return request.getfixturevalue("baxter_left"), _tabletop("baxter")
    if name == "panda":
        return request.getfixturevalue("panda"), _tabletop("panda")
    return request.getfixturevalue("prismatic"), _prismatic_scene()


class CoalReference:
    """Every pair's coal distance at q, from its own ``GeometryData`` (GJK tolerance 1e-9) and Pinocchio data."""

    def __init__(self, robot: Robot, checker) -> None:
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.gm = checker.geometry_model
        self.gd = pin.GeometryData(self.gm)
        for request in self.gd.distanceRequests:
            request.gjk_tolerance = 1e-9

    def __call__(self, q: np.ndarray) -> np.ndarray:
        pin.computeDistances(self.model, self.data, self.gm, self.gd, self.robot.to_pinocchio(np.asarray(q, float)))
        return np.array([r.min_distance for r in self.gd.distanceResults])

    def placements(self) -> list[pin.SE3]:
        """The geometries' world placements at the last q."""
        return list(self.gd.oMg)


def _segment(robot: Robot, rng: np.random.Generator, size: float) -> tuple[np.ndarray, np.ndarray]:
    """A random q_a inside the limits and Δq with |Δq_j| ≤ size (q_a + Δq inside the limits too)."""
    qa = robot.random_configuration(rng, 0.05)
    qb = np.clip(qa + rng.uniform(-size, size, robot.n), *robot.sampling_bounds())
    return qa, qb - qa


# ---------------------------------------------------------------------------------------------
# 1. pair_rates bounds the distance change along a segment
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["baxter", "panda", "prismatic"])
def test_segment_bound_holds_along_dense_samples(name, request):
    """|d(t) − d(0)| ≤ min(t B, t f + t² M / 2) for every pair at 32 samples of random segments.

    d: coal's distances (reference above) at q_a + t Δq; (B, f, M) from the checker's
    ``_rates`` (planner.bounds.pair_rates with the checker's arrays). Steps of 0.002 to 0.3 rad per
    joint from random configurations (some in the scene's obstacles: penetrations included). Not
    vacuous: on 0.003 rad steps the second-order bound (f + M/2) is well below B (the static bound)
    for most pairs, and somewhere the distance moves by more than half the bound (a bound halved
    would fail: this test can fail).
    """
    robot, scene = _arm(name, request)
    checker = robot.collision_model.checker(scene)
    reference = CoalReference(robot, checker)
    rng = np.random.default_rng(101)
    ts = np.arange(1, 33) / 32.0
    tightness, small_ratios, penetrating = 0.0, [], 0
    for size in STEP_SIZES:
        for _ in range(5):
            qa, dq = _segment(robot, rng, size)
            B, f, M = checker._rates(qa, qa + dq)
            assert B.shape == f.shape == M.shape == (checker.n_pairs,)
            d0 = reference(qa)
            penetrating += int(np.sum(d0 < 0))
            for t in ts:
                change = np.abs(reference(qa + t * dq) - d0)
                bound = np.minimum(t * B, t * f + t * t * M / 2)
                worst = int(np.argmax(change - bound))
                assert change[worst] <= bound[worst] + TOLERANCE, (
                    size,
                    t,
                    checker.pair_names[worst],
                    change[worst],
                    bound[worst],
                )
                moving = bound > 1e-6
                tightness = max(tightness, float(np.max(change[moving] / bound[moving])))
            if size == 0.003:
                moving = B > 0
                small_ratios += list((f[moving] + M[moving] / 2) / B[moving])
    print(f"{name}: max |Δd|/bound {tightness:.3f}, median (f + M/2)/B at 0.003 rad {np.median(small_ratios):.3f}")
    assert penetrating > 0  # some segments start in a collision
    assert np.median(small_ratios) < 0.7
    assert tightness > 0.5


def test_second_order_term_is_needed(panda):
    """Where the bodies accelerate along a segment, t f alone is exceeded; min(t B, t f + t² M / 2) is not.

    Two panda segments: joints 1 and 3 turned by +2 and −2 rad about their common axis (q2 = 0:
    the hand barely moves at q_a, small f; the axes part as q2 moves), and three joints turned by
    up to 1.1 rad (found by a seeded random search: the segment needing the largest share of M).
    Reference: coal's distances at 40 samples. M is a worst case, so far above what these need,
    but not by 50×: M / 50 would fail here.
    """
    checker = panda.collision_model.checker(_tabletop("panda"))
    reference = CoalReference(panda, checker)
    segments = [
        (np.array([-1.0, 0.0, 1.0, -1.5, 0.0, 1.5, 0.0]), np.array([2.0, 0.1, -2.0, 0.0, 0.0, 0.0, 0.0])),
        (
            np.array([-2.262, 0.993, 2.265, -2.204, -1.084, 0.958, 0.464]),
            np.array([0.0, 0.0, -0.108, 0.924, 0.0, 1.134, 0.0]),
        ),
    ]
    exceeded, share = 0.0, 0.0  # the largest |Δd| − t f [m], and (|Δd| − t f) / (t² M / 2)
    for qa, dq in segments:
        B, f, M = checker._rates(qa, qa + dq)
        d0 = reference(qa)
        for t in np.arange(1, 41) / 40.0:
            change = np.abs(reference(qa + t * dq) - d0)
            assert np.all(change <= np.minimum(t * B, t * f + t * t * M / 2) + TOLERANCE)
            exceeded = max(exceeded, float(np.max(change - t * f)))
            second = (t * f + t * t * M / 2 < t * B) & (M > 0)  # where the second-order bound is the one used
            share = max(share, float(np.max(((change - t * f) / (t * t * M / 2 + 1e-300))[second], initial=0.0)))
    print(f"largest |Δd| − t f: {exceeded:.4f} m; largest share of t² M / 2 used: {share:.3f}")
    assert exceeded > 0.01 and share > 0.02


# ---------------------------------------------------------------------------------------------
# 2. proxy_bounds are lower bounds at a configuration
# ---------------------------------------------------------------------------------------------
def _sphere_cylinder(centre: np.ndarray, R: float, cylinder: pin.SE3, r: float, h: float) -> float:
    """Signed distance of a sphere (centre in the world, radius R) and a cylinder (frame, radius r, half-length h)."""
    x = cylinder.actInv(centre)
    rho, z = float(np.hypot(x[0], x[1])), abs(float(x[2]))
    if rho <= r and z <= h:  # centre inside: the shortest way out, through the side or a cap
        return -(R + min(r - rho, h - z))
    return float(np.hypot(max(rho - r, 0.0), max(z - h, 0.0))) - R


def _sphere_box(centre: np.ndarray, R: float, box: pin.SE3, half: np.ndarray) -> float:
    """Signed distance of a sphere and a box (frame, half-sides)."""
    excess = np.abs(box.actInv(centre)) - half
    if excess.max() > 0:
        return float(np.linalg.norm(np.maximum(excess, 0.0))) - R
    return float(excess.max()) - R


def _sphere_pair(checker, pair: int) -> tuple[int, int] | None:
    """(the sphere, the other geometry) of a pair of a sphere with a sphere, a box or a cylinder; else None."""
    a, b = (int(g) for g in checker._pairs[pair])
    ga, gb = (checker.geometry_model.geometryObjects[g].geometry for g in (a, b))
    if isinstance(gb, coal.Sphere) and not isinstance(ga, coal.Sphere):
        a, b, ga, gb = b, a, gb, ga
    if isinstance(ga, coal.Sphere) and isinstance(gb, (coal.Sphere, coal.Box, coal.Cylinder)):
        return a, b
    return None


def _analytic(checker, placements: list[pin.SE3], pair: int) -> float:
    """The exact signed distance of a pair :func:`_sphere_pair` accepts, at the geometries' world ``placements``."""
    a, b = _sphere_pair(checker, pair)
    ga, gb = (checker.geometry_model.geometryObjects[g].geometry for g in (a, b))
    centre, R = placements[a].translation, float(ga.radius)
    if isinstance(gb, coal.Sphere):
        return float(np.linalg.norm(centre - placements[b].translation)) - R - float(gb.radius)
    if isinstance(gb, coal.Box):
        return _sphere_box(centre, R, placements[b], np.asarray(gb.halfSide))
    return _sphere_cylinder(centre, R, placements[b], float(gb.radius), float(gb.halfLength))


def _through_the_arm(robot: Robot, q: np.ndarray) -> Scene:
    """A ball at the middle joint, a crate at the wrist and a slab just above the tip, all at q (base frame)."""
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, robot.to_pinocchio(q))
    base = np.linalg.inv(robot.base_pose)
    origins = [(base @ data.oMi[j].homogeneous)[:3, 3] for j in range(1, robot.model.njoints)]
    tip = robot.fk(q)[:3, 3]
    scene = Scene().add_sphere("ball", 0.06, origins[robot.n // 2])
    scene.add_box("crate", [0.1, 0.15, 0.08], [*origins[-2], 0.9239, 0.0, 0.3827, 0.0])  # turned 45° about y
    return scene.add_box("slab", [1.0, 1.0, 0.03], [*(tip + [0.0, 0.0, 0.02]), 1, 0, 0, 0])


@pytest.mark.parametrize("name", ["baxter", "baxter_mount", "panda", "prismatic"])
def test_proxies_are_lower_bounds(name, request, prismatic):
    """proxy_bounds ≤ the signed distance of every pair, at configurations in and out of collision.

    Obstacles are placed through the arm at a reference configuration; half of the 40
    configurations are near it (many pairs penetrating), half uniform. Reference: coal's distance,
    or the analytic signed distance for pairs of a sphere with a sphere, box or cylinder (which
    agrees with coal's, except coal's sphere–cylinder penetrations: see the module docstring).
    ``baxter_mount``: Baxter's left arm planned from its mount (a base frame turned 45° and offset
    from Pinocchio's world), so the scene's boxes go through the base-frame change. Informative:
    for the pairs with a fixed box (checked as a box, not its bounding sphere), the median gap
    between the distance and the proxy is a few centimetres at most.
    """
    if name == "baxter_mount":
        robot = Robot.from_example("baxter", base="left_arm_mount")
    elif name == "prismatic":
        robot = prismatic
    else:
        robot = request.getfixturevalue("baxter_left" if name == "baxter" else "panda")
    rng = np.random.default_rng(202)
    q_ref = Q_TYPICAL if robot.n == 7 and name.startswith("baxter") else robot.random_configuration(rng, 0.2)
    scene = _through_the_arm(robot, q_ref)
    checker = robot.collision_model.checker(scene)
    reference = CoalReference(robot, checker)
    analytic = [p for p in range(checker.n_pairs) if _sphere_pair(checker, p) is not None]
    boxes = np.array([p for p, (_, b) in enumerate(checker.pair_names) if b in ("crate", "slab")])
    obstacle = np.array([p for p, (_, b) in enumerate(checker.pair_names) if b in scene.names])
    gaps, penetrating, coal_deeper = [], 0, 0
    for k in range(40):
        q = q_ref + rng.normal(0.0, 0.15, robot.n) if k % 2 == 0 else robot.random_configuration(rng, 0.05)
        q = np.clip(q, *robot.sampling_bounds())
        d = reference(q)
        placements = reference.placements()
        for p in analytic:
            exact = _analytic(checker, placements, p)
            if exact > d[p] + 1e-6:  # (coal's sphere–cylinder depth through the side, the centre inside)
                coal_deeper += 1
            else:
                assert d[p] == pytest.approx(exact, abs=1e-6)  # the analytic reference agrees with coal elsewhere
            d[p] = exact
        proxy = checker._proxy_bounds(q, checker._every_pair)
        worst = int(np.argmax(proxy - d))
        assert proxy[worst] <= d[worst] + TOLERANCE, (q.tolist(), checker.pair_names[worst], proxy[worst], d[worst])
        penetrating += int(np.sum(d[obstacle] < 0))
        gaps.append(d[boxes] - proxy[boxes])
    gaps = np.concatenate(gaps)
    print(
        f"{name}: {penetrating} penetrating obstacle pairs, box gaps {np.percentile(gaps, [10, 50, 90])}, "
        f"coal deeper than the analytic depth {coal_deeper} times"
    )
    assert penetrating >= 20
    assert np.median(gaps) < 0.03


def test_sphere_proxies_are_exact(ball_arm):
    """For a sphere against a sphere or a fixed box, the proxy is the signed distance itself (in or out).

    The ball arm's last link is a sphere; the scene has a ball and a turned crate in its reach;
    configurations aimed at them (and uniform ones). Reference: the analytic signed distances
    (coal's agree to 1e-6). Every other pair's proxy stays below coal's distance.
    """
    scene = Scene().add_sphere("ball", 0.05, [0.45, 0.0, 0.3])
    scene.add_box("crate", [0.1, 0.3, 0.1], [0.0, 0.45, 0.3, 0.9659, 0.0, 0.0, 0.2588])  # turned 30° about z
    checker = ball_arm.collision_model.checker(scene)
    reference = CoalReference(ball_arm, checker)
    geometries = checker.geometry_model.geometryObjects

    def exact_kind(p: int) -> bool:  # a sphere with a sphere, or with a box that is fixed
        pair = _sphere_pair(checker, p)
        other = None if pair is None else geometries[pair[1]]
        return other is not None and (
            isinstance(other.geometry, coal.Sphere) or (isinstance(other.geometry, coal.Box) and other.parentJoint == 0)
        )

    exact_pairs = [p for p in range(checker.n_pairs) if exact_kind(p)]
    assert {checker.pair_names[p][1] for p in exact_pairs} >= {"ball", "crate"}
    rng = np.random.default_rng(303)
    inside = outside = 0
    aims = (np.array([0.0, 0.0, 0.05]), np.array([np.pi / 2, 0.0, 0.05]))  # the sphere at the ball, at the crate
    for k in range(60):
        q = ball_arm.random_configuration(rng) if k % 3 == 2 else aims[k % 3] + rng.normal(0.0, [0.15, 0.15, 0.05])
        q = np.clip(q, ball_arm.lower, ball_arm.upper)
        d = reference(q)
        proxy = checker._proxy_bounds(q, checker._every_pair)
        assert np.all(proxy <= d + TOLERANCE)
        placements = reference.placements()
        for p in exact_pairs:
            exact = _analytic(checker, placements, p)
            assert proxy[p] == pytest.approx(exact, abs=1e-12)
            assert d[p] == pytest.approx(exact, abs=1e-6)
            inside += exact < 0
            outside += exact > 0
    assert inside >= 5 and outside >= 5


# ---------------------------------------------------------------------------------------------
# 3. motion_clearance, with every pair's bound carried from step to step
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def compiled():
    """The compiled kernels (planner.accel's Ops); the test is skipped without numba."""
    pytest.importorskip("numba", reason="the compiled kernels need numba (pip install '.[fast]')")
    return accel._load()


def _ops(which: str, request):
    return accel.NUMPY if which == "numpy" else request.getfixturevalue("compiled")


def _clear_start_and_goal(robot: Robot, scene: Scene, rng: np.random.Generator, clear: float):
    checker = robot.collision_model.checker(scene)
    while True:
        q0, q1 = robot.random_configuration(rng, 0.1), robot.random_configuration(rng, 0.1)
        if min(checker.clearance(q0)[0], checker.clearance(q1)[0]) > clear and np.abs(q1 - q0).max() > 0.8:
            return q0, q1


@pytest.mark.parametrize("which", ["numpy", "numba"])
@pytest.mark.parametrize("name", ["baxter", "panda"])
def test_chained_motion_checks_are_sound(name, which, request):
    """A planner-like walk of small steps into an obstacle: certified steps never go below the margin.

    The walk heads for a goal through a ball placed on the joint-space line's midpoint; at each
    configuration the pairs near it are measured first (as the distance rows do:
    ``near_pairs`` + ``distances(within=)``), then the step is certified by ``motion_clearance``
    (each call starting where the last certified one ended, so from the bounds it left). A
    refused step is halved three times, then replaced by a step to the side. Reference: coal's
    distances of every pair at 21 samples of each step. Checked: a step reported clear has no
    sample below the margin and ``min_distance`` below every sample; a step with a sample below
    the margin (entering the ball, the table) is reported not clear; every pair's cached bound at
    the step's end is at most its distance there.
    """
    robot, scene = _arm(name, request)
    rng = np.random.default_rng(404)
    margin, reach = 0.01, 0.06
    q, goal = _clear_start_and_goal(robot, scene, rng, 0.05)
    tip = robot.fk(0.5 * (q + goal))[:3, 3]
    scene = _tabletop(name).add_sphere("target", 0.05, tip)
    checker = robot.collision_model.checker(scene)
    checker.use_kernels(_ops(which, request))
    reference = CoalReference(robot, checker)
    assert checker.clearance(q)[0] > margin
    ts = np.linspace(0.0, 1.0, 21)
    clear = chained = entered = 0
    halvings = 0
    for _ in range(70):
        direction = goal - q
        if halvings > 3:  # blocked: a step to the side
            direction = rng.uniform(-1.0, 1.0, robot.n)
            halvings = 0
        size = rng.uniform(0.005, 0.05) / 2**halvings
        step = direction * size / np.abs(direction).max() + rng.normal(0.0, 0.1 * size, robot.n)
        qb = np.clip(q + step, robot.lower, robot.upper)
        near = checker.near_pairs(q, reach)
        checker.distances(q, near, within=reach)
        chained += checker._anchor_key == q.tobytes()
        check = checker.motion_clearance(q, qb, margin)
        samples = np.array([reference(q + t * (qb - q)) for t in ts])
        dense = float(samples.min())
        # every pair's bound left in the cache is a lower bound on its distance where it is anchored
        anchors = checker._anchors()  # (written out: the checker keeps "all at one q" lazily)
        for anchor in np.unique(anchors, axis=0):
            rows = np.flatnonzero(np.all(anchors == anchor, axis=1))
            exact = samples[-1] if np.array_equal(anchor, qb) else reference(anchor)
            bad = rows[checker._anchor_d[rows] > exact[rows] + COAL_ERROR]
            assert not bad.size, [
                (checker.pair_names[p], checker._anchor_d[p], exact[p], bool(checker._anchor_exact[p])) for p in bad
            ]
        if check.clear:
            assert dense >= margin - TOLERANCE, (check, dense)
            assert check.min_distance <= dense + COAL_ERROR
            clear += 1
            q, halvings = qb, 0
        else:
            entered += dense < margin
            halvings += 1
        if dense < margin:
            assert not check.clear and check.reason in ("violated", "unresolved"), check
    print(
        f"{name}/{which}: {clear} steps certified ({chained} checks from the cache's configuration), "
        f"{entered} refused steps with a sample below the margin"
    )
    assert clear >= 20 and entered >= 1 and chained >= 10


def test_grazing_steps_are_refused(baxter_left):
    """A 0.05 rad step whose two ends keep the margin but whose middle does not is not certified.

    Baxter's shoulder joints sweep the gripper past a 2 mm ball, moved (along coal's normal at
    the closest sample) so that it passes 1 mm from the gripper: the ball's distance has a sharp
    dip, falling and rising at nearly the bodies' full speed. The margin is 0.2 mm above that
    dip's bottom and well below the distances at the step's ends (every other pair stays farther;
    reference: coal's distances at 81 samples), so only the rate bound between the ends can
    refuse the step (a rate taken a few times too small lets it through). Checked cold (nothing
    cached) and after a certified step that ends where this one starts (the carried bounds).
    """
    rng = np.random.default_rng(1)
    ts = np.linspace(0.0, 1.0, 81)
    grazed = 0
    for _ in range(30):
        q = Q_TYPICAL + rng.normal(0.0, 0.25, 7)
        step = np.zeros(7)
        step[:2] = 0.05 * rng.choice([-1.0, 1.0], 2) * [1.0, rng.uniform()]
        tip = baxter_left.fk(q + 0.5 * step)[:3, 3]
        travel = baxter_left.fk(q + step)[:3, 3] - baxter_left.fk(q)[:3, 3]
        side = np.cross(travel, [0.0, 0.0, 1.0])
        centre = tip + 0.05 * side / np.linalg.norm(side)
        for _attempt in range(3):  # move the ball until it passes 1 mm from the gripper
            scene = _tabletop("baxter").add_sphere("ball", 0.002, centre)
            checker = baxter_left.collision_model.checker(scene)
            reference = CoalReference(baxter_left, checker)
            ball = np.array([p for p, (_, b) in enumerate(checker.pair_names) if b == "ball"])
            samples = np.array([reference(q + t * step) for t in ts])
            profile = samples[:, ball].min(axis=1)
            k = int(np.argmin(profile))
            if abs(profile[k] - 0.001) < 1e-4:
                break
            near = checker.distances(q + ts[k] * step, ball[[int(np.argmin(samples[k, ball]))]])
            centre = centre - (profile[k] - 0.001) * near.normal[0]
        ends, low = min(profile[0], profile[-1]), profile.min()
        margin = low + 0.0002
        others = np.delete(samples, ball, axis=1).min()
        if not (0.0005 < low < 0.002 and ends > margin + 0.005 and others > margin + 0.005):
            continue
        for warm in (False, True):
            checker.reset()
            if warm:
                before = q - 0.2 * step
                assert min(reference(before + t * (q - before)).min() for t in ts[::4]) > margin  # (that step is clear)
                assert checker.motion_clearance(before, q, margin).clear
            check = checker.motion_clearance(q, q + step, margin)
            assert not check.clear and check.reason in ("violated", "unresolved"), (warm, check, margin, profile)
        grazed += 1
        if grazed == 3:
            break
    assert grazed == 3


def test_distance_slack_covers_coal_error(baxter_left):
    """The checker's cached distances (coal's, less the slack: ``collision.certified``) are at most the converged ones.

    coal's default GJK criterion is relative (tolerance 1e-6): on Baxter with its tabletop scene
    its distances exceeded the converged ones (GJK tolerance 1e-9) by up to ~3.3e-6 m on pairs
    1–3 m apart, more than an absolute slack of 1e-6 m; the slack has a relative part for that.
    """
    checker = baxter_left.collision_model.checker(_tabletop("baxter"))
    reference = CoalReference(baxter_left, checker)
    rng = np.random.default_rng(505)
    worst = -np.inf
    for _ in range(20):
        q = baxter_left.random_configuration(rng, 0.05)
        checker.reset()
        checker.distances(q)
        worst = max(worst, float(np.max(checker._anchor_d - reference(q))))
    print(f"largest cached distance above the converged one: {worst:.3g} m")
    assert worst <= TOLERANCE


# ---------------------------------------------------------------------------------------------
# 4. the compiled twins
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["baxter", "panda", "prismatic"])
def test_compiled_bounds_equal_numpy(name, request, compiled):
    """pair_rates and proxy_bounds: compiled == numpy to 1e-12, through the checker and called directly.

    Through the checker (``use_kernels``), the frames and Jacobian also come from different code
    (the compiled ``chain_frames``; Pinocchio for numpy); called directly, both get the same
    arrays. All pairs, a random subset and none; segments of every size.
    """
    robot, scene = _arm(name, request)
    checker = robot.collision_model.checker(scene)
    rng = np.random.default_rng(606)
    P = checker.n_pairs
    subsets = [
        checker._every_pair,
        np.sort(rng.choice(P, P // 3, replace=False)).astype(np.int64),
        np.zeros(0, np.int64),
    ]
    for size in STEP_SIZES:
        for _ in range(4):
            qa, dq = _segment(robot, rng, size)
            results = []
            for ops in (accel.NUMPY, compiled):
                checker.use_kernels(ops)
                checker._frames_key = None  # (recompute the frames with this implementation)
                results.append(
                    [np.concatenate(checker._rates(qa, qa + dq, pairs)) for pairs in subsets]
                    + [checker._proxy_bounds(qa, pairs) for pairs in subsets]
                    + [checker._frames_at(qa).copy(), checker._jacobian.copy()]
                )
            for a, b in zip(*results):
                np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
            frames, J = results[0][-2:]
            for pairs in subsets:
                R, r = checker._reach_weights, checker._weights
                if checker._bounds.has_prismatic:
                    R, r = (
                        checker._pair_weights(checker._bounds.matrix(qa, qa + dq, own_axis=own))
                        for own in (False, True)
                    )
                rate_args = (
                    J,
                    frames,
                    dq,
                    pairs,
                    checker._mover_joint,
                    checker._frame_joint,
                    checker._mover_centre,
                    checker._mover_radius,
                    R,
                    r,
                )
                for a, b in zip(bounds.pair_rates(*rate_args), compiled.pair_rates(*rate_args)):
                    np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
                proxy_args = (frames, pairs, *checker._proxies)
                np.testing.assert_allclose(
                    compiled.proxy_bounds(*proxy_args), bounds.proxy_bounds(*proxy_args), rtol=0, atol=1e-12
                )


@pytest.mark.parametrize("name", ["baxter", "panda", "prismatic"])
def test_compiled_carry_equals_numpy(name, request, compiled):
    """carry_bounds: compiled == numpy to 1e-12 (the carried bounds, the pairs left, their rates), and sound.

    From every pair's exact distance at q_a (coal, ``CoalReference``), for segments of every
    size with the tight rate within 0.15 m and for none (−inf): both implementations carry the
    same bounds and leave the same pairs in their buffers; every carried bound is at most the
    pair's distance at q_b (the bound holds over the whole segment, so at its end).
    """
    robot, scene = _arm(name, request)
    checker = robot.collision_model.checker(scene)
    reference = CoalReference(robot, checker)
    rng = np.random.default_rng(515)
    P = checker.n_pairs
    left = 0
    for size in STEP_SIZES:
        for tight in (0.15, -np.inf):
            qa, dq = _segment(robot, rng, size)
            exact_a, exact_b = reference(qa), reference(qa + dq)
            checker.use_kernels(compiled)
            checker._frames_key = None
            J = checker._jacobian_at(qa)
            R, r = checker._segment_weights(qa, qa + dq)
            each = (np.arange(P, dtype=np.int64),) * 2  # (every pair its own rates: no group shared)
            results = []
            for carry, groups in (
                (bounds.carry_bounds, each),
                (compiled.carry_bounds, each),
                (compiled.carry_bounds, checker._groups),
            ):
                lower, exact = exact_a.copy(), np.ones(P, dtype=bool)
                out = (np.empty(P, np.int64), np.empty(P), np.empty(P, bool), np.empty(P), np.empty(P), np.empty(P))
                m, k = carry(
                    J,
                    checker._frames,
                    dq,
                    lower,
                    exact,
                    0.05,
                    tight,
                    checker._mover_joint,
                    checker._frame_joint,
                    checker._mover_centre,
                    checker._mover_radius,
                    R,
                    r,
                    *out,
                    *groups,
                )
                assert not exact.any() and lower[k] == lower.min()
                assert np.all(lower <= exact_b + TOLERANCE)
                results.append((lower, *(a[:m] for a in out)))
            left += results[0][1].size
            for a, b in zip(results[0], results[1]):
                np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
            for a, b in zip(results[1], results[2]):  # (a group's rates made once: the same numbers, to the bit)
                np.testing.assert_array_equal(b, a)
    assert left > 0
    if name != "prismatic":  # (its weights depend on the segment: no group shared)
        assert len(checker._groups[1]) < P


def test_rate_groups_gather_equal_rows_only():
    """rate_groups: pairs share a group exactly when every row is equal (checked against a Python dict)."""
    rng = np.random.default_rng(3)
    weights = rng.integers(0, 3, size=(60, 4)).astype(float)
    joints = rng.integers(0, 2, size=60)
    group, first = bounds.rate_groups(weights, joints)
    keys = [(*w.tolist(), int(j)) for w, j in zip(weights, joints)]
    for i in range(60):
        assert keys[first[group[i]]] == keys[i]
        assert all((keys[k] == keys[i]) == (group[k] == group[i]) for k in range(60))
    assert len(first) == len(set(keys))


@pytest.mark.parametrize("which", ["numpy", "numba"])
@pytest.mark.parametrize("name", ["baxter", "panda", "prismatic"])
def test_nearest_away_from_the_cache_is_exact(name, which, request):
    """``nearest(q, d)`` at configurations the cache is not at: coal's smallest distance wherever it is below d.

    The cache is left with pairs anchored at many configurations (a walk of steps, each
    measuring its near pairs), as the end of a plan leaves it for ``path_clearance``; then
    configurations near the walk are asked, each with a threshold d around its true clearance.
    Reference: every pair's distance by coal at q (``CoalReference``). With the compiled kernels
    on a revolute chain the candidates come from ``candidates_at`` in one call; its numpy twin
    must give the same pairs.
    """
    robot, scene = _arm(name, request)
    ops = _ops(which, request)
    checker = robot.collision_model.checker(scene)
    checker.use_kernels(ops)
    reference = CoalReference(robot, checker)
    rng = np.random.default_rng(77)
    q = _clear_start_and_goal(robot, scene, rng, 0.02)[0]
    walk = [q]
    for _ in range(30):
        q = np.clip(q + rng.uniform(-0.04, 0.04, robot.n), *robot.sampling_bounds())
        checker.distances(q, checker.near_pairs(q, 0.08), within=0.08)
        walk.append(q)
    compiled = checker._compiled_candidates()
    assert compiled == (which == "numba" and name != "prismatic")
    asked = below = 0
    for k in range(40):
        q = np.clip(walk[k % len(walk)] + rng.uniform(-0.02, 0.02, robot.n), *robot.sampling_bounds())
        exact = reference(q)
        truth = float(exact.min())
        for threshold in (truth - 0.01, truth + 1e-4, truth + 0.05, 0.3):
            if compiled:
                args = (
                    checker._frames_at(q),
                    q,
                    checker._anchors(),
                    checker._anchor_d,
                    checker._weights,
                    threshold,
                    *checker._proxies,
                )
                np.testing.assert_array_equal(ops.candidates_at(*args), bounds.candidates_at(*args))
            d, pair, queries = checker.nearest(q, threshold)
            asked += 1
            if truth < threshold - COAL_ERROR:
                below += 1
                assert d == pytest.approx(truth, abs=COAL_ERROR), (threshold, d, truth)
                assert exact[pair] == pytest.approx(truth, abs=COAL_ERROR)
                assert queries < checker.n_pairs or threshold == 0.3
            elif truth > threshold + COAL_ERROR:
                assert d >= threshold - COAL_ERROR, (threshold, d, truth)
    assert asked == 160 and below >= 80


@pytest.mark.parametrize("name", ["baxter_left", "panda", "ur5", "kinova", "prismatic"])
def test_chain_frames_equal_pinocchio(name, request, compiled):
    """chain_frames(q, ...) with the checker's chain arrays == Pinocchio's data.oMi and data.J to 1e-12.

    Reference: ``pin.computeJointJacobians`` on the robot's model (world frame). Kinova has
    continuous joints (two coordinates each in Pinocchio: q is turned into cos/sin there, an
    angle here), the prismatic arm two prismatic joints (one along an axis off the coordinate axes).
    """
    robot = request.getfixturevalue(name)
    checker = robot.collision_model.checker()
    data = robot.model.createData()
    rng = np.random.default_rng(707)
    for _ in range(25):
        q = robot.random_configuration(rng)
        frames, J = compiled.chain_frames(q, checker._chain_placements, checker._chain_axes, checker._chain_prismatic)
        pin.computeJointJacobians(robot.model, data, robot.to_pinocchio(q))
        np.testing.assert_allclose(frames, np.array([M.homogeneous for M in data.oMi]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(J, np.array(data.J).reshape(6, -1), rtol=0, atol=1e-12)


def _read_only(*arrays: np.ndarray) -> list[np.ndarray]:
    out = []
    for a in arrays:
        a = np.array(a)
        a.setflags(write=False)
        out.append(a)
    return out


def test_distance_rows_compiled_equal_numpy(compiled, baxter_left):
    """distance_rows: compiled == numpy to 1e-12 on random rows and on a checker's (read-only) Distances.

    Random inputs include fixed bodies on either side (joint 0: a zero row, the push limit
    takes over), both bodies on one joint, and no rows at all.
    """
    rng = np.random.default_rng(808)
    for m in (0, 1, 4, 12):
        for n in (6, 7):
            J, p_tip = rng.normal(size=(6, n)), rng.normal(size=3)
            normal = rng.normal(size=(m, 3))
            normal /= np.linalg.norm(normal, axis=1, keepdims=True)
            joint_a, joint_b = rng.integers(0, n + 1, m), rng.integers(0, n + 1, m)
            if m > 1:
                joint_a[0], joint_b[0] = 0, 0
                joint_b[1] = joint_a[1]
            rows = _read_only(
                rng.uniform(-0.01, 0.08, m), rng.normal(size=(m, 3)), rng.normal(size=(m, 3)), normal, joint_a, joint_b
            )
            args = (J, p_tip, *rows, 0.5, 0.012, 0.06, avoidance.PUSH_LIMIT)
            for a, b in zip(avoidance.distance_rows(*args), compiled.distance_rows(*args)):
                np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
    tip = baxter_left.fk(Q_TYPICAL)[:3, 3]
    checker = baxter_left.collision_model.checker(Scene().add_sphere("ball", 0.05, tip + [0.0, 0.0, -0.1]))
    d = checker.distances(Q_TYPICAL, within=0.1)
    assert d.pairs.size >= 3 and not d.distance.flags.writeable
    T, J = baxter_left.fk_tip_jacobian(Q_TYPICAL)
    args = (J, T[:3, 3].copy(), d.distance, d.point_a, d.point_b, d.normal, d.joint_a, d.joint_b, 0.5, 0.012, 0.06, 0.2)
    for a, b in zip(avoidance.distance_rows(*args), compiled.distance_rows(*args)):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# 5. distance_rows against finite differences of the distances
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["baxter_mount", "prismatic"])
def test_distance_rows_predict_the_distance_change(name, prismatic):
    """G_i Δq ≈ −(d_i(q + Δq) − d_i(q)) for the pairs a few cm apart (the rows are G Δq ≤ h).

    G from ``avoidance.distance_rows`` with the robot's tip-point Jacobian (``fk_tip_jacobian``,
    as the planner passes it) and the checker's points and normals (its GJK tolerance set to
    1e-9 here: with coal's default the normals are off by ~1e-3 rad, and so are the rows);
    reference: central differences of coal's distances, Δq = 1e-5 u for random directions u. Only where the
    distance is smooth along u (forward and backward differences agree to 1 %: not two
    parallel faces) is the first-order prediction required to match, to 1e-3 relative.
    Baxter's left arm is planned from its mount (a base frame away from Pinocchio's world), with
    a ball and a wall at its gripper; configurations are searched (seeded) for pairs of two
    moving links a few cm apart too. The prismatic arm's rows have prismatic columns.
    """
    if name == "baxter_mount":
        robot = Robot.from_example("baxter", base="left_arm_mount")
        q_ref = Q_TYPICAL
    else:
        robot = prismatic
        q_ref = np.array([0.3, 0.05, 0.4, 0.05, 0.3, 0.2])
    T = robot.fk(q_ref)
    tip = T[:3, 3]
    scene = Scene().add_sphere("ball", 0.04, tip + T[:3, :3] @ [0.0, 0.09, 0.0])
    scene.add_box("wall", [0.02, 0.4, 0.4], [*(tip + [0.1, 0.0, 0.0]), 1, 0, 0, 0])
    checker = robot.collision_model.checker(scene)
    for request in checker.geometry_data.distanceRequests:  # nearest points and normals converged too
        request.gjk_tolerance = 1e-9
    reference = CoalReference(robot, checker)
    rng = np.random.default_rng(909)
    errors = []
    eps = 1e-5
    configurations = [q_ref] + [
        np.clip(q_ref + rng.normal(0.0, 0.4, robot.n), robot.lower, robot.upper) for _ in range(15)
    ]
    moving = np.flatnonzero((checker.geometry_joints[checker._pairs] > 0).all(axis=1))  # pairs of two moving links
    found = 0
    for _ in range(1000):  # (about 1 in 40 uniform configurations of Baxter's arm has such a pair a few cm apart)
        q = robot.random_configuration(rng, 0.02)
        d = checker.distances(q, moving).distance
        if np.any((d > 0.005) & (d < 0.1)):
            configurations.append(q)
            found += 1
            if found == 4:
                break
    checked = {"obstacle": 0, "self": 0}
    for q in configurations:
        d = checker.distances(q)
        rows = np.flatnonzero((d.distance > 0.005) & (d.distance < 0.1))
        if not rows.size:
            continue
        T, J = robot.fk_tip_jacobian(q)
        G, _, _ = avoidance.distance_rows(
            J,
            T[:3, 3].copy(),
            d.distance[rows],
            d.point_a[rows],
            d.point_b[rows],
            d.normal[rows],
            d.joint_a[rows],
            d.joint_b[rows],
            0.5,
            0.012,
            0.06,
            avoidance.PUSH_LIMIT,
        )
        here = reference(q)[d.pairs[rows]]
        for _ in range(2):
            u = rng.uniform(-1.0, 1.0, robot.n)
            ahead, behind = reference(q + eps * u)[d.pairs[rows]], reference(q - eps * u)[d.pairs[rows]]
            change = 0.5 * (ahead - behind)
            smooth = (np.abs((ahead - here) - (here - behind)) <= 0.01 * np.abs(change)) & (np.abs(change) > 1e-8)
            predicted = -G @ (eps * u)
            for i in np.flatnonzero(smooth):
                errors.append(abs(predicted[i] - change[i]) / abs(change[i]))
                assert abs(predicted[i] - change[i]) <= 1e-3 * abs(change[i]), (
                    checker.pair_names[d.pairs[rows[i]]],
                    predicted[i],
                    change[i],
                )
                checked["self" if d.joint_b[rows[i]] > 0 else "obstacle"] += 1
    print(f"{name}: {checked}, relative errors {np.percentile(errors, [50, 90, 100])}")
    assert checked["obstacle"] >= 10 and checked["self"] >= 3
