"""The tools on arm scenes: the scene generator's --urdf, compare and probe."""

import argparse
import shutil
from dataclasses import replace
import tomllib
from pathlib import Path

import numpy as np
import pytest

from studies import registry
from studies.builtin.tip import STUDY as TIP
from studies.pipeline.scene import DEFAULT_SCENE, PACKAGE_DIR, SHIPPED_URDFS
from studies.pipeline.setup import StudySpec
from studies.tools.make_scenes import (ArmTarget, Recipe, arm_from_arguments, arm_scene_text, check_scene, for_arm,
                                       random_recipe)

PANDA = ArmTarget("panda", "panda_hand", (0.45, 0.0, 0.35), (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
                  (("panda_finger_joint1", 0.02),), 0.04)
# The paper's scene as a recipe (its via-points, and the shipped demonstration copied in as its CSV).
PAPER = Recipe("paper_like", (-0.10, -0.30, 0.95), ((0.38, -0.05, 0.72), (0.30, 0.21, 0.65)), ((0, 0, 1), (0, 0, 1)),
               (0.25, -0.25, 0.60), (0.15, 0.30, 0.55), (0.37, 0.68), contact_at=2, radius=0.04)
PAPER_OBSTACLE = ((0.38, -0.04, 0.45), 0.04)


def _written(root: Path, recipe: Recipe) -> Path:
    """The arm scene text of ``recipe`` in root/scenes, the shipped demonstration as its CSV in root/data."""
    (root / "scenes").mkdir(parents=True)
    (root / "data").mkdir()
    shutil.copy(PACKAGE_DIR / "data" / "wam_demo.csv", root / "data" / f"{recipe.name}.csv")
    path = root / "scenes" / f"{recipe.name}.toml"
    path.write_text(arm_scene_text(recipe, PAPER_OBSTACLE, path.parent))
    return path


def test_an_arm_scene_of_the_generator_loads_and_its_tip_study_builds(tmp_path):
    """The written [robot] section is the arm's (shipped name, tip frame, locked finger, start,
    placement) and the tip study's setup builds on it: the transfer within the joint limits, the
    scaled demonstration's centroid at the placement."""
    recipe = for_arm(PAPER, PANDA)
    assert recipe.name == "paper_like_panda"
    path = _written(tmp_path, recipe)
    robot = tomllib.loads(path.read_text())["robot"]
    assert robot == {"urdf": "panda", "tip_frame": "panda_hand", "locked": {"panda_finger_joint1": 0.02},
                     "start": list(PANDA.start), "placement": [0.45, 0.0, 0.35], "body_radius": 0.04}
    assert "[midpoint]" not in path.read_text()
    setup = TIP.setup(StudySpec("tip", scene_path=path, runs=2, iterations=2))
    robot_model = setup.problem.robot
    assert robot_model.n_q == 7 and robot_model.segment_name == "link"
    np.testing.assert_allclose(setup.demo_tracked.mean(axis=0), PANDA.placement, atol=1e-12)
    initial = setup.problem.evaluate(setup.problem.policy.encode()[None])
    assert setup.problem.within_limits(initial)[0]


def test_an_arm_from_a_urdf_path_is_written_relative_to_the_scene(tmp_path):
    """A URDF that is not shipped: the scene names it by its path from the scene's folder, which loads."""
    urdf = tmp_path / "robots" / "my_arm.urdf"
    urdf.parent.mkdir()
    shutil.copy(SHIPPED_URDFS / "panda.urdf", urdf)
    arm = ArmTarget(str(urdf), "panda_hand", PANDA.placement, PANDA.start, PANDA.locked)
    assert not arm.shipped and arm.label == "my_arm"
    path = _written(tmp_path / "out", for_arm(PAPER, arm))
    assert tomllib.loads(path.read_text())["robot"]["urdf"] == "../../robots/my_arm.urdf"
    assert TIP.load_scene(path).robot.urdf == urdf.resolve()


def test_arm_recipes_draw_what_the_continuum_recipes_draw():
    """For one seed the arm's random recipes are the continuum's (the same demonstrations), renamed;
    a four-module recipe's suffix is dropped."""
    continuum = random_recipe("random_3_1", np.random.default_rng(3))
    arm = for_arm(random_recipe("random_3_1", np.random.default_rng(3)), PANDA)
    assert (arm.relevant, arm.irrelevant, arm.phases, arm.radius) == (continuum.relevant, continuum.irrelevant, continuum.phases,
                                                                      continuum.radius)
    assert arm.name == continuum.name.removesuffix("_four_modules") + "_panda" and arm.arm == PANDA and continuum.arm is None
    assert for_arm(replace(PAPER, name="x_four_modules", modules=4), PANDA).name == "x_panda"


def _arguments(**given) -> argparse.Namespace:
    keys = {"urdf": None, "tip_frame": None, "placement": None, "start": None, "locked": None, "body_radius": None}
    return argparse.Namespace(**{**keys, **given})


def test_the_generator_reads_an_arm_from_its_flags_and_refuses_half_of_one():
    arm = arm_from_arguments(_arguments(urdf="panda", tip_frame="panda_hand", placement="0.45,0,0.35",
                                        start="0,-0.785,0,-2.356,0,1.571,0.785", locked=["panda_finger_joint1=0.02"]))
    assert arm == PANDA
    assert arm_from_arguments(_arguments()) is None
    with pytest.raises(ValueError, match="describe an arm: give --urdf too"):
        arm_from_arguments(_arguments(tip_frame="tool0"))
    with pytest.raises(ValueError, match="--urdf needs --tip-frame FRAME and --placement"):
        arm_from_arguments(_arguments(urdf="ur5", tip_frame="tool0"))
    with pytest.raises(ValueError, match="--placement must be 3 comma-separated finite numbers"):
        arm_from_arguments(_arguments(urdf="ur5", tip_frame="tool0", placement="0.4,0.1"))
    with pytest.raises(ValueError, match="--locked must be JOINT=VALUE"):
        arm_from_arguments(_arguments(urdf="panda", tip_frame="panda_hand", placement="0.4,0,0.3", locked=["panda_finger_joint1"]))


def test_ur5_generalize_has_the_papers_displaced_sets():
    study = registry.get("generalize")
    ur5 = PACKAGE_DIR / "scenes" / "ur5.toml"
    parts = study.parts(StudySpec("generalize", scene_path=ur5), study.load_scene(ur5))
    paper = study.parts(StudySpec("generalize"), study.load_scene(DEFAULT_SCENE))
    assert list(parts) == ["set_1", "set_2", "set_3"]
    assert [p.options.viapoints for p in parts.values()] == [p.options.viapoints for p in paper.values()]


@pytest.mark.slow
def test_random_arm_scenes_pass_the_generators_checks(tmp_path):
    """Seed 1 for the Panda: its first recipe fails (as the continuum's: the demonstration passes
    via-point 3 at 1.5 cm), the second is written, passes the checks again, and its via-points and
    demonstration are the continuum's random_1_2."""
    from studies.tools.make_scenes import make_random_scenes

    made = make_random_scenes(tmp_path, count=1, seed=1, arm=PANDA)
    assert [p.name for p in made] == ["random_1_2_panda.toml"]
    assert sorted(p.name for p in (tmp_path / "data").iterdir()) == ["random_1_2_panda.csv"]
    assert check_scene(made[0], 2, None) == [] or check_scene(made[0], 3, None) == []
    scene = TIP.load_scene(made[0])
    rng = np.random.default_rng(1)
    random_recipe("random_1_1", rng)
    assert scene.rewards.viapoints == tuple(tuple(round(v, 4) for v in p) for p in
                                            (lambda r: (r.irrelevant, *r.relevant))(random_recipe("random_1_2", rng)))


@pytest.mark.slow
def test_compare_runs_on_an_arm_scene(tmp_path):
    from studies.tools.compare import run_compare

    spec = StudySpec("tip", scene_path=PACKAGE_DIR / "scenes" / "panda.toml", runs=2, iterations=12)
    table = run_compare(TIP, [spec], tmp_path, ["paper", "cma"], quiet=True)
    rows = table["scenes"][0]["methods"]
    for method in ("paper", "cma"):
        assert 0 <= rows[method]["runs_closer_than_demo"] <= 2 and rows[method]["runs_within_limits"] == 2
    assert (tmp_path / "compare.md").read_text().count("| paper |") == 1 and (tmp_path / "compare.png").exists()


@pytest.mark.slow
def test_probe_witnesses_on_an_arm_scene_are_contact_free_and_within_the_joint_limits(tmp_path):
    """UR5, 2 restarts × 60 rollouts: each restart's verdict is recomputed from its Θ independently:
    closer than the demonstration and the initial policy, no body point in the obstacle, every joint
    within its URDF limits at every step (the robot's own check on q)."""
    from studies.tools.probe import probe, write_probe

    setup = TIP.setup(StudySpec("tip", scene_path=PACKAGE_DIR / "scenes" / "ur5.toml", runs=2, iterations=2))
    result = probe(setup, rollouts=60, restarts=2, seed=1)
    problem = setup.problem
    relevant = np.flatnonzero(problem.relevant_viapoints())
    demo = problem.viapoint_distances(setup.demo_tracked)[relevant]
    initial = problem.viapoint_distances(problem.evaluate(problem.policy.encode()[None]).tracked)[0, relevant]
    obstacle = problem.obstacles[0]
    assert result.witnesses >= 1
    for restart in result.restarts:
        trial = problem.evaluate(np.array(restart.theta)[None])
        closest = problem.viapoint_distances(trial.tracked)[0, relevant]
        body = problem.robot.body_points(trial.q[0], 4)  # (N, P, 3)
        free = bool(np.all(np.linalg.norm(body - obstacle.center, axis=-1) > obstacle.radius + obstacle.body_radius))
        within = bool(np.all(problem.robot.within_limits(trial.q[0])))
        assert restart.within_limits == within and restart.contact_free == free
        assert restart.meets_claims == (free and within and bool(np.all(closest < np.minimum(demo, initial))))
    write_probe(result, tmp_path)
    assert "within limits" in (tmp_path / "probe.md").read_text()


def test_a_held_out_recipe_an_arm_cannot_take_is_rejected_in_one_line(tmp_path, monkeypatch, capsys):
    """The held-out recipes were drawn for the continuum robot: on an arm one may fail a check (the
    UR5's held_out_j: its transferred path passes via-point 2 at 2.9 mm, no room to get closer),
    which is said in one line, leaving no file, and the others are still made."""
    import studies.tools.make_scenes as make_scenes

    def failing(recipe, root):
        (root / "scenes").mkdir(parents=True, exist_ok=True)
        (root / "scenes" / f"{recipe.name}.toml").write_text("half made")
        raise RuntimeError(f"{recipe.name}: tip: the transferred path passes viapoint_2 at 2.9 mm")

    monkeypatch.setattr(make_scenes, "make_scene", failing)
    assert make_scenes.make_or_reject(for_arm(make_scenes.HELD_OUT[2], PANDA), tmp_path) is None
    assert capsys.readouterr().out.startswith("rejected held_out_j_panda: ")
    assert list((tmp_path / "scenes").iterdir()) == []


@pytest.mark.slow
def test_an_arm_scene_of_the_generator_gets_a_midpoint_study_that_holds_the_hand(tmp_path):
    """The paper-like recipe on the Panda: the generator's [midpoint] tracks the first point with 70 %
    of the chain's length (s = 3.5, between elbow and wrist), holds the hand's position, centres
    the scaled path in that point's hand-held workspace; its obstacle touches the transferred
    body around the passage of via-point 3 (the generator's checks), and the transferred policy
    holds the hand (Pinocchio) within the joint limits."""
    import pinocchio as pin

    from studies.builtin.midpoint import STUDY as MIDPOINT
    from studies.tools.make_scenes import add_arm_midpoint, check_study

    recipe = replace(for_arm(PAPER, PANDA), midpoint_contact_at=3)
    path = _written(tmp_path, recipe)
    assert add_arm_midpoint(recipe, path, PAPER_OBSTACLE)
    midpoint = tomllib.loads(path.read_text())["midpoint"]
    assert midpoint["point"] == 3.5 and midpoint["lock"] == "tip_position" and midpoint["viapoints"] == [2, 3]
    assert check_study(MIDPOINT, path, 3) == []
    setup = MIDPOINT.setup(StudySpec("midpoint", scene_path=path, runs=2, iterations=2))
    np.testing.assert_allclose(setup.demo_tracked.mean(axis=0), midpoint["placement"], atol=1e-12)
    np.testing.assert_allclose(setup.scale, midpoint["scale"])
    problem = setup.problem
    q = problem.evaluate(problem.policy.encode()[None]).q[0]
    assert problem.robot.within_limits(q).all()
    model = pin.buildModelFromUrdf(str(SHIPPED_URDFS / "panda.urdf"))
    data, hand = model.createData(), model.getFrameId("panda_hand")
    pin.framesForwardKinematics(model, data, np.r_[PANDA.start, 0.02, 0.02])
    held = data.oMf[hand].translation.copy()
    for step in q[::10]:
        pin.framesForwardKinematics(model, data, np.r_[step, 0.02, 0.02])
        assert np.linalg.norm(data.oMf[hand].translation - held) <= 1e-6
