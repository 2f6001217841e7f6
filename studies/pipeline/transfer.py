"""From a WAM demonstration to a reward profile and an initial policy of the target robot (Sections IV-A, IV-B).

1. Pinocchio FK of the demonstration on the shipped URDF: tool path y(t) and link points.
2. Reward candidates (eq. 4 via-points, binary obstacle) along it → Ω^r (eq. 1) → profile μ̂^r(t) (eq. 2).
3. Transfer: scale the path by the ratio of robot reaches (and, for an arm, place it in the arm's
   base frame), the robot's IK along it (a continuum robot: least squares with a fixed tip
   orientation; an arm: within its joint limits), Ω^q fitted on [t, q] (eq. 1): the initial policy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinematics import ContinuumRobot, WamArm
from kinematics.arm_robot import ArmRobot
from kinematics.target import TargetRobot
from policy import GMM, GMMPolicy, ObstacleReward, RewardProfile, ViaPointReward, evaluate_rewards
from studies.pipeline.demo import JointDemonstration
from studies.errors import DemonstrationError, InputError, OptionError, SceneError
from studies.pipeline.scene import Scene

MIN_TOOL_TRAVEL = 0.01  # m: a demonstration whose tool moves less than this has nothing to learn from


def path_length(points: np.ndarray) -> float:
    """Length of the polyline through points (N, 3): m."""
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


def make_robot(scene: Scene) -> TargetRobot:
    """The target robot that the scene's [robot] describes: a continuum robot, or an arm from a URDF."""
    robot = scene.robot
    if robot.urdf is None:
        assert robot.modules is not None and robot.rest_length is not None  # (the scene checked it)
        return ContinuumRobot(robot.modules, robot.rest_length, robot.body_radius, robot.stretch_range)
    assert robot.tip_frame is not None
    try:
        return ArmRobot(robot.urdf, robot.tip_frame, robot.body_radius, dict(robot.locked),
                        None if robot.start is None else np.array(robot.start))
    except InputError as error:
        raise SceneError(f"scene {scene.path}: [robot]: {error}") from None


@dataclass(frozen=True)
class Placement:
    """Demonstration coordinates → the robot's frame: y = scale · x + offset (offset None: 0)."""

    scale: float
    offset: np.ndarray | None = None  # (3,) m

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Points (..., 3) in demonstration coordinates → the robot's frame (m)."""
        scaled = self.scale * points
        return scaled if self.offset is None else scaled + self.offset

    def inverse(self, points: np.ndarray) -> np.ndarray:
        """Points (..., 3) in the robot's frame → demonstration coordinates."""
        return (points if self.offset is None else points - self.offset) / self.scale

    def candidates(self, candidates: list, body_radius: float) -> list:
        """The candidates in the robot's frame (:func:`scaled_candidates`, then shifted by the offset)."""
        scaled = scaled_candidates(candidates, self.scale, body_radius)
        return scaled if self.offset is None else [c.shifted(self.offset) for c in scaled]


def placement(scene: Scene, scale: float, path: np.ndarray, where: tuple | None = None) -> Placement:
    """How a demonstration path (N, 3) goes into the robot's frame: × scale, and for an arm its
    centroid moved to ``where`` (m, the robot's base frame; default [robot] placement)."""
    where = scene.robot.placement if where is None else where
    if where is None:
        return Placement(scale)
    return Placement(scale, np.array(where) - scale * path.mean(axis=0))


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


def context_function(scene: Scene, demo: DemonstrationRewards, t: np.ndarray, placed: Placement):
    """For a reward context other than time, a function giving each trial's own contexts (in
    demonstration units: the robot's paths are taken back by ``placed.inverse``); None for time alone."""
    if scene.rewards.context == "time":
        return None
    kind, obstacle = scene.rewards.context, demo.obstacle
    return lambda tracked: reward_context(kind, t, placed.inverse(tracked), obstacle)


TRANSFER_TOLERANCE = 1e-6  # m: the transfer's IK brings the tip this close to every point of the scaled path


class TransferError(SceneError):
    """A scaled (and placed) demonstration the target robot cannot follow."""


def check_within_reach(scene: Scene, robot: TargetRobot, targets: np.ndarray, s: float | None = None) -> None:
    """Refuse a path (N, 3) m whose farthest point from the robot's base is beyond its reach (to s)."""
    distances = np.linalg.norm(targets, axis=1)
    far = int(np.argmax(distances))
    reach = robot.reach(s)
    if distances[far] > reach:
        raise TransferError(f"scene {scene.path}: the scaled demonstration puts step {far} at {distances[far]:.3f} m from the "
                            f"robot's base, beyond its reach of {reach:.3f} m; move [robot] placement towards the base")


def tip_transfer(
    scene: Scene, robot: TargetRobot, demo: DemonstrationRewards, wam_length: float, components: int, seed: int = 0,
) -> tuple[Placement, np.ndarray, GMMPolicy]:
    """Step 3 for the tip: scale (and place: ``scene``'s [robot] placement), the robot's IK, Ω^q.
    Returns the placement, q_ik (N, n_q) and the policy."""
    scale = robot.reach() / wam_length
    placed = placement(scene, scale, demo.tool)
    targets = placed(demo.tool)
    check_within_reach(scene, robot, targets)
    q_ik, residuals = robot.follow_tip(targets)
    if residuals.max() > TRANSFER_TOLERANCE:
        worst = int(np.argmax(residuals))
        raise TransferError(f"scene {scene.path}: the robot cannot bring its tip to the scaled demonstration with "
                            f"{robot.limits_description}: at step {worst} it stays {residuals[worst] * 1e3:.3g} mm from "
                            f"{np.round(targets[worst], 3).tolist()} m; move [robot] placement or start")
    return placed, q_ik, fit_policy(demo.t, q_ik, components, seed)
