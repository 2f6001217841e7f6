"""Learning core of the paper (Section II): GMM/GMR (eqs. 1-2), reward candidates and profiles
(eq. 4), and the reward-weighted EM self-refinement of a GMM policy (eq. 3)."""

from policy.gmm import GMM, gmr
from policy.refine import PAPER_RULE, RULES, GMMPolicy, RewardWeightedEM, UpdateRule, relative_credit
from policy.rewards import ObstacleReward, RewardProfile, ViaPointReward, evaluate_rewards

__all__ = [
    "GMM",
    "gmr",
    "GMMPolicy",
    "RewardWeightedEM",
    "UpdateRule",
    "RULES",
    "PAPER_RULE",
    "relative_credit",
    "ObstacleReward",
    "RewardProfile",
    "ViaPointReward",
    "evaluate_rewards",
]
