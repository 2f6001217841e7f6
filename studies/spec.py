"""A study described by a few picklable values, and the deterministic construction of its problem.

The same :class:`StudySpec` builds the same problem in any process, so the runs of a study can be
split over worker processes (``--jobs``) or cluster workers and give the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from kinematics import WamArm
from studies.demo import load_demonstration
from studies.problem import Problem, TipProblem
from studies.refinement import RefinementSettings
from studies.scene import DEFAULT_SCENE, Scene, load_scene
from studies.transfer import (
    DemonstrationRewards,
    demo_candidates,
    extract_rewards,
    make_robot,
    reward_context,
    scaled_candidates,
    tip_transfer,
)

STUDIES = ("tip", "generalize", "midpoint")


@dataclass(frozen=True)
class StudySpec:
    study: str  # "tip" (also each set of "generalize") or "midpoint"
    scene_path: Path = DEFAULT_SCENE
    demo_path: Path | None = None  # default: the scene's demonstration file
    seed: int = 0
    runs: int | None = None  # default: the scene's
    iterations: int | None = None
    viapoints: tuple | None = None  # displaced via-points (demonstration coordinates) for refinement
    point: float | None = None  # midpoint: arc parameter of the tracked body point
    lock: object = None  # midpoint: a name in nullspace.tasks.LOCKS or a callable (robot, position, angles) -> Task
    reward_components: int | str | None = None  # K^r, "auto" or "dirichlet" (default: the scene's)
    urdf: Path | None = None  # the demonstrator's URDF (default: the shipped WAM)
    tool_frame: str = "tool"  # its end-effector frame

    def with_(self, **changes) -> "StudySpec":
        return replace(self, **changes)


@dataclass
class StudySetup:
    """Everything a study needs besides the refinement itself."""

    spec: StudySpec
    scene: Scene
    demo_rewards: DemonstrationRewards
    problem: Problem
    scale: float
    demo_tracked: np.ndarray  # (N, 3) the demonstration in the robot's frame (scaled)
    settings: RefinementSettings
    demo_sha256: str
    demo_file: Path

    @property
    def demo_return(self) -> float:
        """Return (eq. 3) of the demonstration against the problem's candidates (displaced via-points
        included), evaluated in demonstration coordinates with the WAM's links for contact."""
        from policy import evaluate_rewards

        demo = self.demo_rewards
        unscaled = scaled_candidates(self.problem.candidates, 1.0 / self.scale, demo.candidates[-1].body_radius)
        rewards = evaluate_rewards(unscaled, demo.tool, demo.link_points)
        return float(self.problem.weigh(self.demo_tracked, rewards))


def set_reward_context(problem: Problem, scene: Scene, demo_rewards: DemonstrationRewards, scale: float) -> None:
    """For a context other than time, evaluate the profile at each trial's own context (in
    demonstration units: the robot's paths are scaled back by 1/scale)."""
    if scene.rewards.context == "time":
        return
    obstacle = demo_rewards.candidates[-1]
    problem.context_of = lambda tracked: reward_context(scene.rewards.context, problem.t, tracked / scale, obstacle)


def build_setup(spec: StudySpec) -> StudySetup:
    """Load the inputs, extract the reward profile, transfer the skill; deterministic in ``spec``."""
    scene = load_scene(spec.scene_path)
    arm = WamArm(spec.urdf, spec.tool_frame)
    demo_file = Path(spec.demo_path) if spec.demo_path is not None else scene.demonstration.file
    demo = load_demonstration(demo_file, arm)
    if spec.study == "midpoint":
        from nullspace.study import build_midpoint_setup

        return build_midpoint_setup(spec, scene, arm, demo, demo_file)
    demo_rewards = extract_rewards(scene, demo, arm, seed=0, components=spec.reward_components)
    robot = make_robot(scene)
    scale, _, policy = tip_transfer(robot, demo_rewards, arm.reach(), scene.policy.components)
    candidates = demo_rewards.candidates
    if spec.viapoints is not None:
        candidates = demo_candidates(scene, viapoints=spec.viapoints)
    problem = TipProblem(robot, demo_rewards.t, policy, scaled_candidates(candidates, scale, robot.body_radius), demo_rewards.profile)
    set_reward_context(problem, scene, demo_rewards, scale)
    r = scene.refinement
    settings = RefinementSettings(
        spec.runs or r.runs, spec.iterations or r.iterations, r.best, r.initial_exploration, r.min_exploration
    )
    return StudySetup(spec, scene, demo_rewards, problem, scale, scale * demo_rewards.tool, settings, demo.sha256, demo_file)
