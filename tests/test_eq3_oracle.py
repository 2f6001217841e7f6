"""Eq. 3 written again from the paper, plainly, and driven with the study's own random draws: the
``paper`` rule of a real tip study must give the same Θ̂ and Σ̂ after every trial."""

import numpy as np
import pytest

from studies import registry
from studies.pipeline.exploration import exploration_units
from studies.pipeline.refinement import Refinement
from studies.pipeline.setup import StudySpec


class Eq3:
    """One run of reward-weighted EM as the paper states it (Section II-B, eq. 3): every trial so far
    is kept; the M best by return are the importance samples, weighted w_m = R_m / Σ_k R_k;
    Θ̂ = Σ_m w_m Θ_m and Σ̂ = Σ_m w_m (Θ_m − Θ̂)(Θ_m − Θ̂)ᵀ + Σ0; until M trials are known the
    exploration keeps its initial covariance. New trials are Θ̂ + L z, L Lᵀ = Σ̂, z ~ N(0, I)."""

    def __init__(self, theta0, initial_covariance, floor, M, rng):
        self.trials: list[tuple[float, np.ndarray]] = []
        self.initial_covariance, self.floor, self.M, self.rng = initial_covariance, floor, M, rng
        self.mean, self.covariance = theta0.copy(), initial_covariance.copy()

    def sample(self):
        return self.mean + np.linalg.cholesky(self.covariance) @ self.rng.standard_normal(len(self.mean))

    def tell(self, theta, R):
        self.trials.append((R, theta))
        ranked = sorted(self.trials, key=lambda trial: -trial[0])[: self.M]  # the M best so far (stable: earlier first)
        returns = np.array([R for R, _ in ranked])
        thetas = np.array([theta for _, theta in ranked])
        w = returns / returns.sum()
        self.mean = w @ thetas
        if len(self.trials) >= self.M:
            deviations = thetas - self.mean
            self.covariance = (w[:, None] * deviations).T @ deviations + self.floor
        else:
            self.covariance = self.initial_covariance.copy()


def test_the_paper_rule_is_eq3_at_every_iteration():
    spec = StudySpec("tip", runs=3, iterations=30, seed=4, rule="paper")
    setup = registry.get("tip").build_setup(spec)
    problem, settings = setup.problem, setup.settings
    assert settings.rule.settings()["weighting"] == "proportional" and settings.best < settings.iterations
    seeds = np.random.SeedSequence(spec.seed).spawn(settings.runs)
    study = Refinement(problem, settings, seeds)
    asked = []
    ask = study.search.ask
    study.search.ask = lambda: asked.append(ask()) or asked[-1]  # what the study samples, recorded
    theta0 = problem.policy.encode()
    units = exploration_units(problem)
    oracles = [Eq3(theta0, np.diag((settings.initial_exploration * units) ** 2), np.diag((settings.min_exploration * units) ** 2),
                   settings.best, np.random.default_rng(s)) for s in seeds]
    R0 = float(problem.evaluate(theta0[None]).returns[0])
    for oracle in oracles:
        oracle.tell(theta0, R0)  # the transferred policy is each run's first trial
    for iteration in range(settings.iterations):
        expected = np.array([oracle.sample() for oracle in oracles])
        trials = study.step()
        np.testing.assert_allclose(asked[-1], expected, rtol=0, atol=1e-12)  # the same trials
        returns = problem.evaluate(expected).returns  # the oracle's own trials, scored by the same return
        np.testing.assert_allclose(trials.returns, returns, rtol=1e-12, atol=0)
        for oracle, theta, R in zip(oracles, expected, returns):
            oracle.tell(theta, float(R))
        for b, oracle in enumerate(oracles):
            np.testing.assert_allclose(study.search.mean[b], oracle.mean, rtol=0, atol=1e-12)
            np.testing.assert_allclose(study.search.covariance[b, 0], oracle.covariance, rtol=1e-12, atol=1e-18)
    # the best policy each run keeps is its best trial by return
    for b, oracle in enumerate(oracles):
        best_R, best_theta = max(oracle.trials, key=lambda trial: trial[0])
        np.testing.assert_allclose(study.search.best[0][b], best_theta, atol=1e-12)
        assert study.search.best[1][b] == pytest.approx(best_R, rel=1e-12)
    assert np.all(study.search.best[1] > R0)  # eq. 3 improved every run: the comparison saw updates, not a still search
