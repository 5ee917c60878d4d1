"""Tests of planner.path against Pinocchio's SE(3) interpolation and plain geometry."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from planner.path import beyond_curve, curve_distance, path_deviation, screw_length, screw_path, screw_positions


def _random_pose(rng: np.random.Generator, angle_scale: float = 1.0) -> np.ndarray:
    return pin.SE3(pin.exp3(angle_scale * rng.normal(size=3)), rng.normal(size=3)).homogeneous


def _translation(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def test_screw_path_matches_pinocchio(ref):
    rng = np.random.default_rng(0)
    for _ in range(10):
        Ta, Tb = _random_pose(rng), _random_pose(rng)
        poses = screw_path(Ta, Tb, samples=11)
        assert poses.shape == (11, 4, 4)
        np.testing.assert_allclose(poses[0], Ta, atol=1e-12)
        np.testing.assert_allclose(poses[-1], Tb, atol=1e-10)
        for s, T in zip(np.linspace(0, 1, 11), poses, strict=True):
            np.testing.assert_allclose(T, ref.screw_pose(Ta, Tb, s), atol=1e-10)
            interp = pin.SE3.Interpolate(pin.SE3(Ta), pin.SE3(Tb), s).homogeneous
            np.testing.assert_allclose(T, interp, atol=1e-10)


def test_screw_positions_match_pinocchio(ref):
    rng = np.random.default_rng(1)
    for scale in (1.0, 1e-8, 0.0):  # general, tiny rotation (series branch), pure translation
        Ta = _random_pose(rng)
        Tb = Ta @ _random_pose(rng, angle_scale=scale)
        points = screw_positions(Ta, Tb, samples=33)
        expected = np.array([ref.screw_pose(Ta, Tb, s)[:3, 3] for s in np.linspace(0, 1, 33)])
        np.testing.assert_allclose(points, expected, atol=1e-10)


def test_screw_length():
    # pure translation: a straight segment
    length, angle = screw_length(_translation([0.1, 0.2, 0.3]), _translation([0.4, -0.2, 0.3]))
    assert abs(length - 0.5) < 1e-12 and abs(angle) < 1e-12
    # pure rotation by θ about z through a point at distance r from the tip: arc r θ
    r, theta = 0.7, 2.0
    Ta = _translation([r, 0, 0])
    Tb = np.eye(4)
    Tb[:3, :3] = pin.exp3(np.array([0, 0, theta]))
    Tb[:3, 3] = Tb[:3, :3] @ np.array([r, 0, 0])
    length, angle = screw_length(Ta, Tb, samples=2001)
    assert abs(angle - theta) < 1e-12
    assert abs(length - r * theta) < 1e-6


def test_path_deviation_zero_on_curve(ref):
    rng = np.random.default_rng(2)
    Ta, Tb = _random_pose(rng), _random_pose(rng)
    s = rng.uniform(0, 1, size=50)
    on_curve = np.array([ref.screw_pose(Ta, Tb, si)[:3, 3] for si in s])
    d = path_deviation(on_curve, Ta, Tb)
    assert d.shape == (50,)
    # chord of 257 samples: for this curve's length scale the sagitta is well below 0.1 mm
    assert np.max(d) < 1e-4


def test_path_deviation_perpendicular_offset():
    Ta, Tb = _translation([0, 0, 0]), _translation([1.0, 0, 0])
    rng = np.random.default_rng(3)
    s = rng.uniform(0, 1, size=20)
    offset = rng.uniform(0, 0.3, size=20)
    direction = rng.normal(size=(20, 2))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    points = np.column_stack([s, offset[:, None] * direction])
    np.testing.assert_allclose(path_deviation(points, Ta, Tb), offset, atol=1e-12)
    # beyond the ends: distance to the end point
    np.testing.assert_allclose(
        path_deviation(np.array([[1.3, 0.4, 0.0], [-0.3, 0.0, 0.0]]), Ta, Tb), [0.5, 0.3], atol=1e-12
    )


def test_path_deviation_many_points_chunked():
    """More than one chunk of points gives the same as point by point."""
    Ta, Tb = _translation([0, 0, 0]), _translation([0, 0, 2.0])
    rng = np.random.default_rng(4)
    points = rng.normal(size=(700, 3))
    expected = []
    for p in points:  # distance to the segment from (0,0,0) to (0,0,2)
        z = np.clip(p[2], 0, 2)
        expected.append(np.linalg.norm(p - [0, 0, z]))
    np.testing.assert_allclose(path_deviation(points, Ta, Tb), expected, atol=1e-12)


def test_path_deviation_equals_distance_to_every_segment(ref):
    """Against the distance to all 256 segments of the sampled curve, on curved screws
    (large rotations about an axis far from the origin make tight helices and circles)."""
    rng = np.random.default_rng(21)
    for _ in range(30):
        Ta = _random_pose(rng, angle_scale=2.0)
        Tb = _random_pose(rng, angle_scale=2.0)
        curve = np.array([ref.screw_pose(Ta, Tb, s)[:3, 3] for s in np.linspace(0, 1, 257)])
        a, ab = curve[:-1], np.diff(curve, axis=0)
        points = curve[rng.integers(0, 257, 40)] + rng.normal(scale=rng.choice([1e-3, 0.1, 1.0]), size=(40, 3))
        expected = []
        for p in points:
            t = np.clip(np.sum((p - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-300), 0, 1)
            expected.append(np.min(np.linalg.norm(p - (a + t[:, None] * ab), axis=1)))
        np.testing.assert_allclose(path_deviation(points, Ta, Tb), expected, rtol=0, atol=1e-12)


def test_curve_distance_is_exact_on_folded_uneven_polylines():
    """Against every segment, on random walks whose segments differ in length by 100x and fold back on
    themselves (the nearest segment is then often not beside the nearest samples)."""
    rng = np.random.default_rng(23)
    for _ in range(40):
        steps = rng.normal(size=(int(rng.integers(2, 120)), 3)) * rng.choice([1e-3, 1e-2, 1e-1], size=(1, 1))
        steps *= rng.choice([0.1, 1.0, 10.0], size=(len(steps), 1))
        curve = np.cumsum(np.vstack((rng.normal(size=(1, 3)), steps)), axis=0)
        points = curve[rng.integers(0, len(curve), 30)] + rng.normal(scale=rng.choice([1e-4, 1e-2, 1.0]), size=(30, 3))
        a, ab = curve[:-1], np.diff(curve, axis=0)
        expected = []
        for p in points:
            t = np.clip(np.sum((p - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-300), 0, 1)
            expected.append(np.min(np.linalg.norm(p - (a + t[:, None] * ab), axis=1)))
        np.testing.assert_allclose(curve_distance(points, curve), expected, rtol=0, atol=1e-12)
    single = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(curve_distance(np.array([[1.0, 2.0, 7.0]]), single), [4.0])


def test_beyond_curve_agrees_with_the_distance_to_every_segment(ref):
    """The cheap sample pre-test of beyond_curve never changes the answer (brute force over segments)."""
    rng = np.random.default_rng(22)
    flagged = 0
    for _ in range(30):
        Ta, Tb = _random_pose(rng, angle_scale=2.0), _random_pose(rng, angle_scale=2.0)
        curve = np.array([ref.screw_pose(Ta, Tb, s)[:3, 3] for s in np.linspace(0, 1, 257)])
        a, ab = curve[:-1], np.diff(curve, axis=0)
        points = curve[rng.integers(0, 257, 40)] + rng.normal(scale=rng.choice([1e-3, 3e-3, 1e-2]), size=(40, 3))
        distance = []
        for p in points:
            t = np.clip(np.sum((p - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-300), 0, 1)
            distance.append(np.min(np.linalg.norm(p - (a + t[:, None] * ab), axis=1)))
        expected = np.array(distance) > 3e-3
        np.testing.assert_array_equal(beyond_curve(points, curve, 3e-3), expected)
        first = int(rng.integers(-5, 250))
        near = (first, first + int(rng.integers(0, 40)))  # any window, even a wrong one: same answer
        np.testing.assert_array_equal(beyond_curve(points, curve, 3e-3, near), expected)
        for empty in ((-5, -1), (300, 310), (10, 5)):  # windows with no sample in them
            np.testing.assert_array_equal(beyond_curve(points, curve, 3e-3, empty), expected)
        flagged += int(expected.sum())
    assert 0 < flagged < 30 * 40  # both answers occur
