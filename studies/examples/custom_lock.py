"""A new redundancy task for the midpoint study, given in code rather than by name.

The 4-module robot of ``scenes/four_modules.toml`` keeps its tip on the vertical line through the
scene's tip position (the task of ``vertical_line.py``) while the backbone point at s = 2 passes
the via-points. A lock is any module-level function (robot, tip position, tip angles) -> Task; a
study resumed later imports it again by name.

    python -m studies.examples.custom_lock [OUT]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from kinematics import ContinuumRobot
from nullspace.tasks import Task
from studies.examples.vertical_line import TipOnVerticalLine
from studies.builtin.midpoint import STUDY as MIDPOINT, MidpointOptions
from studies.pipeline.scene import PACKAGE_DIR
from studies.outputs.schema import Summary
from studies.pipeline.setup import StudySpec

FOUR_MODULES = PACKAGE_DIR / "scenes" / "four_modules.toml"


def vertical_line_lock(robot: ContinuumRobot, position, angles) -> Task:
    """The lock factory a midpoint study takes: (robot, tip position, tip angles) → task."""
    return TipOnVerticalLine(robot, np.asarray(position)[:2])


def main(out: str | Path = "results/custom_lock", runs: int = 20, iterations: int = 100, **options) -> Summary:
    spec = StudySpec("midpoint", scene_path=FOUR_MODULES, runs=runs, iterations=iterations,
                     options=MidpointOptions(point=2.0, lock=vertical_line_lock))
    return MIDPOINT.run(spec, Path(out), **options)


if __name__ == "__main__":
    summary = main(*sys.argv[1:2])
    print(f"locked-task drift: {summary.tip_drift}; contact-free runs: {summary.claims.runs_contact_free}")
