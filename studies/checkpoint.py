"""Checkpoints of a running study, so that an interrupted study loses nothing it has finished.

``OUT/.checkpoint/`` holds ``run.json`` (the study's spec and the hashes of its inputs) and, per
chunk of runs, ``chunk_<k>.pkl`` (the refinement's :class:`~studies.refinement.Progress`: search
state with generator states, returns) and ``chunk_<k>.trials_<start>.npz`` blocks of recorded
trials. Every file is written atomically. ``ctxreward study … --resume OUT`` continues from them
and ends with exactly the numbers of an uninterrupted run; a finished study removes them.
"""

from __future__ import annotations

import io
import json
import pickle
import shutil
from pathlib import Path

import numpy as np

from studies.recording import TrialLog
from studies.refinement import Progress
from studies.results import atomic_write

DIRECTORY = ".checkpoint"


class ChunkCheckpoint:
    """Checkpoint files of one chunk (a subset of the runs) of a study in ``out``."""

    def __init__(self, out: Path, chunk: int):
        self.directory = Path(out) / DIRECTORY
        self.chunk = chunk
        self.state_path = self.directory / f"chunk_{chunk}.pkl"

    def exists(self) -> bool:
        return self.state_path.is_file()

    def save(self, progress: Progress, log: TrialLog | None, since: int) -> None:
        """Write the trials of iterations [since, progress.iteration) and then the state."""
        self.directory.mkdir(parents=True, exist_ok=True)
        if log is not None and progress.iteration > since:
            buffer = io.BytesIO()
            np.savez(buffer, **log.block(since, progress.iteration))
            atomic_write(self.directory / f"chunk_{self.chunk}.trials_{since:06d}.npz", buffer.getvalue())
        atomic_write(self.state_path, pickle.dumps(progress))

    def load(self, log: TrialLog | None) -> Progress:
        """The saved progress; fills ``log`` with every saved block of trials it covers."""
        progress = pickle.loads(self.state_path.read_bytes())
        if log is not None:
            for path in sorted(self.directory.glob(f"chunk_{self.chunk}.trials_*.npz")):
                start = int(path.stem.rsplit("_", 1)[1])
                if start < progress.iteration:
                    with np.load(path) as block:
                        log.fill(start, {name: block[name] for name in TrialLog.ARRAYS})
        return progress


def spec_record(spec, setup=None) -> dict:
    """run.json: what is needed to resume (and, with the study's ``setup``, the settled runs and
    iterations and the input hashes that a resume checks)."""
    lock = spec.lock
    record = {
        "study": spec.study,
        "scene": str(Path(spec.scene_path).resolve()),
        "demo": None if spec.demo_path is None else str(Path(spec.demo_path).resolve()),
        "seed": spec.seed,
        "runs": spec.runs if setup is None else setup.settings.runs,
        "iterations": spec.iterations if setup is None else setup.settings.iterations,
        "viapoints": None if spec.viapoints is None else [list(p) for p in spec.viapoints],
        "point": spec.point,
        "lock": lock if (lock is None or isinstance(lock, str)) else f"{lock.__module__}:{lock.__qualname__}",
        "reward_components": spec.reward_components,
        "urdf": None if spec.urdf is None else str(Path(spec.urdf).resolve()),
        "tool_frame": spec.tool_frame,
    }
    if setup is not None:
        record.update(scene_sha256=setup.scene.sha256, demo_sha256=setup.demo_sha256)
    return record


def write_spec(out: Path, record: dict) -> None:
    directory = Path(out) / DIRECTORY
    directory.mkdir(parents=True, exist_ok=True)
    atomic_write(directory / "run.json", json.dumps(record, indent=2).encode())


def read_spec(out: Path) -> dict:
    path = Path(out) / DIRECTORY / "run.json"
    if not path.is_file():
        raise FileNotFoundError(f"nothing to resume in {out}: no {DIRECTORY}/run.json (the study finished, or never started there)")
    return json.loads(path.read_text())


def spec_from_record(record: dict):
    """The StudySpec of a run.json (a lock given as 'module:function' is imported)."""
    import importlib

    from studies.spec import StudySpec

    lock = record["lock"]
    if isinstance(lock, str) and ":" in lock:
        module, name = lock.split(":")
        try:
            lock = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError):
            raise ValueError(f"cannot resume: the study's lock {lock!r} is not an importable module-level function") from None
    return StudySpec(
        record["study"], Path(record["scene"]), None if record["demo"] is None else Path(record["demo"]), record["seed"],
        record["runs"], record["iterations"],
        None if record["viapoints"] is None else tuple(tuple(p) for p in record["viapoints"]), record["point"], lock,
        record.get("reward_components"), None if record.get("urdf") is None else Path(record["urdf"]),
        record.get("tool_frame", "tool"),
    )


def clear(out: Path) -> None:
    shutil.rmtree(Path(out) / DIRECTORY, ignore_errors=True)
