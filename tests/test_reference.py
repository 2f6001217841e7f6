"""The benchmarks' plain numpy rollout (written from the paper, independent of the project) and the
project's compiled scoring give the same returns: the reference the speed ratios are taken against
measures the same work, and the project's scoring is checked by a second implementation."""

import copy

import numpy as np
import pytest

from benchmarks import numpy_reference as reference
from studies import registry
from studies.pipeline.problem import Problem, TipProblem
from studies.pipeline.setup import StudySpec
from studies.pipeline.scene import DEFAULT_SCENE


def test_numpy_reference_gives_the_projects_returns():
    for scene in ("paper.toml", "suite_f_four_modules.toml"):
        problem = registry.get("tip").setup(StudySpec("tip", DEFAULT_SCENE.parent / scene)).problem
        rng = np.random.default_rng(0)
        thetas = problem.policy.encode() + rng.normal(scale=2e-3, size=(12, problem.policy.dim))
        priors, means, covariances = problem.policy.decode(thetas)
        obstacle, viapoints = problem.obstacles[0], problem.viapoints
        expected = reference.tip_returns(priors, means, covariances, problem.t, problem.profile.profile,
                                         [v.point for v in viapoints], viapoints[0].alpha, obstacle.center,
                                         obstacle.radius + obstacle.body_radius)
        evaluation = problem.evaluate(thetas)
        np.testing.assert_allclose(evaluation.returns, expected, rtol=1e-12)
        np.testing.assert_allclose(problem.body(evaluation), reference.body(evaluation.q, 4), atol=1e-14)
        assert len(np.unique(evaluation.rewards[..., -1])) == 2  # some trials touch the obstacle: both branches tested


def test_fused_tip_rollout_gives_the_generic_rollout_and_scoring():
    """TipProblem.evaluate (GMR, FK, distances and module arc lengths in one compiled call) against
    Problem.evaluate (numpy GMR, then the robot's probe and numpy arc lengths), on a 3- and a 4-module scene."""
    for scene in ("paper.toml", "suite_f_four_modules.toml"):
        problem = registry.get("tip").setup(StudySpec("tip", DEFAULT_SCENE.parent / scene)).problem
        thetas = problem.policy.encode() + np.random.default_rng(1).normal(scale=2e-3, size=(9, problem.policy.dim))
        fused, generic = problem.evaluate(thetas), Problem.evaluate(problem, thetas)
        np.testing.assert_allclose(fused.q, generic.q, atol=1e-15)
        np.testing.assert_allclose(fused.tracked, generic.tracked, atol=1e-15)
        np.testing.assert_allclose(fused.rewards, generic.rewards, atol=1e-13)
        np.testing.assert_allclose(fused.returns, generic.returns, rtol=1e-14)
        np.testing.assert_allclose(fused.phase_returns, generic.phase_returns, rtol=1e-14)
        np.testing.assert_allclose(fused.stretch, generic.stretch, rtol=1e-14)  # a few ulps apart: two formulas
        np.testing.assert_allclose(problem.body(fused), problem.body(generic), atol=1e-15)


@pytest.mark.slow  # the reference integrates the nullspace motion step by step in numpy (~10 s)
def test_numpy_reference_gives_the_projects_tip_locked_rollouts():
    """The midpoint study's nullspace integration and returns against the reference's (numerical
    Jacobians, numpy pseudo-inverses, the paper's steps one after the other)."""
    problem = registry.get("midpoint").setup(StudySpec("midpoint")).problem
    thetas = problem.policy.encode() + np.random.default_rng(2).normal(scale=1e-3, size=(3, problem.policy.dim))
    evaluation = problem.evaluate(thetas)
    position, axis = problem.locked_tip()
    angles = np.array([np.arctan2(axis[0], axis[2]), np.arctan2(axis[1], axis[2])])
    q = reference.nullspace_rollout(evaluation.q[:, 0], problem.policy.rollout(thetas, problem.t), problem.dt,
                                    position, angles, problem.integrator.tracking_gain)
    np.testing.assert_allclose(q, evaluation.q, atol=1e-11)
    obstacle, viapoints = problem.obstacles[0], problem.viapoints
    returns = reference.midpoint_returns(q, int(problem.tracked_point * 4), problem.profile.profile, [v.point for v in viapoints],
                                         viapoints[0].alpha, obstacle.center, obstacle.radius + obstacle.body_radius)
    np.testing.assert_allclose(returns, evaluation.returns, rtol=1e-12)


def test_fused_and_generic_scoring_without_obstacles_or_without_via_points():
    problem = registry.get("tip").setup(StudySpec("tip")).problem
    thetas = problem.policy.encode() + np.random.default_rng(3).normal(scale=1e-3, size=(3, problem.policy.dim))
    for keep in ("viapoints", "obstacles"):
        columns = [j for j, c in enumerate(problem.candidates) if (c in problem.obstacles) == (keep == "obstacles")]
        profile = copy.copy(problem.profile)
        profile.profile = problem.profile.profile[:, columns]
        other = TipProblem(problem.robot, problem.t, problem.policy, [problem.candidates[j] for j in columns], profile)
        fused, generic = other.evaluate(thetas), Problem.evaluate(other, thetas)
        assert fused.rewards.shape == (3, len(problem.t), len(columns))
        np.testing.assert_allclose(fused.returns, generic.returns, rtol=1e-14)


def test_reward_terms_split_the_return_and_the_phase_credit_by_candidate():
    """Evaluation.terms / phase_terms (what the relative rules rank by) against their definitions:
    R_j = Σ_t μ̂_tj r_tj; per phase Σ_t h_i(t) μ̂_tj r_tj for the tip study, and for the tip-locked
    study the reward to go, summed here the other way round: Σ_t' μ̂_t'j r_t'j Σ_(t ≤ t') h_i(t)."""
    for study in ("tip", "midpoint"):
        problem = registry.get(study).setup(StudySpec(study)).problem
        thetas = problem.policy.encode() + np.random.default_rng(3).normal(scale=2e-3, size=(4, problem.policy.dim))
        evaluation = problem.evaluate(thetas)
        weighted = problem.profile.profile * evaluation.rewards  # (B, N, P)
        np.testing.assert_allclose(evaluation.terms, weighted.sum(axis=1), rtol=1e-13)
        np.testing.assert_allclose(evaluation.terms.sum(axis=1), evaluation.returns, rtol=1e-12)
        np.testing.assert_allclose(evaluation.phase_terms.sum(axis=2), evaluation.phase_returns, rtol=1e-12)
        windows = problem.phase_weights  # (K, N)
        if problem.time_coupled:
            windows = np.cumsum(windows, axis=1)  # Σ_(t ≤ t') h_i(t)
        np.testing.assert_allclose(evaluation.phase_terms, np.einsum("kn,bnp->bkp", windows, weighted), rtol=1e-11)
