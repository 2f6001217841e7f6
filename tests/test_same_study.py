"""Is this the same study? The one comparison behind a resume, a generalisation's finished part and a
sweep's finished cell: every setting that makes the numbers counts, and nothing else."""

import json
from dataclasses import replace

import pytest

from studies import registry
from studies.pipeline.setup import StudySpec
from studies.runner.same_study import MEANINGS, differences, finished_differences, of_summary, provenance

SPEC = StudySpec("tip", runs=1, iterations=2, seed=3)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished tip study's summary and its scene."""
    from studies.runner.run import run_study

    study = registry.get("tip")
    summary = run_study(study, SPEC, tmp_path_factory.mktemp("tip") / "out", rrd=False, figures=False, quiet=True,
                        parallel_outputs=False)
    return study, summary, study.load_scene(SPEC.scene_path)


def test_a_finished_summary_is_the_study_its_spec_makes(finished):
    study, summary, scene = finished
    assert finished_differences(summary, study, SPEC, scene) == []
    assert of_summary(summary) == provenance(study, SPEC, scene)


@pytest.mark.parametrize("changes, meaning", [
    (dict(seed=4), "the seed"), (dict(runs=2), "the runs"), (dict(iterations=3), "the iterations"),
    (dict(rule="paper"), "the update rule's settings"), (dict(rule="tip+beta=5"), "the update rule's settings"),
])
def test_a_setting_that_changes_the_numbers_is_a_difference(finished, changes, meaning):
    study, summary, scene = finished
    assert finished_differences(summary, study, SPEC.with_(**changes), scene) == [meaning]


def test_every_input_hash_and_the_code_are_differences(finished):
    study, summary, scene = finished
    now = provenance(study, SPEC, scene)
    for key in ("scene_sha256", "demo_sha256", "urdf_sha256", "source_sha256", "version"):
        assert differences({**now, key: "0" * 64}, now) == [MEANINGS[key]]
    assert differences({**now, "study_fields": {"locked_task": "tip_position"}}, now) == [MEANINGS["study_fields"]]
    partial = replace(summary, partial=True, iterations_done=1)
    assert finished_differences(partial, study, SPEC, scene) == ["its iterations (it is partial)"]


def test_a_resume_is_refused_naming_what_changed(finished, tmp_path):
    """run.json holds the provenance the spec gives now: a resume compares the two with the same function."""
    from studies.errors import ResumeError
    from studies.runner import checkpoint
    from studies.runner.run import _check_resume

    study, _, scene = finished
    record = {**checkpoint.spec_record(SPEC, study.options_record(None), provenance(study, SPEC, scene)), "chunks": 1, "study_id": "x"}
    _check_resume(tmp_path, json.loads(json.dumps(record)), record)  # the same: accepted
    with pytest.raises(ResumeError, match="since the study started, the demonstration file changed"):
        _check_resume(tmp_path, {**record, "demo_sha256": "0" * 64}, record)
    with pytest.raises(ResumeError, match="the update rule 'tip' now means"):
        _check_resume(tmp_path, {**record, "update_rule": {**record["update_rule"], "beta": 1.0}}, record)
    with pytest.raises(ResumeError, match=r"lacks \['study_fields'\]"):
        _check_resume(tmp_path, {k: v for k, v in record.items() if k != "study_fields"}, record)


def test_an_input_gone_since_the_study_finished_is_a_difference_not_a_crash(finished, tmp_path):
    """A finished part's demonstration or URDF removed before the resume: the part differs (one line), no traceback."""
    study, summary, scene = finished
    assert finished_differences(summary, study, SPEC.with_(demo_path=tmp_path / "gone.csv"), scene) == [MEANINGS["demo_sha256"]]
    assert finished_differences(summary, study, SPEC.with_(urdf=tmp_path / "gone.urdf"), scene) == [MEANINGS["urdf_sha256"]]
