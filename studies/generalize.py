"""Section IV-C: the reward profile of the original demonstration, refined against displaced via-points."""

from __future__ import annotations

import json
from pathlib import Path

from studies import checkpoint
from studies.results import atomic_write
from studies.run import StudyInterrupted, run_study
from studies.scene import load_scene
from studies.spec import StudySpec


def run_generalize(spec: StudySpec, out: Path, viapoint_sets: list | None = None, rrd: bool = True,
                   jobs: int = 1, quiet: bool = False, resume: bool = False) -> dict:
    """One refinement study per via-point set (default: the scene's), each in ``out/set_<k>``.

    With ``resume``, finished sets are read back and the interrupted one continues."""
    scene = load_scene(spec.scene_path)
    sets = viapoint_sets or list(scene.generalize.viapoint_sets)
    for k, viapoints in enumerate(sets):
        if len(viapoints) != len(scene.rewards.viapoints):
            raise ValueError(f"via-point set {k + 1} has {len(viapoints)} points; the scene has {len(scene.rewards.viapoints)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    record = checkpoint.spec_record(spec.with_(study="generalize"))
    record["viapoint_sets"] = [[list(p) for p in s] for s in sets]
    checkpoint.write_spec(out, record)
    summaries = []
    for k, viapoints in enumerate(sets, start=1):
        directory = out / f"set_{k}"
        finished = directory / "summary.json"
        if resume and finished.is_file() and not (directory / checkpoint.DIRECTORY).exists():
            summaries.append(json.loads(finished.read_text()))
            continue
        set_resume = resume and (directory / checkpoint.DIRECTORY / "run.json").is_file()
        try:
            summaries.append(run_study(spec.with_(study="generalize", viapoints=tuple(viapoints)), directory, rrd, jobs, quiet, set_resume))
        except StudyInterrupted as interrupted:  # resume the whole generalisation, not one set
            raise StudyInterrupted(interrupted.summary, interrupted.signal_number, out) from None
    top = {"study": "generalize", "sets": summaries}
    atomic_write(out / "summary.json", json.dumps(top, indent=2).encode())
    checkpoint.clear(out)
    return top
