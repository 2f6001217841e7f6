"""Smooth errors of an arm's tool frame against a target frame, for locking it (3-D, 5-D, 6-D).

Pure CasADi: each function takes the tool's position p (3,) m and rotation R (3, 3) (columns: the
tool's axes, in the root frame) as SX expressions, and the target's p* and R* as SX or numbers, and
returns an SX vector that is zero at the target and smooth at every pose. Unlike the continuum
robot's tilt angles atan2(z_x, z_z) (:func:`kinematics.continuum.tip_axis_angles`), nothing jumps
when the tool axis points down (z_z < 0), which is where a Panda's hand usually points.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

Target = ca.SX | np.ndarray


def _symbolic(target: Target) -> ca.SX:
    """A target as SX (a numpy vector (3,) becomes a column)."""
    return target if isinstance(target, ca.SX) else ca.SX(np.asarray(target, dtype=float))


def position_error(position: ca.SX, target_position: Target) -> ca.SX:
    """p − p* (3,) m."""
    return position - _symbolic(target_position)


def axis_error(rotation: ca.SX, target_rotation: Target, axis: int = 2) -> ca.SX:
    """(x*·a, y*·a) (2,): the tool axis a = R[:, axis] against the two target axes normal to the
    target's a* (x*, y* for the default axis z). Zero where a = ±a*, a rank-2 Jacobian there; for a
    unit a it is sin of the tilt, projected (the antipode a = −a* is the other zero, a tilt of π,
    never reached by a lock that starts at its target)."""
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2 (the tool's x, y or z axis), got {axis!r}")
    normals = [k for k in range(3) if k != axis]
    tool_axis = rotation[:, axis]
    target = _symbolic(target_rotation)
    return ca.vertcat(*[ca.dot(target[:, k], tool_axis) for k in normals])


def position_axis_error(position: ca.SX, rotation: ca.SX, target_position: Target, target_rotation: Target,
                        axis: int = 2) -> ca.SX:
    """[p − p*, :func:`axis_error`] (5,): m, then unitless. The roll about the tool axis is free."""
    return ca.vertcat(position_error(position, target_position), axis_error(rotation, target_rotation, axis))


def rotation_error(rotation: ca.SX, target_rotation: Target) -> ca.SX:
    """vee of the skew part of R*ᵀR (3,): sin θ · u for the rotation R*ᵀR by θ about the unit u (in
    the target's frame). Zero at R = R* with a rank-3 Jacobian there (and at θ = π, never reached by
    a lock that starts at its target)."""
    target = _symbolic(target_rotation)
    relative = target.T @ rotation
    return ca.vertcat(relative[2, 1] - relative[1, 2], relative[0, 2] - relative[2, 0], relative[1, 0] - relative[0, 1]) / 2


def frame_error(position: ca.SX, rotation: ca.SX, target_position: Target, target_rotation: Target) -> ca.SX:
    """[p − p*, :func:`rotation_error`] (6,): m, then unitless. The whole tool frame is held."""
    return ca.vertcat(position_error(position, target_position), rotation_error(rotation, target_rotation))
