"""WAM forward kinematics by Pinocchio on the shipped URDF, against a DH product."""

import numpy as np
import pytest

from kinematics import WamArm
from kinematics.wam_urdf import URDF_PATH, WAM_DH, wam_urdf_text

# The Barrett WAM 7-DOF's standard DH table, typed from the WAM Arm User's Manual (as checked on this
# machine in ../shared/FACTS.md), not read from the project: (a [m], α [rad], d [m]) for joints 1..7,
# no θ offsets; the tool plate is DH frame 7 (d7 = 0.06 m to the flange, no rotation).
MANUAL_DH = [
    (0.0, -np.pi / 2, 0.0),
    (0.0, np.pi / 2, 0.0),
    (0.045, -np.pi / 2, 0.55),
    (-0.045, np.pi / 2, 0.0),
    (0.0, -np.pi / 2, 0.3),
    (0.0, np.pi / 2, 0.0),
    (0.0, 0.0, 0.06),
]
MANUAL_LIMITS = [(-2.6, 2.6), (-2.0, 2.0), (-2.8, 2.8), (-0.9, 3.1), (-4.76, 1.24), (-1.6, 1.6), (-3.0, 3.0)]  # rad, same manual


def rot_z(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def rot_x(alpha):
    c, s = np.cos(alpha), np.sin(alpha)
    return np.array([[1.0, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])


def trans(x, y, z):
    T = np.eye(4)
    T[:3, 3] = x, y, z
    return T


def dh_tool(q):
    """The tool plate in DH frame 0: the product of A_i = Rz(θ_i)·Tz(d_i)·Tx(a_i)·Rx(α_i) over the manual's table."""
    T = np.eye(4)
    for theta, (a, alpha, d) in zip(q, MANUAL_DH, strict=True):
        T = T @ rot_z(theta) @ trans(0, 0, d) @ trans(a, 0, 0) @ rot_x(alpha)
    return T


@pytest.fixture(scope="module")
def wam():
    return WamArm()


def test_reference_poses(wam):
    """Poses worked out by hand from the manual's table (no matrix product): straight up, the flange is
    at d3 + d5 + d7 = 0.55 + 0.3 + 0.06 = 0.91 m (a3 and a4 cancel); with the shoulder pitched by
    q2 = π/2 the straight arm points along x0; with the elbow bent by q4 = π/2 the forearm (d5 + d7 =
    0.36 m) points along x0 from the elbow at (a3, 0, d3 − a4) = (0.045, 0, 0.595), tool z along x0."""
    np.testing.assert_allclose(wam.tool_positions(np.zeros((1, 7)))[0], [0, 0, 0.91], atol=1e-12)
    np.testing.assert_allclose(wam.tool_positions(np.array([[0, np.pi / 2, 0, 0, 0, 0, 0]]))[0], [0.91, 0, 0], atol=1e-12)
    elbow = wam.tool_placements(np.array([[0, 0, 0, np.pi / 2, 0, 0, 0]]))[0]
    np.testing.assert_allclose(elbow[:3, 3], [0.045 + 0.36, 0, 0.595], atol=1e-12)
    np.testing.assert_allclose(elbow[:3, :3], [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], atol=1e-12)  # columns: tool x, y, z


def test_the_projects_table_and_limits_are_the_manuals(wam):
    np.testing.assert_array_equal([row[:3] for row in WAM_DH], MANUAL_DH)
    np.testing.assert_array_equal(np.column_stack([wam.lower, wam.upper]), MANUAL_LIMITS)


def test_pinocchio_matches_dh_product(wam):
    """At 50 random joint vectors within the manual's limits: the whole tool transform, not only its position."""
    rng = np.random.default_rng(0)
    lower, upper = np.array(MANUAL_LIMITS).T
    Q = rng.uniform(lower, upper, size=(50, 7))
    placements = wam.tool_placements(Q)
    for q, T in zip(Q, placements, strict=True):
        np.testing.assert_allclose(T, dh_tool(q), atol=1e-12)
    np.testing.assert_allclose(wam.tool_positions(Q), placements[:, :3, 3])


def test_shipped_urdf_is_generated_from_the_table():
    assert URDF_PATH.read_text() == wam_urdf_text()


def test_link_points_span_base_to_tool(wam):
    Q = np.zeros((2, 7))
    points = wam.link_points(Q, per_link=5)
    np.testing.assert_allclose(points[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(points[:, -1], wam.tool_positions(Q), atol=1e-12)
    steps = np.linalg.norm(np.diff(points[0], axis=0), axis=1)
    assert steps.max() < 0.12 and steps.min() > 0


def test_joint_out_of_limits_names_joint_and_step(wam):
    Q = np.zeros((3, 7))
    Q[2, 3] = 3.5
    with pytest.raises(ValueError, match="joint4 at step 2"):
        wam.tool_positions(Q)
    with pytest.raises(ValueError, match="shape"):
        wam.tool_positions(np.zeros((3, 6)))
    with pytest.raises(ValueError, match="not finite"):
        wam.tool_positions(np.full((1, 7), np.nan))


def test_missing_frame_and_bad_urdf(tmp_path):
    with pytest.raises(ValueError, match="no frame 'flange'"):
        WamArm(tool_frame="flange")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot>")
    with pytest.raises(ValueError, match="cannot load URDF"):
        WamArm(bad)
    with pytest.raises(FileNotFoundError):
        WamArm(tmp_path / "missing.urdf")
