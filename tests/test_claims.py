"""The claim counts on synthetic results whose answers are known by construction."""

import numpy as np

from recount import closest
from studies.outputs.results import runs_closer


def test_runs_closer_counts_the_runs_closer_on_every_relevant_viapoint():
    reference = np.array([0.010, 0.020, 0.030])  # m, per via-point
    final = np.array([
        [0.009, 0.019, 0.500],  # closer on 1 and 2, far from 3
        [0.009, 0.021, 0.001],  # farther on 2
        [0.010, 0.001, 0.001],  # equal on 1: not closer
        [0.001, 0.001, 0.001],  # closer on all
    ])
    assert runs_closer(final, reference, np.array([True, True, False])) == 2  # runs 0 and 3
    assert runs_closer(final, reference, np.array([True, True, True])) == 1  # run 3
    assert runs_closer(final, reference, np.array([False, False, True])) == 3  # runs 1, 2, 3
    assert runs_closer(final, reference, np.array([False, False, False])) == 0  # no relevant via-point: no claim


def test_the_recount_measures_closest_approach_in_closed_form():
    """A straight path past a point at height h has closest approach h (to a millimetre of sampling)."""
    t = np.linspace(-1, 1, 2001)[:, None]
    path = np.hstack([t, np.zeros_like(t), np.zeros_like(t)])  # (N, 3) along x, 1 mm steps
    points = np.array([[0.3, 0.02, 0.0], [0.0, 0.0, 0.05], [2.0, 0.0, 0.0]])
    np.testing.assert_allclose(closest(path, points), [0.02, 0.05, 1.0], atol=1e-12)
    np.testing.assert_allclose(closest(np.stack([path, path + [0, 0, 0.05]]), points)[:, 1], [0.05, 0.0], atol=1e-12)
