"""The shape of the exploration noise: its units per parameter, and the robot's redundancy explored wider."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from studies.pipeline.problem import Problem


def exploration_units(problem: Problem) -> np.ndarray:
    """Per-parameter unit of exploration (dim,): the duration for time, the robot's ``q_scale`` for q
    (a continuum robot's module rest length; 1 rad for an arm)."""
    duration = float(problem.t[-1] - problem.t[0])
    return problem.policy.parameter_scale(input_scale=duration, output_scale=problem.robot.q_scale)


MAX_NULLSPACE = 100.0  # γ: the noise's shape squares it; at 1e8 its covariance is no longer positive definite


@dataclass(frozen=True)
class Exploration:
    """nullspace : γ ≥ 1. 1: noise of the same size in every direction of q (eq. 3's Σ). γ > 1: along
    the redundant directions of each component's mean configuration, those that leave the tracked
    point (and a locked task) where they are, the noise is γ times wider. A body that must clear an
    obstacle while its tracked point passes a via-point then explores the body's shape without
    losing the pass."""

    nullspace: float = 1.0

    def __post_init__(self) -> None:
        γ = self.nullspace
        if isinstance(γ, bool) or not (isinstance(γ, (int, float)) and np.isfinite(γ) and 1 <= γ <= MAX_NULLSPACE):
            raise ValueError(f"nullspace_exploration must be a number in [1, {MAX_NULLSPACE:g}] (1: the same noise in every "
                             f"direction), got {γ!r}")

    def shape(self, problem: Problem) -> np.ndarray | None:
        """The (dim, dim) shape S of the noise (Σ → S Σ Sᵀ), or None for γ = 1.

        For each component i of the policy, at its mean configuration q_i, the Jacobian J_i of what
        the configuration must hold (``Problem.held_jacobian``) splits the output mean's noise into the
        part that moves those (J_i⁺ J_i) and the redundant rest (I − J_i⁺ J_i), which only changes the
        body's shape: S_i = J_i⁺ J_i + γ (I − J_i⁺ J_i). J_i S_i = J_i, so the tracked point's own
        spread is the isotropic noise's. The a_i,1 parameters keep their noise."""
        if self.nullspace == 1:
            return None
        policy = problem.policy
        maps = []
        for mean in policy.gmm.means[:, policy.n_inputs :]:
            jacobian = problem.held_jacobian(mean)  # (m, n_q)
            moving = np.linalg.pinv(jacobian) @ jacobian
            maps.append(moving + self.nullspace * (np.eye(len(mean)) - moving))
        return policy.output_mean_transform(np.stack(maps))
