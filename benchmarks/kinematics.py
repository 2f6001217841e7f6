"""Throughput of the continuum task W(q) and its exact Jacobian: batched call vs per-configuration loop.

Run with ``make bench`` (or ``python -m benchmarks.kinematics`` from the project root). Prints configurations per second for both in the same run, and their ratio.
"""

from __future__ import annotations

import time

import numpy as np

from kinematics import ContinuumRobot


def best_time(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    robot = ContinuumRobot()
    rng = np.random.default_rng(0)
    robot.task_and_jacobian(robot.straight())  # compile once
    loop_q = robot.straight() + rng.normal(scale=0.02, size=(200, robot.n_q))
    loop_time = best_time(lambda: [robot.task_and_jacobian(q) for q in loop_q], 5)
    loop_rate = len(loop_q) / loop_time
    print(f"per-configuration loop (200): {loop_rate:12,.0f} configurations/s")
    for batch in (200, 10_000):
        q = robot.straight() + rng.normal(scale=0.02, size=(batch, robot.n_q))
        robot.task_and_jacobian(q)
        rate = batch / best_time(lambda: robot.task_and_jacobian(q), 20)
        print(f"batched task + Jacobian ({batch:>6}): {rate:12,.0f} configurations/s  ({rate / loop_rate:5.1f}x loop)")


if __name__ == "__main__":
    main()
