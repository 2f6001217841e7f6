"""Eq. 3 written again from the paper, plainly, and driven with the study's own random draws: the
``paper+limits=false`` rule of a real tip study must give the same Θ̂ and Σ̂ after every trial, and
``paper`` the same with the robot's limits as a constraint (feasible trials first)."""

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
    exploration keeps its initial covariance. New trials are Θ̂ + L z, L Lᵀ = Σ̂, z ~ N(0, I).
    With ``limits``, a trial beyond the robot's limits ranks after every trial within them."""

    def __init__(self, theta0, initial_covariance, floor, M, rng, limits):
        self.trials: list[tuple[float, np.ndarray, bool]] = []
        self.initial_covariance, self.floor, self.M, self.rng, self.limits = initial_covariance, floor, M, rng, limits
        self.mean, self.covariance = theta0.copy(), initial_covariance.copy()

    def sample(self):
        return self.mean + np.linalg.cholesky(self.covariance) @ self.rng.standard_normal(len(self.mean))

    def key(self, trial):
        R, _, feasible = trial
        return (not feasible, -R) if self.limits else (-R,)

    def tell(self, theta, R, feasible):
        self.trials.append((R, theta, feasible))
        ranked = sorted(self.trials, key=self.key)[: self.M]  # the M best so far (stable: earlier first)
        returns = np.array([R for R, _, _ in ranked])
        thetas = np.array([theta for _, theta, _ in ranked])
        w = returns / returns.sum()
        self.mean = w @ thetas
        if len(self.trials) >= self.M:
            deviations = thetas - self.mean
            self.covariance = (w[:, None] * deviations).T @ deviations + self.floor
        else:
            self.covariance = self.initial_covariance.copy()


@pytest.mark.parametrize("rule", ["paper+limits=false", "paper"])
def test_the_paper_rule_is_eq3_at_every_iteration(rule):
    spec = StudySpec("tip", runs=3, iterations=30, seed=4, rule=rule)
    setup = registry.get("tip").setup(spec)
    problem, settings = setup.problem, setup.settings
    limits = settings.rule.ranking.limits
    initial = problem.evaluate(problem.policy.encode()[None])
    # limits just around the transferred motion's, so that many trials leave them
    problem.robot.stretch_limits = (initial.stretch[0, 0] - 0.002, initial.stretch[0, 1] + 0.002)
    assert settings.rule.settings()["weighting"] == "proportional" and settings.best < settings.iterations
    seeds = np.random.SeedSequence(spec.seed).spawn(settings.runs)
    study = Refinement(problem, settings, seeds)
    asked = []
    ask = study.search.ask
    study.search.ask = lambda: asked.append(ask()) or asked[-1]  # what the study samples, recorded
    theta0 = problem.policy.encode()
    units = exploration_units(problem)
    oracles = [Eq3(theta0, np.diag((settings.initial_exploration * units) ** 2), np.diag((settings.min_exploration * units) ** 2),
                   settings.best, np.random.default_rng(s), limits) for s in seeds]
    R0 = float(initial.returns[0])
    for oracle in oracles:
        oracle.tell(theta0, R0, True)  # the transferred policy is each run's first trial
    infeasible = 0
    for iteration in range(settings.iterations):
        expected = np.array([oracle.sample() for oracle in oracles])
        trials = study.step()
        np.testing.assert_allclose(asked[-1], expected, rtol=0, atol=1e-12)  # the same trials
        scored = problem.evaluate(expected)  # the oracle's own trials, scored by the same return
        np.testing.assert_allclose(trials.returns, scored.returns, rtol=1e-12, atol=0)
        feasible = problem.robot.within_limits(scored.q).all(axis=1)  # every step of each trial
        infeasible += int(np.sum(~feasible))
        for oracle, theta, R, ok in zip(oracles, expected, scored.returns, feasible):
            oracle.tell(theta, float(R), bool(ok))
        for b, oracle in enumerate(oracles):
            np.testing.assert_allclose(study.search.mean[b], oracle.mean, rtol=0, atol=1e-12)
            scale = np.abs(oracle.covariance).max()  # rounding is relative to the matrix, not to an entry that nearly cancels
            np.testing.assert_allclose(study.search.covariance[b, 0], oracle.covariance, rtol=0, atol=1e-12 * scale)
    assert infeasible > 10  # the limits were in play
    # the best policy each run keeps is its best trial by return (the best feasible one, with limits)
    for b, oracle in enumerate(oracles):
        best_R, best_theta, _ = min(oracle.trials, key=oracle.key)
        np.testing.assert_allclose(study.search.best[0][b], best_theta, atol=1e-12)
        assert study.search.best[1][b] == pytest.approx(best_R, rel=1e-12)
    assert np.all(study.search.best[1] > R0)  # eq. 3 improved every run: the comparison saw updates, not a still search
    if limits:
        assert problem.within_limits(problem.evaluate(study.search.best[0])).all()
