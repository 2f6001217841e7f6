"""A tip-study rollout in one compiled call: GMR of Ω^q at every time step (eq. 2, time as the
input), the configurations' backbone (Section III), and the distances the rewards need.

For B policies and N time steps the B·N elements go through one CasADi function compiled to C
(``kinematics.compiled``): what comes back is q, the tracked point and its distances to the
via-points, the backbone's distances to the obstacle centres (not the bodies), and the robot's limit
usage (``TargetRobot.symbolic_limit_usage``: a continuum module's arc length in rest lengths). Numerically
it is :meth:`policy.refine.GMMPolicy.rollout` followed by :meth:`kinematics.target.TargetRobot.probe`
and, up to rounding, :meth:`kinematics.target.TargetRobot.limit_usage`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from kinematics.target import BodyPoint, TargetRobot, point_label
from kinematics.compiled import BatchedFunction, build_function, function_name


class CompiledTipRollout:
    """GMR (one time input) → q → tracked point, distances and the robot's limit usage, for mixtures of ``n_components``.

    ``tracked_point``: arc parameter s (or an arm's frame name) of the point whose distances to the via-points count;
    ``per_module``: backbone points per module of the polyline the obstacle distances use.
    """

    def __init__(self, robot: TargetRobot, n_components: int, tracked_point: BodyPoint, per_module: int,
                 n_obstacles: int, n_viapoints: int):
        self.robot, self.n_components = robot, int(n_components)
        self.tracked_point = tracked_point if isinstance(tracked_point, str) else float(tracked_point)
        self.per_module = int(per_module)
        self.n_obstacles, self.n_viapoints = int(n_obstacles), int(n_viapoints)
        O, K = robot.n_q, self.n_components
        t = ca.SX.sym("t")
        # per component: [log prior − ½ log(2π σ_tt), 1/σ_tt, μ_t, μ_q (O), Σ_qt/σ_tt (O)]
        params = ca.SX.sym("gmm", K * (3 + 2 * O))
        obstacles = ca.SX.sym("obstacles", 3, self.n_obstacles)
        viapoints = ca.SX.sym("viapoints", 3, self.n_viapoints)
        parts = [params[k * (3 + 2 * O):(k + 1) * (3 + 2 * O)] for k in range(K)]
        offsets = [t - part[2] for part in parts]
        log_weights = [part[0] - 0.5 * part[1] * d * d for part, d in zip(parts, offsets)]
        largest = log_weights[0]
        for value in log_weights[1:]:
            largest = ca.fmax(largest, value)
        weights = [ca.exp(value - largest) for value in log_weights]
        total = weights[0]
        for w in weights[1:]:
            total = total + w
        q = ca.SX.zeros(O)
        for w, part, d in zip(weights, parts, offsets):
            q = q + (w / total) * (part[3:3 + O] + part[3 + O:] * d)
        tracked, body_distances = robot.symbolic_probe_at(q, self.tracked_point, self.per_module, obstacles)
        point_distances = [ca.norm_2(tracked - viapoints[:, k]) for k in range(self.n_viapoints)]
        usage = robot.symbolic_limit_usage(q)  # for the limits check
        self.name = function_name(f"tip_rollout_{K}_{robot.label}_{self.per_module}_{self.n_obstacles}_{self.n_viapoints}_"
                     f"{point_label(self.tracked_point if isinstance(self.tracked_point, str) else self.tracked_point * self.per_module)}")
        self._step = build_function(  # one time step of one policy
            self.name, [params, t, obstacles, viapoints],
            [q, tracked, ca.vertcat(*body_distances, ca.SX(0, 1)), ca.vertcat(*point_distances, ca.SX(0, 1)), usage],
            ["gmm", "t", "obstacles", "viapoints"], ["q", "tracked", "body_distances", "point_distances", "limit_usage"],
        )
        self._runs: dict[int, BatchedFunction] = {}

    def _run(self, steps: int) -> BatchedFunction:
        """One policy's whole rollout over ``steps`` times as one compiled function; a batch of
        policies is split over threads (each element is a whole rollout)."""
        if steps not in self._runs:
            shared = [0, 2, 3]  # inputs the same at every step: the GMM, the obstacles and the via-points
            over_time = self._step.map(f"{self.name}_{steps}", "serial", steps, shared, [])
            self._runs[steps] = BatchedFunction(over_time, threaded=True)
        return self._runs[steps]

    def parameters(self, priors: np.ndarray, means: np.ndarray, covariances: np.ndarray) -> np.ndarray:
        """The compiled function's per-run GMM parameters (B, K·(3 + 2O)) from priors (B, K), means
        (B, K, 1 + O), covariances (B, K, 1 + O, 1 + O)."""
        variance = covariances[..., 0, 0]  # (B, K)
        constant = np.log(priors) - 0.5 * np.log(2 * np.pi * variance)
        slope = covariances[..., 1:, 0] / variance[..., None]
        return np.concatenate([constant[..., None], 1.0 / variance[..., None], means[..., :1], means[..., 1:], slope],
                              axis=-1).reshape(len(priors), -1)

    def __call__(self, priors: np.ndarray, means: np.ndarray, covariances: np.ndarray, t: np.ndarray,
                 obstacles: np.ndarray, viapoints: np.ndarray, threads: int | None = None) -> tuple[np.ndarray, ...]:
        """B mixtures at the N times t (N,): q (B, N, O), tracked (B, N, 3) m, the backbone's distances
        to the obstacle centres (k, 3) → (B, N, k) m, the tracked point's to the via-points (V, 3) → (B, N, V) m,
        the robot's limit usage (B, N, m) (a continuum robot: each module's arc length in rest lengths)."""
        B, N = len(priors), len(t)
        outputs = self._run(N)(self.parameters(priors, means, covariances), np.asarray(t, dtype=float),
                               np.asarray(obstacles, dtype=float).reshape(-1), np.asarray(viapoints, dtype=float).reshape(-1),
                               threads=threads)
        q, tracked, body_distances, point_distances, usage = (np.swapaxes(o, 1, 2) for o in outputs)  # (B, ·, N) → (B, N, ·)
        if not (np.all(np.isfinite(tracked)) and np.all(np.isfinite(body_distances))):
            self.robot.check_configuration(q)  # names the degenerate module
            raise ValueError("a rollout gave non-finite positions: check the policy parameters")
        return (q.reshape(B, N, -1), tracked.reshape(B, N, 3), body_distances.reshape(B, N, self.n_obstacles),
                point_distances.reshape(B, N, self.n_viapoints), usage.reshape(B, N, -1))
