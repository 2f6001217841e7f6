"""The target-robot interface on both robots, the arm's transfer and locks, and bad arm input."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from kinematics import ContinuumRobot
from kinematics.arm_robot import ArmRobot
from kinematics.serial_arm import ArmError
from kinematics.target import TargetRobot
from nullspace.projection import NullspaceIntegrator
from nullspace.tasks import LOCKS, TipAxisTask, TipFrameTask, TipPositionTask
from studies.cli import main
from studies.errors import InputError

DATA = Path(__file__).resolve().parents[1] / "kinematics" / "data"
SCENES = Path(__file__).resolve().parents[1] / "studies" / "scenes"
READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def panda() -> ArmRobot:
    return ArmRobot(DATA / "panda.urdf", "panda_hand", 0.04, {"panda_finger_joint1": 0.02}, READY)


def robots() -> list[tuple[TargetRobot, np.ndarray]]:
    """Each robot with a configuration away from its start."""
    continuum = ContinuumRobot()
    rng = np.random.default_rng(3)
    return [(continuum, continuum.start() + 0.02 * rng.normal(size=continuum.n_q)),
            (panda(), READY + 0.2 * rng.normal(size=7))]


@pytest.mark.parametrize("index", [0, 1])
def test_interface_points_body_probe_and_jacobians(index):
    robot, q = robots()[index]
    tip = robot.tip_parameter
    body = robot.body_points(q, 4)
    assert body.shape == (robot.body_point_count(4), 3)
    assert np.allclose(robot.point(q, tip), robot.tip_position(q), atol=1e-12)  # the tip is s = tip_parameter
    assert np.allclose(robot.point(q, 0.0), body[0], atol=1e-12)
    s = 0.4 * tip
    point, jacobian = robot.point_and_jacobian(q, s)
    step = 1e-6
    numeric = np.column_stack([(robot.point(q + step * e, s) - robot.point(q - step * e, s)) / (2 * step)
                               for e in np.eye(robot.n_q)])
    assert np.allclose(jacobian, numeric, atol=1e-6)
    center = point + np.array([0.05, 0.0, 0.0])
    tracked, distance = robot.probe(q, s, center[None], 4)
    assert np.allclose(tracked, point, atol=1e-12)
    starts, ends = body[:-1], body[1:]  # the polyline through body_points(q, 4): its nearest point to the centre
    along = np.clip(np.sum((center - starts) * (ends - starts), axis=1) / np.sum((ends - starts) ** 2, axis=1), 0, 1)
    nearest = np.linalg.norm(starts + along[:, None] * (ends - starts) - center, axis=1).min()
    assert distance[0] == pytest.approx(nearest, abs=1e-12)
    symbol = ca.SX.sym("q", robot.n_q)
    position, rotation = robot.symbolic_tip(symbol)
    evaluate = ca.Function("tip", [symbol], [position, rotation])
    p, R = (np.array(v) for v in evaluate(q))
    assert np.allclose(p.ravel(), robot.tip_position(q)) and np.allclose(R, robot.tip_rotation(q))
    assert bool(robot.within_limits(robot.start()))
    low, high = robot.usage_limits
    assert np.all((robot.limit_usage(robot.start()) >= low) & (robot.limit_usage(robot.start()) <= high))


def test_arm_limit_usage_is_the_fraction_of_each_range():
    arm = panda()
    assert np.allclose(arm.limit_usage(arm.lower), 0) and np.allclose(arm.limit_usage(arm.upper), 1)
    beyond = arm.upper.copy()
    beyond[3] += 0.01
    assert not arm.within_limits(beyond) and arm.limit_usage(beyond)[3] > 1


def test_arm_transfer_follows_a_path_within_the_joint_limits():
    arm = panda()
    start = arm.tip_position(arm.start())
    path = start + np.linspace(0, 1, 40)[:, None] * np.array([0.1, 0.25, -0.1])
    q, residuals = arm.follow_tip(path)
    assert residuals.max() < 1e-6
    assert np.all(arm.within_limits(q))
    assert np.abs(np.diff(q, axis=0)).max() < 0.2  # step by step, no jump between branches


@pytest.mark.parametrize("lock", ["tip_position", "tip_pose", "tip_frame"])
def test_panda_lock_drift_stays_below_a_micrometre(lock):
    arm = panda()
    task = LOCKS[lock](arm, None, None)
    assert isinstance(task, {"tip_position": TipPositionTask, "tip_pose": TipAxisTask, "tip_frame": TipFrameTask}[lock])
    integrator = NullspaceIntegrator(task)
    rng = np.random.default_rng(0)
    velocities = 0.3 * rng.normal(size=(3, 100, arm.n_q))
    q, errors, refused = integrator.integrate(np.broadcast_to(arm.start(), (3, arm.n_q)), velocities, 0.01)
    drift = task.drift(errors)
    assert max(float(v.max()) for v in drift.values()) <= 1e-6
    assert np.ptp(q[:, :, 0]) > 1e-3  # the arm moved in the lock's nullspace


def test_arm_refuses_tilt_angles_and_a_lock_it_cannot_hold():
    with pytest.raises(InputError, match="leave \\[midpoint\\] tip_angles out"):
        LOCKS["tip_pose"](panda(), None, np.zeros(2))
    with pytest.raises(InputError, match="tip angles give its axis only"):
        LOCKS["tip_frame"](ContinuumRobot(), np.array([0, 0, 0.3]), np.zeros(2))


def test_arm_start_outside_the_limits_is_one_line():
    with pytest.raises(ArmError, match="panda_joint4 = 0 not in") as error:
        ArmRobot(DATA / "panda.urdf", "panda_hand", 0.04, start=np.zeros(7))
    assert "\n" not in str(error.value)


def scene_text(**replace: str) -> str:
    text = (SCENES / "ur5.toml").read_text().replace('file = "../data/wam_demo.csv"',
                                                      f'file = "{SCENES.parent / "data" / "wam_demo.csv"}"')
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    return text


@pytest.mark.parametrize("replace, message", [
    ({'tip_frame = "tool0"': 'tip_frame = "tool9"'}, "has no frame 'tool9'"),
    ({"placement = [0.45, 0.1, 0.3]": "placement = [2.0, 0.1, 0.3]"}, "beyond its reach of 1.329 m"),
    ({"start = [0.0, -1.571, 1.571, -1.571, -1.571, 0.0]": "start = [0.0, -1.571, 4.0, -1.571, -1.571, 0.0]"},
     "elbow_joint = 4 not in"),
    ({"placement = [0.45, 0.1, 0.3]": "placement = [0.45, 0.1, 0.3]\nmodules = 3"}, "do not apply to an arm"),
])
def test_bad_arm_scenes_exit_2_with_one_line(tmp_path, capfd, replace, message):
    scene = tmp_path / "arm.toml"
    scene.write_text(scene_text(**{k.replace("\\n", "\n"): v for k, v in replace.items()}))
    status = main(["study", "tip", "--scene", str(scene), "--runs", "2", "--iterations", "2", "--out", str(tmp_path / "out"),
                   "--no-rrd", "--no-figures", "--quiet"])
    err = capfd.readouterr().err
    assert status == 2 and err.count("\n") == 1 and message in err, err


def test_a_six_d_lock_on_a_six_joint_arm_is_refused(tmp_path, capfd):
    scene = tmp_path / "arm.toml"
    midpoint = (SCENES / "panda.toml").read_text().split("[midpoint]")[1].replace('lock = "tip_position"', 'lock = "tip_frame"')
    scene.write_text(scene_text() + "\n[midpoint]" + midpoint.replace("point = 3.5", "point = 3.0"))
    status = main(["study", "midpoint", "--scene", str(scene), "--runs", "2", "--iterations", "2", "--out",
                   str(tmp_path / "out"), "--no-rrd", "--no-figures", "--quiet"])
    err = capfd.readouterr().err
    assert status == 2 and err.count("\n") == 1 and "leaving no motion for the tracked point" in err, err


TOY_ARM = """<?xml version="1.0"?>
<robot name="toy3">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="hand"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.3"/>
    <axis xyz="0 0 1"/><limit lower="-2.9" upper="2.9" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.05"/>
    <axis xyz="0 1 0"/><limit lower="-2.0" upper="2.0" effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="0 0 0.45"/>
    <axis xyz="0 1 0"/><limit lower="-2.6" upper="2.6" effort="1" velocity="1"/></joint>
  <joint name="j4" type="revolute"><parent link="l3"/><child link="hand"/><origin xyz="0.4 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-2.6" upper="2.6" effort="1" velocity="1"/></joint>
  <link name="tool"/>
  <joint name="tool_joint" type="fixed"><parent link="hand"/><child link="tool"/><origin xyz="0.1 0 0"/></joint>
</robot>
"""


@pytest.mark.slow
def test_an_arm_written_here_runs_the_tip_study_from_a_scene_alone(tmp_path):
    (tmp_path / "toy.urdf").write_text(TOY_ARM)
    scene = tmp_path / "toy.toml"
    scene.write_text(scene_text(**{'urdf = "ur5"': 'urdf = "toy.urdf"', 'tip_frame = "tool0"': 'tip_frame = "tool"',
                                   "start = [0.0, -1.571, 1.571, -1.571, -1.571, 0.0]": "start = [0.0, 0.3, 1.2, 0.3]",
                                   "placement = [0.45, 0.1, 0.3]": "placement = [0.5, 0.0, 0.45]"}))
    out = tmp_path / "out"
    assert main(["study", "tip", "--scene", str(scene), "--runs", "4", "--iterations", "40", "--out", str(out),
                 "--no-rrd", "--no-figures", "--quiet"]) == 0
    import json
    summary = json.loads((out / "summary.json").read_text())
    assert summary["claims"]["runs_within_limits"] == 4 and summary["claims"]["runs_contact_free"] == 4


def test_a_frame_on_the_chain_is_a_tracked_point():
    """panda_link4 is the elbow's joint origin (vertex 3 of the chain polyline), panda_link5 the wrist's (4)."""
    arm, q = robots()[1]
    for frame, s in (("panda_link4", 3.0), ("panda_link5", 4.0)):
        point, jacobian = arm.point_and_jacobian(q, frame)
        expected, expected_jacobian = arm.point_and_jacobian(q, s)
        np.testing.assert_allclose(point, expected, atol=1e-12)
        np.testing.assert_allclose(jacobian, expected_jacobian, atol=1e-12)
        assert arm.reach(frame) == pytest.approx(arm.reach(s), abs=1e-12)
        center = point + np.array([0.0, 0.05, 0.0])
        tracked, distance = arm.probe(q, frame, center[None])
        np.testing.assert_allclose(tracked, point, atol=1e-12)
        assert distance[0] == pytest.approx(arm.probe(q, s, center[None])[1][0], abs=1e-12)
    with pytest.raises(ArmError, match="expected one of the chain's frames: panda_link0, .*, panda_hand") as error:
        arm.point(q, "panda_leftfinger")
    assert "\n" not in str(error.value)
    with pytest.raises(ValueError, match="frame names are an arm's"):
        ContinuumRobot().point(ContinuumRobot().start(), "panda_link4")


def test_a_tracked_frame_off_the_chain_is_one_line(tmp_path, capfd):
    scene = tmp_path / "panda.toml"
    text = (SCENES / "panda.toml").read_text().replace('file = "../data/wam_demo.csv"', f'file = "{SCENES.parent / "data" / "wam_demo.csv"}"')
    scene.write_text(text.replace("point = 3.5", 'point = "panda_rightfinger"'))
    status = main(["study", "midpoint", "--scene", str(scene), "--runs", "2", "--iterations", "2", "--out", str(tmp_path / "out"),
                   "--no-rrd", "--no-figures", "--quiet"])
    err = capfd.readouterr().err
    assert status == 2 and err.count("\n") == 1 and "'panda_rightfinger' is not on the chain" in err
    assert "panda_link4, panda_link5" in err, err


@pytest.fixture(scope="module")
def panda_midpoint():
    from studies.builtin.midpoint import STUDY as MIDPOINT
    from studies.pipeline.setup import StudySpec

    return MIDPOINT.setup(StudySpec("midpoint", scene_path=SCENES / "panda.toml")).problem


@pytest.mark.parametrize("lock", ["tip_position", "tip_pose", "tip_frame"])
def test_panda_lock_holds_over_the_studys_rollout_of_random_policies(panda_midpoint, lock):
    """The mid-point study's own rollout (GMR velocities of perturbed policies, the tracking pull,
    200 steps) with each lock held where the policy starts; the tip measured by Pinocchio."""
    import pinocchio as pin

    from studies.builtin.locked import NullspaceProblem

    problem = panda_midpoint
    robot, start = problem.robot, problem.start
    position, rotation = robot.tip_pose(start)
    task = {"tip_position": lambda: TipPositionTask(robot, position), "tip_pose": lambda: TipAxisTask(robot, position, rotation),
            "tip_frame": lambda: TipFrameTask(robot, position, rotation)}[lock]()
    locked = NullspaceProblem(robot, problem.t, problem.policy, problem.candidates, problem.profile, problem.tracked_point,
                              NullspaceIntegrator(task, tracking_gain=problem.integrator.tracking_gain), start)
    theta = problem.policy.encode()
    thetas = theta + 0.05 * np.abs(theta).max() * np.random.default_rng(7).normal(size=(4, theta.size))
    q = locked.rollout(thetas).q
    model = pin.buildModelFromUrdf(str(DATA / "panda.urdf"))
    data, hand = model.createData(), model.getFrameId("panda_hand")
    full = np.r_[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.02, 0.02]
    worst = np.zeros(3)  # position (m), tool axis (rad), whole rotation (rad)
    for row in q.reshape(-1, 7):
        full[:7] = row
        pin.framesForwardKinematics(model, data, full)
        frame = data.oMf[hand]
        axis = np.clip(frame.rotation[:, 2] @ rotation[:, 2], -1.0, 1.0)
        worst = np.maximum(worst, [np.linalg.norm(frame.translation - position), np.arccos(axis),
                                   np.linalg.norm(pin.log3(rotation.T @ frame.rotation))])
    held = {"tip_position": worst[:1], "tip_pose": worst[:2], "tip_frame": worst}[lock]
    assert held.max() <= 1e-6, worst
    assert np.abs(q - start).max() > 0.05  # the arm moved in the lock's nullspace


def test_tracking_beyond_the_plain_branch_keeps_the_limits_and_the_lock_and_comes_as_close_as_they_allow():
    """The Panda's hand held, its forearm point (s = 3.5) sent first along places it reaches (where
    the plain nullspace tracking takes it on a short move), then on a straight line to a place it
    reaches only with a joint beyond its URDF limits: the constrained tracking (IPOPT at every step)
    keeps every joint within the limits and the hand where it was (checked by Pinocchio), reaches
    the reachable targets, misses the last one by no more than the nearest of 200 hand-held
    configurations sampled within the limits, and is refused for missing by so much."""
    import pinocchio as pin
    from scipy.optimize import least_squares

    from kinematics.least_squares import NoSolutionError
    from nullspace.ik import MAX_MISS, track_constrained, track_in_nullspace, track_within_limits

    robot = panda()
    hand = robot.tip_position(READY)
    task = TipPositionTask(robot, hand)
    rng = np.random.default_rng(0)
    jacobian = lambda x: robot.point_and_jacobian(x, robot.tip_parameter)[1]  # noqa: E731
    within, beyond = [], []  # where the point goes with the hand held: within the limits, and only beyond them
    for bounds in ((robot.lower, robot.upper), (-np.inf, np.inf)):
        for _ in range(200):
            held = least_squares(lambda x: robot.tip_position(x) - hand, rng.uniform(robot.lower, robot.upper), jac=jacobian,
                                 bounds=bounds)
            if np.linalg.norm(held.fun) < 1e-6:
                (within if robot.within_limits(held.x) else beyond).append(robot.point(held.x, 3.5))
    within, beyond = np.array(within), np.array(beyond)
    start = robot.point(READY, 3.5)
    towards = within[np.argmin(np.abs(np.linalg.norm(within - start, axis=1) - 0.05))]  # a place 5 cm away
    short = track_in_nullspace(robot, task, 3.5, start + np.linspace(0, 1, 20)[:, None] * (towards - start), READY)
    assert robot.within_limits(short).all()
    near = np.array([robot.point(step, 3.5) for step in short])  # reachable by construction
    outside = beyond[np.argmax([np.linalg.norm(within - b, axis=1).min() for b in beyond])]
    targets = np.vstack([near, near[-1] + np.linspace(0.05, 1, 20)[:, None] * (outside - near[-1])])
    q = track_constrained(robot, task, 3.5, targets, READY)
    assert robot.within_limits(q).all()
    model = pin.buildModelFromUrdf(str(DATA / "panda.urdf"))
    data, frame = model.createData(), model.getFrameId("panda_hand")
    for step in q[::5]:
        pin.framesForwardKinematics(model, data, np.r_[step, 0.02, 0.02])
        assert np.linalg.norm(data.oMf[frame].translation - hand) <= 1e-8
    misses = np.linalg.norm(np.array([robot.point(step, 3.5) for step in q]) - targets, axis=1)
    assert misses[:len(near)].max() <= 1e-6
    nearest_within = np.linalg.norm(targets[-1] - within, axis=1).min()
    assert 0.01 < misses[-1] <= nearest_within + 1e-3, (misses[-1], nearest_within)
    spread = np.sqrt(np.mean(np.sum((targets - targets.mean(axis=0)) ** 2, axis=1)))
    if misses.max() > MAX_MISS * spread:
        with pytest.raises(NoSolutionError, match="kept within them at every step, it misses target"):
            track_within_limits(robot, task, 3.5, targets)
    else:
        np.testing.assert_allclose(track_within_limits(robot, task, 3.5, targets)[len(near):], q[len(near):], atol=1e-6)


def test_a_transferred_policy_beyond_the_joint_limits_is_refused_before_anything_runs(tmp_path, capfd, monkeypatch):
    """The Panda mid-point scene with one joint's URDF upper limit moved between the highest value
    the transfer's tracking gives that joint and the highest its transferred policy's rollout (Ω^q
    fitted to the tracking, integrated as every trial is) gives it: the tracking still holds, the
    policy does not, and the study is refused in one line naming the transferred policy, before
    any directory is made."""
    import re

    import studies.builtin.locked as locked
    from studies.builtin.midpoint import STUDY as MIDPOINT
    from studies.pipeline.setup import StudySpec

    tracked = []
    track = locked.track_within_limits
    monkeypatch.setattr(locked, "track_within_limits", lambda *args: tracked.append(track(*args)) or tracked[-1])
    problem = MIDPOINT.setup(StudySpec("midpoint", scene_path=SCENES / "panda.toml")).problem
    monkeypatch.undo()
    rollout = problem.rollout(problem.policy.encode()[None]).q[0]
    beyond = rollout.max(axis=0) - tracked[0].max(axis=0)
    joint = int(np.argmax(beyond))
    assert beyond[joint] > 1e-4  # the policy's rollout goes a little beyond the tracking somewhere
    upper = (rollout[:, joint].max() + tracked[0][:, joint].max()) / 2
    urdf = (DATA / "panda.urdf").read_text()
    at = urdf.index(f'<joint name="panda_joint{joint + 1}"')
    limit = re.compile(r'upper="([-0-9.]+)"').search(urdf, at)
    assert limit is not None
    (tmp_path / "panda.urdf").write_text(urdf[:limit.start(1)] + f"{upper:.6f}" + urdf[limit.end(1):])
    scene = (SCENES / "panda.toml").read_text().replace('urdf = "panda"', f'urdf = "{tmp_path / "panda.urdf"}"')
    scene = scene.replace('file = "../data/wam_demo.csv"', f'file = "{SCENES.parent / "data" / "wam_demo.csv"}"')
    (tmp_path / "tight.toml").write_text(scene)
    out = tmp_path / "out"
    status = main(["study", "midpoint", "--scene", str(tmp_path / "tight.toml"), "--out", str(out), "--quiet", "--no-rrd"])
    err = capfd.readouterr().err
    assert status == 2 and err.count("\n") == 1 and "the transferred policy" in err, err
    assert not out.exists()
