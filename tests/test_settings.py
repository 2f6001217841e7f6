"""The settings table: one bound per setting, the same at every edge (Python, CLI, scene, run.json)."""

import argparse
import math

import pytest
from hypothesis import given, strategies as st

from studies.errors import OptionError, SceneError
from studies.pipeline.rule import UpdateRule, parse_rule
from studies.pipeline.settings import ITERATIONS, REWARD_COMPONENTS, RUNS, SEED
from studies.pipeline.setup import StudySpec
from studies.runner.checkpoint import RECORD_TYPES

SETTINGS = (RUNS, ITERATIONS, SEED, REWARD_COMPONENTS)


@pytest.mark.parametrize("changes", [dict(runs=0), dict(runs=10_001), dict(iterations=0), dict(iterations=2.0),
                                     dict(seed=-1), dict(seed=True), dict(reward_components=0), dict(reward_components="bic"),
                                     dict(rule="nope"), dict(rule=3), dict(tool_frame=" "), dict(scene_path=3)])
def test_a_spec_with_a_bad_setting_is_refused_when_it_is_made(changes):
    with pytest.raises(OptionError):
        StudySpec("tip", **changes)


def test_a_spec_holds_its_rule_parsed_once():
    spec = StudySpec("tip", rule="paper+limits=false")
    assert isinstance(spec.rule, UpdateRule) and spec.rule == parse_rule("paper+limits=false")
    assert spec.rule_label == "paper+limits=false" and StudySpec("tip", rule=spec.rule) == spec
    assert StudySpec("tip").rule is None and StudySpec("tip").rule_label is None


def test_a_scene_and_the_options_hold_the_rule_and_the_lock_parsed_once():
    """The strings of the edges (TOML, run.json) are read into typed objects where they are read: a
    scene's rule and lock, and MidpointOptions' lock (whose run.json form is its name again)."""
    import pickle

    from nullspace.tasks import LOCKS
    from studies import registry
    from studies.builtin.midpoint import MidpointOptions
    from studies.pipeline.locks import Lock, parse_lock

    scene = registry.load_scene()
    assert scene.section("refinement").rule == parse_rule("tip") and scene.section("midpoint").rule == parse_rule("tip_locked")
    lock = scene.section("midpoint").lock
    assert isinstance(lock, Lock) and lock == parse_lock("tip_pose") and lock.factory is LOCKS["tip_pose"]
    assert pickle.loads(pickle.dumps(lock)).factory is lock.factory  # (to a worker process: by its import path)
    midpoint = registry.get("midpoint")
    options = MidpointOptions(point=1.5, lock="studies.examples.custom_lock:vertical_line_lock")
    assert isinstance(options.lock, Lock) and options.lock.factory.__name__ == "vertical_line_lock"
    record = midpoint.options_record(options)
    assert record == {"point": 1.5, "lock": "studies.examples.custom_lock:vertical_line_lock"}
    assert midpoint.options_from_record(record) == options and midpoint.options_record(None) == {"point": None, "lock": None}
    with pytest.raises(OptionError, match="unknown lock 'nope'"):
        MidpointOptions(lock="nope")


@given(st.one_of(st.integers(-10, 200_000), st.floats(allow_nan=True), st.sampled_from(["auto", "dirichlet", "x", ""]),
                 st.booleans(), st.none()))
def test_every_edge_accepts_exactly_what_the_table_accepts(value):
    """A value is valid from Python, in a scene, on the command line and in run.json alike."""
    for setting in SETTINGS:
        accepted = setting.accepts(value)
        try:
            setting.check(value)
            python = True
        except OptionError:
            python = False
        try:
            setting.scene_key(value, "[refinement] x", None)
            scene = True
        except SceneError:
            scene = False
        assert python == scene == accepted
        if value is not None:
            assert RECORD_TYPES[setting.name](value) == accepted
        if isinstance(value, (str, int)) and not isinstance(value, bool):
            try:
                cli = setting.argument(str(value)) == value
            except argparse.ArgumentTypeError:
                cli = False
            assert cli == accepted, (setting.name, value)
        if accepted and not isinstance(value, str):
            assert setting.low <= value <= setting.high and math.isfinite(value)


def test_run_study_refuses_a_spec_of_another_study_and_leaves_no_directory(tmp_path):
    from studies import registry
    from studies.runner.run import run_study

    with pytest.raises(OptionError, match="spec of the 'midpoint' study"):
        run_study(registry.get("tip"), StudySpec("midpoint", runs=1, iterations=1), tmp_path / "out")
    assert not (tmp_path / "out").exists()
