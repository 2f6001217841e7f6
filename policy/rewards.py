"""Reward candidates (eq. 4 and the binary obstacle reward) and the context-dependent reward
profile extracted from a demonstration by GMM/GMR (Section II-A, IV-A)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from policy.gmm import GMM


def _point3(value, name: str) -> np.ndarray:
    point = np.asarray(value, dtype=float)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise ValueError(f"{name} must be 3 finite coordinates in metres, got {value!r}")
    return point


def segment_distance(points: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Distance from ``center (3,)`` to the polyline through points (..., P, 3) → (...)."""
    if points.shape[-2] == 1:
        return np.linalg.norm(points[..., 0, :] - center, axis=-1)
    start, segment = points[..., :-1, :], np.diff(points, axis=-2)
    length2 = np.sum(segment * segment, axis=-1)
    along = np.sum((center - start) * segment, axis=-1) / np.where(length2 > 0, length2, 1.0)
    closest = start + np.clip(along, 0.0, 1.0)[..., None] * segment
    return np.sqrt(np.min(np.sum((closest - center) ** 2, axis=-1), axis=-1))


@dataclass(frozen=True)
class ViaPointReward:
    """r = exp(-α ‖y − y^v‖) of the tracked point y (eq. 4); α in 1/m."""

    point: np.ndarray
    alpha: float
    name: str = "viapoint"

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _point3(self.point, f"via-point {self.name!r}"))
        if not (np.isfinite(self.alpha) and self.alpha > 0):
            raise ValueError(f"alpha must be a positive bandwidth in 1/m, got {self.alpha!r}")

    def __call__(self, tracked: np.ndarray, body: np.ndarray | None = None) -> np.ndarray:
        """tracked (..., N, 3) → (..., N)."""
        return self.of_distance(np.linalg.norm(tracked - self.point, axis=-1))

    def of_distance(self, distance: np.ndarray) -> np.ndarray:
        """The reward of tracked points ``distance`` (...) metres from the via-point."""
        return np.exp(-self.alpha * distance)

    def scaled(self, factor: float) -> "ViaPointReward":
        """The same reward in a frame scaled by ``factor`` (point × factor, α / factor)."""
        return ViaPointReward(self.point * factor, self.alpha / factor, self.name)

    def shifted(self, offset: np.ndarray) -> "ViaPointReward":
        """The same reward in a frame whose origin is at −``offset`` (3,) m (point + offset)."""
        return ViaPointReward(self.point + offset, self.alpha, self.name)


@dataclass(frozen=True)
class ObstacleReward:
    """1 when no body point is inside the sphere grown by ``body_radius``, else 0 (binary reward)."""

    center: np.ndarray
    radius: float
    body_radius: float = 0.0
    name: str = "obstacle"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point3(self.center, "obstacle center"))
        if not (np.isfinite(self.radius) and self.radius > 0 and self.body_radius >= 0):
            raise ValueError(f"obstacle radius must be positive (got {self.radius!r}), body radius >= 0")

    def clearance(self, body: np.ndarray) -> np.ndarray:
        """Smallest distance from the body surface to the sphere surface: body (..., N, P, 3) → (..., N).

        The body is the polyline through its P points (a backbone, or the links of an arm): the
        distance is to its segments, not only to the sample points.
        """
        return segment_distance(body, self.center) - self.radius - self.body_radius

    def __call__(self, tracked: np.ndarray, body: np.ndarray | None = None) -> np.ndarray:
        """body (..., N, P, 3) → (..., N) of 0/1; without body points the tracked point alone is checked."""
        points = tracked[..., None, :] if body is None else body
        return self.of_distance(segment_distance(points, self.center))

    def of_distance(self, distance: np.ndarray) -> np.ndarray:
        """The reward (0/1) of bodies whose polylines pass ``distance`` (...) metres from the center."""
        return (distance - self.radius - self.body_radius > 0).astype(float)

    def scaled(self, factor: float, body_radius: float | None = None) -> "ObstacleReward":
        """The same obstacle in a frame scaled by ``factor``, for a body of ``body_radius``."""
        radius = self.body_radius if body_radius is None else body_radius
        return ObstacleReward(self.center * factor, self.radius * factor, radius, self.name)

    def shifted(self, offset: np.ndarray) -> "ObstacleReward":
        """The same obstacle in a frame whose origin is at −``offset`` (3,) m (centre + offset)."""
        return ObstacleReward(self.center + offset, self.radius, self.body_radius, self.name)


def evaluate_rewards(candidates, tracked: np.ndarray, body: np.ndarray | None = None) -> np.ndarray:
    """Stack the candidates' values: tracked (..., N, 3), body (..., N, P, 3) → r (..., N, P_candidates)."""
    return np.stack([candidate(tracked, body) for candidate in candidates], axis=-1)


@dataclass
class RewardProfile:
    """μ̂^r(x): the expected activation of each reward candidate along the context (eq. 2 on Ω^r)."""

    gmm: GMM
    context: np.ndarray  # (N, I) contexts at which the profile is evaluated
    profile: np.ndarray = field(init=False)  # (N, P)

    def __post_init__(self) -> None:
        self.profile = self.at(self.context)

    def at(self, context: np.ndarray) -> np.ndarray:
        """μ̂^r at other contexts: (..., I) → (..., P).

        GMR can undershoot a little below 0 next to a peak; activations of rewards in [0, 1] are
        non-negative, and clipping keeps the returns of eq. 3 non-negative."""
        context = np.asarray(context, dtype=float)
        flat = context.reshape(-1, self.gmm.n_inputs)
        mean, _ = self.gmm.regress(flat)
        return np.clip(mean, 0.0, None).reshape(*context.shape[:-1], -1)

    @property
    def n_components(self) -> int:
        return self.gmm.n_components

    @classmethod
    def fit(cls, context: np.ndarray, rewards: np.ndarray, n_components: int | str = 5, seed: int = 0) -> "RewardProfile":
        """Fit Ω^r on [x, r] (context (N,) or (N, I), rewards (N, P)) and evaluate μ̂^r at the same x.

        ``n_components``: K^r, or ``"bic"`` (the K in 1..10 of lowest BIC) or ``"dirichlet"``
        (a Dirichlet-process mixture keeps the components it needs): the number of phases from the data.
        """
        context = np.asarray(context, dtype=float)
        context = context[:, None] if context.ndim == 1 else context
        rewards = np.asarray(rewards, dtype=float)
        if rewards.ndim != 2 or len(rewards) != len(context):
            raise ValueError(f"rewards must be (N, P) with N = {len(context)}, got {rewards.shape}")
        data, inputs = np.hstack([context, rewards]), context.shape[1]
        if n_components == "bic":
            gmm, _ = GMM.fit_bic(data, inputs, seed=seed)
        elif n_components == "dirichlet":
            gmm = GMM.fit_dirichlet(data, inputs, seed=seed)
        elif isinstance(n_components, (int, np.integer)):
            gmm = GMM.fit(data, int(n_components), inputs, seed)
        else:
            raise ValueError(f"n_components must be a number of components, 'bic' or 'dirichlet', got {n_components!r}")
        return cls(gmm, context)

    def weigh(self, rewards: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        """Return R = Σ_i Σ_j μ̂^r_ij r_ij (eq. 3) of rewards (..., N, P) → (...).

        With ``context`` (..., N, I), the profile is evaluated at the trial's own contexts (a context
        that depends on the motion, like a distance to the obstacle); otherwise at the demonstration's."""
        profile = self.profile if context is None else self.at(context)
        return np.sum(profile * rewards, axis=(-2, -1))
