"""The runs of a study in chunks (one per job): each chunk refines its runs and checkpoints its
progress every ``CHECKPOINT_EVERY`` iterations (``studies.runner.checkpoint``); the chunks' results
are merged into the study's."""

from __future__ import annotations

import threading
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from studies.outputs.trial_log import TrialLog
from studies.pipeline.problem import BODY_POINTS_PER_MODULE, Evaluation
from studies.pipeline.refinement import Refinement, RefinementResult
from studies.pipeline.scene import Scene
from studies.pipeline.setup import StudySetup, StudySpec
from studies.runner import checkpoint
from studies.runner.orphans import exit_with
from studies.study import Study

CHECKPOINT_EVERY = 25  # iterations


@dataclass
class ChunkResult:
    runs: np.ndarray
    result: RefinementResult
    log: TrialLog | None
    iterations_done: int


def run_chunk(setup: StudySetup, sequences: list[np.random.SeedSequence], runs: np.ndarray, chunk: int, out: Path, run: str,
              log: TrialLog | None, resume: bool, *, advance: bool = True, threads: int | None = None,
              stop: threading.Event | None = None, progress_bar=None) -> ChunkResult:
    """Refine (or, with ``advance=False``, only load) the given runs of a study, checkpointing as it goes.

    ``run``: the digest of the study's run.json, which every checkpoint names. ``log``: where to
    record the runs' trials, or None. ``threads``: what the compiled rollouts may use (in a worker:
    the machine's CPUs shared among the workers). ``stop``: once set, the chunk saves its progress
    and returns."""
    problem = setup.problem
    saved = checkpoint.ChunkCheckpoint(out, chunk)
    progress = saved.load(log, run) if (resume or not advance) and saved.exists() else None
    refinement = Refinement(problem, setup.settings, sequences, progress, threads=threads)
    if progress_bar is not None:
        progress_bar.update(refinement.iteration)

    def mean(iteration: int) -> None:  # (the log keeps the sampling mean of some iterations)
        if log is not None and log.wants_mean(iteration):
            log.add_mean(iteration, refinement.sampling_mean().tracked)

    def record(iteration: int, trials: Evaluation) -> None:
        if log is not None:
            log.add(iteration, trials, problem.body(trials, log.snapshot_steps))
        if progress_bar is not None:
            progress_bar.update(1)

    if advance:
        refinement.run(trials=record, checkpoint=lambda progress, since: saved.save(progress, log, since, run),
                       checkpoint_every=CHECKPOINT_EVERY, stop=None if stop is None else stop.is_set, before=mean)
    return ChunkResult(np.asarray(runs), refinement.result(), log, refinement.iteration)


def run_chunk_in_worker(study: Study, spec: StudySpec, scene: Scene, sequences: list[np.random.SeedSequence], runs: np.ndarray,
                        chunk: int, out: Path, run: str, record: bool, resume: bool, threads: int, parent: int) -> ChunkResult:
    """:func:`run_chunk` in a worker process: the setup (of ``spec`` and its ``scene``) and, with
    ``record``, the trial log made there. The worker exits as soon as ``parent`` (the study's process) is gone."""
    exit_with(parent)
    setup = study.build_setup(spec, scene)
    log = trial_log(study, setup, runs) if record else None
    return run_chunk(setup, sequences, runs, chunk, out, run, log, resume, threads=threads)


def trial_log(study: Study, setup: StudySetup, runs: np.ndarray) -> TrialLog:
    """An empty record of the trials of ``runs``."""
    problem = setup.problem
    body_points = problem.robot.body_point_count(BODY_POINTS_PER_MODULE)
    return TrialLog(runs, setup.settings.iterations, problem.t, body_points, len(problem.candidates),
                    snapshots=study.body_snapshots)


def merge(chunks: list[ChunkResult]) -> tuple[RefinementResult, int]:
    """One result of the chunks' runs, and the iterations they all finished."""
    done = min(c.iterations_done for c in chunks)
    first = chunks[0].result
    arrays = {f.name: np.concatenate([getattr(c.result.final, f.name) for c in chunks]) for f in fields(Evaluation) if f.name != "drift"}
    final = replace(first.final, drift=None, **arrays)  # the runs' drift is the refinement's (RefinementResult.drift)
    drifts = [c.result.drift for c in chunks]
    drift = None if first.drift is None else {k: np.concatenate([d[k] for d in drifts if d is not None]) for k in first.drift}
    merged = RefinementResult(
        first.initial_theta, first.initial, np.concatenate([c.result.final_thetas for c in chunks]), final,
        np.concatenate([c.result.curve[:, :done] for c in chunks]), drift,
    )
    return merged, done
