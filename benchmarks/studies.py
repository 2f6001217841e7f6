"""Study and command wall times against a plain numpy reference measured in the same run.

For the tip and midpoint studies at their shipped settings (rerun recording and figures on):

- the ``ctxreward study`` command in a fresh process, first with an empty cache folder (it
  compiles the kinematics and fits the mixtures) and then warm (it loads them): command wall time,
  the study's own ``wall_time_s`` (start to every output written) and its parts (``timings_s``:
  setup and refinement, then the outputs: recording, arrays, figures), peak RSS (each the
  fastest of five warm runs);
- the same rollouts done by ``benchmarks.numpy_reference`` (plain vectorised numpy written from the
  paper, batches of the study's runs) and by a per-time-step Python loop over the project's own
  functions, each timed here and scaled to the study's number of rollouts;
- the same command with ``--serial-outputs`` (the recording and figures written after the
  refinement, in the study's own process, instead of by the helper forked at its start);
- ``ctxreward --help``;
- the Panda (``studies/scenes/panda.toml``) tip and midpoint studies next to the continuum robot's
  (``paper.toml``) at the same runs × iterations, alternated, the fastest of five each: their study
  wall times and the ratio arm / continuum, against its target (at most :data:`ARM_RATIO_TARGET`);
- the size of each study's ``trials.rrd``, against its target: at most 10 MB for the default tip
  study (:data:`RECORDING_TARGET_MB`); the benchmark exits with status 1 when a target is missed.

Run with ``make bench`` (or ``python -m benchmarks.studies`` from the project root;
``python -m benchmarks.studies --arms-only`` for the arm table alone).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchmarks import numpy_reference as reference
from studies import registry
from studies.pipeline.setup import StudySpec


def command(arguments: list[str], cache: str) -> tuple[float, float]:
    """Wall time (s) and peak RSS (MiB) of ``ctxreward <arguments>`` in a fresh process."""
    code = (
        "import resource, sys, time; t = time.perf_counter();"
        "from studies.cli import main; rc = main(sys.argv[1:]);"
        "print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr); sys.exit(rc)"
    )
    start = time.perf_counter()
    result = subprocess.run([sys.executable, "-c", code, *arguments], capture_output=True, text=True, check=True,
                            env={**os.environ, "CTXREWARD_CACHE": cache})
    wall = time.perf_counter() - start  # interpreter start-up included
    peak_kib = float(result.stderr.strip().splitlines()[-1].split()[1])
    return wall, peak_kib / 1024


def help_time() -> float:
    """Wall time (s) of ``ctxreward --help`` in a fresh process, interpreter start-up included."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "from studies.cli import main; main(['--help'])"], capture_output=True, check=True)
    return time.perf_counter() - start


def naive_tip_rollout(problem, theta: np.ndarray) -> None:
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


def reference_tip_batch(problem, thetas: np.ndarray) -> None:
    priors, means, covariances = problem.policy.decode(thetas)
    viapoints, obstacle = problem.viapoints, problem.obstacles[0]
    reference.tip_returns(priors, means, covariances, problem.t, problem.profile.profile, [v.point for v in viapoints],
                          viapoints[0].alpha, obstacle.center, obstacle.radius + obstacle.body_radius)


def reference_midpoint_batch(problem, thetas: np.ndarray) -> None:
    position, axis = problem.locked_tip()
    angles = np.array([np.arctan2(axis[0], axis[2]), np.arctan2(axis[1], axis[2])])
    start = np.tile(problem.integrator.settle_onto_task(problem.start[None])[0], (len(thetas), 1))
    q = reference.nullspace_rollout(start, problem.policy.rollout(thetas, problem.t), problem.dt, position, angles,
                                    problem.integrator.tracking_gain)
    viapoints, obstacle = problem.viapoints, problem.obstacles[0]
    reference.midpoint_returns(q, int(round(problem.tracked_point * 4)), problem.profile.profile, [v.point for v in viapoints],
                               viapoints[0].alpha, obstacle.center, obstacle.radius + obstacle.body_radius)


def seconds_per_rollout(batch_function, problem, runs: int, repeats: int) -> float:
    rng = np.random.default_rng(0)
    thetas = problem.policy.encode() + rng.normal(scale=1e-3, size=(runs, problem.policy.dim))
    batch_function(problem, thetas)
    start = time.perf_counter()
    for _ in range(repeats):
        batch_function(problem, thetas)
    return (time.perf_counter() - start) / (repeats * runs)


def per_step_loop_seconds(function, problem, count: int) -> float:
    theta = problem.policy.encode()
    function(problem, theta)
    start = time.perf_counter()
    for _ in range(count):
        function(problem, theta)
    return (time.perf_counter() - start) / count


RECORDING_TARGET_MB = {"tip": 10.0}  # the default tip study's recording, at most
ARM_SCENE = "studies/scenes/panda.toml"
ARM_RATIO_TARGET = 2.0  # an arm's study wall time, at most this many times the continuum study's of the same runs × iterations


def arm_rows(scratch: str, cache: str, repeats: int = 5) -> list[tuple]:
    """Per study (tip, midpoint): (study, runs, iterations, continuum wall (s), arm wall (s), continuum
    setup + refinement (s), arm setup + refinement (s)), each the fastest of ``repeats`` warm commands,
    the continuum and the arm alternated, at the continuum scene's runs × iterations."""
    rows = []
    for study in ("tip", "midpoint"):
        summaries: dict[str, list[dict]] = {"continuum": [], "arm": []}
        size: list[str] = []
        for repeat in range(repeats + 1):  # the first of each: filling the cache, not timed
            for kind, scene in (("continuum", "studies/scenes/paper.toml"), ("arm", ARM_SCENE)):
                out = f"{scratch}/arms/{study}_{kind}"
                command(["study", study, "--scene", scene, "--out", out, "--quiet", "--overwrite", *size], cache)
                with open(f"{out}/summary.json") as handle:
                    summary = json.load(handle)
                if not size:  # the arm at the continuum study's runs × iterations
                    size = ["--runs", str(summary["runs"]), "--iterations", str(summary["iterations"])]
                if repeat:
                    summaries[kind].append(summary)
        fastest = {kind: min(found, key=lambda s: s["wall_time_s"]) for kind, found in summaries.items()}
        compute = {kind: s["timings_s"]["setup"] + s["timings_s"]["refinement"] for kind, s in fastest.items()}
        rows.append((study, fastest["arm"]["runs"], fastest["arm"]["iterations"], fastest["continuum"]["wall_time_s"],
                     fastest["arm"]["wall_time_s"], compute["continuum"], compute["arm"]))
    return rows


def print_arm_rows(rows: list[tuple]) -> list[str]:
    """The arm table; returns the targets missed."""
    print(f"| study | runs × iterations | continuum (paper.toml) study wall (s) | Panda ({ARM_SCENE}) study wall (s) | Panda / continuum "
          f"| setup + refinement: continuum (s) | Panda (s) | Panda / continuum | target |")
    print("|---|---|---|---|---|---|---|---|---|")
    missed = []
    for study, runs, iterations, continuum, arm, continuum_compute, arm_compute in rows:
        print(f"| {study} | {runs} × {iterations} | {continuum:.2f} | {arm:.2f} | {arm / continuum:.2f}× | {continuum_compute:.2f} "
              f"| {arm_compute:.2f} | {arm_compute / continuum_compute:.2f}× | ≤ {ARM_RATIO_TARGET:g}× |")
        if arm > ARM_RATIO_TARGET * continuum:
            missed.append(f"the Panda {study} study takes {arm / continuum:.2f}× the continuum's, above its {ARM_RATIO_TARGET:g}× target")
    return missed


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.studies", description=__doc__.splitlines()[0])
    parser.add_argument("--arms-only", action="store_true", help="only the Panda studies next to the continuum's")
    args = parser.parse_args(argv)
    if args.arms_only:
        with tempfile.TemporaryDirectory() as scratch:
            missed = print_arm_rows(arm_rows(scratch, f"{scratch}/cache"))
        if missed:
            raise SystemExit("targets missed: " + "; ".join(missed))
        return
    rows, sizes = [], []
    references = {"tip": (reference_tip_batch, 10, naive_tip_rollout, 5), "midpoint": (reference_midpoint_batch, 1, naive_nullspace_rollout, 2)}
    with tempfile.TemporaryDirectory() as scratch:
        cold_cache, warm_cache = f"{scratch}/cold", f"{scratch}/warm"
        help_seconds = min(help_time() for _ in range(5))
        serial_rows = []
        for study, (batch, repeats, naive, count) in references.items():
            out = f"{scratch}/{study}"
            arguments = ["study", study, "--out", out, "--quiet", "--overwrite"]
            cold, _ = command(arguments, cold_cache)
            command(arguments, warm_cache)  # fills the warm cache
            runs, summaries, serial = [], [], []
            for _ in range(5):  # the fastest of five, alternating with and without the helper: slower runs are noise
                runs.append(command(arguments, warm_cache))
                with open(f"{out}/summary.json") as handle:
                    summaries.append(json.load(handle))
                serial.append(command(arguments + ["--serial-outputs"], warm_cache)[0])
            serial_rows.append((study, min(runs)[0], min(serial)))
            sizes.append((study, os.path.getsize(f"{out}/trials.rrd") / 1e6, summaries[0]["runs"] * summaries[0]["iterations"]))
            warm, peak = min(runs)
            summary = min(summaries, key=lambda s: s["wall_time_s"])
            study_time = summary["wall_time_s"]
            rollouts = summary["runs"] * summary["iterations"]
            problem = registry.get(study).setup(StudySpec(study)).problem
            numpy_seconds = seconds_per_rollout(batch, problem, summary["runs"], repeats) * rollouts
            loop_seconds = per_step_loop_seconds(naive, problem, count) * rollouts
            parts = summary["timings_s"]
            rows.append((study, summary["runs"], summary["iterations"], cold, warm, study_time, parts, 1e3 * study_time / rollouts,
                         peak, numpy_seconds, loop_seconds))
        arms = arm_rows(scratch, warm_cache)
    print(f"`ctxreward --help`: {help_seconds:.2f} s")
    print()
    print("| study | command, outputs by the forked helper (s) | command, --serial-outputs (s) | serial vs helper |")
    print("|---|---|---|---|")
    for study, helper, serial_seconds in serial_rows:
        print(f"| {study} | {helper:.2f} | {serial_seconds:.2f} | {serial_seconds / helper:.2f}× |")
    print()
    print("| study | trials.rrd (MB) | per trial (kB) | target (MB) |")
    print("|---|---|---|---|")
    missed = []
    for study, megabytes, trials in sizes:
        target = RECORDING_TARGET_MB.get(study)
        print(f"| {study} | {megabytes:.1f} | {1e3 * megabytes / trials:.2f} | {'—' if target is None else f'{target:g}'} |")
        if target is not None and megabytes > target:
            missed.append(f"{study}'s trials.rrd is {megabytes:.1f} MB, above its {target:g} MB target")
    print()
    print("| study | runs × iterations | command, cold cache (s) | command (s) | study wall time (s) | setup + refinement (s) "
          "| outputs (s) | ms per rollout | peak RSS (MiB) | numpy reference, same rollouts (s) | study vs numpy "
          "| refinement vs numpy | per-step loop (s) | study vs loop |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for study, runs, iterations, cold, warm, wall, parts, per, peak, numpy_seconds, loop in rows:
        compute = parts["setup"] + parts["refinement"]
        print(f"| {study} | {runs} × {iterations} | {cold:.1f} | {warm:.1f} | {wall:.2f} | {compute:.2f} | {parts['outputs']:.2f} "
              f"| {per:.2f} | {peak:.0f} | {numpy_seconds:.1f} | {numpy_seconds / wall:.1f}× | {numpy_seconds / compute:.1f}× "
              f"| {loop:.0f} | {loop / wall:.0f}× |")
    print()
    missed += print_arm_rows(arms)
    if missed:
        raise SystemExit("targets missed: " + "; ".join(missed))


if __name__ == "__main__":
    main()
