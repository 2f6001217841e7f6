"""What a refinement evaluates: Θ → configurations q(t) → tracked point, body → rewards → return.

A problem owns the robot, the context t, the policy Ω^q, the (scaled) reward candidates and the
reward profile. :class:`TipProblem` rolls q(t) out by GMR (Section IV-B); the nullspace problem of
Section IV-D (``nullspace.study``) integrates projected velocities instead, and shares the rest.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from kinematics import ContinuumRobot
from policy import GMMPolicy, ObstacleReward, RewardProfile, ViaPointReward, evaluate_rewards

BODY_POINTS_PER_MODULE = 4  # the obstacle check uses the segments between them


@dataclass
class Evaluation:
    """Rollouts of B policies over N steps."""

    q: np.ndarray  # (B, N, 3n)
    tracked: np.ndarray  # (B, N, 3) m
    body: np.ndarray  # (B, N, P_body, 3) m
    rewards: np.ndarray  # (B, N, P_candidates)
    returns: np.ndarray  # (B,) eq. 3
    drift: dict[str, np.ndarray] | None = None  # locked-task drift, largest over the N steps: name → (B,)


class Problem:
    """Shared part: evaluate configurations against the candidates and the profile."""

    tracked_point: float  # arc parameter s of the tracked point

    def __init__(
        self,
        robot: ContinuumRobot,
        t: np.ndarray,
        policy: GMMPolicy,
        candidates: list,
        profile: RewardProfile,
    ):
        self.robot, self.t, self.policy = robot, t, policy
        self.candidates, self.profile = candidates, profile
        # Set for a context other than time: maps tracked paths (B, N, 3) to contexts (B, N, I).
        self.context_of: Callable[[np.ndarray], np.ndarray] | None = None

    @property
    def viapoints(self) -> list[ViaPointReward]:
        return [c for c in self.candidates if isinstance(c, ViaPointReward)]

    @property
    def obstacles(self) -> list[ObstacleReward]:
        return [c for c in self.candidates if isinstance(c, ObstacleReward)]

    def configurations(self, thetas: np.ndarray) -> np.ndarray:
        """q(t) of each policy: thetas (B, dim) → (B, N, 3n)."""
        raise NotImplementedError

    def evaluate_configurations(self, q: np.ndarray) -> Evaluation:
        B, N, n_q = q.shape
        flat = q.reshape(B * N, n_q)
        body = self.robot.body_points(flat, BODY_POINTS_PER_MODULE).reshape(B, N, -1, 3)
        index = self.tracked_point * BODY_POINTS_PER_MODULE
        if float(index).is_integer():  # the tracked point is one of the body points
            tracked = body[:, :, int(index)]
        else:
            tracked = self.robot.point(flat, self.tracked_point).reshape(B, N, 3)
        rewards = evaluate_rewards(self.candidates, tracked, body)
        return Evaluation(q, tracked, body, rewards, self.weigh(tracked, rewards))

    def weigh(self, tracked: np.ndarray, rewards: np.ndarray) -> np.ndarray:
        """Return (eq. 3) of rewards (..., N, P) along tracked paths (..., N, 3) in the robot's frame,
        with the profile read at the paths' own contexts when the context is not time alone."""
        context = None if self.context_of is None else self.context_of(tracked)
        return self.profile.weigh(rewards, context)

    def evaluate(self, thetas: np.ndarray) -> Evaluation:
        return self.evaluate_configurations(self.configurations(np.atleast_2d(thetas)))

    def viapoint_distances(self, tracked: np.ndarray) -> np.ndarray:
        """Closest approach of the tracked point to each via-point: (..., N, 3) → (..., V) metres."""
        return np.stack([np.linalg.norm(tracked - v.point, axis=-1).min(axis=-1) for v in self.viapoints], axis=-1)

    def contact_free(self, body: np.ndarray) -> np.ndarray:
        """True where no body point touches any obstacle at any step: (..., N, P, 3) → (...)."""
        free = np.ones(body.shape[:-3], dtype=bool)
        for obstacle in self.obstacles:
            free &= np.all(obstacle.clearance(body) > 0, axis=-1)
        return free


class TipProblem(Problem):
    """Section IV-B: the tip (s = n) tracks the via-points; q(t) is the GMR of Ω^q."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.tracked_point = float(self.robot.n_modules)

    def configurations(self, thetas: np.ndarray) -> np.ndarray:
        return self.policy.rollout(thetas, self.t)
