"""Property-based checks of bad input (hypothesis): any value of a scene key, any edit of a
demonstration file, any content of an interrupted study's run.json, either runs to finite numbers
or is refused in one line (exit 2) with the output directory as it was.

How many examples, and whether they are the same every run: the profiles in ``conftest.py``.
"""

import json
import math
import tomllib

import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from studies.cli import main
from studies.pipeline.rule import OPTIONS, PRESETS
from studies.pipeline.scene import DEFAULT_SCENE

DEMO = DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv"

# Each example runs a whole (small) study through the command line: a quarter of the profile's examples
# (10 of the repeatable 40; HYPOTHESIS_PROFILE=wide still searches 75 new ones per property).
EXAMPLES = settings(deadline=None, max_examples=max(10, settings.default.max_examples // 4),
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])  # capsys: read per example


# --- values -----------------------------------------------------------------------------------

scalars = st.one_of(
    st.integers(),  # beyond 64 bits too
    st.integers(-3, 300),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-5.0, 5.0),
    st.booleans(),
    st.text(st.characters(exclude_categories=("Cc", "Cs")), max_size=8),
)
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4), max_leaves=6)


def toml_value(value) -> str:
    """``value`` written as TOML (the standard library reads TOML, it does not write it)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # JSON's escapes are TOML's, for these characters
    return "[" + ", ".join(toml_value(v) for v in value) + "]"


def toml_document(document: dict) -> str:
    top = [f"{key} = {toml_value(value)}" for key, value in document.items() if not isinstance(value, dict)]
    tables = [f"[{name}]\n" + "\n".join(f"{k} = {toml_value(v)}" for k, v in table.items())
              for name, table in document.items() if isinstance(table, dict)]
    return "\n".join(top) + "\n\n" + "\n\n".join(tables) + "\n"


SCENE = tomllib.loads(DEFAULT_SCENE.read_text())
SCENE["demonstration"]["file"] = str(DEMO)
KEYS = [(section, key) for section, table in SCENE.items() if isinstance(table, dict) and section != "generalize"
        for key in table if (section, key) != ("demonstration", "file")]


def snapshot(directory):
    """Every file under ``directory`` (but its lock) with its size and modification time."""
    return sorted((str(p.relative_to(directory)), p.stat().st_size, p.stat().st_mtime_ns)
                  for p in directory.rglob("*") if p.name != ".ctxreward.lock") if directory.exists() else None


def assert_refused_in_one_line(capsys, status, before, directory):
    err = capsys.readouterr().err
    assert status == 2, err
    assert err.startswith("ctxreward: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    assert snapshot(directory) == before


def assert_finite_or_refused(capsys, status, out) -> dict | None:
    """Exit 0 with finite returns in ``out``'s summary (returned), or exit 2 in one line and no ``out``."""
    event(f"exit {status}")
    if status != 0:
        assert_refused_in_one_line(capsys, status, None, out)
        return None
    summary = json.loads((out / "summary.json").read_text(), parse_constant=lambda name: pytest.fail(f"{name} in summary.json"))
    assert all(math.isfinite(v) for v in summary["return"]["final"] + summary["return"]["initial"])
    return summary


# --- scene values -------------------------------------------------------------------------------

def test_the_toml_writer_reads_back():
    assert tomllib.loads(toml_document(SCENE)) == SCENE


def test_keys_cover_every_section_a_study_reads():
    assert {section for section, _ in KEYS} == {"demonstration", "rewards", "obstacle", "robot", "policy", "refinement", "midpoint"}
    assert len(KEYS) >= 25


def near(value):
    """Values like ``value`` (the shipped scene's): most of them are accepted, and run."""
    if isinstance(value, int) and not isinstance(value, bool):
        return st.integers(0, 3 * value + 3)
    if isinstance(value, float):
        return st.floats(0.01, 100.0).map(lambda factor: value * factor)
    if isinstance(value, list) and value and all(isinstance(v, float) for v in value):  # a point: moved by up to 0.2 m
        return st.tuples(*[st.floats(-0.2, 0.2) for _ in value]).map(lambda d: [v + e for v, e in zip(value, d)])
    return values


@st.composite
def scene_edits(draw):
    """A key of the scene, and a value for it: any value, or one like the shipped one."""
    section, key = draw(st.sampled_from(KEYS))
    return section, key, draw(st.one_of(values, near(SCENE[section][key])))


@pytest.mark.slow  # a value that is accepted runs a small study
@EXAMPLES
@given(edit=scene_edits())
def test_any_scene_value_runs_to_finite_numbers_or_is_refused_in_one_line(tmp_path_factory, capsys, edit):
    section, key, value = edit
    document = json.loads(json.dumps(SCENE))  # a deep copy
    document[section][key] = value
    folder = tmp_path_factory.mktemp("scene")
    scene = folder / "scene.toml"
    scene.write_text(toml_document(document))
    out = folder / "out"
    study = "midpoint" if section == "midpoint" else "tip"
    capsys.readouterr()
    status = main(["study", study, "--scene", str(scene), "--runs", "1", "--iterations", "1", "--no-rrd", "--no-figures", "--quiet",
                   "--serial-outputs", "--out", str(out)])
    summary = assert_finite_or_refused(capsys, status, out)
    if summary is not None:  # the claims agree with the motion's own extremes: a run is valid only within the limits
        claims, stretch = summary["claims"], summary["module_stretch"]
        low, high = stretch["limits"]
        within = [low <= shortest and longest <= high for shortest, longest in stretch["final"]]
        assert claims["runs_within_limits"] == sum(within) == sum(stretch["final_within_limits"])
        assert claims["runs_closer_than_demo"] <= min(claims["runs_contact_free"], claims["runs_within_limits"])


# --- update rules --------------------------------------------------------------------------------

def rule_values():
    """Any number, of any size, or a word; most of them refused, the rest run."""
    return st.one_of(st.floats(allow_nan=False, allow_infinity=False), st.floats(-40.0, 1200.0), st.integers(-10**30, 10**30),
                     st.booleans(), st.sampled_from(["rank", "exponential", "proportional"]))


def like(option: str):
    """Values of the option's kind (most of them accepted), or any value."""
    default = PRESETS["paper"].value(option)
    kind = (st.booleans() if isinstance(default, bool) else st.integers(0, 50) if isinstance(default, int)
            else st.floats(-40.0, 1200.0) if isinstance(default, float) else st.sampled_from(["rank", "exponential"]))
    return st.one_of(kind, kind, rule_values())  # (two in three of its kind)


@st.composite
def rule_options(draw) -> dict:
    names = draw(st.lists(st.sampled_from(sorted(OPTIONS)), min_size=1, max_size=2, unique=True))
    return {name: draw(like(name)) for name in names}


@pytest.mark.slow  # a rule that is accepted runs a small study
@EXAMPLES
@given(study=st.sampled_from(["tip", "midpoint"]), options=rule_options())
def test_any_rule_option_value_runs_to_finite_numbers_or_is_refused_in_one_line(tmp_path_factory, capsys, study, options):
    """A rule's options at any value: a study to finite numbers, or one line (1e8 for the nullspace
    exploration was a LinAlgError, −1000 for credit_power an infinite return)."""
    preset = "tip" if study == "tip" else "tip_locked"
    rule = "+".join([preset, *(f"{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in options.items())])
    out = tmp_path_factory.mktemp("rule") / "out"
    capsys.readouterr()
    try:
        status = main(["study", study, "--rule", rule, "--runs", "2", "--iterations", "4", "--no-rrd", "--no-figures", "--quiet",
                       "--serial-outputs", "--out", str(out)])
    except SystemExit as exit:  # refused as the command line is read
        status = exit.code
    assert_finite_or_refused(capsys, status, out)


# --- run.json of an interrupted study ----------------------------------------------------------

@pytest.fixture(scope="module", params=["checkpointed", "before its first checkpoint"])
def interrupted(request, tmp_path_factory):
    """A small tip study whose checkpoint was kept, as an interrupted study's is (or only its
    run.json, as a study's killed before its first checkpoint), and its run.json."""
    from studies import registry
    from studies.pipeline.setup import StudySpec
    from studies.runner import checkpoint
    from studies.runner.run import run_study

    out = tmp_path_factory.mktemp("interrupted") / "out"
    clear = checkpoint.clear
    checkpoint.clear = lambda out: None
    try:
        run_study(registry.get("tip"), StudySpec("tip", runs=1, iterations=2, seed=1), out, rrd=False, figures=False, quiet=True)
    finally:
        checkpoint.clear = clear
    if request.param == "before its first checkpoint":
        for path in out.rglob("*"):
            if path.is_file() and path.name not in ("run.json", ".ctxreward", ".ctxreward.lock"):
                path.unlink()
    return out, json.loads(checkpoint.spec_path(out).read_text())


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=8)),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3), max_leaves=6)


@st.composite
def edited_records(draw, original: dict):
    """run.json with one key set to any JSON value, a key left out, or not an object at all; half
    of the objects with their digest made anew, as if a study had written them, so that what lies
    behind the digest (the values' types and ranges, the provenance) is reached too."""
    kind = draw(st.sampled_from(["set", "delete", "not an object"]))
    if kind == "not an object":
        return draw(json_values.filter(lambda v: not isinstance(v, dict)))
    record = dict(original)
    key = draw(st.sampled_from(sorted(original)) | st.text(max_size=6))
    if kind == "delete":
        record.pop(key, None)
    else:
        record[key] = draw(json_values)
    if key != "digest" and draw(st.booleans()):
        from studies.outputs.schema import digest

        record["digest"] = digest(record)
        event("digest made anew")
    return record


@pytest.mark.slow  # made from a small study
@EXAMPLES
@given(data=st.data())
def test_any_edit_of_run_json_resumes_to_finite_numbers_or_is_refused_in_one_line(interrupted, tmp_path_factory, capsys, data):
    """An edit that breaks the digest is refused; one whose digest was made anew is refused for what
    it changed (a value no study writes, other settings or inputs), or resumes to finite numbers."""
    import shutil

    kept, original = interrupted
    record = data.draw(edited_records(original))
    assume(json.dumps(record, sort_keys=True) != json.dumps(original, sort_keys=True))
    out = tmp_path_factory.mktemp("edited") / "out"
    shutil.copytree(kept, out)  # (a resume that runs changes the directory: each example has its own)
    (out / ".checkpoint" / "run.json").write_text(json.dumps(record))
    before = snapshot(out)
    capsys.readouterr()
    status = main(["study", "tip", "--resume", str(out), "--quiet"])
    if status == 0:
        assert_finite_or_refused(capsys, status, out)
    else:
        assert_refused_in_one_line(capsys, status, before, out)


# --- demonstration files -----------------------------------------------------------------------

DEMO_LINES = DEMO.read_text().splitlines()


@st.composite
def edited_demonstrations(draw) -> bytes:
    """The shipped demonstration CSV, edited as files get damaged or sloppily made."""
    header, rows = DEMO_LINES[0], DEMO_LINES[1:]
    kind = draw(st.sampled_from(["cell", "rows kept", "time scaled", "constant joints", "columns", "bytes"]))
    if kind == "cell":  # one value replaced
        row, column = draw(st.integers(0, len(rows) - 1)), draw(st.integers(0, 7))
        cells = rows[row].split(",")
        cells[column] = draw(st.one_of(st.floats().map(repr), st.sampled_from(["", "nan", "inf", "-inf", "1e308", "x", " 0 "]),
                                       st.floats(-4.0, 4.0).map(repr)))
        rows = rows[:row] + [",".join(cells)] + rows[row + 1:]
    elif kind == "rows kept":  # a range of rows (from none to all), or one row dropped or repeated
        first = draw(st.integers(0, len(rows)))
        last = draw(st.integers(first, len(rows)))
        rows = rows[first:last] if draw(st.booleans()) else rows[:first] + rows[first + 1:] + rows[first:first + 1] * draw(st.integers(0, 1))
    elif kind == "time scaled":  # the same motion, faster or slower
        factor = draw(st.floats(1e-9, 1e9))
        rows = [",".join([repr(float(r.split(",")[0]) * factor), *r.split(",")[1:]]) for r in rows]
    elif kind == "constant joints":  # the arm standing still
        rows = [",".join([r.split(",")[0], *rows[0].split(",")[1:]]) for r in rows]
    elif kind == "columns":  # a column missing or added, in the header or everywhere
        extra = draw(st.booleans())
        edit = (lambda line: line + ",0") if extra else (lambda line: line.rsplit(",", 1)[0])
        everywhere = draw(st.booleans())
        header, rows = edit(header), [edit(r) for r in rows] if everywhere else rows
    else:
        return draw(st.binary(max_size=200))
    return ("\n".join([header, *rows]) + "\n").encode()


@pytest.mark.slow  # an accepted file runs a small study
@EXAMPLES
@given(content=edited_demonstrations(), study=st.sampled_from(["tip", "midpoint"]))
def test_any_demonstration_file_runs_to_finite_numbers_or_is_refused_in_one_line(tmp_path_factory, capsys, content, study):
    folder = tmp_path_factory.mktemp("demo")
    demo, out = folder / "demo.csv", folder / "out"
    demo.write_bytes(content)
    capsys.readouterr()
    status = main(["study", study, "--demo", str(demo), "--runs", "1", "--iterations", "1", "--no-rrd", "--no-figures", "--quiet",
                   "--serial-outputs", "--out", str(out)])
    assert_finite_or_refused(capsys, status, out)


RECORDED_WRONG = {"study": 3, "scene": 3, "demo": 3, "seed": -1, "runs": 0, "iterations": "2", "reward_components": 0,
                  "urdf": 3, "tool_frame": None, "rule": 3, "options": [], "rrd": "yes", "figures": 1, "chunks": 0, "study_id": 5}


@pytest.mark.slow  # made from a small study
@pytest.mark.parametrize("key", sorted(RECORDED_WRONG))
def test_a_recorded_value_no_study_writes_is_refused_behind_a_valid_digest(interrupted, tmp_path, capsys, key):
    """run.json's digest made anew over a value of the wrong type or range: the record's own checks
    (``RECORD_TYPES``) refuse it in one line, before anything is built."""
    import shutil

    from studies.outputs.schema import digest
    from studies.runner.checkpoint import RECORD_TYPES

    assert set(RECORDED_WRONG) == set(RECORD_TYPES)  # every recorded key has its wrong value here
    kept, original = interrupted
    out = tmp_path / "out"
    shutil.copytree(kept, out)
    record = {**original, key: RECORDED_WRONG[key]}
    (out / ".checkpoint" / "run.json").write_text(json.dumps({**record, "digest": digest(record)}))
    before = snapshot(out)
    capsys.readouterr()
    assert_refused_in_one_line(capsys, main(["study", "tip", "--resume", str(out), "--quiet"]), before, out)
