"""What the recording keeps of every trial while a study runs (numpy only; ``studies.outputs.recording``
writes it to rerun): decimated, float32 arrays per run and iteration, saved in checkpoints."""

from __future__ import annotations

import copy
import mmap

import numpy as np

from studies.pipeline.problem import Evaluation

BODY_SNAPSHOTS = 6  # backbone drawn at this many time steps per trial
REWARD_POINTS = 100  # samples of each reward curve per trial
MEAN_EVERY = 20  # the rollout of each run's sampling mean Θ̂ at every MEAN_EVERY-th iteration: one more
# evaluation per MEAN_EVERY trials (at every 10th, the midpoint study's refinement took about 10 % longer)


class TrialLog:
    """What the recording keeps of every trial of some runs: arrays (runs, iterations, ...).

    tracked (R, I, N, 3); body (R, I, BODY_SNAPSHOTS, P, 3) at a few time steps; rewards
    (R, I, P_candidates, REWARD_POINTS) sampled along t; returns (R, I); mean_tracked (R, I_mean, N, 3):
    the tracked path of the rollout of the mean Θ̂ that iteration ``mean_iterations[k]``'s trial was
    sampled around (eq. 3's Θ̂ before that trial), at every :data:`MEAN_EVERY`-th iteration.

    The arrays live in shared memory: a process forked after this log was made (the output helper,
    ``studies.outputs.io.Helpers``) reads what this one fills, without a copy being sent.
    """

    def __init__(self, runs: np.ndarray, iterations: int, t: np.ndarray, body_points: int, candidates: int,
                 snapshots: int = BODY_SNAPSHOTS):
        N = len(t)
        self.runs = np.asarray(runs)
        self.snapshot_steps = np.linspace(0, N - 1, min(snapshots, N)).round().astype(int)
        self.reward_steps = np.linspace(0, N - 1, min(REWARD_POINTS, N)).round().astype(int)
        self.reward_times = t[self.reward_steps].astype(np.float32)
        R = len(self.runs)
        self.tracked = _shared_zeros((R, iterations, N, 3), np.float32)
        self.body = _shared_zeros((R, iterations, len(self.snapshot_steps), body_points, 3), np.float32)
        self.rewards = _shared_zeros((R, iterations, candidates, len(self.reward_steps)), np.float32)
        self.returns = _shared_zeros((R, iterations), np.float64)
        self.mean_iterations = np.arange(0, iterations, MEAN_EVERY)
        self.mean_tracked = _shared_zeros((R, len(self.mean_iterations), N, 3), np.float32)
        self.filled = 0

    def add(self, iteration: int, trials: Evaluation, body: np.ndarray) -> None:
        """One trial of every run (an evaluation of R policies): its tracked path, its ``body`` at the
        snapshot steps (R, snapshots, P, 3), its sampled rewards and its return."""
        self.tracked[:, iteration] = trials.tracked
        self.body[:, iteration] = body
        self.rewards[:, iteration] = trials.rewards[:, self.reward_steps].transpose(0, 2, 1)
        self.returns[:, iteration] = trials.returns
        self.filled = iteration + 1

    @staticmethod
    def wants_mean(iteration: int) -> bool:
        """Whether the rollout of the sampling mean before ``iteration``'s trial is recorded."""
        return iteration % MEAN_EVERY == 0

    def add_mean(self, iteration: int, tracked: np.ndarray) -> None:
        """The tracked path (R, N, 3) of the rollout of every run's sampling mean Θ̂ before the trial of
        ``iteration`` (one that :meth:`wants_mean`)."""
        self.mean_tracked[:, iteration // MEAN_EVERY] = tracked

    ARRAYS = ("tracked", "body", "rewards", "returns", "mean_tracked")

    @staticmethod
    def _rows(name: str, start: int, stop: int) -> slice:
        """The rows of array ``name`` that hold iterations [start, stop)."""
        if name == "mean_tracked":  # the multiples of MEAN_EVERY in [start, stop)
            return slice(-(-start // MEAN_EVERY), -(-stop // MEAN_EVERY))
        return slice(start, stop)

    def block(self, start: int, stop: int) -> dict[str, np.ndarray]:
        """The trials of iterations [start, stop) of every run, for a checkpoint."""
        return {name: getattr(self, name)[:, self._rows(name, start, stop)] for name in self.ARRAYS}

    def fill(self, start: int, block: dict[str, np.ndarray]) -> None:
        """Put back a :meth:`block` saved earlier."""
        stop = start + block["returns"].shape[1]
        for name in self.ARRAYS:
            getattr(self, name)[:, self._rows(name, start, stop)] = block[name]
        self.filled = max(self.filled, stop)

    def part(self, runs: np.ndarray) -> "TrialLog":
        """The log of some of this log's runs (a contiguous range of them), sharing its arrays."""
        rows = np.flatnonzero(np.isin(self.runs, runs))
        start, stop = int(rows[0]), int(rows[-1]) + 1
        if stop - start != len(runs):
            raise ValueError(f"a part of a trial log is a contiguous range of its runs, got {list(runs)}")
        part = copy.copy(self)
        part.runs = self.runs[start:stop]
        for name in self.ARRAYS:
            setattr(part, name, getattr(self, name)[start:stop])
        return part


def _shared_zeros(shape: tuple[int, ...], dtype: type) -> np.ndarray:
    """A zero array in anonymous shared memory (seen by processes forked after it was made)."""
    size = int(np.prod(shape)) * np.dtype(dtype).itemsize
    return np.frombuffer(mmap.mmap(-1, max(size, 1)), dtype=dtype, count=int(np.prod(shape))).reshape(shape)
