"""What the recording keeps of every trial while a study runs (numpy only; ``studies.outputs.recording``
writes it to rerun): a decimated, float32 record per run and iteration.

A chunk of runs holds its trials in memory a block of iterations at a time (:class:`TrialLog`) and
writes each block to a file of its own (:func:`write_block`; the checkpoint names and stamps them),
so that a study's memory does not grow with its trials. :class:`TrialBlocks` reads the files back,
a few runs at a time, for the recording and the figures.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinematics.cache import atomic_file
from studies.pipeline.problem import Evaluation

BODY_SNAPSHOTS = 6  # backbone drawn at this many time steps per trial
REWARD_POINTS = 100  # samples of each reward curve per trial
TRACKED_POINTS = 50  # samples of each trial's tracked path (the paths are smooth: 200 steps drawn at 50)
MEAN_EVERY = 20  # the rollout of each run's sampling mean Θ̂ at every MEAN_EVERY-th iteration: one more
# evaluation per MEAN_EVERY trials (at every 10th, the midpoint study's refinement took about 10 % longer)
MEAN_DOTS = 20  # the sampling mean's path kept (and drawn) at this many steps: dotted, where the trials are lines
READ_BYTES = 8 * 2**20  # what TrialBlocks.groups reads at once, at most (unless one run's trials take more)
MAGIC = b"ctxreward trials "  # a block file's first line, before its stamp


class TrialLayout:
    """What is kept of one trial: the tracked path at :data:`TRACKED_POINTS` steps (3-D, m), the body
    at a few snapshot steps (S, P, 3) m, each candidate's reward at :data:`REWARD_POINTS` steps, the
    return, and at every :data:`MEAN_EVERY`-th iteration the tracked path (at :data:`MEAN_DOTS`
    steps) of the rollout of the mean Θ̂ the trial was sampled around (eq. 3's Θ̂ before that trial;
    zeros at the other iterations): the fields of :attr:`dtype`. ``t`` (N,) s: the study's time steps."""

    def __init__(self, t: np.ndarray, body_points: int, candidates: int, snapshots: int = BODY_SNAPSHOTS):
        N = len(t)
        self.tracked_steps = np.unique(np.linspace(0, N - 1, TRACKED_POINTS).round().astype(int))
        self.snapshot_steps = np.linspace(0, N - 1, min(snapshots, N)).round().astype(int)
        self.reward_steps = np.linspace(0, N - 1, min(REWARD_POINTS, N)).round().astype(int)
        self.reward_times = t[self.reward_steps].astype(np.float32)
        self.mean_steps = np.unique(np.linspace(0, N - 1, MEAN_DOTS).round().astype(int))
        self.dtype = np.dtype([
            ("tracked", np.float32, (len(self.tracked_steps), 3)),
            ("body", np.float32, (len(self.snapshot_steps), body_points, 3)),
            ("rewards", np.float32, (candidates, len(self.reward_steps))),
            ("returns", np.float64),
            ("mean", np.float32, (len(self.mean_steps), 3)),
        ])


class TrialLog:
    """The trials of some runs (R) since the last :meth:`take`: a record (R, iterations held) of
    :class:`TrialLayout`'s fields, at most ``capacity`` iterations; ``filled``: the iterations logged
    in all (taken or not)."""

    def __init__(self, runs: np.ndarray, layout: TrialLayout, capacity: int, filled: int = 0):
        self.runs, self.layout = np.asarray(runs), layout
        self.records = np.zeros((len(self.runs), capacity), layout.dtype)
        self.start = self.filled = filled  # the buffer holds iterations [start, filled)

    def add(self, iteration: int, trials: Evaluation, body: np.ndarray) -> None:
        """One trial of every run (an evaluation of R policies, iteration ``filled``): its tracked
        path, its ``body`` at the snapshot steps (R, snapshots, P, 3), its sampled rewards and return."""
        if iteration != self.filled:
            raise ValueError(f"a trial log takes its iterations in order: iteration {iteration} given, {self.filled} expected")
        record = self.records[:, iteration - self.start]
        record["tracked"] = trials.tracked[:, self.layout.tracked_steps]
        record["body"] = body
        record["rewards"] = trials.rewards[:, self.layout.reward_steps].transpose(0, 2, 1)
        record["returns"] = trials.returns
        self.filled = iteration + 1
        if self.filled - self.start < self.records.shape[1]:
            self.records[:, self.filled - self.start] = 0  # (a mean of the next iteration goes in a clean record)

    @staticmethod
    def wants_mean(iteration: int) -> bool:
        """Whether the rollout of the sampling mean before ``iteration``'s trial is recorded."""
        return iteration % MEAN_EVERY == 0

    def add_mean(self, iteration: int, tracked: np.ndarray) -> None:
        """The tracked path (R, N, 3) of the rollout of every run's sampling mean Θ̂ before the trial of
        ``iteration`` (iteration ``filled``, one that :meth:`wants_mean`), before :meth:`add` takes that trial."""
        if iteration != self.filled:
            raise ValueError(f"the mean before iteration {iteration}'s trial given, before {self.filled}'s expected")
        self.records[:, iteration - self.start]["mean"] = tracked[:, self.layout.mean_steps]

    @property
    def full(self) -> bool:
        return self.filled - self.start == self.records.shape[1]

    def take(self) -> tuple[int, np.ndarray]:
        """The first iteration held and the records (R, L) of the L iterations held; empties the buffer."""
        start, block = self.start, self.records[:, : self.filled - self.start].copy()
        self.start = self.filled
        self.records[:, 0] = 0
        return start, block


def write_block(path: Path, stamp: str, records: np.ndarray) -> None:
    """A block file: a line naming ``stamp``, then ``records`` as a .npy array (written atomically)."""
    with atomic_file(path) as stream:
        stream.write(MAGIC + stamp.encode() + b"\n")
        np.lib.format.write_array(stream, np.ascontiguousarray(records), allow_pickle=False)


def read_block(path: Path) -> tuple[str, np.ndarray]:
    """A block file's stamp and its records, memory-mapped (read as they are used); a ValueError for a
    file that is not a whole block."""
    with open(path, "rb") as stream:
        line = stream.readline(1000)
        if not line.startswith(MAGIC) or not line.endswith(b"\n"):
            raise ValueError("not a block of recorded trials")
        version = np.lib.format.read_magic(stream)
        header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = header(stream)
        offset = stream.tell()
    size = int(np.prod(shape)) * dtype.itemsize
    if fortran or dtype.fields is None or Path(path).stat().st_size != offset + size:
        raise ValueError(f"cut short or not a record array ({Path(path).stat().st_size} bytes, {offset + size} expected)")
    records = np.memmap(path, dtype, "r", offset, shape) if size else np.zeros(shape, dtype)
    return line[len(MAGIC):-1].decode(), records


@dataclass
class TrialBlocks:
    """The recorded trials of a study on disk: per chunk, its runs and its block files (first
    iteration, path) in order, read up to iteration ``filled``."""

    layout: TrialLayout
    chunks: list[tuple[np.ndarray, list[tuple[int, Path]]]]
    filled: int

    @property
    def runs(self) -> np.ndarray:
        return np.concatenate([runs for runs, _ in self.chunks]) if self.chunks else np.zeros(0, int)

    def _read(self, blocks: list[tuple[int, Path]], rows: slice) -> np.ndarray:
        """The records (G, filled) of some rows of a chunk's blocks."""
        parts = []
        for start, path in blocks:
            if start < self.filled:
                parts.append(np.array(read_block(path)[1][rows, : self.filled - start]))
        return np.concatenate(parts, axis=1) if parts else np.zeros((rows.stop - rows.start, 0), self.layout.dtype)

    def groups(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """Every run's records, a few runs at a time (about :data:`READ_BYTES`): (runs (G,), records (G, filled))."""
        size = max(1, READ_BYTES // max(1, self.filled * self.layout.dtype.itemsize))
        for runs, blocks in self.chunks:
            for first in range(0, len(runs), size):
                rows = slice(first, min(first + size, len(runs)))
                yield runs[rows], self._read(blocks, rows)

    def run(self, b: int) -> np.ndarray:
        """Run ``b``'s records (filled,)."""
        for runs, blocks in self.chunks:
            rows = np.flatnonzero(runs == b)
            if len(rows):
                return self._read(blocks, slice(int(rows[0]), int(rows[0]) + 1))[0]
        raise KeyError(f"run {b} is not among the recorded runs")
