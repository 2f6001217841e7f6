"""A new redundancy task for the midpoint study, named by its import path.

The 4-module robot of ``scenes/four_modules.toml`` keeps its tip on the vertical line through the
scene's tip position (the task of ``vertical_line.py``) while the backbone point at s = 2 passes
the via-points. A lock is any module-level function (robot, tip position, tip angles) -> Task; a
scene's ``lock``, a :class:`MidpointOptions` and ``run.json`` name it as ``"package.module:function"``,
so a study resumed later imports it again.

    python -m studies.examples.custom_lock [OUT]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from kinematics import ContinuumRobot
from nullspace.tasks import Task
from studies.builtin.midpoint import STUDY as MIDPOINT, MidpointOptions
from studies.examples.vertical_line import TipOnVerticalLine
from studies.outputs.schema import Summary
from studies.pipeline.locks import parse_lock
from studies.pipeline.scene import PACKAGE_DIR
from studies.pipeline.setup import StudySpec
from studies.runner.run import StudyInterrupted, run_study

FOUR_MODULES = PACKAGE_DIR / "scenes" / "four_modules.toml"
LOCK = "studies.examples.custom_lock:vertical_line_lock"  # its import path, even when this file runs as __main__


def vertical_line_lock(robot: ContinuumRobot, position: np.ndarray, angles: np.ndarray) -> Task:
    """The lock factory a midpoint study takes: (robot, tip position (3,), tip angles (2,)) → task."""
    return TipOnVerticalLine(robot, np.asarray(position)[:2])


def main(out: str | Path = "results/custom_lock", runs: int = 20, iterations: int = 100, **options) -> Summary:
    spec = StudySpec("midpoint", scene_path=FOUR_MODULES, runs=runs, iterations=iterations,
                     options=MidpointOptions(point=2.0, lock=parse_lock(LOCK)))
    summary = run_study(MIDPOINT, spec, Path(out), **options)
    assert isinstance(summary, Summary)
    return summary


if __name__ == "__main__":
    try:
        result = main(sys.argv[1] if len(sys.argv) > 1 else "results/custom_lock")
    except StudyInterrupted as interrupted:  # Ctrl-C: the partial outputs are written; say how to continue
        print(f"custom_lock: {interrupted}", file=sys.stderr)
        sys.exit(128 + interrupted.signal_number)
    print(f"locked-task drift: {result.tip_drift}; contact-free runs: {result.claims.runs_contact_free}")
