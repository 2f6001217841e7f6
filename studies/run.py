"""Run one refinement study (tip, one generalisation set, or midpoint) and write its results."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from studies.problem import BODY_POINTS_PER_MODULE, Evaluation
from studies.recording import StudyRecording, TrialLog
from studies.refinement import RefinementResult, refine
from studies.results import write_results
from studies.spec import StudySetup, StudySpec, build_setup


@dataclass
class ChunkResult:
    runs: np.ndarray
    result: RefinementResult
    log: TrialLog | None


def run_seeds(spec: StudySpec, seed_sequences: list[np.random.SeedSequence], runs: np.ndarray,
              keep_trials: bool, progress=None, setup: StudySetup | None = None) -> ChunkResult:
    """Refine the given runs of a study (in this process) and keep their trials for the recording."""
    setup = setup or build_setup(spec)
    problem = setup.problem
    log = None
    if keep_trials:
        body_points = 1 + problem.robot.n_modules * BODY_POINTS_PER_MODULE
        log = TrialLog(runs, setup.settings.iterations, problem.t, body_points, len(problem.candidates),
                       snapshots=getattr(problem, "body_snapshots", 6))

    def on_trials(iteration: int, trials: Evaluation) -> None:
        if log is not None:
            log.add(iteration, trials.tracked, trials.body, trials.rewards, trials.returns)
        if progress is not None:
            progress.update(1)

    result = refine(problem, setup.settings, seed_sequences, on_trials=on_trials)
    return ChunkResult(np.asarray(runs), result, log)


def _merge(chunks: list[ChunkResult]) -> tuple[RefinementResult, TrialLog | None]:
    first = chunks[0].result
    if len(chunks) == 1:
        return first, chunks[0].log
    final = Evaluation(*(np.concatenate([getattr(c.result.final, f) for c in chunks]) for f in ("q", "tracked", "body", "rewards", "returns")))
    drift = None if first.drift is None else {k: np.concatenate([c.result.drift[k] for c in chunks]) for k in first.drift}
    merged = RefinementResult(
        first.initial_theta, first.initial, np.concatenate([c.result.final_thetas for c in chunks]), final,
        np.concatenate([c.result.curve for c in chunks]), drift,
    )
    logs = [c.log for c in chunks]
    return merged, (TrialLog.merge(logs) if logs[0] is not None else None)


def run_study(spec: StudySpec, out: Path, rrd: bool = True, jobs: int = 1, quiet: bool = False) -> dict:
    """Run a study end to end and write ``out``; returns the summary (also ``out/summary.json``)."""
    start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    setup = build_setup(spec)
    settings = setup.settings
    sequences = np.random.SeedSequence(spec.seed).spawn(settings.runs)
    runs = np.arange(settings.runs)
    jobs = max(1, min(jobs, settings.runs))
    if jobs == 1:
        progress = _progress(settings.iterations, f"{spec.study} ({settings.runs} runs)", quiet)
        chunks = [run_seeds(spec, sequences, runs, rrd, progress, setup)]
        if progress is not None:
            progress.close()
    else:
        from joblib import Parallel, delayed

        parts = np.array_split(runs, jobs)
        chunks = Parallel(n_jobs=jobs, verbose=0 if quiet else 5)(
            delayed(run_seeds)(spec, [sequences[i] for i in part], part, rrd) for part in parts
        )
    result, log = _merge(chunks)
    if rrd:
        with StudyRecording(out / "trials.rrd", spec.study, spec.seed, setup.problem.t) as recording:
            _log_static(recording, setup, result)
            recording.log_trials(log)
    return write_results(setup, result, out, wall_time=time.perf_counter() - start)


def _log_static(recording: StudyRecording, setup: StudySetup, result: RefinementResult) -> None:
    problem = setup.problem
    recording.log_static(
        np.array([v.point for v in problem.viapoints]),
        [(o.center, o.radius) for o in problem.obstacles],
        setup.demo_tracked,
        setup.demo_rewards.profile.profile,
        [c.name for c in problem.candidates],
        problem.policy.gmm,
        result.initial.q[0],
    )
    best = int(np.argmax(result.final.returns))
    recording.log_policy("final", problem.policy.decode_gmm(result.final_thetas[best]), result.final.q[best], [60, 60, 60])
    recording.log_motion("initial", result.initial.body[0], result.initial.tracked[0])
    recording.log_motion("best", result.final.body[best], result.final.tracked[best])


def _progress(total: int, label: str, quiet: bool):
    if quiet:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=label, unit="it", leave=False)
