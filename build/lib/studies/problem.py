"""What a refinement evaluates, in two steps (as dmpbbo separates perform_rollout from evaluate_rollout):

- :meth:`Problem.rollout`: Θ (B, dim) → :class:`Rollout`, the configurations q(t) and, where the
  rollout holds a locked task, that task's drift;
- :meth:`Problem.score`: a rollout → :class:`Evaluation`, tracked point and body by FK, the
  candidates' rewards and the return of eq. 3.

A problem owns the robot, the context t, the policy Ω^q, the (scaled) reward candidates and the
reward profile. :class:`TipProblem` rolls q(t) out by GMR (Section IV-B); the tip-locked problem of
Section IV-D (``studies.midpoint``) integrates projected velocities instead, and shares the scoring.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from kinematics import ContinuumRobot
from policy import GMMPolicy, ObstacleReward, RewardProfile, ViaPointReward, evaluate_rewards

BODY_POINTS_PER_MODULE = 4  # the obstacle check uses the segments between them

# Maps tracked paths (B, N, 3) in the robot's frame to the profile's contexts (B, N, I).
ContextOf = Callable[[np.ndarray], np.ndarray]


@dataclass
class Rollout:
    """What B policies produced over N steps."""

    q: np.ndarray  # (B, N, 3n)
    drift: dict[str, np.ndarray] | None = None  # locked-task drift, largest over the N steps: name → (B,)


@dataclass
class Evaluation:
    """Rollouts of B policies over N steps, scored."""

    q: np.ndarray  # (B, N, 3n)
    tracked: np.ndarray  # (B, N, 3) m
    body: np.ndarray  # (B, N, P_body, 3) m
    rewards: np.ndarray  # (B, N, P_candidates)
    returns: np.ndarray  # (B,) eq. 3
    drift: dict[str, np.ndarray] | None = None  # as in Rollout


class Problem:
    """Shared part: score configurations against the candidates and the profile.

    ``tracked_point``: arc parameter s of the point that passes the via-points. ``context_of``:
    for a reward context other than time, the trial's own contexts (default: the demonstration's t).
    """

    def __init__(self, robot: ContinuumRobot, t: np.ndarray, policy: GMMPolicy, candidates: list,
                 profile: RewardProfile, tracked_point: float, context_of: ContextOf | None = None):
        self.robot, self.t, self.policy = robot, t, policy
        self.candidates, self.profile = candidates, profile
        self.tracked_point = float(tracked_point)
        self.context_of = context_of

    @property
    def viapoints(self) -> list[ViaPointReward]:
        return [c for c in self.candidates if isinstance(c, ViaPointReward)]

    @property
    def obstacles(self) -> list[ObstacleReward]:
        return [c for c in self.candidates if isinstance(c, ObstacleReward)]

    def rollout(self, thetas: np.ndarray) -> Rollout:
        """q(t) of each policy: thetas (B, dim) → Rollout with q (B, N, 3n)."""
        raise NotImplementedError

    def score(self, rollout: Rollout) -> Evaluation:
        """FK of the configurations, the candidates' rewards and the returns (eq. 3)."""
        q = rollout.q
        B, N, n_q = q.shape
        flat = q.reshape(B * N, n_q)
        body = self.robot.body_points(flat, BODY_POINTS_PER_MODULE).reshape(B, N, -1, 3)
        index = self.tracked_point * BODY_POINTS_PER_MODULE
        if float(index).is_integer():  # the tracked point is one of the body points
            tracked = body[:, :, int(index)]
        else:
            tracked = self.robot.point(flat, self.tracked_point).reshape(B, N, 3)
        rewards = evaluate_rewards(self.candidates, tracked, body)
        return Evaluation(q, tracked, body, rewards, self.weigh(tracked, rewards), rollout.drift)

    def weigh(self, tracked: np.ndarray, rewards: np.ndarray) -> np.ndarray:
        """Return (eq. 3) of rewards (..., N, P) along tracked paths (..., N, 3) in the robot's frame,
        with the profile read at the paths' own contexts when the context is not time alone."""
        context = None if self.context_of is None else self.context_of(tracked)
        return self.profile.weigh(rewards, context)

    def evaluate(self, thetas: np.ndarray) -> Evaluation:
        """Roll out and score: thetas (B, dim) or (dim,)."""
        return self.score(self.rollout(np.atleast_2d(thetas)))

    def with_profile(self, profile) -> "Problem":
        """The same problem weighing the rewards with another profile (an object with ``weigh``)."""
        other = copy.copy(self)
        other.profile = profile
        return other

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

    def __init__(self, robot: ContinuumRobot, t: np.ndarray, policy: GMMPolicy, candidates: list,
                 profile: RewardProfile, context_of: ContextOf | None = None):
        super().__init__(robot, t, policy, candidates, profile, float(robot.n_modules), context_of)

    def rollout(self, thetas: np.ndarray) -> Rollout:
        return Rollout(self.policy.rollout(thetas, self.t))
