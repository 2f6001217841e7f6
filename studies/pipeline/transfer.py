"""From a WAM demonstration to a reward profile and an initial STIFF-FLOP policy (Sections IV-A, IV-B).

1. Pinocchio FK of the demonstration on the shipped URDF: tool path y(t) and link points.
2. Reward candidates (eq. 4 via-points, binary obstacle) along it → Ω^r (eq. 1) → profile μ̂^r(t) (eq. 2).
3. Transfer: scale the path by the ratio of robot lengths, least-squares IK with a fixed tip
   orientation, Ω^q fitted on [t, q] (eq. 1): the initial policy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinematics import ContinuumRobot, WamArm
from policy import GMM, GMMPolicy, ObstacleReward, RewardProfile, ViaPointReward, evaluate_rewards
from studies.pipeline.demo import JointDemonstration
from studies.errors import DemonstrationError, OptionError
from studies.pipeline.scene import Scene

MIN_TOOL_TRAVEL = 0.01  # m: a demonstration whose tool moves less than this has nothing to learn from


def path_length(points: np.ndarray) -> float:
    """Length of the polyline through points (N, 3): m."""
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


def make_robot(scene: Scene) -> ContinuumRobot:
    return ContinuumRobot(scene.robot.modules, scene.robot.rest_length, scene.robot.body_radius,
                          (scene.robot.min_stretch, scene.robot.max_stretch))


def demo_candidates(scene: Scene, viapoints=None, keep: tuple | None = None, obstacle: tuple | None = None) -> list:
    """Reward candidates in demonstration coordinates: via-points (eq. 4) and the obstacle.

    ``keep``: 1-based indices of the via-points to use (default all); ``obstacle``: (center, radius)
    instead of the scene's [obstacle]."""
    viapoints = scene.rewards.viapoints if viapoints is None else viapoints
    center, radius = (scene.obstacle.center, scene.obstacle.radius) if obstacle is None else obstacle
    indices = range(1, len(viapoints) + 1) if keep is None else keep
    candidates: list = [
        ViaPointReward(np.array(viapoints[i - 1]), scene.rewards.alpha, f"viapoint_{i}") for i in indices
    ]
    candidates.append(
        ObstacleReward(np.array(center), radius, scene.demonstration.link_radius)
    )
    return candidates


def reward_context(kind: str, t: np.ndarray, tracked: np.ndarray, obstacle: ObstacleReward) -> np.ndarray:
    """The reward profile's context x for a path ``tracked`` (..., N, 3) in demonstration coordinates.

    "time": t (N, 1); "time+obstacle_distance": [t, distance of the tracked point to the obstacle's
    surface] (..., N, 2), seconds and metres."""
    time = np.broadcast_to(t[:, None], tracked.shape[:-1] + (1,))
    if kind == "time":
        return time
    distance = np.linalg.norm(tracked - obstacle.center, axis=-1) - obstacle.radius
    return np.concatenate([time, distance[..., None]], axis=-1)


def profile_components(components: int | str) -> int | str:
    """Scene spelling → RewardProfile.fit's: "auto" chooses K^r by BIC."""
    return "bic" if components == "auto" else components


@dataclass
class DemonstrationRewards:
    """The demonstration evaluated in its own frame and the reward profile learned from it."""

    t: np.ndarray  # (N,) s
    tool: np.ndarray  # (N, 3) m, WAM frame 0
    link_points: np.ndarray  # (N, P, 3)
    candidates: list  # the via-points (eq. 4), then the obstacle
    rewards: np.ndarray  # (N, P_candidates)
    profile: RewardProfile

    @property
    def obstacle(self) -> ObstacleReward:
        """The obstacle candidate, in demonstration coordinates with the WAM's link radius."""
        return next(c for c in self.candidates if isinstance(c, ObstacleReward))


def extract_rewards(
    scene: Scene, demo: JointDemonstration, arm: WamArm, keep: tuple | None = None, seed: int = 0,
    obstacle: tuple | None = None, components: int | str | None = None,
) -> DemonstrationRewards:
    """Steps 1–2: FK, candidates along the demonstration, Ω^r with K^r components, μ̂^r(x)."""
    t, joints = demo.resampled(scene.policy.time_steps)
    tool = arm.tool_positions(joints)
    travel = path_length(tool)
    if travel < MIN_TOOL_TRAVEL:
        raise DemonstrationError(f"{demo.path}: the tool moves {travel * 1e3:.1f} mm in all; a demonstration must move it "
                                 f"(at least {MIN_TOOL_TRAVEL * 1e3:.0f} mm) for its rewards and its profile to mean anything")
    links = arm.link_points(joints)
    candidates = demo_candidates(scene, keep=keep, obstacle=obstacle)
    rewards = evaluate_rewards(candidates, tool, links)
    context = reward_context(scene.rewards.context, t, tool, next(c for c in candidates if isinstance(c, ObstacleReward)))
    components = scene.rewards.components if components is None else components
    if isinstance(components, int) and components > len(t) // 10:
        raise OptionError(f"K^r = {components} reward components (--reward-components, or [rewards] components) is more than "
                          f"the {len(t)} time steps the profile is fitted on allow (at most {len(t) // 10}: ten steps each); "
                          f"use fewer, or 'auto' / 'dirichlet'")
    profile = RewardProfile.fit(context, rewards, profile_components(components), seed=seed)
    return DemonstrationRewards(t, tool, links, candidates, rewards, profile)


def scaled_candidates(candidates: list, scale: float, body_radius: float) -> list:
    """The candidates in the robot's frame: positions × scale, α / scale, the robot's body radius."""
    return [
        c.scaled(scale, body_radius) if isinstance(c, ObstacleReward) else c.scaled(scale) for c in candidates
    ]


def fit_policy(t: np.ndarray, q: np.ndarray, components: int, seed: int = 0) -> GMMPolicy:
    """Ω^q on [t, q] (eq. 1) as a policy with parameters Θ = {μ_i^q, a_i,1}."""
    return GMMPolicy(GMM.fit(np.column_stack([t, q]), components, 1, seed=seed))


def context_function(scene: Scene, demo: DemonstrationRewards, t: np.ndarray, scale: float):
    """For a reward context other than time, a function giving each trial's own contexts (in
    demonstration units: the robot's paths are scaled back by 1/scale); None for time alone."""
    if scene.rewards.context == "time":
        return None
    kind, obstacle = scene.rewards.context, demo.obstacle
    return lambda tracked: reward_context(kind, t, tracked / scale, obstacle)


def tip_transfer(
    robot: ContinuumRobot, demo: DemonstrationRewards, wam_length: float, components: int, seed: int = 0
) -> tuple[float, np.ndarray, GMMPolicy]:
    """Step 3 for the tip: scale, least-squares IK (upright tip), Ω^q. Returns scale, q_ik (N, 3n), policy."""
    scale = robot.total_length / wam_length
    q_ik, residuals = robot.inverse_kinematics(scale * demo.tool)
    if residuals.max() > 1e-6:
        raise RuntimeError(f"transfer IK did not track the scaled demonstration (residual {residuals.max():.2e})")
    return scale, q_ik, fit_policy(demo.t, q_ik, components, seed)
