"""A plain, vectorised numpy rollout of the tip study, written from the paper and independent of
the project's code: the simple reference the benchmarks measure the studies against.

One batch = B policies (the GMM parameters of Ω^q) → GMR (eq. 2) at the N time steps → the
constant-curvature chain of Section III for the tip and the backbone points → the via-point
rewards (eq. 4), the binary obstacle reward on the backbone polyline → the return of eq. 3.
No CasADi, no compilation, no tuning.
"""

from __future__ import annotations

import numpy as np


def gmr_time(priors: np.ndarray, means: np.ndarray, covariances: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Eq. 2 with a scalar input: priors (B, K), means (B, K, D), covariances (B, K, D, D), t (N,) → q (B, N, D−1)."""
    var = covariances[:, :, 0, 0]  # (B, K)
    diff = t[None, None, :] - means[:, :, None, 0]  # (B, K, N)
    log_h = np.log(priors)[..., None] - 0.5 * diff**2 / var[..., None] - 0.5 * np.log(2 * np.pi * var)[..., None]
    log_h -= log_h.max(axis=1, keepdims=True)
    h = np.exp(log_h)
    h /= h.sum(axis=1, keepdims=True)
    slope = covariances[:, :, 1:, 0] / var[..., None]  # (B, K, O)
    conditional = means[:, :, None, 1:] + diff[..., None] * slope[:, :, None, :]  # (B, K, N, O)
    return np.sum(h[..., None] * conditional, axis=1)


def module_rotation(Q: np.ndarray) -> np.ndarray:
    """Section III's rotation of a module with tip Q (..., 3): (..., 3, 3)."""
    a, b, c = Q[..., 0], Q[..., 1], Q[..., 2]
    R = np.stack([
        np.stack([-a * a + b * b + c * c, -2 * a * b, 2 * a * c], -1),
        np.stack([-2 * a * b, a * a + c * c - b * b, 2 * b * c], -1),
        np.stack([-2 * a * c, -2 * b * c, c * c - a * a - b * b], -1),
    ], -2)
    return R / np.sum(Q * Q, axis=-1)[..., None, None]


def arc_points(Q: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """Points at arc fractions f (F,) of a constant-curvature module with tip Q (..., 3), in its base frame: (..., F, 3).

    The arc through 0 and Q tangent to e3 has half bending angle α = atan2(ρ, Q3), ρ = |Q1, Q2|;
    the point at fraction f is sin(fα)/sin(α) · (sin(fα)/sin(α) (Q1, Q2), |Q| cos(fα))."""
    rho = np.hypot(Q[..., 0], Q[..., 1])
    alpha = np.maximum(np.arctan2(rho, Q[..., 2]), 1e-12)[..., None]  # (..., 1)
    k = np.sin(fractions * alpha) / np.sin(alpha)  # (..., F)
    norm = np.linalg.norm(Q, axis=-1)[..., None]
    return np.stack([k * k * Q[..., None, 0], k * k * Q[..., None, 1], k * norm * np.cos(fractions * alpha)], -1)


def body(q: np.ndarray, per_module: int) -> np.ndarray:
    """Backbone points, base first: q (..., 3n) → (..., 1 + n·per_module, 3)."""
    modules = q.reshape(*q.shape[:-1], -1, 3)
    fractions = np.arange(1, per_module + 1) / per_module
    position = np.zeros((*q.shape[:-1], 3))
    rotation = np.broadcast_to(np.eye(3), (*q.shape[:-1], 3, 3))
    points = [position[..., None, :]]
    for i in range(modules.shape[-2]):
        Q = modules[..., i, :]
        local = arc_points(Q, fractions)  # (..., F, 3)
        points.append(position[..., None, :] + np.einsum("...ij,...fj->...fi", rotation, local))
        position = position + np.einsum("...ij,...j->...i", rotation, Q)
        rotation = rotation @ module_rotation(Q)
    return np.concatenate(points, axis=-2)


def polyline_distance(points: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Distance from center (3,) to the polylines through points (..., P, 3): (...)."""
    start, segment = points[..., :-1, :], np.diff(points, axis=-2)
    along = np.clip(np.sum((center - start) * segment, -1) / np.maximum(np.sum(segment**2, -1), 1e-300), 0, 1)
    return np.linalg.norm(start + along[..., None] * segment - center, axis=-1).min(axis=-1)


def tip_returns(priors, means, covariances, t, profile, viapoints, alpha, obstacle_center, obstacle_clearance,
                per_module: int = 4) -> np.ndarray:
    """Returns (B,) of B policies: GMR → backbone → rewards [via-points..., obstacle] → Σ_t Σ_j μ̂^r_tj r_tj."""
    q = gmr_time(priors, means, covariances, t)  # (B, N, 3n)
    points = body(q, per_module)  # (B, N, P, 3)
    tip = points[..., -1, :]
    rewards = [np.exp(-alpha * np.linalg.norm(tip - v, axis=-1)) for v in viapoints]
    rewards.append((polyline_distance(points, obstacle_center) > obstacle_clearance).astype(float))
    return np.einsum("bnj,nj->b", np.stack(rewards, -1), profile)


def tip_pose_error(q: np.ndarray, position: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """The locked tip-pose task of the midpoint study: [tip − position, θ − angles] (..., 5) with
    θ = (atan2(z_x, z_z), atan2(z_y, z_z)) of the tip axis z = R_0n e3."""
    modules = q.reshape(*q.shape[:-1], -1, 3)
    position_now = np.zeros((*q.shape[:-1], 3))
    rotation = np.broadcast_to(np.eye(3), (*q.shape[:-1], 3, 3))
    for i in range(modules.shape[-2]):
        Q = modules[..., i, :]
        position_now = position_now + np.einsum("...ij,...j->...i", rotation, Q)
        rotation = rotation @ module_rotation(Q)
    z = rotation[..., :, 2]
    theta = np.stack([np.arctan2(z[..., 0], z[..., 2]), np.arctan2(z[..., 1], z[..., 2])], -1)
    return np.concatenate([position_now - position, theta - angles], -1)


def numerical_jacobian(function, q: np.ndarray, step: float = 1e-7) -> np.ndarray:
    """Central differences of function (..., n) → (..., m): (..., m, n)."""
    columns = []
    for k in range(q.shape[-1]):
        offset = np.zeros(q.shape[-1])
        offset[k] = step
        columns.append((function(q + offset) - function(q - offset)) / (2 * step))
    return np.stack(columns, -1)


def nullspace_rollout(q_start: np.ndarray, q_policy: np.ndarray, dt: float, position: np.ndarray, angles: np.ndarray,
                      tracking_gain: float, damping: float = 1e-8, corrections: int = 3) -> np.ndarray:
    """Section IV-D's tip-locked motion for B runs at once, the steps one after the other: the policy's
    velocities (pulled towards its configurations) projected into the nullspace of the locked task,
    then Gauss–Newton corrections onto it. q_start (B, n), q_policy (B, N, n) → q (B, N, n)."""
    def error(q):
        return tip_pose_error(q, position, angles)

    def pinv(J):
        return np.swapaxes(J, -1, -2) @ np.linalg.inv(J @ np.swapaxes(J, -1, -2) + damping * np.eye(J.shape[-2]))

    q = q_start.copy()
    path = [q]
    for k in range(q_policy.shape[1] - 1):
        J = numerical_jacobian(error, q)
        J_pinv = pinv(J)
        command = (q_policy[:, k + 1] - q_policy[:, k]) / dt + tracking_gain * (q_policy[:, k] - q)
        projected = command - np.einsum("bij,bj->bi", J_pinv, np.einsum("bij,bj->bi", J, command))
        q = q + projected * dt - np.einsum("bij,bj->bi", J_pinv, error(q))
        for _ in range(corrections):
            q = q - np.einsum("bij,bj->bi", pinv(numerical_jacobian(error, q)), error(q))
        path.append(q)
    return np.stack(path, 1)


def midpoint_returns(q: np.ndarray, s_index: int, profile: np.ndarray, viapoints, alpha: float, obstacle_center,
                     obstacle_clearance: float, per_module: int = 4) -> np.ndarray:
    """Returns (B,) of tip-locked rollouts q (B, N, 3n) whose body point ``s_index`` passes the via-points."""
    points = body(q, per_module)
    tracked = points[..., s_index, :]
    rewards = [np.exp(-alpha * np.linalg.norm(tracked - v, axis=-1)) for v in viapoints]
    rewards.append((polyline_distance(points, obstacle_center) > obstacle_clearance).astype(float))
    return np.einsum("bnj,nj->b", np.stack(rewards, -1), profile)
