"""Study wall times (rerun logging included), time per rollout, peak memory, and the same work done
by a straightforward per-time-step Python loop, measured in the same run.

Run with ``make bench`` (or ``python -m benchmarks.studies`` from the project root).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time

import numpy as np

from studies import registry
from studies.setup import StudySpec


def study_in_subprocess(study: str, out: str) -> tuple[float, dict, float]:
    """Wall time of ``ctxreward study <study>`` in a fresh process, its summary and its peak RSS (MiB)."""
    code = (
        "import resource, sys, time; t = time.perf_counter();"
        "from studies.cli import main; rc = main(['study', sys.argv[1], '--out', sys.argv[2], '--quiet']);"
        "print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); sys.exit(rc)"
    )
    result = subprocess.run([sys.executable, "-c", code, study, out], capture_output=True, text=True, check=True)
    seconds, peak_kib = result.stdout.strip().splitlines()[-1].split()
    with open(f"{out}/summary.json") as handle:
        summary = json.load(handle)
    return float(seconds), summary, float(peak_kib) / 1024


def naive_tip_rollout(problem, theta: np.ndarray) -> float:
    """The paper's steps one time step at a time: GMR at t_i, FK of tip and body, rewards, return."""
    priors, means, covariances = (a[0] for a in problem.policy.decode(theta[None]))
    total = 0.0
    for i, t in enumerate(problem.t):
        weights = np.array([p * np.exp(-0.5 * (t - m[0]) ** 2 / S[0, 0]) / np.sqrt(S[0, 0]) for p, m, S in zip(priors, means, covariances)])
        weights /= weights.sum()
        q = sum(h * (m[1:] + S[1:, 0] / S[0, 0] * (t - m[0])) for h, m, S in zip(weights, means, covariances))
        tip = problem.robot.tip_position(q)
        body = problem.robot.body_points(q, 4)
        rewards = [c(tip[None], body[None])[0] for c in problem.candidates]
        total += float(np.dot(problem.profile.profile[i], rewards))
    return total


def naive_nullspace_rollout(problem, theta: np.ndarray) -> None:
    """Tip-locked integration one step and one configuration at a time (numpy pinv per step)."""
    q_policy = problem.policy.rollout(theta[None], problem.t)[0]
    q = problem.start.copy()
    for k in range(len(problem.t) - 1):
        velocity = (q_policy[k + 1] - q_policy[k]) / problem.dt + 5.0 * (q_policy[k] - q)
        J = problem.locked.jacobian(q)
        J_pinv = np.linalg.pinv(J)
        q = q + (velocity - J_pinv @ (J @ velocity)) * problem.dt - J_pinv @ problem.locked.error(q)
        for _ in range(3):
            q = q - np.linalg.pinv(problem.locked.jacobian(q)) @ problem.locked.error(q)
        problem.robot.point(q, problem.tracked_point)
        problem.robot.body_points(q, 4)


def per_rollout(function, setup, count: int) -> float:
    theta = setup.problem.policy.encode()
    function(setup.problem, theta)  # compile
    start = time.perf_counter()
    for _ in range(count):
        function(setup.problem, theta)
    return (time.perf_counter() - start) / count


def main() -> None:
    rows = []
    with tempfile.TemporaryDirectory() as out:
        for study, naive in (("tip", naive_tip_rollout), ("midpoint", naive_nullspace_rollout)):
            seconds, summary, peak = study_in_subprocess(study, f"{out}/{study}")
            rollouts = summary["runs"] * summary["iterations"]
            setup = registry.get(study).build_setup(StudySpec(study))
            naive_seconds = per_rollout(naive, setup, 5) * rollouts
            rows.append((study, summary["runs"], summary["iterations"], seconds, summary["wall_time_s"], 1e3 * summary["wall_time_s"] / rollouts, peak, naive_seconds))
    print("| study | runs × iterations | command wall time (s) | study wall time (s) | ms per rollout | peak RSS (MiB) | per-step Python loop, same rollouts (s) | ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for study, runs, iterations, seconds, wall, per, peak, naive in rows:
        print(f"| {study} | {runs} × {iterations} | {seconds:.1f} | {wall:.1f} | {per:.2f} | {peak:.0f} | {naive:.0f} | {naive / wall:.0f}× |")


if __name__ == "__main__":
    main()
