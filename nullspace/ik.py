"""Prioritised inverse kinematics on a locked task, with the project's damped least-squares solver.

- :func:`reach_task`: Gauss–Newton from the straight pose onto the locked task (a start configuration).
- :func:`track_in_nullspace`: hold the locked task exactly and bring a body point to a sequence of
  targets as closely as its nullspace allows,
  Δq = J1⁺e1 + (J2 N1)⁺ (e2 − J2 J1⁺ e1),  N1 = I − J1⁺J1  (J1: locked task, J2: the point).
"""

from __future__ import annotations

import numpy as np

from kinematics import ContinuumRobot
from kinematics.least_squares import DampedLeastSquares, NoSolutionError
from nullspace.tasks import Task

LOCK_DAMPING = 1e-12  # λ of the locked task's pseudo-inverse: only there to keep JJᵀ invertible


def reach_task(robot: ContinuumRobot, locked: Task, iterations: int = 100, tolerance: float = 1e-12) -> np.ndarray:
    """A configuration (3n,) on ``locked``, from the straight pose; raises :class:`NoSolutionError`."""
    solver = DampedLeastSquares(damping=LOCK_DAMPING, iterations=iterations, tolerance=tolerance)
    def residual(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e, J = locked.error_and_jacobian(q)
        return -e, J

    q, converged = solver.solve(residual, robot.straight())
    if not converged:
        raise NoSolutionError(f"the locked {locked.name} target {locked.target.tolist()} is not reachable from the straight pose")
    return q


def track_in_nullspace(robot: ContinuumRobot, locked: Task, s: float, targets: np.ndarray, q0: np.ndarray,
                       iterations: int = 20, damping: float = 1e-6) -> np.ndarray:
    """q (N, 3n) holding ``locked`` while the point at arc parameter s follows targets (N, 3) m,
    warm-started from q0 (3n,); ``damping`` is λ (m²) of the point task in the nullspace."""
    solver = DampedLeastSquares(damping=LOCK_DAMPING, iterations=iterations, tolerance=0.0, step_tolerance=1e-9)
    def locked_residual(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e1, J1 = locked.error_and_jacobian(q)
        return -e1, J1

    def point_in_nullspace(target: np.ndarray):
        def motion(q, J1, J1_pinv, first):
            point, J2 = robot.point_and_jacobian(q, s)
            e2 = target - point
            A = J2 @ (np.eye(robot.n_q) - J1_pinv @ J1)
            return A.T @ np.linalg.solve(A @ A.T + damping * np.eye(3), e2 - J2 @ first)
        return motion

    return solver.track(lambda target: locked_residual, targets, q0, point_in_nullspace)
