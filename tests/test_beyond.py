"""Beyond the paper: baselines and ablation, the number of phases from the data, richer contexts."""

import json
from pathlib import Path

import numpy as np
import pytest

from policy import GMM
from studies.runner.run import run_study
from studies import registry
from studies.errors import OptionError
from studies.tools.compare import default_methods, run_compare
from studies.pipeline.scene import DEFAULT_SCENE
from studies.pipeline.setup import StudySpec

TIP = registry.get("tip")


@pytest.mark.slow
def test_compare_runs_every_method_on_the_same_budget(tmp_path):
    spec = StudySpec("tip", runs=3, iterations=24, seed=4)
    table = run_compare(TIP, [spec, spec.with_(scene_path=DEFAULT_SCENE.parent / "suite_a.toml")], tmp_path, quiet=True)
    assert [Path(s["scene"]).name for s in table["scenes"]] == ["paper.toml", "suite_a.toml"]
    assert list(table["scenes"][0]["methods"]) == default_methods() == ["paper", "tip", "tip_locked", "uniform", "cma"]
    for name in ("compare.json", "compare.md", "compare.png"):
        assert (tmp_path / name).stat().st_size > 0
    # each rule's entry is exactly the tip study with that rule, the same seed and budget
    for rule in ("paper", "tip"):
        study = run_study(TIP, spec.with_(rule=rule), tmp_path / rule, rrd=False, figures=False, quiet=True)
        entry = table["scenes"][0]["methods"][rule]
        np.testing.assert_allclose(entry["final_return_mean"], np.mean(study.returns.final), rtol=1e-12)
        assert entry["runs_closer_than_demo"] == study.claims.runs_closer_than_demo
    for scene in table["scenes"]:
        assert scene["study_rule"] == TIP.setup(spec).settings.rule.label == "tip"  # the one the figure draws thick
        cma_curve = scene["curves"]["cma"]
        assert scene["methods"]["cma"]["rollouts_to_cma_final"] == 1 + int(np.flatnonzero(np.array(cma_curve) >= scene["cma_final_return"])[0])
        for method in scene["methods"].values():
            assert method["final_return_mean"] > scene["initial_return"]
    # across the scenes: claims summed; speed against CMA-ES read off the (non-decreasing) curves
    summary, budget = table["summary"], spec.iterations
    assert json.loads((tmp_path / "compare.json").read_text())["summary"] == summary
    assert "## Across the 2 scenes" in (tmp_path / "compare.md").read_text()
    for method in default_methods():
        row = summary[method]
        assert row["runs_closer_than_initial"] == sum(s["methods"][method]["runs_closer_than_initial"] for s in table["scenes"])
        assert row["runs"] == 2 * spec.runs and row["scenes"] == 2
        curves = [np.array(s["curves"][method]) for s in table["scenes"]]
        targets = [s["cma_final_return"] for s in table["scenes"]]
        assert row["scenes_at_most_half_of_cma"] == sum(c[budget // 2 - 1] >= g for c, g in zip(curves, targets))
        used = [np.sum(c < g) + 1 if c[-1] >= g else budget for c, g in zip(curves, targets)]
        assert row["fraction_of_cma_rollouts_summed"] == pytest.approx(sum(used) / (2 * budget), abs=1e-12)


def three_phases(seed=0):
    rng = np.random.default_rng(seed)
    t = np.concatenate([rng.normal(c, 0.05, 300) for c in (0.2, 0.5, 0.8)])
    r = np.concatenate([rng.normal(v, 0.02, 300) for v in (0.1, 0.9, 0.4)])
    return np.column_stack([t, r])


def test_bic_finds_the_number_of_phases():
    gmm, scores = GMM.fit_bic(three_phases(), 1, max_components=6)
    assert gmm.n_components == 3 and np.argmin(scores) == 2
    np.testing.assert_allclose(np.sort(gmm.means[:, 0]), [0.2, 0.5, 0.8], atol=0.02)


def test_dirichlet_process_keeps_the_components_it_needs():
    gmm = GMM.fit_dirichlet(three_phases(), 1, max_components=8)
    assert 3 <= gmm.n_components <= 4
    np.testing.assert_allclose(gmm.priors.sum(), 1.0)
    np.testing.assert_allclose(gmm.regress(np.array([0.2, 0.5, 0.8]))[0][:, 0], [0.1, 0.9, 0.4], atol=0.05)


# Ω^r on the default scene is fitted on [t, r] (200 × 5: time and the four candidates' rewards of the
# demonstration) by EM with these settings (policy/gmm.py, GMM.fit: seed 0, as studies/pipeline/transfer.py's
# extract_rewards calls it); "auto" is K ∈ 1..10 of lowest BIC, "dirichlet" the components of a 10-component
# Dirichlet-process mixture whose weight is above 0.01 (GMM.fit_dirichlet). The fits below are scikit-learn's
# own, made here; the BIC, the selection and the pruning are written again here. (With scikit-learn 1.9 they
# give K = 8 by BIC, BIC(7) and BIC(9) 70 and 17 above BIC(8), and 4 kept components, the nearest dropped one
# at weight 0.006: the numbers the test used to copy, now derived.)
EM = dict(covariance_type="full", init_params="kmeans", reg_covar=1e-6, random_state=0)
MAX_COMPONENTS, MIN_WEIGHT = 10, 0.01


def bic_by_hand(mixture, data):
    """−2 log L + p log N with p = (K − 1) + K·D + K·D(D + 1)/2 (weights, means, full covariances)."""
    from scipy.special import logsumexp
    from scipy.stats import multivariate_normal

    (N, D), K = data.shape, len(mixture.weights_)
    log_density = logsumexp([np.log(w) + multivariate_normal(mu, c).logpdf(data)
                             for w, mu, c in zip(mixture.weights_, mixture.means_, mixture.covariances_, strict=True)], axis=0)
    return -2 * log_density.sum() + ((K - 1) + K * D + K * D * (D + 1) // 2) * np.log(N)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["auto", "dirichlet"])
def test_reward_components_from_the_data_on_the_default_scene(tmp_path, method):
    from sklearn.mixture import BayesianGaussianMixture, GaussianMixture
    from threadpoolctl import threadpool_limits

    spec = StudySpec("tip", runs=2, iterations=3, reward_components=method)
    s = run_study(TIP, spec, tmp_path, rrd=False, figures=False, quiet=True)
    setup = TIP.setup(spec)
    assert setup.scene.rewards.context == "time"
    data = np.column_stack([setup.demo_rewards.t, setup.demo_rewards.rewards])
    assert data.shape == (200, 5)
    with threadpool_limits(1):  # EM on 200 points: threads only cost time (tens of seconds on a busy machine)
        if method == "auto":
            scores = [bic_by_hand(GaussianMixture(k, max_iter=500, tol=1e-8, **EM).fit(data), data) for k in range(1, MAX_COMPONENTS + 1)]
            expected = 1 + int(np.argmin(scores))
        else:
            mixture = BayesianGaussianMixture(n_components=MAX_COMPONENTS, weight_concentration_prior_type="dirichlet_process",
                                              max_iter=1000, **EM).fit(data)
            kept = np.flatnonzero(mixture.weights_ > MIN_WEIGHT)
            expected = len(kept)
    assert s.reward_components == expected == setup.problem.profile.n_components
    assert 1 < expected < MAX_COMPONENTS  # the data chose: neither bound
    if method == "dirichlet":  # the mixture is the kept components, renormalised
        gmm = setup.problem.profile.gmm
        assert np.all(gmm.priors > MIN_WEIGHT) and gmm.priors.sum() == pytest.approx(1.0, abs=1e-12)
        order = kept[np.argsort(mixture.means_[kept, 0])]
        np.testing.assert_allclose(gmm.means, mixture.means_[order], rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(gmm.priors, mixture.weights_[order] / mixture.weights_[order].sum(), rtol=1e-6)
    names = s.candidates
    assert s.reward_profile_max[names.index("viapoint_1")] < 0.05  # still irrelevant


@pytest.mark.slow
def test_study_with_a_two_dimensional_context(tmp_path):
    scene = tmp_path / "context.toml"
    text = DEFAULT_SCENE.read_text().replace('context = "time" ', 'context = "time+obstacle_distance" ')
    scene.write_text(text.replace("../data/wam_demo.csv", str(DEFAULT_SCENE.parent.parent / "data" / "wam_demo.csv")))
    spec = StudySpec("tip", scene_path=scene, runs=3, iterations=20)
    s = run_study(TIP, spec, tmp_path / "out", rrd=False, figures=False, quiet=True)
    assert s.reward_context == "time+obstacle_distance" and s.claims.runs_improved == 3

    setup = TIP.setup(spec)
    problem = setup.problem
    assert problem.profile.gmm.n_inputs == 2
    trials = problem.evaluate(problem.policy.encode()[None])
    # the profile is read at the trial's own (t, distance) contexts, not at the demonstration's
    obstacle = setup.demo_rewards.obstacle
    distance = np.linalg.norm(trials.tracked[0] / setup.scale - obstacle.center, axis=-1) - obstacle.radius
    context = np.column_stack([problem.t, distance])
    expected = np.sum(problem.profile.at(context) * trials.rewards[0])
    np.testing.assert_allclose(trials.returns[0], expected, rtol=1e-12)
    assert not np.isclose(trials.returns[0], problem.profile.weigh(trials.rewards[0]))
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["reward_components"] == 5
    # the context-free ablation weighs every candidate 1 at every context, so its search's return is Σ r
    table = run_compare(TIP, [spec.with_(iterations=4)], tmp_path / "compare", ["uniform"], quiet=True)
    assert list(table["scenes"][0]["methods"]) == ["uniform"]
    from studies.tools.compare import UniformProfile

    uniform = problem.with_profile(UniformProfile(problem.profile))
    np.testing.assert_allclose(uniform.evaluate(problem.policy.encode()[None]).returns, trials.rewards.sum(axis=(1, 2)), rtol=1e-12)


def test_claims_objective_is_zero_penetration_exactly_when_contact_free_and_its_ratio_is_the_claims():
    """On the paper's tip scene, whose transferred policy touches the obstacle: the initial policy
    has penetration > 0 and its worst ratio is max_j d_init,j / min(d_demo,j, d_init,j) ≥ 1; over
    40 perturbed policies, penetration = 0 exactly where ``contact_free`` holds, and a policy meets
    the claims exactly when it is closer than both on every relevant via-point and contact-free."""
    from studies.tools.probe import ClaimsObjective

    setup = TIP.setup(StudySpec("tip", runs=2, iterations=2))
    problem = setup.problem
    objective = ClaimsObjective(setup, "both")
    theta0 = problem.policy.encode()
    ratio, penetration, free, beyond, drift = objective.parts(problem.evaluate(theta0[None]))
    relevant = np.flatnonzero(problem.relevant_viapoints())
    demo = problem.viapoint_distances(setup.demo_tracked)[relevant]
    initial = problem.viapoint_distances(problem.evaluate(theta0[None]).tracked)[0, relevant]
    assert ratio[0] == pytest.approx(np.max(initial / np.minimum(demo, initial)), rel=1e-12) and ratio[0] >= 1
    assert penetration[0] > 0 and not free[0] and drift is None and beyond[0] == 0
    from studies.pipeline.refinement import exploration_units

    thetas = theta0 + 0.03 * exploration_units(problem) * np.random.default_rng(2).normal(size=(40, len(theta0)))
    trials = problem.evaluate(thetas)
    ratio, penetration, free, beyond, _ = objective.parts(trials)
    assert 0 < free.sum() < 40  # both kinds among them
    np.testing.assert_array_equal(penetration == 0, free)
    closest = problem.viapoint_distances(trials.tracked)[:, relevant]
    within = problem.within_limits(trials)
    np.testing.assert_array_equal(beyond == 0, within)
    expected = np.all(closest < demo, axis=1) & np.all(closest < initial, axis=1) & free & within
    np.testing.assert_array_equal(objective.meets(ratio, free, beyond, None), expected)
    with pytest.raises(OptionError, match="--against must be one of"):
        ClaimsObjective(setup, "nearest")


@pytest.mark.slow
def test_probe_finds_a_witness_that_an_independent_check_confirms(tmp_path):
    """The paper's midpoint scene, 2 restarts × 150 rollouts: a restart that says it meets the claims
    holds a Θ that, rolled out again, is contact-free, within the drift bound and closer than the
    initial policy to every relevant via-point; the same seed gives the same policies."""
    from studies.tools.probe import probe, write_probe

    setup = registry.get("midpoint").setup(StudySpec("midpoint", runs=2, iterations=2))
    result = probe(setup, rollouts=150, restarts=2, seed=3)
    assert result.against == "initial" and result.witnesses >= 1
    problem = setup.problem
    relevant = np.flatnonzero(problem.relevant_viapoints())
    initial = problem.viapoint_distances(problem.evaluate(problem.policy.encode()[None]).tracked)[0, relevant]
    for restart in result.restarts:
        trial = problem.evaluate(np.array(restart.theta)[None])
        closest = problem.viapoint_distances(trial.tracked)[0, relevant]
        drift = max(float(np.max(v)) for k, v in trial.drift.items() if k != "refused_steps")
        holds = bool(problem.contact_free(problem.body(trial))[0] and problem.within_limits(trial)[0] and drift <= 1e-6
                     and np.all(closest < initial))
        assert holds == restart.meets_claims
        np.testing.assert_allclose(closest, restart.closest_m, rtol=1e-12)
        assert restart.rollouts == 150 and (restart.first_meeting_rollout is not None) >= restart.meets_claims
    again = probe(setup, rollouts=150, restarts=2, seed=3)
    assert [r.theta for r in again.restarts] == [r.theta for r in result.restarts]
    write_probe(result, tmp_path)
    record = json.loads((tmp_path / "probe.json").read_text())
    assert record["witnesses"] == result.witnesses and "restarts met every claim" in (tmp_path / "probe.md").read_text()


def test_a_method_reaches_its_own_final_return_whatever_the_rounding_of_its_reevaluation():
    """CMA-ES's final, evaluated again, was 3e-14 above the last point of its best-so-far curve: it
    never "reached" its own final (—). A difference of rounding is no difference; a real one is."""
    from studies.tools.compare import rollouts_to_reach

    curve = np.array([190.0, 200.0, 207.39, 207.39])
    assert rollouts_to_reach(curve, 207.39 + 3e-14) == 3
    assert rollouts_to_reach(curve, 207.40) is None and rollouts_to_reach(curve, 199.0) == 2


def test_the_return_probe_maximises_the_learned_return_and_checks_its_best_against_the_claims(tmp_path):
    """The paper's tip scene, whose transferred body touches the obstacle: the probe on the learned
    return ends contact-free (contact ranks below any return) with a higher return than the initial
    policy's, and its verdict on the claims is the independent check's."""
    from studies.tools.probe import probe, write_probe

    setup = TIP.setup(StudySpec("tip", runs=2, iterations=2))
    problem = setup.problem
    initial = problem.evaluate(problem.policy.encode()[None])
    assert not problem.contact_free(problem.body(initial))[0]
    result = probe(setup, rollouts=120, restarts=1, seed=2, objective="return")
    restart = result.restarts[0]
    trial = problem.evaluate(np.array(restart.theta)[None])
    assert restart.contact_free and problem.contact_free(problem.body(trial))[0] and problem.within_limits(trial)[0]
    assert restart.learned_return == pytest.approx(float(trial.returns[0]), rel=1e-12) and restart.learned_return > initial.returns[0]
    relevant = np.flatnonzero(problem.relevant_viapoints())
    target = np.minimum(problem.viapoint_distances(setup.demo_tracked)[relevant], problem.viapoint_distances(initial.tracked)[0, relevant])
    assert restart.meets_claims == bool(np.all(problem.viapoint_distances(trial.tracked)[0, relevant] < target))
    claims = probe(setup, rollouts=120, restarts=1, seed=2)
    assert claims.objective == "claims" and claims.restarts[0].theta != restart.theta  # the aim changed, not only the label
    write_probe(result, tmp_path)
    assert json.loads((tmp_path / "probe.json").read_text())["objective"] == "return"
    assert "maximised the learned return" in (tmp_path / "probe.md").read_text()
