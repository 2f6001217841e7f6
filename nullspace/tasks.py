"""Redundancy tasks for a target robot (:class:`kinematics.target.TargetRobot`), in the style of pink's tasks.

A task is a small object with a function f(q) written in CasADi (exact Jacobian by automatic
differentiation) and a target: ``error(q) = f(q) − target`` and ``jacobian(q) = ∂f/∂q``, for one
configuration ``(n_q,)`` or a batch ``(B, n_q)``. The locks are written against the robot's tip
frame: the tilt-angle pose of the paper (:class:`TipPoseTask`, smooth for a tip axis in the upper
half space), and the errors of ``kinematics.tip_errors``, smooth at every pose (:class:`TipAxisTask`,
:class:`TipFrameTask`). A new task is a new small :class:`Task` subclass: its ``dim`` and
:meth:`Task.expression` (and, if its error has a physical reading, :meth:`Task.symbolic_drift`).
"""

from __future__ import annotations

import abc

import casadi as ca
import numpy as np

from kinematics.compiled import BatchedFunction, build_function
from kinematics.continuum import tip_axis_angles
from kinematics.errors import InputError
from kinematics.target import TargetRobot, TipTarget
from kinematics.tip_errors import position_axis_error, frame_error


class LockError(InputError):
    """A lock the robot cannot hold as asked (a target it cannot read, or more than it can hold)."""


class TaskError(InputError):
    """A redundancy task that cannot be used: it says which task, what is wrong and what is expected."""


class Task(abc.ABC):
    """A redundancy task: f(q) (dim,), a CasADi expression of the robot's configuration, held at a
    target (dim,).

    A subclass declares ``name`` and ``dim`` and implements :meth:`expression`; where its error has a
    physical reading, it overrides :meth:`symbolic_drift`. The rest comes with the base: the error
    and its exact Jacobian, and :meth:`drift`, the same magnitudes as :meth:`symbolic_drift` for a
    batch of errors (the compiled mid-point rollout reports :meth:`symbolic_drift` at every step).
    """

    name: str = "task"
    dim: int  # the entries of f(q)
    holds_tip_position: bool = False  # what the figures and the recording draw as locked
    holds_tip_axis: bool = False

    def __init__(self, robot: TargetRobot, target: np.ndarray):
        if not isinstance(getattr(type(self), "dim", None), int) or self.dim < 1:
            raise TaskError(f"the task {self.name!r} ({type(self).__qualname__}) must declare dim, the entries of its f(q), "
                            f"as a class attribute (a positive integer)")
        self.robot = robot
        self.target = np.asarray(target, dtype=float)
        if self.target.shape != (self.dim,) or not np.all(np.isfinite(self.target)):
            raise TaskError(f"the task {self.name!r} ({type(self).__qualname__}): its target must be dim = {self.dim} finite "
                            f"numbers, got {target!r:.200}")
        self._compiled: BatchedFunction | None = None
        self._drift: tuple[list[str], BatchedFunction] | None = None

    @abc.abstractmethod
    def expression(self, q: ca.SX) -> ca.SX:
        """f(q) (dim,) as a CasADi expression of the symbolic configuration q (n_q,)."""

    def symbolic_drift(self, error: ca.SX) -> dict[str, ca.SX]:
        """How far one error (dim,) has drifted, as named CasADi magnitudes (default: its norm)."""
        return {"error": ca.norm_2(error)}

    def symbolic_error(self, q: ca.SX) -> ca.SX:
        return self.expression(q) - self.target

    def _function(self) -> BatchedFunction:
        if self._compiled is None:
            q = ca.SX.sym("q", self.robot.n_q)
            e = self.symbolic_error(q)
            self._compiled = BatchedFunction(build_function(self.name, [q], [e, ca.jacobian(e, q)], ["q"], ["e", "J"]))
        return self._compiled

    def error(self, q: np.ndarray) -> np.ndarray:
        """f(q) − target: (dim,) or (B, dim)."""
        return self.error_and_jacobian(q)[0]

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """∂f/∂q: (dim, n_q) or (B, dim, n_q), exact."""
        return self.error_and_jacobian(q)[1]

    def error_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both from one evaluation (the fast path of loops that need both)."""
        e, J = self._function()(self.robot.check_configuration(q))
        return e, J

    def drift(self, error: np.ndarray) -> dict[str, np.ndarray]:
        """:meth:`symbolic_drift` of errors (..., dim), each magnitude (...), in one compiled call."""
        if self._drift is None:
            e = ca.SX.sym("e", self.dim)
            magnitudes = self.symbolic_drift(e)
            symbolic = build_function(f"{self.name}_drift", [e], [ca.vertcat(*magnitudes.values())], ["e"], ["drift"])
            self._drift = list(magnitudes), BatchedFunction(symbolic)
        names, compiled = self._drift
        error = np.asarray(error, dtype=float)
        values = compiled(error.reshape(-1, self.dim))[0]  # (M, len(names))
        return {name: values[:, i].reshape(error.shape[:-1]) for i, name in enumerate(names)}


class TipPoseTask(Task):
    """The 5-D tip pose W = [y, θ1, θ2] (position and tip axis) held at a target."""

    name = "tip_pose"
    dim = 5
    holds_tip_position = holds_tip_axis = True

    def __init__(self, robot: TargetRobot, position: np.ndarray, angles: np.ndarray | tuple[float, float] = (0.0, 0.0)):
        super().__init__(robot, np.concatenate([np.asarray(position, float), np.asarray(angles, float)]))

    def expression(self, q: ca.SX) -> ca.SX:
        position, rotation = self.robot.symbolic_tip(q)
        return ca.vertcat(position, tip_axis_angles(rotation[:, 2]))

    def symbolic_drift(self, error: ca.SX) -> dict[str, ca.SX]:
        """Tip position error (m) and the angle between the tip axis and its target (rad)."""
        a, b = symbolic_tip_axis(error[3:] + self.target[3:]), tip_axis(self.target[3:])
        return {"position_m": ca.norm_2(error[:3]), "axis_rad": ca.atan2(ca.norm_2(ca.cross(a, ca.DM(b))), ca.dot(a, ca.DM(b)))}


class PositionTask(Task):
    """A task whose error is a position (m): its drift is the distance from the target."""

    def symbolic_drift(self, error: ca.SX) -> dict[str, ca.SX]:
        return {"position_m": ca.norm_2(error)}


class TipPositionTask(PositionTask):
    """The 3-D tip position held at a target (the tip axis is free)."""

    name = "tip_position"
    dim = 3
    holds_tip_position = True

    def expression(self, q: ca.SX) -> ca.SX:
        return self.robot.symbolic_tip(q)[0]


class BodyPointTask(PositionTask):
    """The backbone point at arc parameter s ∈ [0, n] at a target position."""

    dim = 3

    def __init__(self, robot: TargetRobot, s: float, target: np.ndarray):
        self.s = robot.check_parameter(s)
        self.name = f"body_point_{self.s:g}".replace(".", "_")
        super().__init__(robot, target)

    def expression(self, q: ca.SX) -> ca.SX:
        return self.robot.symbolic_point_at(q, self.s)


class TipAxisTask(Task):
    """The tip position and tool axis (5-D, the roll free) held at a target frame (p*, R*), with the
    smooth axis error of :func:`kinematics.tip_errors.axis_error`: zero at every tool axis R* e_z."""

    name = "tip_axis"
    dim = 5
    holds_tip_position = holds_tip_axis = True

    def __init__(self, robot: TargetRobot, position: np.ndarray, rotation: np.ndarray):
        self.target_rotation = np.asarray(rotation, dtype=float)
        self.target_position = np.asarray(position, dtype=float)
        super().__init__(robot, np.zeros(self.dim))

    def expression(self, q: ca.SX) -> ca.SX:
        position, rotation = self.robot.symbolic_tip(q)
        return position_axis_error(position, rotation, self.target_position, self.target_rotation)

    def symbolic_drift(self, error: ca.SX) -> dict[str, ca.SX]:
        """Tip position error (m) and the tool axis's tilt from its target (rad): arcsin of the axis error."""
        return {"position_m": ca.norm_2(error[:3]), "axis_rad": ca.asin(ca.fmin(ca.norm_2(error[3:]), 1.0))}


class TipFrameTask(TipAxisTask):
    """The whole tip frame (6-D) held at (p*, R*), with the rotation error of
    :func:`kinematics.tip_errors.rotation_error` (sin θ u of R*ᵀR)."""

    name = "tip_frame"
    dim = 6

    def expression(self, q: ca.SX) -> ca.SX:
        position, rotation = self.robot.symbolic_tip(q)
        return frame_error(position, rotation, self.target_position, self.target_rotation)

    def symbolic_drift(self, error: ca.SX) -> dict[str, ca.SX]:
        """Tip position error (m) and the angle of the rotation from the target frame (rad)."""
        return {"position_m": ca.norm_2(error[:3]), "rotation_rad": ca.asin(ca.fmin(ca.norm_2(error[3:]), 1.0))}


def symbolic_tip_axis(angles: ca.SX) -> ca.SX:
    """:func:`tip_axis` of one θ (2,) as a CasADi expression (3,)."""
    z = ca.vertcat(ca.tan(angles[0]), ca.tan(angles[1]), 1)
    return z / ca.norm_2(z)


def tip_axis(angles: np.ndarray) -> np.ndarray:
    """Unit tip axis z (..., 3) of θ = [atan2(z_x, z_z), atan2(z_y, z_z)] (..., 2), z_z > 0."""
    z = np.concatenate([np.tan(angles), np.ones(angles.shape[:-1] + (1,))], axis=-1)
    return z / np.linalg.norm(z, axis=-1, keepdims=True)


def tip_pose_lock(robot: TargetRobot, position, angles) -> Task:
    """Lock the 5-D tip pose (position and tip axis), the paper's Section IV-D: with tilt angles
    (a continuum robot's target) as the paper's :class:`TipPoseTask`, else the axis of the target
    frame by the smooth :class:`TipAxisTask`. ``position``/``angles`` None: where the robot's start puts them."""
    target = robot.tip_target(position, angles)
    if target.angles is not None:
        return TipPoseTask(robot, target.position, target.angles)
    assert target.rotation is not None
    return TipAxisTask(robot, target.position, target.rotation)


def tip_position_lock(robot: TargetRobot, position, angles) -> Task:
    """Lock the tip position only; the tip axis is free (``angles`` are only checked)."""
    return TipPositionTask(robot, robot.tip_target(position, angles).position)


def tip_frame_lock(robot: TargetRobot, position, angles) -> Task:
    """Lock the whole tip frame (6-D): position, axis and roll, as the robot's start holds them."""
    target: TipTarget = robot.tip_target(position, angles)
    if target.rotation is None:
        raise LockError("the tip_frame lock holds the tip's whole rotation, and tip angles give its axis only; leave "
                        "[midpoint] tip_angles out (the frame of the starting configuration is held) or lock tip_pose")
    return TipFrameTask(robot, target.position, target.rotation)


# Locks a scene can name in ``[midpoint] lock``; a study spec may also carry any callable
# ``(robot, position, angles) -> Task`` defined at module level (picklable for worker processes).
LOCKS = {"tip_pose": tip_pose_lock, "tip_position": tip_position_lock, "tip_frame": tip_frame_lock}


def check_task(task: Task, q: np.ndarray) -> None:
    """Refuse a task whose expression is not ``task.dim`` long, or whose error or drift is not finite
    at the configuration ``q`` (3n,) (a study checks its locked task so before anything is built on it)."""
    expression = task.expression(ca.SX.sym("q", task.robot.n_q))
    named = f"the task {task.name!r} ({type(task).__module__}.{type(task).__qualname__})"
    if expression.numel() != task.dim or expression.size2() != 1:
        raise TaskError(f"{named} declares dim = {task.dim} but its expression(q) is {expression.size1()}×{expression.size2()}; "
                        f"make expression(q) a column of dim entries")
    error = task.error(q)
    drift = task.drift(error)
    if not np.all(np.isfinite(error)) or not all(np.all(np.isfinite(v)) for v in drift.values()):
        raise TaskError(f"{named} is not finite at the starting configuration: f(q) − target = {np.round(error, 6).tolist()}, "
                        f"drift {({k: float(np.max(v)) for k, v in drift.items()})}; a task must be finite wherever the robot can be")
