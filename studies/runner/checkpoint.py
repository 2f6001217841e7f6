"""Checkpoints of a running study, so that an interrupted study loses nothing it has finished.

``OUT/.checkpoint/`` holds ``run.json`` (the study's spec, the hashes of its inputs, the package
version and a fingerprint of its source, a random ``study_id``, and the ``digest`` of all of it)
and, per chunk of runs, ``chunk_<k>.pkl`` (the refinement's
:class:`~studies.pipeline.refinement.Progress`: search state with generator states, returns, with
the digest of the run.json it belongs to) and ``chunk_<k>.trials_<start>.npy`` blocks of recorded
trials (``studies.outputs.trial_log``), from which the recording is written. Every file is written
atomically. ``ctxreward study … --resume OUT`` continues from them and ends with exactly the numbers of an uninterrupted run; a finished study removes them. A resume
refuses an edited run.json, a checkpoint that names another, a block of recorded trials missing,
and a change of the inputs or of the code since the study started.
"""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

from typing import Any


from kinematics.cache import atomic_write
from kinematics.errors import why_not_a_file
from studies.errors import ResumeError
from studies.runner.outdir import CHECKPOINT as DIRECTORY
from studies.outputs.schema import digest, read_json, with_digest
from studies.outputs.trial_log import TrialLog, read_block, write_block
from studies.pipeline.refinement import Progress
from studies.pipeline.settings import ITERATIONS, REWARD_COMPONENTS, RUNS, SEED
from studies.pipeline.setup import StudySpec

DAMAGED = (pickle.UnpicklingError, EOFError, TypeError, ValueError, KeyError, OSError, AttributeError,
           RecursionError)  # what a damaged file raises


class ChunkCheckpoint:
    """Checkpoint files of one chunk (a subset of the runs) of a study in ``out``."""

    def __init__(self, out: Path, chunk: int):
        self.directory = Path(out) / DIRECTORY
        self.chunk = chunk
        self.state_path = self.directory / f"chunk_{chunk}.pkl"

    def exists(self) -> bool:
        return self.state_path.is_file()

    def save(self, progress: Progress, log: TrialLog | None, run: str) -> None:
        """Write the trials ``log`` holds (a block, taken from it) and then the state, which names
        ``run``, the digest of the study's run.json (:func:`studies.outputs.schema.digest`); each block is stamped
        with the study, the chunk and its first iteration, so that no other block passes for it."""
        if log is not None:
            self.save_trials(log, run)
        self.directory.mkdir(parents=True, exist_ok=True)
        atomic_write(self.state_path, pickle.dumps({"run": run, "progress": progress}))

    def save_trials(self, log: TrialLog, run: str) -> None:
        """Write the block of trials ``log`` holds, if any (taken from it)."""
        if log.filled > log.start:
            self.directory.mkdir(parents=True, exist_ok=True)
            start, records = log.take()
            write_block(self.directory / f"chunk_{self.chunk}.trials_{start:06d}.npy", self._stamp(run, start), records)

    def _saved(self) -> dict:
        """The state file: {"run": the digest of its run.json, "progress": Progress}; raises one of
        :data:`DAMAGED` for a file that is not one."""
        saved = pickle.loads(self.state_path.read_bytes())
        if not isinstance(saved, dict) or not isinstance(saved.get("progress"), Progress):
            raise TypeError(f"holds a {type(saved).__name__}, not a checkpoint")
        return saved

    def _stamp(self, run: str, start: int) -> str:
        return f"{run}:chunk {self.chunk}:from {start}"

    def _damaged(self, error: Exception) -> ResumeError:
        return ResumeError(f"cannot resume: the checkpoint {self.state_path} (or its recorded trials) is damaged "
                           f"({type(error).__name__}: {error}); start again with --overwrite")

    def check(self, run: str, recorded: bool) -> None:
        """Raise :class:`ResumeError` unless this checkpoint is whole, was saved for the run.json of
        digest ``run``, and (``recorded``) holds the recorded trials of every iteration it saved: a
        resume checks every chunk so before it refines any."""
        progress = self._progress(run)
        if recorded:
            self.blocks(progress.iteration, run)

    def load(self, run: str, recorded: bool) -> Progress:
        """The saved progress of the study whose run.json has the digest ``run`` (:meth:`check`ed)."""
        self.check(run, recorded)
        return self._progress(run)

    def _progress(self, run: str) -> Progress:
        try:
            saved = self._saved()
        except DAMAGED as error:
            raise self._damaged(error) from None
        if saved.get("run") != run:
            raise ResumeError(f"cannot resume: the checkpoint {self.state_path} belongs to another study than "
                              f"{self.directory / 'run.json'} describes (run.json was changed, or another study wrote "
                              f"it); start again with --overwrite")
        return saved["progress"]

    def blocks(self, iterations: int, run: str) -> list[tuple[int, Path]]:
        """The saved blocks of trials, (first iteration, file) in order, that cover iterations
        [0, iterations) one after the other; a gap is refused (the recording would lack those trials),
        and so is a block stamped for another study, chunk or place (a file copied over another)."""
        found = sorted((int(path.stem.rsplit("_", 1)[1]), path) for path in self.directory.glob(f"chunk_{self.chunk}.trials_*.npy"))
        blocks, covered = [], 0  # the blocks so far hold iterations [0, covered)
        for start, path in found:
            if start < covered:  # a block of a pass cut short, whose trials a later block holds (the same numbers)
                continue
            if start > covered or start >= iterations:  # (a block from `iterations` on was written before
                break                                    # a state that was not saved: it is done again)
            try:
                stamp, records = read_block(path)
                length = records.shape[1]
            except DAMAGED as error:
                raise self._damaged(error) from None
            if stamp != self._stamp(run, start):
                raise ResumeError(f"cannot resume: the recorded trials {path} are not those of this study's chunk "
                                  f"{self.chunk} from iteration {start} (copied from elsewhere?); start again with --overwrite")
            covered = start + length
            blocks.append((start, path))
        if covered < iterations:
            gap_end = min([start for start, _ in found if start > covered] + [iterations])
            raise ResumeError(f"cannot resume: the recorded trials of iterations {covered}..{gap_end - 1} are missing "
                              f"from {self.directory} (chunk {self.chunk}), so its recording would lack them; start "
                              f"again with --overwrite")
        return blocks


def spec_record(spec: StudySpec, options: dict[str, Any], provenance: dict[str, Any] | None = None) -> dict[str, Any]:
    """run.json: what is needed to resume: the spec, with the study's own ``options`` as JSON
    values, and its ``provenance`` (``studies.runner.same_study``: the settled runs, iterations and
    rule, the input hashes, the code) that a resume checks."""
    def resolved(path: Path | None) -> str | None:
        return None if path is None else str(Path(path).resolve())

    record = {"study": spec.study, "scene": resolved(spec.scene_path), "demo": resolved(spec.demo_path), "seed": spec.seed,
              "runs": spec.runs, "iterations": spec.iterations, "reward_components": spec.reward_components,
              "urdf": resolved(spec.urdf), "tool_frame": spec.tool_frame, "rule": spec.rule_label, "options": options}
    if provenance is not None:
        record.update(provenance, rule=provenance["update_rule"]["label"])
    return record


def write_spec(out: Path, record: dict) -> None:
    """run.json, with the record's digest (which every checkpoint names): an edit of the file is refused even before
    any checkpoint names it."""
    directory = Path(out) / DIRECTORY
    directory.mkdir(parents=True, exist_ok=True)
    atomic_write(directory / "run.json", with_digest(record).encode())


def spec_path(out: Path) -> Path:
    return Path(out) / DIRECTORY / "run.json"


def resumable(out: Path) -> bool:
    """Whether ``out`` holds an interrupted study that ``--resume`` can continue."""
    return why_not_a_file(spec_path(out)) is None


def read_spec(out: Path) -> dict:
    path = spec_path(out)
    why = why_not_a_file(path)
    if why is not None and why.startswith("cannot be read"):
        raise ResumeError(f"cannot resume {str(out)[:100]}: {path.name} {why}")
    if why is not None:
        raise ResumeError(f"nothing to resume in {out}: no {DIRECTORY}/run.json (the study finished, or never started there)")
    try:
        record = read_json(path.read_text())
    except (ValueError, RecursionError) as error:  # not JSON, not UTF-8, an integer of 5000 digits, nested too deep, a NaN
        raise ResumeError(f"cannot resume {out}: {path} is not valid JSON ({type(error).__name__}: {str(error)[:200]})") from None
    missing = [key for key in RECORD_KEYS if not isinstance(record, dict) or key not in record]
    if missing:
        raise ResumeError(f"cannot resume {out}: {path} lacks {missing}; it was not written by this version of ctxreward")
    if record["digest"] != digest(record):
        raise ResumeError(f"cannot resume {out}: {path} was edited after the study wrote it (its digest does not match); "
                          f"a study resumes only with the settings it started with: start again with --overwrite")
    problems = [f"{key} {record[key]!r}" for key, valid in RECORD_TYPES.items() if key in record and not valid(record[key])]
    if problems:
        raise ResumeError(f"cannot resume {out}: {path} holds values no study writes: {', '.join(problems)}; start again with --overwrite")
    return record


def _count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


RECORD_TYPES = {  # what a study writes in run.json, key by key
    "study": lambda v: isinstance(v, str), "scene": lambda v: isinstance(v, str), "demo": lambda v: v is None or isinstance(v, str),
    "seed": SEED.accepts, "runs": lambda v: v is None or RUNS.accepts(v), "iterations": lambda v: v is None or ITERATIONS.accepts(v),
    "reward_components": lambda v: v is None or REWARD_COMPONENTS.accepts(v),
    "urdf": lambda v: v is None or isinstance(v, str), "tool_frame": lambda v: isinstance(v, str),
    "rule": lambda v: v is None or isinstance(v, str), "options": lambda v: isinstance(v, dict),
    "rrd": lambda v: isinstance(v, bool), "figures": lambda v: isinstance(v, bool), "chunks": _count,
    "study_id": lambda v: isinstance(v, str),
}


RECORD_KEYS = (*(key for key in RECORD_TYPES if key not in ("chunks", "study_id")), "digest")  # (a study of parts writes
# no chunks and no study id at its top: its parts do)


def spec_from_record(record: dict, options: Any) -> StudySpec:
    """The StudySpec of a run.json, with the study's options already read back."""
    return StudySpec(record["study"], record["scene"], record["demo"], record["seed"], record["runs"], record["iterations"],
                     record["reward_components"], record["urdf"], record["tool_frame"], options, record["rule"])  # (paths: made Path by the spec)


def clear(out: Path) -> None:
    """Remove the checkpoint, run.json first: a removal cut short leaves nothing that looks resumable."""
    spec_path(out).unlink(missing_ok=True)
    shutil.rmtree(Path(out) / DIRECTORY, ignore_errors=True)
