"""Any serial arm from a URDF: its frames' placements as CasADi expressions of its joint vector.

Pinocchio loads the URDF (``pin.buildModelFromUrdf``; meshes are not read); the chain from the root
to a tip frame is rebuilt in CasADi SX, joint by joint, as Pinocchio composes it,

    oMi[j] = oMi[parent(j)] · jointPlacements[j] · exp(S_j θ_j),   oMf = oMi[frame.parentJoint] · frame.placement,

with ``S_j`` the joint's constant motion subspace (a revolute joint about any axis, continuous
joints included; a prismatic joint along any axis). Fixed joints are frames. Every joint value
``θ_j`` is affine in the arm's joint vector ``q``: one entry of ``q`` for each actuated joint of the
chain (root to tip order), ``multiplier · θ_primary + offset`` for a mimic joint, a constant for a
locked joint. Joints off the chain (fingers, say) are locked; a chain joint may be locked too.

Units: metres for positions and prismatic joints, radians for revolute ones. A continuous joint is
one angle (Pinocchio stores it as cos, sin) with limits ±inf. Positions and rotations are in the
URDF root frame. Numeric evaluation (batches ``(B, n)``) goes through compiled functions
(:mod:`kinematics.compiled`).
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin

from kinematics.compiled import BatchedFunction, build_function
from kinematics.errors import UrdfError, UrdfNotFoundError, file_problem
from kinematics.stderr import captured_stderr
from kinematics.wam import _build_model, _check_urdf_root

_ZERO = 1e-12  # below this a motion-subspace component or an offset (m) is zero
_FLOATING = ("JointModelFreeFlyer", "JointModelPlanar")


class ArmError(UrdfError):
    """A URDF, tip frame, tracked frame or locked joint that does not make the serial arm asked for."""


class FrameNotFoundError(ArmError):
    """The URDF has no frame of that name; ``frames`` are the names it has."""

    def __init__(self, message: str, name: str, frames: list[str]):
        super().__init__(message)
        self.name = name
        self.frames = frames


@dataclass(frozen=True)
class _ChainJoint:
    """One joint of the chain: its placement in its parent joint's frame, its motion and its value
    θ = multiplier · q[index] + offset (``index`` None: θ = offset, a locked joint)."""

    name: str
    joint_id: int
    rotation: np.ndarray  # (3, 3) jointPlacements[j].rotation
    translation: np.ndarray  # (3,) m, jointPlacements[j].translation
    revolute: bool  # else prismatic
    axis: np.ndarray  # (3,) unit: rotation axis or direction of travel, in the joint frame
    index: int | None
    multiplier: float
    offset: float

    def value(self, q: ca.SX) -> ca.SX | float:
        return self.offset if self.index is None else self.multiplier * q[self.index] + self.offset


def axis_rotation(axis: np.ndarray, angle: ca.SX | float) -> ca.SX:
    """Rotation (3, 3) by ``angle`` (rad) about the unit ``axis`` (3,): R = c I + s [a]× + (1 − c) a aᵀ,
    written entry by entry so that an axis along x, y or z gives the plain Rx, Ry or Rz (no 1 − (1 − c))."""
    c, s = ca.cos(angle), ca.sin(angle)
    skew = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    outer = np.outer(axis, axis)
    entries = [[ca.SX(0.0)] * 3 for _ in range(3)]
    for i in range(3):
        for j in range(3):
            if i == j and abs(outer[i, j] - 1.0) <= _ZERO:
                entries[i][j] = ca.SX(1.0)
                continue
            terms = [c] if i == j else []
            if abs(skew[i, j]) > _ZERO:
                terms.append(float(skew[i, j]) * s)
            if abs(outer[i, j]) > _ZERO:
                terms.append(float(outer[i, j]) * (1 - c))
            entries[i][j] = sum(terms[1:], terms[0]) if terms else ca.SX(0.0)
    return ca.vertcat(*[ca.horzcat(*row) for row in entries])


def geometric_jacobian(position: ca.SX, rotation: ca.SX, q: ca.SX) -> ca.SX:
    """The 6-D Jacobian (6, n) of a frame with ``position (3,)`` and ``rotation (3, 3)`` in ``q (n,)``:
    rows 0–2 dp/dq (m per unit of q), rows 3–5 the angular velocity in the root frame per unit q̇,
    from (∂R/∂q_k) Rᵀ = [ω_k]× (the skew part, vee'd). Pinocchio's LOCAL_WORLD_ALIGNED frame Jacobian."""
    linear = ca.jacobian(position, q)
    d_rotation = ca.jacobian(ca.vec(rotation), q)  # (9, n), R column-major
    columns = []
    for k in range(q.numel()):
        w = ca.reshape(d_rotation[:, k], 3, 3) @ rotation.T
        columns.append(ca.vertcat(w[2, 1] - w[1, 2], w[0, 2] - w[2, 0], w[1, 0] - w[0, 1]) / 2)
    return ca.vertcat(linear, ca.horzcat(*columns))


def _motion(joint: pin.JointModel, model: pin.Model) -> tuple[bool, np.ndarray]:
    """(revolute?, unit axis (3,)) of a one-velocity joint, from its motion subspace S = (v, ω)."""
    data = joint.createData()
    joint.calc(data, pin.neutral(model))
    subspace = np.asarray(data.S, dtype=float).ravel()
    linear, angular = subspace[:3], subspace[3:]
    revolute = bool(np.linalg.norm(angular) > _ZERO)
    if revolute and np.linalg.norm(linear) > _ZERO:  # (a helical joint: no URDF type makes one)
        raise ArmError(f"joint {model.names[joint.id]} ({joint.shortname()}) both turns and slides; "
                       f"expected revolute, continuous or prismatic joints")
    axis = angular if revolute else linear
    return revolute, axis / np.linalg.norm(axis)


class SerialArm:
    """A fixed-base serial arm from a URDF, as CasADi expressions in its joint vector q (n,).

    Parameters
    ----------
    urdf_path : the URDF file (Pinocchio reads it; mesh files are not needed).
    tip_frame : name of the frame at the end of the chain (a link, or a fixed joint's frame).
    locked : joint name → value (rad or m) for joints held still. Joints off the root-to-tip chain
        are always locked (default value: 0 clipped into the joint's limits); a chain joint named
        here is locked too and leaves q. Mimic joints follow their primary and cannot be locked.

    Attributes
    ----------
    dof : n, the number of entries of q.
    joint_names : the chain's free joints, root to tip: the order of q.
    lower, upper : (n,) the URDF's joint limits; ±inf for a continuous joint.
    locked : every locked joint's value, name → value.
    """

    def __init__(self, urdf_path: str | Path, tip_frame: str, locked: Mapping[str, float] | None = None):
        path = Path(urdf_path)
        problem = file_problem(path, "URDF file")
        if problem:
            raise UrdfNotFoundError(problem)
        _check_urdf_root(path)
        self.model = _build_model(path)
        self.urdf_path = path
        self.tip_frame = tip_frame
        mimic_model = self._mimic_model()
        self._tip_id = self._frame_id(tip_frame)
        self._chain_ids = self._chain(self.model.frames[self._tip_id].parentJoint)
        self._check_joint_types()
        mimics = self._mimic_relations(mimic_model)
        self.locked = self._locked_values(dict(locked or {}), mimics)
        self.joint_names = [self.model.names[j] for j in self._chain_ids
                            if self.model.names[j] not in mimics and self.model.names[j] not in self.locked]
        if not self.joint_names:
            raise ArmError(f"URDF {path}: the chain from the root to {tip_frame!r} has no free movable joint "
                           f"(its joints: {[self.model.names[j] for j in self._chain_ids]}); expected at least one "
                           f"revolute, continuous or prismatic joint that is not locked")
        self.dof = len(self.joint_names)
        self._joints = [self._chain_joint(j, mimics) for j in self._chain_ids]
        ids = [self.model.getJointId(name) for name in self.joint_names]
        continuous = [self.model.joints[j].nq == 2 for j in ids]
        self.lower = np.array([-np.inf if c else self.model.lowerPositionLimit[self.model.idx_qs[j]]
                               for j, c in zip(ids, continuous)])
        self.upper = np.array([np.inf if c else self.model.upperPositionLimit[self.model.idx_qs[j]]
                               for j, c in zip(ids, continuous)])
        for name, low, high in zip(self.joint_names, self.lower, self.upper):
            if not low < high:
                raise ArmError(f"URDF {path}: joint {name} has limits [{low:g}, {high:g}]; expected lower < upper")
        self._q = ca.SX.sym("q", self.dof)
        self._functions: dict[tuple[str, str], BatchedFunction] = {}

    # ------------------------------------------------------------------ loading
    def _frame_id(self, name: str) -> int:
        """The frame called ``name``; several of that name are one frame if they sit at the same
        place on the same joint (a link and the joint that carries it), else ambiguous."""
        ids = [i for i, frame in enumerate(self.model.frames) if frame.name == name]
        if not ids:
            names = [frame.name for frame in self.model.frames if frame.type == pin.FrameType.BODY]
            close = difflib.get_close_matches(name, names, n=3)
            shown = close or names[:6] + (["..."] if len(names) > 6 else [])
            raise FrameNotFoundError(f"URDF {self.urdf_path} has no frame {name!r}; expected a link name"
                                     f" such as {', '.join(shown)}", name, [frame.name for frame in self.model.frames])
        first = self.model.frames[ids[0]]
        for i in ids[1:]:
            other = self.model.frames[i]
            if other.parentJoint != first.parentJoint or not other.placement.isApprox(first.placement, 1e-12):
                raise ArmError(f"URDF {self.urdf_path}: frame name {name!r} is ambiguous (a {first.type} and a "
                               f"{other.type} at different places); expected one frame of that name")
        return ids[0]

    def _chain(self, joint_id: int) -> list[int]:
        """The movable joints from the root to ``joint_id`` (inclusive), root first."""
        chain = []
        while joint_id > 0:
            chain.append(joint_id)
            joint_id = self.model.parents[joint_id]
        return chain[::-1]

    def _check_joint_types(self) -> None:
        for joint_id in range(1, self.model.njoints):
            joint, name = self.model.joints[joint_id], self.model.names[joint_id]
            if joint.shortname() in _FLOATING and self.model.parents[joint_id] == 0:
                raise ArmError(f"URDF {self.urdf_path}: root joint {name} is {joint.shortname()[10:]} (a floating "
                               f"base); expected an arm fixed to its base (a fixed joint or none at the root)")
            if joint.nv != 1:
                raise ArmError(f"URDF {self.urdf_path}: joint {name} is a {joint.shortname()[10:]} joint with "
                               f"{joint.nv} velocities; expected revolute, continuous, prismatic or fixed joints")

    def _mimic_model(self) -> pin.Model:
        """The URDF read again with mimic joints as Pinocchio's JointModelMimic."""
        try:
            with captured_stderr():  # (the same file again: whatever it prints was shown above)
                return pin.buildModelFromUrdf(str(self.urdf_path), True)
        except (RuntimeError, ValueError) as error:
            lines = [line.strip() for line in str(error).splitlines() if line.strip()]
            why = next((line[5:].strip() for line in lines if line.startswith("hint:")), lines[-1] if lines else "")
            raise ArmError(f"URDF {self.urdf_path}: Pinocchio cannot read its mimic joints ({why}); "
                           f"expected each mimic joint to follow a joint that is not a mimic itself") from None

    def _mimic_relations(self, mimic_model: pin.Model) -> dict[str, tuple[str, float, float]]:
        """Mimic joint name → (primary name, multiplier, offset), as Pinocchio's mimic model reads them."""
        relations = {}
        for mimicking, mimicked in zip(mimic_model.mimicking_joints, mimic_model.mimicked_joints):
            joint = mimic_model.joints[mimicking].extract()
            relations[mimic_model.names[mimicking]] = (mimic_model.names[mimicked], float(joint.scaling), float(joint.offset))
        return relations

    def _locked_values(self, locked: dict[str, float], mimics: dict[str, tuple[str, float, float]]) -> dict[str, float]:
        """Every locked joint's value: those given (checked), then every non-mimic joint off the chain at 0
        clipped into its limits."""
        names = list(self.model.names[1:])
        on_chain = {self.model.names[j] for j in self._chain_ids}
        values = {}
        for name, value in locked.items():
            if name not in names:
                raise ArmError(f"locked joint {name!r} is not a movable joint of URDF {self.urdf_path}; its joints are "
                               f"{[n for n in names if n not in mimics]}")
            if name in mimics:
                raise ArmError(f"locked joint {name!r} mimics {mimics[name][0]!r}; lock {mimics[name][0]!r} instead")
            joint_id = self.model.getJointId(name)
            low, high = self._limits(joint_id)
            if not (isinstance(value, (int, float, np.integer, np.floating)) and np.isfinite(value) and low <= value <= high):
                raise ArmError(f"locked joint {name!r} = {value!r} is outside its limits [{low:g}, {high:g}]; "
                               f"expected a finite value within them")
            values[name] = float(value)
        for joint_id in range(1, self.model.njoints):
            name = self.model.names[joint_id]
            if name not in on_chain and name not in mimics and name not in values:
                low, high = self._limits(joint_id)
                values[name] = float(np.clip(0.0, low, high))
        return values

    def _limits(self, joint_id: int) -> tuple[float, float]:
        if self.model.joints[joint_id].nq == 2:  # continuous: (cos, sin) in Pinocchio
            return -np.inf, np.inf
        index = self.model.idx_qs[joint_id]
        return float(self.model.lowerPositionLimit[index]), float(self.model.upperPositionLimit[index])

    def _affine(self, name: str, mimics: dict[str, tuple[str, float, float]]) -> tuple[int | None, float, float]:
        """θ of joint ``name`` as (index in q or None, multiplier, offset). (A mimic's primary is never a
        mimic itself: Pinocchio refuses such a URDF.)"""
        multiplier, offset = 1.0, 0.0
        if name in mimics:
            name, multiplier, offset = mimics[name]
        if name in self.locked:
            return None, 0.0, multiplier * self.locked[name] + offset
        return self.joint_names.index(name), multiplier, offset

    def _chain_joint(self, joint_id: int, mimics: dict[str, tuple[str, float, float]]) -> _ChainJoint:
        name = self.model.names[joint_id]
        revolute, axis = _motion(self.model.joints[joint_id], self.model)
        placement = self.model.jointPlacements[joint_id]
        index, multiplier, offset = self._affine(name, mimics)
        return _ChainJoint(name, joint_id, np.array(placement.rotation), np.array(placement.translation),
                           revolute, axis, index, multiplier, offset)

    # ------------------------------------------------------------------ symbolic chain
    def _joint_placements(self, q: ca.SX) -> dict[int, tuple[ca.SX, ca.SX]]:
        """Joint id → (position (3,), rotation (3, 3)) of every chain joint; 0 is the root."""
        placements: dict[int, tuple[ca.SX, ca.SX]] = {0: (ca.SX.zeros(3), ca.SX.eye(3))}
        for joint in self._joints:
            parent_position, parent_rotation = placements[int(self.model.parents[joint.joint_id])]
            rotation = parent_rotation @ ca.SX(joint.rotation)
            position = parent_position + parent_rotation @ ca.SX(joint.translation)
            theta = joint.value(q)
            if joint.revolute:
                rotation = rotation @ axis_rotation(joint.axis, theta)
            else:
                position = position + rotation @ (ca.SX(joint.axis) * theta)
            placements[joint.joint_id] = (position, rotation)
        return placements

    def _check_symbol(self, q: ca.SX) -> None:
        if not (isinstance(q, ca.SX) and q.numel() == self.dof):
            raise ValueError(f"q must be a CasADi SX of {self.dof} entries ({', '.join(self.joint_names)})")

    def chain_frames(self) -> list[str]:
        """The links (Pinocchio's BODY frames) carried by the root or by a joint of the chain to the
        tip, root first: the frames a tracked point may name."""
        on_chain = {0, *self._chain_ids}
        frames = [frame for frame in self.model.frames if frame.type == pin.FrameType.BODY and frame.parentJoint in on_chain]
        order = {0: -1, **{joint: k for k, joint in enumerate(self._chain_ids)}}
        return [frame.name for frame in sorted(frames, key=lambda frame: order[frame.parentJoint])]

    def chain_frame(self, name: str) -> pin.Frame:
        """Frame ``name``, which must be carried by the root or by a joint of the chain to the tip
        (:class:`ArmError` naming :meth:`chain_frames` otherwise)."""
        frame = self.model.frames[self._frame_id(name)]
        if frame.parentJoint != 0 and frame.parentJoint not in self._chain_ids:
            raise ArmError(f"frame {name!r} is not on the chain from the root to {self.tip_frame!r} (it moves with joint "
                           f"{self.model.names[frame.parentJoint]}); expected one of the chain's frames: "
                           f"{', '.join(self.chain_frames())}")
        return frame

    def symbolic_frame(self, name: str, q: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Placement of frame ``name`` (on the chain from the root to the tip): position (3,) m and
        rotation (3, 3) (columns: the frame's axes), in the root frame."""
        self._check_symbol(q)
        frame = self.chain_frame(name)
        position, rotation = self._joint_placements(q)[frame.parentJoint]
        return (position + rotation @ ca.SX(np.array(frame.placement.translation)),
                rotation @ ca.SX(np.array(frame.placement.rotation)))

    def symbolic_tip(self, q: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Placement of the tip frame: position (3,) m and rotation (3, 3)."""
        return self.symbolic_frame(self.tip_frame, q)

    def symbolic_chain_points(self, q: ca.SX) -> ca.SX:
        """The chain as a polyline, (n_points, 3) m: the root origin, each chain joint's origin, the tip
        frame's origin; a point that coincides with the one before at every q is left out (a revolute
        joint at its parent's origin, a tip at its joint's origin)."""
        self._check_symbol(q)
        placements = self._joint_placements(q)
        points = [placements[0][0]]
        for joint in self._joints:
            if not joint.revolute or np.linalg.norm(joint.translation) > _ZERO:
                points.append(placements[joint.joint_id][0])
        tip = self.model.frames[self._tip_id]
        if np.linalg.norm(tip.placement.translation) > _ZERO:
            points.append(self.symbolic_tip(q)[0])
        return ca.horzcat(*points).T

    # ------------------------------------------------------------------ numbers
    def reach(self, frame: str | None = None) -> float:
        """Sum of the lengths of the chain polyline's segments (m), each prismatic joint at the end of
        its range that makes its segment longest: no point of the chain is farther from the root.
        (inf for a prismatic joint without finite limits.) With ``frame`` (on the chain): the same sum
        up to that frame's joint, plus the frame's offset from it."""
        end_frame = self.model.frames[self._tip_id] if frame is None else self.chain_frame(frame)
        joints = self._joints[:self._chain_ids.index(end_frame.parentJoint) + 1] if end_frame.parentJoint else []
        total = 0.0
        for joint in joints:
            if joint.revolute:
                total += float(np.linalg.norm(joint.translation))
                continue
            if joint.index is None:
                ends = [joint.offset]
            else:
                ends = [joint.multiplier * self.lower[joint.index] + joint.offset,
                        joint.multiplier * self.upper[joint.index] + joint.offset]
            total += max(float(np.linalg.norm(joint.translation + joint.rotation @ (joint.axis * end))) for end in ends)
        return total + float(np.linalg.norm(end_frame.placement.translation))

    def within_limits(self, q: np.ndarray) -> np.ndarray:
        """Whether every joint is within [lower, upper]: (..., n) → (...) bool (NaN: False). A mimic
        joint's own URDF limits are not checked: it follows its primary."""
        q = np.asarray(q, dtype=float)
        if q.shape[-1:] != (self.dof,):
            raise ValueError(f"q must have shape (..., {self.dof}), got {q.shape}")
        return np.all((q >= self.lower) & (q <= self.upper), axis=-1)

    def check_configuration(self, q: np.ndarray) -> np.ndarray:
        """``q`` as floats, shape (n,) or (B, n), finite (limits are not checked: :meth:`within_limits`)."""
        q = np.asarray(q, dtype=float)
        if q.ndim not in (1, 2) or q.shape[-1] != self.dof:
            raise ValueError(f"q must have shape ({self.dof},) or (B, {self.dof}) for joints {self.joint_names}, got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError("q contains NaN or inf; every joint value must be finite")
        return q

    def _function(self, kind: str, name: str) -> BatchedFunction:
        if (kind, name) not in self._functions:
            q = self._q
            if kind == "frame":
                position, rotation = self.symbolic_frame(name, q)
                function = build_function(f"arm_{self.model.name}_{name}", [q],
                                          [position, rotation, geometric_jacobian(position, rotation, q)],
                                          ["q"], ["p", "R", "J"])
            else:
                function = build_function(f"arm_{self.model.name}_{self.tip_frame}_chain", [q],
                                          [self.symbolic_chain_points(q)], ["q"], ["points"])
            self._functions[kind, name] = BatchedFunction(function)
        return self._functions[kind, name]

    def frame_placement(self, q: np.ndarray, name: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Position (3,) or (B, 3) m and rotation (3, 3) or (B, 3, 3) of frame ``name`` (default: the
        tip) for q (n,) or (B, n), in one compiled call."""
        position, rotation, _ = self._function("frame", name or self.tip_frame)(self.check_configuration(q))
        return position, rotation

    def frame_jacobian(self, q: np.ndarray, name: str | None = None) -> np.ndarray:
        """The 6-D Jacobian (6, n) or (B, 6, n) of frame ``name`` (default: the tip): linear velocity
        rows then angular velocity rows, in the root frame (:func:`geometric_jacobian`)."""
        return self._function("frame", name or self.tip_frame)(self.check_configuration(q))[2]

    def chain_points(self, q: np.ndarray) -> np.ndarray:
        """The polyline of :meth:`symbolic_chain_points`, (n_points, 3) or (B, n_points, 3) m."""
        return self._function("chain", "")(self.check_configuration(q))[0]


__all__ = ["ArmError", "FrameNotFoundError", "SerialArm", "axis_rotation", "geometric_jacobian"]
