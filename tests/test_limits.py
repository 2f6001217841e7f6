"""The robot's limits (each module's arc length within [robot] min_stretch/max_stretch rest lengths)
hold in every reported motion, and a tip-locked transfer that exists within them is found."""

import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from kinematics import ContinuumRobot
from policy import RewardWeightedEM
from studies.cli import main
from studies.pipeline.scene import DEFAULT_SCENE
from recount import arc_lengths, recount

DEMO = DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv"
LOW_START = Path(__file__).parent / "data" / "low_start" / "low_start.toml"


def test_the_symbolic_arc_length_is_the_arc_of_each_module():
    robot = ContinuumRobot(3, 0.1)
    q = ca.SX.sym("q", robot.n_q)
    lengths = ca.Function("lengths", [q], [robot.symbolic_module_lengths(q)])
    gradient = ca.Function("gradient", [q], [ca.jacobian(robot.symbolic_module_lengths(q), q)])
    rng = np.random.default_rng(3)
    configurations = [robot.straight(), robot.straight() + 1e-7 * rng.normal(size=9),
                      *(robot.straight() + 0.06 * rng.normal(size=(20, 9)))]
    for configuration in configurations:
        expected = arc_lengths(configuration)  # the plain formula of tests/recount.py
        np.testing.assert_allclose(lengths(configuration).full().ravel(), expected, rtol=1e-10)
        np.testing.assert_allclose(robot.module_lengths(configuration), expected, rtol=1e-10)
        assert np.all(np.isfinite(gradient(configuration).full()))  # IPOPT needs it, at the straight pose too
    # a half circle: chord 2r along x, the module leaves its base along e3, so the arc is πr
    r = 0.05
    np.testing.assert_allclose(robot.module_lengths(np.array([2 * r, 0, 1e-15] * 3)), np.pi * r, rtol=1e-9)


def test_feasibility_tiers_rank_before_returns_and_two_tiers_are_the_booleans():
    """Trials told with tiers 0, 1, 2 (the lower the tier, the larger its return): the elites are
    ordered by tier, then by return, and a run's best is of the highest tier it has seen; told as
    booleans, a search goes exactly as one told the tiers 0 and 1."""
    rng = np.random.default_rng(1)
    make = lambda: RewardWeightedEM(np.zeros(3), initial_std=np.ones(3), min_std=0.1 * np.ones(3), n_best=4,  # noqa: E731
                                    runs=2, seeds=3)
    search, as_booleans, as_integers = make(), make(), make()
    seen = np.zeros(2, dtype=int)  # the highest tier told so far, per run
    for _ in range(25):
        thetas = search.ask()
        tiers = rng.integers(0, 3, size=2)
        search.tell(thetas, rng.uniform(0, 1, size=2) + 10.0 * (2 - tiers), feasible=tiers)
        seen = np.maximum(seen, tiers)
        for run in range(2):
            kept_tiers, kept_returns = search.elite_feasible[run, 0], search.elite_returns[run, 0]
            assert list(kept_tiers) == sorted(kept_tiers, reverse=True)
            for tier in set(kept_tiers):
                told = kept_returns[(kept_tiers == tier) & np.isfinite(kept_returns)]  # (empty slots: −inf)
                assert np.all(np.diff(told) <= 0)
        np.testing.assert_array_equal(search.best_feasible, seen)
        flags = rng.random(2) < 0.5
        returns = rng.uniform(0, 1, size=2) + 5.0 * ~flags
        for other, feasible in ((as_booleans, flags), (as_integers, flags.astype(int))):
            other.tell(other.ask(), returns, feasible=feasible)
    np.testing.assert_array_equal(as_booleans.mean, as_integers.mean)
    np.testing.assert_array_equal(as_booleans.best[0], as_integers.best[0])
    with pytest.raises(ValueError, match="non-negative integer tiers"):
        search.tell(search.ask(), np.ones(2), feasible=np.array([-1, 1]))


def test_an_infeasible_trial_never_outranks_a_feasible_one():
    rng = np.random.default_rng(0)
    search = RewardWeightedEM(np.zeros(4), initial_std=np.ones(4), min_std=0.1 * np.ones(4), n_best=3, runs=2, seeds=1)
    search.tell(np.zeros((2, 4)), np.array([1.0, 1.0]))  # the initial policy, feasible
    for _ in range(30):
        thetas = search.ask()
        returns = rng.uniform(0.5, 2.0, size=2)
        feasible = thetas[:, 0] < 0  # half of the trials, whatever their return
        best_before = search.best[1].copy()
        search.tell(thetas, returns + 10 * ~feasible, feasible=feasible)  # infeasible trials get the larger returns
        for run in range(2):
            elites = search.elite_feasible[run, 0]
            returns_in = search.elite_returns[run, 0]
            # feasible first; an infeasible elite only where fewer than M feasible trials are known
            assert list(elites) == sorted(elites, reverse=True)
            assert np.all(np.diff(returns_in[elites.astype(bool)]) <= 0)
        assert np.all(search.best_feasible)
        assert np.all(search.best[1] >= best_before) and np.all(search.best[1] < 10)  # never an infeasible best
    with pytest.raises(ValueError, match=r"feasible must be \(2,\) booleans"):
        search.tell(np.zeros((2, 4)), np.ones(2), feasible=np.ones(3, dtype=bool))


def tight_scene(tmp_path: Path) -> Path:
    """The paper's scene with limits just around the transferred tip motion's (0.67–0.98 rest lengths)."""
    text = DEFAULT_SCENE.read_text().replace("../data/wam_demo.csv", str(DEMO))
    scene = tmp_path / "tight.toml"
    scene.write_text(text.replace("body_radius = 0.012", "body_radius = 0.012\nmin_stretch = 0.62\nmax_stretch = 1.05"))
    return scene


@pytest.mark.slow
@pytest.mark.parametrize("study, seed", [("tip", 41), ("midpoint", 5)])
def test_the_refinement_keeps_every_final_motion_within_the_limits(tmp_path, study, seed):
    scene = tight_scene(tmp_path) if study == "tip" else DEFAULT_SCENE
    counts = {}
    for limits in ("true", "false"):
        out = tmp_path / limits
        preset = "tip" if study == "tip" else "tip_locked"
        assert main(["study", study, "--scene", str(scene), "--seed", str(seed), "--runs", "4", "--iterations", "40",
                     "--rule", f"{preset}+limits={limits}", "--no-rrd", "--no-figures", "--quiet", "--out", str(out)]) == 0
        summary = json.loads((out / "summary.json").read_text())
        counted = recount(out)  # from results.npz with plain numpy
        assert counted["runs_within_limits"] == summary["claims"]["runs_within_limits"]
        assert counted == {k: summary["claims"][k] for k in counted}
        low, high = summary["module_stretch"]["limits"]
        final = np.array(summary["module_stretch"]["final"])
        assert list((final[:, 0] >= low) & (final[:, 1] <= high)) == summary["module_stretch"]["final_within_limits"]
        counts[limits] = counted
    assert counts["true"]["runs_within_limits"] == 4
    if study == "tip":  # the same search ignoring the limits leaves them: the check above is not vacuous
        assert counts["false"]["runs_within_limits"] < 4


@pytest.mark.slow
def test_a_low_start_is_transferred_within_the_limits_and_meets_the_claims(tmp_path):
    assert main(["study", "midpoint", "--scene", str(LOW_START), "--runs", "10", "--no-rrd", "--no-figures", "--quiet", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    counted = recount(tmp_path)
    assert counted == {k: summary["claims"][k] for k in counted}
    assert counted["runs_within_limits"] == 10 and counted["runs_contact_free"] == 10
    assert counted["runs_closer_than_initial"] >= 9
    assert summary["tip_drift"]["position_m"] <= 1e-6 and summary["tip_drift"]["axis_rad"] <= 1e-6
    low, high = summary["module_stretch"]["limits"]
    start = np.array(summary["module_stretch"]["initial"][0])
    assert low <= start[0] and start[1] <= high


@pytest.mark.slow
def test_a_tracked_point_anywhere_on_the_body_runs_or_is_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "s155"
    assert main(["study", "midpoint", "--point", "1.55", "--runs", "2", "--iterations", "4", "--no-rrd", "--no-figures", "--quiet", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["tracked_point"] == 1.55 and summary["claims"]["runs_within_limits"] == 2
    for point, message in (("1e-300", "too close to the base"), ("0.3", "out of reach")):
        refused = tmp_path / f"refused_{point}"
        assert main(["study", "midpoint", "--point", point, "--runs", "1", "--iterations", "1", "--quiet", "--out", str(refused)]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1
        assert not refused.exists()  # nothing written: the directory it would have made is not there
    existing = tmp_path / "existing"
    existing.mkdir()
    assert main(["study", "midpoint", "--point", "1e-300", "--quiet", "--out", str(existing)]) == 2
    assert list(existing.iterdir()) == []  # an empty directory stays empty
