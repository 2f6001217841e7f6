"""What the studies need of a target robot: the interface a continuum robot and a serial arm share.

A target robot has a configuration q (n_q,) and a body: a curve from its base (s = 0) to its tip
(s = :attr:`TargetRobot.tip_parameter`), parametrised by s so that each unit of s is one segment
of the body (a module of a continuum robot, a link of an arm's chain polyline). The layers above
(transfer, problem, nullspace tasks, outputs, recording) ask a robot only for what is here:

- the tracked point p_s(q) and the body's points for contact (a polyline with :attr:`body_radius`),
  symbolically (CasADi SX, for compiled rollouts and exact Jacobians) and batched (numpy);
- the tip frame (position and rotation), for locks;
- the limits: :meth:`limit_usage` per entry, within :attr:`usage_limits` where the robot is within
  its limits (a continuum module's arc length in rest lengths; an arm joint's position as a
  fraction of its range, 0 at its lower limit and 1 at its upper one);
- :meth:`reach` for scaling a demonstration, :meth:`start` the configuration every motion starts
  from, and :meth:`follow_tip` the configurations that bring the tip along a path.

Units: metres for positions; q in the robot's own units (metres for a continuum robot's internal
variables, radians or metres for an arm's joints). Batches are leading axes: q (B, n_q).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import casadi as ca
import numpy as np


BodyPoint = float | str  # a point of the body: its parameter s, or (an arm) the name of a frame on its chain


def point_name(point: BodyPoint) -> str:
    """A body point in words, for messages: "s = 3.5" or "frame 'panda_link4'"."""
    return f"frame {point!r}" if isinstance(point, str) else f"s = {point:g}"


def point_label(point: BodyPoint) -> str:
    """A body point as part of a compiled function's name (a frame's name, or s as digits)."""
    return f"frame_{point}" if isinstance(point, str) else f"{point:g}"


@dataclass(frozen=True)
class TipTarget:
    """Where a lock holds the tip: its position (3,) m, and its orientation as the tilt angles
    (θ1, θ2) rad of a continuum robot's task (``angles``) or as a rotation (3, 3) (``rotation``);
    either may be None where it is not known (a lock that needs it refuses)."""

    position: np.ndarray
    angles: np.ndarray | None = None
    rotation: np.ndarray | None = None


class TargetRobot(abc.ABC):
    """The target robot of a study (see the module docstring for what each part means).

    Attributes every robot sets: ``n_q`` (entries of q), ``body_radius`` (m, the body's radius
    around its polyline, for contact), ``label`` (a short identifier, used in compiled function
    names), ``segment_name`` (what one unit of s is called: "module", "link").
    """

    n_q: int
    body_radius: float
    label: str
    segment_name: str

    # ------------------------------------------------------------------ the body's parameter
    @property
    @abc.abstractmethod
    def tip_parameter(self) -> float:
        """s of the tip: the body is s ∈ [0, tip_parameter], one unit per segment."""

    def check_parameter(self, s: float) -> float:
        """``s`` as a float in [0, tip_parameter]; raises ValueError otherwise."""
        tip = self.tip_parameter
        if not (isinstance(s, (int, float, np.integer, np.floating)) and not isinstance(s, bool)
                and np.isfinite(s) and 0.0 <= s <= tip):
            raise ValueError(f"body parameter s must be a number in [0, {tip:g}] (0: the base, {tip:g}: the tip), got {s!r}")
        return float(s)

    def check_point(self, point: BodyPoint) -> BodyPoint:
        """A body point (:data:`BodyPoint`) this robot has: s checked by :meth:`check_parameter`; a
        frame name only on a robot with named frames (an arm), else ValueError."""
        if isinstance(point, str):
            raise ValueError(f"frame names are an arm's; this robot's body points are parameters s in "
                             f"[0, {self.tip_parameter:g}] along its {self.segment_name}s")
        return self.check_parameter(point)

    def body_point_count(self, per_segment: int) -> int:
        """Points of :meth:`body_points` with ``per_segment`` points per segment (the base included)."""
        return 1 + int(round(self.tip_parameter)) * int(per_segment)

    @abc.abstractmethod
    def reach(self, s: BodyPoint | None = None) -> float:
        """Length (m) of the body from its base to s (default: the tip) at its rest or starting
        shape: a demonstration is scaled by reach / the demonstrator's reach."""

    @property
    @abc.abstractmethod
    def length_scale(self) -> float:
        """A typical length of one segment (m): the unit of distances in the robot's optimisations."""

    @property
    @abc.abstractmethod
    def q_scale(self) -> float:
        """A typical size of a change of one entry of q (its units): the spread of perturbed starts."""

    @abc.abstractmethod
    def start(self) -> np.ndarray:
        """The configuration (n_q,) motions start from (a continuum robot's straight pose, an arm's home)."""

    @abc.abstractmethod
    def check_configuration(self, q: np.ndarray, name: str = "q") -> np.ndarray:
        """``q`` as floats, (n_q,) or (B, n_q), finite and usable; raises ValueError saying why not."""

    # ------------------------------------------------------------------ symbolic
    @abc.abstractmethod
    def symbolic_tip(self, q: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Tip position (3,) m and rotation (3, 3) (columns: the tip frame's axes) in the base frame."""

    @abc.abstractmethod
    def symbolic_point_at(self, q: ca.SX, s: BodyPoint) -> ca.SX:
        """The body point at s (3,) m (or the frame of that name's origin, :meth:`check_point`); raises
        ValueError for s outside [0, tip_parameter]."""

    @abc.abstractmethod
    def symbolic_body(self, q: ca.SX, per_segment: int) -> list[ca.SX]:
        """The body polyline's points (3,) each, base first, ``per_segment`` per segment."""

    @abc.abstractmethod
    def symbolic_probe_at(self, q: ca.SX, s: BodyPoint, per_segment: int, centers: ca.SX) -> tuple[ca.SX, list[ca.SX]]:
        """What scoring needs: the point at s (3,) and the distance (m) from each column of
        ``centers`` (3, k) to the body polyline of :meth:`symbolic_body`."""

    @abc.abstractmethod
    def symbolic_limit_usage(self, q: ca.SX) -> ca.SX:
        """:meth:`limit_usage` as a CasADi expression (m,), its twin up to rounding: a compiled
        rollout reports it, a constrained IK keeps each entry within :attr:`usage_limits`."""

    # ------------------------------------------------------------------ batched
    @abc.abstractmethod
    def tip_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tip position (3,) or (B, 3) m and rotation (3, 3) or (B, 3, 3)."""

    def tip_position(self, q: np.ndarray) -> np.ndarray:
        """Tip position (3,) or (B, 3) m."""
        return self.tip_pose(q)[0]

    def tip_rotation(self, q: np.ndarray) -> np.ndarray:
        """Tip rotation (3, 3) or (B, 3, 3)."""
        return self.tip_pose(q)[1]

    @abc.abstractmethod
    def point_and_jacobian(self, q: np.ndarray, s: BodyPoint) -> tuple[np.ndarray, np.ndarray]:
        """The body point at s (:meth:`check_point`), (3,) or (B, 3) m, and its exact Jacobian (3, n_q) or (B, 3, n_q)."""

    def point(self, q: np.ndarray, s: BodyPoint) -> np.ndarray:
        """The body point at s, (3,) or (B, 3) m."""
        return self.point_and_jacobian(q, s)[0]

    def point_jacobian(self, q: np.ndarray, s: BodyPoint) -> np.ndarray:
        """Exact d point(q, s)/dq, (3, n_q) or (B, 3, n_q)."""
        return self.point_and_jacobian(q, s)[1]

    @abc.abstractmethod
    def body_points(self, q: np.ndarray, per_segment: int = 8) -> np.ndarray:
        """The body polyline, (P, 3) or (B, P, 3) m, P = :meth:`body_point_count`."""

    @abc.abstractmethod
    def probe(self, q: np.ndarray, s: BodyPoint, centers: np.ndarray, per_segment: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """In one compiled call: the point at s, (3,) or (B, 3), and the distance from each of
        ``centers`` (k, 3) to the body polyline, (k,) or (B, k) m."""

    # ------------------------------------------------------------------ limits
    @property
    @abc.abstractmethod
    def usage_limits(self) -> tuple[float, float]:
        """(low, high): the robot is within its limits where every entry of :meth:`limit_usage` is in [low, high]."""

    @abc.abstractmethod
    def limit_usage(self, q: np.ndarray) -> np.ndarray:
        """How each limited quantity stands against its limits, (..., m) for q (..., n_q)."""

    @property
    @abc.abstractmethod
    def limits_description(self) -> str:
        """The limits in words, for messages (e.g. "every joint within its URDF limits")."""

    def within_limits(self, q: np.ndarray) -> np.ndarray:
        """Whether the robot is within its limits: (..., n_q) → (...) bool."""
        usage = self.limit_usage(q)
        low, high = self.usage_limits
        return np.all((usage >= low) & (usage <= high), axis=-1)

    # ------------------------------------------------------------------ transfer and locks
    @abc.abstractmethod
    def follow_tip(self, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Configurations q (N, n_q) that bring the tip through targets (N, 3) m, from :meth:`start`,
        each step from the one before; returns them and the tip's distances from the targets (N,) m."""

    @abc.abstractmethod
    def tip_target(self, position: np.ndarray | None, angles: np.ndarray | None) -> TipTarget:
        """A lock's target from a scene's tip position (3,) m and tip angles (2,) rad, each None
        where the scene leaves it out (then: where :meth:`start` puts the tip); raises
        :class:`~kinematics.errors.InputError` for values this robot cannot read."""
