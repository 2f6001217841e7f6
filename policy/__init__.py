"""Learning core of the paper (Section II): GMM/GMR (eqs. 1-2), reward candidates and profiles
(eq. 4), and the reward-weighted EM self-refinement of a GMM policy (eq. 3)."""

from policy.gmm import GMM, gmr
from policy.refine import GMMPolicy, RewardWeightedEM, SearchOptions
from policy.rewards import ObstacleReward, RewardProfile, ViaPointReward, evaluate_rewards

__all__ = [
    "GMM",
    "gmr",
    "GMMPolicy",
    "RewardWeightedEM",
    "SearchOptions",
    "ObstacleReward",
    "RewardProfile",
    "ViaPointReward",
    "evaluate_rewards",
]
