"""Run a study end to end into its output directory: :func:`run_study`, the one entry point.

The runs are split into chunks (one per job); each chunk checkpoints its progress every
``CHECKPOINT_EVERY`` iterations (``studies.runner.checkpoint``). SIGINT or SIGTERM stops the study
at the end of the current iteration (with ``--jobs`` > 1: at the workers' last checkpoint), writes
every output with ``"partial": true``, and raises :class:`StudyInterrupted`; ``resume=True``
continues. A study made of parts (``Study.parts``: the generalisation's via-point sets) runs each
part in its own sub-directory the same way and then combines their summaries (``Study.combine``).
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
import uuid
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from joblib import Parallel, delayed
from tqdm import tqdm

from kinematics.compiled import thread_count
from studies.errors import OptionError, ResumeError
from studies.outputs.results import StudyOutputs, summarize, write_summary
from studies.outputs.schema import GeneralizeSummary, Summary, digest, read_summary
from studies.outputs.trial_log import TrialLog
from studies.pipeline.problem import BODY_POINTS_PER_MODULE, Evaluation
from studies.pipeline.refinement import Refinement, RefinementResult
from studies.pipeline.setup import StudySetup, StudySpec
from studies.runner import checkpoint
from studies.runner.outdir import OutputDirectory
from studies.runner.same_study import MEANINGS, differences, finished_differences, provenance
from studies.signals import raise_received
from studies.study import Study

CHECKPOINT_EVERY = 25  # iterations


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


def run_chunk(study: Study, spec: StudySpec, sequences: list[np.random.SeedSequence], runs: np.ndarray, chunk: int,
              out: Path, run: str, log: TrialLog | None, resume: bool, *, advance: bool = True, setup: StudySetup | None = None,
              threads: int | None = None, stop: threading.Event | None = None, progress_bar=None) -> ChunkResult:
    """Refine (or, with ``advance=False``, only load) the given runs of a study, checkpointing as it goes.

    ``run``: the digest of the study's run.json, which every checkpoint names. ``log``: where to
    record the runs' trials, or None. ``setup``: the study's, if built in this process. ``threads``:
    what the compiled rollouts may use (in a worker: the machine's CPUs shared among the workers).
    ``stop``: once set, the chunk saves its progress and returns."""
    setup = setup or study.build_setup(spec)
    problem = setup.problem
    saved = checkpoint.ChunkCheckpoint(out, chunk)
    progress = saved.load(log, run) if (resume or not advance) and saved.exists() else None
    refinement = Refinement(problem, setup.settings, sequences, progress, threads=threads)
    if progress_bar is not None:
        progress_bar.update(refinement.iteration)
    last_saved = refinement.iteration
    while advance and not refinement.done and not (stop is not None and stop.is_set()):
        trials = refinement.step()
        if log is not None:
            log.add(refinement.iteration - 1, trials, problem.body(trials, log.snapshot_steps))
        if progress_bar is not None:
            progress_bar.update(1)
        if refinement.iteration - last_saved >= CHECKPOINT_EVERY and not refinement.done:
            saved.save(refinement.progress(), log, last_saved, run)
            last_saved = refinement.iteration
    if advance and refinement.iteration > last_saved:
        saved.save(refinement.progress(), log, last_saved, run)
    return ChunkResult(np.asarray(runs), refinement.result(), log, refinement.iteration)


_WATCHED: set[int] = set()  # the parents this process exits with


def exit_with(parent: int, interval: float = 0.1) -> None:
    """In a worker process that ``parent`` (a pid) started: exit at once when that process is gone
    (kill -9), so that the worker writes nothing more into a directory that is no longer its study's.
    Nothing in ``parent`` itself, nor in a process it did not start (a Dask worker)."""
    if os.getpid() == parent or os.getppid() != parent or parent in _WATCHED:
        return
    _WATCHED.add(parent)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(interval)
        os._exit(1)  # at once (checkpoints are written whole or not at all): joblib's worker would catch an exception

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _run_chunk_in_worker(study: Study, spec: StudySpec, sequences: list[np.random.SeedSequence], runs: np.ndarray,
                         chunk: int, out: Path, run: str, record: bool, resume: bool, threads: int, parent: int) -> ChunkResult:
    """:func:`run_chunk` in a worker process: the setup and, with ``record``, the trial log made there.
    The worker exits as soon as ``parent`` (the study's process) is gone."""
    exit_with(parent)
    setup = study.build_setup(spec)
    log = trial_log(study, setup, runs) if record else None
    return run_chunk(study, spec, sequences, runs, chunk, out, run, log, resume, setup=setup, threads=threads)


def trial_log(study: Study, setup: StudySetup, runs: np.ndarray) -> TrialLog:
    """An empty record of the trials of ``runs``."""
    problem = setup.problem
    body_points = problem.robot.body_point_count(BODY_POINTS_PER_MODULE)
    return TrialLog(runs, setup.settings.iterations, problem.t, body_points, len(problem.candidates),
                    snapshots=study.body_snapshots)


def _merge(chunks: list[ChunkResult]) -> tuple[RefinementResult, int]:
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


class _Signals:
    """SIGINT/SIGTERM set ``stop`` (one process) or interrupt the wait for the workers."""

    def __init__(self, jobs: int):
        self.jobs, self.received, self.deferred = jobs, None, False
        self.stop = threading.Event()

    def _handle(self, number, frame):
        self.received = number
        self.stop.set()
        if self.jobs > 1 and not self.deferred:
            raise KeyboardInterrupt

    def defer(self) -> None:
        """Keep the signal for later: it no longer interrupts (the final outputs are being written)."""
        self.deferred = True

    def __enter__(self):
        # Signals reach the main thread only; a study run in a worker thread (Dask) is stopped by its host.
        in_main = threading.current_thread() is threading.main_thread()
        # (a signal ignored by whoever started the command stays ignored: a background job)
        self.previous = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)
                         if in_main and signal.getsignal(s) is not signal.SIG_IGN}
        return self

    def __exit__(self, *exc):
        for number, handler in self.previous.items():
            signal.signal(number, handler)


def run_study(study: Study, spec: StudySpec, out: Path, *, rrd: bool = True, figures: bool = True, jobs: int = 1,
              quiet: bool = False, resume: bool = False, overwrite: bool = False,
              parallel_outputs: bool = True) -> Summary | GeneralizeSummary:
    """Run a study end to end into ``out``; returns its summary (also ``out/summary.json``).

    ``out`` is locked while the study writes. ``resume``: continue the interrupted study there; else
    a new study needs ``out`` empty, or ``overwrite`` to clear it first. ``rrd``: record every trial
    (``trials.rrd``); ``figures``: draw the figures (``*.png``); a resume writes the outputs its
    study started with, whatever these say. ``jobs``: worker processes for the runs.
    ``parallel_outputs``: write the recording and figures in a helper process forked before the
    refinement (``studies.outputs.io``), so that its start-up overlaps the refinement; False writes
    them here, one after the other."""
    out = Path(out)
    if spec.study != study.name:  # (its summary would name the one and hold the numbers of the other)
        raise OptionError(f"run_study was given the {study.name!r} study with a spec of the {spec.study!r} study; "
                          f"give a StudySpec({study.name!r}, ...)")
    with OutputDirectory(out) as directory:
        saved = checkpoint.read_spec(out) if resume else None  # a clear error when there is nothing to resume
        directory.prepare(resume, overwrite, inputs=_input_files(study, spec))
        parts = study.parts(spec)
        if not parts:
            return _run_refinement(study, spec, out, rrd, figures, jobs, quiet, resume, parallel_outputs)
        if saved is not None:  # every part writes the outputs the study started with: a part begun after the resume too
            rrd, figures = saved["rrd"], saved["figures"]
        else:
            checkpoint.write_spec(out, {**checkpoint.spec_record(spec, study.options_record(spec.options)), "rrd": rrd,
                                        "figures": figures})
        summaries: list[Summary] = []
        for name, part in parts.items():
            where = out / name
            if resume and (where / "summary.json").is_file() and not (where / checkpoint.DIRECTORY).exists():
                finished = read_summary(where / "summary.json")
                assert isinstance(finished, Summary)
                _check_finished_part(where, finished, study, study.build_setup(part), rrd)
                summaries.append(finished)
                continue
            part_resume = resume and checkpoint.resumable(where)
            with OutputDirectory(where) as sub:
                sub.prepare(part_resume, overwrite=True)
                try:
                    summaries.append(_run_refinement(study, part, where, rrd, figures, jobs, quiet, part_resume, parallel_outputs))
                except StudyInterrupted as interrupted:  # resume the whole study, not one part
                    raise StudyInterrupted(interrupted.summary, interrupted.signal_number, out) from None
        combined = study.combine(out, summaries, figures)
        checkpoint.clear(out)
        return combined


def _input_files(study: Study, spec: StudySpec) -> tuple[Path, ...]:
    """The files a study reads: its scene, demonstration and URDF (None: the shipped one)."""
    demo = spec.demo_file(study.load_scene(spec.scene_path))
    return tuple(Path(path) for path in (spec.scene_path, demo, spec.urdf) if path is not None)


def _check_resume(out: Path, saved: dict, record: dict) -> None:
    """Refuse to resume when ``record`` (run.json as the same spec gives it now) differs from ``saved``."""
    missing = [key for key in (*MEANINGS, "chunks", "study_id") if key not in saved]
    if missing:
        raise ResumeError(f"cannot resume {out}: {checkpoint.spec_path(out)} lacks {missing}; it was not written by "
                          f"this version of ctxreward")
    record = json.loads(json.dumps(record))  # as run.json holds it (lists, not tuples)
    reasons = [f"{meaning} changed" for meaning in differences(saved, record)]
    if saved["update_rule"] != record["update_rule"]:
        reasons[reasons.index(f"{MEANINGS['update_rule']} changed")] = (
            f"the update rule {record['rule']!r} now means {record['update_rule']}, not {saved['update_rule']}")
    edited = [key for key in record if key not in MEANINGS and saved.get(key) != record[key]]
    if reasons or edited:
        reasons += [f"the settings differ ({', '.join(edited)})"] if edited else []
        raise ResumeError(f"cannot resume {out}: since the study started, {'; '.join(reasons)}; finish it with the inputs "
                          f"and the version of ctxreward that started it, or start again with --overwrite")


def _check_finished_part(where: Path, finished: Summary, study: Study, setup: StudySetup, rrd: bool) -> None:
    """Refuse to combine a part finished before a resume with parts made from other inputs, code or
    settings (a summary copied from another part or study, say), or one whose recording is gone."""
    changed = finished_differences(finished, study, setup)
    changed += ["its recording (trials.rrd is missing)"] if rrd and not (where / "trials.rrd").is_file() else []
    if changed:
        raise ResumeError(f"cannot resume: the finished part {where} differs from what the study would make now in "
                          f"{', '.join(changed)}; finish the study with the inputs and the code that started it, or "
                          f"start again with --overwrite")


def _run_refinement(study: Study, spec: StudySpec, out: Path, rrd: bool, figures: bool, jobs: int, quiet: bool,
                    resume: bool, parallel_outputs: bool) -> Summary:
    start = time.perf_counter()
    setup = study.build_setup(spec)
    set_up = time.perf_counter()
    record = checkpoint.spec_record(spec, study.options_record(spec.options), provenance(study, setup))
    settings = setup.settings
    chunks = max(1, min(jobs, settings.runs))
    if resume:
        saved = checkpoint.read_spec(out)
        _check_resume(out, saved, record)
        rrd = saved["rrd"]  # the recording needs the trials of every iteration, saved or not from the start
        figures = saved["figures"]
        chunks = saved["chunks"]  # the checkpoints are per chunk of runs: keep the partition, any --jobs
        run = digest(saved)
    else:
        record.update(rrd=rrd, figures=figures, chunks=chunks, study_id=uuid.uuid4().hex)
        checkpoint.write_spec(out, record)
        run = digest(record)
    sequences = np.random.SeedSequence(spec.seed).spawn(settings.runs)
    parts = np.array_split(np.arange(settings.runs), chunks)
    if resume:  # every chunk's checkpoint, before any is refined: a refusal leaves the directory as it was
        for k in range(chunks):
            if checkpoint.ChunkCheckpoint(out, k).exists():
                checkpoint.ChunkCheckpoint(out, k).check(run, recorded=rrd)
    workers = max(1, min(jobs, chunks))
    log = trial_log(study, setup, np.arange(settings.runs)) if rrd else None  # made before the output helper forks
    raise_received()  # a signal lost while the study was built (in CasADi): it stops the study before it refines
    with _Signals(workers) as signals, StudyOutputs(setup, out, rrd, log, parallel_outputs, figures) as outputs:
        if workers == 1:  # one process: the chunks one after the other (a resume with fewer --jobs than chunks)
            bar = None if quiet else tqdm(total=settings.iterations, desc=f"{spec.study} ({settings.runs} runs)", unit="it", leave=False)
            results = [run_chunk(study, spec, [sequences[i] for i in part], part, k, out, run, None if log is None else log.part(part),
                                 resume, setup=setup, stop=signals.stop, progress_bar=bar if len(parts) == 1 else None)
                       for k, part in enumerate(parts)]
            if bar is not None:
                bar.close()
        else:
            try:
                threads = max(1, thread_count() // workers)
                results = Parallel(n_jobs=workers, verbose=0 if quiet else 5)(
                    delayed(_run_chunk_in_worker)(study, spec, [sequences[i] for i in part], part, k, out, run, log is not None,
                                                  resume, threads, os.getpid())
                    for k, part in enumerate(parts)
                )
                for chunk in results:  # the trials recorded in the workers, into the study's log
                    if log is not None and chunk.log is not None:
                        log.part(chunk.runs).fill(0, chunk.log.block(0, chunk.log.filled))
            except KeyboardInterrupt:
                results = [run_chunk(study, spec, [sequences[i] for i in part], part, k, out, run,
                                     None if log is None else log.part(part), resume, advance=False, setup=setup)
                           for k, part in enumerate(parts)]
        signals.defer()  # from here a signal waits until the outputs are complete
        result, done = _merge(results)
        if log is not None:
            log.filled = done
        refined = time.perf_counter()
        outputs.write(result)
        written = time.perf_counter()
        timings = {"setup": set_up - start, "refinement": refined - set_up, "outputs": written - refined}
        summary = summarize(setup, result, written - start, done, study.summary_fields(setup), timings)
        write_summary(out, summary, figures)
        if summary.partial:
            raise StudyInterrupted(summary, signals.received or signal.SIGINT, out)
        checkpoint.clear(out)
    return summary
