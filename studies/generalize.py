"""Section IV-C: the reward profile of the original demonstration, refined against displaced via-points."""

from __future__ import annotations

import json
from pathlib import Path

from studies.results import atomic_write
from studies.run import run_study
from studies.scene import load_scene
from studies.spec import StudySpec


def run_generalize(spec: StudySpec, out: Path, viapoint_sets: list | None = None, rrd: bool = True,
                   jobs: int = 1, quiet: bool = False) -> dict:
    """One refinement study per via-point set (default: the scene's), each in ``out/set_<k>``."""
    scene = load_scene(spec.scene_path)
    sets = viapoint_sets or list(scene.generalize.viapoint_sets)
    for k, viapoints in enumerate(sets):
        if len(viapoints) != len(scene.rewards.viapoints):
            raise ValueError(f"via-point set {k + 1} has {len(viapoints)} points; the scene has {len(scene.rewards.viapoints)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summaries = []
    for k, viapoints in enumerate(sets, start=1):
        summary = run_study(spec.with_(study="generalize", viapoints=tuple(viapoints)), out / f"set_{k}", rrd, jobs, quiet)
        summaries.append(summary)
    top = {"study": "generalize", "sets": summaries}
    atomic_write(out / "summary.json", json.dumps(top, indent=2).encode())
    return top
