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
MAX_BETA = 1000.0  # β: at 1000 the best elite already holds all weight but for ties; 1e308 overflows


def _flag(options: object, name: str) -> None:
    if not isinstance(getattr(options, name), (bool, np.bool_)):
        raise ValueError(f"{name} must be true or false, got {getattr(options, name)!r}")


@dataclass(frozen=True)
class SearchOptions:
    """What :class:`RewardWeightedEM` does with the trials it is told about; the defaults are eq. 3.

    weighting : "proportional", w_m = R_m / Σ R (eq. 3); "exponential",
        w_m ∝ exp(β (R_m − R_max) / (R_max − R_min)) over the elites (PI²/PoWER style: the weights
        follow the spread of the elites' returns, not their size); or "rank", CMA-ES's recombination
        weights w_m ∝ ln(μ + ½) − ln m for the m-th best, m ≤ μ = ⌊M/2⌋ (at least 1), 0 for the rest.
        Rank weights depend on the order of the returns only, so a large term of the return, like
        the obstacle's, cannot flatten them.
    beta : β of the exponential weighting.
    per_phase : False: one elite set ranked by the value told for the whole trial. True: each of the
        ``phases`` blocks of Θ (one per policy component) keeps its own elites, ranked by the value
        told for that phase, and follows eq. 3 on them.
    mean_every : 0 (eq. 3: every trial is sampled), or k: every k-th trial is the current Θ̂ itself,
        without noise. The weighted mean of the elites averages their noise away (genetic repair in
        evolution strategies), so it is often better than any sample.
    mirror : mirrored sampling with sequential selection: after a trial Θ̂ + d that did not enter the
        elites (of its phase), the next trial is Θ̂ − d. Random numbers are drawn for a mirrored
        trial all the same, so a run's stream does not depend on it.
    adapt_floor : the success rule of evolution strategies (Rechenberg's 1/5) scales Σ0 of each run
        and phase by s², s ← min(1, s · exp((1{entered} − ⅕) / (d (1 − ⅕)))) after each sampled
        trial, d = 1 + n/2 for the phase's n parameters; s stays in [:data:`SMALLEST_FLOOR_SCALE`, 1].
    """

    weighting: str = "proportional"
    beta: float = 10.0
    per_phase: bool = False
    mean_every: int = 0
    mirror: bool = False
    adapt_floor: bool = False

    def __post_init__(self) -> None:
        for name in ("per_phase", "mirror", "adapt_floor"):
            _flag(self, name)
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {self.weighting!r}")
        if isinstance(self.beta, bool) or not (isinstance(self.beta, (int, float)) and 0 < self.beta <= MAX_BETA):
            raise ValueError(f"beta must be a number in (0, {MAX_BETA:g}], got {self.beta!r}")
        if isinstance(self.mean_every, bool) or not (isinstance(self.mean_every, int) and self.mean_every >= 0):
            raise ValueError(f"mean_every must be 0 (never) or a positive number of trials, got {self.mean_every!r}")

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
    options : the :class:`SearchOptions` (default: eq. 3 exactly).
    phases : with a per-phase search, the number K of equal, contiguous blocks of Θ (one per
        policy component, as :class:`GMMPolicy` lays them out) that keep their own elites.

    Each run keeps its M best (Θ_m, R_m) found so far (per phase with a per-phase search); after every
    ``tell`` its Θ̂ and Σ̂^Θ follow eq. 3 (Σ̂ = Σ_m w_m (Θ_m − Θ̂)(Θ_m − Θ̂)ᵀ + Σ_0, w_m from the
    rule; block-diagonal per phase). Until M policies are known, the exploration covariance stays
    diag(initial_std²). The paper's proportional weights need returns ≥ 0. With the options'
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
        options: SearchOptions = SearchOptions(),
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
        blocks = phases if options.per_phase else 1
        if blocks < 1 or dim % blocks:
            raise ValueError(f"{dim} parameters cannot be split into {phases} equal phases")
        self.runs, self.dim, self.n_best, self.options, self.blocks = runs, dim, int(n_best), options, blocks
        self.block_dim = dim // blocks
        self.mean = np.array(np.broadcast_to(mean, (runs, dim)))
        self.initial_covariance = self._shaped(self._block_diagonal(initial_std), shape)
        self.min_covariance = self._shaped(self._block_diagonal(min_std), shape)
        self.covariance = np.array(np.broadcast_to(self.initial_covariance, (runs, blocks, self.block_dim, self.block_dim)))
        self._factor: np.ndarray | None = None  # Cholesky factors of the covariances, kept where they did not change
        self.elite_thetas = np.zeros((runs, blocks, self.n_best, self.block_dim))
        self.elite_returns = np.full((runs, blocks, self.n_best), -np.inf)
        self.elite_feasible = np.zeros((runs, blocks, self.n_best), dtype=np.int64)  # feasibility tiers (tell's ``feasible``)
        self.best_theta = self.mean.copy()
        self.best_return = np.full(runs, -np.inf)
        self.best_feasible = np.zeros(runs, dtype=np.int64)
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
        """One new policy per run sampled from N(Θ̂, Σ̂^Θ): (B, dim); with ``options.mean_every``
        = k, every k-th trial after the initial policy is Θ̂ itself (no random numbers drawn); with
        its ``mirror``, a phase whose last trial failed to enter its elites gets that trial's mirror."""
        k = self.options.mean_every
        self.asked_sample = not (k and self.iterations > 0 and self.iterations % k == 0)
        if not self.asked_sample:
            if self.options.mirror:
                self.asked_mirror = np.ones_like(self.mirror_next)  # a mean trial is never mirrored
            return self.mean.copy()
        noise = np.stack([rng.standard_normal(self.dim) for rng in self.rngs]).reshape(self.runs, self.blocks, self.block_dim)
        if self._factor is None:
            self._factor = np.linalg.cholesky(self.covariance)
        step = (self._factor @ noise[..., None])[..., 0]
        if self.options.mirror:
            step = np.where(self.mirror_next[..., None], -self.last_step, step)
            self.last_step, self.asked_mirror = step, self.mirror_next.copy()
        return self.mean + step.reshape(self.runs, self.dim)

    def tell(self, thetas: np.ndarray, returns: np.ndarray, phase_returns: np.ndarray | None = None,
             feasible: np.ndarray | None = None) -> None:
        """Report the returns (B,) of the policies (B, dim) and update every run (eq. 3).

        A per-phase search also needs ``phase_returns`` (B, K): each phase's share of the return.
        ``feasible`` (B,) bool, default all: an infeasible policy ranks below every feasible one,
        whatever its return (among the elites and as a run's best), so it is kept only while fewer
        feasible policies are known; with every policy feasible, this is eq. 3 exactly. Non-negative
        integers instead are tiers of feasibility: a policy ranks below every one of a higher tier."""
        thetas = np.asarray(thetas, dtype=float)
        returns = np.asarray(returns, dtype=float)
        if thetas.shape != (self.runs, self.dim) or returns.shape != (self.runs,):
            raise ValueError(
                f"tell needs thetas ({self.runs}, {self.dim}) and returns ({self.runs},), "
                f"got {thetas.shape} and {returns.shape}"
            )
        ranking = returns[:, None]
        if self.options.per_phase:
            if phase_returns is None or np.shape(phase_returns) != (self.runs, self.blocks):
                raise ValueError(f"a per-phase search needs phase returns ({self.runs}, {self.blocks}), "
                                 f"got {None if phase_returns is None else np.shape(phase_returns)}")
            ranking = np.asarray(phase_returns, dtype=float)
        bad = ~np.isfinite(ranking) | ((ranking < 0) if self.options.weighting == "proportional" else False)
        if np.any(bad) or not np.all(np.isfinite(returns)):
            run = int(np.flatnonzero(bad.any(axis=1) | ~np.isfinite(returns))[0])
            raise ValueError(
                f"returns must be finite{' and non-negative (eq. 3 weighs by them)' if self.options.weighting == 'proportional' else ''}; "
                f"run {run} got {returns[run]} ({ranking[run].tolist()} per phase)"
            )
        feasible = np.ones(self.runs, dtype=np.int64) if feasible is None else np.asarray(feasible)
        if feasible.shape != (self.runs,) or not (feasible.dtype == bool or np.issubdtype(feasible.dtype, np.integer)) \
                or np.any(feasible < 0):
            raise ValueError(f"feasible must be ({self.runs},) booleans or non-negative integer tiers, got "
                             f"{feasible.dtype} of shape {feasible.shape}")
        feasible = feasible.astype(np.int64)
        improved = (feasible > self.best_feasible) | ((feasible == self.best_feasible) & (returns > self.best_return))
        self.best_theta[improved], self.best_return[improved] = thetas[improved], returns[improved]
        self.best_feasible = np.maximum(self.best_feasible, feasible)
        blocks = thetas.reshape(self.runs, self.blocks, 1, self.block_dim)
        all_thetas = np.concatenate([self.elite_thetas, blocks], axis=2)
        all_returns = np.concatenate([self.elite_returns, ranking[:, :, None]], axis=2)
        all_feasible = np.concatenate([self.elite_feasible, np.broadcast_to(feasible[:, None, None], (self.runs, self.blocks, 1))], axis=2)
        # the highest tier first, then by return; a stable sort, so with every trial feasible it is eq. 3's order
        order = np.lexsort((-all_returns, -all_feasible), axis=2)[:, :, : self.n_best]
        self.elite_returns = np.take_along_axis(all_returns, order, axis=2)
        self.elite_thetas = np.take_along_axis(all_thetas, order[..., None], axis=2)
        self.elite_feasible = np.take_along_axis(all_feasible, order, axis=2)
        entered = np.any(order == self.n_best, axis=2)  # (B, blocks): the new trial (last in all_*) is among the elites
        if self.options.mirror:
            sampled = np.zeros_like(entered) if self.asked_mirror is None else ~self.asked_mirror  # new samples, not mirrors
            self.mirror_next = ~entered & sampled
            self.asked_mirror = None
        changed = entered
        if self.options.adapt_floor and self.asked_sample:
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
        weights = self.options.weights(elite_returns)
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
            "elite_feasible": self.elite_feasible.copy(),
            "best_theta": self.best_theta.copy(),
            "best_return": self.best_return.copy(),
            "best_feasible": self.best_feasible.copy(),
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
        self.elite_feasible, self.best_feasible = state["elite_feasible"].copy(), state["best_feasible"].copy()
        self.iterations = state["iterations"]
        self.last_step, self.mirror_next = state["last_step"].copy(), state["mirror_next"].copy()
        self.floor_scale = state["floor_scale"].copy()
        for rng, rng_state in zip(self.rngs, state["rngs"]):
            rng.bit_generator.state = rng_state

    @property
    def best(self) -> tuple[np.ndarray, np.ndarray]:
        """Best Θ (B, dim) and its return (B,) evaluated so far by each run."""
        return self.best_theta.copy(), self.best_return.copy()
