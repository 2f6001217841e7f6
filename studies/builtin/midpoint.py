"""The mid-point study (Section IV-D): the tip locked, a point along the body passes the via-points
and the body avoids the obstacle, q(t) in the nullspace of the locked task (``studies.builtin.locked``)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

import numpy as np

from kinematics.target import BodyPoint, TargetRobot
from nullspace.tasks import Task
from studies.builtin.locked import LockedSection, LockedStudy
from studies.pipeline.locks import LOCK, Lock, parse_lock
from studies.pipeline.scene import Scene, angles, positive, scene_field, within, xyz
from studies.pipeline.setup import StudySpec


@dataclass(frozen=True)
class MidpointOptions:
    point: BodyPoint | None = None  # arc parameter s of the tracked point, or an arm's frame name (default: the scene's)
    lock: Lock | None = None  # the locked task, or its name as a scene's ``lock`` (read once, here) (default: the scene's)

    def __post_init__(self) -> None:
        if isinstance(self.lock, str):
            object.__setattr__(self, "lock", parse_lock(self.lock))


@dataclass(frozen=True)
class MidpointSection(LockedSection):
    """``[midpoint]``: the locked tip and the keys of every tip-locked study (:class:`LockedSection`)."""

    lock: Lock = scene_field(LOCK)  # the locked task: "tip_pose" (5-D, the paper's), "tip_position" (3-D), or "package.module:factory"
    tip_position: tuple | None = scene_field(xyz, None)  # (x, y, z) robot frame, metres: the locked tip (default: the start's)
    tip_angles: tuple | None = scene_field(angles, None)  # (θ1, θ2) radians: a continuum robot's locked tip axis (default: the start's)
    placement: tuple | None = scene_field(xyz, None)  # m, an arm's base frame: the tracked point's scaled path's centroid (default [robot]'s)
    # robot frame / demonstration frame for the tracked point's path (default: the body's length to it / the
    # demonstrator's reach); an arm's point with its tip locked moves within much less than its length from the base
    scale: float | None = scene_field(within(positive, 1e-3, 100), None)


def _arc(text: str) -> BodyPoint:
    try:
        value = float(text)
    except ValueError:
        if text.strip() and not text.strip()[0].isdigit():  # a frame's name (an arm's: checked when the study is built)
            return text.strip()
        raise argparse.ArgumentTypeError(f"expected an arc parameter (a number in (0, n]) or a frame name, got {text!r}") from None
    if not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite arc parameter, got {text!r}")
    return value


class MidpointStudy(LockedStudy):
    name = "midpoint"
    help = "tip-locked nullspace mid-point (Section IV-D)"
    sections = {"midpoint": MidpointSection}
    Options = MidpointOptions
    body_snapshots = 20  # the locked tip is visible when the body is drawn at many steps

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--point", type=_arc, help="arc parameter s of the tracked body point, or (an arm) the name of "
                                                        "a frame on its chain, e.g. panda_link4 (default: the scene's)")

    def options_from_arguments(self, args: argparse.Namespace) -> MidpointOptions:
        return MidpointOptions(point=args.point)

    def options_record(self, options: Any) -> dict[str, Any]:
        options = options if options is not None else self.Options()
        return {"point": options.point, "lock": None if options.lock is None else options.lock.name}

    def tracked_point(self, spec: StudySpec, scene: Scene) -> BodyPoint:
        point = self.options(spec).point
        return super().tracked_point(spec, scene) if point is None else point

    def lock(self, spec: StudySpec, scene: Scene, robot: TargetRobot) -> Task:
        """The options' lock, else the scene's, at the scene's tip position and angles (None: the start's)."""
        m, lock = scene.section("midpoint"), self.options(spec).lock
        return (m.lock if lock is None else lock).task(robot, None if m.tip_position is None else np.array(m.tip_position),
                                                       None if m.tip_angles is None else np.array(m.tip_angles))


STUDY = MidpointStudy()
