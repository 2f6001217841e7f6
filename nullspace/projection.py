"""Tip-locked motion: policy velocities projected into the nullspace of a locked task (Section IV-D).

One step, with J = ∂f/∂q of the locked task, e = f(q) − target, and the damped pseudo-inverse
J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹:

    q̇_cmd = q̇_k + K_q (q_ref,k − q_k)                 (policy velocity, pulled towards its configuration)
    q' = q_k + (I − J⁺J) q̇_cmd Δt − K J⁺ e(q_k)      (projection + first-order drift correction)
    q_{k+1} = q' − J⁺(q') e(q')  repeated ``corrections`` times (Gauss–Newton onto the task)

A step whose result still violates the task by more than ``tolerance`` (in any component of e)
is refused: the configuration is held (q_{k+1} = q_k), so the locked task never drifts; refused
steps are counted and reported. They only happen where the chain is near a singularity (a
collapsing module), far from where the policy started.

With ``tracking_gain`` K_q = 0 this is the paper's pure projection of the policy velocities. Pure
projection lets the configuration wander, over a few hundred steps, in directions the policy never
asked for (the part of q̇ it removes is not given back), sometimes into a collapsing module where
the chain is singular; K_q > 0 (1/s) makes the nullspace motion follow the policy's own q_ref(t).

The damping λ² (default 1e-8, in the task's squared units) only matters near singular
configurations; K = 1 (default) removes the whole drift of the previous step. The extra
Gauss–Newton corrections (default 3) are what hold the task to ~1e-10: a single first-order term leaves
errors of order |q̇ Δt|² (measured in tests/test_nullspace.py). Every step uses the exact CasADi Jacobian of the task.

The whole rollout, all time steps of all B runs, is one call of one compiled CasADi function
(``mapaccum`` over time, ``map`` over runs, the runs split over threads). A ``probe`` (a CasADi
function of q and fixed parameters: what scoring needs of each configuration, say the tracked point
and the body's obstacle distances) is evaluated inside that call at every step, so that the
configurations need not go through a second compiled call.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from kinematics.compiled import BatchedFunction, build_function
from nullspace.tasks import Task


def damped_pinv_apply(J: ca.SX, vector: ca.SX, damping: float) -> ca.SX:
    """J⁺ v = Jᵀ (JJᵀ + λ² I)⁻¹ v, symbolically."""
    return J.T @ ca.solve(J @ J.T + damping * ca.SX.eye(J.shape[0]), vector)


class NullspaceIntegrator:
    """Integrate q̇ in the nullspace of ``locked`` with drift correction, batched over runs.

    Parameters
    ----------
    locked : the task held fixed (e.g. :class:`~nullspace.tasks.TipPoseTask`).
    damping : λ² of the damped pseudo-inverse. gain : K of the first-order correction.
    corrections : Gauss–Newton corrections after each step. settle : corrections that bring the
        initial configuration onto the task before the first step.
    """

    def __init__(self, locked: Task, damping: float = 1e-8, gain: float = 1.0, corrections: int = 3, settle: int = 12,
                 tracking_gain: float = 0.0, tolerance: float = 1e-8):
        if damping < 0 or gain <= 0 or corrections < 0 or settle < 0 or tracking_gain < 0 or tolerance <= 0:
            raise ValueError("damping must be >= 0, gain > 0, corrections, settle, tracking_gain >= 0, tolerance > 0")
        self.locked, self.robot = locked, locked.robot
        self.damping, self.gain, self.corrections, self.settle = damping, gain, corrections, settle
        self.tracking_gain, self.tolerance = tracking_gain, tolerance
        n = self.robot.n_q
        q, qdot, q_ref, dt = ca.SX.sym("q", n), ca.SX.sym("qdot", n), ca.SX.sym("q_ref", n), ca.SX.sym("dt")
        e = locked.symbolic_error(q)
        J = ca.jacobian(e, q)
        command = qdot + tracking_gain * (q_ref - q)
        projected = command - damped_pinv_apply(J, J @ command, damping)  # (I − J⁺J) q̇_cmd
        # Small symbolic pieces, composed by calls (inlining the corrections would make one huge
        # expression); the composed rollout is compiled as one C function.
        self._predict = build_function(
            "nullspace_predict", [q, qdot, q_ref, dt], [q + projected * dt - gain * damped_pinv_apply(J, e, damping)],
            ["q", "qdot", "q_ref", "dt"], ["q_next"],
        )
        self._correct = build_function("nullspace_correct", [q], [q - damped_pinv_apply(J, e, damping)], ["q"], ["q_next"])
        self._error = build_function("nullspace_error", [q], [e], ["q"], ["e"])
        self._rollouts: dict[tuple, BatchedFunction] = {}
        self._probes: dict[str, BatchedFunction] = {}
        self._last_settled: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        x = ca.MX.sym("q", n)
        settled = x
        for _ in range(settle):
            settled = self._correct(settled)
        self._settle = BatchedFunction(ca.Function("nullspace_settle", [x], [settled, self._error(settled)]), threaded=True)

    def _step_function(self) -> ca.Function:
        n = self.robot.n_q
        q, qdot, q_ref, dt = ca.MX.sym("q", n), ca.MX.sym("qdot", n), ca.MX.sym("q_ref", n), ca.MX.sym("dt")
        q_next = self._predict(q, qdot, q_ref, dt)
        for _ in range(self.corrections):
            q_next = self._correct(q_next)
        error_next = self._error(q_next)
        accept = ca.norm_inf(error_next) <= self.tolerance
        held = ca.if_else(accept, q_next, q)
        return ca.Function("nullspace_step", [q, qdot, q_ref, dt],
                           [held, ca.vertcat(ca.if_else(accept, error_next, self._error(q)), 1 - accept)])

    def _rollout(self, steps: int, probe: ca.Function | None = None) -> BatchedFunction:
        """A function (q0 (n,), q̇ (steps·n,), q_ref (steps·n,), dt[, probe parameters]) → (q (steps·n),
        errors (steps·dim)[, probe values (steps·m)]) for one run."""
        key = (steps, None if probe is None else probe.name())
        if key not in self._rollouts:
            n = self.robot.n_q
            q, qdot, q_ref, dt = ca.MX.sym("q", n), ca.MX.sym("qdot", n), ca.MX.sym("q_ref", n), ca.MX.sym("dt")
            step = self._step_function()
            held, errors = step(q, qdot, q_ref, dt)
            inputs, outputs = [q, qdot, q_ref, dt], [held, errors]
            if probe is not None:
                parameters = ca.MX.sym("p", probe.nnz_in(1))
                inputs.append(parameters)
                outputs.append(probe(held, parameters))
            accumulated = ca.Function("nullspace_step_probed", inputs, outputs).mapaccum("nullspace_rollout", steps)
            q0, qdots, q_refs = ca.MX.sym("q0", n), ca.MX.sym("qdot", n * steps), ca.MX.sym("q_ref", n * steps)
            arguments = [q0, ca.reshape(qdots, n, steps), ca.reshape(q_refs, n, steps), ca.repmat(dt, 1, steps)]
            symbols = [q0, qdots, q_refs, dt]
            if probe is not None:
                shared = ca.MX.sym("p", probe.nnz_in(1))  # the same at every step
                symbols.append(shared)
                arguments.append(ca.repmat(shared, 1, steps))
            results = accumulated(*arguments)
            name = f"nullspace_rollout_{steps}" + ("" if probe is None else f"_{probe.name()}")
            self._rollouts[key] = BatchedFunction(ca.Function(name, symbols, [ca.vec(r) for r in results]),
                                                  threaded=True)  # each element is a whole rollout
        return self._rollouts[key]

    def _probe(self, probe: ca.Function) -> BatchedFunction:
        if probe.name() not in self._probes:
            self._probes[probe.name()] = BatchedFunction(probe)
        return self._probes[probe.name()]

    def settle_onto_task(self, q: np.ndarray, threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Gauss–Newton from q (B, n) onto the locked task: q (B, n) and the remaining errors (B, dim).
        The last result is kept: a study settles the same start before every trial."""
        q = np.asarray(q, dtype=float)
        last = self._last_settled
        if last is not None and last[0].shape == q.shape and np.array_equal(last[0], q):
            return last[1].copy(), last[2].copy()
        q_settled, errors = self._settle(q, threads=threads)
        self._last_settled = (q.copy(), q_settled.copy(), errors.copy())
        return q_settled, errors

    def integrate(self, q_start: np.ndarray, qdot: np.ndarray, dt: float, reference: np.ndarray | None = None,
                  probe: ca.Function | None = None, probe_parameters: np.ndarray | None = None,
                  threads: int | None = None) -> tuple[np.ndarray, ...]:
        """Roll out from q_start (B, n) with velocities q̇ (B, N−1, n), time step dt (s).

        ``reference`` (B, N−1, n): the configurations q_ref,k the motion is pulled towards when
        ``tracking_gain`` > 0 (default: q_start integrated without projection, q_start + Σ q̇ Δt).
        Returns q (B, N, n) with q[:, 0] the start settled onto the task, the locked task's
        errors (B, N, dim) at every step, and the number of refused steps of each run (B,); with a
        ``probe`` (a CasADi function (q (n,), parameters (p,)) → (m,), dense, with a unique name)
        also its values (B, N, m) at every configuration, for the given ``probe_parameters`` (p,).
        The runs are split over ``threads`` (default: every CPU); the numbers do not depend on it.
        """
        qdot = np.asarray(qdot, dtype=float)
        B, steps, n = qdot.shape
        if reference is None:
            reference = q_start[:, None] + np.cumsum(qdot, axis=1) * dt - qdot * dt
        q0, e0 = self.settle_onto_task(q_start, threads)
        arguments: list[np.ndarray | float] = [q0, qdot.reshape(B, steps * n), np.asarray(reference).reshape(B, steps * n), dt]
        if probe is not None:
            parameters = np.asarray([] if probe_parameters is None else probe_parameters, dtype=float).reshape(-1)
            if parameters.size != probe.nnz_in(1):
                raise ValueError(f"the probe {probe.name()} takes {probe.nnz_in(1)} parameters, got {parameters.size}")
            arguments.append(parameters)
        q, errors, *probed = self._rollout(steps, probe)(*arguments, threads=threads)
        q = np.concatenate([q0[:, None], q.reshape(B, steps, n)], axis=1)
        errors = errors.reshape(B, steps, -1)
        refused = errors[:, :, -1].sum(axis=1).round().astype(int)
        errors = np.concatenate([e0[:, None], errors[:, :, :-1]], axis=1)
        if probe is None:
            return q, errors, refused
        first = self._probe(probe)(q0, arguments[-1])[0]
        values = np.concatenate([first.reshape(B, 1, -1), probed[0].reshape(B, steps, -1)], axis=1)
        return q, errors, refused, values
