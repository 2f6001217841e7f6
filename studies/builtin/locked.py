"""What every tip-locked study shares (Section IV-D): the nullspace problem (q(t) integrated in the
nullspace of the locked task), the keys of its scene section, and its setup. The mid-point study
and ``studies/examples/vertical_line.py`` are built on it."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from kinematics.compiled import build_function
from kinematics.least_squares import NoSolutionError
from kinematics.target import BodyPoint, TargetRobot, point_label, point_name
from nullspace.ik import track_within_limits
from nullspace.projection import NullspaceIntegrator
from nullspace.tasks import LockError, Task, check_task
from policy import GMMPolicy, RewardProfile
from studies.errors import OptionError, SceneError
from studies.pipeline.problem import BODY_POINTS_PER_MODULE, ContextOf, Evaluation, Problem, Rollout
from studies.pipeline.refinement_keys import LockedRefinementKeys
from studies.pipeline.scene import Scene, indices, non_negative, positive, scene_field, within, xyz
from studies.pipeline.setup import (StudySetup, StudySpec, check_obstacle_clear_of_demonstration, check_transferred_policy,
                                    load_inputs)
from studies.pipeline.transfer import (check_within_reach, context_function, extract_rewards, fit_policy, make_robot, path_length,
                                       placement)
from studies.study import Study

MIN_TRACKED_TRAVEL = 1e-3  # m: a tracked point whose scaled demonstration moves less than this has nothing to follow


class NullspaceProblem(Problem):
    """q(t) integrated from the GMR velocities of Ω^q, projected into the nullspace of ``locked``;
    the tracked point is the body point ``tracked_point`` (s, or an arm's frame name)."""

    time_coupled = True  # q(t) integrates the velocities of every earlier step

    def __init__(self, robot: TargetRobot, t: np.ndarray, policy: GMMPolicy, candidates: list, profile: RewardProfile,
                 tracked_point: BodyPoint, integrator: NullspaceIntegrator, start: np.ndarray, context_of: ContextOf | None = None):
        super().__init__(robot, t, policy, candidates, profile, tracked_point, context_of)
        self.integrator = integrator
        self.locked = integrator.locked
        self.start = start  # (n_q,) configuration on the locked task where every trial starts
        self.dt = float(t[1] - t[0])

    def locked_tip(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """What the locked task holds of the tip at the start configuration: its position (3,) m and
        unit axis (3,), each None where the task leaves it free (``Task.holds_tip_position``, ``holds_tip_axis``)."""
        return (self.robot.tip_position(self.start) if self.locked.holds_tip_position else None,
                self.robot.tip_rotation(self.start)[:, 2] if self.locked.holds_tip_axis else None)

    def held_jacobian(self, q: np.ndarray) -> np.ndarray:
        """The locked task's Jacobian stacked on the tracked point's: (dim + 3, n_q)."""
        return np.vstack([self.locked.jacobian(q), super().held_jacobian(q)])

    def rollout(self, thetas: np.ndarray, threads: int | None = None) -> Rollout:
        q, drift, _ = self._integrate(thetas, False, threads)
        return Rollout(q, drift)

    def evaluate(self, thetas: np.ndarray, threads: int | None = None) -> Evaluation:
        """Roll out and score; the tracked point, the body's obstacle distances and (where the locked
        task has a symbolic drift) its drift are computed in the integration's own compiled call
        (``score(rollout(thetas))`` up to rounding)."""
        q, drift, probed = self._integrate(np.atleast_2d(thetas), True, threads)
        assert probed is not None
        tracked, body_distances = probed[..., :3], probed[..., 3:3 + len(self.obstacles)]
        return self._scored(q, tracked, body_distances, self._point_distances(tracked), self.robot.limit_usage(q), drift)

    def _integrate(self, thetas: np.ndarray, probed: bool, threads: int | None) -> tuple[np.ndarray, dict, np.ndarray | None]:
        """q (B, N, n), the locked task's drift per run, and with ``probed`` the tracked point and
        the obstacle distances at every step (B, N, 3 + k)."""
        q_policy = self.policy.rollout(thetas, self.t)  # (B, N, n)
        velocities = np.diff(q_policy, axis=1) / self.dt
        start = np.broadcast_to(self.start, q_policy[:, 0].shape)
        probe, drift_names = self._probe if probed else (None, [])
        q, errors, refused, *values = self.integrator.integrate(start, velocities, self.dt, reference=q_policy[:, :-1], probe=probe,
                                                                probe_parameters=self._obstacle_centers() if probed else None,
                                                                threads=threads)
        if drift_names:  # the drift of every step came with the probe
            first = 3 + len(self.obstacles)
            drift = {name: values[0][..., first + i].max(axis=1) for i, name in enumerate(drift_names)}
        else:
            drift = {k: v.max(axis=1) for k, v in self.locked.drift(errors).items()}
        drift["refused_steps"] = refused
        return q, drift, values[0] if probed else None

    @cached_property
    def _probe(self) -> tuple[ca.Function, list[str]]:
        """(q (n_q,), obstacle centres (3k,)) → [tracked point (3); body distance to each centre (k);
        the locked task's drift measures (its ``symbolic_drift``)], and those measures' names."""
        robot, k = self.robot, len(self.obstacles)
        q, centers = ca.SX.sym("q", robot.n_q), ca.SX.sym("centers", 3 * k)
        drift = self.locked.symbolic_drift(self.locked.symbolic_error(q))
        tracked, distances = robot.symbolic_probe_at(q, self.tracked_point, BODY_POINTS_PER_MODULE, ca.reshape(centers, 3, k))
        at = self.tracked_point if isinstance(self.tracked_point, str) else self.tracked_point * BODY_POINTS_PER_MODULE
        name = (f"midpoint_probe_{robot.label}_{BODY_POINTS_PER_MODULE}_{k}_{point_label(at)}_"
                f"{self.locked.name}_{len(drift)}")
        function = build_function(name, [q, centers], [ca.vertcat(tracked, *distances, *drift.values())], ["q", "centers"], ["values"])
        return function, list(drift)


def body_point(value, where: str, path: Path) -> BodyPoint:
    """A tracked point: an arc parameter s > 0, or (an arm) the name of a frame on its chain (checked
    against the robot when the study is built)."""
    if isinstance(value, str):
        if not value.strip():
            raise SceneError(f"{where} must be an arc parameter s or a frame name, got an empty string")
        return value
    return positive(value, where, path)


@dataclass(frozen=True)
class LockedSection(LockedRefinementKeys):
    """The keys of every tip-locked study's section: the tracked point, its via-points, the pull of
    the nullspace motion, the study's obstacle, and the refinement's (``RefinementKeys``)."""

    point: BodyPoint = scene_field(body_point)  # arc parameter s of the tracked body point, or an arm's frame name
    viapoints: tuple = scene_field(indices)  # 1-based indices of the via-points used as candidates
    tracking_gain: float = scene_field(within(non_negative, 0, 1000, "1/s"))  # 1/s: pull of the nullspace motion towards the policy's configuration
    obstacle_center: tuple = scene_field(xyz)  # (x, y, z) demonstration coordinates: the obstacle of this study (Fig. 6)
    obstacle_radius: float = scene_field(within(positive, 1e-4, 10, "m"))  # m, demonstration coordinates

    def check(self, scene: Scene) -> None:
        name = next(n for n, section in scene.sections.items() if section is self)
        n_via = len(scene.rewards.viapoints)
        if not all(1 <= i <= n_via for i in self.viapoints) or len(set(self.viapoints)) != len(self.viapoints):
            raise SceneError(f"scene {scene.path}: [{name}] viapoints must be distinct indices in 1..{n_via}, got {list(self.viapoints)}")
        if scene.robot.modules is not None and isinstance(self.point, str):
            raise SceneError(f"scene {scene.path}: [{name}] point {self.point!r} names a frame; a continuum robot's tracked "
                             f"point is an arc parameter in (0, {scene.robot.modules})")
        elif scene.robot.modules is not None and not 0 < float(self.point) < scene.robot.modules:
            raise SceneError(f"scene {scene.path}: [{name}] point must be an arc parameter strictly inside the body, "
                             f"in (0, {scene.robot.modules}), got {self.point}")


class LockedStudy(Study):
    """A tip-locked study: its section (the one of :attr:`sections` with the keys of :class:`LockedSection`)
    and its locked task (:meth:`lock`); the setup and the ``locked_task`` of summary.json come from here."""

    def lock(self, spec: StudySpec, scene: Scene, robot: TargetRobot) -> Task:
        """The locked task on ``robot``."""
        raise NotImplementedError

    def tracked_point(self, spec: StudySpec, scene: Scene) -> BodyPoint:
        """The tracked body point (default: the section's ``point``)."""
        return scene.section(self.refinement_section).point

    def build_setup(self, spec: StudySpec, scene: Scene) -> StudySetup:
        return build_locked_setup(self, spec, scene)

    def summary_fields(self, spec: StudySpec, scene: Scene) -> dict[str, Any]:
        return {"locked_task": self.lock(spec, scene, make_robot(scene)).name}


def build_locked_setup(study: LockedStudy, spec: StudySpec, scene: Scene) -> StudySetup:
    """A tip-locked study's setup. Its scene section has the keys point, viapoints, obstacle_center,
    obstacle_radius, tracking_gain and the refinement's (best, runs, iterations, initial_exploration,
    min_exploration); ``study.lock`` gives the locked task, ``study.tracked_point`` the tracked point."""
    section_name = study.refinement_section
    m = scene.section(section_name)
    inputs = load_inputs(spec, scene)
    s = study.tracked_point(spec, scene)
    robot = make_robot(scene)
    if isinstance(s, str):
        check_tracked_frame(robot, s, section_name)
    elif not 0 < s < robot.tip_parameter:
        raise OptionError(f"the tracked point (--point, or [{section_name}] point) must be an arc parameter strictly inside "
                          f"the body, in (0, {robot.tip_parameter:g}) (the tip is locked), got {s}")
    demo_rewards = extract_rewards(scene, inputs.demo, inputs.arm, keep=m.viapoints, seed=0,
                                   obstacle=(m.obstacle_center, m.obstacle_radius), components=spec.reward_components)
    scale = robot.reach(s) / inputs.arm.reach()  # the body's length to the tracked point / WAM reach
    scale = scale if getattr(m, "scale", None) is None else m.scale
    where = getattr(m, "placement", None)  # (a tip-locked study's section may have none)
    if where is not None and not scene.robot.is_arm:
        raise SceneError(f"scene {scene.path}: [{section_name}] placement places the path in an arm's frame; a continuum "
                         f"robot's path is not placed (leave it out)")
    placed = placement(scene, scale, demo_rewards.tool, where)
    targets = placed(demo_rewards.tool)
    travel = scale * path_length(demo_rewards.tool)
    if travel < MIN_TRACKED_TRAVEL:
        raise OptionError(f"the tracked point {point_name(s)} (--point, or [{section_name}] point) is too close to the base: the "
                          f"demonstration scaled to it (by s·L0 / reach = {scale:.3g}) travels {travel:.2g} m, less than "
                          f"{MIN_TRACKED_TRAVEL * 1e3:g} mm; choose a point farther along the body")
    check_obstacle_clear_of_demonstration(scene, demo_rewards, f"[{section_name}] obstacle_center/obstacle_radius")
    if placed.offset is not None:
        check_within_reach(scene, robot, targets)
    locked = study.lock(spec, scene, robot)
    check_task(locked, robot.start())
    if locked.dim >= robot.n_q:
        raise LockError(f"scene {scene.path}: [{section_name}] the {locked.name} lock holds {locked.dim} coordinates of a robot "
                        f"with {robot.n_q}, leaving no motion for the tracked point; choose a lock of fewer (e.g. tip_position)")
    try:
        q_init = track_within_limits(robot, locked, s, targets)
    except NoSolutionError as error:
        raise SceneError(f"scene {scene.path}: [{section_name}] (the locked task and the tracked point, with the limits "
                         f"of [robot]): {error}") from None
    policy = fit_policy(demo_rewards.t, q_init, scene.policy.components)
    candidates = placed.candidates(demo_rewards.candidates, robot.body_radius)
    integrator = NullspaceIntegrator(locked, tracking_gain=m.tracking_gain)
    problem = NullspaceProblem(robot, demo_rewards.t, policy, candidates, demo_rewards.profile, s, integrator, q_init[0],
                               context_function(scene, demo_rewards, demo_rewards.t, placed))
    check_transferred_policy(scene, problem)
    return StudySetup(spec=spec, scene=scene, demo_rewards=demo_rewards, problem=problem, scale=scale, demo_tracked=targets,
                      settings=study.settings(spec, scene), offset=placed.offset)


def check_tracked_frame(robot: TargetRobot, frame: str, section_name: str) -> None:
    """Refuse a tracked frame that the robot has not (one line naming the chain's frames), that no joint
    moves, or that sits at the locked tip."""
    where = f"the tracked point (--point, or [{section_name}] point) {frame!r}"
    try:
        robot.check_point(frame)
    except ValueError as error:
        raise OptionError(f"{where}: {error}") from None
    start = robot.start()
    point, jacobian = robot.point_and_jacobian(start, frame)
    if not np.any(np.abs(jacobian) > 1e-12):
        raise OptionError(f"{where} does not move with any joint; choose a frame farther along the chain")
    if np.linalg.norm(point - robot.tip_position(start)) < 1e-9:
        raise OptionError(f"{where} sits at the tip, which the lock holds; choose a frame between the base and the tip")
