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

Trials are collected in a :class:`studies.outputs.trial_log.TrialLog` (decimated, float32) while a study runs, and sent with
``send_columns``: one call per entity and run.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from studies.pipeline.problem import BODY_POINTS_PER_MODULE
from studies.pipeline.refinement import RefinementResult
from studies.pipeline.setup import StudySetup
from studies.outputs.trial_log import TrialLog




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


def write_recording(path: Path, setup: StudySetup, result: RefinementResult, log: TrialLog | None) -> None:
    """The study's ``trials.rrd``: the scene, the profile, the initial and best motions and, with a
    log, every trial of every run."""
    spec, problem = setup.spec, setup.problem
    with StudyRecording(path, spec.study, spec.seed, problem.t) as recording:
        _log_static(recording, setup, result)
        if log is not None:
            candidates = problem.candidates
            recording.log_trials(log, problem.profile.profile, [c.name for c in candidates],
                                 ["obstacle" if c in problem.obstacles else "viapoints" for c in candidates])


def _log_static(recording: StudyRecording, setup: StudySetup, result: RefinementResult) -> None:
    problem = setup.problem
    names = [c.name for c in problem.candidates]
    profile = problem.profile.profile
    recording.log_scene(np.array([v.point for v in problem.viapoints]), [v.name for v in problem.viapoints],
                        list(problem.relevant_viapoints()),
                        [(o.center, o.radius) for o in problem.obstacles], setup.demo_tracked, problem.locked_tip())
    best = int(np.argmax(result.final.returns))
    for j, name in enumerate(names):
        recording.log_series(f"profile/{name}", profile[:, j])
    for label, evaluation, b, color in (("initial", result.initial, 0, INITIAL_COLOR), ("best", result.final, best, BEST_COLOR)):
        recording.log_motion(label, problem.body(evaluation)[b], evaluation.tracked[b], BODY_POINTS_PER_MODULE, color)
        for j, name in enumerate(names):
            recording.log_series(f"{label}/rewards/{name}", evaluation.rewards[b, :, j], color)
        for k in range(evaluation.q.shape[-1]):
            recording.log_series(f"{label}/q/q{k + 1}", evaluation.q[b, :, k], color)
