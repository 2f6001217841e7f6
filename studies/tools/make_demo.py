"""Make the shipped demonstration ``studies/data/wam_demo.csv`` (deterministic; no randomness).

How: a smooth, human-like tool path in WAM frame 0 is drawn as a clamped cubic spline through
a start point, two points offset by a few centimetres from the relevant via-points of
``scenes/paper.toml`` (the demonstration passes near them, not through them), and an end point;
its timing follows a minimum-jerk profile (slow start and stop). Joint angles come from damped
least-squares position IK on the shipped URDF (Pinocchio), warm-started step to step, with a
nullspace pull towards a relaxed posture and the joint limits kept. Run
``python -m studies.tools.make_demo`` to regenerate the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.interpolate import CubicSpline

from kinematics import WamArm
from kinematics.least_squares import DampedLeastSquares

DURATION = 8.0  # s
RATE = 50.0  # Hz
# Waypoints of the tool path (WAM frame 0, metres) and the phase s ∈ [0, 1] at which each is passed.
WAYPOINTS = np.array(
    [
        [0.25, -0.25, 0.60],  # start
        [0.40, -0.09, 0.70],  # near via-point 2 (0.38, -0.05, 0.72)
        [0.33, 0.15, 0.71],  # near via-point 3 (0.30, 0.21, 0.65) (0.30, 0.20, 0.66)
        [0.15, 0.30, 0.55],  # end
    ]
)
PHASES = np.array([0.0, 0.37, 0.68, 1.0])
POSTURE = np.array([0.0, 0.3, 0.0, 1.2, 0.0, 0.3, 0.0])  # relaxed elbow-up posture, rad
OUTPUT = Path(__file__).resolve().parents[1] / "data" / "wam_demo.csv"


def minimum_jerk(u: np.ndarray) -> np.ndarray:
    """Phase s(u) = 10u³ − 15u⁴ + 6u⁵ of normalised time u ∈ [0, 1]."""
    return u**3 * (10 - 15 * u + 6 * u**2)


def tool_path(t: np.ndarray, waypoints: np.ndarray = WAYPOINTS, phases: np.ndarray = PHASES) -> np.ndarray:
    """Tool positions (N, 3) at times t (N,) in [0, DURATION] through ``waypoints`` (W, 3) m,
    passed at the phases (W,) ∈ [0, 1] of a minimum-jerk timing."""
    spline = CubicSpline(phases, waypoints, bc_type="clamped")
    return spline(minimum_jerk(t / DURATION))


def position_ik(arm: WamArm, targets: np.ndarray, q0: np.ndarray, iterations: int = 200) -> np.ndarray:
    """Joint trajectory (N, 7) whose tool follows targets (N, 3), to 1e-10 m: damped least squares
    with a nullspace pull towards the relaxed posture, clipped 0.05 rad inside the joint limits."""
    model, data = arm.model, arm.data
    margin = 0.05
    solver = DampedLeastSquares(damping=1e-6, iterations=iterations, first_iterations=iterations, tolerance=1e-10,
                                lower=arm.lower + margin, upper=arm.upper - margin)

    def residual_to(target: np.ndarray):
        def residual(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            pin.framesForwardKinematics(model, data, q)
            J = pin.computeFrameJacobian(model, data, q, arm.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
            return target - data.oMf[arm.tool_frame_id].translation, J
        return residual

    def posture_pull(q, J, J_pinv, first):
        return (np.eye(model.nq) - J_pinv @ J) @ (0.1 * (POSTURE - q))

    return solver.track(residual_to, targets, q0, lambda target: posture_pull)


def demonstration_path(waypoints: np.ndarray = WAYPOINTS, phases: np.ndarray = PHASES) -> tuple[np.ndarray, np.ndarray]:
    """t (N,) s, sampled at RATE, and the tool path (N, 3) m of a demonstration through ``waypoints``."""
    t = np.linspace(0.0, DURATION, int(DURATION * RATE) + 1)
    return t, tool_path(t, np.asarray(waypoints, dtype=float), np.asarray(phases, dtype=float))


def make_demonstration(arm: WamArm | None = None, waypoints: np.ndarray = WAYPOINTS,
                       phases: np.ndarray = PHASES) -> tuple[np.ndarray, np.ndarray]:
    """t (N,) and joints (N, 7) of a demonstration through ``waypoints`` (default: the shipped one):
    :func:`demonstration_path` followed by :func:`position_ik` from the relaxed posture."""
    arm = arm or WamArm()
    t, path = demonstration_path(waypoints, phases)
    joints = position_ik(arm, path, POSTURE)
    residual = np.linalg.norm(arm.tool_positions(joints) - path, axis=1).max()
    if residual > 1e-6:
        raise RuntimeError(f"demonstration IK did not converge (residual {residual:.2e} m)")
    return t, joints


def write_csv(path: Path, t: np.ndarray, joints: np.ndarray) -> None:
    header = "t," + ",".join(f"q{i}" for i in range(1, joints.shape[1] + 1))
    np.savetxt(path, np.column_stack([t, joints]), delimiter=",", header=header, comments="", fmt="%.10f")


if __name__ == "__main__":
    write_csv(OUTPUT, *make_demonstration())
    print(f"wrote {OUTPUT}")
