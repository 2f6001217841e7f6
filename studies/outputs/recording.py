"""rerun recording of a study: every exploration trial of every run on an ``iteration`` timeline,
and the transferred and best motions on a ``step`` timeline.

Entity layout (every view of the default blueprint selects its entities by an exact path or a
trailing ``/**``, the only forms rerun 0.41 matches; a view shows the entities it can draw among
those it selects, so a 3-D view and a plot may select the same ``runs/**``):

    scene/viapoints/relevant, .../irrelevant   static: the scaled via-points, labelled v1, v2, ...
    scene/obstacle                             static: the obstacle (3-D)
    scene/locked_tip                           static, tip-locked studies: what the lock holds of the tip
                                               (the pose: axes; the position only: a point)
    scene/transferred_path                     static: the transferred (initial) motion's tracked path (3-D)
    demo/tracked                               static: the scaled demonstration (3-D)
    hints/step                                 static: a text saying that the step tab needs the step timeline
    runs/<b>/tracked       iteration           run b's trial: its tracked-point path (3-D), every trial
    runs/<b>/mean          iteration           the path of the rollout of the mean Θ̂ its trials are sampled
                                               around, dotted, every MEAN_EVERY-th iteration (trial_log)
    runs/<b>/body          iteration           its backbone at a few time steps, every BODY_EVERY-th trial
    runs/<b>/return        iteration           the trial's return R (eq. 3)
    trials/best_so_far/tracked   iteration     the tracked path of the best trial so far over every run
    trials/return_mean     iteration           the mean over runs of the trials' returns
    trials/terms/viapoints/<c>, .../obstacle/<c>   iteration   mean over runs of candidate c's share
                                               of R, Σ_t μ̂_tc r_tc
    motion/initial/..., motion/best/...  step  the body (module ends as discs) and the tracked point at
                                               every time step of the transferred policy and of the
                                               best refined one
    series/profile/<c>, series/<motion>/rewards/<c>, series/q/<g>/<motion>/q<k>   step
                                               reward profile μ̂^r(t), rewards r(t) and configuration
                                               q(t) of the initial and best motions, plotted against t
                                               (q in plots of Q_PER_PLOT: group g holds q_3g-2 … q_3g)

One run's trials are everything under ``runs/<b>/``: hide the others in the blueprint panel, or set
a view's query to ``runs/<b>/**``. The blueprint keeps the two timelines in two tabs named after
them (the time cursor is global: a view on the other timeline would be empty).

Trials are collected in a :class:`studies.outputs.trial_log.TrialLog` (decimated, float32) while a
study runs, and sent with ``send_columns``: one call per entity and run. The file grows with runs ×
iterations: each trial's path at :data:`TRACKED_POINTS` points, a body every :data:`BODY_EVERY`
trials (the measured sizes: docs/record/2026-12-17-limits.md; ``make bench`` checks the target).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from kinematics.cache import atomic_write
from studies.pipeline.problem import BODY_POINTS_PER_MODULE
from studies.pipeline.refinement import RefinementResult
from studies.pipeline.setup import StudySetup
from studies.outputs import palette
from studies.outputs.trial_log import MEAN_EVERY, TrialLog

TRACKED_POINTS = 50  # samples of each trial's tracked path (the paths are smooth: 200 steps drawn at 50)
MEAN_DOTS = 20  # the sampling mean's path drawn as this many dots: dotted, where the trials are lines
BODY_EVERY = 10  # the body of every run's trial at every BODY_EVERY-th iteration (and the last)

RELEVANT_COLOR, IRRELEVANT_COLOR = list(palette.RELEVANT_VIAPOINT), list(palette.IRRELEVANT_VIAPOINT)
INITIAL_COLOR, BEST_COLOR, DEMO_COLOR = list(palette.TRANSFERRED), list(palette.REFINED), list(palette.DEMONSTRATION)
RUN_RETURN_COLOR = list(palette.TRIALS)
Q_PER_PLOT = 3  # q(t) in plots of three (a continuum module's three; an arm's joints three by three)
STEP_HINT = ("**This tab is on the `step` timeline**: if its views are empty, pick `step` in the timeline menu (bottom "
             "left), then scrub or press play. Orange: the transferred (initial) motion; green: the best refined one; "
             "blue: the demonstration. In a q(t) plot, the lighter a line, the lower its index.")
CANDIDATE_COLORS = [list(c) for c in palette.CANDIDATES]


def run_color(b: int, runs: int) -> list[int]:
    """A hue per run, spread around the colour wheel."""
    import colorsys

    return [int(255 * c) for c in colorsys.hsv_to_rgb((b / max(runs, 1)) % 1.0, 0.75, 0.85)]


def camera(points: np.ndarray) -> rrb.EyeControls3D:
    """An orbital eye looking at the workspace of ``points`` (M, 3) m from the front, above it."""
    low, high = points.min(axis=0), points.max(axis=0)
    center, size = (low + high) / 2, float(np.linalg.norm(high - low))
    return rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=center + size * np.array([0.7, -0.8, 0.5]),
                             look_target=center, eye_up=[0.0, 0.0, 1.0])


class StudyRecording:
    """A ``trials.rrd`` file for one study, closed with its footer by :meth:`close` or ``with``.

    ``workspace`` (M, 3) m: points the step tab's 3-D view is framed on (the robot, the scene);
    ``paths`` (M', 3) m: those the iteration tab's is framed on (the tracked paths and what they pass);
    ``runs``: the study's runs (each has its colour); ``q_count``: the policy's outputs (q(t) is
    plotted :data:`Q_PER_PLOT` at a time)."""

    def __init__(self, path: Path, study: str, seed: int, t: np.ndarray, workspace: np.ndarray, paths: np.ndarray, runs: int,
                 q_count: int):
        self.path = Path(path)
        self.t = t
        # Encoded in memory and written by atomic_write on close: the file is whole or absent, and a full
        # disk is an OSError here (rerun's own file writer only logs it, and can wait for ever).
        self.stream = rr.RecordingStream("ctxreward", recording_id=f"{study}-seed{seed}")
        self._encoded = rr.binary_stream(recording=self.stream)
        self.stream.send_blueprint(self.blueprint(camera(np.asarray(workspace, float)), q_count, camera(np.asarray(paths, float))),
                                   make_active=True, make_default=True)
        self.stream.log("hints/step", rr.TextDocument(STEP_HINT, media_type=rr.MediaType.MARKDOWN), static=True)
        self._steps = [rr.TimeColumn("step", sequence=np.arange(len(t)))]
        self.runs = runs

    @staticmethod
    def blueprint(eye: rrb.EyeControls3D | None = None, q_count: int = 9, trials_eye: rrb.EyeControls3D | None = None) -> rrb.Blueprint:
        """The two tabs; ``eye`` frames the step tab's 3-D view, ``trials_eye`` (default: ``eye``) the iteration tab's."""
        scene = ["scene/**", "demo/**"]
        grey = rrb.PlotLegend(visible=False)
        trials = rrb.Horizontal(
            rrb.Spatial3DView(name=f"this iteration: each run's trial (line) and mean (dots, every {MEAN_EVERY}th); "
                                   "best so far green, initial orange", origin="/",
                              contents=scene + ["runs/**", "trials/best_so_far/**"],
                              eye_controls=trials_eye or eye),
            rrb.Vertical(
                rrb.TimeSeriesView(name="return per trial: each run (grey), mean (black)", origin="/",
                                   contents=["runs/**", "trials/return_mean"], plot_legend=grey),
                rrb.TimeSeriesView(name="via-point terms of the return, Σ_t μ̂ r, mean over runs", origin="/trials/terms/viapoints"),
                rrb.TimeSeriesView(name="obstacle term of the return, mean over runs", origin="/trials/terms/obstacle"),
            ),
            column_shares=[3, 2], name="iteration timeline: every trial",
        )
        first = range(0, q_count, Q_PER_PLOT)
        # the legend would cover the lines: the title says which line is which (three shades, light to dark)
        q_views = [rrb.TimeSeriesView(name=f"q{k + 1} (light) to q{min(k + Q_PER_PLOT, q_count)} (dark), initial and best",
                                      origin="/series", contents=[f"series/q/{g + 1}/**"], plot_legend=grey) for g, k in enumerate(first)]
        motions = rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="initial (orange) and best refined (green) motion, overlaid", origin="/",
                                  contents=scene + ["motion/**"], eye_controls=eye),
                rrb.TextDocumentView(name="how to read this tab", origin="/hints/step"),
                row_shares=[5, 1],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="reward profile μ̂(t)", origin="/series/profile"),
                rrb.TimeSeriesView(name="rewards r(t): initial (light), best (full colour)", origin="/series",
                                   contents=["series/initial/rewards/**", "series/best/rewards/**"]),
            ),
            rrb.Vertical(*q_views),
            column_shares=[5, 3, 3], name="step timeline: initial and best motion (pick `step` in the time panel)",
        )
        return rrb.Blueprint(
            rrb.Tabs(trials, motions, active_tab=0),
            rrb.TimePanel(timeline="iteration", state="collapsed"),  # opens on the last iteration's trials
            rrb.BlueprintPanel(state="expanded"),
            rrb.SelectionPanel(state="hidden"),
        )

    def log_scene(self, viapoints: np.ndarray, names: list[str], relevant: list[bool], obstacles: list[tuple[np.ndarray, float]],
                  demo: np.ndarray, locked_tip: tuple[np.ndarray | None, np.ndarray | None] | None = None) -> None:
        """Static scene: via-points (V, 3) by relevance, obstacles, the demonstration (N, 3), the locked tip (position, axis)."""
        s = self.stream
        for kind, keep, color in (("relevant", True, RELEVANT_COLOR), ("irrelevant", False, IRRELEVANT_COLOR)):
            chosen = [i for i, r in enumerate(relevant) if r == keep]
            if chosen:
                s.log(f"scene/viapoints/{kind}", rr.Points3D(viapoints[chosen], radii=0.003, colors=color,
                                                              labels=[short_name(names[i]) for i in chosen]), static=True)
        if obstacles:
            s.log("scene/obstacle", rr.Ellipsoids3D(centers=[c for c, _ in obstacles], half_sizes=[[r] * 3 for _, r in obstacles],
                                                    colors=[128, 128, 128, 160], fill_mode="solid"), static=True)
        s.log("demo/tracked", rr.LineStrips3D([demo], colors=DEMO_COLOR, radii=0.001), static=True)  # unlabelled: labels overlap
        position, axis = locked_tip if locked_tip is not None else (None, None)
        if position is not None and axis is not None:  # the pose: axes at the tip
            z = np.asarray(axis, float) / np.linalg.norm(axis)
            x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
            x /= np.linalg.norm(x)
            s.log("scene/locked_tip", rr.Transform3D(translation=position, mat3x3=np.column_stack([x, np.cross(z, x), z])),
                  rr.TransformAxes3D(axis_length=0.03), static=True)
        elif position is not None:  # the position only: a point
            s.log("scene/locked_tip", rr.Points3D([position], radii=0.004, colors=[0, 0, 0], labels=["locked tip"]), static=True)

    def log_transferred_path(self, tracked: np.ndarray) -> None:
        """The transferred (initial) motion's tracked path (N, 3), static: the reference in every 3-D view."""
        self.stream.log("scene/transferred_path", rr.LineStrips3D([tracked], colors=INITIAL_COLOR, radii=0.0015), static=True)

    def log_series(self, path: str, values: np.ndarray, color, name: str) -> None:
        """A quantity against time (N,), on the ``step`` timeline under ``series/``, named in the legend."""
        self.stream.send_columns(f"series/{path}", indexes=self._steps, columns=rr.Scalars.columns(scalars=np.asarray(values, float)))
        self.stream.log(f"series/{path}", rr.SeriesLines(colors=color, names=name), static=True)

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
        (S, P, 3) array, rerun's fast path); ``profile`` (N, P_c) gives each candidate's share of the
        returns; ``kinds``: "viapoints" or "obstacle" per candidate (their terms differ by two orders of
        magnitude: a plot each). The means over runs go first: a viewer shows them while it still reads the trials."""
        s = self.stream
        count = log.filled
        if count == 0:
            return
        index = [rr.TimeColumn("iteration", sequence=np.arange(count))]
        samples = np.unique(np.linspace(0, log.tracked.shape[2] - 1, TRACKED_POINTS).round().astype(int))
        with_body = np.unique(np.r_[np.arange(0, count, BODY_EVERY), count - 1])
        body_index = [rr.TimeColumn("iteration", sequence=with_body)]
        snapshots = log.body.shape[2]
        means = int(np.searchsorted(log.mean_iterations, count))  # the means recorded before the trials logged
        mean_index = [rr.TimeColumn("iteration", sequence=log.mean_iterations[:means])]
        dots = np.unique(np.linspace(0, log.mean_tracked.shape[2] - 1, MEAN_DOTS).round().astype(int))
        # the best trial found so far over every run, at each iteration: where the search has got to
        returns = log.returns[:, :count]
        run_of = returns.argmax(axis=0)
        leading = returns.max(axis=0)
        arange = np.arange(count)
        best_iteration = np.maximum.accumulate(np.where(leading >= np.maximum.accumulate(leading), arange, 0))
        s.send_columns("trials/best_so_far/tracked", indexes=index, columns=rr.LineStrips3D.columns(
            strips=np.ascontiguousarray(log.tracked[run_of[best_iteration], best_iteration][:, samples])))
        s.log("trials/best_so_far/tracked", rr.LineStrips3D.from_fields(colors=BEST_COLOR, radii=0.002), static=True)
        s.send_columns("trials/return_mean", indexes=index, columns=rr.Scalars.columns(scalars=log.returns[:, :count].mean(axis=0)))
        s.log("trials/return_mean", rr.SeriesLines(colors=[0, 0, 0], names="mean return", widths=2.5), static=True)
        # Σ_t μ̂_tc r_tc from the recorded samples of r (every len(t)/REWARD_POINTS steps)
        weights = profile[log.reward_steps].T * (len(self.t) / len(log.reward_steps))  # (P_c, samples)
        terms = np.einsum("ricn,cn->ric", log.rewards[:, :count], weights).mean(axis=0)  # (count, P_c)
        for c, (name, kind) in enumerate(zip(names, kinds)):
            s.send_columns(f"trials/terms/{kind}/{name}", indexes=index, columns=rr.Scalars.columns(scalars=terms[:, c]))
            s.log(f"trials/terms/{kind}/{name}", rr.SeriesLines(colors=candidate_color(c), names=short_name(name)), static=True)
        for i, b in enumerate(log.runs):
            run, color = f"runs/{int(b):02d}", run_color(int(b), self.runs)
            s.send_columns(f"{run}/tracked", indexes=index,
                           columns=rr.LineStrips3D.columns(strips=np.ascontiguousarray(log.tracked[i, :count][:, samples])))
            s.log(f"{run}/tracked", rr.LineStrips3D.from_fields(colors=color, radii=0.0008), static=True)
            s.send_columns(f"{run}/mean", indexes=mean_index, columns=rr.Points3D.columns(
                positions=log.mean_tracked[i, :means][:, dots].reshape(-1, 3)).partition(np.full(means, len(dots))))
            s.log(f"{run}/mean", rr.Points3D.from_fields(colors=color, radii=0.0018), static=True)
            s.send_columns(f"{run}/body", indexes=body_index, columns=rr.LineStrips3D.columns(
                strips=np.ascontiguousarray(log.body[i, with_body].reshape(len(with_body) * snapshots, -1, 3))
            ).partition(np.full(len(with_body), snapshots)))
            # lighter, not translucent: the viewer draws a translucent line darker, not fainter
            s.log(f"{run}/body", rr.LineStrips3D.from_fields(colors=palette.shade(color, 0.6), radii=0.0005), static=True)
            s.send_columns(f"{run}/return", indexes=index, columns=rr.Scalars.columns(scalars=log.returns[i, :count]))
            s.log(f"{run}/return", rr.SeriesLines(colors=RUN_RETURN_COLOR, names=f"run {int(b)}", widths=0.5), static=True)

    def close(self) -> None:
        """End the stream (its footer written) and write the file."""
        self.stream.flush()
        self.stream.disconnect()
        atomic_write(self.path, self._encoded.read() or b"")

    def __enter__(self) -> "StudyRecording":
        return self

    def __exit__(self, kind, error, traceback) -> None:
        if kind is None:
            self.close()
        else:  # a recording left unfinished is not written
            self.stream.disconnect()


def count_trials(path: Path) -> dict[str, int]:
    """Rows logged on the ``iteration`` timeline per ``runs/<b>/return`` entity of an rrd file."""
    counts: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.startswith("/runs/") and chunk.entity_path.endswith("/return") and "iteration" in chunk.timeline_names:
            counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts


def write_recording(path: Path, setup: StudySetup, result: RefinementResult, log: TrialLog | None) -> None:
    """The study's ``trials.rrd``: the scene, the profile, the initial and best motions and, with a
    log, every trial of every run."""
    spec, problem = setup.spec, setup.problem
    with StudyRecording(path, spec.study, spec.seed, problem.t, workspace(setup, result), tracked_paths(setup, result),
                        setup.settings.runs, result.initial.q.shape[-1]) as recording:
        _log_static(recording, setup, result)
        if log is not None:
            recording.log_trials(log, problem.profile.profile, [c.name for c in problem.candidates],
                                 ["obstacle" if c in problem.obstacles else "viapoints" for c in problem.candidates])


def workspace(setup: StudySetup, result: RefinementResult) -> np.ndarray:
    """What the 3-D views frame (M, 3) m: the robot's base and its initial and final bodies, the
    demonstration, the via-points and the obstacles' extremes."""
    problem = setup.problem
    bodies = [problem.body(result.initial).reshape(-1, 3), problem.body(result.final, np.array([0, len(problem.t) - 1])).reshape(-1, 3)]
    obstacles = [o.center + sign * o.radius for o in problem.obstacles for sign in (-1, 1)]
    return np.vstack([np.zeros((1, 3)), *bodies, setup.demo_tracked, *[v.point[None] for v in problem.viapoints],
                      np.reshape(obstacles, (-1, 3))])


def tracked_paths(setup: StudySetup, result: RefinementResult) -> np.ndarray:
    """What the trials' 3-D view frames (M, 3) m: the initial and final tracked paths, the demonstration,
    the relevant via-points and the obstacles' extremes (not the robot's base: the paths would be small)."""
    problem = setup.problem
    relevant = [v.point[None] for v, keep in zip(problem.viapoints, problem.relevant_viapoints()) if keep]
    obstacles = [o.center + sign * o.radius for o in problem.obstacles for sign in (-1, 1)]
    return np.vstack([result.initial.tracked.reshape(-1, 3), result.final.tracked.reshape(-1, 3), setup.demo_tracked, *relevant,
                      np.reshape(obstacles, (-1, 3))])


def short_name(candidate: str) -> str:
    """'viapoint_2' → 'v2' (the legend and the 3-D labels); other names as they are."""
    return "v" + candidate.removeprefix("viapoint_") if candidate.startswith("viapoint_") else candidate


def candidate_color(c: int, lighter: bool = False) -> list[int]:
    """Candidate c's colour in every plot; ``lighter``: the same blended halfway to white."""
    color = np.array(CANDIDATE_COLORS[c % len(CANDIDATE_COLORS)])
    return ((color + 255) // 2 if lighter else color).tolist()


def _log_static(recording: StudyRecording, setup: StudySetup, result: RefinementResult) -> None:
    problem = setup.problem
    names = [c.name for c in problem.candidates]
    profile = problem.profile.profile
    recording.log_scene(np.array([v.point for v in problem.viapoints]), [v.name for v in problem.viapoints],
                        list(problem.relevant_viapoints()),
                        [(o.center, o.radius) for o in problem.obstacles], setup.demo_tracked, problem.locked_tip())
    recording.log_transferred_path(result.initial.tracked[0])
    best = int(np.argmax(result.final.returns))
    for j, name in enumerate(names):
        recording.log_series(f"profile/{name}", profile[:, j], candidate_color(j), short_name(name))
    for label, evaluation, b, color in (("initial", result.initial, 0, INITIAL_COLOR), ("best", result.final, best, BEST_COLOR)):
        recording.log_motion(label, problem.body_points(evaluation.q[b]), evaluation.tracked[b], BODY_POINTS_PER_MODULE, color)  # one run's
        for j, name in enumerate(names):  # a colour per candidate, lighter for the initial motion
            recording.log_series(f"{label}/rewards/{name}", evaluation.rewards[b, :, j], candidate_color(j, label == "initial"),
                                 f"{label}/{short_name(name)}")
        for k in range(evaluation.q.shape[-1]):  # a plot per Q_PER_PLOT outputs, their three shades of the motion's colour
            shade = (0.55, 0.0, -0.45)[k % Q_PER_PLOT]
            rgb = palette.shade(color, shade) if shade >= 0 else (np.array(color) * (1 + shade)).astype(int).tolist()
            recording.log_series(f"q/{k // Q_PER_PLOT + 1}/{label}/q{k + 1}", evaluation.q[b, :, k], rgb, f"{label} q{k + 1}")
