"""The tip study (Sections IV-A, IV-B): the tip of the target robot passes the via-points that
the reward profile says matter, and its body avoids the obstacle; q(t) is the GMR of Ω^q."""

from __future__ import annotations

from dataclasses import dataclass

from studies.pipeline.problem import TipProblem
from studies.pipeline.refinement_keys import RefinementKeys
from studies.pipeline.scene import Scene
from studies.pipeline.setup import (StudySetup, StudySpec, check_module_lengths, check_obstacle_clear_of_demonstration,
                                    check_transferred_policy, load_inputs)
from studies.study import Study
from studies.pipeline.transfer import context_function, demo_candidates, extract_rewards, make_robot, tip_transfer


@dataclass(frozen=True)
class RefinementSection(RefinementKeys):
    """``[refinement]``: the self-refinement of the tip (and generalisation) studies (its keys:
    ``studies.pipeline.refinement.RefinementKeys``)."""


def build_tip_setup(study: Study, spec: StudySpec, scene: Scene, viapoints: tuple | None = None) -> StudySetup:
    """The tip study's setup, refined against ``viapoints`` (demonstration coordinates; default the scene's)."""
    inputs = load_inputs(spec, scene)
    demo_rewards = extract_rewards(scene, inputs.demo, inputs.arm, seed=0, components=spec.reward_components)
    robot = make_robot(scene)
    check_obstacle_clear_of_demonstration(scene, demo_rewards, "[obstacle] center/radius")
    placed, q_ik, policy = tip_transfer(scene, robot, demo_rewards, inputs.arm.reach(), scene.policy.components)
    check_module_lengths(scene, robot, q_ik, "the scaled demonstration (the transfer's IK)")
    candidates = demo_rewards.candidates if viapoints is None else demo_candidates(scene, viapoints=viapoints)
    problem = TipProblem(robot, demo_rewards.t, policy, placed.candidates(candidates, robot.body_radius),
                         demo_rewards.profile, context_function(scene, demo_rewards, demo_rewards.t, placed))
    check_transferred_policy(scene, problem)
    return StudySetup(spec=spec, scene=scene, demo_rewards=demo_rewards, problem=problem, scale=placed.scale,
                      demo_tracked=placed(demo_rewards.tool), settings=study.settings(spec, scene), offset=placed.offset)


class TipStudy(Study):
    name = "tip"
    help = "tip via-points (Sections IV-A, IV-B)"
    sections = {"refinement": RefinementSection}

    def build_setup(self, spec: StudySpec, scene: Scene) -> StudySetup:
        return build_tip_setup(self, spec, scene)


STUDY = TipStudy()
