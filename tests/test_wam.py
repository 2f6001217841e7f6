"""WAM forward kinematics by Pinocchio on the shipped URDF, against a DH product."""

import numpy as np
import pytest

from kinematics import WamArm
from kinematics.wam_urdf import URDF_PATH, WAM_DH, wam_urdf_text


def dh_tool(q):
    """Standard DH product A_i = Rz(θ)·Tz(d)·Tx(a)·Rx(α), written from the manual's table."""
    T = np.eye(4)
    for theta, (a, alpha, d, _, _) in zip(q, WAM_DH):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        T = T @ np.array(
            [[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1]]
        )
    return T


@pytest.fixture(scope="module")
def wam():
    return WamArm()


def test_reference_poses(wam):
    np.testing.assert_allclose(wam.tool_positions(np.zeros((1, 7)))[0], [0, 0, 0.91], atol=1e-6)
    q = np.array([[0.3, -0.5, 0.7, 1.2, -0.4, 0.6, -0.9]])
    np.testing.assert_allclose(wam.tool_positions(q)[0], [-0.140789, 0.192537, 0.743298], atol=1e-6)


def test_pinocchio_matches_dh_product(wam):
    rng = np.random.default_rng(0)
    Q = rng.uniform(wam.lower, wam.upper, size=(50, 7))
    placements = wam.tool_placements(Q)
    for q, T in zip(Q, placements):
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
