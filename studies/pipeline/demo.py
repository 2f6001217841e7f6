"""Demonstration files: a WAM joint trajectory as CSV with header ``t,q1,...,q7`` (s, rad)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinematics import WamArm
from kinematics.errors import file_problem
from studies.errors import DemonstrationError


MIN_DURATION, MAX_DURATION = 0.01, 10_000.0  # s: a taught motion, from 10 ms to about 3 hours


@dataclass(frozen=True)
class JointDemonstration:
    t: np.ndarray  # (N,) seconds from the first sample, strictly increasing
    joints: np.ndarray  # (N, 7) radians
    path: Path

    def resampled(self, time_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Linear interpolation to ``time_steps`` equally spaced times: t (N,), joints (N, 7)."""
        t = np.linspace(self.t[0], self.t[-1], time_steps)
        joints = np.stack([np.interp(t, self.t, column) for column in self.joints.T], axis=1)
        return t, joints


def load_demonstration(path: str | Path, arm: WamArm | None = None) -> JointDemonstration:
    """Read and validate a demonstration CSV: header, 8 finite columns, increasing t lasting
    MIN_DURATION..MAX_DURATION s (counted from the first sample), joint limits."""
    path = Path(path)
    problem = file_problem(path, "demonstration file")
    if problem:
        raise DemonstrationError(problem)
    arm = arm or WamArm()
    raw = path.read_bytes()
    lines = raw.decode("utf-8-sig", errors="replace").splitlines()  # (-sig: a byte-order mark is no header)
    expected_header = ["t"] + [f"q{i}" for i in range(1, arm.n_joints + 1)]
    if not lines or [h.strip() for h in lines[0].split(",")] != expected_header:
        raise DemonstrationError(f"{path}, line 1: header must be {','.join(expected_header)}")
    rows: list[list[float]] = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != len(expected_header):
            raise DemonstrationError(f"{path}, line {number}: {len(cells)} values, expected {len(expected_header)}")
        try:
            values = [float(cell) for cell in cells]
        except ValueError:
            raise DemonstrationError(f"{path}, line {number}: not all values are numbers: {line.strip()!r}") from None
        if not np.all(np.isfinite(values)):
            raise DemonstrationError(f"{path}, line {number}: values must be finite, got {line.strip()!r}")
        if rows and values[0] <= rows[-1][0]:
            raise DemonstrationError(f"{path}, line {number}: time {values[0]} does not increase (previous {rows[-1][0]})")
        outside = [
            (f"q{j + 1} ({arm.joint_names[j]})", v, arm.lower[j], arm.upper[j])
            for j, v in enumerate(values[1:])
            if not arm.lower[j] <= v <= arm.upper[j]
        ]
        if outside:
            name, v, lo, hi = outside[0]
            raise DemonstrationError(f"{path}, line {number}: {name} = {v} rad is outside its limits [{lo}, {hi}]")
        rows.append(values)
    if len(rows) < 2:
        raise DemonstrationError(f"{path}: needs at least 2 samples, got {len(rows)}")
    data = np.array(rows)
    with np.errstate(over="ignore"):  # (a span beyond the largest float: inf, refused below)
        t = data[:, 0] - data[0, 0]  # from the first sample (a clock's timestamps, say): the policy's time
    if not MIN_DURATION <= t[-1] <= MAX_DURATION:
        raise DemonstrationError(f"{path}: the demonstration lasts {t[-1]:.3g} s (from t = {data[0, 0]:.6g} to {data[-1, 0]:.6g}); "
                                 f"expected {MIN_DURATION:g} to {MAX_DURATION:g} s, times in seconds")
    return JointDemonstration(t, data[:, 1:], path.resolve())
