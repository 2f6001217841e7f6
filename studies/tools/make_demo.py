"""Make a WAM demonstration (a joint trajectory CSV, ``t,q1,...,q7``) from a tool path.

How: a smooth, human-like tool path in WAM frame 0 (the base frame) is drawn as a clamped cubic
spline through waypoints, passed at given phases s ∈ [0, 1] (default: in proportion to the
distance along the points); its timing follows a minimum-jerk profile (slow start and stop).
Joint angles come from damped least-squares position IK on the shipped URDF (Pinocchio),
warm-started step to step, with a nullspace pull towards a relaxed posture and the joint limits
kept; a point the tool cannot reach within the limits is refused, naming the point and the limit.

    python -m studies.tools.make_demo --points my_path.csv --out my_demo.csv   # or: ctxreward demo ...
    python -m studies.tools.make_demo --shipped     # regenerate studies/data/wam_demo.csv

The points file is a CSV with the header ``x,y,z`` (metres, one point a line, a few waypoints or a
dense tool path), or a TOML file with ``points = [[x, y, z], ...]`` and optionally
``phases = [0.0, ..., 1.0]`` (one per point, increasing). The shipped demonstration passes near
(not through) the relevant via-points of ``scenes/paper.toml``: its waypoints are ``WAYPOINTS``.
"""

from __future__ import annotations

import argparse
import csv
import sys
import tomllib
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.interpolate import CubicSpline

from kinematics import WamArm
from kinematics.errors import InputError, file_problem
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
SHIPPED_DATA = Path(__file__).resolve().parents[1] / "data"  # the shipped demonstrations, written only with --shipped
OUTPUT = SHIPPED_DATA / "wam_demo.csv"
MARGIN = 0.05  # rad: the IK keeps the joints this far inside their limits
TOLERANCE = 1e-6  # m: the largest distance from the tool to its path that counts as reached


def minimum_jerk(u: np.ndarray) -> np.ndarray:
    """Phase s(u) = 10u³ − 15u⁴ + 6u⁵ of normalised time u ∈ [0, 1]."""
    return u**3 * (10 - 15 * u + 6 * u**2)


def tool_path(t: np.ndarray, waypoints: np.ndarray = WAYPOINTS, phases: np.ndarray = PHASES,
              duration: float = DURATION) -> np.ndarray:
    """Tool positions (N, 3) at times t (N,) in [0, duration] through ``waypoints`` (W, 3) m,
    passed at the phases (W,) ∈ [0, 1] of a minimum-jerk timing."""
    spline = CubicSpline(phases, waypoints, bc_type="clamped")
    return spline(minimum_jerk(t / duration))


def position_ik(arm: WamArm, targets: np.ndarray, q0: np.ndarray, iterations: int = 200) -> np.ndarray:
    """Joint trajectory (N, 7) whose tool follows targets (N, 3), to 1e-10 m: damped least squares
    with a nullspace pull towards the relaxed posture, clipped MARGIN inside the joint limits."""
    model, data = arm.model, arm.data
    solver = DampedLeastSquares(damping=1e-6, iterations=iterations, first_iterations=iterations, tolerance=1e-10,
                                lower=arm.lower + MARGIN, upper=arm.upper - MARGIN)

    def residual_to(target: np.ndarray):
        def residual(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            pin.framesForwardKinematics(model, data, q)
            J = pin.computeFrameJacobian(model, data, q, arm.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
            return target - data.oMf[arm.tool_frame_id].translation, J
        return residual

    def posture_pull(q, J, J_pinv, first):
        return (np.eye(model.nq) - J_pinv @ J) @ (0.1 * (POSTURE - q))

    return solver.track(residual_to, targets, q0, lambda target: posture_pull)


def demonstration_path(waypoints: np.ndarray = WAYPOINTS, phases: np.ndarray = PHASES, duration: float = DURATION,
                       rate: float = RATE) -> tuple[np.ndarray, np.ndarray]:
    """t (N,) s, sampled at ``rate`` Hz for ``duration`` s, and the tool path (N, 3) m of a demonstration through ``waypoints``."""
    t = np.linspace(0.0, duration, int(round(duration * rate)) + 1)
    return t, tool_path(t, np.asarray(waypoints, dtype=float), np.asarray(phases, dtype=float), duration)


def make_demonstration(arm: WamArm | None = None, waypoints: np.ndarray = WAYPOINTS, phases: np.ndarray = PHASES,
                       duration: float = DURATION, rate: float = RATE) -> tuple[np.ndarray, np.ndarray]:
    """t (N,) and joints (N, 7) of a demonstration through ``waypoints`` (default: the shipped one):
    :func:`demonstration_path` followed by :func:`position_ik` from the relaxed posture. Raises
    :class:`RuntimeError` (:func:`unreached`'s message) where the tool cannot follow the path."""
    arm = arm or WamArm()
    t, path = demonstration_path(waypoints, phases, duration, rate)
    joints = position_ik(arm, path, POSTURE)
    problem = unreached(arm, t, path, joints)
    if problem:
        raise RuntimeError(problem)
    return t, joints


def unreached(arm: WamArm, t: np.ndarray, path: np.ndarray, joints: np.ndarray) -> str | None:
    """None if the tool of ``joints`` (N, 7) follows ``path`` (N, 3) to TOLERANCE, else one line: the
    first point it misses, and the joints held at a limit there (or that it is out of reach)."""
    residual = np.linalg.norm(arm.tool_positions(joints) - path, axis=1)
    missed = np.flatnonzero(residual > TOLERANCE)
    if not len(missed):
        return None
    step = int(missed[0])
    q = joints[step]
    held = [f"q{j + 1} ({arm.joint_names[j]}) at its {side} limit {limit:.4g} rad"
            for j in range(arm.n_joints)
            for side, limit, bound in (("lower", arm.lower[j], arm.lower[j] + MARGIN), ("upper", arm.upper[j], arm.upper[j] - MARGIN))
            if abs(q[j] - bound) < 1e-9]
    why = (", ".join(held) + f" (kept {MARGIN} rad inside)") if held else "out of the arm's reach (no joint at a limit)"
    point = ", ".join(f"{v:.3f}" for v in path[step])
    return (f"the tool cannot reach ({point}) m (t = {t[step]:.2f} s) within the joint limits: {why}; "
            f"it stays {residual[step] * 1e3:.2g} mm away")


def write_csv(path: Path, t: np.ndarray, joints: np.ndarray) -> None:
    header = "t," + ",".join(f"q{i}" for i in range(1, joints.shape[1] + 1))
    np.savetxt(path, np.column_stack([t, joints]), delimiter=",", header=header, comments="", fmt="%.10f")


def read_points(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Waypoints (W, 3) m and their phases (W,) from a points file (CSV ``x,y,z``, or TOML ``points``
    and optional ``phases``); phases not given are in proportion to the distance along the points.
    Raises :class:`InputError` saying what is wrong."""
    problem = file_problem(path, "points file")
    if problem:
        raise InputError(problem)
    text = path.read_text(encoding="utf-8-sig")
    phases = None
    if path.suffix.lower() == ".toml":
        try:
            table = tomllib.loads(text)
        except tomllib.TOMLDecodeError as error:
            raise InputError(f"{path}: not valid TOML ({error})") from None
        unknown = sorted(set(table) - {"points", "phases"})
        if unknown:
            raise InputError(f"{path}: unknown keys {unknown}; expected points = [[x, y, z], ...] and optionally phases = [...]")
        if "points" not in table:
            raise InputError(f"{path}: needs points = [[x, y, z], ...] (metres, WAM frame 0)")
        rows, phases = table["points"], table.get("phases")
    else:
        lines = [line for line in csv.reader(text.splitlines()) if any(cell.strip() for cell in line)]
        if not lines or [cell.strip() for cell in lines[0]] != ["x", "y", "z"]:
            raise InputError(f"{path}, line 1: header must be x,y,z (metres, WAM frame 0); or give a .toml file")
        rows = lines[1:]
    try:
        points = np.array(rows, dtype=float)
    except (ValueError, TypeError):
        raise InputError(f"{path}: every point must be three numbers x, y, z (metres)") from None
    if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
        raise InputError(f"{path}: every point must be three finite numbers x, y, z (metres), got an array of shape {points.shape}")
    if len(points) < 2:
        raise InputError(f"{path}: needs at least 2 points, got {len(points)}")
    if phases is None:
        along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        if np.any(np.diff(along) <= 0):
            step = int(np.flatnonzero(np.diff(along) <= 0)[0])
            raise InputError(f"{path}: points {step + 1} and {step + 2} are the same point; give each waypoint once")
        return points, along / along[-1]
    try:
        phases = np.array(phases, dtype=float)
    except (ValueError, TypeError):
        raise InputError(f"{path}: phases must be numbers, one per point") from None
    if phases.shape != (len(points),) or phases[0] != 0 or phases[-1] != 1 or np.any(np.diff(phases) <= 0):
        raise InputError(f"{path}: phases must be {len(points)} increasing numbers from 0 to 1, one per point, got {phases.tolist()}")
    return points, phases


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (0 < value < 1e4):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The tool's options, on ``parser`` (this module's own, or ``ctxreward demo``'s)."""
    parser.add_argument("--points", type=Path, metavar="FILE",
                        help="the tool path: a CSV with header x,y,z or a TOML file with points = [[x, y, z], ...] "
                             "(and optionally phases); metres, WAM frame 0 (the base)")
    parser.add_argument("--out", type=Path, metavar="FILE", help="the demonstration CSV to write (required unless --shipped)")
    parser.add_argument("--duration", type=_positive, default=DURATION, help=f"s, the motion's duration (default {DURATION:g})")
    parser.add_argument("--rate", type=_positive, default=RATE, help=f"Hz, samples per second (default {RATE:g})")
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it exists (default: refuse)")
    parser.add_argument("--shipped", action="store_true",
                        help=f"regenerate the shipped demonstration {OUTPUT.relative_to(OUTPUT.parents[2])} (no other option)")


def run(args: argparse.Namespace) -> Path:
    """Write the demonstration the arguments ask for; its path. Raises :class:`InputError`."""
    if args.shipped:
        given = [flag for flag, value in (("--points", args.points), ("--out", args.out), ("--overwrite", args.overwrite),
                                          ("--duration", args.duration != DURATION), ("--rate", args.rate != RATE)) if value]
        if given:
            raise InputError(f"--shipped regenerates {OUTPUT.name} as shipped; do not also give {', '.join(given)}")
        write_csv(OUTPUT, *make_demonstration())
        return OUTPUT
    if args.points is None or args.out is None:
        raise InputError("give --points FILE (the tool path) and --out FILE (the demonstration to write), or --shipped")
    out = args.out
    if out.resolve().parent == SHIPPED_DATA:
        raise InputError(f"--out {out} is in the shipped data folder {SHIPPED_DATA}; write your demonstration elsewhere")
    if out.is_dir():
        raise InputError(f"--out {out} is a directory; give the CSV file to write")
    if out.exists() and not args.overwrite:
        raise InputError(f"--out {out} exists; give --overwrite to replace it")
    waypoints, phases = read_points(args.points)
    try:
        t, joints = make_demonstration(WamArm(), waypoints, phases, args.duration, args.rate)
    except RuntimeError as error:
        raise InputError(f"{args.points}: {error}") from None
    out.parent.mkdir(parents=True, exist_ok=True)
    write_csv(out, t, joints)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m studies.tools.make_demo", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        print(f"wrote {run(args)}")
    except InputError as error:
        print(f"make_demo: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
