"""A study described by a few picklable values (:class:`StudySpec`), and what it builds (:class:`StudySetup`).

The same spec builds the same setup in any process, so the runs of a study can be split over
worker processes (``--jobs``) or cluster workers and give the same numbers. The options that only
one study has (a tracked point, displaced via-points, ...) are that study's ``Options`` dataclass,
carried in ``StudySpec.options``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from kinematics import WamArm
from kinematics.errors import why_not_a_file
from policy import evaluate_rewards
from studies.pipeline.demo import JointDemonstration, load_demonstration
from studies.errors import OptionError, SceneError, UrdfError
from studies.pipeline.problem import Problem
from studies.pipeline.refinement import RefinementSettings
from studies.pipeline.rule import UpdateRule, parse_rule
from studies.pipeline.settings import ITERATIONS, REWARD_COMPONENTS, RUNS, SEED
from studies.pipeline.scene import DEFAULT_SCENE, Scene
from studies.pipeline.transfer import DemonstrationRewards, scaled_candidates


@dataclass(frozen=True)
class StudySpec:
    study: str  # a registered study's name: "tip", "generalize", "midpoint", ...
    scene_path: Path = DEFAULT_SCENE
    demo_path: Path | None = None  # default: the scene's demonstration file
    seed: int = 0
    runs: int | None = None  # default: the scene's
    iterations: int | None = None
    reward_components: int | str | None = None  # K^r, "auto" or "dirichlet" (default: the scene's)
    urdf: Path | None = None  # the demonstrator's URDF (default: the shipped WAM)
    tool_frame: str = "tool"  # its end-effector frame
    options: Any = None  # the study's own Options (a frozen dataclass); None: its defaults
    rule: UpdateRule | str | None = None  # the refinement's update rule, or its text PRESET[+OPTION=VALUE...] (default: the scene's)

    def __post_init__(self) -> None:
        """Every setting checked (a bad one is an :class:`OptionError` before anything is built or
        written); paths as ``Path``, a rule's text parsed once into its :class:`UpdateRule`."""
        if not isinstance(self.study, str) or not self.study:
            raise OptionError(f"a study spec's study must be a study's name, got {self.study!r:.80}")
        for name in ("scene_path", "demo_path", "urdf"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, (str, Path)):
                raise OptionError(f"a study spec's {name} must be a path, got {value!r:.80}")
            object.__setattr__(self, name, None if value is None else Path(value))
        SEED.check(self.seed, "seed")
        for setting in (RUNS, ITERATIONS, REWARD_COMPONENTS):
            if getattr(self, setting.name) is not None:
                setting.check(getattr(self, setting.name), setting.name)
        if not isinstance(self.tool_frame, str) or not self.tool_frame.strip():
            raise OptionError(f"a study spec's tool_frame must be the name of a frame of the URDF, got {self.tool_frame!r:.80}")
        if isinstance(self.rule, str):
            object.__setattr__(self, "rule", parse_rule(self.rule))
        elif self.rule is not None and not isinstance(self.rule, UpdateRule):
            raise OptionError(f"a study spec's rule must be an UpdateRule or its text PRESET[+OPTION=VALUE...], got {self.rule!r:.80}")

    @property
    def rule_label(self) -> str | None:
        """The rule's text (run.json, a sweep cell's name), or None: the scene's."""
        return self.rule.label if isinstance(self.rule, UpdateRule) else None

    def with_(self, **changes) -> "StudySpec":
        return replace(self, **changes)

    def demo_file(self, scene: Scene) -> Path:
        """The demonstration this spec reads: ``demo_path``, or the scene's."""
        return Path(self.demo_path) if self.demo_path is not None else scene.demonstration.file


@dataclass(frozen=True)
class Inputs:
    """The files of a study, loaded and checked."""

    scene: Scene
    arm: WamArm
    demo: JointDemonstration


def load_inputs(spec: StudySpec, scene: Scene) -> Inputs:
    """The demonstrator (URDF) and the demonstration of ``spec`` (default: the scene's file)."""
    arm = WamArm(spec.urdf, spec.tool_frame)
    parent = arm.model.frames[arm.tool_frame_id].parentJoint
    if parent != arm.model.njoints - 1:
        later = list(arm.model.names[parent + 1:])
        raise UrdfError(f"the frame {spec.tool_frame!r} of {arm.urdf_path} is not moved by the joints {later}: it is not "
                        f"the end effector, so it cannot follow the demonstration; name the frame after the last joint")
    if arm.reach() < 1e-6:
        raise UrdfError(f"the frame {spec.tool_frame!r} of {arm.urdf_path} is at the root (reach {arm.reach():.2g} m): "
                        f"the demonstration cannot be scaled by it; name the end effector's frame")
    why = None if spec.demo_path is not None else why_not_a_file(scene.demonstration.file)
    if why is not None:
        raise SceneError(f"scene {scene.path}: [demonstration] file resolves to {scene.demonstration.file} (paths are relative "
                         f"to the scene's folder), which {why}; fix the path, copy the demonstration there, or give --demo FILE")
    return Inputs(scene, arm, load_demonstration(spec.demo_file(scene), arm))


def check_module_lengths(scene: Scene, robot, q: np.ndarray, where: str) -> None:
    """Refuse configurations (N, n_q) beyond the robot's limits (a continuum robot's modules outside
    [min_stretch, max_stretch] rest lengths, an arm's joints outside their URDF limits): ``where``
    names the scene key that asked for them."""
    usage = robot.limit_usage(q)
    low, high = float(usage.min()), float(usage.max())
    if not (robot.usage_limits[0] <= low <= high <= robot.usage_limits[1] and np.all(robot.within_limits(q))):  # (NaN: refused too)
        raise SceneError(f"scene {scene.path}: {where} needs limit usage {low:.2g}–{high:.2g} where the robot allows "
                         f"{robot.usage_limits[0]:g}–{robot.usage_limits[1]:g} ({robot.limits_description})")


def check_transferred_policy(scene: Scene, problem) -> None:
    """Refuse a transferred policy (Ω^q fitted to the transfer's configurations) whose rollout, made as
    every trial's is, leaves the robot's limits: every run then has a feasible trial from the start."""
    q = problem.rollout(problem.policy.encode()[None]).q[0]
    check_module_lengths(scene, problem.robot, q, "the transferred policy (the rollout of Ω^q fitted to the transfer's "
                         "configurations)")


def check_obstacle_clear_of_demonstration(scene: Scene, demo: DemonstrationRewards, where: str) -> None:
    """Refuse an obstacle that holds the demonstration's tool point at some step."""
    inside = np.linalg.norm(demo.tool - demo.obstacle.center, axis=1) < demo.obstacle.radius
    if inside.any():
        raise SceneError(f"scene {scene.path}: {where}: the obstacle encloses the demonstration's tool point at "
                         f"{int(inside.sum())} of {len(inside)} steps; the demonstration must pass outside it")


@dataclass(kw_only=True)
class StudySetup:
    """Everything a study needs besides the refinement itself (what produced it, its provenance, is
    ``studies.runner.same_study``'s to say)."""

    spec: StudySpec
    scene: Scene
    demo_rewards: DemonstrationRewards
    problem: Problem
    scale: float  # robot frame / demonstration frame
    demo_tracked: np.ndarray  # (N, 3) the demonstration in the robot's frame (scaled)
    settings: RefinementSettings
    offset: np.ndarray | None = None  # (3,) m: the robot frame's placement of the scaled demonstration (an arm's), else None

    @cached_property
    def demo_return(self) -> float:
        """Return (eq. 3) of the demonstration against the problem's candidates (displaced via-points
        included), evaluated in demonstration coordinates with the WAM's links for contact (computed
        once: the figures and the summary both need it)."""
        demo = self.demo_rewards
        shifted = self.problem.candidates if self.offset is None else [c.shifted(-self.offset) for c in self.problem.candidates]
        unscaled = scaled_candidates(shifted, 1.0 / self.scale, demo.obstacle.body_radius)
        rewards = evaluate_rewards(unscaled, demo.tool, demo.link_points)
        return float(self.problem.weigh(self.demo_tracked, rewards))
