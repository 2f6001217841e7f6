"""The tip-locked mid-point study (Section IV-D): the tip holds a pose while a body point passes
the via-points and the body avoids the obstacle; the policy's internal velocities are projected
into the nullspace of the locked task."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kinematics import ContinuumRobot, WamArm
from nullspace.projection import NullspaceIntegrator
from nullspace.tasks import LOCKS, Task
from studies.problem import Evaluation, Problem
from studies.refinement import RefinementSettings
from studies.transfer import extract_rewards, fit_policy, make_robot, scaled_candidates


class NullspaceProblem(Problem):
    """q(t) integrated from the GMR velocities of Ω^q, projected into the nullspace of ``locked``;
    the tracked point is the backbone point at arc parameter ``tracked_point``."""

    body_snapshots = 20  # backbone drawn at 20 steps of every trial: the locked tip is visible

    def __init__(self, robot, t, policy, candidates, profile, locked: Task, tracked_point: float,
                 start: np.ndarray, integrator: NullspaceIntegrator | None = None):
        super().__init__(robot, t, policy, candidates, profile)
        self.locked = locked
        self.start = start  # (3n,) configuration on the locked task where every trial starts
        self.tracked_point = float(tracked_point)
        self.integrator = integrator or NullspaceIntegrator(locked)
        self.dt = float(t[1] - t[0])
        self._last_drift: dict[str, np.ndarray] | None = None

    def configurations(self, thetas: np.ndarray) -> np.ndarray:
        q_policy = self.policy.rollout(thetas, self.t)  # (B, N, n)
        velocities = np.diff(q_policy, axis=1) / self.dt
        start = np.broadcast_to(self.start, q_policy[:, 0].shape)
        q, errors, refused = self.integrator.integrate(start, velocities, self.dt, reference=q_policy[:, :-1])
        self._last_drift = {k: v.max(axis=1) for k, v in self.locked.drift(errors).items()}
        self._last_drift["refused_steps"] = refused
        return q

    def evaluate(self, thetas: np.ndarray) -> Evaluation:
        evaluation = super().evaluate(thetas)
        evaluation.drift = self._last_drift
        return evaluation


def track_in_nullspace(robot: ContinuumRobot, locked: Task, s: float, targets: np.ndarray, q0: np.ndarray,
                       iterations: int = 20, damping: float = 1e-6) -> np.ndarray:
    """Prioritised least-squares IK: hold ``locked`` exactly, bring the point at s to targets (N, 3)
    as closely as the nullspace allows. Δq = J1⁺e1 + (J2 N1)⁺ (e2 − J2 J1⁺ e1), warm-started."""
    q = q0.copy()
    out = np.empty((len(targets), robot.n_q))
    for step, target in enumerate(targets):
        for _ in range(iterations if step else 10 * iterations):
            e1, J1 = -locked.error(q), locked.jacobian(q)
            e2, J2 = target - robot.point(q, s), robot.point_jacobian(q, s)
            J1_pinv = J1.T @ np.linalg.inv(J1 @ J1.T + 1e-12 * np.eye(len(e1)))
            N1 = np.eye(robot.n_q) - J1_pinv @ J1
            first = J1_pinv @ e1
            A = J2 @ N1
            delta = first + A.T @ np.linalg.solve(A @ A.T + damping * np.eye(3), e2 - J2 @ first)
            q = q + delta
            if np.linalg.norm(delta) < 1e-9:
                break
        out[step] = q
    return out


def build_midpoint_setup(spec, scene, arm: WamArm, demo, demo_file: Path):
    from studies.spec import StudySetup

    m = scene.midpoint
    s = m.point if spec.point is None else spec.point
    robot = make_robot(scene)
    if not 0 < s <= robot.n_modules:
        raise ValueError(f"--point must be an arc parameter in (0, {robot.n_modules}], got {s}")
    demo_rewards = extract_rewards(scene, demo, arm, keep=m.viapoints, seed=0, obstacle=(m.obstacle_center, m.obstacle_radius),
                                   components=spec.reward_components)
    scale = s * robot.rest_length / arm.reach()  # rest arc length to the tracked point / WAM reach
    lock = spec.lock if spec.lock is not None else m.lock
    if isinstance(lock, str) and lock not in LOCKS:
        raise ValueError(f"unknown lock {lock!r}; expected one of {sorted(LOCKS)} or a callable (robot, position, angles) -> Task")
    factory = LOCKS[lock] if isinstance(lock, str) else lock
    locked = factory(robot, np.array(m.tip_position), np.array(m.tip_angles))
    start = _start_on_task(robot, locked)
    q_init = track_in_nullspace(robot, locked, s, scale * demo_rewards.tool, start)
    policy = fit_policy(demo_rewards.t, q_init, scene.policy.components)
    candidates = scaled_candidates(demo_rewards.candidates, scale, robot.body_radius)
    integrator = NullspaceIntegrator(locked, tracking_gain=m.tracking_gain)
    problem = NullspaceProblem(robot, demo_rewards.t, policy, candidates, demo_rewards.profile, locked, s, q_init[0], integrator)
    from studies.spec import set_reward_context

    set_reward_context(problem, scene, demo_rewards, scale)
    settings = RefinementSettings(spec.runs or m.runs, spec.iterations or m.iterations, m.best,
                                  m.initial_exploration, m.min_exploration)
    return StudySetup(spec, scene, demo_rewards, problem, scale, scale * demo_rewards.tool, settings, demo.sha256, demo_file)


def _start_on_task(robot: ContinuumRobot, locked: Task) -> np.ndarray:
    """A configuration on the locked task, reached from the straight pose by Gauss–Newton."""
    q = robot.straight()
    for _ in range(100):
        e, J = locked.error(q), locked.jacobian(q)
        if np.linalg.norm(e) < 1e-12:
            return q
        q = q - J.T @ np.linalg.solve(J @ J.T + 1e-12 * np.eye(len(e)), e)
    raise ValueError(f"the locked {locked.name} target {locked.target.tolist()} is not reachable from the straight pose")
