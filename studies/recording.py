"""rerun recording of a study: every exploration trial of every run on an ``iteration`` timeline.

Entity layout (trials are logged under fixed per-run paths, never one entity per trial):

    scene/viapoints, scene/obstacle            static: the scaled scene (3-D)
    demo/tracked                               static: the scaled demonstration (3-D)
    profile/<candidate>                        static: learned reward profile μ̂^r(t) (2-D: x = t [s], y = −r)
    policy/initial, policy/final               static: Ω^q 1-σ ellipses in every (t, q_k) plane and q(t) (2-D)
    runs/<b>/tracked   iteration               tracked-point trajectory of the trial (3-D)
    runs/<b>/body      iteration               backbone at a few time steps of the trial (3-D)
    runs/<b>/rewards   iteration               reward values r_j(t) of the trial (2-D: x = t, y = −r)
    runs/<b>/return    iteration               the trial's return R (eq. 3)
    motion/initial, motion/best   step         the body and tracked point at every time step of the
                                               transferred policy and of the best refined one

Trials are collected in a :class:`TrialLog` (decimated, float32) while a study runs, and sent with
``send_columns``: one call per entity and run.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from policy import GMM

BODY_SNAPSHOTS = 6  # backbone drawn at this many time steps per trial
REWARD_POINTS = 100  # samples of each reward curve per trial


def _ellipse(mean: np.ndarray, covariance: np.ndarray, points: int = 40) -> np.ndarray:
    angle = np.linspace(0.0, 2 * np.pi, points)
    values, vectors = np.linalg.eigh(covariance)
    circle = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return mean + circle @ (vectors * np.sqrt(np.maximum(values, 0))).T


def gmm_ellipses(gmm: GMM) -> list[np.ndarray]:
    """1-σ ellipses of every component in every (x, output_k) plane, as (40, 2) strips (y = −q)."""
    strips = []
    for mean, cov in zip(gmm.means, gmm.covariances):
        for k in range(gmm.n_inputs, gmm.n_dims):
            index = [0, k]
            strips.append(_ellipse(mean[index], cov[np.ix_(index, index)]) * [1, -1])
    return strips


class TrialLog:
    """What the recording keeps of every trial of some runs: arrays (runs, iterations, ...).

    tracked (R, I, N, 3); body (R, I, BODY_SNAPSHOTS, P, 3) at a few time steps; rewards
    (R, I, P_candidates, REWARD_POINTS) sampled along t; returns (R, I).
    """

    def __init__(self, runs: np.ndarray, iterations: int, t: np.ndarray, body_points: int, candidates: int,
                 snapshots: int = BODY_SNAPSHOTS):
        N = len(t)
        self.runs = np.asarray(runs)
        self.snapshot_steps = np.linspace(0, N - 1, min(snapshots, N)).round().astype(int)
        self.reward_steps = np.linspace(0, N - 1, min(REWARD_POINTS, N)).round().astype(int)
        self.reward_times = t[self.reward_steps].astype(np.float32)
        R = len(self.runs)
        self.tracked = np.zeros((R, iterations, N, 3), np.float32)
        self.body = np.zeros((R, iterations, len(self.snapshot_steps), body_points, 3), np.float32)
        self.rewards = np.zeros((R, iterations, candidates, len(self.reward_steps)), np.float32)
        self.returns = np.zeros((R, iterations))
        self.filled = 0

    def add(self, iteration: int, tracked: np.ndarray, body: np.ndarray, rewards: np.ndarray, returns: np.ndarray) -> None:
        """One trial of every run: tracked (R, N, 3), body (R, N, P, 3), rewards (R, N, P_c), returns (R,)."""
        self.tracked[:, iteration] = tracked
        self.body[:, iteration] = body[:, self.snapshot_steps]
        self.rewards[:, iteration] = rewards[:, self.reward_steps].transpose(0, 2, 1)
        self.returns[:, iteration] = returns
        self.filled = iteration + 1

    ARRAYS = ("tracked", "body", "rewards", "returns")

    def block(self, start: int, stop: int) -> dict[str, np.ndarray]:
        """The trials of iterations [start, stop) of every run, for a checkpoint."""
        return {name: getattr(self, name)[:, start:stop] for name in self.ARRAYS}

    def fill(self, start: int, block: dict[str, np.ndarray]) -> None:
        """Put back a :meth:`block` saved earlier."""
        stop = start + block["returns"].shape[1]
        for name in self.ARRAYS:
            getattr(self, name)[:, start:stop] = block[name]
        self.filled = max(self.filled, stop)

    @staticmethod
    def merge(logs: list["TrialLog"]) -> "TrialLog":
        """One log of the runs of several (same shapes but the run axis)."""
        merged = logs[0]
        for name in ("runs", "tracked", "body", "rewards", "returns"):
            setattr(merged, name, np.concatenate([getattr(log, name) for log in logs]))
        merged.filled = min(log.filled for log in logs)
        return merged


class StudyRecording:
    """A ``trials.rrd`` file for one study, closed with its footer by :meth:`close` or ``with``."""

    def __init__(self, path: Path, study: str, seed: int, t: np.ndarray):
        self.path = Path(path)
        self.t = t
        # Written beside the target and renamed on close: an interrupted write never leaves a broken trials.rrd.
        self._writing = self.path.with_name(f".{self.path.name}.partial")
        self.stream = rr.RecordingStream("ctxreward", recording_id=f"{study}-seed{seed}")
        self.stream.save(str(self._writing), default_blueprint=self.blueprint())

    @staticmethod
    def blueprint() -> rrb.Blueprint:
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Vertical(
                    rrb.Spatial3DView(name="trials (iteration timeline)", origin="/",
                                      contents=["scene/**", "demo/**", "runs/*/tracked", "runs/*/body"]),
                    rrb.Spatial3DView(name="motion (step timeline)", origin="/", contents=["scene/**", "motion/**"]),
                    row_shares=[3, 2],
                ),
                rrb.Vertical(
                    rrb.Spatial2DView(name="rewards (x = t [s], y = −r)", origin="/", contents=["profile/**", "runs/*/rewards"]),
                    rrb.TimeSeriesView(name="return", origin="/runs", contents=["/runs/*/return"]),
                    rrb.Spatial2DView(name="policy Ω^q (x = t, y = −q)", origin="/policy"),
                ),
                column_shares=[3, 2],
            ),
            collapse_panels=True,
        )

    def log_static(self, viapoints: np.ndarray, viapoint_names: list[str], obstacles: list[tuple[np.ndarray, float]],
                   demo: np.ndarray, profile: np.ndarray, names: list[str], initial_gmm: GMM, initial_q: np.ndarray) -> None:
        s = self.stream
        s.log("scene/viapoints", rr.Points3D(viapoints, radii=0.003, colors=[200, 30, 30], labels=viapoint_names), static=True)
        if obstacles:
            s.log("scene/obstacle", rr.Ellipsoids3D(centers=[c for c, _ in obstacles], half_sizes=[[r] * 3 for _, r in obstacles],
                                                    colors=[128, 128, 128], fill_mode="solid"), static=True)
        s.log("demo/tracked", rr.LineStrips3D([demo], colors=[40, 90, 220], radii=0.001), static=True)
        for j, name in enumerate(names):
            s.log(f"profile/{name}", rr.LineStrips2D([np.column_stack([self.t, -profile[:, j]])], colors=[30, 160, 60]), static=True)
        self.log_policy("initial", initial_gmm, initial_q, [40, 160, 60])

    def log_policy(self, label: str, gmm: GMM, q: np.ndarray, color) -> None:
        curves = [np.column_stack([self.t, -q[:, k]]) for k in range(q.shape[1])]
        self.stream.log(f"policy/{label}", rr.LineStrips2D(gmm_ellipses(gmm) + curves, colors=color), static=True)

    def log_motion(self, label: str, body: np.ndarray, tracked: np.ndarray) -> None:
        """The body (N, P, 3) and tracked point (N, 3) of one rollout at every step (``step`` timeline)."""
        steps = [rr.TimeColumn("step", sequence=np.arange(len(body)))]
        self.stream.send_columns(f"motion/{label}/body", indexes=steps,
                                 columns=rr.LineStrips3D.columns(strips=list(body.astype(np.float32))))
        self.stream.send_columns(f"motion/{label}/point", indexes=steps,
                                 columns=rr.Points3D.columns(positions=tracked.astype(np.float32)))

    def log_trials(self, log: "TrialLog") -> None:
        """Send every trial of ``log`` (one ``send_columns`` call per entity and run)."""
        s = self.stream
        for i, b in enumerate(log.runs):
            count = log.filled
            if count == 0:
                continue
            index = [rr.TimeColumn("iteration", sequence=np.arange(count))]
            path = f"runs/{int(b):02d}"
            s.send_columns(f"{path}/tracked", indexes=index, columns=rr.LineStrips3D.columns(strips=list(log.tracked[i, :count])))
            snapshots = log.body.shape[2]
            s.send_columns(f"{path}/body", indexes=index, columns=rr.LineStrips3D.columns(
                strips=list(log.body[i, :count].reshape(count * snapshots, -1, 3))).partition(np.full(count, snapshots)))
            candidates = log.rewards.shape[2]
            reward_strips = np.stack([np.broadcast_to(log.reward_times, log.rewards[i, :count].shape), -log.rewards[i, :count]], axis=-1)
            s.send_columns(f"{path}/rewards", indexes=index, columns=rr.LineStrips2D.columns(
                strips=list(reward_strips.reshape(count * candidates, -1, 2))).partition(np.full(count, candidates)))
            s.send_columns(f"{path}/return", indexes=index, columns=rr.Scalars.columns(scalars=log.returns[i, :count]))

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()
        os.replace(self._writing, self.path)

    def __enter__(self) -> "StudyRecording":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def count_trials(path: Path) -> dict[str, int]:
    """Rows logged on the ``iteration`` timeline per ``runs/<b>/return`` entity of an rrd file."""
    counts: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.endswith("/return") and "iteration" in chunk.timeline_names:
            counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts
