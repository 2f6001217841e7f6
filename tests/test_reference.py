"""The benchmarks' plain numpy rollout (written from the paper, independent of the project) and the
project's compiled scoring give the same returns: the reference the speed ratios are taken against
measures the same work, and the project's scoring is checked by a second implementation."""

import numpy as np

from benchmarks import numpy_reference as reference
from studies import registry
from studies.setup import StudySpec
from studies.scene import DEFAULT_SCENE


def test_numpy_reference_gives_the_projects_returns():
    for scene in ("paper.toml", "suite_f_four_modules.toml"):
        problem = registry.get("tip").build_setup(StudySpec("tip", DEFAULT_SCENE.parent / scene)).problem
        rng = np.random.default_rng(0)
        thetas = problem.policy.encode() + rng.normal(scale=2e-3, size=(12, problem.policy.dim))
        priors, means, covariances = problem.policy.decode(thetas)
        obstacle, viapoints = problem.obstacles[0], problem.viapoints
        expected = reference.tip_returns(priors, means, covariances, problem.t, problem.profile.profile,
                                         [v.point for v in viapoints], viapoints[0].alpha, obstacle.center,
                                         obstacle.radius + obstacle.body_radius)
        evaluation = problem.evaluate(thetas)
        np.testing.assert_allclose(evaluation.returns, expected, rtol=1e-12)
        np.testing.assert_allclose(evaluation.body, reference.body(evaluation.q, 4), atol=1e-14)
        assert len(np.unique(evaluation.rewards[..., -1])) == 2  # some trials touch the obstacle: both branches tested
