"""GMM/GMR (eqs. 1-2), reward candidates and profile (eq. 4), encoding of Θ and eq. 3."""

import sys

from dataclasses import replace

import numpy as np
import pytest

from policy import GMM, GMMPolicy, ObstacleReward, RewardProfile, RewardWeightedEM, SearchOptions, ViaPointReward, evaluate_rewards


def random_spd(rng, D):
    A = rng.normal(size=(D, D))
    return A @ A.T + D * np.eye(D) * 0.1


def test_gmr_of_one_gaussian_is_the_closed_form_conditional():
    rng = np.random.default_rng(0)
    mean, cov = rng.normal(size=3), random_spd(rng, 3)
    gmm = GMM(np.ones(1), mean[None], cov[None], n_inputs=1)
    x = rng.normal(size=(5, 1))
    mu, sigma = gmm.regress(x)
    expected_mu = mean[1:] + (x - mean[0]) * cov[1:, 0] / cov[0, 0]
    expected_sigma = cov[1:, 1:] - np.outer(cov[1:, 0], cov[0, 1:]) / cov[0, 0]
    np.testing.assert_allclose(mu, expected_mu, atol=1e-12)
    np.testing.assert_allclose(sigma, np.broadcast_to(expected_sigma, (5, 2, 2)), atol=1e-12)


def direct_gmr(priors, means, covs, x, I):
    """Eq. 2 written as a loop over query points and components."""
    out_mu, out_cov = [], []
    for xq in x:
        weights = []
        for p, m, S in zip(priors, means, covs):
            d = xq - m[:I]
            Sii = S[:I, :I]
            weights.append(p * np.exp(-0.5 * d @ np.linalg.solve(Sii, d)) / np.sqrt(np.linalg.det(2 * np.pi * Sii)))
        h = np.array(weights) / np.sum(weights)
        mu = sum(hi * (m[I:] + S[I:, :I] @ np.linalg.solve(S[:I, :I], xq - m[:I])) for hi, m, S in zip(h, means, covs))
        cov = sum(
            hi**2 * (S[I:, I:] - S[I:, :I] @ np.linalg.solve(S[:I, :I], S[:I, I:])) for hi, m, S in zip(h, means, covs)
        )
        out_mu.append(mu)
        out_cov.append(cov)
    return np.array(out_mu), np.array(out_cov)


@pytest.mark.parametrize("n_inputs", [1, 2])
def test_gmr_matches_direct_loop(n_inputs):
    rng = np.random.default_rng(1)
    K, D = 4, 5
    priors = rng.dirichlet(np.ones(K))
    means = rng.normal(size=(K, D))
    covs = np.array([random_spd(rng, D) for _ in range(K)])
    x = rng.normal(size=(7, n_inputs))
    mu, cov = GMM(priors, means, covs, n_inputs).regress(x)
    ref_mu, ref_cov = direct_gmr(priors, means, covs, x, n_inputs)
    np.testing.assert_allclose(mu, ref_mu, atol=1e-12)
    np.testing.assert_allclose(cov, ref_cov, atol=1e-12)


def test_gmr_far_from_every_component_is_finite():
    gmm = GMM(np.array([0.5, 0.5]), np.array([[0.0, 1.0], [1.0, -1.0]]), np.tile(1e-4 * np.eye(2), (2, 1, 1)))
    mu, cov = gmm.regress(np.array([[1e3], [-1e3]]))
    assert np.all(np.isfinite(mu)) and np.all(np.isfinite(cov))
    np.testing.assert_allclose(mu[:, 0], [-1.0, 1.0])  # the nearer component takes over


def test_em_recovers_a_known_mixture():
    rng = np.random.default_rng(2)
    a = rng.multivariate_normal([0.0, 0.0], [[0.1, 0.05], [0.05, 0.1]], size=2000)
    b = rng.multivariate_normal([3.0, -2.0], [[0.2, 0.0], [0.0, 0.05]], size=1000)
    gmm = GMM.fit(np.vstack([a, b]), 2, n_inputs=1, seed=0)
    np.testing.assert_allclose(gmm.priors, [2 / 3, 1 / 3], atol=0.02)
    np.testing.assert_allclose(gmm.means, [[0, 0], [3, -2]], atol=0.05)
    np.testing.assert_allclose(gmm.covariances[1], [[0.2, 0.0], [0.0, 0.05]], atol=0.03)


def test_em_fit_is_cached_and_a_damaged_entry_is_refitted(tmp_path, monkeypatch):
    monkeypatch.setenv("CTXREWARD_CACHE", str(tmp_path))
    rng = np.random.default_rng(3)
    data = np.vstack([rng.normal([0, 0], 0.3, (200, 2)), rng.normal([3, 2], 0.3, (200, 2))])
    first = GMM.fit(data, 2, n_inputs=1, seed=0)
    entries = list((tmp_path / "gmm").glob("*.npz"))
    assert len(entries) == 1
    monkeypatch.setitem(sys.modules, "sklearn.mixture", None)  # a cached fit must not need scikit-learn
    second = GMM.fit(data, 2, n_inputs=1, seed=0)
    for name in ("priors", "means", "covariances"):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name))
    with pytest.raises(ImportError):
        GMM.fit(data, 2, n_inputs=1, seed=1)  # another seed is another fit: not in the cache
    monkeypatch.delitem(sys.modules, "sklearn.mixture")
    entries[0].write_bytes(b"damaged")
    third = GMM.fit(data, 2, n_inputs=1, seed=0)
    np.testing.assert_array_equal(first.means, third.means)
    with np.load(entries[0]) as saved:  # replaced by the refit
        np.testing.assert_array_equal(saved["means"], first.means)
    blocked = tmp_path / "file"
    blocked.write_text("a file where the cache folder should be")
    monkeypatch.setenv("CTXREWARD_CACHE", str(blocked / "cache"))
    np.testing.assert_array_equal(GMM.fit(data, 2, n_inputs=1, seed=0).means, first.means)  # fits, caches nothing


def test_bad_gmm_input():
    with pytest.raises(ValueError, match="NaN"):
        GMM.fit(np.array([[0.0, np.nan], [1.0, 2.0]]), 1)
    with pytest.raises(ValueError, match="n_components"):
        GMM.fit(np.zeros((3, 2)), 5)


def test_viapoint_reward_is_eq4_and_batched():
    reward = ViaPointReward(np.array([0.1, 0.0, 0.2]), alpha=10.0)
    y = np.random.default_rng(3).normal(size=(4, 6, 3))
    expected = np.exp(-10.0 * np.linalg.norm(y - [0.1, 0.0, 0.2], axis=-1))
    np.testing.assert_allclose(reward(y), expected)
    np.testing.assert_allclose(reward(y[1]), expected[1])
    scaled = reward.scaled(0.5)
    np.testing.assert_allclose(scaled(0.5 * y), expected)  # same values in the scaled frame


def test_obstacle_reward_checks_every_body_point_with_the_body_radius():
    obstacle = ObstacleReward(np.zeros(3), radius=0.1, body_radius=0.02)
    body = np.array([[[0.5, 0, 0], [0.13, 0, 0]], [[0.5, 0, 0], [0.11, 0, 0]]])  # (N=2, P=2, 3)
    np.testing.assert_array_equal(obstacle(body[:, 0], body), [1.0, 0.0])
    r = evaluate_rewards([ViaPointReward(np.ones(3), 1.0), obstacle], body[:, -1], body)
    assert r.shape == (2, 2)


def test_reward_profile_weighs_by_eq3():
    t = np.linspace(0, 1, 100)
    r = np.stack([np.exp(-((t - 0.3) ** 2) / 0.005), np.zeros_like(t) + 1e-3, np.ones_like(t)], axis=1)
    profile = RewardProfile.fit(t, r, n_components=5)
    assert profile.profile.shape == (100, 3)
    assert profile.profile[:, 0].max() > 0.5 and abs(t[np.argmax(profile.profile[:, 0])] - 0.3) < 0.05
    assert profile.profile[:, 0][np.abs(t - 0.3) > 0.3].max() < 0.05  # inactive away from the peak
    assert profile.profile.min() >= 0.0
    assert profile.profile[:, 1].max() < 0.01
    np.testing.assert_allclose(profile.profile[:, 2], 1.0, atol=1e-3)
    np.testing.assert_allclose(profile.weigh(r), np.sum(profile.profile * r))
    np.testing.assert_allclose(profile.weigh(np.stack([r, 2 * r])), np.array([1, 2]) * profile.weigh(r))


@pytest.fixture
def policy():
    rng = np.random.default_rng(4)
    t = np.linspace(0, 2, 200)
    q = np.stack([np.sin(t), np.cos(2 * t), 0.1 * t], axis=1) + 0.01 * rng.normal(size=(200, 3))
    return GMMPolicy(GMM.fit(np.column_stack([t, q]), 3, 1, seed=0)), t


def test_encode_decode_round_trip(policy):
    policy, t = policy
    priors, means, covs = policy.decode(policy.encode()[None])
    np.testing.assert_allclose(covs[0], policy.gmm.covariances, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(means[0], policy.gmm.means)
    np.testing.assert_array_equal(priors[0], policy.gmm.priors)
    np.testing.assert_allclose(policy.rollout(policy.encode()[None], t)[0], policy.gmm.regress(t)[0], atol=1e-12)


def test_random_parameters_decode_to_spd(policy):
    policy, _ = policy
    thetas = policy.encode() + np.random.default_rng(5).normal(scale=3.0, size=(50, policy.dim))
    _, _, covs = policy.decode(thetas)
    np.testing.assert_allclose(covs, covs.transpose(0, 1, 3, 2))
    assert np.linalg.eigvalsh(covs).min() > 0


def synthetic_return(thetas, optimum):
    return np.exp(-np.sum((thetas - optimum) ** 2, axis=-1) / 0.5)


def run_refinement(runs, seeds, iterations=300, dim=8):
    optimum = np.linspace(-1, 1, dim)
    search = RewardWeightedEM(np.zeros(dim), initial_std=0.5, min_std=0.1, n_best=10, runs=runs, seeds=seeds)
    search.tell(search.mean.copy(), synthetic_return(search.mean, optimum))
    for _ in range(iterations):
        thetas = search.ask()
        search.tell(thetas, synthetic_return(thetas, optimum))
    return search, optimum


def test_refinement_converges_to_known_optimum():
    """8-D Gaussian return, optimum at linspace(-1, 1), started at 0 (return 0.02):
    after 300 iterations every run's Θ̂ is within 0.1 of it and its best return above 0.9."""
    search, optimum = run_refinement(runs=5, seeds=0)
    best, returns = search.best
    assert np.all(returns > 0.9)
    assert np.abs(search.mean - optimum).max() < 0.1


def test_refinement_is_reproducible_and_lockstep_equals_separate_runs():
    sequences = np.random.SeedSequence(7).spawn(3)
    together, _ = run_refinement(runs=3, seeds=sequences, iterations=50)
    again, _ = run_refinement(runs=3, seeds=np.random.SeedSequence(7).spawn(3), iterations=50)
    np.testing.assert_array_equal(together.mean, again.mean)
    for b, sequence in enumerate(np.random.SeedSequence(7).spawn(3)):
        alone, _ = run_refinement(runs=1, seeds=[sequence], iterations=50)
        np.testing.assert_array_equal(alone.mean[0], together.mean[b])
        np.testing.assert_array_equal(alone.best[1][0], together.best[1][b])


def test_negative_or_nan_returns_are_rejected():
    search = RewardWeightedEM(np.zeros(2), 1.0, 0.1, runs=2)
    with pytest.raises(ValueError, match="run 1 got -1"):
        search.tell(np.zeros((2, 2)), np.array([1.0, -1.0]))
    with pytest.raises(ValueError, match="non-negative"):
        search.tell(np.zeros((2, 2)), np.array([np.nan, 1.0]))


def test_search_weights_are_the_closed_forms():
    returns = np.array([[4.0, 3.0, 1.0, -np.inf]])
    np.testing.assert_allclose(SearchOptions().weights(returns), [[0.5, 0.375, 0.125, 0.0]])
    beta = 10.0
    expected = np.exp(beta * (np.array([4.0, 3.0, 1.0]) - 4.0) / 3.0)
    np.testing.assert_allclose(SearchOptions("exponential", beta=beta).weights(returns)[0, :3], expected / expected.sum())
    assert SearchOptions("exponential").weights(returns)[0, 3] == 0.0
    np.testing.assert_allclose(SearchOptions("exponential").weights(np.full((1, 3), 7.0)), [[1 / 3] * 3])  # no spread
    # the exponential weights depend on the spread of the returns, not on a constant added to all
    shifted = SearchOptions("exponential").weights(returns + 200.0)
    np.testing.assert_allclose(shifted, SearchOptions("exponential").weights(returns))
    # rank weights: ln(μ + ½) − ln m for the μ = M/2 best by position in the order of the returns, whatever their values
    rank = SearchOptions("rank")
    six = np.array([[6.0, 5.0, 4.0, 3.0, 2.0, -np.inf]])
    expected = np.log(3.5) - np.log([1.0, 2.0, 3.0])
    np.testing.assert_allclose(rank.weights(six)[0], np.concatenate([expected / expected.sum(), [0, 0, 0]]))
    two = np.log(2.5) - np.log([1.0, 2.0])
    np.testing.assert_allclose(rank.weights(np.array([[1.0, 3.0, 5.0, 4.0]]))[0], [0.0, 0.0, two[0], two[1]] / two.sum())
    np.testing.assert_allclose(rank.weights(np.array([[1e6, 3.0, 2.0, 1.0]])), rank.weights(np.array([[4.0, 3.0, 2.0, 1.0]])))
    np.testing.assert_allclose(rank.weights(np.array([[2.0, 7.0, 3.0]])), [[0.0, 1.0, 0.0]])  # M = 3: μ = 1, the best


def two_phase_returns(thetas, optimum):
    """A big term on the first half of Θ and a small one on the second: (total (B,), per phase (B, 2))."""
    big = 100 * np.exp(-np.sum((thetas[:, :4] - optimum[:4]) ** 2, axis=-1) / 0.5)
    small = np.exp(-np.sum((thetas[:, 4:] - optimum[4:]) ** 2, axis=-1) / 0.5)
    return big + small, np.stack([big, small], axis=1)


def search_two_phases(options, iterations=300, seeds=0, runs=5):
    optimum = np.linspace(-1, 1, 8)
    search = RewardWeightedEM(np.zeros(8), initial_std=0.5, min_std=0.1, n_best=10, runs=runs, seeds=seeds, options=options, phases=2)
    search.tell(search.mean.copy(), *two_phase_returns(search.mean, optimum))
    for _ in range(iterations):
        thetas = search.ask()
        search.tell(thetas, *two_phase_returns(thetas, optimum))
    return search, optimum


def test_per_phase_credit_finds_what_the_whole_return_hides():
    """The small term's parameters: eq. 3 on the whole return leaves them far from their optimum
    (its weights barely differ), per-phase credit brings them to it."""
    paper, optimum = search_two_phases(SearchOptions())
    phase, _ = search_two_phases(SearchOptions("exponential", per_phase=True))
    small_error = lambda s: np.abs(s.best[0][:, 4:] - optimum[4:]).max(axis=1)  # noqa: E731
    assert np.all(small_error(phase) < 0.3) and np.median(small_error(paper)) > 3 * np.median(small_error(phase))
    assert phase.covariance.shape == (5, 2, 4, 4)  # block-diagonal: one block per phase


PHASE_RANKED_MEAN = SearchOptions("rank", per_phase=True, mean_every=10)
TIP_SEARCH = SearchOptions("rank", per_phase=True, mean_every=10, mirror=True, adapt_floor=True)  # the tip preset's


@pytest.mark.parametrize("options", [SearchOptions("exponential", per_phase=True), PHASE_RANKED_MEAN, TIP_SEARCH])
def test_per_phase_search_is_lockstep_and_resumes_bit_for_bit(options):
    sequences = np.random.SeedSequence(3).spawn(3)
    together, optimum = search_two_phases(options, iterations=40, seeds=sequences, runs=3)
    alone, _ = search_two_phases(options, iterations=40, seeds=[np.random.SeedSequence(3).spawn(3)[1]], runs=1)
    np.testing.assert_array_equal(alone.mean[0], together.mean[1])
    half, _ = search_two_phases(options, iterations=20, seeds=np.random.SeedSequence(3).spawn(3), runs=3)
    resumed = RewardWeightedEM(np.zeros(8), 0.5, 0.1, n_best=10, runs=3, seeds=0, options=options, phases=2)
    resumed.restore(half.state())
    for _ in range(20):
        thetas = resumed.ask()
        resumed.tell(thetas, *two_phase_returns(thetas, optimum))
    np.testing.assert_array_equal(resumed.mean, together.mean)
    np.testing.assert_array_equal(resumed.best[0], together.best[0])


@pytest.mark.parametrize("options", [SearchOptions(), PHASE_RANKED_MEAN, SearchOptions("exponential", mirror=True),
                                     SearchOptions("rank", per_phase=True, mean_every=10, mirror=True), TIP_SEARCH])
def test_the_kept_mean_covariance_and_factor_are_eq3_of_the_current_elites(options):
    """Θ̂, Σ̂ and the sampling factor are updated only where a trial entered the elites: after a
    search they equal eq. 3 recomputed from scratch on every run's and phase's elites."""
    search, _ = search_two_phases(options, iterations=60, runs=4)
    weights = search.options.weights(search.elite_returns)  # (B, K, M)
    mean = np.einsum("bkm,bkmd->bkd", weights, search.elite_thetas)
    deviations = search.elite_thetas - mean[:, :, None]
    floor = search.min_covariance * search.floor_scale[..., None, None] ** 2  # Σ_0, scaled by the success rule's s² if adaptive
    covariance = np.einsum("bkm,bkmd,bkme->bkde", weights, deviations, deviations) + floor
    np.testing.assert_allclose(search.mean.reshape(mean.shape), mean, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(search.covariance, covariance, rtol=1e-10, atol=1e-15)
    search.ask()  # the factor is made on the first ask
    np.testing.assert_array_equal(search._factor, np.linalg.cholesky(search.covariance))


def test_every_kth_trial_is_the_mean_and_draws_no_random_numbers():
    options = SearchOptions("rank", mean_every=4)
    search = RewardWeightedEM(np.zeros(3), 1.0, 0.1, n_best=2, runs=2, seeds=5, options=options)
    search.tell(search.mean.copy(), np.zeros(2))
    for iteration in range(1, 10):
        thetas = search.ask()
        assert np.array_equal(thetas, search.mean) == (iteration % 4 == 0)
        search.tell(thetas, -np.sum(thetas**2, axis=1))
    # 7 sampled trials of 9: each run's stream advanced by exactly 7 draws of 3 normals
    for rng, sequence in zip(search.rngs, np.random.SeedSequence(5).spawn(2)):
        reference = np.random.default_rng(sequence)
        for _ in range(7):
            reference.standard_normal(3)
        assert rng.bit_generator.state == reference.bit_generator.state
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="mean_every"):
            SearchOptions(mean_every=bad)


def test_a_trial_that_fails_to_enter_the_elites_is_mirrored_once_through_the_mean():
    options = SearchOptions("exponential", mirror=True)
    search = RewardWeightedEM(np.zeros(3), 1.0, 0.1, n_best=2, runs=4, seeds=7, options=options)
    plain = RewardWeightedEM(np.zeros(3), 1.0, 0.1, n_best=2, runs=4, seeds=7, options=replace(options, mirror=False))
    optimum = np.array([1.0, -2.0, 0.5])
    returns = lambda thetas: -np.sum((thetas - optimum) ** 2, axis=1)  # noqa: E731
    search.tell(search.mean.copy(), returns(search.mean))
    previous, mirrored_before, mirrored_count = None, np.zeros(4, bool), 0
    for _ in range(40):
        mean = search.mean.copy()
        expect_mirror = search.mirror_next[:, 0].copy()
        thetas = search.ask()
        plain.ask()  # the same draws: mirroring does not change a run's stream
        if previous is not None:
            np.testing.assert_allclose(thetas[expect_mirror], 2 * mean[expect_mirror] - previous[expect_mirror], atol=1e-12)
        else:
            assert not np.any(expect_mirror)  # nothing to mirror yet: every mirror counted below was checked above
        assert not np.any(expect_mirror & mirrored_before)  # never the mirror of a mirror
        worst = search.elite_returns[:, 0, -1].copy()
        search.tell(thetas, returns(thetas))
        entered = returns(thetas) > worst
        np.testing.assert_array_equal(search.mirror_next[:, 0], ~entered & ~expect_mirror)
        previous, mirrored_before = thetas, expect_mirror
        mirrored_count += int(expect_mirror.sum())
    assert mirrored_count > 10
    for rng, reference in zip(search.rngs, plain.rngs):
        assert rng.bit_generator.state == reference.bit_generator.state


def test_the_success_rule_shrinks_the_floor_after_failed_trials_and_never_grows_it():
    """s ← min(1, s · exp((1{entered} − ⅕) / (d (1 − ⅕)))) per run and phase after each sampled trial
    (d = 1 + n/2), recomputed here from which trials entered the elites; mean trials leave s alone."""
    options = SearchOptions("rank", per_phase=True, mean_every=5, mirror=True, adapt_floor=True)
    search = RewardWeightedEM(np.zeros(8), 0.5, 0.1, n_best=4, runs=3, seeds=4, options=options, phases=2)
    fixed = RewardWeightedEM(np.zeros(8), 0.5, 0.1, n_best=4, runs=3, seeds=4, options=replace(options, adapt_floor=False), phases=2)
    optimum = np.linspace(-1, 1, 8)
    search.tell(search.mean.copy(), *two_phase_returns(search.mean, optimum))
    fixed.tell(fixed.mean.copy(), *two_phase_returns(fixed.mean, optimum))
    expected, damping = np.ones((3, 2)), 1.0 + 4 / 2.0
    for iteration in range(1, 120):
        worst = search.elite_returns[:, :, -1].copy()
        thetas, other = search.ask(), fixed.ask()
        fixed.tell(other, *two_phase_returns(other, optimum))
        total, per_phase = two_phase_returns(thetas, optimum)
        search.tell(thetas, total, per_phase)
        if iteration % 5:  # a sampled trial
            expected = np.clip(expected * np.exp(((per_phase > worst) - 0.2) / (damping * 0.8)), 0.01, 1.0)
        np.testing.assert_allclose(search.floor_scale, expected, rtol=1e-12)
    assert np.all(search.floor_scale < 0.5)  # near the optimum few trials enter the elites: the floor shrank
    for rng, reference in zip(search.rngs, fixed.rngs):  # the same random numbers as with a fixed floor
        assert rng.bit_generator.state == reference.bit_generator.state
    assert np.all(fixed.floor_scale == 1.0)
    with pytest.raises(ValueError, match="adapt_floor must be true or false"):
        SearchOptions("rank", adapt_floor="yes")  # type: ignore[arg-type]
    for _ in range(400):  # no trial enters: s stops at 1/100, where Σ̂ (rank weights: a singular spread + s² Σ0) is still SPD
        thetas = search.ask()
        search.tell(thetas, np.full(3, -1e9), np.full((3, 2), -1e9))
    assert np.all(search.floor_scale == 0.01) and np.all(np.linalg.eigvalsh(search.covariance) > 0)


def test_mirrored_search_continues_bit_for_bit_from_its_state():
    options = SearchOptions("rank", mirror=True)
    f = lambda thetas: -np.sum((thetas - 1.0) ** 2, axis=1)  # noqa: E731

    def search(steps, state=None):
        s = RewardWeightedEM(np.zeros(4), 0.5, 0.05, n_best=3, runs=3, seeds=2, options=options)
        if state is not None:
            s.restore(state)
        for _ in range(steps):
            thetas = s.ask()
            s.tell(thetas, f(thetas))
        return s

    straight, half = search(30), search(15)
    assert half.mirror_next.any() or half.last_step.any()
    resumed = search(15, half.state())
    np.testing.assert_array_equal(resumed.mean, straight.mean)
    np.testing.assert_array_equal(resumed.best[0], straight.best[0])


def test_a_per_phase_search_needs_phase_returns():
    search = RewardWeightedEM(np.zeros(4), 1.0, 0.1, runs=2, options=SearchOptions("exponential", per_phase=True), phases=2)
    with pytest.raises(ValueError, match="phase returns"):
        search.tell(np.zeros((2, 4)), np.ones(2))
    with pytest.raises(ValueError, match="equal phases"):
        RewardWeightedEM(np.zeros(5), 1.0, 0.1, options=SearchOptions("exponential", per_phase=True), phases=2)


def test_a_shaped_search_samples_from_s_sigma_s_transposed_in_each_phase():
    """With a block-diagonal shape S the first samples are N(Θ̂, S diag(std²) Sᵀ): the sample
    covariance of 20,000 draws is within 5% of it, phase by phase, and zero across phases."""
    rng = np.random.default_rng(3)
    blocks = [np.eye(3) + 0.5 * rng.normal(size=(3, 3)) for _ in range(2)]
    shape = np.zeros((6, 6))
    shape[:3, :3], shape[3:, 3:] = blocks
    std = np.array([1.0, 2.0, 0.5, 1.0, 1.0, 3.0])
    search = RewardWeightedEM(np.zeros(6), std, 0.1 * std, runs=20_000, options=SearchOptions("exponential", per_phase=True), phases=2, shape=shape)
    samples = search.ask()
    covariance = np.cov(samples.T)
    for b, S in enumerate(blocks):
        expected = S @ np.diag(std[3 * b : 3 * b + 3] ** 2) @ S.T
        part = covariance[3 * b : 3 * b + 3, 3 * b : 3 * b + 3]
        assert np.abs(part - expected).max() < 0.05 * np.abs(expected).max()
    assert np.abs(covariance[:3, 3:]).max() < 0.05 * np.abs(covariance).max()
    np.testing.assert_allclose(search.min_covariance[1], blocks[1] @ np.diag((0.1 * std[3:]) ** 2) @ blocks[1].T, rtol=1e-12)


@pytest.mark.parametrize("shape, message", [(np.eye(5), r"finite \(6, 6\) matrix"), (np.full((6, 6), np.nan), "finite"),
                                            (np.ones((6, 6)), "mixes parameters of different phases"),
                                            (np.diag([1.0, 1, 0, 1, 1, 1]), "must be invertible")])
def test_a_bad_exploration_shape_is_rejected(shape, message):
    with pytest.raises(ValueError, match=message):
        RewardWeightedEM(np.zeros(6), 1.0, 0.1, options=SearchOptions("exponential", per_phase=True), phases=2, shape=shape)


def test_output_mean_transform_maps_only_the_output_means(policy):
    policy, _ = policy
    maps = np.stack([np.diag([1.0, 2.0, 3.0]) * (i + 1) for i in range(policy.n_components)])
    thetas = np.random.default_rng(8).normal(size=policy.dim)
    moved = (policy.output_mean_transform(maps) @ thetas).reshape(policy.n_components, -1)
    parts = thetas.reshape(policy.n_components, -1)
    O = policy.n_outputs
    np.testing.assert_allclose(moved[:, :O], np.einsum("kij,kj->ki", maps, parts[:, :O]))
    np.testing.assert_array_equal(moved[:, O:], parts[:, O:])
    with pytest.raises(ValueError, match="one per component"):
        policy.output_mean_transform(maps[:1])
