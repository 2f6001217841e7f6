"""The runs of a study in chunks: each chunk refines its runs and checkpoints its progress every
``CHECKPOINT_EVERY`` iterations (``studies.runner.checkpoint``), its recorded trials going to disk
block by block; the chunks' results are merged into the study's.

A chunk holds at most :data:`RUNS_PER_CHUNK` runs, so that what one chunk's iteration needs in memory
(the trials, the search's update) stays bounded however many runs a study has. In one process the
chunks advance in lockstep (:func:`run_chunks_here`: an interrupted study has the same iterations
done in every run); a worker (a local process, or a Dask worker) runs one chunk to its end
(:func:`run_chunk_in_worker`).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from studies.outputs.trial_log import TrialLayout, TrialLog
from studies.pipeline.problem import BODY_POINTS_PER_MODULE, Evaluation
from studies.pipeline.refinement import Refinement, RefinementResult
from studies.pipeline.scene import Scene
from studies.pipeline.setup import StudySetup, StudySpec
from studies.runner import checkpoint, cluster
from studies.runner.orphans import exit_with
from studies.study import Study

CHECKPOINT_EVERY = 25  # iterations
RUNS_PER_CHUNK = 500  # a study of more runs has more chunks than jobs
LOG_BYTES = 32 * 2**20  # recorded trials held in memory by one process, at most (beyond: written to disk as a block)


def chunk_count(runs: int, jobs: int) -> int:
    """How many chunks a new study of ``runs`` splits into for ``jobs`` workers: one per job, and
    enough that none holds more than :data:`RUNS_PER_CHUNK` runs."""
    return max(1, min(jobs, runs), math.ceil(runs / RUNS_PER_CHUNK))


@dataclass
class ChunkResult:
    runs: np.ndarray
    result: RefinementResult
    iterations_done: int


class ChunkRun:
    """One chunk's refinement (its ``runs`` with their random ``sequences``), advanced one iteration
    at a time, with its checkpoint and, with ``record``, its trial log.

    ``run``: the digest of the study's run.json, which every checkpoint names. ``resume``: continue
    from the chunk's checkpoint; ``advance=False``: only load it (the progress of a chunk whose
    worker was stopped). ``threads``: what the compiled rollouts may use. ``log_bytes``: the memory
    its trial log may hold before it writes a block."""

    def __init__(self, study: Study, setup: StudySetup, sequences: list[np.random.SeedSequence], runs: np.ndarray, chunk: int,
                 out: Path, run: str, record: bool, resume: bool, *, advance: bool = True, threads: int | None = None,
                 log_bytes: int = LOG_BYTES):
        self.setup, self.runs, self.run = setup, np.asarray(runs), run
        self.saved = checkpoint.ChunkCheckpoint(out, chunk)
        progress = self.saved.load(run, record) if (resume or not advance) and self.saved.exists() else None
        self.refinement = Refinement(setup.problem, setup.settings, sequences, progress, threads=threads)
        self.log = trial_log(study, setup, self.runs, self.refinement.iteration, log_bytes) if record else None
        self.last_saved = self.refinement.iteration

    @property
    def done(self) -> bool:
        return self.refinement.done

    def step(self) -> None:
        """One iteration, its trials logged; a checkpoint every CHECKPOINT_EVERY iterations, and a
        block of trials whenever the log is full."""
        if self.log is not None and self.log.wants_mean(self.refinement.iteration):
            self.log.add_mean(self.refinement.iteration, self.refinement.sampling_mean().tracked)
        trials = self.refinement.step()
        iteration = self.refinement.iteration
        if self.log is not None:
            self.log.add(iteration - 1, trials, self.setup.problem.body(trials, self.log.layout.snapshot_steps))
        if iteration - self.last_saved >= CHECKPOINT_EVERY and not self.done:
            self.save()
        elif self.log is not None and self.log.full:
            self.saved.save_trials(self.log, self.run)

    def save(self) -> None:
        """Checkpoint what is not saved yet."""
        if self.refinement.iteration > self.last_saved:
            self.saved.save(self.refinement.progress(), self.log, self.run)
            self.last_saved = self.refinement.iteration

    def result(self) -> ChunkResult:
        return ChunkResult(self.runs, self.refinement.result(), self.refinement.iteration)


def run_chunks_here(study: Study, setup: StudySetup, sequences: list[np.random.SeedSequence], parts: list[np.ndarray], out: Path,
                    run: str, record: bool, resume: bool, *, stop: threading.Event | None = None, progress_bar=None) -> list[ChunkResult]:
    """Refine every chunk (``parts``: the runs of each) in this process, in lockstep: an iteration of
    every chunk, then the next, until all are done or ``stop`` is set (then each saves its progress)."""
    chunks = [ChunkRun(study, setup, [sequences[i] for i in part], part, k, out, run, record, resume,
                       log_bytes=LOG_BYTES // len(parts)) for k, part in enumerate(parts)]
    shown = min(c.refinement.iteration for c in chunks)
    if progress_bar is not None:
        progress_bar.update(shown)
    while not all(c.done for c in chunks) and not (stop is not None and stop.is_set()):
        for chunk in chunks:
            if not chunk.done:
                chunk.step()
        now = min(c.refinement.iteration for c in chunks)
        if progress_bar is not None:
            progress_bar.update(now - shown)
        shown = now
    for chunk in chunks:
        chunk.save()
    return [chunk.result() for chunk in chunks]


def run_chunk_in_worker(study: Study, spec: StudySpec, scene: Scene, sequences: list[np.random.SeedSequence], runs: np.ndarray,
                        chunk: int, out: Path, run: str, record: bool, resume: bool, threads: int | None,
                        parent: int | None, stop: str | None = None) -> ChunkResult:
    """One chunk refined to its end in a worker, where the setup (of ``spec`` and its ``scene``) is
    made: a local process (which exits as soon as ``parent``, the study's process, is gone) or a Dask
    worker (``parent`` None), which ends early, its progress saved, once the ``stop`` event
    (``studies.runner.cluster``) is set."""
    if parent is not None:
        exit_with(parent)
    setup = study.build_setup(spec, scene)
    chunk_run = ChunkRun(study, setup, sequences, runs, chunk, out, run, record, resume, threads=threads)
    while not chunk_run.done:
        chunk_run.step()
        if stop is not None and chunk_run.last_saved == chunk_run.refinement.iteration and cluster.stopped(stop):
            break  # (asked at each checkpoint: a round trip to the scheduler)
    chunk_run.save()
    return chunk_run.result()


def load_chunk(study: Study, setup: StudySetup, sequences: list[np.random.SeedSequence], runs: np.ndarray, chunk: int, out: Path,
               run: str, record: bool) -> ChunkResult:
    """A chunk's result as its checkpoint has it (its worker stopped before it returned)."""
    return ChunkRun(study, setup, sequences, runs, chunk, out, run, record, resume=True, advance=False).result()


def trial_layout(study: Study, setup: StudySetup) -> TrialLayout:
    """What the recording keeps of each of the study's trials."""
    problem = setup.problem
    return TrialLayout(problem.t, problem.robot.body_point_count(BODY_POINTS_PER_MODULE), len(problem.candidates),
                       snapshots=study.body_snapshots)


def trial_log(study: Study, setup: StudySetup, runs: np.ndarray, filled: int = 0, log_bytes: int = LOG_BYTES) -> TrialLog:
    """An empty record of the trials of ``runs`` from iteration ``filled`` on, holding at most
    ``log_bytes`` (and at most CHECKPOINT_EVERY iterations) before a block is written."""
    layout = trial_layout(study, setup)
    capacity = max(1, min(CHECKPOINT_EVERY, log_bytes // max(1, len(runs) * layout.dtype.itemsize)))
    return TrialLog(runs, layout, capacity, filled)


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
