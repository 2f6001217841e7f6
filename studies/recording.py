"""rerun recording of a study: every exploration trial of every run on an ``iteration`` timeline.

Entity layout (every view of the default blueprint selects its entities by an exact path or a
trailing ``/**``, the only forms rerun 0.41 matches; trials are logged under fixed per-run paths,
never one entity per trial):

    scene/viapoints/relevant, .../irrelevant   static: the scaled via-points, labelled, two colours
    scene/obstacle                             static: the obstacle (3-D)
    scene/locked_tip                           static, tip-locked studies: the locked tip pose (axes)
    demo/tracked                               static: the scaled demonstration (3-D)
    trials/tracked/<b>     iteration           tracked-point path of run b's trial (3-D)
    trials/body/<b>        iteration           its backbone at a few time steps (3-D)
    trials/return/<b>      iteration           the trial's return R (eq. 3)
    trials/return_mean     iteration           the mean over runs of the trials' returns
    trials/terms/viapoints/<c>, .../obstacle/<c>   iteration   mean over runs of candidate c's share
                                               of R, Σ_t μ̂_tc r_tc
    motion/initial/..., motion/best/...  step  the body (with its module ends as discs) and tracked
                                               point at every time step of the transferred policy
                                               and of the best refined one
    series/profile/<c>, series/<motion>/rewards/<c>, series/<motion>/q/<k>   step
                                               reward profile μ̂^r(t), rewards r(t) and configuration
                                               q(t) of the initial and best motions, plotted against t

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

from studies.problem import Evaluation


BODY_SNAPSHOTS = 6  # backbone drawn at this many time steps per trial
REWARD_POINTS = 100  # samples of each reward curve per trial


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

    def add(self, iteration: int, trials: Evaluation) -> None:
        """One trial of every run (an evaluation of R policies): its tracked path, its body at the
        snapshot steps, its sampled rewards and its return."""
        self.tracked[:, iteration] = trials.tracked
        self.body[:, iteration] = trials.body_at(self.snapshot_steps)
        self.rewards[:, iteration] = trials.rewards[:, self.reward_steps].transpose(0, 2, 1)
        self.returns[:, iteration] = trials.returns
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


RELEVANT_COLOR, IRRELEVANT_COLOR = [220, 40, 40], [150, 150, 150]
INITIAL_COLOR, BEST_COLOR, DEMO_COLOR = [240, 150, 30], [30, 170, 80], [40, 90, 220]


class StudyRecording:
    """A ``trials.rrd`` file for one study, closed with its footer by :meth:`close` or ``with``."""

    def __init__(self, path: Path, study: str, seed: int, t: np.ndarray):
        self.path = Path(path)
        self.t = t
        # Written beside the target and renamed on close: an interrupted write never leaves a broken trials.rrd.
        self._writing = self.path.with_name(f".{self.path.name}.partial")
        self.stream = rr.RecordingStream("ctxreward", recording_id=f"{study}-seed{seed}")
        self.stream.save(str(self._writing), default_blueprint=self.blueprint())
        self._steps = [rr.TimeColumn("step", sequence=np.arange(len(t)))]

    @staticmethod
    def blueprint() -> rrb.Blueprint:
        scene = ["scene/**", "demo/**"]
        hidden = rrb.PlotLegend(visible=False)
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Vertical(
                    rrb.Spatial3DView(name="trials (iteration timeline)", origin="/",
                                      contents=scene + ["trials/tracked/**", "trials/body/**"]),
                    rrb.Spatial3DView(name="initial and best motion (step timeline)", origin="/", contents=scene + ["motion/**"]),
                    row_shares=[3, 2],
                ),
                rrb.Vertical(
                    rrb.TimeSeriesView(name="return of every run's trials (iteration)", origin="/trials/return", plot_legend=hidden),
                    rrb.TimeSeriesView(name="mean return and the obstacle term (iteration)", origin="/",
                                       contents=["trials/return_mean", "trials/terms/obstacle/**"]),
                    rrb.TimeSeriesView(name="via-point terms of the return (iteration)", origin="/trials/terms/viapoints"),
                    rrb.TimeSeriesView(name="profile and rewards r(t) (step = time)", origin="/series",
                                       contents=["series/profile/**", "series/initial/rewards/**", "series/best/rewards/**"]),
                    rrb.TimeSeriesView(name="q(t), initial and best (step = time)", origin="/series",
                                       contents=["series/initial/q/**", "series/best/q/**"], plot_legend=hidden),
                ),
                column_shares=[3, 2],
            ),
            rrb.TimePanel(timeline="iteration", state="collapsed"),  # opens on the last iteration's trials
            rrb.BlueprintPanel(state="hidden"),
            rrb.SelectionPanel(state="hidden"),
        )

    def log_scene(self, viapoints: np.ndarray, names: list[str], relevant: list[bool], obstacles: list[tuple[np.ndarray, float]],
                  demo: np.ndarray, locked_tip: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Static scene: via-points (V, 3) by relevance, obstacles, the demonstration (N, 3), the locked tip (position, axis)."""
        s = self.stream
        for kind, keep, color in (("relevant", True, RELEVANT_COLOR), ("irrelevant", False, IRRELEVANT_COLOR)):
            chosen = [i for i, r in enumerate(relevant) if r == keep]
            if chosen:
                s.log(f"scene/viapoints/{kind}", rr.Points3D(viapoints[chosen], radii=0.003, colors=color,
                                                              labels=[f"{names[i]} ({kind})" for i in chosen]), static=True)
        if obstacles:
            s.log("scene/obstacle", rr.Ellipsoids3D(centers=[c for c, _ in obstacles], half_sizes=[[r] * 3 for _, r in obstacles],
                                                    colors=[128, 128, 128, 160], fill_mode="solid"), static=True)
        s.log("demo/tracked", rr.LineStrips3D([demo], colors=DEMO_COLOR, radii=0.001, labels=["demonstration"]), static=True)
        if locked_tip is not None:
            position, axis = locked_tip
            z = np.asarray(axis, float) / np.linalg.norm(axis)
            x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
            x /= np.linalg.norm(x)
            s.log("scene/locked_tip", rr.Transform3D(translation=position, mat3x3=np.column_stack([x, np.cross(z, x), z])),
                  rr.TransformAxes3D(axis_length=0.03), static=True)

    def log_series(self, path: str, values: np.ndarray, color=None) -> None:
        """A quantity against time (N,), on the ``step`` timeline under ``series/``."""
        self.stream.send_columns(f"series/{path}", indexes=self._steps, columns=rr.Scalars.columns(scalars=np.asarray(values, float)))
        if color is not None:
            self.stream.log(f"series/{path}", rr.SeriesLines(colors=color, names=path.rsplit("/", 1)[-1]), static=True)

    def log_motion(self, label: str, body: np.ndarray, tracked: np.ndarray, per_module: int, color) -> None:
        """The body (N, P, 3) and tracked point (N, 3) of one rollout at every step (``step`` timeline);
        every ``per_module``-th body point (the module ends) is drawn as a disc."""
        steps = self._steps
        self.stream.send_columns(f"motion/{label}/body", indexes=steps,
                                 columns=rr.LineStrips3D.columns(strips=body.astype(np.float32)))
        ends = body[:, ::per_module].astype(np.float32)
        self.stream.send_columns(f"motion/{label}/module_ends", indexes=steps,
                                 columns=rr.Points3D.columns(positions=ends.reshape(-1, 3)).partition(np.full(len(body), ends.shape[1])))
        self.stream.send_columns(f"motion/{label}/point", indexes=steps,
                                 columns=rr.Points3D.columns(positions=tracked.astype(np.float32)))
        self.stream.log(f"motion/{label}/body", rr.LineStrips3D.from_fields(colors=color, radii=0.002), static=True)
        self.stream.log(f"motion/{label}/module_ends", rr.Points3D.from_fields(colors=color, radii=0.008), static=True)
        self.stream.log(f"motion/{label}/point", rr.Points3D.from_fields(colors=color, radii=0.004), static=True)

    def log_trials(self, log: "TrialLog", profile: np.ndarray, names: list[str], kinds: list[str]) -> None:
        """Send every trial of ``log`` (one ``send_columns`` call per entity and run; strips go as one
        (S, P, 3) array, rerun's fast path); ``profile``
        (N, P_c) gives each candidate's share of the returns; ``kinds``: "viapoints" or "obstacle" per candidate."""
        s = self.stream
        count = log.filled
        if count == 0:
            return
        index = [rr.TimeColumn("iteration", sequence=np.arange(count))]
        for i, b in enumerate(log.runs):
            run = f"{int(b):02d}"
            s.send_columns(f"trials/tracked/{run}", indexes=index, columns=rr.LineStrips3D.columns(strips=np.ascontiguousarray(log.tracked[i, :count])))
            snapshots = log.body.shape[2]
            s.send_columns(f"trials/body/{run}", indexes=index, columns=rr.LineStrips3D.columns(
                strips=np.ascontiguousarray(log.body[i, :count].reshape(count * snapshots, -1, 3))).partition(np.full(count, snapshots)))
            s.send_columns(f"trials/return/{run}", indexes=index, columns=rr.Scalars.columns(scalars=log.returns[i, :count]))
        s.send_columns("trials/return_mean", indexes=index, columns=rr.Scalars.columns(scalars=log.returns[:, :count].mean(axis=0)))
        s.log("trials/return_mean", rr.SeriesLines(colors=[0, 0, 0], names="mean return", widths=2.0), static=True)
        # Σ_t μ̂_tc r_tc from the recorded samples of r (every len(t)/REWARD_POINTS steps)
        weights = profile[log.reward_steps].T * (len(self.t) / len(log.reward_steps))  # (P_c, samples)
        terms = np.einsum("ricn,cn->ric", log.rewards[:, :count], weights).mean(axis=0)  # (count, P_c)
        for c, (name, kind) in enumerate(zip(names, kinds)):
            s.send_columns(f"trials/terms/{kind}/{name}", indexes=index, columns=rr.Scalars.columns(scalars=terms[:, c]))

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()
        os.replace(self._writing, self.path)

    def __enter__(self) -> "StudyRecording":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def count_trials(path: Path) -> dict[str, int]:
    """Rows logged on the ``iteration`` timeline per ``trials/return/<b>`` entity of an rrd file."""
    counts: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.startswith("/trials/return/") and "iteration" in chunk.timeline_names:
            counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts
