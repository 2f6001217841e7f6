"""Serial arms from URDFs (kinematics.serial_arm) against Pinocchio, and the tool-frame errors of
kinematics.tip_errors."""

import textwrap

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from kinematics.continuum import tip_axis_angles
from kinematics.errors import InputError
from kinematics.serial_arm import ArmError, FrameNotFoundError, SerialArm, geometric_jacobian
from kinematics.tip_errors import axis_error, frame_error, position_axis_error, position_error, rotation_error
from kinematics.wam_urdf import URDF_PATH as WAM_URDF

DATA = WAM_URDF.parent
PANDA_READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])  # hand pointing down

# A chain with every kind of joint, typed here: a prismatic joint along z of a tilted origin, a revolute
# joint about the unaligned axis (0.3, 0.5, 0.81), a revolute joint that mimics it (θ = −0.5·θ_twist +
# 0.1), a continuous joint, a fixed tool frame, and a finger off the chain with limits [0.1, 0.5].
TOY_URDF = textwrap.dedent("""\
    <?xml version="1.0"?>
    <robot name="toy">
      <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/><link name="tool"/><link name="finger"/>
      <joint name="slide" type="prismatic"><parent link="base"/><child link="l1"/>
        <origin xyz="0.1 0 0.2" rpy="0.1 0.2 0.3"/><axis xyz="0 0 1"/><limit lower="0" upper="0.2" effort="1" velocity="1"/></joint>
      <joint name="twist" type="revolute"><parent link="l1"/><child link="l2"/>
        <origin xyz="0 0.1 0.3" rpy="0 0 0"/><axis xyz="0.3 0.5 0.81"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
      <joint name="follow" type="revolute"><parent link="l2"/><child link="l3"/>
        <origin xyz="0.2 0 0" rpy="0 0.5 0"/><axis xyz="1 0 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
        <mimic joint="twist" multiplier="-0.5" offset="0.1"/></joint>
      <joint name="spin" type="continuous"><parent link="l3"/><child link="l4"/>
        <origin xyz="0 0 0.15" rpy="0 0 0"/><axis xyz="0 1 0"/></joint>
      <joint name="tool_joint" type="fixed"><parent link="l4"/><child link="tool"/><origin xyz="0.05 0.02 0.1" rpy="0.3 0 0"/></joint>
      <joint name="finger_joint" type="revolute"><parent link="l2"/><child link="finger"/>
        <origin xyz="0 0 0.05"/><axis xyz="0 0 1"/><limit lower="0.1" upper="0.5" effort="1" velocity="1"/></joint>
    </robot>
    """)

# name → (URDF, tip frame, locked given, the joints the test expects as q, every locked value expected,
# mimic joint → (primary, multiplier, offset) as read from the URDF by eye)
CASES = {
    "wam": (DATA / "wam7.urdf", "tool", None, [f"joint{i}" for i in range(1, 8)], {}, {}),
    "panda": (DATA / "panda.urdf", "panda_hand_tcp", None, [f"panda_joint{i}" for i in range(1, 8)],
              {"panda_finger_joint1": 0.0}, {"panda_finger_joint2": ("panda_finger_joint1", 1.0, 0.0)}),
    "panda_right_finger": (DATA / "panda.urdf", "panda_rightfinger", {"panda_finger_joint1": 0.03},
                           [f"panda_joint{i}" for i in range(1, 8)], {"panda_finger_joint1": 0.03},
                           {"panda_finger_joint2": ("panda_finger_joint1", 1.0, 0.0)}),
    "ur5": (DATA / "ur5.urdf", "tool0", None, ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
                                              "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"], {}, {}),
    "toy": (None, "tool", None, ["slide", "twist", "spin"], {"finger_joint": 0.1}, {"follow": ("twist", -0.5, 0.1)}),
}


@pytest.fixture(scope="module")
def toy_urdf(tmp_path_factory):
    path = tmp_path_factory.mktemp("urdf") / "toy.urdf"
    path.write_text(TOY_URDF)
    return path


def case(name, toy_urdf):
    path, tip, locked, joints, locked_values, mimics = CASES[name]
    return (path or toy_urdf), tip, locked, joints, locked_values, mimics


def sampling_box(arm):
    """The joint limits, a continuous joint's ±inf as ±π."""
    return np.where(np.isfinite(arm.lower), arm.lower, -np.pi), np.where(np.isfinite(arm.upper), arm.upper, np.pi)


def pinocchio_configuration(model, values):
    """Pinocchio's q (nq,) from joint name → θ (a continuous joint as cos θ, sin θ)."""
    q = np.zeros(model.nq)
    for joint_id in range(1, model.njoints):
        theta, index = values[model.names[joint_id]], model.idx_qs[joint_id]
        if model.joints[joint_id].nq == 2:
            q[index:index + 2] = np.cos(theta), np.sin(theta)
        else:
            q[index] = theta
    return q


def chain_frames(model, tip):
    """Frame ids carried by the root or by a joint of the chain from the root to ``tip``."""
    chain, joint = {0}, model.frames[model.getFrameId(tip)].parentJoint
    while joint > 0:
        chain.add(joint)
        joint = model.parents[joint]
    return [i for i, frame in enumerate(model.frames) if frame.parentJoint in chain]


@pytest.mark.parametrize("name", list(CASES))
def test_frames_and_jacobians_match_pinocchio(name, toy_urdf):
    """Every frame of the chain, 100 random configurations within the limits: position, rotation and
    the 6-D Jacobian (Pinocchio's LOCAL_WORLD_ALIGNED, its columns mapped to q by the chain rule:
    a mimic joint's column adds multiplier × into its primary's) to 1e-12."""
    path, tip, locked, joints, locked_values, mimics = case(name, toy_urdf)
    arm = SerialArm(path, tip, locked)
    assert arm.joint_names == joints and arm.dof == len(joints) and arm.locked == locked_values
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    frame_ids = chain_frames(model, tip)
    q = ca.SX.sym("q", arm.dof)
    outputs = []
    for frame_id in frame_ids:
        position, rotation = arm.symbolic_frame(model.frames[frame_id].name, q)
        outputs += [position, rotation, geometric_jacobian(position, rotation, q)]
    function = ca.Function("frames", [q], outputs)
    low, high = sampling_box(arm)
    Q = np.random.default_rng(1).uniform(low, high, size=(100, arm.dof))
    assert np.all(arm.within_limits(Q))
    results = function.map(len(Q))(Q.T)
    worst = 0.0
    for b, qb in enumerate(Q):
        values = dict(zip(joints, qb)) | locked_values
        values |= {mimic: m * values[primary] + o for mimic, (primary, m, o) in mimics.items()}
        pin.computeJointJacobians(model, data, pinocchio_configuration(model, values))
        pin.updateFramePlacements(model, data)
        for f, frame_id in enumerate(frame_ids):
            full = pin.getFrameJacobian(model, data, frame_id, pin.LOCAL_WORLD_ALIGNED)
            expected = np.column_stack([full[:, model.idx_vs[model.getJointId(j)]] for j in joints])
            for mimic, (primary, multiplier, _) in mimics.items():
                if primary in joints:
                    expected[:, joints.index(primary)] += multiplier * full[:, model.idx_vs[model.getJointId(mimic)]]
            position = np.asarray(results[3 * f])[:, b]
            rotation = np.asarray(results[3 * f + 1])[:, 3 * b:3 * b + 3]
            jacobian = np.asarray(results[3 * f + 2])[:, arm.dof * b:arm.dof * (b + 1)]
            placement = data.oMf[frame_id]
            worst = max(worst, np.abs(position - placement.translation).max(),
                        np.abs(rotation - placement.rotation).max(), np.abs(jacobian - expected).max())
    assert worst <= 1e-12, f"{name}: largest difference from Pinocchio {worst:.3g}"


def test_mimic_jacobian_matches_finite_differences(toy_urdf):
    """The mimic joint's share of the Jacobian, independently of Pinocchio: central differences of the
    position and of R (angular velocity from ΔR Rᵀ) in each entry of q."""
    arm = SerialArm(toy_urdf, "tool")
    q0 = np.array([0.07, 0.6, -1.3])
    position, rotation = arm.frame_placement(q0)
    step = 1e-6
    columns = []
    for k in range(arm.dof):
        dq = np.zeros(arm.dof)
        dq[k] = step
        (p_plus, r_plus), (p_minus, r_minus) = arm.frame_placement(q0 + dq), arm.frame_placement(q0 - dq)
        w = (r_plus - r_minus) / (2 * step) @ rotation.T
        columns.append(np.concatenate([(p_plus - p_minus) / (2 * step), [w[2, 1], w[0, 2], w[1, 0]]]))
    np.testing.assert_allclose(arm.frame_jacobian(q0), np.column_stack(columns), atol=1e-8)


def test_aligned_axes_give_plain_rotations():
    """About x, y, z the rotation's entries are exactly cos, sin, 0 and 1 (no 1 − (1 − c))."""
    from kinematics.serial_arm import axis_rotation

    angle = 0.7
    c, s = np.cos(angle), np.sin(angle)
    for axis, expected in (((1, 0, 0), [[1, 0, 0], [0, c, -s], [0, s, c]]), ((0, 1, 0), [[c, 0, s], [0, 1, 0], [-s, 0, c]]),
                           ((0, 0, 1), [[c, -s, 0], [s, c, 0], [0, 0, 1]])):
        np.testing.assert_array_equal(np.array(ca.DM(axis_rotation(np.array(axis, float), angle))), expected)


@pytest.mark.parametrize("name", ["wam", "panda", "ur5", "toy"])
def test_compiled_batches_agree_and_rotations_are_orthonormal(name, toy_urdf):
    """1000 configurations, limits ignored (±2π): RᵀR = I and det R = 1; a batch equals its rows one
    by one; within the limits, the chain polyline starts at the root and ends at the tip, within reach()."""
    path, tip, locked, *_ = case(name, toy_urdf)
    arm = SerialArm(path, tip, locked)
    Q = np.random.default_rng(2).uniform(-2 * np.pi, 2 * np.pi, size=(1000, arm.dof))
    positions, rotations = arm.frame_placement(Q)
    assert positions.shape == (1000, 3) and rotations.shape == (1000, 3, 3)
    np.testing.assert_allclose(np.einsum("bki,bkj->bij", rotations, rotations), np.broadcast_to(np.eye(3), (1000, 3, 3)), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=1e-14)
    one_p, one_r = arm.frame_placement(Q[7])
    np.testing.assert_array_equal(one_p, positions[7])
    np.testing.assert_array_equal(one_r, rotations[7])
    assert arm.frame_jacobian(Q[:5]).shape == (5, 6, arm.dof)
    inside = np.clip(Q, *sampling_box(arm))  # (a prismatic joint beyond its limits reaches farther)
    points = arm.chain_points(inside)
    np.testing.assert_array_equal(points[:, 0], 0.0)
    np.testing.assert_allclose(points[:, -1], arm.frame_placement(inside)[0], atol=1e-15)
    assert np.linalg.norm(points, axis=-1).max() <= arm.reach()


def test_limits_reach_and_locked_defaults(toy_urdf):
    wam = SerialArm(WAM_URDF, "tool")
    np.testing.assert_array_equal(wam.lower, [-2.6, -2.0, -2.8, -0.9, -4.76, -1.6, -3.0])
    np.testing.assert_array_equal(wam.upper, [2.6, 2.0, 2.8, 3.1, 1.24, 1.6, 3.0])
    # Segments of the WAM's chain: (0.045, 0, 0.55) to joint 4, 0.045 to joint 5, 0.3 to joint 6, 0.06 to the tool.
    assert wam.reach() == pytest.approx(np.hypot(0.045, 0.55) + 0.045 + 0.3 + 0.06, abs=1e-15)
    np.testing.assert_allclose(wam.chain_points(np.zeros(7)), [[0, 0, 0], [0.045, 0, 0.55], [0, 0, 0.55], [0, 0, 0.85], [0, 0, 0.91]], atol=1e-15)
    toy = SerialArm(toy_urdf, "tool")
    np.testing.assert_array_equal(toy.lower, [0.0, -2.0, -np.inf])
    np.testing.assert_array_equal(toy.upper, [0.2, 2.0, np.inf])
    assert toy.locked == {"finger_joint": 0.1}  # 0 clipped into [0.1, 0.5]
    np.testing.assert_array_equal(toy.within_limits(np.array([[0.1, 0.0, 40.0], [0.3, 0.0, 0.0], [np.nan, 0.0, 0.0]])),
                                  [True, False, False])
    locked_twist = SerialArm(toy_urdf, "tool", locked={"twist": 0.4})
    assert locked_twist.joint_names == ["slide", "spin"]
    np.testing.assert_allclose(locked_twist.frame_placement(np.array([0.05, 1.0]))[0], toy.frame_placement(np.array([0.05, 0.4, 1.0]))[0],
                               atol=1e-15)


def write(tmp_path, body):
    path = tmp_path / "arm.urdf"
    path.write_text(f'<?xml version="1.0"?>\n<robot name="bad">\n{textwrap.dedent(body)}</robot>\n')
    return path


def one_line_error(error_type, call, *words):
    with pytest.raises(error_type) as caught:
        call()
    message = str(caught.value)
    assert "\n" not in message and isinstance(caught.value, InputError)
    for word in words:
        assert word in message, message
    return caught.value


def test_bad_inputs_are_one_line_input_errors(tmp_path, toy_urdf):
    panda = DATA / "panda.urdf"
    missing = one_line_error(FrameNotFoundError, lambda: SerialArm(panda, "panda_hnd"), "no frame 'panda_hnd'", "panda_hand")
    assert missing.name == "panda_hnd" and "panda_hand_tcp" in missing.frames
    one_line_error(ArmError, lambda: SerialArm(panda, "panda_link0"), "no free movable joint", "panda_link0")
    one_line_error(ArmError, lambda: SerialArm(toy_urdf, "tool", locked={"slide": 0.1, "twist": 0.0, "spin": 0.0}),
                   "no free movable joint")
    one_line_error(ArmError, lambda: SerialArm(panda, "panda_hand", locked={"panda_finger_joint1": 0.05}),
                   "panda_finger_joint1", "outside its limits [0, 0.04]")
    one_line_error(ArmError, lambda: SerialArm(panda, "panda_hand", locked={"panda_finger": 0.0}), "'panda_finger'",
                   "panda_finger_joint1")
    one_line_error(ArmError, lambda: SerialArm(panda, "panda_hand", locked={"panda_finger_joint2": 0.0}),
                   "mimics 'panda_finger_joint1'")
    arm = SerialArm(panda, "panda_hand")
    one_line_error(ArmError, lambda: arm.symbolic_frame("panda_leftfinger", ca.SX.sym("q", 7)),
                   "'panda_leftfinger' is not on the chain", "panda_finger_joint1")
    floating = write(tmp_path, """\
        <link name="world"/><link name="base"/><link name="arm"/>
        <joint name="float" type="floating"><parent link="world"/><child link="base"/></joint>
        <joint name="j" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
          <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
        """)
    one_line_error(ArmError, lambda: SerialArm(floating, "arm"), "root joint float", "floating base")
    ambiguous = write(tmp_path, """\
        <link name="base"/><link name="b"/><link name="elbow"/>
        <joint name="elbow" type="revolute"><parent link="base"/><child link="b"/><axis xyz="0 0 1"/>
          <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
        <joint name="to_elbow" type="fixed"><parent link="b"/><child link="elbow"/><origin xyz="0 0 0.1"/></joint>
        """)
    one_line_error(ArmError, lambda: SerialArm(ambiguous, "elbow"), "'elbow' is ambiguous")
    assert SerialArm(ambiguous, "b").dof == 1  # a link and its joint, at one place: one frame
    mimic_of_mimic = write(tmp_path, """\
        <link name="base"/><link name="a"/><link name="b"/><link name="c"/>
        <joint name="r" type="revolute"><parent link="base"/><child link="a"/><axis xyz="0 0 1"/>
          <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
        <joint name="s" type="revolute"><parent link="a"/><child link="b"/><axis xyz="1 0 0"/>
          <limit lower="-1" upper="1" effort="1" velocity="1"/><mimic joint="r" multiplier="2"/></joint>
        <joint name="t" type="revolute"><parent link="b"/><child link="c"/><axis xyz="0 1 0"/>
          <limit lower="-1" upper="1" effort="1" velocity="1"/><mimic joint="s" multiplier="3"/></joint>
        """)
    one_line_error(ArmError, lambda: SerialArm(mimic_of_mimic, "c"), "cannot read its mimic joints", "not a mimic itself")
    one_line_error(FileNotFoundError, lambda: SerialArm(tmp_path / "none.urdf", "tool"), "not found")


# ---------------------------------------------------------------------------------------- tool errors


@pytest.fixture(scope="module")
def panda():
    return SerialArm(DATA / "panda.urdf", "panda_hand_tcp")


def lock_errors(arm, target_q):
    """Function q → (e3, J3, e5, J5, e6, J6) for the tool locked at its placement at ``target_q``."""
    q = ca.SX.sym("q", arm.dof)
    position, rotation = arm.symbolic_tip(q)
    target_position, target_rotation = arm.frame_placement(target_q)
    errors = [position_error(position, target_position),
              position_axis_error(position, rotation, target_position, target_rotation),
              frame_error(position, rotation, target_position, target_rotation)]
    return ca.Function("lock", [q], [out for e in errors for out in (e, ca.jacobian(e, q))])


@pytest.mark.parametrize("pose", ["generic", "ready"])
def test_lock_errors_vanish_at_the_target_with_full_rank(panda, pose):
    """At the target: 3-D, 5-D and 6-D errors are 0 and their Jacobians have rank 3, 5 and 6 (a generic
    pose and the Panda's ready pose, hand down)."""
    q0 = np.random.default_rng(3).uniform(panda.lower, panda.upper) if pose == "generic" else PANDA_READY
    values = [np.array(v) for v in lock_errors(panda, q0)(q0)]
    for (error, jacobian), size in zip(zip(values[::2], values[1::2]), (3, 5, 6)):
        assert error.shape == (size, 1) and np.abs(error).max() <= 1e-15
        singular = np.linalg.svd(jacobian, compute_uv=False)
        assert len(singular) == size and singular.min() > 1e-3 * singular.max()


def test_lock_errors_are_smooth_where_tilt_angles_jump(panda):
    """With the hand's z axis straight down, both atan2(z_x, z_z) and atan2(z_y, z_z) jump by 2π between neighbouring poses;
    the 5-D and 6-D errors (target elsewhere) change by O(step), their Jacobians are finite and continuous."""
    _, rotation = panda.frame_placement(PANDA_READY)
    np.testing.assert_allclose(rotation[:, 2], [0, 0, -1], atol=1e-15)
    function = lock_errors(panda, np.random.default_rng(4).uniform(panda.lower, panda.upper))
    step = np.zeros(7)
    step[1] = step[4] = 1e-7  # joint 2 tips z_x, joint 5 z_y, to either sign
    tilt = ca.Function("tilt", [q := ca.SX.sym("q", 7)], [tip_axis_angles(panda.symbolic_tip(q)[1][:, 2])])
    assert np.all(np.abs(np.array(tilt(PANDA_READY + step)) - np.array(tilt(PANDA_READY - step))) > 6)
    at, plus, minus = ([np.array(v) for v in function(q)] for q in (PANDA_READY, PANDA_READY + step, PANDA_READY - step))
    for a, p, m in zip(at, plus, minus):
        assert np.all(np.isfinite(a))
        assert np.abs(p - m).max() < 1e-5


def test_axis_and_rotation_errors_closed_forms():
    """A tool tilted by φ about the target's x: the axis error is (0, −sin φ) (y*·z = −sin φ), the
    rotation error sin φ·e_x; the roll about z moves the axis error not at all."""
    phi, roll = 0.3, 1.1
    tilted = np.array([[1, 0, 0], [0, np.cos(phi), -np.sin(phi)], [0, np.sin(phi), np.cos(phi)]])
    rolled = tilted @ np.array([[np.cos(roll), -np.sin(roll), 0], [np.sin(roll), np.cos(roll), 0], [0, 0, 1]])
    np.testing.assert_allclose(np.array(ca.DM(axis_error(ca.SX(tilted), np.eye(3)))).ravel(), [0, -np.sin(phi)], atol=1e-16)
    np.testing.assert_allclose(np.array(ca.DM(axis_error(ca.SX(rolled), np.eye(3)))).ravel(), [0, -np.sin(phi)], atol=1e-16)
    np.testing.assert_allclose(np.array(ca.DM(rotation_error(ca.SX(tilted), np.eye(3)))).ravel(), [np.sin(phi), 0, 0], atol=1e-16)
    with pytest.raises(ValueError, match="axis must be 0, 1 or 2"):
        axis_error(ca.SX(tilted), np.eye(3), axis=3)
