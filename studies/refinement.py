"""The self-refinement loop of a study: B runs of reward-weighted EM (eq. 3) in lockstep."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from policy import RewardWeightedEM
from studies.problem import Evaluation, Problem


@dataclass(frozen=True)
class RefinementSettings:
    runs: int
    iterations: int
    best: int  # M
    initial_exploration: float  # std in units of (duration for t, rest length for q)
    min_exploration: float


@dataclass
class RefinementResult:
    initial_theta: np.ndarray  # (dim,)
    initial: Evaluation  # B = 1
    final_thetas: np.ndarray  # (B, dim) best policy of each run
    final: Evaluation  # B runs
    curve: np.ndarray  # (B, iterations) return of each trial
    drift: dict[str, np.ndarray] | None = None  # largest locked-task drift of every trial of each run: name → (B,)


def exploration_units(problem: Problem) -> np.ndarray:
    """Per-parameter unit of exploration: the duration for time, the module rest length for q."""
    duration = float(problem.t[-1] - problem.t[0])
    return problem.policy.parameter_scale(input_scale=duration, output_scale=problem.robot.rest_length)


def _accumulate(name: str, so_far: np.ndarray, trial: np.ndarray) -> np.ndarray:
    """Counts (names ending in ``_steps``) add up over trials; magnitudes keep their largest value."""
    return so_far + trial if name.endswith("_steps") else np.maximum(so_far, trial)


def refine(
    problem: Problem,
    settings: RefinementSettings,
    seeds: list[np.random.SeedSequence],
    on_trials: Callable[[int, Evaluation], None] | None = None,
    on_iteration: Callable[[int], None] | None = None,
) -> RefinementResult:
    """Run ``len(seeds)`` independent refinements from the transferred policy, one trial each per iteration."""
    runs = len(seeds)
    theta0 = problem.policy.encode()
    units = exploration_units(problem)
    search = RewardWeightedEM(
        theta0,
        initial_std=settings.initial_exploration * units,
        min_std=settings.min_exploration * units,
        n_best=settings.best,
        runs=runs,
        seeds=seeds,
    )
    initial = problem.evaluate(theta0[None])
    search.tell(np.tile(theta0, (runs, 1)), np.repeat(initial.returns, runs))
    curve = np.empty((runs, settings.iterations))
    drift = None if initial.drift is None else {k: np.repeat(v, runs) for k, v in initial.drift.items()}
    for iteration in range(settings.iterations):
        thetas = search.ask()
        trials = problem.evaluate(thetas)
        search.tell(thetas, trials.returns)
        curve[:, iteration] = trials.returns
        if drift is not None:
            drift = {k: _accumulate(k, v, trials.drift[k]) for k, v in drift.items()}
        if on_trials is not None:
            on_trials(iteration, trials)
        if on_iteration is not None:
            on_iteration(iteration)
    final_thetas, _ = search.best
    return RefinementResult(theta0, initial, final_thetas, problem.evaluate(final_thetas), curve, drift)
