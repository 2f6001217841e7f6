"""The STIFF-FLOP continuum robot: constant-curvature modules chained (paper, Section III).

Internal variables ``q = [Q_1, ..., Q_n]`` (``3n`` numbers, metres): ``Q_i`` is the tip of module
``i`` in the tip frame of module ``i-1``. The module rotation ``R_(i-1)i`` is the paper's matrix,

    R = 1/(QᵀQ) [[-Q1²+Q2²+Q3², -2Q1Q2, 2Q1Q3], [-2Q1Q2, Q1²-Q2²+Q3², 2Q2Q3], [-2Q1Q3, -2Q2Q3, Q3²-Q1²-Q2²]],

and the chain gives ``y = Q_1 + R_01 Q_2 + R_01 R_12 Q_3 + ...``, ``R_0n = R_01 R_12 ... R_(n-1)n``.

Task vector (5-D): ``W = [y, θ1, θ2]`` with ``z = R_0n e3`` the tip axis and
``θ1 = atan2(z_x, z_z)``, ``θ2 = atan2(z_y, z_z)``: the tilt of the tip axis seen in the xz and
yz planes. At the upright straight pose ``dθ/dz_xy`` is the identity, and the map stays smooth and
well conditioned for every axis in the upper half space (``z_z > 0``), which covers the studies.

Everything is built once as CasADi SX expressions with exact Jacobians, compiled, and evaluated on
one configuration ``(3n,)`` or a batch ``(B, 3n)`` in a single mapped call.
"""

from __future__ import annotations

from typing import cast

import casadi as ca
import numpy as np

from kinematics.compiled import BatchedFunction, build_function
from kinematics.least_squares import DampedLeastSquares
from kinematics.target import BodyPoint, TargetRobot, TipTarget

# Below this squared bending ratio (ρ/Q3)², the arc functions use their Taylor series: the exact
# branch is finite there too, but its derivative through √(Q1²+Q2²) is not at ρ = 0.
_SMALL_BEND = 1e-8


def module_rotation(Q: ca.SX) -> ca.SX:
    """The paper's R_(i-1)i for a module tip ``Q (3,)``: a proper rotation for every Q ≠ 0."""
    a, b, c = Q[0], Q[1], Q[2]
    rows = [
        ca.horzcat(-a * a + b * b + c * c, -2 * a * b, 2 * a * c),
        ca.horzcat(-2 * a * b, a * a + c * c - b * b, 2 * b * c),
        ca.horzcat(-2 * a * c, -2 * b * c, c * c - a * a - b * b),
    ]
    return ca.vertcat(*rows) / ca.dot(Q, Q)


def _half_bend(Q: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """(straight, α, α²) of a module tip ``Q (3,)``: α = atan2(ρ, Q3), half the bending angle, with
    ρ = √(Q1²+Q2²). ``straight`` marks where the arc functions use their Taylor branch in α²; α is
    fed a safe ρ² there, so that neither it nor its derivative is evaluated at ρ = 0; α² is the
    atan² series x² − 2x⁴/3 in x² = ρ²/Q3², for that branch."""
    rho2 = Q[0] ** 2 + Q[1] ** 2
    straight = ca.logic_and(rho2 < _SMALL_BEND * Q[2] ** 2, Q[2] > 0)
    alpha = ca.atan2(ca.sqrt(ca.if_else(straight, 1.0, rho2)), Q[2])
    x2 = rho2 / Q[2] ** 2
    return straight, alpha, x2 - 2.0 * x2**2 / 3.0


def module_point(Q: ca.SX, fraction: ca.SX | float) -> ca.SX:
    """Point at ``fraction`` ∈ [0, 1] of the module's arc, in the module's base frame.

    With α = atan2(ρ, Q3) (half the bending angle), ρ = √(Q1²+Q2²) and k = sin(fα)/sin α:
    p = k (|Q| cos(fα) e3 + k (Q1, Q2, 0)); p(1) = Q. Smooth and finite at ρ = 0 in value and
    derivative (Taylor branch in α² there, :func:`_half_bend`).
    """
    straight, alpha, alpha2 = _half_bend(Q)
    norm = ca.sqrt(ca.dot(Q, Q))
    k_exact = ca.sin(fraction * alpha) / ca.sin(alpha)
    cos_exact = ca.cos(fraction * alpha)
    f2 = fraction**2  # the series branch: k and cos to O(α⁴)
    k_series = fraction * (1 + (1 - f2) * alpha2 / 6 + (1 - f2) * (7 - 3 * f2) * alpha2**2 / 360)
    cos_series = 1 - f2 * alpha2 / 2 + f2**2 * alpha2**2 / 24
    k = ca.if_else(straight, k_series, k_exact)
    cos_f = ca.if_else(straight, cos_series, cos_exact)
    return k * ca.vertcat(k * Q[0], k * Q[1], norm * cos_f)


def module_arc_length(Q: ca.SX) -> ca.SX:
    """Arc length L = |Q| α / sin α of a module with tip ``Q (3,)`` (:func:`_half_bend`); smooth at
    ρ = 0 (series α/sin α = 1 + α²/6 + 7α⁴/360 there)."""
    straight, alpha, alpha2 = _half_bend(Q)
    ratio = ca.if_else(straight, 1 + alpha2 / 6 + 7 * alpha2**2 / 360, alpha / ca.sin(alpha))
    return ca.sqrt(ca.dot(Q, Q)) * ratio


def module_points_uniform(Q: ca.SX, count: int) -> list[ca.SX]:
    """The points at fractions j/count, j = 1..count, of the module's arc (base frame), without trig
    where ``count`` is a power of two.

    With x = α/count, c = cos x: sin(jx)/sin α = U_(j−1)(c)/U_(count−1)(c) and cos(jx) = T_j(c)
    (Chebyshev polynomials, by their recurrences), so p_j = k (|Q| T_j e3 + k (Q1, Q2, 0)) with
    k = U_(j−1)/U_(count−1). cos α = Q3/|Q|, and c follows by half angles, c ← √((1 + c)/2), when
    ``count`` is a power of two (else c = cos(α/count)). Finite and smooth at the straight pose
    (c = 1: U_(j−1) = j, T_j = 1, p_j = (j/count) Q) with no branch.
    """
    norm = ca.sqrt(ca.dot(Q, Q))
    if count & (count - 1) == 0:
        c = Q[2] / norm
        for _ in range(count.bit_length() - 1):
            c = ca.sqrt((1 + c) / 2)
    else:
        c = ca.cos(ca.atan2(ca.sqrt(Q[0] ** 2 + Q[1] ** 2), Q[2]) / count)
    U, T = [ca.SX(1.0), 2 * c], [ca.SX(1.0), c]  # U_0, U_1; T_0, T_1
    while len(U) < count:
        U.append(2 * c * U[-1] - U[-2])
    while len(T) <= count:
        T.append(2 * c * T[-1] - T[-2])
    points = []
    for j in range(1, count + 1):
        k = U[j - 1] / U[count - 1]
        points.append(k * ca.vertcat(k * Q[0], k * Q[1], norm * T[j]))
    return points


def polyline_distance(points: list[ca.SX], center: ca.SX) -> ca.SX:
    """Distance from ``center (3,)`` to the polyline through ``points`` (each (3,)), symbolically."""
    squared = []
    for start, end in zip(points[:-1], points[1:]):
        segment = end - start
        length2 = ca.dot(segment, segment)
        along = ca.dot(center - start, segment) / ca.if_else(length2 > 0, length2, 1.0)
        offset = start + ca.fmin(ca.fmax(along, 0.0), 1.0) * segment - center
        squared.append(ca.dot(offset, offset))
    closest = squared[0]
    for value in squared[1:]:
        closest = ca.fmin(closest, value)
    return ca.sqrt(closest)


def tip_axis_angles(axis: ca.SX) -> ca.SX:
    """θ = [atan2(z_x, z_z), atan2(z_y, z_z)] of a unit axis ``z (3,)``."""
    return ca.vertcat(ca.atan2(axis[0], axis[2]), ca.atan2(axis[1], axis[2]))


class ContinuumRobot(TargetRobot):
    """A chain of ``n_modules`` constant-curvature modules (a :class:`~kinematics.target.TargetRobot`:
    s ∈ [0, n] along the backbone, one unit per module; its limits are the modules' stretch).

    Parameters
    ----------
    n_modules : number of modules n (the STIFF-FLOP prototype has 3).
    rest_length : length L0 of one module at rest (metres); the straight pose is Q_i = (0, 0, L0).
    body_radius : radius of the soft body around the backbone (metres), for contact checks.
    stretch_limits : (shortest, longest) arc length a module can take, in rest lengths: a
        configuration with a module outside them is beyond the robot (:meth:`within_limits`).
    """

    def __init__(self, n_modules: int = 3, rest_length: float = 0.1, body_radius: float = 0.0125,
                 stretch_limits: tuple[float, float] = (0.25, 2.5)):
        if not (isinstance(n_modules, (int, np.integer)) and n_modules >= 1):
            raise ValueError(f"n_modules must be a positive integer, got {n_modules!r}")
        for name, value in (("rest_length", rest_length), ("body_radius", body_radius)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite length in metres, got {value!r}")
        self.n_modules = int(n_modules)
        self.rest_length = float(rest_length)
        self.body_radius = float(body_radius)
        low, high = (float(v) for v in stretch_limits)
        if not (np.isfinite(high) and 0 < low < 1 < high):
            raise ValueError(f"stretch_limits must be (shortest, longest) with 0 < shortest < 1 < longest rest lengths, "
                             f"got {tuple(stretch_limits)!r}")
        self.stretch_limits = (low, high)
        self.n_q = 3 * self.n_modules
        self.label = str(self.n_modules)
        self.segment_name = "module"
        self._q = ca.SX.sym("q", self.n_q)
        self._functions: dict[tuple, BatchedFunction] = {}

    # ------------------------------------------------------------------ symbolic chain
    def module_tip(self, q: ca.SX, i: int) -> ca.SX:
        """Q_i (3,) of module i (0-based) from the symbolic configuration."""
        return q[3 * i : 3 * i + 3]

    def frames(self, q: ca.SX) -> tuple[list[ca.SX], list[ca.SX]]:
        """Base positions p_i (3,) and rotations R_0i (3, 3) of every module, i = 0..n."""
        positions, rotations = [ca.SX.zeros(3)], [ca.SX.eye(3)]
        for i in range(self.n_modules):
            Q = self.module_tip(q, i)
            positions.append(positions[-1] + rotations[-1] @ Q)
            rotations.append(rotations[-1] @ module_rotation(Q))
        return positions, rotations

    def symbolic_task(self, q: ca.SX) -> ca.SX:
        """W(q) (5,) as a CasADi expression: tip position and the two tip-axis angles."""
        positions, rotations = self.frames(q)
        return ca.vertcat(positions[-1], tip_axis_angles(rotations[-1][:, 2]))

    def symbolic_point(self, q: ca.SX, module: int, fraction: ca.SX | float) -> ca.SX:
        """Backbone point at ``fraction`` of module ``module`` (0-based), in the base frame."""
        positions, rotations = self.frames(q)
        return positions[module] + rotations[module] @ module_point(self.module_tip(q, module), fraction)

    def symbolic_module_lengths(self, q: ca.SX) -> ca.SX:
        """Arc length of every module (n,) m as a CasADi expression (:meth:`module_lengths`)."""
        return ca.vertcat(*[module_arc_length(self.module_tip(q, i)) for i in range(self.n_modules)])

    # ------------------------------------------------------------------ compiled functions
    def _function(self, key: tuple) -> BatchedFunction:
        if key not in self._functions:
            self._functions[key] = BatchedFunction(self._build(key))
        return self._functions[key]

    def _build(self, key: tuple) -> ca.Function:
        q = self._q
        kind = key[0]
        if kind == "tip":
            positions, rotations = self.frames(q)
            return build_function("tip", [q], [positions[-1], rotations[-1]], ["q"], ["y", "R"])
        if kind == "task":
            W = self.symbolic_task(q)
            return build_function("task", [q], [W, ca.jacobian(W, q)], ["q"], ["W", "J"])
        if kind == "point":
            module = key[1]
            fraction = ca.SX.sym("fraction")
            p = self.symbolic_point(q, module, fraction)
            return build_function(
                f"point_{module}", [q, fraction], [p, ca.jacobian(p, q)], ["q", "f"], ["p", "J"]
            )
        if kind == "body":
            per_module = key[1]
            points = self.symbolic_body(q, per_module)
            return build_function(f"body_{per_module}", [q], [ca.horzcat(*points).T], ["q"], ["points"])
        if kind == "probe":
            _, module, per_module, n_centers, index = key
            fraction = ca.SX.sym("fraction")
            centers = ca.SX.sym("centers", 3, n_centers)
            tracked, distances = self.symbolic_probe(q, module, fraction, index, per_module, centers)
            return build_function(f"probe_{module}_{per_module}_{n_centers}", [q, fraction, centers],
                                  [tracked, ca.vertcat(*distances)], ["q", "f", "centers"], ["p", "d"])
        raise KeyError(key)

    def locate(self, s: float, per_module: int) -> tuple[int, float, int]:
        """Where arc parameter s is: its module (0-based), the fraction along it, and the index of the
        body point (:meth:`symbolic_body` with ``per_module``) at s, or −1 when s falls between them."""
        module, fraction = self._check_arc(s)
        index = float(s) * per_module
        return module, fraction, int(round(index)) if float(index).is_integer() else -1

    def symbolic_probe(self, q: ca.SX, module: int, fraction: ca.SX | float, index: int, per_module: int,
                       centers: ca.SX) -> tuple[ca.SX, list[ca.SX]]:
        """The point at (module, fraction) of :meth:`locate` (body point ``index`` when ≥ 0, else its
        own arc) and the distance from each column of ``centers`` (3, k) to the body polyline."""
        points = self.symbolic_body(q, per_module)
        tracked = points[index] if index >= 0 else self.symbolic_point(q, module, fraction)
        return tracked, [polyline_distance(points, centers[:, k]) for k in range(centers.shape[1])]

    def symbolic_body(self, q: ca.SX, per_module: int) -> list[ca.SX]:
        """Backbone points (3,) base first, ``per_module`` equally spaced (in arc fraction) per module."""
        positions, rotations = self.frames(q)
        points = [positions[0]]
        for i in range(self.n_modules):
            points += [positions[i] + rotations[i] @ p for p in module_points_uniform(self.module_tip(q, i), per_module)]
        return points

    # ------------------------------------------------------------------ validation
    def check_configuration(self, q: np.ndarray, name: str = "q") -> np.ndarray:
        """Validate ``q`` of shape (3n,) or (B, 3n): finite, no degenerate module (Q_i = 0)."""
        q = np.asarray(q, dtype=float)
        if q.ndim not in (1, 2) or q.shape[-1] != self.n_q:
            raise ValueError(
                f"{name} must have shape ({self.n_q},) or (B, {self.n_q}) for {self.n_modules} modules, "
                f"got {q.shape}"
            )
        if not np.all(np.isfinite(q)):
            raise ValueError(f"{name} contains NaN or inf; every internal variable must be finite")
        module_norms = np.linalg.norm(q.reshape(*q.shape[:-1], self.n_modules, 3), axis=-1)
        degenerate = module_norms < 1e-9 * self.rest_length
        modules = q.reshape(*q.shape[:-1], self.n_modules, 3)
        folded = (np.hypot(modules[..., 0], modules[..., 1]) < 1e-12 * self.rest_length) & (modules[..., 2] < 0)
        if np.any(degenerate) or np.any(folded):
            index = np.argwhere(degenerate | folded)[0]
            raise ValueError(
                f"{name}: module {int(index[-1]) + 1} is degenerate (Q_i = 0, or Q_i = (0, 0, <0): a full "
                f"circle, at batch index {tuple(int(i) for i in index[:-1])}); a module tip must be away from its base"
            )
        return q

    def _check_arc(self, s: float) -> tuple[int, float]:
        if not (isinstance(s, (int, float, np.integer, np.floating)) and not isinstance(s, bool)
                and np.isfinite(s) and 0.0 <= s <= self.n_modules):
            raise ValueError(f"arc parameter s must be a number in [0, {self.n_modules}], got {s!r}")
        module = min(int(np.floor(s)), self.n_modules - 1)
        return module, float(s) - module

    # ------------------------------------------------------------------ public evaluation
    def task(self, q: np.ndarray) -> np.ndarray:
        """Task vector W = [y, θ1, θ2], (5,) or (B, 5): metres and radians."""
        return self.task_and_jacobian(q)[0]

    def task_jacobian(self, q: np.ndarray) -> np.ndarray:
        """Exact dW/dq, (5, 3n) or (B, 5, 3n)."""
        return self.task_and_jacobian(q)[1]

    def task_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """W and dW/dq from one evaluation (the fast path of loops that need both)."""
        W, J = self._function(("task",))(self.check_configuration(q))
        return W, J

    def point_and_jacobian(self, q: np.ndarray, s: BodyPoint) -> tuple[np.ndarray, np.ndarray]:
        """The backbone point at arc parameter s ∈ [0, n] (s = n: the tip), (3,) or (B, 3), and its
        exact Jacobian, (3, 3n) or (B, 3, 3n), from one evaluation."""
        module, fraction = self._check_arc(self._arc_parameter(s))
        point, jacobian = self._function(("point", module))(self.check_configuration(q), fraction)
        return point, jacobian

    def body_points(self, q: np.ndarray, per_module: int = 8) -> np.ndarray:
        """Points along the whole backbone, base first: (1 + n·per_module, 3) or (B, ·, 3)."""
        if not (isinstance(per_module, (int, np.integer)) and per_module >= 1):
            raise ValueError(f"per_module must be a positive integer, got {per_module!r}")
        return self._function(("body", int(per_module)))(self.check_configuration(q))[0]

    def probe(self, q: np.ndarray, s: BodyPoint, centers: np.ndarray, per_module: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """What scoring a configuration needs, in one compiled call: the backbone point at arc
        parameter s, (3,) or (B, 3), and the distance from each of ``centers`` (k, 3) to the backbone
        polyline through :meth:`body_points` (``per_module``), (k,) or (B, k) metres."""
        module, fraction, index = self.locate(self._arc_parameter(s), per_module)
        centers = np.asarray(centers, dtype=float).reshape(-1, 3)
        if not np.all(np.isfinite(centers)):
            raise ValueError(f"centers must be finite points (k, 3) in metres, got {centers.tolist()}")
        tracked, distances = self._function(("probe", module, int(per_module), len(centers), index))(
            self.check_configuration(q), fraction, centers.reshape(-1))
        return tracked, distances

    # ------------------------------------------------------------------ configurations
    def module_lengths(self, q: np.ndarray) -> np.ndarray:
        """Arc length of every module (..., n) m for configurations (..., 3n): L = |Q| α / sin α,
        α = atan2(√(Q1² + Q2²), Q3) (a straight module: L = |Q|)."""
        modules = np.asarray(q, dtype=float).reshape(*np.shape(q)[:-1], self.n_modules, 3)
        alpha = np.arctan2(np.hypot(modules[..., 0], modules[..., 1]), modules[..., 2])
        return np.linalg.norm(modules, axis=-1) / np.sinc(alpha / np.pi)

    def stretch(self, q: np.ndarray) -> np.ndarray:
        """Every module's arc length in rest lengths, (..., n), for configurations (..., 3n)."""
        return self.module_lengths(q) / self.rest_length

    def within_limits(self, q: np.ndarray) -> np.ndarray:
        """Whether every module is within :attr:`stretch_limits`: (..., 3n) → (...) bool."""
        stretch = self.stretch(q)
        return np.all((stretch >= self.stretch_limits[0]) & (stretch <= self.stretch_limits[1]), axis=-1)

    def straight(self) -> np.ndarray:
        """The rest pose: every module straight at its rest length, (3n,)."""
        return np.tile([0.0, 0.0, self.rest_length], self.n_modules)

    @property
    def total_length(self) -> float:
        """Backbone length at rest, n·L0 (metres)."""
        return self.n_modules * self.rest_length

    # ------------------------------------------------------------------ the target-robot interface
    @property
    def tip_parameter(self) -> float:
        """s = n: the tip."""
        return float(self.n_modules)

    def reach(self, s: BodyPoint | None = None) -> float:
        """Rest arc length (m) from the base to s (default: the tip, n·L0)."""
        return self.total_length if s is None else self._arc_parameter(s) * self.rest_length

    @property
    def length_scale(self) -> float:
        """L0 (m)."""
        return self.rest_length

    @property
    def q_scale(self) -> float:
        """L0 (m): q holds module tips."""
        return self.rest_length

    def start(self) -> np.ndarray:
        """The straight pose (3n,)."""
        return self.straight()

    def symbolic_tip(self, q: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Tip position y (3,) and rotation R_0n (3, 3)."""
        positions, rotations = self.frames(q)
        return positions[-1], rotations[-1]

    def check_parameter(self, s: float) -> float:
        """Arc parameter s ∈ [0, n] as a float (:meth:`_check_arc`'s refusal otherwise)."""
        self._check_arc(s)
        return float(s)

    def _arc_parameter(self, s: BodyPoint) -> float:
        """s as given (a number: the arc parameter); a frame name refused (:meth:`check_point`)."""
        if isinstance(s, str):
            self.check_point(s)
        return cast(float, s)  # (unchanged: the callers check the number, as before)

    def symbolic_point_at(self, q: ca.SX, s: BodyPoint) -> ca.SX:
        """Backbone point at arc parameter s ∈ [0, n] (3,)."""
        module, fraction = self._check_arc(self._arc_parameter(s))
        return self.symbolic_point(q, module, fraction)

    def symbolic_probe_at(self, q: ca.SX, s: BodyPoint, per_segment: int, centers: ca.SX) -> tuple[ca.SX, list[ca.SX]]:
        """:meth:`symbolic_probe` at arc parameter s (:meth:`locate`)."""
        module, fraction, index = self.locate(self._arc_parameter(s), per_segment)
        return self.symbolic_probe(q, module, fraction, index, per_segment, centers)

    def symbolic_limit_usage(self, q: ca.SX) -> ca.SX:
        """Every module's arc length in rest lengths (n,)."""
        return self.symbolic_module_lengths(q) / self.rest_length

    def tip_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tip position (3,) or (B, 3) m and rotation (3, 3) or (B, 3, 3), one compiled call."""
        position, rotation = self._function(("tip",))(self.check_configuration(q))
        return position, rotation

    @property
    def usage_limits(self) -> tuple[float, float]:
        """:attr:`stretch_limits`."""
        return self.stretch_limits

    def limit_usage(self, q: np.ndarray) -> np.ndarray:
        """:meth:`stretch`: every module's arc length in rest lengths (..., n)."""
        return self.stretch(q)

    @property
    def limits_description(self) -> str:
        """The limits in words, for messages."""
        low, high = self.stretch_limits
        return f"every module within {low:g}–{high:g}× its rest length"

    def follow_tip(self, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`inverse_kinematics` with the tip upright."""
        return self.inverse_kinematics(targets)

    def tip_target(self, position: np.ndarray | None, angles: np.ndarray | None) -> TipTarget:
        """The given position and tilt angles (no rotation: the roll is not given); where both are
        left out, the straight pose's tip: angles (0, 0) and its whole rotation."""
        if position is None and angles is None:
            start_position, start_rotation = self.tip_pose(self.start())
            return TipTarget(start_position, np.zeros(2), start_rotation)
        position = self.tip_position(self.start()) if position is None else np.asarray(position, dtype=float)
        return TipTarget(position, np.zeros(2) if angles is None else np.asarray(angles, dtype=float), None)

    def inverse_kinematics(
        self,
        targets: np.ndarray,
        q0: np.ndarray | None = None,
        tip_angles: np.ndarray | None = None,
        damping: float = 1e-6,
        iterations: int = 50,
        tolerance: float = 1e-10,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Damped least squares tracking of tip positions with a fixed tip orientation.

        targets : (N, 3) tip positions (metres). tip_angles : (2,) θ held fixed (default: upright).
        Each step starts from the previous solution (the first from ``q0``, default straight) and
        iterates q ← q + Jᵀ(JJᵀ + λ²I)⁻¹ (W* − W(q)) with λ² = ``damping``.
        Returns q (N, 3n) and the task residual norms (N,).
        """
        targets = np.asarray(targets, dtype=float)
        if targets.ndim != 2 or targets.shape[1] != 3 or not np.all(np.isfinite(targets)):
            raise ValueError(f"targets must be a finite (N, 3) array of tip positions, got {targets.shape}")
        q0 = self.check_configuration(self.straight() if q0 is None else q0, "q0")
        angles = np.zeros(2) if tip_angles is None else np.asarray(tip_angles, dtype=float)
        goals = np.column_stack([targets, np.broadcast_to(angles, (len(targets), 2))])
        solver = DampedLeastSquares(damping=damping, iterations=iterations, tolerance=tolerance)

        def residual_to(goal: np.ndarray):
            def residual(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                W, J = self.task_and_jacobian(q)
                return goal - W, J
            return residual

        solution = solver.track(residual_to, goals, q0)
        residuals = np.linalg.norm(goals - self.task(solution), axis=1)
        return solution, residuals
