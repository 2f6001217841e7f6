"""Run one refinement study (tip, one generalisation set, or midpoint) and write its results.

The runs are split into chunks (one per job); each chunk checkpoints its progress every
``CHECKPOINT_EVERY`` iterations (``studies.runner.checkpoint``). SIGINT or SIGTERM stops the study at the
end of the current iteration (with ``--jobs`` > 1: at the workers' last checkpoint), writes every
output with ``"partial": true``, and raises :class:`StudyInterrupted`; ``resume=True`` continues.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from joblib import Parallel, delayed
from tqdm import tqdm

from kinematics.compiled import thread_count
from studies.runner import checkpoint
from studies.errors import ResumeError
from studies.runner.outdir import OutputDirectory
from studies.pipeline.problem import BODY_POINTS_PER_MODULE, Evaluation, Problem
from studies.pipeline.refinement import Refinement, RefinementResult
from studies.outputs.results import StudyOutputs, summarize, write_summary
from studies.outputs.trial_log import TrialLog
from studies.outputs.schema import Summary
from studies.pipeline.setup import StudyDefinition, StudySetup, StudySpec

CHECKPOINT_EVERY = 25  # iterations
_STOP = threading.Event()


class StudyInterrupted(Exception):
    """A study stopped by a signal; its outputs are written and marked partial."""

    def __init__(self, summary: Summary, signal_number: int, out: Path):
        super().__init__(f"interrupted after {summary.iterations_done} of {summary.iterations} iterations; "
                         f"partial results in {out}; continue with --resume {out}")
        self.summary, self.signal_number = summary, signal_number


@dataclass
class ChunkResult:
    runs: np.ndarray
    result: RefinementResult
    log: TrialLog | None
    iterations_done: int


def run_chunk(study: StudyDefinition, spec: StudySpec, sequences: list[np.random.SeedSequence], runs: np.ndarray,
              chunk: int, out: Path, keep_trials: bool, resume: bool, advance: bool = True, progress_bar=None,
              setup: StudySetup | None = None, threads: int | None = None, log: TrialLog | None = None) -> ChunkResult:
    """Refine (or, with ``advance=False``, only load) the given runs of a study, checkpointing as it goes.

    ``log``: where to record the trials (with ``keep_trials``; default: a new :func:`trial_log`).

    ``threads``: in a worker process, the threads its compiled rollouts may use (the machine's CPUs
    shared among the workers; more made ``--jobs 2`` slower here)."""
    if threads is not None:
        os.environ["CTXREWARD_THREADS"] = str(threads)
    setup = setup or study.build_setup(spec)
    problem = setup.problem
    if not keep_trials:
        log = None
    elif log is None:
        log = trial_log(study, setup, runs)
    saved = checkpoint.ChunkCheckpoint(out, chunk)
    progress = saved.load(log) if (resume or not advance) and saved.exists() else None
    refinement = Refinement(problem, setup.settings, sequences, progress)
    if progress_bar is not None:
        progress_bar.update(refinement.iteration)
    last_saved = refinement.iteration
    while advance and not refinement.done and not _STOP.is_set():
        trials = refinement.step()
        if log is not None:
            log.add(refinement.iteration - 1, trials)
        if progress_bar is not None:
            progress_bar.update(1)
        if refinement.iteration - last_saved >= CHECKPOINT_EVERY and not refinement.done:
            saved.save(refinement.progress(), log, last_saved)
            last_saved = refinement.iteration
    if advance and refinement.iteration > last_saved:
        saved.save(refinement.progress(), log, last_saved)
    return ChunkResult(np.asarray(runs), refinement.result(), log, refinement.iteration)


def trial_log(study: StudyDefinition, setup: StudySetup, runs: np.ndarray, shared: bool = False) -> TrialLog:
    """An empty record of the trials of ``runs`` (``shared``: in shared memory, ``TrialLog``)."""
    problem = setup.problem
    body_points = 1 + problem.robot.n_modules * BODY_POINTS_PER_MODULE
    return TrialLog(runs, setup.settings.iterations, problem.t, body_points, len(problem.candidates),
                    snapshots=study.body_snapshots, shared=shared)


def _merge(chunks: list[ChunkResult], problem: Problem) -> tuple[RefinementResult, TrialLog | None, int]:
    done = min(c.iterations_done for c in chunks)
    first = chunks[0].result
    scored = [f.name for f in fields(Evaluation) if f.name not in ("drift", "body_of")]  # the per-trial arrays
    final = Evaluation(**{f: np.concatenate([getattr(c.result.final, f) for c in chunks]) for f in scored}, body_of=problem.body_points)
    first.initial.body_of = problem.body_points  # lost with the pickling when the chunk ran in a worker
    drift = None if first.drift is None else {k: np.concatenate([c.result.drift[k] for c in chunks]) for k in first.drift}
    merged = RefinementResult(
        first.initial_theta, first.initial, np.concatenate([c.result.final_thetas for c in chunks]), final,
        np.concatenate([c.result.curve[:, :done] for c in chunks]), drift,
    )
    logs = [c.log for c in chunks]
    log = None if logs[0] is None else (logs[0] if len(logs) == 1 else TrialLog.merge(logs))
    if log is not None:
        log.filled = done
    return merged, log, done


class _Signals:
    """SIGINT/SIGTERM set the stop flag (one process) or interrupt the wait for the workers."""

    def __init__(self, jobs: int):
        self.jobs, self.received, self.deferred = jobs, None, False

    def _handle(self, number, frame):
        self.received = number
        _STOP.set()
        if self.jobs > 1 and not self.deferred:
            raise KeyboardInterrupt

    def defer(self) -> None:
        """Keep the signal for later: it no longer interrupts (the final outputs are being written)."""
        self.deferred = True

    def __enter__(self):
        _STOP.clear()
        # Signals reach the main thread only; a study run in a worker thread (Dask) is stopped by its host.
        in_main = threading.current_thread() is threading.main_thread()
        self.previous = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)} if in_main else {}
        return self

    def __exit__(self, *exc):
        for number, handler in self.previous.items():
            signal.signal(number, handler)
        _STOP.clear()


def run_study(study: StudyDefinition, spec: StudySpec, out: Path, rrd: bool = True, jobs: int = 1, quiet: bool = False,
              resume: bool = False, overwrite: bool = False) -> Summary:
    """Run a study end to end and write ``out``; returns the summary (also ``out/summary.json``).

    ``out`` is locked while the study writes; a new study needs it empty (or ``overwrite``)."""
    with OutputDirectory(out) as directory:
        directory.prepare(resume, overwrite)
        return _run_locked(study, spec, Path(out), rrd, jobs, quiet, resume)


def _run_locked(study: StudyDefinition, spec: StudySpec, out: Path, rrd: bool, jobs: int, quiet: bool, resume: bool) -> Summary:
    start = time.perf_counter()
    setup = study.build_setup(spec)
    set_up = time.perf_counter()
    record = checkpoint.spec_record(spec, study.options_record(spec.options), setup)
    settings = setup.settings
    chunks = max(1, min(jobs, settings.runs))
    if resume:
        saved = checkpoint.read_spec(out)
        for key in ("scene_sha256", "demo_sha256"):
            if saved.get(key) != record[key]:
                raise ResumeError(f"cannot resume {out}: the {key.split('_')[0]} file changed since the study started")
        rrd = saved.get("rrd", rrd)  # the recording needs the trials of every iteration, saved or not from the start
        chunks = saved.get("chunks", chunks)  # the checkpoints are per chunk of runs: keep the partition, any --jobs
    record.update(rrd=rrd, chunks=chunks)
    checkpoint.write_spec(out, record)
    sequences = np.random.SeedSequence(spec.seed).spawn(settings.runs)
    parts = np.array_split(np.arange(settings.runs), chunks)
    workers = max(1, min(jobs, chunks))
    # one chunk here: its trials are recorded where the output writers, forked now, read them
    shared_log = trial_log(study, setup, parts[0], shared=True) if rrd and workers == 1 and len(parts) == 1 else None
    with _Signals(workers) as signals, StudyOutputs(setup, out, rrd, shared_log) as outputs:
        if workers == 1:
            bar = None if quiet else tqdm(total=settings.iterations, desc=f"{spec.study} ({settings.runs} runs)", unit="it", leave=False)
            # one process: the chunks one after the other (a resume with fewer --jobs than chunks)
            results = [run_chunk(study, spec, [sequences[i] for i in part], part, k, out, rrd, resume,
                                 progress_bar=bar if len(parts) == 1 else None, setup=setup, log=shared_log)
                       for k, part in enumerate(parts)]
            if bar is not None:
                bar.close()
        else:
            try:
                threads = max(1, thread_count() // workers)
                results = Parallel(n_jobs=workers, verbose=0 if quiet else 5)(
                    delayed(run_chunk)(study, spec, [sequences[i] for i in part], part, k, out, rrd, resume, threads=threads)
                    for k, part in enumerate(parts)
                )
            except KeyboardInterrupt:
                results = [run_chunk(study, spec, [sequences[i] for i in part], part, k, out, rrd, resume, advance=False, setup=setup)
                           for k, part in enumerate(parts)]
        signals.defer()  # from here a signal waits until the outputs are complete
        result, log, done = _merge(results, setup.problem)
        refined = time.perf_counter()
        outputs.write(result, log)
        written = time.perf_counter()
        timings = {"setup": set_up - start, "refinement": refined - set_up, "outputs": written - refined}
        summary = summarize(setup, result, written - start, done, study.summary_fields(setup), timings)
        write_summary(out, summary)
        if summary.partial:
            raise StudyInterrupted(summary, signals.received or signal.SIGINT, out)
        checkpoint.clear(out)
    return summary
