"""The self-refinement loop of a study: B runs of reward-weighted EM (eq. 3, or a variant of its
update: ``policy.refine.UpdateRule``) in lockstep."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from policy import PAPER_RULE, RULES, RewardWeightedEM, UpdateRule, relative_credit
from studies.pipeline.problem import Evaluation, Problem
from studies.pipeline.scene import StudySection, count, one_of, positive, scene_field


# The update rules of the studies unless the scene or the command line names another (README,
# "Update rules"). Both rank trials by a relative credit of their reward terms of negative power (a
# weighted power mean of each term's ratio to the initial policy's: no relevant reward is traded
# for another), follow a trial that failed to enter the elites with its mirror image (they reach
# CMA-ES's return in fewer trials), and explore the robot's redundancy wider (the body's shape
# changes, the tracked point's path hardly). The tip studies: the harmonic credit (p = −1), per
# phase with rank weights, a noise-free trial of the mean every 10th iteration, the success rule
# shrinking each phase's floor Σ0 once few trials enter its elites, and redundancy 10 times wider.
# The tip-locked studies, whose rollout couples the phases through the integration: exponentiated
# weights on the whole trial, the credit of power −3, where a via-point's loss weighs more, the pass
# guard (a trial passing a relevant via-point farther than the initial policy loses credit: there
# the usual miss was a path lingering near a via-point, which the return pays for), and redundancy
# 6 times wider (the lock leaves fewer redundant directions; 3 held fewer claims with 4 modules, 10 climbed slower). Every choice
# measured on the suite and on scenes it never saw (docs/refinement.md).
DEFAULT_RULE = "harmonic_phase_nullspace"
DEFAULT_LOCKED_RULE = "power3_guarded"


def update_rule(name: str, beta: float | None = None) -> UpdateRule:
    """A rule of ``policy.refine.RULES`` by name, with another β for an exponential weighting."""
    rule = RULES[name]
    return rule if beta is None or rule.weighting != "exponential" else replace(rule, beta=beta)


@dataclass(frozen=True, kw_only=True)
class RefinementKeys(StudySection):
    """The refinement's keys of a study's scene section (``[refinement]``, ``[midpoint]``, ...): a
    study section that derives from this class has them without declaring them."""

    best: int = scene_field(count)  # M
    runs: int = scene_field(count)
    iterations: int = scene_field(count)
    initial_exploration: float = scene_field(positive)  # std of the first samples, in rest lengths (q) and durations (t)
    min_exploration: float = scene_field(positive)  # std of Σ0, same units
    rule: str = scene_field(one_of(RULES), DEFAULT_RULE)  # update rule (policy.refine.RULES); optional
    rule_beta: float | None = scene_field(positive, None)  # β of an exponential weighting; optional (default: the rule's own)


@dataclass(frozen=True, kw_only=True)
class LockedRefinementKeys(RefinementKeys):
    """The same keys for a tip-locked study, whose default rule is :data:`DEFAULT_LOCKED_RULE`."""

    rule: str = scene_field(one_of(RULES), DEFAULT_LOCKED_RULE)


@dataclass(frozen=True)
class RefinementSettings:
    runs: int
    iterations: int
    best: int  # M
    initial_exploration: float  # std in units of (duration for t, rest length for q)
    min_exploration: float
    rule: UpdateRule = PAPER_RULE  # how eq. 3 weighs and ranks the elites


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


def exploration_shape(problem: Problem, gamma: float) -> np.ndarray:
    """The (dim, dim) shape S of the exploration noise (Σ → S Σ Sᵀ) for ``nullspace_exploration`` γ.

    For each component i of the policy, at its mean configuration q_i, the Jacobian J_i of what the
    configuration must hold (``Problem.held_jacobian``: the tracked point, and a locked task where
    there is one) splits the output mean's noise into the part that moves those (J_i⁺ J_i) and the
    redundant rest (I − J_i⁺ J_i), which only changes the body's shape: the rest is widened by γ,
    S_i = J_i⁺ J_i + γ (I − J_i⁺ J_i). J_i S_i = J_i, so the tracked point's own spread is the
    isotropic noise's. The a_i,1 parameters keep their noise."""
    policy = problem.policy
    maps = []
    for mean in policy.gmm.means[:, policy.n_inputs :]:
        jacobian = problem.held_jacobian(mean)  # (m, 3n)
        moving = np.linalg.pinv(jacobian) @ jacobian
        maps.append(moving + gamma * (np.eye(len(mean)) - moving))
    return policy.output_mean_transform(np.stack(maps))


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
                 progress: Progress | None = None):
        self.problem, self.settings = problem, settings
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
            rule=settings.rule,
            phases=problem.policy.n_components,
            shape=exploration_shape(problem, settings.rule.nullspace_exploration) if settings.rule.nullspace_exploration != 1 else None,
        )
        self.initial = problem.evaluate(self.theta0[None])
        rule = settings.rule
        self.initial_passes = problem.pass_terms(self.initial.tracked) if rule.pass_credit or rule.pass_guard else None
        if progress is None:
            returns, phase_returns = self.ranking(self.initial)
            self.search.tell(np.tile(self.theta0, (runs, 1)), np.repeat(returns, runs), np.repeat(phase_returns, runs, axis=0))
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
        """What the search ranks trials by, (B,) and per phase (B, K): their returns (eq. 3), or with
        a relative rule the relative credit of their reward terms against the initial policy's (with
        the rule's ``pass_credit``, and of their via-points' closest passes; with its ``pass_guard``,
        and of those passes capped at the initial policy's: ``Problem.pass_terms``)."""
        rule = self.settings.rule
        if not rule.relative:
            return trials.returns, trials.phase_returns
        terms, phase_terms = [trials.terms], [trials.phase_terms]
        reference, phase_reference = [self.initial.terms[0]], [self.initial.phase_terms[0]]
        if self.initial_passes is not None:  # each via-point's closest pass counts as one more term
            passes, phase_passes = self.problem.pass_terms(trials.tracked)
            initial, initial_phases = self.initial_passes
            for weight, capped in ((rule.pass_credit, False), (rule.pass_guard, True)):
                if weight:  # the guard caps each pass at the initial policy's: a closer pass gains nothing
                    terms.append(weight * (np.minimum(passes, initial) if capped else passes))
                    phase_terms.append(weight * (np.minimum(phase_passes, initial_phases) if capped else phase_passes))
                    reference.append(weight * initial[0])
                    phase_reference.append(weight * initial_phases[0])
        power = rule.credit_power
        return (relative_credit(np.concatenate(terms, -1), np.concatenate(reference, -1), power=power),
                relative_credit(np.concatenate(phase_terms, -1), np.concatenate(phase_reference, -1), power=power))

    @property
    def done(self) -> bool:
        return self.iteration >= self.settings.iterations

    def step(self) -> Evaluation:
        """One iteration: sample a policy per run, roll it out, update each run (eq. 3)."""
        thetas = self.search.ask()
        trials = self.problem.evaluate(thetas)
        self.search.tell(thetas, *self.ranking(trials))
        self.curve[:, self.iteration] = trials.returns
        if self.drift is not None:
            self.drift = {k: _accumulate(k, v, trials.drift[k]) for k, v in self.drift.items()}
        self.iteration += 1
        return trials

    def progress(self) -> Progress:
        return Progress(self.iteration, self.search.state(), self.curve.copy(),
                        None if self.drift is None else {k: v.copy() for k, v in self.drift.items()})

    def result(self) -> RefinementResult:
        """The initial policy and the best policy found so far by each run (partial if not done)."""
        final_thetas, _ = self.search.best
        return RefinementResult(self.theta0, self.initial, final_thetas, self.problem.evaluate(final_thetas),
                                self.curve[:, : self.iteration].copy(), self.drift)


def refine(
    problem: Problem,
    settings: RefinementSettings,
    seeds: list[np.random.SeedSequence],
    on_trials: Callable[[int, Evaluation], None] | None = None,
) -> RefinementResult:
    """Run ``len(seeds)`` independent refinements from the transferred policy, one trial each per iteration."""
    refinement = Refinement(problem, settings, seeds)
    while not refinement.done:
        trials = refinement.step()
        if on_trials is not None:
            on_trials(refinement.iteration - 1, trials)
    return refinement.result()
