"""A fourth study in one file: the tip stays on a vertical line while a body point passes the via-points.

Everything a study needs is declared here: its scene section ``[vertical_line]`` (see
``scenes/four_modules.toml``), its redundancy task (``TipOnVerticalLine``, a 2-D lock: the tip's
x and y held, its height and axis free) and its setup. ``studies.registry`` finds ``STUDY``, so

    ctxreward study vertical_line --scene studies/scenes/four_modules.toml

runs it with every option, checkpoint, sweep and output of the built-in studies. A task only needs
its function f(q) in CasADi: its exact Jacobian, the nullspace projection and the drift
correction come with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from kinematics.target import TargetRobot
from nullspace.tasks import Task
from studies.builtin.locked import LockedSection, LockedStudy
from studies.pipeline.scene import Scene, plane_point, scene_field
from studies.pipeline.setup import StudySpec


class TipOnVerticalLine(Task):
    """Tip (x, y) held at the target (2,) m; height and axis free."""

    name = "tip_on_vertical_line"
    dim = 2

    def expression(self, q: ca.SX) -> ca.SX:
        return self.robot.symbolic_tip(q)[0][:2]

    def symbolic_drift(self, error: ca.SX) -> dict[str, ca.SX]:
        return {"position_m": ca.norm_2(error)}


@dataclass(frozen=True)
class VerticalLineSection(LockedSection):  # point, viapoints, tracking_gain, obstacle and the refinement's keys come with the base
    line_xy: tuple = scene_field(plane_point)  # (x, y) m, robot frame: where the vertical line of the tip is


class VerticalLineStudy(LockedStudy):  # its setup and summary.json's locked_task come with the base
    name = "vertical_line"
    help = "tip held on a vertical line, a body point passes the via-points (example of a new study)"
    sections = {"vertical_line": VerticalLineSection}
    body_snapshots = 20

    def lock(self, spec: StudySpec, scene: Scene, robot: TargetRobot) -> Task:
        return TipOnVerticalLine(robot, np.array(scene.section("vertical_line").line_xy))


STUDY = VerticalLineStudy()
