"""Redundancy tasks (exact Jacobians), the tip-locked projection, and the midpoint study."""

import json

import casadi as ca
import numpy as np
import pytest

from kinematics import ContinuumRobot
from nullspace import BodyPointTask, NullspaceIntegrator, TipPoseTask, TipPositionTask
from studies.runner.run import run_study
from recount import recount
from studies.outputs.recording import count_trials
from studies.builtin.midpoint import STUDY as MIDPOINT
from studies.pipeline.scene import DEFAULT_SCENE
from studies.pipeline.setup import StudySpec


@pytest.fixture(scope="module")
def robot():
    return ContinuumRobot(3, 0.1, 0.012)


def configurations(robot, count, seed=0, spread=0.02):
    return robot.straight() + np.random.default_rng(seed).normal(scale=spread, size=(count, robot.n_q))


TASKS = [  # one of each redundancy task, made for a robot
    lambda r: TipPoseTask(r, [0.01, 0.0, 0.29], [0.05, -0.02]),
    lambda r: TipPositionTask(r, [0.0, 0.01, 0.3]),
    lambda r: BodyPointTask(r, 1.5, [0.02, 0.0, 0.15]),
]


def central_difference(f, q, h=1e-6):
    return np.stack([(f(q + h * e) - f(q - h * e)) / (2 * h) for e in np.eye(q.size)], axis=-1)


@pytest.mark.parametrize("make", TASKS)
def test_task_errors_and_exact_jacobians(robot, make):
    task = make(robot)
    q = configurations(robot, 4)
    errors, jacobians = task.error(q), task.jacobian(q)
    assert errors.shape == (4, task.dim) and jacobians.shape == (4, task.dim, 9)
    for qi, e, J in zip(q, errors, jacobians):
        np.testing.assert_array_equal(e, task.error(qi))
        np.testing.assert_allclose(J, central_difference(task.error, qi), atol=1e-7)
    both = task.error_and_jacobian(q)  # the one-evaluation path the IK loops use
    np.testing.assert_array_equal(both[0], errors)
    np.testing.assert_array_equal(both[1], jacobians)
    if isinstance(task, BodyPointTask):
        np.testing.assert_allclose(errors, robot.point(q, 1.5) - task.target, atol=1e-15)
        point, jacobian = robot.point_and_jacobian(q, 1.5)
        np.testing.assert_array_equal(point, robot.point(q, 1.5))
        np.testing.assert_array_equal(jacobian, robot.point_jacobian(q, 1.5))


def test_the_tip_poses_axis_drift_is_the_angle_between_unit_axes(robot):
    a, b = np.array([0.3, -0.2]), np.array([0.0, 0.1])
    za = np.array([np.tan(0.3), np.tan(-0.2), 1.0])
    zb = np.array([0.0, np.tan(0.1), 1.0])
    expected = np.arccos(za @ zb / np.linalg.norm(za) / np.linalg.norm(zb))
    task = TipPoseTask(robot, [0.0, 0.0, 0.3], b)
    drift = task.drift(np.array([[0.003, 0.0, -0.004, *(a - b)], [0.0, 0.0, 0.0, 1e-12, 0.0]]))
    np.testing.assert_allclose(drift["axis_rad"][0], expected, rtol=1e-12)
    np.testing.assert_allclose(drift["position_m"][0], 0.005, rtol=1e-14)
    assert drift["axis_rad"][1] < 1e-11  # accurate for tiny angles (no arccos of a rounded 1)


def tip_locked_rollout(robot, integrator, runs=6, steps=150, seed=1):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, steps)
    amplitude = rng.normal(scale=0.03, size=(runs, 1, robot.n_q))
    velocities = amplitude * np.cos(2 * np.pi * t[None, :-1, None])
    start = np.tile(robot.straight(), (runs, 1))
    return integrator.integrate(start, velocities, float(t[1] - t[0]))


def test_projection_holds_the_tip_and_moves_the_body(robot):
    task = TipPoseTask(robot, [0.0, 0.0, 0.3])
    q, errors, refused = tip_locked_rollout(robot, NullspaceIntegrator(task))
    drift = task.drift(errors)
    assert drift["position_m"].max() < 1e-9 and drift["axis_rad"].max() < 1e-9
    assert refused.sum() == 0
    # independent check on the configurations themselves
    np.testing.assert_allclose(robot.tip_position(q.reshape(-1, 9)), np.tile([0, 0, 0.3], (q.shape[0] * q.shape[1], 1)), atol=1e-9)
    mid = robot.point(q.reshape(-1, 9), 1.5).reshape(q.shape[0], q.shape[1], 3)
    assert np.linalg.norm(mid - mid[:, :1], axis=-1).max() > 5e-3  # the body did move


def test_single_first_order_correction_drifts(robot):
    """Without the Gauss–Newton corrections the tip is not held to 1e-6."""
    task = TipPoseTask(robot, [0.0, 0.0, 0.3])
    q, errors, _ = tip_locked_rollout(robot, NullspaceIntegrator(task, corrections=0, tolerance=1.0))
    assert task.drift(errors)["position_m"].max() > 1e-6


def test_batch_equals_separate_runs(robot):
    task = TipPoseTask(robot, [0.0, 0.0, 0.3])
    integrator = NullspaceIntegrator(task)
    q, errors, _ = tip_locked_rollout(robot, integrator, runs=3)
    rng = np.random.default_rng(1)
    amplitude = rng.normal(scale=0.03, size=(3, 1, robot.n_q))
    t = np.linspace(0, 1, 150)
    velocities = amplitude * np.cos(2 * np.pi * t[None, :-1, None])
    for b in range(3):
        qb, _, _ = integrator.integrate(robot.straight()[None], velocities[b : b + 1], float(t[1] - t[0]))
        np.testing.assert_array_equal(qb[0], q[b])


def test_lock_guard_holds_where_corrections_fail(robot):
    """A step that would break the lock beyond the tolerance is refused: the configuration holds."""
    task = TipPoseTask(robot, [0.0, 0.0, 0.3])
    integrator = NullspaceIntegrator(task, corrections=0, tolerance=1e-7)
    q, errors, refused = tip_locked_rollout(robot, integrator)
    assert refused.sum() > 0
    assert np.abs(errors).max() <= 1e-7


@pytest.mark.slow
def test_midpoint_study_shows_the_papers_claims(tmp_path):
    """Default scene, 20 runs × 100 iterations (Section IV-D), rerun recording included."""
    s = run_study(MIDPOINT, StudySpec("midpoint"), tmp_path, rrd=True, quiet=True)
    c = s.claims
    assert s.candidates == ["viapoint_2", "viapoint_3", "obstacle"] and s.tracked_point == 1.5
    assert s.tip_drift["position_m"] <= 1e-6 and s.tip_drift["axis_rad"] <= 1e-6
    assert c.initial_contact_steps > 0
    counted = recount(tmp_path)  # from results.npz with plain numpy, not the project's counting
    assert counted == {key: getattr(c, key) for key in counted}
    assert counted["runs_contact_free"] == 20 and counted["runs_closer_than_initial"] >= 18 and counted["runs_improved"] == 20
    assert counted["runs_within_limits"] == 20
    assert sum(count_trials(tmp_path / "trials.rrd").values()) == 20 * 100


@pytest.mark.slow
def test_four_module_robot_keeps_only_its_tip_position(tmp_path):
    from studies.cli import main

    scene = str(DEFAULT_SCENE.parent / "four_modules.toml")
    assert main(["study", "midpoint", "--scene", scene, "--runs", "3", "--iterations", "5",
                 "--out", str(tmp_path), "--no-rrd", "--no-figures", "--quiet"]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["tracked_point"] == 2.0 and set(s["tip_drift"]) == {"position_m", "refused_steps"}
    assert s["tip_drift"]["position_m"] <= 1e-6
    q = np.load(tmp_path / "results.npz")["final_q"]
    robot = ContinuumRobot(4, 0.075, 0.012)
    np.testing.assert_allclose(robot.tip_position(q.reshape(-1, 12)), np.tile([0, 0, 0.3], (q.size // 12, 1)), atol=1e-6)


@pytest.mark.slow
def test_custom_lock_example(tmp_path):
    from studies.examples.custom_lock import main

    s = main(tmp_path, runs=2, iterations=4, rrd=False, figures=False, quiet=True)
    assert s.tip_drift["position_m"] <= 1e-6
    q = np.load(tmp_path / "results.npz")["final_q"].reshape(-1, 12)
    tip = ContinuumRobot(4, 0.075, 0.012).tip_position(q)
    np.testing.assert_allclose(tip[:, :2], 0.0, atol=1e-6)
    assert np.ptp(tip[:, 2]) > 1e-4  # the height is free


def test_fused_midpoint_scoring_matches_scoring_the_rollout_afterwards():
    """The probe inside the integration's compiled call gives what robot.probe of the integrated
    configurations gives (the tracked point, obstacle distances, rewards, returns)."""
    problem = MIDPOINT.setup(StudySpec("midpoint")).problem
    thetas = problem.policy.encode() + np.random.default_rng(4).normal(scale=0.01, size=(3, problem.policy.dim))
    fused, separate = problem.evaluate(thetas), problem.score(problem.rollout(thetas))
    np.testing.assert_array_equal(fused.q, separate.q)
    np.testing.assert_allclose(fused.tracked, separate.tracked, rtol=0, atol=1e-14)
    np.testing.assert_allclose(fused.rewards, separate.rewards, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fused.returns, separate.returns, rtol=1e-13)
    assert fused.drift.keys() == separate.drift.keys()
    for name in fused.drift:  # the compiled drift (the task's symbolic_drift) against numpy's drift of the errors
        np.testing.assert_allclose(fused.drift[name], separate.drift[name], rtol=1e-12, atol=1e-18)


def test_a_probe_is_evaluated_at_every_integrated_configuration(robot):
    import casadi as ca

    from kinematics.compiled import build_function

    integrator = NullspaceIntegrator(TipPoseTask(robot, robot.tip_position(robot.straight()), [0.0, 0.0]), tracking_gain=5.0)
    q, shift = ca.SX.sym("q", robot.n_q), ca.SX.sym("shift", 3)
    probe = build_function("test_probe_midpoint_shifted", [q, shift], [robot.symbolic_point(q, 1, 0.5) + shift], ["q", "shift"], ["p"])
    start = np.tile(robot.straight() + 0.001, (2, 1))
    velocities = np.random.default_rng(0).normal(scale=0.01, size=(2, 10, robot.n_q))
    shift = np.array([0.1, -0.2, 0.3])
    q_path, _, _, values = integrator.integrate(start, velocities, 0.05, probe=probe, probe_parameters=shift)
    assert values.shape == (2, 11, 3)
    np.testing.assert_allclose(values, robot.point(q_path.reshape(-1, robot.n_q), 1.5).reshape(2, 11, 3) + shift, atol=1e-15)
    with pytest.raises(ValueError, match="takes 3 parameters, got 2"):
        integrator.integrate(start, velocities, 0.05, probe=probe, probe_parameters=[1.0, 2.0])


def test_settling_the_same_start_again_gives_the_same_numbers_and_a_new_start_new_ones(robot):
    integrator = NullspaceIntegrator(TipPoseTask(robot, robot.tip_position(robot.straight()) + [0.002, 0.0, -0.001], [0.0, 0.0]))
    start = np.tile(robot.straight() + 0.002, (3, 1))
    q1, e1 = integrator.settle_onto_task(start)
    expected = q1.copy()
    q1[:] = 0.0  # the caller's arrays are its own: the kept result is not changed through them
    q2, e2 = integrator.settle_onto_task(start.copy())
    np.testing.assert_array_equal(q2, expected)
    np.testing.assert_array_equal(e2, e1)
    assert np.max(np.abs(e2)) < 1e-10
    q3, _ = integrator.settle_onto_task(start + 0.001)
    assert not np.allclose(q3, expected)


@pytest.mark.parametrize("make", TASKS)
def test_every_tasks_drift_is_the_closed_form_of_its_error(robot, make):
    """A position's drift is its norm; the tip pose's the norm of its position part (its axis: above)."""
    task = make(robot)
    errors = np.random.default_rng(3).normal(scale=1e-3, size=(2, 3, task.dim))
    drift = task.drift(errors)
    assert drift.keys() == task.symbolic_drift(ca.SX.sym("e", task.dim)).keys() and drift["position_m"].shape == (2, 3)
    np.testing.assert_allclose(drift["position_m"], np.linalg.norm(errors[..., :3], axis=-1), rtol=1e-14)


def test_a_task_is_a_small_typed_interface(robot):
    from nullspace.tasks import Task, TaskError

    class NoExpression(Task):
        name, dim = "no_expression", 3

    class NoDim(Task):
        name = "no_dim"

        def expression(self, q):
            return robot.symbolic_point_at(q, 1.5)

    class Point(NoDim):
        dim = 3

    with pytest.raises(TypeError, match="abstract method"):
        NoExpression(robot, np.zeros(3))
    with pytest.raises(TaskError, match="the task 'no_dim' .* must declare dim"):
        NoDim(robot, np.zeros(3))
    errors = np.array([[3e-3, 0.0, 4e-3]])
    assert Point(robot, np.zeros(3)).drift(errors)["error"] == pytest.approx([5e-3], rel=1e-14)  # the default: the norm


class _WrongSize(TipPositionTask):
    """Declares 1 entry, gives 3."""
    name = "wrong_size"
    dim = 1

    def __init__(self, robot):
        super().__init__(robot, np.zeros(1))


class _NotANumber(TipPositionTask):
    name = "not_a_number"

    def expression(self, q):
        return super().expression(q) * ca.sqrt(-1 - q[0] ** 2)


class _NaNDrift(TipPositionTask):
    name = "nan_drift"

    def drift(self, error):
        return {"position_m": np.full(error.shape[:-1], np.nan)}


@pytest.mark.parametrize("make, message", [
    (lambda robot: _WrongSize(robot), r"the task 'wrong_size' \(.*_WrongSize\) declares dim = 1 but its expression\(q\) is 3×1"),
    (lambda robot: _NotANumber(robot, np.zeros(3)), r"the task 'not_a_number' .* is not finite at the starting configuration"),
    (lambda robot: _NaNDrift(robot, np.zeros(3)), r"the task 'nan_drift' .* is not finite .* drift \{'position_m': nan\}"),
    (lambda robot: TipPositionTask(robot, np.zeros(4)), r"the task 'tip_position' \(TipPositionTask\): its target must be dim = 3"),
])
def test_a_task_that_cannot_be_used_is_refused_by_name(robot, make, message):
    from nullspace.tasks import TaskError, check_task

    with pytest.raises(TaskError, match=message):
        check_task(make(robot), robot.straight())
    check_task(TipPositionTask(robot, np.zeros(3)), robot.straight())  # a task that can: accepted


def wrong_size_lock(robot, position, angles):
    """A lock factory (module level: run.json names it) whose task declares the wrong size."""
    return _WrongSize(robot)


@pytest.mark.slow
def test_a_study_on_a_task_that_cannot_be_used_is_refused_before_it_writes(tmp_path):
    from studies.builtin.midpoint import MidpointOptions
    from nullspace.tasks import TaskError

    spec = StudySpec("midpoint", runs=1, iterations=1, options=MidpointOptions(lock="test_nullspace:wrong_size_lock"))
    with pytest.raises(TaskError, match="the task 'wrong_size'"):
        run_study(MIDPOINT, spec, tmp_path / "out", rrd=False, figures=False, quiet=True)
    assert not (tmp_path / "out").exists()
