"""The self-refinement loop of a study: B runs of reward-weighted EM (eq. 3, with the study's
update rule, ``studies.pipeline.rule``) in lockstep, one trial per run per iteration.

:meth:`Refinement.run` is a plain ask/tell loop (as pycma's); what a study does besides the method
(record the trials, save checkpoints, stop on a request) it is given as callbacks, so that this
module knows nothing of files or signals.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from policy import RewardWeightedEM
from studies.pipeline.exploration import exploration_units
from studies.pipeline.problem import Evaluation, Problem
from studies.pipeline.rule import PRESETS, UpdateRule

@dataclass(frozen=True)
class RefinementSettings:
    runs: int
    iterations: int
    best: int  # M
    initial_exploration: float  # std in units of (duration for t, rest length for q)
    min_exploration: float
    rule: UpdateRule = PRESETS["paper"]  # how eq. 3 weighs and ranks the elites


@dataclass
class RefinementResult:
    initial_theta: np.ndarray  # (dim,)
    initial: Evaluation  # B = 1
    final_thetas: np.ndarray  # (B, dim) best policy of each run
    final: Evaluation  # B runs
    curve: np.ndarray  # (B, iterations) return of each trial
    drift: dict[str, np.ndarray] | None = None  # largest locked-task drift of every trial of each run: name → (B,)


def _accumulate(name: str, so_far: np.ndarray, trial: np.ndarray) -> np.ndarray:
    """Counts (names ending in ``_steps``) add up over trials; magnitudes keep their largest value."""
    return so_far + trial if name.endswith("_steps") else np.maximum(so_far, trial)


@dataclass
class Progress:
    """What a refinement has finished: enough to continue it bit for bit (a checkpoint)."""

    iteration: int  # iterations done
    search: dict  # RewardWeightedEM.state()
    curve: np.ndarray  # (B, iterations) returns, filled up to ``iteration``
    drift: dict[str, np.ndarray] | None


class Refinement:
    """B runs of the self-refinement, advanced one iteration (one trial per run) at a time."""

    def __init__(self, problem: Problem, settings: RefinementSettings, seeds: list[np.random.SeedSequence],
                 progress: Progress | None = None, threads: int | None = None):
        """``progress``: a checkpoint to continue from. ``threads``: what the compiled rollouts may use
        (default: every CPU); the numbers do not depend on it."""
        self.problem, self.settings, self.threads = problem, settings, threads
        runs = len(seeds)
        self.theta0 = problem.policy.encode()
        units = exploration_units(problem)
        self.search = RewardWeightedEM(
            self.theta0,
            initial_std=settings.initial_exploration * units,
            min_std=settings.min_exploration * units,
            n_best=settings.best,
            runs=runs,
            seeds=seeds,
            options=settings.rule.search,
            phases=problem.policy.n_components,
            shape=settings.rule.exploration.shape(problem),
        )
        self.initial = problem.evaluate(self.theta0[None], threads)
        self.ranking_of = settings.rule.ranking
        self.initial_passes = problem.pass_terms(self.initial.tracked) if self.ranking_of.counts_passes else None
        if progress is None:
            returns, phase_returns = self.ranking(self.initial)
            feasible = self.ranking_of.feasible(problem, self.initial)
            self.search.tell(np.tile(self.theta0, (runs, 1)), np.repeat(returns, runs), np.repeat(phase_returns, runs, axis=0),
                             None if feasible is None else np.repeat(feasible, runs))
            self.iteration = 0
            self.curve = np.zeros((runs, settings.iterations))
            self.drift = None if self.initial.drift is None else {k: np.repeat(v, runs) for k, v in self.initial.drift.items()}
        else:
            if progress.curve.shape != (runs, settings.iterations):
                raise ValueError(f"checkpoint is for {progress.curve.shape[0]} runs × {progress.curve.shape[1]} iterations, "
                                 f"this study has {runs} × {settings.iterations}")
            self.search.restore(progress.search)
            self.iteration, self.curve = progress.iteration, progress.curve.copy()
            self.drift = None if progress.drift is None else {k: v.copy() for k, v in progress.drift.items()}

    def ranking(self, trials: Evaluation) -> tuple[np.ndarray, np.ndarray]:
        """What the search ranks trials by, (B,) and per phase (B, K): the rule's ``Ranking``."""
        return self.ranking_of.rank(self.problem, self.initial, trials, self.initial_passes)

    @property
    def done(self) -> bool:
        return self.iteration >= self.settings.iterations

    def sampling_mean(self) -> Evaluation:
        """The rollout of every run's Θ̂ (eq. 3), the mean the next :meth:`step` samples its trials around."""
        return self.problem.evaluate(self.search.mean, self.threads)

    def step(self) -> Evaluation:
        """One iteration: sample a policy per run, roll it out, update each run (eq. 3)."""
        thetas = self.search.ask()
        trials = self.problem.evaluate(thetas, self.threads)
        self.search.tell(thetas, *self.ranking(trials), self.ranking_of.feasible(self.problem, trials))
        self.curve[:, self.iteration] = trials.returns
        if self.drift is not None and trials.drift is not None:
            drift = trials.drift
            self.drift = {k: _accumulate(k, v, drift[k]) for k, v in self.drift.items()}
        self.iteration += 1
        return trials

    def run(self, trials: Callable[[int, Evaluation], None] | None = None,
            checkpoint: Callable[[Progress, int], None] | None = None, checkpoint_every: int | None = None,
            stop: Callable[[], bool] | None = None, before: Callable[[int], None] | None = None) -> None:
        """Iterate until every iteration is done or ``stop()`` says to stop (it is asked before each).

        ``before(iteration)`` is called as each iteration begins (the search's Θ̂ is the one its
        trials are sampled around); ``trials(iteration, evaluation)`` is told the trials of each
        iteration as it ends; ``checkpoint(progress, since)`` is given the progress every
        ``checkpoint_every`` iterations (None: never in between) and once more when the loop ends,
        with ``since``, the iteration of the one before it (the iterations [since,
        progress.iteration) are new); not when no iteration was done."""
        saved = self.iteration
        while not self.done and not (stop is not None and stop()):
            if before is not None:
                before(self.iteration)
            evaluation = self.step()
            if trials is not None:
                trials(self.iteration - 1, evaluation)
            if (checkpoint is not None and checkpoint_every is not None and self.iteration - saved >= checkpoint_every
                    and not self.done):
                checkpoint(self.progress(), saved)
                saved = self.iteration
        if checkpoint is not None and self.iteration > saved:
            checkpoint(self.progress(), saved)

    def progress(self) -> Progress:
        return Progress(self.iteration, self.search.state(), self.curve.copy(),
                        None if self.drift is None else {k: v.copy() for k, v in self.drift.items()})

    def result(self) -> RefinementResult:
        """The initial policy and the best policy found so far by each run (partial if not done)."""
        final_thetas, _ = self.search.best
        return RefinementResult(self.theta0, self.initial, final_thetas, self.problem.evaluate(final_thetas, self.threads),
                                self.curve[:, : self.iteration].copy(), self.drift)
