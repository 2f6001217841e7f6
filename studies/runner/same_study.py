"""Is this the same study? One record of what makes a study's numbers what they are, and one
comparison, for a resume (run.json against the spec now), a generalisation's finished part and a
sweep's finished cell (summary.json against the spec and scene now). The record is made from the
spec, its scene and the input files, without building the study's setup.

A difference means the inputs, the code or a setting changed since the record was written (or the
file is another study's): the resume is refused, the part refused, the cell run again.
"""

from __future__ import annotations

import json
from typing import Any

from studies.outputs.schema import Summary
from studies.pipeline.provenance import input_hashes, package_version
from studies.pipeline.scene import Scene
from studies.pipeline.setup import StudySpec
from studies.study import Study

# Every key of a provenance record, with what a difference in it means.
MEANINGS = {
    "study": "the study", "seed": "the seed", "runs": "the runs", "iterations": "the iterations",
    "update_rule": "the update rule's settings", "scene_sha256": "the scene file", "demo_sha256": "the demonstration file",
    "urdf_sha256": "the URDF file", "robot_urdf_sha256": "the target robot's URDF file",
    "source_sha256": "the code of ctxreward", "version": "ctxreward's version",
    "study_fields": "the study's own settings (its locked task, its via-points)",
}


def provenance(study: Study, spec: StudySpec, scene: Scene) -> dict[str, Any]:
    """The provenance record of the study ``spec`` makes of ``scene``, as JSON values (lists, not tuples)."""
    settings = study.settings(spec, scene)
    record = {"study": spec.study, "seed": spec.seed, "runs": settings.runs, "iterations": settings.iterations,
              "update_rule": settings.rule.settings(), **input_hashes(spec, scene), "version": package_version(),
              "study_fields": study.summary_fields(spec, scene)}
    return json.loads(json.dumps(record))


def of_summary(summary: Summary) -> dict[str, Any]:
    """The provenance record a finished study's summary holds."""
    return {"study": summary.study, "seed": summary.seed, "runs": summary.runs, "iterations": summary.iterations,
            "update_rule": summary.update_rule, **summary.hashes, "version": summary.versions.get("ctxreward"),
            "study_fields": summary.study_fields}


def differences(recorded: dict[str, Any], now: dict[str, Any]) -> list[str]:
    """What differs between two provenance records, in words; empty: the same study."""
    return [meaning for key, meaning in MEANINGS.items() if recorded.get(key) != now.get(key)]


def finished_differences(summary: Summary, study: Study, spec: StudySpec, scene: Scene) -> list[str]:
    """Why a finished study's ``summary`` is not the finished study ``spec`` would make of ``scene``
    now (empty: it is)."""
    unfinished = ["its iterations (it is partial)"] if summary.partial or summary.iterations_done != summary.iterations else []
    return differences(of_summary(summary), provenance(study, spec, scene)) + unfinished
