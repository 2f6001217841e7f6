"""The scene suite: every scene passes the checks it was made with, and the default update rule
holds the paper's claims on suite scenes other than the shipped one."""

from pathlib import Path

import numpy as np
import pytest

from kinematics import WamArm
from studies.runner.run import run_study
from generated import assert_is_generator_output
from recount import recount
from studies import registry
from studies.pipeline.demo import load_demonstration
from studies.tools.make_scenes import RECIPES, check_scene, waypoints
from studies.pipeline.rule import PRESETS
from studies.pipeline.scene import suite_scenes
from studies.pipeline.setup import StudySpec

pytestmark = pytest.mark.slow  # every scene's checks build its studies and roll them out; most tests here run whole studies

RECIPE = {recipe.name: recipe for recipe in RECIPES}


def test_the_suite_is_every_recipe():
    assert [path.stem for path in suite_scenes()] == sorted(RECIPE)
    assert {RECIPE[name].contact_at for name in RECIPE} == {2, 3}  # contact overlaps each relevant via-point in turn
    assert any(recipe.modules == 4 for recipe in RECIPES)


@pytest.mark.parametrize("path", suite_scenes(), ids=lambda p: p.stem)
def test_suite_scene_passes_its_checks(path):
    recipe = RECIPE[path.stem]
    assert check_scene(path, recipe.contact_at, recipe.midpoint_contact_at) == []


def test_suite_demonstration_is_the_generator_output():
    recipe = RECIPES[2]
    arm = WamArm()
    shipped = load_demonstration(registry.load_scene(suite_scenes()[2]).demonstration.file, arm)
    assert_is_generator_output(arm, shipped, waypoints(recipe), np.array([0.0, *recipe.phases, 1.0]))


@pytest.mark.parametrize("name, seed", [("suite_a", 3), ("suite_b", 7), ("suite_d", 13), ("suite_e", 5), ("suite_f_four_modules", 19)])
def test_default_rule_holds_the_tip_claims_on_suite_scenes(tmp_path, name, seed):
    path = next(p for p in suite_scenes() if p.stem == name)
    s = run_study(registry.get("tip"), StudySpec("tip", scene_path=path, seed=seed), tmp_path, rrd=False, figures=False, quiet=True, jobs=2)
    assert s.update_rule == PRESETS["tip"].settings()  # the tip studies' default
    c = s.claims
    assert c.relevant_viapoints == ["viapoint_2", "viapoint_3"] and c.initial_contact_steps > 0
    counted = recount(tmp_path)  # from results.npz with plain numpy, not the project's counting
    assert counted == {key: getattr(c, key) for key in counted}
    assert counted["runs_closer_than_demo"] >= 27 and counted["runs_closer_than_initial"] >= 27 and counted["runs_contact_free"] == 30
    assert counted["runs_within_limits"] == 30


def test_nullspace_exploration_keeps_the_pass_that_isotropic_noise_gives_up(tmp_path):
    """tests/data/random_14_21.toml, a random scene (not in the suite) whose obstacle touches the
    transferred body while its tip passes via-point 3: with isotropic noise (``tip`` with γ = 1) the runs escape the contact by passing
    via-point 3 farther (13–15 mm against the initial 13.5 and the demonstration's 9.9: none of 30
    closer than the demonstration); the default, exploring the tip's nullspace, keeps the pass."""
    scene = Path(__file__).parent / "data" / "random_14_21.toml"
    tip = registry.get("tip")
    wide = run_study(tip, StudySpec("tip", scene_path=scene, seed=2), tmp_path / "wide", rrd=False, figures=False, quiet=True, jobs=2)
    assert wide.update_rule["nullspace_exploration"] == PRESETS["tip"].exploration.nullspace > 1
    c = wide.claims
    assert c.runs_closer_than_demo >= 27 and c.runs_closer_than_initial >= 27 and c.runs_contact_free == 30
    plain = run_study(tip, StudySpec("tip", scene_path=scene, seed=2, rule="tip+nullspace_exploration=1"), tmp_path / "plain", rrd=False, figures=False,
                    quiet=True, jobs=2)
    assert plain.claims.runs_contact_free == 30 and plain.claims.runs_closer_than_demo < 10


def test_the_four_module_example_scene_passes_the_midpoint_checks():
    """studies/scenes/four_modules.toml (an example, not in the suite): its midpoint obstacle is
    placed like the suite's, so the generator's checks of the midpoint study pass on it."""
    from studies.tools.make_scenes import check_study
    from studies.builtin.midpoint import STUDY as MIDPOINT
    from studies.pipeline.scene import DEFAULT_SCENE

    assert check_study(MIDPOINT, DEFAULT_SCENE.parent / "four_modules.toml", contact_at=2) == []


def test_the_room_check_rejects_a_transfer_already_on_a_viapoint(tmp_path):
    """A scene whose via-point 2 lies on the transferred midpoint path leaves "closer than the
    initial policy" no room: the generator's check must say so (an earlier suite_c was such a scene)."""
    from studies.tools.make_scenes import _transferred, check_study
    from studies.builtin.midpoint import STUDY as MIDPOINT

    source = suite_scenes()[0]
    setup, evaluation = _transferred(MIDPOINT, source)
    vp2 = next(v for v in setup.problem.viapoints if v.name == "viapoint_2")
    step = int(np.argmin(np.linalg.norm(evaluation.tracked[0] - vp2.point, axis=1)))
    on_path = evaluation.tracked[0, step] / setup.scale  # demonstration coordinates
    text = source.read_text().replace('file = "../data/', f'file = "{source.parent.parent / "data"}/')
    lines = text.splitlines()
    row = next(i for i, line in enumerate(lines) if line.strip().endswith("# 2"))
    lines[row] = "    [" + ", ".join(f"{x:.6f}" for x in on_path) + "],   # 2"
    scene = tmp_path / "on_path.toml"
    scene.write_text("\n".join(lines) + "\n")
    problems = check_study(MIDPOINT, scene, contact_at=2)
    assert any("viapoint_2" in p and "no room" in p for p in problems), problems
    assert not any("no room" in p for p in check_study(MIDPOINT, source, contact_at=2))


@pytest.mark.parametrize("name, seed", [("suite_a", 4), ("suite_b", 8), ("suite_c", 9), ("suite_f_four_modules", 21)])  # seeds chosen before running
def test_default_rule_holds_the_midpoint_claims_on_suite_scenes(tmp_path, name, seed):
    path = next(p for p in suite_scenes() if p.stem == name)
    s = run_study(registry.get("midpoint"), StudySpec("midpoint", scene_path=path, seed=seed), tmp_path, rrd=False, figures=False, quiet=True,
                                     jobs=1)
    c = s.claims
    assert c.initial_contact_steps > 0
    counted = recount(tmp_path)  # from results.npz with plain numpy, not the project's counting
    assert counted == {key: getattr(c, key) for key in counted}
    assert counted["runs_closer_than_initial"] >= 18 and counted["runs_contact_free"] == 20 and counted["runs_within_limits"] == 20
    assert s.tip_drift["position_m"] <= 1e-6 and s.tip_drift["axis_rad"] <= 1e-6


def test_the_pass_guard_holds_a_miss_of_the_tip_locked_default_without_it(tmp_path):
    """`suite_f_four_modules` at seed 31 is a miss of ``tip_locked`` without the pass guard and the
    wider redundant exploration (17 of 20 closer than the initial policy; its misses pass a
    via-point a little farther while both via-point terms grow). The default holds it."""
    path = next(p for p in suite_scenes() if p.stem == "suite_f_four_modules")
    counts = {}
    without = "tip_locked+pass_guard=0+nullspace_exploration=1"
    for rule in (without, "tip_locked"):
        s = run_study(registry.get("midpoint"), StudySpec("midpoint", scene_path=path, seed=31, rule=rule), tmp_path / rule.replace('+', '_'), rrd=False, figures=False,
                                         quiet=True, jobs=1)
        assert s.claims.runs_contact_free == 20 and s.update_rule["name"] == "tip_locked"
        counts[rule] = s.claims.runs_closer_than_initial
    assert counts[without] < 18 <= counts["tip_locked"]


def test_held_out_scenes_are_made_elsewhere_and_pass_the_same_checks(tmp_path):
    from studies.tools.make_scenes import HELD_OUT, make_scene

    recipe = HELD_OUT[0]
    path = make_scene(recipe, tmp_path)
    assert path == tmp_path / "scenes" / f"{recipe.name}.toml" and (tmp_path / "data" / f"{recipe.name}.csv").exists()
    assert check_scene(path, recipe.contact_at, recipe.midpoint_contact_at) == []
    assert recipe.name not in [p.stem for p in suite_scenes()]  # not shipped


def test_random_scenes_keep_only_recipes_that_pass_the_checks(tmp_path):
    """Seed 1's first recipe fails a check (its demonstration passes a via-point at 1.5 cm) and
    leaves no file behind; the second passes and is written."""
    from studies.tools.make_scenes import make_random_scenes

    made = make_random_scenes(tmp_path, count=1, seed=1)
    assert [p.name for p in made] == ["random_1_2.toml"]
    assert sorted(p.name for p in (tmp_path / "scenes").iterdir()) == ["random_1_2.toml"]
    assert sorted(p.name for p in (tmp_path / "data").iterdir()) == ["random_1_2.csv"]
    recipe_text = made[0].read_text()
    assert "viapoints" in recipe_text and "[midpoint]" in recipe_text


def test_a_random_recipe_that_a_study_refuses_is_rejected_too(tmp_path, monkeypatch):
    """A recipe whose scene a study refuses raises an InputError while it is made (as `--seed 5`'s
    second recipe did: its midpoint transfer needs modules shorter than the robot allows, and the
    generator stopped with a traceback): it is rejected, its files removed, and the next one tried.
    (Making a scene for real is the test above's; here the second recipe's files are written plainly.)"""
    import studies.tools.make_scenes as make_scenes
    from studies.errors import SceneError

    calls = []

    def refused_first(recipe, root):
        calls.append(recipe.name)
        (root / "scenes").mkdir(parents=True, exist_ok=True)
        (root / "scenes" / f"{recipe.name}.toml").write_text("half made" if len(calls) == 1 else "made")
        if len(calls) == 1:
            raise SceneError(f"scene {recipe.name}: needs module lengths of 0.19–1.7× the rest length")
        return root / "scenes" / f"{recipe.name}.toml"

    monkeypatch.setattr(make_scenes, "make_scene", refused_first)
    made = make_scenes.make_random_scenes(tmp_path, count=1, seed=1, attempts=3)
    assert calls == ["random_1_1", "random_1_2"] and [p.name for p in made] == ["random_1_2.toml"]
    assert sorted(p.name for p in (tmp_path / "scenes").iterdir()) == ["random_1_2.toml"]  # the refused one's file removed


def test_random_scenes_are_never_written_into_the_shipped_suite():
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-m", "studies.tools.make_scenes", "--random", "1"], capture_output=True, text=True)
    assert result.returncode == 2 and "--random N needs --held-out DIR" in result.stderr
    result = subprocess.run([sys.executable, "-m", "studies.tools.make_scenes", "--random", "-1", "--held-out", "unused"],
                            capture_output=True, text=True)
    assert result.returncode == 2 and "positive number of scenes" in result.stderr
