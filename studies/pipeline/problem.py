"""What a refinement evaluates, in two steps (as dmpbbo separates perform_rollout from evaluate_rollout):

- :meth:`Problem.rollout`: Θ (B, dim) → :class:`Rollout`, the configurations q(t) and, where the
  rollout holds a locked task, that task's drift;
- :meth:`Problem.score`: a rollout → :class:`Evaluation`, the tracked point and the body's
  obstacle distances by FK (one compiled call), the candidates' rewards and the return of eq. 3.

A problem owns the robot, the context t, the policy Ω^q, the (scaled) reward candidates and the
reward profile. :class:`TipProblem` rolls q(t) out by GMR (Section IV-B); the tip-locked problem of
Section IV-D (``studies.builtin.midpoint``) integrates projected velocities instead, and shares the scoring.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from kinematics.target import BodyPoint, TargetRobot
from policy import GMMPolicy, ObstacleReward, RewardProfile, ViaPointReward
from policy.rollout import CompiledTipRollout

BODY_POINTS_PER_MODULE = 4  # the obstacle check uses the segments between them
# A via-point whose learned profile never reaches this is irrelevant for the task.
RELEVANCE_THRESHOLD = 0.05

# Maps tracked paths (B, N, 3) in the robot's frame to the profile's contexts (B, N, I).
ContextOf = Callable[[np.ndarray], np.ndarray]


@dataclass
class Rollout:
    """What B policies produced over N steps."""

    q: np.ndarray  # (B, N, n_q)
    drift: dict[str, np.ndarray] | None = None  # locked-task drift, largest over the N steps: name → (B,)


@dataclass
class Evaluation:
    """Rollouts of B policies over N steps, scored (plain arrays: it pickles as it is). Body points
    are computed from q when needed: ``Problem.body(evaluation)``."""

    q: np.ndarray  # (B, N, n_q)
    tracked: np.ndarray  # (B, N, 3) m
    rewards: np.ndarray  # (B, N, P_candidates)
    returns: np.ndarray  # (B,) eq. 3
    phase_returns: np.ndarray  # (B, K) each policy component's credit, Σ_t h_i(t) Σ_j μ̂^r_tj r_tj
    terms: np.ndarray  # (B, P) each candidate's share of the return, Σ_t μ̂^r_tj r_tj
    phase_terms: np.ndarray  # (B, K, P) the same per policy component (its credit split by candidate)
    stretch: np.ndarray  # (B, 2) the least and greatest of the robot's limit_usage over the N steps (a continuum
    # robot: module arc lengths in rest lengths; an arm: joint positions as fractions of their ranges)
    drift: dict[str, np.ndarray] | None = None  # as in Rollout


class Problem:
    """Shared part: score configurations against the candidates and the profile.

    ``tracked_point``: the point that passes the via-points, its arc parameter s or (an arm) a frame's
    name (:data:`~kinematics.target.BodyPoint`). ``context_of``:
    for a reward context other than time, the trial's own contexts (default: the demonstration's t).
    ``time_coupled``: whether a configuration depends on the policy at earlier steps (an integrated
    rollout); then a component is credited with the reward to go (PoWER), not the reward of its steps.

    ``phase_weights`` (K, N): the time window h_i(t) of each policy component, the GMR
    responsibilities of the transferred policy. They stay fixed while the policy is refined: with a
    trial's own responsibilities, a component could raise its credit by widening its window over
    steps that are rewarded anyway (the obstacle term is ≈ 1 at almost every step).
    """

    time_coupled = False

    def __init__(self, robot: TargetRobot, t: np.ndarray, policy: GMMPolicy, candidates: list,
                 profile: RewardProfile, tracked_point: BodyPoint, context_of: ContextOf | None = None):
        self.robot, self.t, self.policy = robot, t, policy
        self.candidates, self.profile = candidates, profile
        self.tracked_point = tracked_point if isinstance(tracked_point, str) else float(tracked_point)
        self.context_of = context_of
        self.phase_weights = policy.phase_weights(policy.encode()[None], t)[0]

    @property
    def viapoints(self) -> list[ViaPointReward]:
        return [c for c in self.candidates if isinstance(c, ViaPointReward)]

    @property
    def obstacles(self) -> list[ObstacleReward]:
        return [c for c in self.candidates if isinstance(c, ObstacleReward)]

    def _viapoint_columns(self) -> list[int]:
        """Where the via-points' columns are among the candidates' (V,)."""
        names = [c.name for c in self.candidates]
        return [names.index(v.name) for v in self.viapoints]

    def viapoint_profile_max(self) -> np.ndarray:
        """The largest value of the learned profile of each via-point (V,)."""
        return self.profile.profile.max(axis=0)[self._viapoint_columns()]

    def relevant_viapoints(self) -> np.ndarray:
        """Which via-points matter (V,) bool: their profile reaches :data:`RELEVANCE_THRESHOLD`."""
        return self.viapoint_profile_max() >= RELEVANCE_THRESHOLD

    def rollout(self, thetas: np.ndarray, threads: int | None = None) -> Rollout:
        """q(t) of each policy: thetas (B, dim) → Rollout with q (B, N, n_q); compiled batches are split
        over ``threads`` (default: every CPU), which never changes the numbers."""
        raise NotImplementedError

    def score(self, rollout: Rollout) -> Evaluation:
        """FK of the configurations, the candidates' rewards and the returns (eq. 3)."""
        q = rollout.q
        B, N, n_q = q.shape
        tracked, body_distances = self.robot.probe(q.reshape(B * N, n_q), self.tracked_point, self._obstacle_centers(),
                                                   BODY_POINTS_PER_MODULE)
        tracked = tracked.reshape(B, N, 3)
        return self._scored(q, tracked, body_distances.reshape(B, N, -1), self._point_distances(tracked), self.robot.limit_usage(q),
                            rollout.drift)

    def _point_distances(self, tracked: np.ndarray) -> np.ndarray:
        """The tracked point's distance to each via-point: (B, N, 3) → (B, N, V) m."""
        if not self.viapoints:
            return np.zeros((*tracked.shape[:2], 0))
        return np.stack([np.linalg.norm(tracked - v.point, axis=-1) for v in self.viapoints], axis=-1)

    def _obstacle_centers(self) -> np.ndarray:
        return np.array([o.center for o in self.obstacles]).reshape(-1, 3)

    def _scored(self, q: np.ndarray, tracked: np.ndarray, body_distances: np.ndarray, point_distances: np.ndarray,
                usage: np.ndarray, drift: dict[str, np.ndarray] | None) -> Evaluation:
        """Rewards and returns from the distances: the body's to each obstacle centre (B, N, k) and the
        tracked point's to each via-point (B, N, V), metres; ``usage`` (B, N, m): the robot's
        ``limit_usage`` at every step."""
        columns, o, v = [], 0, 0  # obstacles and via-points in the order of the candidates
        body = None  # for other kinds of candidates: the body points, computed once
        for c in self.candidates:
            if isinstance(c, ObstacleReward):
                columns.append(c.of_distance(body_distances[..., o]))
                o += 1
            elif isinstance(c, ViaPointReward):
                columns.append(c.of_distance(point_distances[..., v]))
                v += 1
            else:
                if body is None:
                    body = self._body_of(q)
                columns.append(c(tracked, body))
        rewards = np.stack(columns, axis=-1)
        returns = self.weigh(tracked, rewards)
        weighted = self._weighted_rewards(tracked, rewards)  # once: with a 2-D context it is a GMR per trial
        terms, phase_terms = self._terms(weighted)
        usage = usage.reshape(len(q), -1)
        return Evaluation(q, tracked, rewards, returns, self._phase_returns(weighted), terms, phase_terms,
                          np.stack([usage.min(axis=1), usage.max(axis=1)], axis=1), drift)

    def body_points(self, q: np.ndarray) -> np.ndarray:
        """The body points the obstacle check uses: q (M, n_q) → (M, P_body, 3) m."""
        return self.robot.body_points(q, BODY_POINTS_PER_MODULE)

    def body(self, evaluation: Evaluation, steps: np.ndarray | None = None) -> np.ndarray:
        """Body points of an evaluation's rollouts at the given time steps (default: every step):
        (B, len(steps), P_body, 3) m."""
        return self._body_of(evaluation.q if steps is None else evaluation.q[:, steps])

    def _body_of(self, q: np.ndarray) -> np.ndarray:
        """Body points of configurations (B, S, n_q): (B, S, P_body, 3) m."""
        return self.body_points(q.reshape(-1, q.shape[-1])).reshape(*q.shape[:2], -1, 3)

    def _profile_along(self, tracked: np.ndarray) -> np.ndarray:
        """μ̂^r_tj at the trials' own contexts: (N, P) for a context of time alone, else (B, N, P)."""
        context = None if self.context_of is None else self.context_of(tracked)
        return self.profile.profile if context is None else self.profile.at(context)

    def _weighted_rewards(self, tracked: np.ndarray, rewards: np.ndarray) -> np.ndarray:
        """μ̂^r_tj r_tj (B, N, P): the rewards weighted by the profile at the trials' own contexts."""
        return self._profile_along(tracked) * rewards

    def _phase_returns(self, weighted: np.ndarray) -> np.ndarray:
        per_step = np.sum(weighted, axis=-1)  # (B, N)
        if self.time_coupled:
            per_step = np.cumsum(per_step[..., ::-1], axis=-1)[..., ::-1]
        # an elementwise sum, not a matrix product: BLAS may sum in an order that depends on B
        return np.sum(per_step[:, None, :] * self.phase_weights, axis=-1)

    def _terms(self, weighted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # matrix products one trial at a time (a stacked matmul): the same numbers for any B
        return (self._ones @ weighted)[:, 0], self._term_windows @ weighted

    @cached_property
    def _ones(self) -> np.ndarray:
        return np.ones((1, len(self.t)))

    @cached_property
    def _term_windows(self) -> np.ndarray:
        """(K, N): h_i(t), or Σ_(t ≤ t') h_i(t) at t' for a time-coupled rollout."""
        return np.cumsum(self.phase_weights, axis=1) if self.time_coupled else self.phase_weights

    def pass_terms(self, tracked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each via-point's closest pass as a term of the relative credit (``Ranking.pass_credit``, ``Ranking.pass_guard``):
        P_j = m_j exp(−α d*_j) (B, V), with m_j = Σ_t μ̂^r_tj its profile mass and d*_j the tracked
        point's closest approach, and per policy component P_ij = m_ij exp(−α d*_ij) (B, K, V),
        with m_ij = Σ_t w_i(t) μ̂^r_tj and d*_ij the closest approach over the steps where the
        component's window w_i (h_i, or the reward to go's Σ_(t ≤ t') h_i for a time-coupled
        rollout) is at least half its largest value. tracked (B, N, 3) in the robot's frame."""
        columns = self._viapoint_columns()
        if not columns:  # no via-point among the candidates: no pass to credit
            return np.zeros((len(tracked), 0)), np.zeros((len(tracked), len(self.phase_weights), 0))
        # (B, N, V), C-ordered, and reduced by matrix products: a trial's numbers must not depend on
        # how many trials share the batch (a chunk of one run, or of many, in a study of any --jobs)
        profile = np.ascontiguousarray(np.broadcast_to(self._profile_along(tracked), (*tracked.shape[:2], len(self.candidates)))[..., columns])
        distances = self._point_distances(tracked)  # (B, N, V)
        windows = self._term_windows  # (K, N)
        inside = windows >= 0.5 * windows.max(axis=1, keepdims=True)

        def reward(distance: np.ndarray) -> np.ndarray:  # (..., V) m → exp(−α_j d)
            return np.stack([v.of_distance(distance[..., k]) for k, v in enumerate(self.viapoints)], axis=-1)

        whole = (np.ones(profile.shape[1]) @ profile) * reward(distances.min(axis=1))
        closest = np.stack([distances[:, steps].min(axis=1) for steps in inside], axis=1)  # (B, K, V)
        masses = windows @ profile  # (B, K, V)
        return whole, masses * reward(closest)

    def weigh(self, tracked: np.ndarray, rewards: np.ndarray) -> np.ndarray:
        """Return (eq. 3) of rewards (..., N, P) along tracked paths (..., N, 3) in the robot's frame,
        with the profile read at the paths' own contexts when the context is not time alone."""
        context = None if self.context_of is None else self.context_of(tracked)
        return self.profile.weigh(rewards, context)

    def locked_tip(self) -> tuple[np.ndarray | None, np.ndarray | None] | None:
        """What a rollout holds of the tip, its position (3,) m and unit axis (3,) (each None where the
        lock leaves it free), or None (a free tip: no lock)."""
        return None

    def evaluate(self, thetas: np.ndarray, threads: int | None = None) -> Evaluation:
        """Roll out and score: thetas (B, dim) or (dim,)."""
        return self.score(self.rollout(np.atleast_2d(thetas), threads))

    def with_profile(self, profile) -> "Problem":
        """The same problem weighing the rewards with another profile (an object with ``profile``,
        ``weigh`` and, for a context other than time, ``at``)."""
        other = copy.copy(self)
        other.profile = profile
        return other

    def held_jacobian(self, q: np.ndarray) -> np.ndarray:
        """The Jacobian (m, n_q) of what a configuration q (n_q,) must hold: the tracked point's
        position here; with a locked task, that task's too. Its nullspace is the robot's redundancy."""
        return self.robot.point_jacobian(q, self.tracked_point)

    def viapoint_distances(self, tracked: np.ndarray) -> np.ndarray:
        """Closest approach of the tracked point to each via-point: (..., N, 3) → (..., V) metres."""
        return np.stack([np.linalg.norm(tracked - v.point, axis=-1).min(axis=-1) for v in self.viapoints], axis=-1)

    def within_limits(self, evaluation: Evaluation) -> np.ndarray:
        """True where the robot stays within its limits at every step: (B,) bool."""
        low, high = self.robot.usage_limits
        return (evaluation.stretch[:, 0] >= low) & (evaluation.stretch[:, 1] <= high)

    def contact_free_trials(self, evaluation: Evaluation) -> np.ndarray:
        """True where no obstacle candidate's reward is 0 at any step, i.e. where the body touches no
        obstacle (the candidate is :meth:`contact_free`'s test at each step): (B,) bool."""
        columns = [j for j, c in enumerate(self.candidates) if isinstance(c, ObstacleReward)]
        return np.all(evaluation.rewards[..., columns] > 0, axis=(1, 2))

    def contact_free(self, body: np.ndarray) -> np.ndarray:
        """True where no body point touches any obstacle at any step: (..., N, P, 3) → (...)."""
        free = np.ones(body.shape[:-3], dtype=bool)
        for obstacle in self.obstacles:
            free &= np.all(obstacle.clearance(body) > 0, axis=-1)
        return free


class TipProblem(Problem):
    """Section IV-B: the tip (s = ``robot.tip_parameter``) tracks the via-points; q(t) is the GMR of Ω^q."""

    def __init__(self, robot: TargetRobot, t: np.ndarray, policy: GMMPolicy, candidates: list,
                 profile: RewardProfile, context_of: ContextOf | None = None):
        super().__init__(robot, t, policy, candidates, profile, robot.tip_parameter, context_of)
        self._compiled: CompiledTipRollout | None = None

    def rollout(self, thetas: np.ndarray, threads: int | None = None) -> Rollout:
        return Rollout(self.policy.rollout(thetas, self.t))

    def evaluate(self, thetas: np.ndarray, threads: int | None = None) -> Evaluation:
        """Roll out and score in one compiled call (GMR, FK, distances, limit usage): the
        numbers of ``score(rollout(thetas))`` up to rounding."""
        thetas = np.atleast_2d(thetas)
        if self.policy.n_inputs != 1 or any(not isinstance(c, (ViaPointReward, ObstacleReward)) for c in self.candidates):
            return super().evaluate(thetas, threads)
        if self._compiled is None:
            self._compiled = CompiledTipRollout(self.robot, self.policy.n_components, self.tracked_point,
                                                BODY_POINTS_PER_MODULE, len(self.obstacles), len(self.viapoints))
        viapoints = np.array([v.point for v in self.viapoints]).reshape(-1, 3)
        q, tracked, body_distances, point_distances, usage = self._compiled(
            *self.policy.decode(thetas), self.t, self._obstacle_centers(), viapoints, threads)
        return self._scored(q, tracked, body_distances, point_distances, usage, None)
