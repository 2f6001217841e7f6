"""The demonstrator: a Barrett WAM 7-DOF arm, forward kinematics by Pinocchio on a URDF.

Positions are in the URDF root frame, which for the shipped ``data/wam7.urdf`` is DH frame 0 (the
shoulder: intersection of the joint 1 and 2 axes), in metres; joint values in radians.
"""

from __future__ import annotations

import sys
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pinocchio as pin

from kinematics.errors import UrdfError, UrdfNotFoundError, file_problem
from kinematics.stderr import captured_stderr
from kinematics.wam_urdf import URDF_PATH


def _check_urdf_root(path: Path) -> None:
    """Raise :class:`UrdfError` unless ``path`` is XML whose root element is ``<robot>`` and no
    movable joint has a zero axis (Pinocchio takes it, and the joint then moves nothing)."""
    try:
        root = ElementTree.parse(path).getroot()
    except (ElementTree.ParseError, UnicodeDecodeError, OSError) as error:
        raise UrdfError(f"cannot load URDF {path}: it is not XML ({error}); a URDF is an XML file with a <robot> root") from None
    if root.tag != "robot":
        raise UrdfError(f"cannot load URDF {path}: its root element is <{root.tag}>, a URDF's is <robot>")
    for joint in root.iter("joint"):
        axis = joint.find("axis")
        if joint.get("type") == "fixed" or axis is None:
            continue
        try:
            zero = all(float(v) == 0 for v in axis.get("xyz", "1 0 0").split())
        except ValueError:
            zero = False  # (not numbers: the parser says so)
        if zero:
            raise UrdfError(f"URDF {path}: joint {joint.get('name')} has the axis {axis.get('xyz')!r}; expected a direction, e.g. '0 0 1'")


def _build_model(path: Path) -> pin.Model:
    """``pin.buildModelFromUrdf``, the lines its C++ parser prints caught: the first error among
    them is the reason given, in one line; a model that loads gets them printed."""
    try:
        with captured_stderr() as printed:
            model = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as error:
        errors = [line.split("Error:", 1)[1].strip() for line in printed().splitlines() if line.strip().startswith("Error:")]
        raise UrdfError(f"cannot load URDF {path}: {errors[0] if errors else str(error).strip().splitlines()[0]}") from None
    sys.stderr.write(printed())  # (warnings of a model that loaded: not ours to hide)
    return model


MAX_OFFSET = 100.0  # m: a joint or frame farther than this from its parent is a typo, not an arm


def _check_joints_and_offsets(model: pin.Model, path: Path) -> None:
    """Raise :class:`UrdfError` unless the model has movable joints, each of one value (revolute or
    prismatic) with finite limits lower < upper, and every joint's and frame's offset from its
    parent is finite and within MAX_OFFSET."""
    unlike = [name for name, joint in zip(model.names[1:], model.joints[1:]) if joint.nq != 1 or joint.nv != 1]
    if unlike:  # a continuous joint is (cos, sin) in Pinocchio; a free or planar one, several values
        raise UrdfError(f"URDF {path}: joint(s) {unlike} are not one-value joints; a demonstration holds one angle or "
                        f"offset per joint, so every movable joint must be revolute or prismatic (with limits)")
    if model.nq == 0:
        raise UrdfError(f"URDF {path} has no movable joint: a demonstration needs revolute or prismatic joints")
    for name, lower, upper in zip(model.names[1:], model.lowerPositionLimit, model.upperPositionLimit):
        if not (np.isfinite(lower) and np.isfinite(upper) and lower < upper):
            raise UrdfError(f"URDF {path}: joint {name} has limits [{lower:g}, {upper:g}]; expected finite limits, lower < upper")
    placements = [(name, p) for name, p in zip(model.names[1:], model.jointPlacements[1:])]
    placements += [(frame.name, frame.placement) for frame in model.frames]
    for name, placement in placements:
        offset = np.asarray(placement.translation)
        if not (np.all(np.isfinite(offset)) and np.all(np.abs(offset) <= MAX_OFFSET)):
            raise UrdfError(f"URDF {path}: {name} is offset by {offset.tolist()} m from its parent; expected finite "
                            f"offsets within ±{MAX_OFFSET:g} m")


class WamArm:
    """A serial arm loaded from a URDF; FK of one frame (``tool_frame``) and points along its links.

    Parameters
    ----------
    urdf_path : URDF file (default: the shipped WAM 7-DOF).
    tool_frame : name of the frame whose origin is the tracked end-effector point.
    """

    def __init__(self, urdf_path: str | Path | None = None, tool_frame: str = "tool"):
        path = Path(urdf_path) if urdf_path is not None else URDF_PATH
        problem = file_problem(path, "URDF file")
        if problem:
            raise UrdfNotFoundError(problem)
        _check_urdf_root(path)  # a file that is not XML, or not a robot, named before the C++ parser sees it
        self.model = _build_model(path)
        _check_joints_and_offsets(self.model, path)
        if not self.model.existFrame(tool_frame):
            names = [frame.name for frame in self.model.frames]
            raise UrdfError(f"URDF {path} has no frame {tool_frame!r}; its frames are {names}")
        self.urdf_path = path
        self.tool_frame = tool_frame
        self.tool_frame_id = self.model.getFrameId(tool_frame)
        self.data = self.model.createData()
        self.joint_names = list(self.model.names[1:])
        self.lower = np.asarray(self.model.lowerPositionLimit, dtype=float)
        self.upper = np.asarray(self.model.upperPositionLimit, dtype=float)

    @property
    def n_joints(self) -> int:
        return self.model.nq

    def check_joints(self, Q: np.ndarray) -> np.ndarray:
        """Validate a joint trajectory ``(N, nq)`` (or one configuration): finite, within limits."""
        Q = np.asarray(Q, dtype=float)
        Q2 = Q.reshape(1, -1) if Q.ndim == 1 else Q
        if Q2.ndim != 2 or Q2.shape[1] != self.n_joints:
            raise ValueError(f"joint trajectory must have shape (N, {self.n_joints}), got {Q.shape}")
        bad = ~np.isfinite(Q2)
        if np.any(bad):
            step, joint = np.argwhere(bad)[0]
            raise ValueError(f"joint {self.joint_names[joint]} at step {step} is not finite ({Q2[step, joint]})")
        outside = (Q2 < self.lower) | (Q2 > self.upper)
        if np.any(outside):
            step, joint = np.argwhere(outside)[0]
            raise ValueError(
                f"joint {self.joint_names[joint]} at step {step} is {Q2[step, joint]:.6g} rad, outside its "
                f"limits [{self.lower[joint]:.6g}, {self.upper[joint]:.6g}]"
            )
        return Q2

    def _placements(self, q: np.ndarray) -> None:
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)

    def tool_positions(self, Q: np.ndarray) -> np.ndarray:
        """Tool-frame origin for a joint trajectory ``(N, nq)`` → ``(N, 3)`` metres."""
        Q2 = self.check_joints(Q)
        out = np.empty((len(Q2), 3))
        for step, q in enumerate(Q2):
            self._placements(q)
            out[step] = self.data.oMf[self.tool_frame_id].translation
        return out

    def tool_placements(self, Q: np.ndarray) -> np.ndarray:
        """Homogeneous tool transforms ``(N, 4, 4)`` for a joint trajectory ``(N, nq)``."""
        Q2 = self.check_joints(Q)
        out = np.empty((len(Q2), 4, 4))
        for step, q in enumerate(Q2):
            self._placements(q)
            out[step] = self.data.oMf[self.tool_frame_id].homogeneous
        return out

    def link_points(self, Q: np.ndarray, per_link: int = 10) -> np.ndarray:
        """Points along the arm's links, ``(N, L·per_link + 1, 3)``.

        The links are the segments between successive joint origins and the tool frame origin
        (segments of zero length are dropped); each is sampled at ``per_link`` points.
        """
        if not (isinstance(per_link, (int, np.integer)) and per_link >= 1):
            raise ValueError(f"per_link must be a positive integer, got {per_link!r}")
        Q2 = self.check_joints(Q)
        fractions = np.linspace(0.0, 1.0, per_link + 1)[1:]
        out = []
        for q in Q2:
            self._placements(q)
            origins = [self.data.oMi[j].translation.copy() for j in range(1, self.model.njoints)]
            origins.append(self.data.oMf[self.tool_frame_id].translation.copy())
            keep = [origins[0]] + [
                b for a, b in zip(origins[:-1], origins[1:]) if np.linalg.norm(b - a) > 1e-9
            ]
            points = [keep[0]]
            for a, b in zip(keep[:-1], keep[1:]):
                points.extend(a + f * (b - a) for f in fractions)
            out.append(np.array(points))
        return np.array(out)

    def reach(self) -> float:
        """Distance from the root to the tool at q = 0 (metres): the arm's length for scaling."""
        return float(np.linalg.norm(self.tool_positions(np.zeros(self.n_joints))[0]))
