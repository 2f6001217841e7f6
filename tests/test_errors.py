"""The catalogue of bad input: each exits with status 2 and one line saying what is wrong."""

import json
import os
import signal
import sys
import time

import pytest

from kinematics.wam_urdf import URDF_PATH
from studies.cli import main
from studies.pipeline.scene import DEFAULT_SCENE

DEMO = DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv"


def bad_files(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text(DEFAULT_SCENE.read_text().replace("alpha = 20.0", "alfa = 20.0").replace("../data/wam_demo.csv", str(DEMO)))
    demo = tmp_path / "demo.csv"
    lines = DEMO.read_text().splitlines()
    demo.write_text("\n".join(lines[:5] + ["0.1,0,0,0,nan,0,0,0"] + lines[6:]) + "\n")
    urdf = tmp_path / "robot.urdf"
    urdf.write_text("<robot name='x'><link name='a'></robot>")
    shipped = URDF_PATH.read_text()
    assert shipped.count('type="revolute"') == 7 and 'lower="-2.6"' in shipped
    variants = {"no_links": "<robot name='x'></robot>", "nan_limit": shipped.replace('lower="-2.6"', 'lower="nan"', 1),
                "continuous": shipped.replace('type="revolute"', 'type="continuous"', 1),
                "fixed": shipped.replace('type="revolute"', 'type="fixed"'),
                "swapped": shipped.replace('lower="-2.6" upper="2.6"', 'lower="2.6" upper="-2.6"', 1),
                "far": shipped.replace('<origin xyz="0.0 0.0 0.0" rpy="0.0 0 0"/>', '<origin xyz="1e308 0.0 0.0" rpy="0.0 0 0"/>', 1),
                "no_axis": shipped.replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>', 1)}
    assert all(text != shipped for text in variants.values())
    for name, text in variants.items():  # parsed by the C++ parser, whose own lines must not reach the terminal
        (tmp_path / f"{name}.urdf").write_text(text)
    (tmp_path / "dangling").symlink_to(tmp_path / "gone" / "out")  # an --out that names nothing
    twin = tmp_path / "twin" / "scenes" / "paper.toml"
    twin.parent.mkdir(parents=True)
    twin.write_bytes(DEFAULT_SCENE.read_bytes())
    (tmp_path / "twin" / "data").mkdir()
    (tmp_path / "twin" / "data" / "wam_demo.csv").write_bytes(DEMO.read_bytes())
    copied = tmp_path / "copied" / "paper.toml"  # a scene copied elsewhere without its demonstration
    copied.parent.mkdir()
    copied.write_text(DEFAULT_SCENE.read_text())
    locked = tmp_path / "locked.toml"
    locked.write_text(DEFAULT_SCENE.read_text().replace('lock = "tip_pose"', 'lock = "my_tasks:tilted"').replace("../data/wam_demo.csv", str(DEMO)))
    wrong_lock, none_lock = tmp_path / "wrong_lock.toml", tmp_path / "none_lock.toml"  # a factory of another signature; one that returns None
    wrong_lock.write_text(locked.read_text().replace("my_tasks:tilted", "os:getcwd"))
    none_lock.write_text(locked.read_text().replace("my_tasks:tilted", "builtins:print"))
    failing_lock = tmp_path / "failing_lock.toml"  # a function of three arguments that fails on them
    failing_lock.write_text(locked.read_text().replace("my_tasks:tilted", "os.path:join"))
    four = DEFAULT_SCENE.parent / "four_modules.toml"
    four_text = four.read_text().replace("../data/", str(DEMO.parent) + "/")
    assert "viapoints = [2, 3]" in four_text
    repeated, zero = tmp_path / "repeated.toml", tmp_path / "zero.toml"
    last = four_text.rindex("viapoints = [2, 3]")  # [vertical_line]'s, after [midpoint]'s
    repeated.write_text(four_text[:last] + four_text[last:].replace("[2, 3]", "[2, 2]", 1))
    zero.write_text(four_text[:last] + four_text[last:].replace("[2, 3]", "[0, 3]", 1))
    empty_record = tmp_path / "resumable"
    (empty_record / ".checkpoint").mkdir(parents=True)
    (empty_record / ".checkpoint" / "run.json").write_text("{}")
    nested = tmp_path / "nested"  # a run.json nested deeper than Python's recursion
    (nested / ".checkpoint").mkdir(parents=True)
    (nested / ".checkpoint" / "run.json").write_text("[" * 100_000)
    huge = tmp_path / "huge"  # an integer longer than Python reads from text
    (huge / ".checkpoint").mkdir(parents=True)
    (huge / ".checkpoint" / "run.json").write_text("1" * 5000)
    return {"scene": scene, "demo": demo, "urdf": urdf, "empty_record": empty_record, "nested": nested, "huge": huge, "twin": twin, "copied": copied, "locked": locked,
            "wrong_lock": wrong_lock, "none_lock": none_lock, "failing_lock": failing_lock, "repeated": repeated, "zero": zero}


CASES = [
    (["study", "tip", "--scene", "{scene}"], "unknown key(s) ['alfa'] in [rewards]"),
    (["study", "tip", "--scene", "{tmp}/missing.toml"], "scene file not found"),
    (["study", "tip", "--demo", "{demo}"], "line 6: values must be finite"),
    (["study", "tip", "--demo", "{tmp}/missing.csv"], "demonstration file not found"),
    (["study", "tip", "--scene", "{tmp}"], "is a directory; give the path of a file"),
    (["study", "tip", "--demo", "/dev/null"], "demonstration file /dev/null is not a regular file"),
    (["study", "tip", "--urdf", "/dev/zero"], "URDF file /dev/zero is not a regular file"),  # never read: it has no end
    (["study", "tip", "--scene", "{copied}"], "[demonstration] file resolves to"),
    (["study", "tip", "--scene", "{copied}"], "(paths are relative to the scene's folder), which does not exist; fix the path, copy the demonstration there, or give --demo FILE"),
    (["study", "midpoint", "--scene", "{locked}"], "[midpoint] lock: lock 'my_tasks:tilted': cannot import 'tilted' from 'my_tasks'"),
    (["study", "midpoint", "--scene", "{locked}"], "add its folder to PYTHONPATH"),
    (["study", "midpoint", "--scene", "{wrong_lock}"], "lock 'os:getcwd' is not a function of (robot, tip position, tip angles)"),
    (["study", "midpoint", "--scene", "{failing_lock}"], "lock 'os.path:join' failed when called with (robot, tip position, tip angles): TypeError"),
    (["study", "midpoint", "--scene", "{none_lock}"], "lock 'builtins:print' returned a NoneType, not a nullspace.tasks.Task"),
    (["study", "tip", "--rule", "tip+beta=0"], "argument --rule: update rule 'tip+beta=0': beta must be a number in (0, 1000], got 0"),
    (["compare", "--methods", "paper,nope"], "argument --methods: unknown update-rule preset 'nope'"),
    (["study", "generalize", "--viapoints", "1,2,3;4,5"], "--viapoints: point 2"),
    (["study", "tip", "--urdf", "{urdf}"], "cannot load URDF"),
    (["study", "tip", "--urdf", "{tmp}/missing.urdf"], "URDF file not found"),
    (["study", "tip", "--tool-frame", "flange"], "has no frame 'flange'"),
    (["study", "tip", "--tool-frame", "link4"], "it is not the end effector"),
    (["study", "tip", "--resume", "{empty_record}"], "lacks ["),
    (["sweep", "--seeds", "0", "--out", "{scene}"], "is a file, not a directory"),
    (["study", "tip", "--runs", "0"], "argument --runs: expected an integer in [1, 10000], got '0'"),
    (["study", "tip", "--runs", "1180591620717411303424"], "argument --runs: expected an integer in [1, 10000]"),
    (["compare", "--iterations", "100001"], "argument --iterations: expected an integer in [1, 100000]"),
    (["sweep", "--seeds", "0-100000000000"], "--seeds holds at most 10000 values"),
    (["sweep", "--runs", "5,20000"], "--runs must be integers in [1, 10000], at most 10000 of them"),
    (["sweep", "--seeds", "0,0"], "--seeds lists 0 more than once"),  # the same cell twice
    (["sweep", "--seeds", "0-3,2"], "--seeds lists 2 more than once"),
    (["sweep", "--seeds", "5-2"], "--seeds: the range '5-2' is empty; write it low-high, e.g. 2-5"),
    (["sweep", "--iterations", "ten"], "--iterations must be integers in [1, 100000] like 0,1,2 or 0-4"),
    (["sweep", "--scene", "{copied}", "--scene", "{copied}"], "is given more than once"),
    (["compare", "--scene", str(DEFAULT_SCENE), "--scene", "{twin}"], "the same scene and demonstration"),  # a copy of both
    (["compare", "--scene", "{copied}", "--scene", "{tmp}/copied/../copied/paper.toml"], "is given more than once"),
    (["compare", "--methods", "paper,cma,paper"], "method 'paper' is listed more than once"),
    (["probe", "--step", "1e300"], "expected a number in [1e-06, 10] rest lengths, got '1e300'"),
    (["probe", "--step", "1e-300"], "expected a number in [1e-06, 10] rest lengths, got '1e-300'"),
    (["study", "tip", "--tool-frame", ""], "expected the name of a frame of the URDF, got an empty name"),
    (["study", "tip", "--iterations", "ten"], "argument --iterations: expected an integer in [1, 100000]"),
    (["study", "generalize", "--viapoints=1e308,0,0;0,0,0;0,0,0"], "--viapoints: point 1 '1e308,0,0' is farther than ±100 m"),
    (["study", "midpoint", "--point", "abc"], "frame names are an arm's; this robot's body points are parameters s in [0, 3]"),
    (["study", "midpoint", "--point", "9"], "the tracked point (--point, or [midpoint] point) must be an arc parameter strictly inside the body, in (0, 3)"),
    (["study", "midpoint", "--point", "3"], "strictly inside the body"),
    (["study", "vertical_line", "--scene", "{repeated}"], "[vertical_line] viapoints must be distinct indices in 1..3, got [2, 2]"),
    (["study", "vertical_line", "--scene", "{zero}"], "[vertical_line] viapoints must be distinct indices in 1..3, got [0, 3]"),
    (["study", "tip", "--resume", "{tmp}"], "nothing to resume"),
    (["study", "tip", "--resume", "{nested}"], "run.json is not valid JSON (RecursionError"),
    (["study", "tip", "--resume", "{huge}"], "run.json is not valid JSON (ValueError: Exceeds the limit"),
    (["study", "tip", "--resume", "{tmp}", "--out", "{tmp}/o"], "do not also give --out"),
    (["study", "tip", "--resume", "{tmp}", "--seed", "0"], "do not also give --seed"),  # 0 is given, not absent
    (["study", "tip", "--resume", "{tmp}", "--no-rrd"], "do not also give --no-rrd"),  # a recording is kept whole, or absent
    (["study", "tip", "--resume", "{tmp}", "--no-figures"], "do not also give --no-figures"),
    (["study", "tip", "--out", "{scene}"], "is a file, not a directory"),
    (["study", "tip", "--out", "{tmp}/dangling"], "is a symbolic link to {tmp}/gone/out, which does not exist"),
    (["study", "tip", "--out", "/sys/ctxreward"], "cannot write the output directory /sys/ctxreward"),
    (["sweep", "--seeds", "0", "--runs", "1", "--iterations", "1", "--scheduler", "tcp://127.0.0.1:9"], "cannot reach a Dask scheduler"),
    (["sweep", "--seeds", "a,b"], "--seeds must be integers"),
    (["study", "nothing"], "invalid choice"),
    (["probe", "--rollouts", "0"], "argument --rollouts: expected an integer in [1, 1000000], got '0'"),
    (["probe", "--step", "-1"], "argument --step: expected a number in [1e-06, 10] rest lengths, got '-1'"),
    (["probe", "--scene", "{scene}"], "unknown key(s) ['alfa'] in [rewards]"),
    (["probe", "--rollouts", "1", "--restarts", "1", "--out", "{scene}"], "is a file, not a directory"),
    (["compare", "--runs", "1", "--iterations", "1", "--methods", "paper", "--out", "{scene}"], "is a file, not a directory"),
    (["sweep", "--scheduler", "localhost"], "a scheduler's address is [tcp://]host:port"),
    (["study", "tip", "--reward-components", "40", "--runs", "1", "--iterations", "1"], "K^r = 40 reward components"),
    (["study", "tip", "--urdf", "{scene}"], "it is not XML"),  # no line of the C++ parser's before it
    (["study", "tip", "--urdf", "{tmp}/no_links.urdf"], "cannot load URDF {tmp}/no_links.urdf: No link elements found"),
    (["study", "tip", "--urdf", "{tmp}/nan_limit.urdf"], "joint [joint1]: lower value (nan) is not a valid float"),
    (["study", "tip", "--urdf", "{tmp}/continuous.urdf"], "joint(s) ['joint1'] are not one-value joints"),
    (["study", "tip", "--urdf", "{tmp}/fixed.urdf"], "has no movable joint"),
    (["study", "tip", "--urdf", "{tmp}/no_axis.urdf"], "joint joint1 has the axis '0 0 0'; expected a direction"),
    (["study", "tip", "--urdf", "{tmp}/swapped.urdf"], "joint joint1 has limits [2.6, -2.6]; expected finite limits, lower < upper"),
    (["study", "tip", "--urdf", "{tmp}/far.urdf"], "joint1 is offset by [1e+308, 0.0, 0.0] m from its parent"),
    (["study", "tip", "--out", "{tmp}/" + "x" * 300], "File name too long"),
    (["study", "tip", "--demo", "{tmp}/" + "x" * 300], "cannot be read: File name too long"),  # not an OSError's traceback
    (["study", "tip", "--scene", "{tmp}/" + "x" * 300], "cannot be read: File name too long"),
    (["study", "tip", "--urdf", "{tmp}/" + "x" * 300], "cannot be read: File name too long"),
    (["study", "tip", "--resume", "{tmp}/" + "x" * 300], "cannot resume"),
    (["study", "tip", "--demo", "{tmp}"], "is a directory; give the path of a file"),
]


WAITS = {"cannot reach a Dask scheduler"}  # waits out the sweep's 5 s connection timeout: slow, not a unit-level check


@pytest.mark.parametrize("argv, message", [pytest.param(*c, marks=pytest.mark.slow) if c[1] in WAITS else c for c in CASES],
                         ids=[" ".join(c[0][:3]) for c in CASES])
def test_bad_input_exits_2_with_one_line(tmp_path, capfd, argv, message):
    files = bad_files(tmp_path)
    argv = [a.format(tmp=tmp_path, **files) for a in argv]
    message = message.format(tmp=tmp_path) if "{tmp}" in message else message
    argv += ([] if "--out" in argv or "--resume" in argv else ["--out", str(tmp_path / "out")]) + ["--quiet"]
    if argv[0] in ("sweep", "probe"):  # no progress bar to quiet
        argv = argv[:-1]
    try:
        status = main(argv)
    except SystemExit as exit:  # argparse
        status = exit.code
    err = capfd.readouterr().err  # (file descriptor 2: a C++ library's lines too)
    assert status == 2
    assert err.count("\n") == 1 and err.startswith("ctxreward: error: ")
    assert message in err


@pytest.mark.parametrize("bug", [RuntimeError("bug"), ValueError("an internal ValueError is a bug, not bad input")])
def test_a_bug_is_not_reported_as_bad_input(tmp_path, monkeypatch, bug):
    """Only InputError exits 2; anything else keeps its traceback (exit status 1 from Python)."""
    from studies import registry

    def broken(spec, scene):
        raise bug

    monkeypatch.setattr(registry.get("tip"), "build_setup", broken)
    with pytest.raises(type(bug)):
        main(["study", "tip", "--out", str(tmp_path), "--quiet"])


PHYSICAL = [
    ("midpoint", "tip_position = [0.0, 0.0, 0.3]", "tip_position = [0.0, 0.0, 5.0]", "no configuration holds the locked tip_pose"),
    ("tip", "center = [0.38, -0.04, 0.45]\nradius = 0.04", "center = [0.30, 0.0, 0.70]\nradius = 0.5", "encloses the demonstration"),
    ("tip", "time_steps = 200", "time_steps = 3", "time_steps must be at least 50"),
    ("tip", "body_radius = 0.012", "body_radius = 0.012\nmax_stretch = 0.9", "min_stretch < 1 < max_stretch"),
]


@pytest.mark.parametrize("study, old, new, message", PHYSICAL, ids=[c[3] for c in PHYSICAL])
def test_physically_meaningless_scenes_are_refused(tmp_path, capsys, study, old, new, message):
    text = DEFAULT_SCENE.read_text().replace("../data/wam_demo.csv", str(DEMO))
    assert old in text
    scene = tmp_path / "scene.toml"
    scene.write_text(text.replace(old, new))
    assert main(["study", study, "--scene", str(scene), "--out", str(tmp_path / "out"), "--quiet", "--runs", "1", "--iterations", "1"]) == 2
    err = capsys.readouterr().err
    assert message in err and str(scene) in err and err.count("\n") == 1


def test_a_tool_frame_at_the_root_is_refused(tmp_path, capsys):
    """A demonstrator whose tool sits at its root (zero reach) cannot scale the demonstration (it used to divide by zero)."""
    import re

    from kinematics.wam_urdf import URDF_PATH

    urdf = tmp_path / "folded.urdf"
    urdf.write_text(re.sub(r'(<origin[^>]*?)xyz="[^"]*"', r'\1xyz="0 0 0"', URDF_PATH.read_text()))  # every offset, not the axes
    assert main(["study", "tip", "--urdf", str(urdf), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert "at the root (reach 0" in capsys.readouterr().err


def test_every_option_of_every_command_says_what_it_is():
    """`--help` of each command lists every option with a line of help (none left blank)."""
    import argparse

    from studies.cli import build_parser

    def commands(parser: argparse.ArgumentParser):
        yield parser
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in action.choices.values():
                    yield from commands(sub)

    found = 0
    for parser in commands(build_parser()):
        for action in parser._actions:
            if action.option_strings and not isinstance(action, argparse._HelpAction):
                found += 1
                assert action.help, f"{parser.prog} {action.option_strings[0]} has no help text"
    assert found > 60  # study (for each study), compare, probe and sweep options were all looked at


def test_a_broken_plugin_is_one_line_naming_its_entry_point(monkeypatch, capsys):
    """An installed study whose entry point fails to load, or gives a class instead of a Study, is
    named in one line (exit 2), not a traceback from every command."""
    from studies import registry

    class Entry:
        def __init__(self, value, load):
            self.name, self.value, self.dist, self.load = "mine", value, None, load

    def no_module():
        raise ModuleNotFoundError("No module named 'nosuchpkg'")

    def exits():
        raise SystemExit("a plug-in's own sys.exit on import")

    for entry, message in ((Entry("nosuchpkg.study:STUDY", no_module), "cannot be loaded: ModuleNotFoundError"),
                           (Entry("pkg:MyStudy", lambda: type("MyStudy", (), {})), "not a Study instance"),
                           (Entry("quitter:STUDY", exits), "cannot be loaded: SystemExit: a plug-in's own sys.exit")):
        monkeypatch.setattr(registry, "entry_points", lambda group, e=entry: [e])
        registry.studies_by_name.cache_clear()
        try:
            assert main(["study", "--help"]) == 2
        finally:
            registry.studies_by_name.cache_clear()
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"the entry point mine = {entry.value!r}" in err and message in err


def test_a_plugin_that_redeclares_a_built_in_section_is_named(monkeypatch, capsys):
    """A plug-in study whose scene section [refinement] is another class than the tip study's: one
    line naming both studies, for every command that reads a scene."""
    from dataclasses import dataclass

    from studies import registry
    from studies.pipeline.refinement_keys import RefinementKeys
    from studies.study import Study

    @dataclass(frozen=True, kw_only=True)
    class MySection(RefinementKeys):
        pass

    class Mine(Study):
        name, help, sections = "mine", "a plug-in", {"refinement": MySection}

    class Entry:
        name, value, dist = "mine", "mypkg:STUDY", None

        @staticmethod
        def load():
            return Mine()

    monkeypatch.setattr(registry, "entry_points", lambda group: [Entry])
    registry.studies_by_name.cache_clear()
    try:
        assert main(["study", "tip", "--runs", "1", "--iterations", "1", "--quiet", "--no-rrd", "--out", "/nonexistent/x"]) == 2
    finally:
        registry.studies_by_name.cache_clear()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "scene section [refinement] is declared twice, by the 'tip' study" in err and "'mine' study" in err


OUT_OF_RANGE = [
    ("rest_length = 0.1", "rest_length = 1e9", "[robot] rest_length"),
    ("rest_length = 0.1", "rest_length = 1e-300", "[robot] rest_length"),
    ("time_steps = 200", "time_steps = 100000000", "[policy] time_steps"),
    ("initial_exploration = 0.01", "initial_exploration = 1e-300", "[refinement] initial_exploration"),
    ("min_exploration = 0.005", "min_exploration = 1e9", "[refinement] min_exploration"),
    ("best = 10", "best = 1180591620717411303424", "[refinement] best"),  # 2**70: beyond 64 bits
    ("runs = 30", "runs = 1180591620717411303424", "[refinement] runs"),
    ("center = [0.38, -0.04, 0.45]", "center = [1e300, -0.04, 0.45]", "[obstacle] center"),
    ('context = "time"', 'context = ["time"]', "[rewards] context"),
]


@pytest.mark.parametrize("old, new, key", OUT_OF_RANGE, ids=[c[1] for c in OUT_OF_RANGE])
def test_scene_values_out_of_any_sane_range_are_named(tmp_path, capsys, old, new, key):
    """Every numeric key has a range: beyond it a study means nothing or runs out of memory; the
    error names the key, in one line, before anything is written."""
    text = DEFAULT_SCENE.read_text().replace("../data/wam_demo.csv", str(DEMO))
    assert old in text
    scene = tmp_path / "scene.toml"
    scene.write_text(text.replace(old, new, 1))
    out = tmp_path / "out"
    assert main(["study", "tip", "--scene", str(scene), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert key in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("damage", [b"", b"not a zip file", b"PK\x03\x04 truncated"])
def test_a_damaged_cache_entry_is_a_miss_and_is_fitted_again(tmp_path, monkeypatch, damage):
    import numpy as np

    from policy.gmm import GMM, _fit_cache_path

    monkeypatch.setenv("CTXREWARD_CACHE", str(tmp_path))
    rng = np.random.default_rng(0)
    data = np.column_stack([np.linspace(0, 1, 120), np.sin(6 * np.linspace(0, 1, 120)) + 0.05 * rng.normal(size=120)])
    first = GMM.fit(data, 3, n_inputs=1)
    entries = list((tmp_path / "gmm").glob("*.npz"))
    assert len(entries) == 1
    entries[0].write_bytes(damage)
    again = GMM.fit(data, 3, n_inputs=1)  # no traceback: fitted again, and the entry replaced
    np.testing.assert_array_equal(again.means, first.means)
    assert entries[0].stat().st_size > 100


@pytest.mark.parametrize("filled_by, options", [("summary.json", ["--no-rrd", "--no-figures", "--serial-outputs"]),
                                                ("trials.rrd", ["--no-figures"])])  # (in the output helper)
def test_a_full_disk_is_one_line_and_leaves_no_half_written_file(tmp_path, capsys, monkeypatch, filled_by, options):
    import errno

    from kinematics import cache
    from studies.outputs.recording import count_trials

    real_replace = os.replace

    def full(source, target):  # the disk fills up as this file is written
        if str(target).endswith(filled_by):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(target))
        return real_replace(source, target)

    monkeypatch.setattr(cache.os, "replace", full)
    out = tmp_path / "out"
    assert main(["study", "tip", "--runs", "2", "--iterations", "3", "--quiet", "--out", str(out), *options]) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err and filled_by in err and err.count("\n") == 1
    assert not (out / filled_by).exists() and not list(out.glob(f".{filled_by}.*"))  # nothing half-written
    monkeypatch.undo()  # space freed: the resume writes every output
    assert main(["study", "tip", "--resume", str(out), "--quiet"]) == 0
    assert json.loads((out / "summary.json").read_text())["iterations_done"] == 3
    assert filled_by != "trials.rrd" or sum(count_trials(out / "trials.rrd").values()) == 2 * 3


def test_a_disk_full_from_the_start_leaves_nothing_and_no_resume_advice(tmp_path, capsys, monkeypatch):
    """The disk full as the directory is marked: what was made (the parents too) goes again, and the
    advice is to run the command again: there is nothing to resume."""
    import errno

    from studies.runner.outdir import OutputDirectory

    def full(self):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self.path / ".ctxreward"))

    monkeypatch.setattr(OutputDirectory, "_mark", full)
    out = tmp_path / "a" / "b" / "out"
    assert main(["study", "tip", "--runs", "1", "--iterations", "2", "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err and err.endswith("then run the command again\n") and err.count("\n") == 1
    assert not (tmp_path / "a").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_the_command_starts_is_one_line(monkeypatch, capsys, sig):
    """A signal during the command's first imports (about a second) ends it with one line, not a
    traceback (Ctrl-C) or silence (SIGTERM): the entry point handles both before it imports them."""
    import types

    from studies import entry

    class Importing(types.ModuleType):
        def __getattr__(self, name):  # `from studies.cli import main`, while it is being imported
            os.kill(os.getpid(), sig)
            time.sleep(5)  # not reached: the handler raises at once

    monkeypatch.setitem(sys.modules, "studies.cli", Importing("studies.cli"))
    handler = signal.getsignal(signal.SIGTERM)
    try:
        assert entry.main() == 128 + sig
    finally:
        signal.signal(signal.SIGTERM, handler)
    assert capsys.readouterr().err == f"ctxreward: interrupted ({sig.name}) while starting; nothing was done\n"
