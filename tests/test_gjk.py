"""planner.gjk's certified distances against coal's, on random placed shapes of every kind it measures."""

from __future__ import annotations

import math

import coal
import numpy as np
import pinocchio as pin
import pytest

gjk = pytest.importorskip("planner.gjk")  # (numba: the compiled extra)

# coal's default GJK stops on a relative criterion: its distance may be above the true one by this
COAL_SLACK, COAL_RELATIVE = 1e-6, 3e-6
# ... and on polytopes it was seen up to 5.5e-12 m *below* GJK's lower bound here (rounding in its
# last simplex): the bound is exact against analytic distances (test_sphere_box_against_the_formula)
COAL_BELOW = 1e-9


def _convex(rng):
    points = rng.normal(size=(60, 3)) * rng.uniform(0.05, 0.3, 3)
    mesh = coal.BVHModelOBBRSS()
    mesh.beginModel(0, len(points))
    mesh.addVertices(points)
    mesh.endModel()
    mesh.buildConvexHull(True, "Qt")
    return mesh.convex


def _shape(rng, kind):
    """(kind, params, coal shape, hull or None)."""
    if kind == gjk.SPHERE:
        r = rng.uniform(0.02, 0.2)
        return kind, np.array([r, 0, 0]), coal.Sphere(r), None
    if kind == gjk.BOX:
        h = rng.uniform(0.01, 0.3, 3)
        return kind, h, coal.Box(*(2 * h)), None
    if kind in (gjk.CYLINDER, gjk.CAPSULE):
        r, h = rng.uniform(0.02, 0.2), rng.uniform(0.02, 0.4)
        return kind, np.array([r, h, 0]), (coal.Cylinder if kind == gjk.CYLINDER else coal.Capsule)(r, 2 * h), None
    hull = _convex(rng)
    return kind, np.zeros(3), hull, hull


def _tables(hulls, drop_edges=False):
    """vertices, graph_start, graph and each hull's (start, count), as the collision checker packs them."""
    vertices, graph_start, graph, spans = [np.zeros((1, 3))], [0, 0], [], []
    total = 1
    for hull in hulls:
        if hull is None:
            spans.append((0, 0))
            continue
        points = np.array(hull.points()).reshape(-1, 3)
        vertices.append(points)
        for k in range(len(points)):
            graph += [] if drop_edges else [total + j for j in hull.neighbors(k)]
            graph_start.append(len(graph))
        spans.append((total, len(points)))
        total += len(points)
    return np.vstack(vertices), np.array(graph_start), np.array(graph + [0]), spans


def _placement(rng) -> pin.SE3:
    """A random rigid placement from ``rng`` (uniform rotation, translation uniform in [-1, 1]³): tests that do not
    depend on pinocchio's global random state (``pin.SE3.Random``), so on which tests ran before."""
    quaternion = rng.normal(size=4)
    w, x, y, z = quaternion / np.linalg.norm(quaternion)
    return pin.SE3(pin.Quaternion(w, x, y, z).matrix(), rng.uniform(-1.0, 1.0, 3))


def _pair(rng, kind_a, kind_b, spread=0.4, drop_edges=False, above=(math.inf,)):
    """``(lower, upper, coal's distance)`` of a random placed pair; with several ``above``: one (lower, upper) each."""
    A, B = _shape(rng, kind_a), _shape(rng, kind_b)
    Ma, Mb = _placement(rng), _placement(rng)
    Ma.translation *= spread
    Mb.translation *= spread
    V, gs, g, ((sa, ca), (sb, cb)) = _tables([A[3], B[3]], drop_edges)
    placed = (A[0], A[1], Ma.rotation, Ma.translation, B[0], B[1], Mb.rotation, Mb.translation)
    bounds = [gjk.shape_distance(*placed, V, gs, g, sa, ca, sb, cb, x, gjk.workspace()) for x in above]
    result = coal.DistanceResult()
    coal.distance(
        A[2],
        coal.Transform3s(Ma.rotation, Ma.translation),
        B[2],
        coal.Transform3s(Mb.rotation, Mb.translation),
        coal.DistanceRequest(),
        result,
    )
    if len(above) > 1:
        return bounds, result.min_distance
    return *bounds[0], result.min_distance


KINDS = [gjk.SPHERE, gjk.BOX, gjk.CYLINDER, gjk.CAPSULE, gjk.CONVEX]


@pytest.mark.parametrize("kind_a", KINDS)
@pytest.mark.parametrize("kind_b", KINDS)
def test_bounds_hold_coal_distance(kind_a, kind_b):
    rng = np.random.default_rng(10 * kind_a + kind_b)
    separated = touching = 0
    for _ in range(60):
        lower, upper, d = _pair(rng, kind_a, kind_b)
        if d > 1e-6:  # separated: coal's distance is the true one, or up to its slack above it
            separated += 1
            assert lower <= d + COAL_BELOW, (lower, d)
            assert upper >= d - COAL_SLACK - COAL_RELATIVE * d, (upper, d)
            assert upper - lower <= COAL_SLACK + COAL_RELATIVE * d  # (as tight as coal's own distance)
            assert lower > 0.0  # never a false contact
        elif d < -1e-6:  # coal: penetration; a lower bound ≤ 0
            touching += 1
            assert lower <= 0.0
    assert separated >= 10 and touching >= 1, (separated, touching)


@pytest.mark.parametrize("kind_a", KINDS)
@pytest.mark.parametrize("kind_b", [gjk.BOX, gjk.CYLINDER, gjk.CONVEX])
def test_stopping_above_a_threshold_keeps_a_lower_bound(kind_a, kind_b):
    """With ``above`` = x: still lower ≤ coal's distance ≤ upper; the lower bound passes x, or the bounds are tight."""
    rng = np.random.default_rng(500 + 10 * kind_a + kind_b)
    thresholds = (0.0, 0.05, 0.1, 0.2, 0.4)
    early = 0
    for _ in range(80):
        bounds, d = _pair(rng, kind_a, kind_b, above=thresholds)
        if not d > 1e-3:
            continue
        for threshold, (lower, upper) in zip(thresholds, bounds):
            assert lower <= d + COAL_BELOW and upper >= d - COAL_SLACK - COAL_RELATIVE * d, (lower, d, upper)
            tight = upper - lower <= COAL_SLACK + COAL_RELATIVE * d
            assert lower > threshold or tight  # (not stopped early: as tight as without a threshold)
            early += not tight
    assert early >= 1  # (some runs did stop before the gap)


def test_a_wrong_vertex_graph_still_gives_a_lower_bound():
    """Hill climbing on a graph without edges stops at its first vertex: the final bound scans every vertex."""
    rng = np.random.default_rng(3)
    loose = 0
    for _ in range(100):
        lower, upper, d = _pair(rng, gjk.CONVEX, gjk.BOX, drop_edges=True)
        if d > 1e-6:
            assert lower <= d + COAL_BELOW
            loose += upper - lower > 1e-6
    assert loose >= 0  # (the upper bound may be loose; the lower one may not exceed the distance)


def test_far_and_touching_spheres_are_exact():
    V, gs, g = np.zeros((1, 3)), np.zeros(2, dtype=np.int64), np.zeros(1, dtype=np.int64)
    R = np.eye(3)
    sphere = np.array([0.1, 0.0, 0.0])
    lower, upper = gjk.shape_distance(gjk.SPHERE, sphere, R, np.zeros(3), gjk.SPHERE, sphere, R, np.array([0.5, 0, 0]),
                                      V, gs, g, 0, 0, 0, 0, math.inf, gjk.workspace())  # fmt: skip
    assert lower == pytest.approx(0.3, abs=1e-12) and upper == pytest.approx(0.3, abs=1e-12)
    box = np.array([0.2, 0.2, 0.2])
    lower, upper = gjk.shape_distance(gjk.SPHERE, sphere, R, np.zeros(3), gjk.BOX, box, R, np.array([0.25, 0, 0]),
                                      V, gs, g, 0, 0, 0, 0, math.inf, gjk.workspace())  # fmt: skip
    assert lower <= -0.05 + 1e-12 and upper <= 0.0  # (the sphere reaches 5 cm into the box)


def test_sphere_box_against_the_formula():
    """A sphere (c, r) outside a box (R, t, half sides h): ‖max(|Rᵀ(c − t)| − h, 0)‖ − r."""
    rng = np.random.default_rng(5)
    V, gs, g = np.zeros((1, 3)), np.zeros(2, dtype=np.int64), np.zeros(1, dtype=np.int64)
    checked = 0
    for _ in range(300):
        M = _placement(rng)
        h = rng.uniform(0.01, 0.3, 3)
        c = rng.uniform(-0.6, 0.6, 3)
        r = rng.uniform(0.01, 0.1)
        outside = np.maximum(np.abs(M.rotation.T @ (c - M.translation)) - h, 0.0)
        exact = np.linalg.norm(outside) - r
        if exact <= 1e-3:
            continue
        lower, upper = gjk.shape_distance(gjk.SPHERE, np.array([r, 0, 0]), np.eye(3), c, gjk.BOX, h, M.rotation,
                                          M.translation, V, gs, g, 0, 0, 0, 0, math.inf, gjk.workspace())  # fmt: skip
        assert lower <= exact + 1e-12 and upper >= exact - 1e-12, (lower, exact, upper)
        assert upper - lower <= 2e-7 + 2e-6 * exact
        checked += 1
    assert checked >= 100


@pytest.mark.parametrize("kind_a", KINDS)
@pytest.mark.parametrize("kind_b", [gjk.SPHERE, gjk.BOX, gjk.CYLINDER, gjk.CONVEX])
def test_witness_points_lie_on_the_shapes_and_span_the_distance(kind_a, kind_b):
    """Nearest points: each within 1e-6 m of its own shape (coal), their gap coal's distance, the normal along it."""
    rng = np.random.default_rng(100 + 10 * kind_a + kind_b)
    checked = 0
    for _ in range(100):
        A, B = _shape(rng, kind_a), _shape(rng, kind_b)
        Ma, Mb = _placement(rng), _placement(rng)
        Ma.translation *= 0.4
        Mb.translation *= 0.4
        V, gs, g, ((sa, ca), (sb, cb)) = _tables([A[3], B[3]])
        pa, pb, normal = np.empty(3), np.empty(3), np.empty(3)
        args = (A[0], A[1], Ma.rotation, Ma.translation, B[0], B[1], Mb.rotation, Mb.translation, V, gs, g)
        lower, upper, touching = gjk.shape_witness(*args, sa, ca, sb, cb, pa, pb, normal, math.inf, gjk.workspace())
        result = coal.DistanceResult()
        Ta, Tb = coal.Transform3s(Ma.rotation, Ma.translation), coal.Transform3s(Mb.rotation, Mb.translation)
        coal.distance(A[2], Ta, B[2], Tb, coal.DistanceRequest(), result)
        d = result.min_distance
        if d < 1e-3:
            continue
        assert not touching
        checked += 1
        point = coal.Sphere(1e-9)
        for p, shape, T in ((pa, A[2], Ta), (pb, B[2], Tb)):  # on its own shape: (almost) touching it
            on = coal.DistanceResult()
            coal.distance(point, coal.Transform3s(np.eye(3), p), shape, T, coal.DistanceRequest(), on)
            assert on.min_distance < 1e-6, on.min_distance
        assert np.linalg.norm(pb - pa) == pytest.approx(d, abs=COAL_SLACK + COAL_RELATIVE * d)
        np.testing.assert_allclose(normal, (pb - pa) / np.linalg.norm(pb - pa), atol=1e-9)
    assert checked >= 10, checked
