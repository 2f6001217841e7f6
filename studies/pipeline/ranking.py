"""What a trial is worth to the search: its return (eq. 3), or a relative credit of its reward terms
against the initial policy's, optionally with its via-points' closest passes as more terms."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from studies.pipeline.problem import Evaluation, Problem


MAX_WEIGHT = 1000.0  # a pass term's weight: the return's terms are of order 1–200; more overflows the credit
MIN_CREDIT_POWER = -30.0  # a ratio at the floor (1e-3) to this power is 1e90; to −1000, inf


def _is_weight(value: object) -> bool:
    """A finite int or float (not a bool) in [0, MAX_WEIGHT]."""
    return (isinstance(value, (int, float)) and not isinstance(value, bool) and bool(np.isfinite(value))
            and bool(0 <= value <= MAX_WEIGHT))


def _is_credit_power(power: object) -> bool:
    """A power the relative credit accepts: a number in [MIN_CREDIT_POWER, 1] (1 is the return itself)."""
    return bool(isinstance(power, (int, float, np.floating)) and not isinstance(power, bool) and np.isfinite(power)
                and MIN_CREDIT_POWER <= power <= 1)


def relative_credit(terms: np.ndarray, reference: np.ndarray, floor: float = 1e-3, power: float = 0.0) -> np.ndarray:
    """Σ_j R⁰_j u(R_j / R⁰_j): each candidate's term R_j counts by its change relative to the
    reference R⁰_j, weighted by R⁰_j, through u(x) = (x^p − 1)/p, and u(x) = ln x for p = 0.
    terms (..., P), reference (..., P) broadcastable → (...).

    Near the reference it ranks like Σ_j R_j (they agree to first order, for every p), but it ranks
    like the weighted power mean (Σ_j R⁰_j x_j^p)^(1/p) of the ratios x_j = R_j / R⁰_j (for p = 0
    their weighted geometric mean Π_j x_j^(R⁰_j)), so that one term's large absolute gain cannot pay
    for another's large relative loss. The lower the power, the more a loss counts against a gain:
    p = 1 is the return itself (Σ_j R_j − R⁰_j), p = 0 the geometric mean, p = −1 the harmonic mean.
    Terms (and reference terms) below ``floor`` × Σ_j R⁰_j are held at that floor: a candidate that
    hardly counts (an irrelevant via-point) cannot swing the ranking by tiny changes."""
    terms, reference = np.asarray(terms, dtype=float), np.asarray(reference, dtype=float)
    if np.any(terms < 0) or np.any(reference < 0):
        raise ValueError("relative credit needs non-negative reward terms (the candidates' values are in [0, 1])")
    if not _is_credit_power(power):
        raise ValueError(f"the power of the relative credit must be a number in [{MIN_CREDIT_POWER:g}, 1] (1: the return "
                         f"itself), got {power!r}")
    least = np.maximum(floor * np.sum(reference, axis=-1, keepdims=True), np.finfo(float).tiny)
    held = np.maximum(reference, least)
    ratio = np.maximum(terms, least) / held
    if power == 0:
        return np.sum(held * np.log(ratio), axis=-1)
    return np.sum(held * (ratio**power - 1.0), axis=-1) / power


@dataclass(frozen=True)
class Ranking:
    """What the search ranks a trial (and each phase of it) by.

    relative : False: its return (eq. 3). True: :func:`relative_credit` of its reward terms
        R_j = Σ_t μ̂^r_tj r_tj (per phase: Σ_t h_i(t) μ̂^r_tj r_tj) against the initial policy's, so
        that no reward the profile marks as relevant is traded for another.
    credit_power : the power p of the relative credit (0: weighted geometric mean of the terms'
        ratios to the initial policy's; −1: their harmonic mean, where a loss counts more).
    pass_credit : 0, or a weight w: one more term w · m_j exp(−α d*_j) per via-point (m_j its profile
        mass, d*_j the tracked point's closest approach; ``Problem.pass_terms``). The return hardly
        sees how close a path that sweeps past a via-point comes to it; this term does.
    pass_guard : 0, or a weight w: one more term w · m_j exp(−α max(d*_j, d⁰_j)) per via-point, the
        closest pass capped at the initial policy's d⁰_j: a trial passing a via-point farther than the
        transferred policy loses credit, one passing closer gains none. It keeps a search from trading
        a pass for lingering near the via-point, where eq. 4 is flat and the return still grows.
    limits : True: a trial whose motion takes a module outside the robot's stretch limits at any step
        is infeasible: it ranks below every trial within them, whatever its value, and is a run's
        final policy only if the run found no feasible one (``RewardWeightedEM.tell``'s
        ``feasible``). False: the limits are ignored, as in the paper.
    contact : True: a trial whose body touches an obstacle at any step (an obstacle candidate's reward
        is 0 at some step) is infeasible in the same way, below every contact-free trial whatever its
        value; with ``limits`` too, a trial in contact within the limits still ranks above one beyond
        them (:meth:`feasible`'s tiers). False: contact only lowers the return through the obstacle
        candidate (eq. 3).
    """

    relative: bool = False
    credit_power: float = 0.0
    pass_credit: float = 0.0
    pass_guard: float = 0.0
    limits: bool = True
    contact: bool = False

    def __post_init__(self) -> None:
        for name in ("relative", "limits", "contact"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if not _is_credit_power(self.credit_power):
            raise ValueError(f"credit_power must be a number in [{MIN_CREDIT_POWER:g}, 1], got {self.credit_power!r}")
        if self.credit_power != 0 and not self.relative:
            raise ValueError("credit_power is the power of the relative credit: it needs relative = true")
        for name in ("pass_credit", "pass_guard"):
            value = getattr(self, name)
            if not _is_weight(value):
                raise ValueError(f"{name} must be a weight in [0, {MAX_WEIGHT:g}] (0: off), got {value!r}")
            if value and not self.relative:
                raise ValueError(f"{name} adds terms to the relative credit: it needs relative = true")

    def feasible(self, problem: Problem, trials: Evaluation) -> np.ndarray | None:
        """How feasible each trial (B,) is, for the search to prefer the higher: with ``limits``,
        within the robot's limits; with ``contact``, free of contact; with both, three tiers (2: both,
        1: within the limits in contact, 0: beyond the limits: a motion the robot cannot make is worse
        than one that touches); None with neither (all alike)."""
        if not self.contact:
            return problem.within_limits(trials) if self.limits else None
        free = problem.contact_free_trials(trials)
        return problem.within_limits(trials).astype(np.int64) * (1 + free) if self.limits else free

    @property
    def counts_passes(self) -> bool:
        return bool(self.pass_credit or self.pass_guard)

    def rank(self, problem: Problem, initial: Evaluation, trials: Evaluation,
             initial_passes: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Values (B,) and per phase (B, K) of ``trials`` against the ``initial`` policy (B = 1);
        ``initial_passes``: ``problem.pass_terms(initial.tracked)``, computed once by the caller."""
        if not self.relative:
            return trials.returns, trials.phase_returns
        terms, phase_terms = [trials.terms], [trials.phase_terms]
        reference, phase_reference = [initial.terms[0]], [initial.phase_terms[0]]
        if self.counts_passes:  # each via-point's closest pass counts as one more term
            passes, phase_passes = problem.pass_terms(trials.tracked)
            first, first_phases = initial_passes if initial_passes is not None else problem.pass_terms(initial.tracked)
            for weight, capped in ((self.pass_credit, False), (self.pass_guard, True)):
                if weight:  # the guard caps each pass at the initial policy's: a closer pass gains nothing
                    terms.append(weight * (np.minimum(passes, first) if capped else passes))
                    phase_terms.append(weight * (np.minimum(phase_passes, first_phases) if capped else phase_passes))
                    reference.append(weight * first[0])
                    phase_reference.append(weight * first_phases[0])
        power = self.credit_power
        return (relative_credit(np.concatenate(terms, -1), np.concatenate(reference, -1), power=power),
                relative_credit(np.concatenate(phase_terms, -1), np.concatenate(phase_reference, -1), power=power))
