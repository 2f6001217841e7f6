"""One damped least-squares solver for every inverse kinematics of the project.

A problem is a callable ``residual(q) -> (e, J)``: the error e (m,) still to be removed and its
Jacobian J = ∂e_removed/∂q (m, n), so that a step Δq with J Δq = e removes it. One iteration is

    Δq = J⁺ e + (I − J⁺J) z(q),    J⁺ = Jᵀ (JJᵀ + λ I)⁻¹   (λ = ``damping``, in e's squared units)

where ``nullspace(q, J, J⁺, Δq₁)`` may add a motion in the nullspace of J (a posture pull, or a
second task solved in it: prioritised IK). Without it, Δq = Jᵀ (JJᵀ + λI)⁻¹ e is solved directly.
A :class:`DampedLeastSquares` also tracks a sequence of targets, warm-started from the previous
solution, with more iterations for the first (cold) target: ``first_iterations``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Residual = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
# (q (n,), J (m, n), J⁺ (n, m), primary step J⁺e (n,)) -> extra step (n,) in the nullspace of J
NullspaceMotion = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


class NoSolutionError(ValueError):
    """The iterations ended without bringing the error under the tolerance."""


@dataclass(frozen=True)
class DampedLeastSquares:
    """Damped least squares (Levenberg–Marquardt style) with a fixed damping and iteration schedule.

    damping : λ, added to JJᵀ (units of e²). iterations : per target after the first.
    first_iterations : for the first target (cold start); default 10 × ``iterations``.
    tolerance : stop when ‖e‖ < tolerance (before a step). step_tolerance : stop when ‖Δq‖ is
    below it (after a step); 0 disables either test. lower, upper : optional bounds (n,) q is clipped to.
    """

    damping: float = 1e-6
    iterations: int = 50
    first_iterations: int | None = None
    tolerance: float = 1e-10
    step_tolerance: float = 0.0
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not (self.damping >= 0 and self.iterations >= 1 and self.tolerance >= 0 and self.step_tolerance >= 0):
            raise ValueError("damping, tolerance and step_tolerance must be >= 0 and iterations >= 1")

    def step(self, q: np.ndarray, e: np.ndarray, J: np.ndarray, nullspace: NullspaceMotion | None = None) -> np.ndarray:
        """One Δq (n,) for the error e (m,) with Jacobian J (m, n) at q."""
        regularised = J @ J.T + self.damping * np.eye(len(e))
        if nullspace is None:
            return J.T @ np.linalg.solve(regularised, e)
        J_pinv = J.T @ np.linalg.inv(regularised)
        first = J_pinv @ e
        return first + nullspace(q, J, J_pinv, first)

    def solve(self, residual: Residual, q0: np.ndarray, iterations: int | None = None,
              nullspace: NullspaceMotion | None = None) -> tuple[np.ndarray, bool]:
        """Iterate from q0 (n,): the final q (n,) and whether a stopping test was met."""
        q = np.array(q0, dtype=float)
        for _ in range(self.iterations if iterations is None else iterations):
            e, J = residual(q)
            if self.tolerance and e @ e < self.tolerance**2:
                return q, True
            delta = self.step(q, e, J, nullspace)
            q = q + delta
            if self.lower is not None or self.upper is not None:
                q = np.clip(q, self.lower, self.upper)
            if self.step_tolerance and np.linalg.norm(delta) < self.step_tolerance:
                return q, True
        return q, False

    def track(self, residual_to: Callable[[np.ndarray], Residual], targets: np.ndarray, q0: np.ndarray,
              nullspace_to: Callable[[np.ndarray], NullspaceMotion | None] | None = None) -> np.ndarray:
        """Solve for each target in turn, warm-started: targets (N, ...) → q (N, n).

        ``residual_to(target)`` gives the residual of one target, ``nullspace_to(target)`` its
        nullspace motion (or None)."""
        first = 10 * self.iterations if self.first_iterations is None else self.first_iterations
        q = np.array(q0, dtype=float)
        out = np.empty((len(targets), len(q)))
        for step, target in enumerate(targets):
            nullspace = None if nullspace_to is None else nullspace_to(target)
            q, _ = self.solve(residual_to(target), q, first if step == 0 else self.iterations, nullspace)
            out[step] = q
        return out
