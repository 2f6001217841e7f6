"""A serial arm from a URDF as a target robot (:class:`~kinematics.target.TargetRobot`).

The body is the chain polyline of :meth:`SerialArm.symbolic_chain_points` (the root, the chain's
joint origins, the tip frame's origin) grown by ``body_radius``; s ∈ [0, n_segments] runs along
it, one unit per segment, so s = n_segments is the tip frame's origin and an integer s a vertex.
The limits are the URDF's joint position limits, each joint's position read as a fraction of its
range (0 at the lower limit, 1 at the upper; 0.5 for a continuous joint, which has none).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import casadi as ca
import numpy as np

from kinematics.compiled import BatchedFunction, build_function, function_name
from kinematics.continuum import polyline_distance
from kinematics.serial_arm import ArmError, SerialArm
from kinematics.target import BodyPoint, TargetRobot, TipTarget, point_label

IK_MARGIN = 0.02  # the transfer's IK keeps each joint this fraction of its range inside its limits
IK_PULL = 1e-3  # weight of the pull towards the start, against the step's own motion (redundant arms)
IK_TOLERANCE = 1e-6  # m: a tip farther than this from its target was not brought there


class ArmRobot(TargetRobot):
    """A fixed-base serial arm (:class:`~kinematics.serial_arm.SerialArm`) as a target robot.

    Parameters
    ----------
    urdf_path, tip_frame, locked : as :class:`~kinematics.serial_arm.SerialArm`.
    body_radius : m, the links' radius around the chain polyline (for contact).
    start : (n,) joint values (rad or m) motions start from, within the limits (default: the middle
        of each joint's range, 0 for a continuous joint).
    """

    def __init__(self, urdf_path: str | Path, tip_frame: str, body_radius: float,
                 locked: Mapping[str, float] | None = None, start: np.ndarray | None = None):
        if not (np.isfinite(body_radius) and body_radius > 0):
            raise ArmError(f"body_radius must be a positive finite length in metres, got {body_radius!r}")
        self.arm = SerialArm(urdf_path, tip_frame, locked)
        self.n_q = self.arm.dof
        self.body_radius = float(body_radius)
        self.label = function_name(f"{self.arm.model.name}_{tip_frame}_{self.n_q}")
        self.segment_name = "link"
        self.lower, self.upper = self.arm.lower, self.arm.upper
        self._finite = np.isfinite(self.lower) & np.isfinite(self.upper)
        self._q = ca.SX.sym("q", self.n_q)
        self._chain = self.arm.symbolic_chain_points(self._q)  # (n_points, 3) SX
        self._segments = self._chain.shape[0] - 1
        if self._segments < 1:
            raise ArmError(f"URDF {self.arm.urdf_path}: the chain to {tip_frame!r} has no length (its joints all sit at the "
                           f"root); expected links between the root and the tip")
        middle = np.where(self._finite, (np.where(self._finite, self.lower, 0) + np.where(self._finite, self.upper, 0)) / 2, 0.0)
        start = middle if start is None else np.asarray(start, dtype=float)
        if start.shape != (self.n_q,) or not np.all(np.isfinite(start)):
            raise ArmError(f"start must be {self.n_q} finite joint values ({', '.join(self.arm.joint_names)}), got {start.tolist()}")
        if not self.arm.within_limits(start):
            bad = [f"{n} = {v:g} not in [{lo:g}, {hi:g}]" for n, v, lo, hi in
                   zip(self.arm.joint_names, start, self.lower, self.upper) if not lo <= v <= hi]
            raise ArmError(f"start configuration outside the joint limits: {'; '.join(bad)}; expected every joint within its URDF limits")
        self._start = start
        self._functions: dict[tuple, BatchedFunction] = {}
        self._follow: ca.Function | None = None

    # ------------------------------------------------------------------ the body's parameter
    @property
    def tip_parameter(self) -> float:
        """The number of segments of the chain polyline."""
        return float(self._segments)

    def _segment_lengths(self) -> np.ndarray:
        points = self.arm.chain_points(self._start)
        return np.linalg.norm(np.diff(points, axis=0), axis=1)

    def check_point(self, point: BodyPoint) -> BodyPoint:
        """s (:meth:`check_parameter`), or the name of a frame on the chain to the tip (:class:`ArmError`
        naming the chain's frames otherwise): its origin is the point."""
        if isinstance(point, str):
            self.arm.chain_frame(point)
            return point
        return self.check_parameter(point)

    def reach(self, s: BodyPoint | None = None) -> float:
        """The chain's reach (:meth:`SerialArm.reach`, m) for the tip, or for a frame's name up to that
        frame; for s, the polyline's length from the root to s at the start configuration."""
        if s is None or isinstance(s, str):
            return self.arm.reach(s)
        segment, fraction = self._locate(self.check_parameter(s))
        lengths = self._segment_lengths()
        return float(lengths[:segment].sum() + fraction * lengths[segment])

    @property
    def length_scale(self) -> float:
        """The mean segment length (m)."""
        return self.arm.reach() / self._segments

    @property
    def q_scale(self) -> float:
        """1 (rad)."""
        return 1.0

    def start(self) -> np.ndarray:
        return self._start.copy()

    def check_configuration(self, q: np.ndarray, name: str = "q") -> np.ndarray:
        return self.arm.check_configuration(q)

    def _locate(self, s: float) -> tuple[int, float]:
        segment = min(int(np.floor(s)), self._segments - 1)
        return segment, float(s) - segment

    # ------------------------------------------------------------------ symbolic
    def _vertex(self, chain: ca.SX, k: int) -> ca.SX:
        return chain[k, :].T

    def _chain_of(self, q: ca.SX) -> ca.SX:
        return self._chain if q is self._q else self.arm.symbolic_chain_points(q)

    def symbolic_tip(self, q: ca.SX) -> tuple[ca.SX, ca.SX]:
        return self.arm.symbolic_tip(q)

    def symbolic_point_at(self, q: ca.SX, s: BodyPoint) -> ca.SX:
        if isinstance(s, str):
            return self.arm.symbolic_frame(s, q)[0]
        segment, fraction = self._locate(self.check_parameter(s))
        chain = self._chain_of(q)
        start, end = self._vertex(chain, segment), self._vertex(chain, segment + 1)
        if fraction == 0.0:
            return start
        return end if fraction == 1.0 else start + fraction * (end - start)

    def symbolic_body(self, q: ca.SX, per_segment: int) -> list[ca.SX]:
        chain = self._chain_of(q)
        points = [self._vertex(chain, 0)]
        for k in range(self._segments):
            start, end = self._vertex(chain, k), self._vertex(chain, k + 1)
            points += [start + (j / per_segment) * (end - start) for j in range(1, per_segment)] + [end]
        return points

    def symbolic_probe_at(self, q: ca.SX, s: BodyPoint, per_segment: int, centers: ca.SX) -> tuple[ca.SX, list[ca.SX]]:
        chain = self._chain_of(q)
        vertices = [self._vertex(chain, k) for k in range(self._segments + 1)]  # the body's polyline (its points are on it)
        return self.symbolic_point_at(q, s), [polyline_distance(vertices, centers[:, k]) for k in range(centers.shape[1])]

    def symbolic_limit_usage(self, q: ca.SX) -> ca.SX:
        """:meth:`limit_usage` as a CasADi expression."""
        rows = [(q[i] - self.lower[i]) / (self.upper[i] - self.lower[i]) for i in range(self.n_q) if self._finite[i]]
        return ca.vertcat(*rows) if rows else ca.SX(0.5)

    # ------------------------------------------------------------------ batched
    def _function(self, key: tuple) -> BatchedFunction:
        if key not in self._functions:
            q, kind = self._q, key[0]
            if kind == "tip":
                function = build_function(f"arm_tip_{self.label}", [q], list(self.symbolic_tip(q)), ["q"], ["p", "R"])
            elif kind == "frame_point":
                point = self.arm.symbolic_frame(key[1], q)[0]
                function = build_function(f"arm_frame_point_{self.label}_{key[1]}", [q], [point, ca.jacobian(point, q)],
                                          ["q"], ["p", "J"])
            elif kind == "point":
                fraction = ca.SX.sym("fraction")
                start, end = self._vertex(self._chain, key[1]), self._vertex(self._chain, key[1] + 1)
                point = start + fraction * (end - start)
                function = build_function(f"arm_point_{self.label}_{key[1]}", [q, fraction], [point, ca.jacobian(point, q)],
                                          ["q", "f"], ["p", "J"])
            elif kind == "body":
                function = build_function(f"arm_body_{self.label}_{key[1]}", [q], [ca.horzcat(*self.symbolic_body(q, key[1])).T],
                                          ["q"], ["points"])
            else:  # probe: s, per_segment, k
                _, s, per_segment, k = key
                centers = ca.SX.sym("centers", 3, k)
                tracked, distances = self.symbolic_probe_at(q, s, per_segment, centers)
                function = build_function(f"arm_probe_{self.label}_{point_label(s)}_{k}", [q, centers],
                                          [tracked, ca.vertcat(*distances, ca.SX(0, 1))], ["q", "centers"], ["p", "d"])
            self._functions[key] = BatchedFunction(function)
        return self._functions[key]

    def tip_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        position, rotation = self._function(("tip",))(self.check_configuration(q))
        return position, rotation

    def point_and_jacobian(self, q: np.ndarray, s: BodyPoint) -> tuple[np.ndarray, np.ndarray]:
        if isinstance(s, str):
            self.check_point(s)
            point, jacobian = self._function(("frame_point", s))(self.check_configuration(q))
            return point, jacobian
        segment, fraction = self._locate(self.check_parameter(s))
        point, jacobian = self._function(("point", segment))(self.check_configuration(q), fraction)
        return point, jacobian

    def body_points(self, q: np.ndarray, per_segment: int = 8) -> np.ndarray:
        if not (isinstance(per_segment, (int, np.integer)) and per_segment >= 1):
            raise ValueError(f"per_segment must be a positive integer, got {per_segment!r}")
        return self._function(("body", int(per_segment)))(self.check_configuration(q))[0]

    def probe(self, q: np.ndarray, s: BodyPoint, centers: np.ndarray, per_segment: int = 8) -> tuple[np.ndarray, np.ndarray]:
        s = self.check_point(s)
        centers = np.asarray(centers, dtype=float).reshape(-1, 3)
        if not np.all(np.isfinite(centers)):
            raise ValueError(f"centers must be finite points (k, 3) in metres, got {centers.tolist()}")
        tracked, distances = self._function(("probe", s, int(per_segment), len(centers)))(
            self.check_configuration(q), centers.reshape(-1))
        return tracked, distances

    # ------------------------------------------------------------------ limits
    @property
    def usage_limits(self) -> tuple[float, float]:
        return (0.0, 1.0)

    def limit_usage(self, q: np.ndarray) -> np.ndarray:
        """The position of each joint with limits as a fraction of its range, (..., m): 0 at the lower
        limit, 1 at the upper one (an arm of continuous joints only: one entry, 0.5)."""
        q = np.asarray(q, dtype=float)
        if not self._finite.any():
            return np.full(q.shape[:-1] + (1,), 0.5)
        return (q[..., self._finite] - self.lower[self._finite]) / (self.upper - self.lower)[self._finite]

    def within_limits(self, q: np.ndarray) -> np.ndarray:
        """Every joint within its URDF limits: (..., n) → (...) bool."""
        return self.arm.within_limits(q)

    @property
    def limits_description(self) -> str:
        return "every joint within its URDF limits"

    # ------------------------------------------------------------------ transfer and locks
    def _follow_solver(self) -> ca.Function:
        """IPOPT: the configuration nearest the previous one (and, weakly, the start) that puts the
        tip at the target, each joint within its limits less :data:`IK_MARGIN` of its range."""
        if self._follow is None:
            q, target, previous = self._q, ca.SX.sym("target", 3), ca.SX.sym("previous", self.n_q)
            position, _ = self.symbolic_tip(q)
            cost = ca.sumsqr(q - previous) + IK_PULL * ca.sumsqr(q - ca.DM(self._start))
            self._follow = ca.nlpsol(f"arm_follow_{self.label}", "ipopt",
                                     {"x": q, "p": ca.vertcat(target, previous), "f": cost, "g": position - target},
                                     {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-12,
                                      "ipopt.max_iter": 500})
        return self._follow

    def follow_tip(self, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint trajectories (N, n) bringing the tip through targets (N, 3) m, step by step from the
        start (IPOPT with the joint limits as bounds); and the tip's distance from each target (N,) m."""
        targets = np.asarray(targets, dtype=float)
        if targets.ndim != 2 or targets.shape[1] != 3 or not np.all(np.isfinite(targets)):
            raise ValueError(f"targets must be a finite (N, 3) array of tip positions, got {targets.shape}")
        solver = self._follow_solver()
        span = np.where(self._finite, self.upper - self.lower, 0.0)
        low = np.where(self._finite, self.lower + IK_MARGIN * span, -np.inf)
        high = np.where(self._finite, self.upper - IK_MARGIN * span, np.inf)
        previous = self._start
        solution = np.empty((len(targets), self.n_q))
        for k, target in enumerate(targets):
            result = solver(x0=previous, p=np.r_[target, previous], lbx=low, ubx=high, lbg=0.0, ubg=0.0)
            previous = np.clip(np.array(result["x"]).ravel(), low, high)
            solution[k] = previous
        residuals = np.linalg.norm(self.tip_position(solution) - targets, axis=1)
        return solution, residuals

    def tip_target(self, position: np.ndarray | None, angles: np.ndarray | None) -> TipTarget:
        """The tip frame at the start configuration (its position replaced by ``position`` if given).
        Tilt angles are a continuum robot's; an arm refuses them."""
        if angles is not None:
            raise ArmError("tip angles (θ1, θ2) are a continuum robot's tilt of its tip axis; an arm's lock holds its tool "
                           "axis where [robot] start puts it: leave [midpoint] tip_angles out")
        start_position, start_rotation = self.tip_pose(self._start)
        return TipTarget(start_position if position is None else np.asarray(position, dtype=float), None, start_rotation)
