"""Self-refinement of a GMM policy by reward-weighted EM (Section II-B, eq. 3).

The policy is Ω^q, a GMM over [x, q]; its parameters Θ = {μ_i^qO, a_i,1} are the output parts of
the centres and the first eigencomponent of each covariance, Σ_i = A_i A_iᵀ with A_i ordered by
decreasing eigenvalue. :class:`RewardWeightedEM` is an ask/tell optimiser (as in pycma) that runs
B independent runs in lockstep on arrays ``(B, dim)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from policy.gmm import GMM, gmr, responsibilities


class GMMPolicy:
    """Encode a fitted Ω^q as a vector Θ and decode any Θ back to a GMM with SPD covariances.

    Decoding writes Σ_i = F_i + a_i,1 a_i,1ᵀ with the fixed part F_i = Σ_(k≥2) a_i,k a_i,kᵀ +
    λ_i,min v_i,1 v_i,1ᵀ, which is positive definite; the encoded a_i,1 = √(λ_i,1 − λ_i,min) v_i,1,
    so that decode(encode()) gives back Σ_i. Priors and the input parts of the centres stay fixed.
    """

    def __init__(self, gmm: GMM):
        self.gmm = gmm
        self.n_inputs = gmm.n_inputs
        K, D = gmm.means.shape
        self.n_components, self.n_dims, self.n_outputs = K, D, D - gmm.n_inputs
        eigenvalues, eigenvectors = np.linalg.eigh(gmm.covariances)  # ascending
        smallest = eigenvalues[:, :1]
        v1 = eigenvectors[:, :, -1]
        rest = eigenvectors[:, :, :-1] * eigenvalues[:, None, :-1]
        self.fixed_covariance = rest @ eigenvectors[:, :, :-1].transpose(0, 2, 1) + smallest[:, :, None] * (
            v1[:, :, None] * v1[:, None, :]
        )
        self.initial_eigencomponent = np.sqrt(eigenvalues[:, -1:] - smallest) * v1  # (K, D)

    @property
    def dim(self) -> int:
        """Number of policy parameters: K · (O + D)."""
        return self.n_components * (self.n_outputs + self.n_dims)

    def encode(self) -> np.ndarray:
        """Θ of the fitted GMM, (dim,): per component [μ_i^O (O), a_i,1 (D)]."""
        parts = np.concatenate([self.gmm.means[:, self.n_inputs :], self.initial_eigencomponent], axis=1)
        return parts.reshape(-1)

    def parameter_scale(self, input_scale: float, output_scale: float) -> np.ndarray:
        """Per-parameter unit (dim,) for exploration noise: ``output_scale`` for output coordinates
        (e.g. metres of q), ``input_scale`` for the input coordinates of a_i,1 (e.g. seconds)."""
        per_component = np.concatenate(
            [np.full(self.n_outputs, output_scale), np.full(self.n_inputs, input_scale), np.full(self.n_outputs, output_scale)]
        )
        return np.tile(per_component, self.n_components)

    def output_mean_transform(self, maps: np.ndarray) -> np.ndarray:
        """The (dim, dim) map of Θ that applies ``maps[i]`` (K, O, O) to component i's output mean μ_i^O
        and leaves its a_i,1 as it is: block-diagonal per component."""
        K, O, D = self.n_components, self.n_outputs, self.n_dims
        maps = np.asarray(maps, dtype=float)
        if maps.shape != (K, O, O):
            raise ValueError(f"output maps must be ({K}, {O}, {O}), one per component, got {maps.shape}")
        transform = np.eye(self.dim)
        for i in range(K):
            start = i * (O + D)
            transform[start : start + O, start : start + O] = maps[i]
        return transform

    def decode(self, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Θ (B, dim) → priors (B, K), means (B, K, D), covariances (B, K, D, D), all SPD."""
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        if thetas.shape[1] != self.dim:
            raise ValueError(f"policy parameters must have {self.dim} entries, got {thetas.shape[1]}")
        B, K, O = len(thetas), self.n_components, self.n_outputs
        parts = thetas.reshape(B, K, O + self.n_dims)
        means = np.concatenate(
            [np.broadcast_to(self.gmm.means[:, : self.n_inputs], (B, K, self.n_inputs)), parts[:, :, :O]], axis=2
        )
        a1 = parts[:, :, O:]
        covariances = self.fixed_covariance[None] + a1[..., :, None] * a1[..., None, :]
        priors = np.broadcast_to(self.gmm.priors, (B, K))
        return priors, means, covariances

    def decode_gmm(self, theta: np.ndarray) -> GMM:
        """One Θ (dim,) as a :class:`GMM`."""
        priors, means, covariances = self.decode(theta)
        return GMM(priors[0].copy(), means[0], covariances[0], self.n_inputs)

    def rollout(self, thetas: np.ndarray, context: np.ndarray) -> np.ndarray:
        """q(x) by GMR for each Θ: thetas (B, dim), context (N, I) → (B, N, O)."""
        context = np.asarray(context, dtype=float)
        context = context[:, None] if context.ndim == 1 else context
        mean, _ = gmr(*self.decode(thetas), context, self.n_inputs, with_covariance=False)
        return mean

    def phase_weights(self, thetas: np.ndarray, context: np.ndarray) -> np.ndarray:
        """h_i(x) of each component of each Θ along the context: thetas (B, dim), context (N, I) → (B, K, N)."""
        context = np.asarray(context, dtype=float)
        context = context[:, None] if context.ndim == 1 else context
        return responsibilities(*self.decode(thetas), context, self.n_inputs)


def _spawn(seeds: int | Sequence[np.random.SeedSequence], runs: int) -> list[np.random.Generator]:
    if isinstance(seeds, (int, np.integer)):
        sequences = np.random.SeedSequence(int(seeds)).spawn(runs)
    else:
        sequences = list(seeds)
        if len(sequences) != runs:
            raise ValueError(f"need one seed sequence per run ({runs}), got {len(sequences)}")
    return [np.random.default_rng(sequence) for sequence in sequences]


WEIGHTINGS = ("proportional", "exponential", "rank")


def _is_number_at_least(value: object, least: float) -> bool:
    """A finite int or float (not a bool) ≥ ``least``: what a rule's weights and widths accept."""
    return (isinstance(value, (int, float)) and not isinstance(value, bool) and bool(np.isfinite(value))
            and value >= least)


def _is_credit_power(power: float) -> bool:
    """A power the relative credit accepts: finite and ≤ 1 (1 is the return itself)."""
    return bool(np.isfinite(power) and power <= 1)


def relative_credit(terms: np.ndarray, reference: np.ndarray, floor: float = 1e-3, power: float = 0.0) -> np.ndarray:
    """Σ_j R⁰_j u(R_j / R⁰_j): each candidate's term R_j counts by its change relative to the
    reference R⁰_j, weighted by R⁰_j, through u(x) = (x^p − 1)/p, and u(x) = ln x for p = 0.
    terms (..., P), reference (..., P) broadcastable → (...).

    Near the reference it ranks like Σ_j R_j (they agree to first order, for every p), but it ranks
    like the weighted power mean (Σ_j R⁰_j x_j^p)^(1/p) of the ratios x_j = R_j / R⁰_j (for p = 0
    their weighted geometric mean Π_j x_j^(R⁰_j)), so that one term's large absolute gain cannot pay
    for another's large relative loss: every term has to grow with the others. The lower the power,
    the more a loss counts against a gain: p = 1 is the return itself (Σ_j R_j − R⁰_j), p = 0 the
    geometric mean, p = −1 the harmonic mean, p → −∞ the smallest ratio. Terms (and reference terms)
    below ``floor`` × Σ_j R⁰_j are held at that floor: a candidate that hardly counts (an irrelevant
    via-point, a profile near 0) cannot swing the ranking by tiny changes."""
    terms, reference = np.asarray(terms, dtype=float), np.asarray(reference, dtype=float)
    if np.any(terms < 0) or np.any(reference < 0):
        raise ValueError("relative credit needs non-negative reward terms (the candidates' values are in [0, 1])")
    if not _is_credit_power(power):
        raise ValueError(f"the power of the relative credit must be a number ≤ 1 (1: the return itself), got {power!r}")
    least = np.maximum(floor * np.sum(reference, axis=-1, keepdims=True), np.finfo(float).tiny)
    held = np.maximum(reference, least)
    ratio = np.maximum(terms, least) / held
    if power == 0:
        return np.sum(held * np.log(ratio), axis=-1)
    return np.sum(held * (ratio**power - 1.0), axis=-1) / power


@dataclass(frozen=True)
class UpdateRule:
    """How the search weighs its elites (eq. 3) and which return ranks them.

    weighting : "proportional", w_m = R_m / Σ R (the paper's eq. 3); "exponential",
        w_m ∝ exp(β (R_m − R_max) / (R_max − R_min)) over the elites (PI²/PoWER style: the weights
        follow the spread of the elites' returns, not their size); or "rank", CMA-ES's recombination
        weights on the elites: w_m ∝ ln(μ + ½) − ln m for the m-th best, m ≤ μ = ⌊M/2⌋ (at least 1),
        0 for the rest. They depend on the order of the returns only, so a large term of the return,
        like the obstacle's, cannot flatten them.
    per_phase : False: one elite set ranked by the whole return R. True: context-dependent credit:
        each component i of the policy keeps its own elite set of its own parameters, ranked by its
        phase return R_i = Σ_t h_i(t) r̄(t) (h_i its time window: the GMR responsibility of the
        initial policy; r̄ the profile-weighted reward), and its parameters follow eq. 3 on those elites.
    beta : β of the exponential weighting.
    mean_every : 0 (the paper: every trial is sampled), or k: every k-th trial is the current Θ̂
        itself, without exploration noise. The weighted mean of the elites averages their noise
        away (what evolution strategies call genetic repair), so it is often better than any
        sample; tried every k-th time it can become the best policy found.
    relative : False: trials are ranked by their return (eq. 3). True: by :func:`relative_credit`
        of their reward terms R_j = Σ_t μ̂^r_tj r_tj (per phase: Σ_t h_i(t) μ̂^r_tj r_tj) against
        the initial policy's, so that no reward the profile marks as relevant is traded for
        another. Needs a weighting that accepts negative values (not "proportional").
    credit_power : the power p of the relative credit (:func:`relative_credit`): 0, the weighted
        geometric mean of the terms' ratios to the initial policy's; −1, their harmonic mean, where
        a term's loss counts more against another's gain.
    mirror : False: every trial is a new sample. True: mirrored sampling with sequential selection
        (as in evolution strategies): after a trial Θ̂ + d that did not enter the elite set (of its
        phase), the next trial is its mirror image Θ̂ − d. Θ̂ is unchanged by such a trial, and
        where the return is locally linear the mirror of a worse step is a better one. Random
        numbers are drawn for a mirrored trial all the same, so a run's stream does not depend on it.
    adapt_floor : False: the minimum exploration Σ0 is fixed (eq. 3). True: the success rule of
        evolution strategies (Rechenberg's 1/5) shrinks it: each run (each phase) scales Σ0 by s²,
        s ← min(1, s · exp((1{entered} − ⅕) / (d (1 − ⅕)))) after each sampled trial, with
        1{entered} whether the trial entered the elites and d = 1 + n/2 for its n parameters. Once
        fewer than a fifth of the trials enter the elites, the search is no longer a random walk at
        the scene's Σ0 but closes in on the elites; s never exceeds 1, so Σ0 stays the largest floor,
        and never falls below 1/100 (:data:`SMALLEST_FLOOR_SCALE`), so Σ̂ stays positive definite.
    pass_credit : 0 (the return's terms only), or a weight w > 0: the relative credit also counts
        each via-point's closest pass, as one more term w · m_j exp(−α d*_j) per via-point (m_j its
        profile mass Σ_t μ̂^r_tj, d*_j its closest approach; per phase, within the phase's window;
        ``studies.pipeline.problem.Problem.pass_terms``). The return hardly sees how close a path that
        sweeps past a via-point comes to it; this credit does, at the cost of return. Needs
        ``relative``. Not a default: a search aimed at the closest-approach claims. It does not
        tell whether a scene's claims can be reached at all; ``ctxreward probe`` does.
    pass_guard : 0 (off), or a weight w > 0: the relative credit also counts each via-point's
        closest pass *capped at the initial policy's*, as one more term w · m_j exp(−α max(d*_j, d⁰_j))
        per via-point (m_j, d*_j as for ``pass_credit``; d⁰_j the initial policy's closest approach).
        A trial that passes a via-point farther than the transferred policy loses credit; one that
        passes closer gains none (the return's own terms pay for that). It keeps a search from
        trading a via-point's pass for lingering near it, where eq. 4 is flat and the return grows
        while the pass gets farther, without the pass credit's pull towards closer passes, which
        costs return. Needs ``relative``. Part of the tip-locked studies' default; see the README.
    nullspace_exploration : γ ≥ 1. 1: exploration noise of the same size in every direction of q
        (eq. 3's Σ). γ > 1: along the redundant directions of each component's mean configuration,
        those that leave the tracked point (and a locked task) where they are, the nullspace of their
        Jacobian, the noise is γ times wider (``studies.pipeline.refinement.exploration_shape``). A body that
        must clear an obstacle while its tip passes a via-point then explores the body's shape
        without losing the pass. The tip studies' default has γ = 10, the tip-locked studies' γ = 6
        (there the lock and the tracked point leave fewer redundant directions); see the README.
    """

    name: str
    weighting: str = "proportional"
    per_phase: bool = False
    beta: float = 10.0
    mean_every: int = 0
    relative: bool = False
    mirror: bool = False
    credit_power: float = 0.0
    adapt_floor: bool = False
    pass_credit: float = 0.0
    pass_guard: float = 0.0
    nullspace_exploration: float = 1.0

    def __post_init__(self) -> None:
        for flag in ("per_phase", "relative", "mirror", "adapt_floor"):
            if not isinstance(getattr(self, flag), (bool, np.bool_)):
                raise ValueError(f"{flag} must be true or false, got {getattr(self, flag)!r}")
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {self.weighting!r}")
        if not (np.isfinite(self.beta) and self.beta > 0):
            raise ValueError(f"beta must be a positive number, got {self.beta!r}")
        if not (isinstance(self.mean_every, int) and self.mean_every >= 0):
            raise ValueError(f"mean_every must be 0 (never) or a positive number of trials, got {self.mean_every!r}")
        if not (isinstance(self.credit_power, (int, float)) and _is_credit_power(self.credit_power)):
            raise ValueError(f"credit_power must be a number ≤ 1, got {self.credit_power!r}")
        if self.credit_power != 0 and not self.relative:
            raise ValueError("credit_power is the power of the relative credit: it needs relative=True")
        if self.relative and self.weighting == "proportional":
            raise ValueError("relative credit can be negative: use the exponential or rank weighting, not the proportional one")
        for weight in ("pass_credit", "pass_guard"):
            value = getattr(self, weight)
            if not _is_number_at_least(value, 0):
                raise ValueError(f"{weight} must be a weight ≥ 0 (0: off), got {value!r}")
            if value and not self.relative:
                raise ValueError(f"{weight} adds terms to the relative credit: it needs relative=True")
        gamma = self.nullspace_exploration
        if not _is_number_at_least(gamma, 1):
            raise ValueError(f"nullspace_exploration must be a number ≥ 1 (1: the same noise in every direction), got {gamma!r}")

    def weights(self, returns: np.ndarray) -> np.ndarray:
        """Normalised weights (..., M) of elites with returns (..., M); −inf marks an empty slot."""
        known = np.isfinite(returns)
        if self.weighting == "proportional":
            raw = np.where(known, returns, 0.0)
        elif self.weighting == "rank":
            mu = max(1, returns.shape[-1] // 2)  # the better half of the elites, as CMA-ES recombines
            position = np.argsort(np.argsort(-np.where(known, returns, -np.inf), axis=-1, kind="stable"), axis=-1)
            raw = np.where(known & (position < mu), np.log(mu + 0.5) - np.log(position + 1.0), 0.0)
        else:
            best = np.max(np.where(known, returns, -np.inf), axis=-1, keepdims=True)
            worst = np.min(np.where(known, returns, np.inf), axis=-1, keepdims=True)
            spread = np.where(best > worst, best - worst, 1.0)
            raw = np.where(known, np.exp(self.beta * (np.where(known, returns, best) - best) / spread), 0.0)
        total = raw.sum(axis=-1, keepdims=True)
        # All-zero returns carry no preference: weigh the known policies equally.
        return np.where(total > 0, raw / np.where(total > 0, total, 1.0), known / known.sum(axis=-1, keepdims=True))

    def settings(self) -> dict:
        """The rule as JSON values (summary.json's ``update_rule``)."""
        record: dict = {"name": self.name, "weighting": self.weighting, "per_phase": self.per_phase}
        if self.weighting == "exponential":
            record["beta"] = self.beta
        if self.mean_every:
            record["mean_every"] = self.mean_every
        if self.relative:
            record["relative"] = True
        if self.mirror:
            record["mirror"] = True
        if self.credit_power:
            record["credit_power"] = self.credit_power
        if self.adapt_floor:
            record["adapt_floor"] = True
        if self.pass_credit:
            record["pass_credit"] = self.pass_credit
        if self.pass_guard:
            record["pass_guard"] = self.pass_guard
        if self.nullspace_exploration != 1:
            record["nullspace_exploration"] = self.nullspace_exploration
        return record


PAPER_RULE = UpdateRule("paper")
RULES = {
    "paper": PAPER_RULE,  # eq. 3 exactly
    "exponentiated": UpdateRule("exponentiated", "exponential"),
    "phase": UpdateRule("phase", "exponential", per_phase=True),
    "phase_proportional": UpdateRule("phase_proportional", "proportional", per_phase=True),
    "ranked": UpdateRule("ranked", "rank"),
    "phase_ranked": UpdateRule("phase_ranked", "rank", per_phase=True),
    "phase_ranked_mean": UpdateRule("phase_ranked_mean", "rank", per_phase=True, mean_every=10),
    "relative": UpdateRule("relative", "exponential", relative=True),
    "relative_ranked": UpdateRule("relative_ranked", "rank", relative=True),
    "relative_mirrored": UpdateRule("relative_mirrored", "exponential", relative=True, mirror=True),
    "relative_phase_ranked_mean": UpdateRule("relative_phase_ranked_mean", "rank", per_phase=True, mean_every=10, relative=True),
    "harmonic_mirrored": UpdateRule("harmonic_mirrored", "exponential", relative=True, mirror=True, credit_power=-1.0),
    "power3_mirrored": UpdateRule("power3_mirrored", "exponential", relative=True, mirror=True, credit_power=-3.0),
    "harmonic_phase_ranked_mean": UpdateRule("harmonic_phase_ranked_mean", "rank", per_phase=True, mean_every=10, relative=True,
                                             credit_power=-1.0),
    "harmonic_phase_ranked_mean_mirrored": UpdateRule("harmonic_phase_ranked_mean_mirrored", "rank", per_phase=True,
                                                      mean_every=10, relative=True, credit_power=-1.0, mirror=True),
    "harmonic_phase_adaptive": UpdateRule("harmonic_phase_adaptive", "rank", per_phase=True, mean_every=10, relative=True,
                                          credit_power=-1.0, mirror=True, adapt_floor=True),
    # searches aimed at the closest-approach claims (not defaults; README, "Update rules")
    "harmonic_phase_pass": UpdateRule("harmonic_phase_pass", "rank", per_phase=True, mean_every=10, relative=True,
                                      credit_power=-1.0, mirror=True, adapt_floor=True, pass_credit=1.0),
    "power3_pass": UpdateRule("power3_pass", "exponential", relative=True, mirror=True, credit_power=-3.0, pass_credit=1.0),
    # the tip-locked default: power3_mirrored with the pass guard and the redundancy explored 6 times wider
    "power3_guarded": UpdateRule("power3_guarded", "exponential", relative=True, mirror=True, credit_power=-3.0, pass_guard=1.0,
                                 nullspace_exploration=6.0),
    # the tip default: harmonic_phase_adaptive exploring the tip's redundant directions 10 times wider
    "harmonic_phase_nullspace": UpdateRule("harmonic_phase_nullspace", "rank", per_phase=True, mean_every=10, relative=True,
                                           credit_power=-1.0, mirror=True, adapt_floor=True, nullspace_exploration=10.0),
}

SUCCESS_TARGET = 0.2  # the success rule's target rate of trials entering the elites (Rechenberg's 1/5)
SMALLEST_FLOOR_SCALE = 0.01  # its floor never shrinks below 1/100 of Σ0's std: with rank weights the
# elites' spread alone is singular (μ < n), so Σ0 keeps Σ̂ positive definite, however long the search


class RewardWeightedEM:
    """Reward-weighted EM policy search (eq. 3) with an ask/tell loop, B runs in lockstep.

    Parameters
    ----------
    mean : initial Θ̂, (dim,) shared by every run or (B, dim).
    initial_std : (dim,) standard deviations of the exploration until M policies are known.
    min_std : (dim,) standard deviations of the minimum exploration noise Σ_0 = diag(min_std²).
    n_best : M, the size of the ordered set of best policies used as importance sampling.
    runs : B. seeds : an int (spawns one stream per run) or B ``numpy.random.SeedSequence``.
    rule : the :class:`UpdateRule` (default: the paper's eq. 3).
    phases : with a per-phase rule, the number K of equal, contiguous blocks of Θ (one per
        policy component, as :class:`GMMPolicy` lays them out) that keep their own elites.

    Each run keeps its M best (Θ_m, R_m) found so far (per phase with a per-phase rule); after every
    ``tell`` its Θ̂ and Σ̂^Θ follow eq. 3 (Σ̂ = Σ_m w_m (Θ_m − Θ̂)(Θ_m − Θ̂)ᵀ + Σ_0, w_m from the
    rule; block-diagonal per phase). Until M policies are known, the exploration covariance stays
    diag(initial_std²). The paper's proportional weights need returns ≥ 0. With the rule's
    ``adapt_floor``, Σ_0 of each run and phase is scaled by ``floor_scale``² (B, blocks), ≤ 1.
    """

    def __init__(
        self,
        mean: np.ndarray,
        initial_std: np.ndarray,
        min_std: np.ndarray,
        n_best: int = 10,
        runs: int = 1,
        seeds: int | Sequence[np.random.SeedSequence] = 0,
        rule: UpdateRule = PAPER_RULE,
        phases: int = 1,
        shape: np.ndarray | None = None,
    ):
        mean = np.asarray(mean, dtype=float)
        dim = mean.shape[-1]
        initial_std = np.broadcast_to(np.asarray(initial_std, dtype=float), (dim,))
        min_std = np.broadcast_to(np.asarray(min_std, dtype=float), (dim,))
        if np.any(initial_std <= 0) or np.any(min_std < 0):
            raise ValueError("initial_std must be positive and min_std non-negative")
        if n_best < 1:
            raise ValueError(f"n_best (M) must be at least 1, got {n_best}")
        blocks = phases if rule.per_phase else 1
        if blocks < 1 or dim % blocks:
            raise ValueError(f"{dim} parameters cannot be split into {phases} equal phases")
        self.runs, self.dim, self.n_best, self.rule, self.blocks = runs, dim, int(n_best), rule, blocks
        self.block_dim = dim // blocks
        self.mean = np.array(np.broadcast_to(mean, (runs, dim)))
        self.initial_covariance = self._shaped(self._block_diagonal(initial_std), shape)
        self.min_covariance = self._shaped(self._block_diagonal(min_std), shape)
        self.covariance = np.array(np.broadcast_to(self.initial_covariance, (runs, blocks, self.block_dim, self.block_dim)))
        self._factor: np.ndarray | None = None  # Cholesky factors of the covariances, kept where they did not change
        self.elite_thetas = np.zeros((runs, blocks, self.n_best, self.block_dim))
        self.elite_returns = np.full((runs, blocks, self.n_best), -np.inf)
        self.best_theta = self.mean.copy()
        self.best_return = np.full(runs, -np.inf)
        self.rngs = _spawn(seeds, runs)
        self.iterations = 0
        # mirrored sampling: each run's last exploration step per phase, and whether the next trial mirrors it
        self.last_step = np.zeros((runs, blocks, self.block_dim))
        self.mirror_next = np.zeros((runs, blocks), dtype=bool)
        self.asked_mirror: np.ndarray | None = None  # what the last ask did (None: no ask since the last tell)
        self.asked_sample = False  # whether the last ask sampled (not the mean trial, nor a tell without ask)
        self.floor_scale = np.ones((runs, blocks))  # s of the success rule: Σ_0 is scaled by s²

    def _block_diagonal(self, std: np.ndarray) -> np.ndarray:
        """diag(std²) as (blocks, d, d)."""
        return np.stack([np.diag(part**2) for part in std.reshape(self.blocks, self.block_dim)])

    def _shaped(self, covariance: np.ndarray, shape: np.ndarray | None) -> np.ndarray:
        """S Σ Sᵀ per block (blocks, d, d) for a (dim, dim) shape S without terms across the phases."""
        if shape is None:
            return covariance
        shape = np.asarray(shape, dtype=float)
        if shape.shape != (self.dim, self.dim) or not np.all(np.isfinite(shape)):
            raise ValueError(f"the exploration shape must be a finite ({self.dim}, {self.dim}) matrix, got {shape.shape}")
        d = self.block_dim
        blocks = np.stack([shape[b * d : (b + 1) * d, b * d : (b + 1) * d] for b in range(self.blocks)])
        across_phases = np.kron(np.eye(self.blocks), np.ones((d, d))) == 0
        if np.any(shape[across_phases]):
            raise ValueError("the exploration shape mixes parameters of different phases: it must be block-diagonal per phase")
        singular = np.linalg.svd(blocks, compute_uv=False)
        if np.any(singular[..., -1] <= 1e-12 * singular[..., 0]):
            raise ValueError("the exploration shape must be invertible: a singular one would never explore some directions")
        return blocks @ covariance @ np.swapaxes(blocks, -1, -2)

    def ask(self) -> np.ndarray:
        """One new policy per run sampled from N(Θ̂, Σ̂^Θ): (B, dim); with the rule's ``mean_every``
        = k, every k-th trial after the initial policy is Θ̂ itself (no random numbers drawn); with
        its ``mirror``, a phase whose last trial failed to enter its elites gets that trial's mirror."""
        k = self.rule.mean_every
        self.asked_sample = not (k and self.iterations > 0 and self.iterations % k == 0)
        if not self.asked_sample:
            if self.rule.mirror:
                self.asked_mirror = np.ones_like(self.mirror_next)  # a mean trial is never mirrored
            return self.mean.copy()
        noise = np.stack([rng.standard_normal(self.dim) for rng in self.rngs]).reshape(self.runs, self.blocks, self.block_dim)
        if self._factor is None:
            self._factor = np.linalg.cholesky(self.covariance)
        step = (self._factor @ noise[..., None])[..., 0]
        if self.rule.mirror:
            step = np.where(self.mirror_next[..., None], -self.last_step, step)
            self.last_step, self.asked_mirror = step, self.mirror_next.copy()
        return self.mean + step.reshape(self.runs, self.dim)

    def tell(self, thetas: np.ndarray, returns: np.ndarray, phase_returns: np.ndarray | None = None) -> None:
        """Report the returns (B,) of the policies (B, dim) and update every run (eq. 3).

        A per-phase rule also needs ``phase_returns`` (B, K): each phase's share of the return."""
        thetas = np.asarray(thetas, dtype=float)
        returns = np.asarray(returns, dtype=float)
        if thetas.shape != (self.runs, self.dim) or returns.shape != (self.runs,):
            raise ValueError(
                f"tell needs thetas ({self.runs}, {self.dim}) and returns ({self.runs},), "
                f"got {thetas.shape} and {returns.shape}"
            )
        ranking = returns[:, None]
        if self.rule.per_phase:
            if phase_returns is None or np.shape(phase_returns) != (self.runs, self.blocks):
                raise ValueError(f"the {self.rule.name!r} rule needs phase returns ({self.runs}, {self.blocks}), "
                                 f"got {None if phase_returns is None else np.shape(phase_returns)}")
            ranking = np.asarray(phase_returns, dtype=float)
        bad = ~np.isfinite(ranking) | ((ranking < 0) if self.rule.weighting == "proportional" else False)
        if np.any(bad) or not np.all(np.isfinite(returns)):
            run = int(np.flatnonzero(bad.any(axis=1) | ~np.isfinite(returns))[0])
            raise ValueError(
                f"returns must be finite{' and non-negative (eq. 3 weighs by them)' if self.rule.weighting == 'proportional' else ''}; "
                f"run {run} got {returns[run]} ({ranking[run].tolist()} per phase)"
            )
        improved = returns > self.best_return
        self.best_theta[improved], self.best_return[improved] = thetas[improved], returns[improved]
        blocks = thetas.reshape(self.runs, self.blocks, 1, self.block_dim)
        all_thetas = np.concatenate([self.elite_thetas, blocks], axis=2)
        all_returns = np.concatenate([self.elite_returns, ranking[:, :, None]], axis=2)
        order = np.argsort(-all_returns, axis=2, kind="stable")[:, :, : self.n_best]
        self.elite_returns = np.take_along_axis(all_returns, order, axis=2)
        self.elite_thetas = np.take_along_axis(all_thetas, order[..., None], axis=2)
        entered = np.any(order == self.n_best, axis=2)  # (B, blocks): the new trial (last in all_*) is among the elites
        if self.rule.mirror:
            sampled = np.zeros_like(entered) if self.asked_mirror is None else ~self.asked_mirror  # new samples, not mirrors
            self.mirror_next = ~entered & sampled
            self.asked_mirror = None
        changed = entered
        if self.rule.adapt_floor and self.asked_sample:
            changed = entered | self._adapt_floor(entered)
        self.asked_sample = False
        self.iterations += 1
        self._update(changed)

    def _adapt_floor(self, entered: np.ndarray) -> np.ndarray:
        """The success rule on Σ_0 after a sampled trial; which (run, phase) scales changed (B, blocks)."""
        damping = 1.0 + self.block_dim / 2.0
        step = np.exp((entered - SUCCESS_TARGET) / (damping * (1.0 - SUCCESS_TARGET)))
        scale = np.clip(self.floor_scale * step, SMALLEST_FLOOR_SCALE, 1.0)
        changed = scale != self.floor_scale
        self.floor_scale = scale
        return changed

    def _update(self, changed: np.ndarray) -> None:
        """Eq. 3 for the (run, phase) pairs whose elites ``changed`` (B, blocks); the others keep
        their Θ̂, Σ̂ and its Cholesky factor (the same numbers: they depend on the elites only)."""
        runs, blocks = np.nonzero(changed)
        if len(runs) == 0:
            return
        elite_returns, elite_thetas = self.elite_returns[runs, blocks], self.elite_thetas[runs, blocks]  # (n, M), (n, M, d)
        weights = self.rule.weights(elite_returns)
        mean = np.sum(weights[..., None] * elite_thetas, axis=1)  # (n, d)
        deviations = elite_thetas - mean[:, None, :]
        spread = (deviations * weights[..., None]).transpose(0, 2, 1) @ deviations
        full = np.isfinite(elite_returns).all(axis=1)
        floor = self.min_covariance[blocks] * (self.floor_scale[runs, blocks] ** 2)[:, None, None]
        covariance = np.where(full[:, None, None], spread + floor, self.initial_covariance[blocks])
        means = self.mean.reshape(self.runs, self.blocks, self.block_dim)
        means[runs, blocks] = mean
        self.mean = means.reshape(self.runs, self.dim)  # (a view of the same array when Θ̂ is contiguous)
        self.covariance[runs, blocks] = covariance
        if self._factor is not None:
            self._factor[runs, blocks] = np.linalg.cholesky(covariance)

    def state(self) -> dict:
        """Everything the search needs to continue bit for bit (arrays and generator states)."""
        return {
            "mean": self.mean.copy(),
            "covariance": self.covariance.copy(),
            "elite_thetas": self.elite_thetas.copy(),
            "elite_returns": self.elite_returns.copy(),
            "best_theta": self.best_theta.copy(),
            "best_return": self.best_return.copy(),
            "iterations": self.iterations,
            "rngs": [rng.bit_generator.state for rng in self.rngs],
            "last_step": self.last_step.copy(),
            "mirror_next": self.mirror_next.copy(),
            "floor_scale": self.floor_scale.copy(),
        }

    def restore(self, state: dict) -> None:
        """Continue from a :meth:`state` of a search with the same settings and runs."""
        if state["mean"].shape != self.mean.shape or len(state["rngs"]) != self.runs or state["covariance"].shape != self.covariance.shape:
            raise ValueError(f"saved search state is for {len(state['rngs'])} runs × {state['mean'].shape[-1]} parameters "
                             f"in {state['covariance'].shape[1]} phase(s), this search has {self.runs} × {self.dim} in {self.blocks}")
        self.mean, self.covariance = state["mean"].copy(), state["covariance"].copy()
        self._factor = None
        self.asked_sample, self.asked_mirror = False, None  # a state is taken between a tell and the next ask
        self.elite_thetas, self.elite_returns = state["elite_thetas"].copy(), state["elite_returns"].copy()
        self.best_theta, self.best_return = state["best_theta"].copy(), state["best_return"].copy()
        self.iterations = state["iterations"]
        if "last_step" in state:  # absent from the checkpoints of versions without mirrored sampling
            self.last_step, self.mirror_next = state["last_step"].copy(), state["mirror_next"].copy()
        if "floor_scale" in state:  # absent from the checkpoints of versions without the adaptive floor
            self.floor_scale = state["floor_scale"].copy()
        for rng, rng_state in zip(self.rngs, state["rngs"]):
            rng.bit_generator.state = rng_state

    @property
    def best(self) -> tuple[np.ndarray, np.ndarray]:
        """Best Θ (B, dim) and its return (B,) evaluated so far by each run."""
        return self.best_theta.copy(), self.best_return.copy()
