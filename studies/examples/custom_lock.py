"""Extending ctxreward with a new redundancy task, in a few lines.

The 4-module robot of ``scenes/four_modules.toml`` keeps its tip on the vertical line through the
scene's tip position (x and y held, the height and the tip axis free: a 2-D lock), while the
backbone point at s = 2 passes the via-points and the body avoids the obstacle. A task only needs
its function f(q) in CasADi; its exact Jacobian, the nullspace projection, the drift correction,
the refinement, the outputs and the rerun recording come with it.

    python -m studies.examples.custom_lock [OUT]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from nullspace.tasks import Task
from studies.run import run_study
from studies.scene import PACKAGE_DIR
from studies.spec import StudySpec

FOUR_MODULES = PACKAGE_DIR / "scenes" / "four_modules.toml"


class TipOnVerticalLine(Task):
    """Tip (x, y) held at the target; height and axis free."""

    name = "tip_on_vertical_line"
    dim = 2

    def expression(self, q):
        positions, _ = self.robot.frames(q)
        return positions[-1][:2]

    def drift(self, error):
        return {"position_m": np.linalg.norm(error, axis=-1)}


def vertical_line_lock(robot, position, angles) -> Task:
    """The lock factory a study spec takes: (robot, tip position, tip angles) → task."""
    return TipOnVerticalLine(robot, np.asarray(position)[:2])


def main(out: str | Path = "results/custom_lock", runs: int = 20, iterations: int = 100, **options) -> dict:
    spec = StudySpec("midpoint", scene_path=FOUR_MODULES, point=2.0, lock=vertical_line_lock, runs=runs, iterations=iterations)
    return run_study(spec, Path(out), **options)


if __name__ == "__main__":
    summary = main(*sys.argv[1:2])
    print(f"locked-task drift: {summary['tip_drift']}; contact-free runs: {summary['claims']['runs_contact_free']}")
