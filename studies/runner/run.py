"""Run a study end to end into its output directory: :func:`run_study`, the one entry point.

The runs are split into chunks (one per job, ``studies.runner.chunks``); each chunk checkpoints its
progress every ``CHECKPOINT_EVERY`` iterations (``studies.runner.checkpoint``). SIGINT or SIGTERM stops the study
at the end of the current iteration (with ``--jobs`` > 1: at the workers' last checkpoint), writes
every output with ``"partial": true``, and raises :class:`StudyInterrupted`; ``resume=True``
continues. A study made of parts (``Study.parts``: the generalisation's via-point sets) runs each
part in its own sub-directory the same way and then combines their summaries (``Study.combine``).
"""

from __future__ import annotations

import json
import os
import signal
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from joblib import delayed
from tqdm import tqdm

from kinematics.compiled import thread_count
from studies.errors import OptionError, ResumeError
from studies.outputs.results import StudyOutputs, summarize, write_summary
from studies.outputs.trial_log import TrialBlocks
from studies.outputs.schema import GeneralizeSummary, Summary, digest, read_summary
from studies.pipeline.scene import Scene
from studies.pipeline.setup import StudySetup, StudySpec
from studies.runner import checkpoint, cluster
from studies.runner.cluster import on_cluster
from studies.runner.chunks import chunk_count, load_chunk, merge, run_chunk_in_worker, run_chunks_here, trial_layout
from studies.runner.parallel import gathered, in_parallel
from studies.runner.outdir import OutputDirectory
from studies.runner.same_study import MEANINGS, differences, finished_differences, provenance
from studies.signals import StudySignals, raise_received
from studies.study import Study

class StudyInterrupted(Exception):
    """A study stopped by a signal; its outputs are written and marked partial."""

    def __init__(self, summary: Summary, signal_number: int, out: Path):
        super().__init__(f"interrupted after {summary.iterations_done} of {summary.iterations} iterations; "
                         f"partial results in {out}; continue with --resume {out}")
        self.summary, self.signal_number = summary, signal_number


def run_study(study: Study, spec: StudySpec, out: Path, *, scene: Scene | None = None, rrd: bool = True, figures: bool = True,
              jobs: int = 1, quiet: bool = False, resume: bool = False, overwrite: bool = False,
              parallel_outputs: bool = True, scheduler: str | None = None) -> Summary | GeneralizeSummary:
    """Run a study end to end into ``out``; returns its summary (also ``out/summary.json``).

    ``scene``: the spec's scene if the caller has read it (``Study.load_scene``), else it is read
    here: once for the whole study.
    ``scheduler``: the address of a Dask scheduler whose workers refine the chunks (one chunk per
    worker thread, or more for many runs), with the numbers of a local run; ``out`` must be on a
    file system the workers share. The setup, the outputs and the recording are made here.

    ``out`` is locked while the study writes. ``resume``: continue the interrupted study there; else
    a new study needs ``out`` empty, or ``overwrite`` to clear it first. ``rrd``: record every trial
    (``trials.rrd``); ``figures``: draw the figures (``*.png``); a resume writes the outputs its
    study started with, whatever these say. ``jobs``: worker processes for the runs.
    ``parallel_outputs``: write the recording and figures in a helper process forked before the
    refinement (``studies.outputs.io``), so that its start-up overlaps the refinement; False writes
    them here, one after the other."""
    if scheduler is None:
        return _run_study(study, spec, Path(out), scene, rrd, figures, jobs, quiet, resume, overwrite, parallel_outputs, None)
    with on_cluster(scheduler, "the study", f"its checkpoints are kept: continue with --resume {out}",
                    passing=(StudyInterrupted,)) as client:
        return _run_study(study, spec, Path(out), scene, rrd, figures, cluster.threads(client), quiet, resume, overwrite,
                          parallel_outputs, client)


def _run_study(study: Study, spec: StudySpec, out: Path, scene: Scene | None, rrd: bool, figures: bool, jobs: int, quiet: bool, resume: bool,
               overwrite: bool, parallel_outputs: bool, client: Any) -> Summary | GeneralizeSummary:
    """:func:`run_study`; ``client``: a Dask cluster's (``studies.runner.cluster``), whose workers refine the chunks
    (``jobs``: its threads), or None."""
    out = Path(out)
    if spec.study != study.name:  # (its summary would name the one and hold the numbers of the other)
        raise OptionError(f"run_study was given the {study.name!r} study with a spec of the {spec.study!r} study; "
                          f"give a StudySpec({study.name!r}, ...)")
    scene = study.load_scene(spec.scene_path) if scene is None else scene
    for name in study.needed_sections(spec):  # a scene without this study's section: said before the directory's refusal
        scene.section(name)
    with OutputDirectory(out) as directory:
        saved = checkpoint.read_spec(out) if resume else None  # a clear error when there is nothing to resume
        directory.prepare(resume, overwrite, inputs=_input_files(spec, scene))
        parts = study.parts(spec, scene)
        if not parts:
            return _run_refinement(study, spec, scene, out, rrd, figures, jobs, quiet, resume, parallel_outputs, client)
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
                _check_finished_part(where, finished, study, part, scene, rrd)
                summaries.append(finished)
                continue
            part_resume = resume and checkpoint.resumable(where)
            with OutputDirectory(where) as sub:
                sub.prepare(part_resume, overwrite=True)
                try:
                    summaries.append(_run_refinement(study, part, scene, where, rrd, figures, jobs, quiet, part_resume,
                                                     parallel_outputs, client))
                except StudyInterrupted as interrupted:  # resume the whole study, not one part
                    raise StudyInterrupted(interrupted.summary, interrupted.signal_number, out) from None
        combined = study.combine(out, summaries, figures)
        checkpoint.clear(out)
        return combined


def _input_files(spec: StudySpec, scene: Scene) -> tuple[Path, ...]:
    """The files a study reads: its ``scene`` (read already), demonstration and URDF (None: the shipped one)."""
    demo = spec.demo_file(scene)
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


def _check_finished_part(where: Path, finished: Summary, study: Study, spec: StudySpec, scene: Scene, rrd: bool) -> None:
    """Refuse to combine a part finished before a resume with parts made from other inputs, code or
    settings (a summary copied from another part or study, say), or one whose recording is gone."""
    changed = finished_differences(finished, study, spec, scene)
    changed += ["its recording (trials.rrd is missing)"] if rrd and not (where / "trials.rrd").is_file() else []
    if changed:
        raise ResumeError(f"cannot resume: the finished part {where} differs from what the study would make now in "
                          f"{', '.join(changed)}; finish the study with the inputs and the code that started it, or "
                          f"start again with --overwrite")


def _runs(runs: np.ndarray) -> str:
    """'runs 0–14' of a chunk's runs, or 'run 3'."""
    return f"runs {runs[0]}–{runs[-1]}" if len(runs) > 1 else f"run {runs[0]}"


def _run_refinement(study: Study, spec: StudySpec, scene: Scene, out: Path, rrd: bool, figures: bool, jobs: int, quiet: bool,
                    resume: bool, parallel_outputs: bool, client: Any) -> Summary:
    on_dask = client is not None
    start = time.perf_counter()
    setup = study.build_setup(spec, scene)
    set_up = time.perf_counter()
    record = checkpoint.spec_record(spec, study.options_record(spec.options), provenance(study, spec, scene))
    settings = setup.settings
    chunks = chunk_count(settings.runs, jobs)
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
    raise_received()  # a signal lost while the study was built (in CasADi): it stops the study before it refines
    interrupting = max(workers, 2) if on_dask else workers  # a signal interrupts the wait for workers (on Dask, even for one)
    with StudySignals(interrupting) as signals, StudyOutputs(setup, out, rrd, parallel_outputs, figures) as outputs:
        if workers == 1 and not on_dask:  # one process: the chunks in lockstep (many runs, or a resume with fewer --jobs than chunks)
            bar = None if quiet else tqdm(total=settings.iterations, desc=f"{spec.study} ({settings.runs} runs)", unit="it", leave=False)
            results = run_chunks_here(study, setup, sequences, parts, out, run, rrd, resume, stop=signals.stop, progress_bar=bar)
            if bar is not None:
                bar.close()
        else:
            stop = cluster.StopEvent() if on_dask else None  # (local workers end with this process instead)
            try:
                # on Dask, a chunk run again (its worker lost) continues from its checkpoint: resume=True
                calls = [(study, spec, scene, [sequences[i] for i in part], part, k, out, run, rrd, resume or on_dask,
                          1 if on_dask else max(1, thread_count() // workers), None if on_dask else os.getpid(),
                          None if stop is None else stop.name) for k, part in enumerate(parts)]
                line = None if quiet else lambda done, chunk: f"{spec.study}: {done}/{chunks} chunks of runs refined ({_runs(chunk.runs)})"
                if on_dask:
                    results = gathered(cluster.results(client, run_chunk_in_worker, calls), line)
                else:
                    results = in_parallel((delayed(run_chunk_in_worker)(*call) for call in calls), workers, line)
            except KeyboardInterrupt:
                if on_dask and signals.received is None:  # no signal: the Dask client gave up the wait, its scheduler gone
                    raise ConnectionError("the wait for the workers was cancelled") from None
                if stop is not None:
                    stop.set()  # the chunks still running on the workers save their progress and end
                results = [load_chunk(study, setup, [sequences[i] for i in part], part, k, out, run, rrd) for k, part in enumerate(parts)]
        signals.defer()  # from here a signal waits until the outputs are complete
        result, done = merge(results)
        del results  # (each chunk's arrays, now in the merged result: not held twice while the outputs are written)
        trials = None if not rrd else TrialBlocks(trial_layout(study, setup), [
            (part, checkpoint.ChunkCheckpoint(out, k).blocks(done, run)) for k, part in enumerate(parts)], done)
        refined = time.perf_counter()
        outputs.write(result, trials)
        written = time.perf_counter()
        timings = {"setup": set_up - start, "refinement": refined - set_up, "outputs": written - refined}
        summary = summarize(setup, result, written - start, done, record["study_fields"], timings)
        write_summary(out, summary, figures)
        if summary.partial:
            raise StudyInterrupted(summary, signals.received or signal.SIGINT, out)
        checkpoint.clear(out)
    return summary
