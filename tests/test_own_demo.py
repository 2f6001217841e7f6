"""A demonstration of one's own (``ctxreward demo``, ``make_scenes --demo``), and what a new user met on the way:
compare's line, sweep.md's digits, the sweep's and a study's own progress lines (not joblib's), a missing study
section named before the directory."""

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest
from joblib import delayed

from kinematics import WamArm
from kinematics.errors import InputError
from studies import registry
from studies.errors import SceneError
from studies.pipeline.demo import load_demonstration
from studies.pipeline.scene import DEFAULT_SCENE
from studies.pipeline.setup import StudySpec
from studies.runner.run import run_study
from studies.tools import make_demo
from studies.runner.parallel import in_parallel
from studies.tools.sweep import _cell, progress_line

EXAMPLE = Path(make_demo.__file__).resolve().parents[1] / "examples" / "tool_path.csv"


def _shipped_digest() -> str:
    return hashlib.sha256(make_demo.OUTPUT.read_bytes()).hexdigest()


@pytest.mark.parametrize("argv", [["--help"], ["--bogus"], [], ["--points", str(EXAMPLE)], ["--shipped", "--out", "x.csv"]])
def test_make_demo_never_rewrites_the_shipped_file_unless_asked(argv, capsys):
    before = _shipped_digest()
    try:
        status = make_demo.main(argv)
    except SystemExit as exit:  # argparse: --help (0), an unknown argument (2)
        status = exit.code
    assert status == (0 if argv == ["--help"] else 2)
    assert _shipped_digest() == before
    if argv == ["--help"]:
        assert "--points" in capsys.readouterr().out


def test_make_demo_refuses_the_shipped_folder_and_a_used_file(tmp_path):
    parser = make_demo.argparse.ArgumentParser()
    make_demo.add_arguments(parser)
    with pytest.raises(InputError, match="shipped data folder"):
        make_demo.run(parser.parse_args(["--points", str(EXAMPLE), "--out", str(make_demo.SHIPPED_DATA / "mine.csv")]))
    used = tmp_path / "used.csv"
    used.write_text("x")
    with pytest.raises(InputError, match="--overwrite"):
        make_demo.run(parser.parse_args(["--points", str(EXAMPLE), "--out", str(used)]))


def test_points_phases_follow_the_distance_along_them(tmp_path):
    path = tmp_path / "p.csv"
    path.write_text("x,y,z\n0.3,0,0.5\n0.3,0.1,0.5\n0.3,0.4,0.5\n")
    points, phases = make_demo.read_points(path)
    assert points.shape == (3, 3)
    np.testing.assert_allclose(phases, [0.0, 0.25, 1.0])
    toml = tmp_path / "p.toml"
    toml.write_text("points = [[0.3, 0, 0.5], [0.3, 0.4, 0.5]]\nphase = [0, 1]\n")
    with pytest.raises(InputError, match="unknown keys \\['phase'\\]"):
        make_demo.read_points(toml)
    toml.write_text("points = [[0.3, 0, 0.5], [0.3, 0.4, 0.5], [0.3, 0.5, 0.5]]\nphases = [0, 0.7, 0.6]\n")
    with pytest.raises(InputError, match="increasing"):
        make_demo.read_points(toml)


def test_a_point_beyond_the_joint_limits_is_refused_with_the_point_and_the_limit(tmp_path):
    path = tmp_path / "near.csv"
    path.write_text("x,y,z\n0.3,0,0.5\n0.05,0.0,0.2\n")
    parser = make_demo.argparse.ArgumentParser()
    make_demo.add_arguments(parser)
    with pytest.raises(InputError, match=r"cannot reach \(0\.060, 0\.000, 0\.212\) m .* q4 \(joint4\) at its upper limit"):
        make_demo.run(parser.parse_args(["--points", str(path), "--out", str(tmp_path / "demo.csv")]))
    assert not (tmp_path / "demo.csv").exists()


@pytest.mark.slow
def test_own_demonstration_to_a_scene_whose_checks_pass(tmp_path):
    """The quick start's first two commands: the example tool path's demonstration follows it within the
    limits, and its scene (naming that demonstration) passes every check of the suite's scenes."""
    from studies.tools.make_scenes import check_scene, make_scene_for_demo

    parser = make_demo.argparse.ArgumentParser()
    make_demo.add_arguments(parser)
    demo = make_demo.run(parser.parse_args(["--points", str(EXAMPLE), "--out", str(tmp_path / "data" / "mine.csv")]))
    arm = WamArm()
    joints = load_demonstration(demo, arm).joints
    points, _ = make_demo.read_points(EXAMPLE)
    tool = arm.tool_positions(joints)
    assert all(np.linalg.norm(tool - p, axis=1).min() < 5e-3 for p in points)  # (passed between two samples at 50 Hz)
    scene = make_scene_for_demo(demo, tmp_path / "scenes" / "mine.toml")
    assert 'file = "../data/mine.csv"' in scene.read_text()
    midpoint = registry.get("midpoint").load_scene(scene).section("midpoint")
    assert check_scene(scene, 2 if "via-point 2, and" in scene.read_text() else 3, None) == []
    assert tuple(midpoint.viapoints) == (2, 3)


def test_sweep_cells_tell_two_returns_apart():
    assert _cell(207.0018) != _cell(206.6872)
    assert (_cell(207.0018), _cell(0.2296), _cell(5.1e-05), _cell(3)) == ("207.0018", "0.2296", "5.1e-05", "3")


def test_sweep_prints_its_own_progress_lines_only(capsys):
    rows = [{"directory": "a", "error": ""}, {"directory": "b", "error": "ValueError: x"}]
    tasks = [delayed(dict)(row) for row in rows]
    assert in_parallel(tasks, 2, progress_line(2, quiet=False)) == rows
    captured = capsys.readouterr()
    assert captured.out == "sweep: 1/2 a\nsweep: 2/2 b failed\n" and "Parallel" not in captured.err
    assert in_parallel(tasks, 2, progress_line(2, quiet=True)) == rows and capsys.readouterr().out == ""


@pytest.mark.slow
def test_a_study_on_two_jobs_prints_its_own_lines_not_joblibs(tmp_path, capfd):
    from studies.cli import main

    assert main(["study", "tip", "--runs", "3", "--iterations", "2", "--jobs", "2", "--out", str(tmp_path),
                 "--no-rrd", "--no-figures"]) == 0
    captured = capfd.readouterr()
    lines = (captured.out + captured.err).splitlines()
    assert not [line for line in lines if "Parallel(" in line or "Backend" in line or "elapsed" in line]
    assert [line for line in lines if "chunks of runs refined" in line] == [
        "tip: 1/2 chunks of runs refined (runs 0–1)", "tip: 2/2 chunks of runs refined (run 2)"]


def test_compare_names_the_method_and_the_scene_once_each(tmp_path, capsys):
    from studies.tools.compare import run_compare

    run_compare(registry.get("tip"), [StudySpec("tip", DEFAULT_SCENE, None, 0, 2, 3)], tmp_path, ["paper"])
    line = next(line for line in capsys.readouterr().out.splitlines() if "final return" in line)
    assert line.startswith("paper on scene paper: final return ")


def test_a_missing_study_section_is_named_before_a_used_directory(tmp_path):
    scene_text = DEFAULT_SCENE.read_text()
    scene = tmp_path / "scenes" / "no_midpoint.toml"
    scene.parent.mkdir()
    scene.write_text(scene_text[:scene_text.index("[midpoint]")])
    shutil.copy(DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv", tmp_path / "wam_demo.csv")
    scene.write_text(scene.read_text().replace(scene_text.split("file = ")[1].split("\n")[0], '"../wam_demo.csv"'))
    used = tmp_path / "used"
    used.mkdir()
    (used / "notes.txt").write_text("mine")
    with pytest.raises(SceneError, match=r"no \[midpoint\] section"):
        run_study(registry.get("midpoint"), StudySpec("midpoint", scene), used, rrd=False, figures=False, quiet=True)
    assert (used / "notes.txt").read_text() == "mine"
