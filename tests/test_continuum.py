"""STIFF-FLOP chain against an independent numpy implementation written from the paper."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kinematics import ContinuumRobot

L0 = 0.1


def paper_rotation(Q):
    """R_(i-1)i exactly as printed in Section III."""
    a, b, c = Q
    return np.array(
        [
            [-a * a + b * b + c * c, -2 * b * a, 2 * a * c],
            [-2 * b * a, a * a + c * c - b * b, 2 * b * c],
            [-2 * a * c, -2 * b * c, c * c - a * a - b * b],
        ]
    ) / (Q @ Q)


def arc_point(Q, s):
    """Point at fraction s of a circular arc whose chord is Q, from the circle's geometry."""
    rho = np.hypot(Q[0], Q[1])
    if rho < 1e-14:
        return s * np.asarray(Q, dtype=float)
    theta = 2 * np.arctan2(rho, Q[2])  # bending angle
    radius = np.linalg.norm(Q) / (2 * np.sin(theta / 2))
    direction = np.array([Q[0] / rho, Q[1] / rho, 0.0])
    return radius * 2 * np.sin(s * theta / 2) ** 2 * direction + radius * np.sin(s * theta) * np.array([0, 0, 1.0])


def chain(q, s=None):
    """Tip (and optionally the point at arc parameter s) by the paper's y = Q1 + R01 Q2 + ..."""
    modules = np.asarray(q).reshape(-1, 3)
    p, R = np.zeros(3), np.eye(3)
    for i, Q in enumerate(modules):
        if s is not None and i <= s <= i + 1 and (s < i + 1 or i == len(modules) - 1):
            return p + R @ arc_point(Q, s - i)
        p, R = p + R @ Q, R @ paper_rotation(Q)
    return p, R


def random_configurations(rng, count, n=3, bend=0.04):
    q = np.tile([0.0, 0.0, L0], n) + rng.normal(scale=bend, size=(count, 3 * n))
    q[:, 2::3] = np.abs(q[:, 2::3]) + 0.02
    return q


@pytest.fixture(scope="module")
def robot():
    return ContinuumRobot(3, L0, 0.01)


def test_tip_matches_paper_formula(robot):
    rng = np.random.default_rng(0)
    q = random_configurations(rng, 50, bend=0.08)  # includes strongly bent modules
    q[0] = robot.straight()
    q[1, :2] = 0.0  # one straight module among bent ones
    for qi, y, R in zip(q, robot.tip_position(q), robot.tip_rotation(q)):
        y_ref, R_ref = chain(qi)
        np.testing.assert_allclose(y, y_ref, atol=1e-14)
        np.testing.assert_allclose(R, R_ref, atol=1e-13)


def test_rotations_are_proper(robot):
    R = robot.tip_rotation(random_configurations(np.random.default_rng(1), 100, bend=0.1))
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


@pytest.mark.parametrize("s", [0.0, 0.3, 1.0, 1.5, 2.25, 3.0])
def test_points_match_arc_geometry(robot, s):
    q = random_configurations(np.random.default_rng(2), 20, bend=0.06)
    got = robot.point(q, s)
    for qi, p in zip(q, got):
        np.testing.assert_allclose(p, chain(qi, s), atol=1e-13)


def test_tip_is_point_at_n(robot):
    q = random_configurations(np.random.default_rng(3), 20)
    np.testing.assert_allclose(robot.point(q, 3.0), robot.tip_position(q), atol=1e-15)


def test_arc_tangent_is_next_module_axis(robot):
    """R·e3 is the tangent of the arc at the module tip (orientation depends only on Q)."""
    q = random_configurations(np.random.default_rng(4), 10)
    h = 1e-6
    tangent = (robot.point(q, 1.0) - robot.point(q, 1.0 - h)) / h
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    R01 = np.array([paper_rotation(qi[:3]) for qi in q])
    np.testing.assert_allclose(tangent, R01[:, :, 2], atol=1e-5)


def central_difference(f, q, h=1e-6):
    columns = []
    for k in range(q.size):
        dq = np.zeros_like(q)
        dq[k] = h
        columns.append((f(q + dq) - f(q - dq)) / (2 * h))
    return np.stack(columns, axis=-1)


def test_task_jacobian_matches_finite_differences(robot):
    for q in random_configurations(np.random.default_rng(5), 10, bend=0.05):
        np.testing.assert_allclose(robot.task_jacobian(q), central_difference(robot.task, q), atol=1e-7)


@pytest.mark.parametrize("s", [0.5, 1.5, 2.9])
def test_point_jacobian_matches_finite_differences(robot, s):
    for q in random_configurations(np.random.default_rng(6), 5, bend=0.05):
        np.testing.assert_allclose(
            robot.point_jacobian(q, s), central_difference(lambda x: robot.point(x, s), q), atol=1e-7
        )


@pytest.mark.parametrize("s", [0.5, 1.5, 3.0])
def test_straight_modules_are_smooth(robot, s):
    """Value and derivative finite at Q1 = Q2 = 0 and continuous across the series threshold."""
    q = robot.straight()
    J = robot.point_jacobian(q, s)
    assert np.all(np.isfinite(J)) and np.all(np.isfinite(robot.task_jacobian(q)))
    np.testing.assert_allclose(J, central_difference(lambda x: robot.point(x, s), q, h=1e-5), atol=1e-6)
    for eps in (1e-7, 1e-5, 1e-3):  # both sides of the Taylor-branch threshold (ρ/Q3 = 1e-4)
        bent = q.copy()
        bent[0] = eps
        np.testing.assert_allclose(robot.point(bent, s), chain(bent, s), atol=1e-14)
        np.testing.assert_allclose(robot.point_jacobian(bent, s), J, atol=50 * eps / L0)


def test_body_points_follow_the_backbone(robot):
    q = random_configurations(np.random.default_rng(7), 4)
    points = robot.body_points(q, per_module=4)
    assert points.shape == (4, 13, 3)
    np.testing.assert_allclose(points[:, 0], 0.0)
    np.testing.assert_allclose(points[:, -1], robot.tip_position(q), atol=1e-15)
    np.testing.assert_allclose(points[:, 6], robot.point(q, 1.5), atol=1e-15)


@pytest.mark.parametrize("per_module", [1, 2, 3, 4, 5, 8])
def test_body_points_match_the_arc_geometry_for_any_spacing(robot, per_module):
    """The body's trig-free arcs (Chebyshev recurrences, half angles) against the circle's geometry,
    strongly bent modules and exactly straight ones included."""
    q = random_configurations(np.random.default_rng(11), 20, bend=0.08)
    q[0, :2] = 0.0  # a straight first module
    q[1] = robot.straight()
    points = robot.body_points(q, per_module)
    for qi, body in zip(q, points):
        expected = [chain(qi, min(j / per_module, 3.0)) for j in range(1, 3 * per_module + 1)]
        np.testing.assert_allclose(body[1:], expected, atol=2e-15)


def test_probe_is_the_tracked_point_and_the_polyline_distance(robot):
    q = random_configurations(np.random.default_rng(12), 50, bend=0.06)
    centers = np.array([[0.05, 0.02, 0.2], [0.0, 0.0, 0.1], [-0.1, 0.04, 0.25]])
    body = robot.body_points(q, 4)
    for s in (3.0, 1.5, 2.3, 0.0):
        tracked, distances = robot.probe(q, s, centers, per_module=4)
        np.testing.assert_allclose(tracked, robot.point(q, s), atol=1e-15)
        # brute force: the distance to densely sampled points of every segment
        along = np.linspace(0.0, 1.0, 2001)[:, None]
        for k, center in enumerate(centers):
            segments = body[:, :-1, None] + along * (body[:, 1:, None] - body[:, :-1, None])  # (B, 12, 2001, 3)
            brute = np.linalg.norm(segments - center, axis=-1).min(axis=(1, 2))
            assert np.all(distances[:, k] <= brute + 1e-15) and np.all(brute - distances[:, k] < 1e-4)
    tracked, distances = robot.probe(q[0], 3.0, centers[0], per_module=4)
    assert tracked.shape == (3,) and distances.shape == (1,)
    with pytest.raises(ValueError, match="centers must be finite"):
        robot.probe(q, 3.0, np.array([np.nan, 0.0, 0.0]))


def test_batch_equals_loop(robot):
    q = random_configurations(np.random.default_rng(8), 7)
    W, J = robot.task_and_jacobian(q)
    for i, qi in enumerate(q):
        np.testing.assert_array_equal(W[i], robot.task(qi))
        np.testing.assert_array_equal(J[i], robot.task_jacobian(qi))
        np.testing.assert_array_equal(robot.point(q, 1.5)[i], robot.point(qi, 1.5))


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-0.08, 0.08), min_size=9, max_size=9), st.floats(0.0, 3.0))
def test_point_finite_everywhere(values, s):
    robot = ContinuumRobot(3, L0, 0.01)
    q = robot.straight() + np.array(values)
    q[2::3] = np.maximum(q[2::3], 0.03)
    assert np.all(np.isfinite(robot.point(q, s))) and np.all(np.isfinite(robot.point_jacobian(q, s)))


def test_other_module_counts():
    robot = ContinuumRobot(4, 0.05, 0.01)
    q = random_configurations(np.random.default_rng(9), 3, n=4)
    for qi, y in zip(q, robot.tip_position(q)):
        np.testing.assert_allclose(y, chain(qi)[0], atol=1e-14)
    assert robot.task_jacobian(q).shape == (3, 5, 12)


def test_inverse_kinematics_tracks_with_fixed_orientation(robot):
    t = np.linspace(0, 1, 40)
    targets = np.stack([0.05 * np.sin(2 * t), 0.03 * t, 0.26 - 0.02 * t], axis=1)
    q, residuals = robot.inverse_kinematics(targets)
    assert q.shape == (40, 9) and residuals.max() < 1e-9
    np.testing.assert_allclose(robot.tip_position(q), targets, atol=1e-9)
    np.testing.assert_allclose(robot.task(q)[:, 3:], 0.0, atol=1e-9)


@pytest.mark.parametrize(
    "q, message",
    [
        (np.zeros(8), "shape"),
        (np.full((2, 3, 9), 0.1), "shape"),
        (np.r_[np.nan, np.zeros(8) + 0.1], "NaN"),
        (np.r_[0.1, 0.1, 0.1, 0.0, 0.0, 0.0, 0.1, 0.1, 0.1], "module 2 is degenerate"),
    ],
)
def test_bad_configurations_are_rejected(robot, q, message):
    with pytest.raises(ValueError, match=message):
        robot.task(q)


def test_bad_arc_parameter_and_robot():
    robot = ContinuumRobot()
    with pytest.raises(ValueError, match="arc parameter"):
        robot.point(robot.straight(), 3.5)
    with pytest.raises(ValueError, match="rest_length"):
        ContinuumRobot(3, -0.1)


def test_module_bent_past_half_a_circle_matches_the_arc(robot):
    """Q3 < 0 (bending angle > π): still the arc through Q, no Taylor branch taken."""
    q = robot.straight()
    q[:3] = [0.03, 0.0, -0.01]
    for s in (0.3, 0.8, 1.0):
        np.testing.assert_allclose(robot.point(q, s), chain(q, s), atol=1e-14)
    q[:3] = [0.0, 0.0, -0.05]
    with pytest.raises(ValueError, match="module 1 is degenerate"):
        robot.point(q, 1.0)


@pytest.mark.parametrize("radius, angle", [(0.2, 0.3), (0.05, 1.5), (0.08, 3.0)])
def test_module_length_is_the_arc_length(radius, angle):
    """A planar arc of radius r through angle θ ends at (r(1 − cos θ), 0, r sin θ): L = rθ."""
    robot = ContinuumRobot(2, 0.1, 0.01)
    arc = [radius * (1 - np.cos(angle)), 0.0, radius * np.sin(angle)]
    lengths = robot.module_lengths(np.array(arc + [0.0, 0.0, 0.07]))
    np.testing.assert_allclose(lengths, [radius * angle, 0.07], rtol=1e-12)
