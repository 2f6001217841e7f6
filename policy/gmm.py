"""Gaussian mixture models fitted by EM with k-means initialisation (eq. 1) and Gaussian mixture
regression (eq. 2), vectorised over query points, components and a batch of mixtures."""

from __future__ import annotations

import hashlib
import importlib.metadata
import io
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from kinematics.cache import atomic_write, cache_directory

if TYPE_CHECKING:
    from sklearn.mixture import GaussianMixture

# Added to the covariance diagonals by EM (scikit-learn's reg_covar): keeps components fitted to
# a constant reward (the obstacle reward of a contact-free demonstration is 1 throughout) invertible.
DEFAULT_REGULARIZATION = 1e-6


def _fit_cache_path(data: np.ndarray, settings: dict) -> Path:
    """The cache entry of an EM fit: named by the data, the settings and scikit-learn's version (EM
    with a fixed seed is deterministic, so a second fit of the same data loads the first's result)."""
    try:
        version = importlib.metadata.version("scikit-learn")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    digest = hashlib.sha256(np.ascontiguousarray(data).tobytes())
    digest.update(repr((data.shape, sorted(settings.items()), version)).encode())
    return cache_directory() / "gmm" / f"{digest.hexdigest()[:32]}.npz"


def gmr(
    priors: np.ndarray,
    means: np.ndarray,
    covariances: np.ndarray,
    x: np.ndarray,
    n_inputs: int,
    with_covariance: bool = True,
) -> tuple[np.ndarray, np.ndarray | None]:
    """GMR of eq. 2 for a batch of B mixtures of K components in D dimensions.

    priors (B, K), means (B, K, D), covariances (B, K, D, D); x (M, I) query inputs with
    I = ``n_inputs``. Returns the conditional mean (B, M, O) and covariance (B, M, O, O),
    O = D - I. Responsibilities h_i(x) use log-sum-exp, so a query far from every component
    still gives finite numbers (the nearest component in Mahalanobis distance takes over).
    ``with_covariance=False`` skips the covariance (returned as None): rollouts need the mean only.
    """
    I = n_inputs
    mu_out = means[..., I:]
    s_oi = covariances[..., I:, :I]
    s_oo = covariances[..., I:, I:]
    h, diff, s_ii_inv = _responsibilities(priors, means, covariances, x, n_inputs)
    gain = s_oi @ s_ii_inv  # (B, K, O, I)
    conditional_means = mu_out[:, :, None, :] + diff @ gain.transpose(0, 1, 3, 2)  # (B, K, M, O)
    mean = np.sum(h[..., None] * conditional_means, axis=1)
    if not with_covariance:
        return mean, None
    conditional_cov = s_oo - gain @ s_oi.transpose(0, 1, 3, 2)  # (B, K, O, O)
    covariance = np.sum((h**2)[..., None, None] * conditional_cov[:, :, None], axis=1)
    return mean, covariance


def _responsibilities(priors: np.ndarray, means: np.ndarray, covariances: np.ndarray, x: np.ndarray,
                      n_inputs: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """h_i(x) (B, K, M) by log-sum-exp, with x − μ_i^I (B, K, M, I) and (Σ_i^II)⁻¹ (B, K, I, I)."""
    I = n_inputs
    mu_in = means[..., :I]
    s_ii = covariances[..., :I, :I]
    s_ii_inv = np.linalg.inv(s_ii)  # (B, K, I, I)
    diff = x[None, None, :, :] - mu_in[:, :, None, :]  # (B, K, M, I)
    solved = diff @ s_ii_inv  # (B, K, M, I); Σ_II symmetric
    mahalanobis = np.sum(solved * diff, axis=-1)  # (B, K, M)
    _, logdet = np.linalg.slogdet(s_ii)
    log_weight = (
        np.log(priors)[..., None] - 0.5 * (mahalanobis + logdet[..., None] + I * np.log(2 * np.pi))
    )
    # log-sum-exp over the components, shifted by the largest term (in numpy: scipy.special would add its start-up to every study)
    largest = log_weight.max(axis=1, keepdims=True)
    h = np.exp(log_weight - largest)
    h /= h.sum(axis=1, keepdims=True)  # (B, K, M)
    return h, diff, s_ii_inv


def responsibilities(priors: np.ndarray, means: np.ndarray, covariances: np.ndarray, x: np.ndarray,
                     n_inputs: int) -> np.ndarray:
    """The GMR weights h_i(x) of eq. 2 for B mixtures at x (M, I): (B, K, M), summing to 1 over K."""
    return _responsibilities(priors, means, covariances, x, n_inputs)[0]


@dataclass
class GMM:
    """A Gaussian mixture over [inputs, outputs]: priors (K,), means (K, D), covariances (K, D, D).

    The first ``n_inputs`` dimensions are the context x (e.g. time), the rest the outputs.
    """

    priors: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    n_inputs: int = 1

    def __post_init__(self) -> None:
        self.priors = np.asarray(self.priors, dtype=float)
        self.means = np.asarray(self.means, dtype=float)
        self.covariances = np.asarray(self.covariances, dtype=float)
        K, D = self.means.shape if self.means.ndim == 2 else (None, None)
        if K is None or self.priors.shape != (K,) or self.covariances.shape != (K, D, D):
            raise ValueError(
                "GMM needs priors (K,), means (K, D) and covariances (K, D, D); got "
                f"{self.priors.shape}, {self.means.shape}, {self.covariances.shape}"
            )
        if not 1 <= self.n_inputs < D:
            raise ValueError(f"n_inputs must be in [1, {D - 1}] for D = {D}, got {self.n_inputs}")

    @property
    def n_components(self) -> int:
        return len(self.priors)

    @property
    def n_dims(self) -> int:
        return self.means.shape[1]

    @classmethod
    def fit(
        cls,
        data: np.ndarray,
        n_components: int,
        n_inputs: int = 1,
        seed: int = 0,
        regularization: float = DEFAULT_REGULARIZATION,
    ) -> "GMM":
        """EM (eq. 1) with k-means initialisation on ``data (N, D)`` = [x, outputs], full covariances.

        The fit is kept in the cache folder (``kinematics.cache``): the same data and settings load it."""
        data = np.asarray(data, dtype=float)
        if data.ndim != 2 or data.shape[1] <= n_inputs:
            raise ValueError(f"data must be (N, D) with D > n_inputs = {n_inputs}, got {data.shape}")
        if not np.all(np.isfinite(data)):
            raise ValueError("data contains NaN or inf")
        if not 1 <= n_components <= len(data):
            raise ValueError(f"n_components must be in [1, N = {len(data)}], got {n_components}")
        settings = dict(n_components=n_components, covariance_type="full", init_params="kmeans", reg_covar=regularization,
                        max_iter=500, tol=1e-8, random_state=seed)
        cached = _fit_cache_path(data, settings)
        if cached.exists():
            try:
                with np.load(cached) as saved:
                    return cls(saved["priors"], saved["means"], saved["covariances"], n_inputs)
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
                pass  # a damaged or empty entry: fit again and replace it
        from sklearn.mixture import GaussianMixture  # on first use: scikit-learn is slow to import

        mixture = GaussianMixture(**settings).fit(data)  # type: ignore[arg-type]
        order = np.argsort(mixture.means_[:, 0], kind="stable")  # components ordered along x
        gmm = cls(mixture.weights_[order], mixture.means_[order], mixture.covariances_[order], n_inputs)
        buffer = io.BytesIO()
        np.savez(buffer, priors=gmm.priors, means=gmm.means, covariances=gmm.covariances)
        try:
            atomic_write(cached, buffer.getvalue(), parents=True)
        except OSError:
            pass  # an unwritable cache only costs the next run a fit
        return gmm

    @classmethod
    def fit_bic(cls, data: np.ndarray, n_inputs: int = 1, max_components: int = 10, seed: int = 0,
                regularization: float = DEFAULT_REGULARIZATION) -> tuple["GMM", np.ndarray]:
        """The number of components K ∈ [1, max_components] with the lowest BIC; returns (GMM, BIC per K)."""
        data = np.asarray(data, dtype=float)
        fits = [cls.fit(data, k, n_inputs, seed, regularization) for k in range(1, min(max_components, len(data)) + 1)]
        scores = np.array([gmm._as_sklearn(regularization).bic(data) for gmm in fits])
        return fits[int(np.argmin(scores))], scores

    @classmethod
    def fit_dirichlet(cls, data: np.ndarray, n_inputs: int = 1, max_components: int = 10, seed: int = 0,
                      regularization: float = DEFAULT_REGULARIZATION, min_weight: float = 0.01) -> "GMM":
        """Dirichlet-process mixture (variational, scikit-learn's BayesianGaussianMixture): the
        components that keep a weight above ``min_weight`` (renormalised) are the mixture."""
        data = np.asarray(data, dtype=float)
        from sklearn.mixture import BayesianGaussianMixture  # on first use (start-up time)

        mixture = BayesianGaussianMixture(
            n_components=min(max_components, len(data)), covariance_type="full", init_params="kmeans",
            weight_concentration_prior_type="dirichlet_process", reg_covar=regularization, max_iter=1000,
            random_state=seed,
        ).fit(data)
        keep = mixture.weights_ > min_weight
        order = np.flatnonzero(keep)[np.argsort(mixture.means_[keep, 0], kind="stable")]
        priors = mixture.weights_[order] / mixture.weights_[order].sum()
        return cls(priors, mixture.means_[order], mixture.covariances_[order], n_inputs)

    def _as_sklearn(self, regularization: float) -> "GaussianMixture":
        """This mixture as a fitted scikit-learn object (for its score and BIC)."""
        from sklearn.mixture import GaussianMixture  # on first use (start-up time)

        mixture = GaussianMixture(self.n_components, covariance_type="full", reg_covar=regularization)
        mixture.weights_, mixture.means_, mixture.covariances_ = self.priors, self.means, self.covariances
        mixture.precisions_cholesky_ = np.linalg.cholesky(np.linalg.inv(self.covariances))
        return mixture

    def regress(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """GMR (eq. 2) at ``x (M, n_inputs)`` (or (M,) for one input): mean (M, O), covariance (M, O, O)."""
        x = np.asarray(x, dtype=float)
        x = x[:, None] if x.ndim == 1 else x
        if x.ndim != 2 or x.shape[1] != self.n_inputs:
            raise ValueError(f"x must have shape (M, {self.n_inputs}), got {x.shape}")
        mean, covariance = gmr(self.priors[None], self.means[None], self.covariances[None], x, self.n_inputs)
        assert covariance is not None
        return mean[0], covariance[0]
