"""What a study writes: summary.json (schema in ``docs/results.md``), results.npz, report.md,
returns.png, rewards.png."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from kinematics.cache import atomic_file, atomic_write
from studies.outputs import figures
from studies.outputs.figures import plot_motion, plot_policy, plot_returns, plot_rewards
from studies.outputs.io import Helpers, Task
from studies.pipeline.problem import BODY_POINTS_PER_MODULE, RELEVANCE_THRESHOLD, Evaluation, Problem
from studies.pipeline.provenance import input_hashes, package_version
from studies.outputs.trial_log import TrialBlocks
from studies.pipeline.refinement import RefinementResult
from studies.outputs.schema import Claims, ContactFree, ModuleStretch, Returns, Summary, ViapointDistance
from studies.pipeline.setup import StudySetup


def package_versions() -> dict[str, str]:
    return {name: package_version(name) for name in ("ctxreward", "casadi", "pin", "rerun-sdk", "numpy", "scikit-learn")}


def _finite(value) -> float | None:
    """A float, or None (JSON null) where it is not finite: a drift that the task's measure made NaN."""
    return float(value) if np.isfinite(value) else None


def _list(array) -> list:
    return np.asarray(array).tolist()


def runs_closer(final: np.ndarray, reference: np.ndarray, relevant: np.ndarray) -> int:
    """How many runs pass every relevant via-point closer than ``reference``: final (B, V) and
    reference (V,) closest approaches in metres, relevant (V,) bool; 0 when no via-point is relevant."""
    relevant = np.asarray(relevant, dtype=bool)
    if not relevant.any():
        return 0
    return int(np.sum(np.all(np.asarray(final)[:, relevant] < np.asarray(reference)[relevant], axis=1)))


RUNS_AT_ONCE = 100  # the body points of this many runs' rollouts at once (every run's: B × N × P × 3 floats)


def contact_free(problem: Problem, evaluation: Evaluation) -> np.ndarray:
    """Whether each rollout of ``evaluation`` stays clear of every obstacle (B,) bool, a few runs at a time."""
    q = evaluation.q  # (B, N, n_q)
    free = []
    for block in np.array_split(q, math.ceil(len(q) / RUNS_AT_ONCE)):
        free.append(problem.contact_free(problem.body_points(block.reshape(-1, q.shape[-1])).reshape(*block.shape[:2], -1, 3)))
    return np.concatenate(free)


def summarize(setup: StudySetup, result: RefinementResult, wall_time: float, iterations_done: int,
              study_fields: dict[str, Any] | None = None, timings: dict[str, float] | None = None) -> Summary:
    """The machine-readable record of a study (``docs/results.md``)."""
    problem, spec = setup.problem, setup.spec
    demo = setup.demo_rewards
    runs = setup.settings.runs
    names = [c.name for c in problem.candidates]
    profile_max = problem.profile.profile.max(axis=0)
    obstacle_columns = [j for j, c in enumerate(problem.candidates) if c in problem.obstacles]
    demo_contact_free = bool(np.all(demo.rewards[:, obstacle_columns] == 1)) if obstacle_columns else True
    initial_distance = problem.viapoint_distances(result.initial.tracked)
    final_distance = problem.viapoint_distances(result.final.tracked)
    demo_distance = problem.viapoint_distances(setup.demo_tracked)
    initial_free, final_free = contact_free(problem, result.initial), contact_free(problem, result.final)
    final_within = problem.within_limits(result.final)
    valid = final_free & final_within  # what may count as a success
    viapoint_names = [v.name for v in problem.viapoints]
    viapoint_profile_max = problem.viapoint_profile_max()
    relevant_mask = problem.relevant_viapoints()
    relevant = list(np.flatnonzero(relevant_mask))
    claims = Claims(
        relevant_viapoints=[viapoint_names[i] for i in relevant],
        irrelevant_profile_max=float(max(viapoint_profile_max[~relevant_mask], default=0.0)),
        initial_contact_steps=int(np.sum(result.initial.rewards[0][:, obstacle_columns] == 0)) if obstacle_columns else 0,
        runs_improved=int(np.sum(result.final.returns > result.initial.returns[0])),
        runs_closer_than_demo=runs_closer(final_distance[valid], demo_distance, relevant_mask),
        runs_closer_than_initial=runs_closer(final_distance[valid], initial_distance[0], relevant_mask),
        runs_contact_free=int(np.sum(final_free)),
        runs_within_limits=int(np.sum(final_within)),
    )
    drift = result.drift
    return Summary(
        study=spec.study, seed=spec.seed, runs=runs, iterations=setup.settings.iterations,
        scene=str(setup.scene.path), demo=str(spec.demo_file(setup.scene)),
        hashes=input_hashes(spec, setup.scene),
        versions=package_versions(), wall_time_s=round(wall_time, 3),
        timings_s={k: round(v, 3) for k, v in (timings or {}).items()}, partial=iterations_done < setup.settings.iterations,
        candidates=names, viapoints=_list([v.point for v in problem.viapoints]), scale=setup.scale,
        tracked_point=problem.tracked_point, reward_profile_max=_list(profile_max),
        reward_components=problem.profile.n_components, reward_context=setup.scene.rewards.context,
        returns=Returns(setup.demo_return, _list(np.repeat(result.initial.returns, runs)), _list(result.final.returns),
                        _list(result.curve.mean(axis=0)), _list(result.curve.std(axis=0))),
        viapoint_distance=ViapointDistance(viapoint_names, _list(demo_distance),
                                           _list(np.repeat(initial_distance, runs, axis=0)), _list(final_distance)),
        contact_free=ContactFree(demo_contact_free, _list(np.repeat(initial_free, runs)), _list(final_free)),
        claims=claims,
        iterations_done=iterations_done,
        module_stretch=ModuleStretch(list(problem.robot.usage_limits), _list(np.repeat(result.initial.stretch, runs, axis=0)),
                                     _list(result.final.stretch), _list(final_within)),
        update_rule=setup.settings.rule.settings(),
        tip_drift=None if drift is None else {k: (int(np.sum(v)) if k.endswith("_steps") else _finite(np.max(v))) for k, v in drift.items()},
        tip_drift_per_run=None if drift is None else {k: _list(v) if k.endswith("_steps") else [_finite(x) for x in v]
                                                      for k, v in drift.items()},
        study_fields=dict(study_fields or {}),
    )


class StudyOutputs:
    """The writers of a study's outputs, made before the refinement starts.

    With ``parallel`` (where the system can fork), a helper process (``studies.outputs.io.Helpers``)
    forked now gets ready (pyplot's and rerun's imports, matplotlib's first drawing) while the
    refinement runs; given the result, it writes the recording, the policy and returns figures and a
    fork of it the motion and rewards figures, while this process writes the arrays. The recording
    and rewards.png draw the trials recorded on disk (:class:`TrialBlocks`, given with the result).
    ``rrd``: write the recording; ``figures``: draw the figures (without either, no helper is forked).
    """

    def __init__(self, setup: StudySetup, out: Path, rrd: bool = False, parallel: bool = True, figures: bool = True):
        self.setup, self.out, self.rrd, self.figures = setup, Path(out), rrd, figures
        tasks: list[Task] = [self._recording_policy_returns] if rrd or figures else []
        if figures:
            tasks.append(self._motion_rewards)
        self.helpers = Helpers(tasks, ready=self._ready, parallel=parallel)

    def __enter__(self) -> "StudyOutputs":
        return self

    def __exit__(self, *exc) -> None:
        self.helpers.cancel()

    def write(self, result: RefinementResult, trials: TrialBlocks | None = None) -> None:
        """Write every output of ``result`` (each file atomically), with the recorded ``trials``."""
        self.helpers.run((result, trials), lambda: _write_arrays(self.setup, result, self.out))

    def _ready(self) -> None:
        if self.figures:
            figures.warm_up()
        if self.rrd:
            import studies.outputs.recording  # noqa: F401  # rerun's start-up, here rather than when the results are due

    def _recording_policy_returns(self, payload: tuple[RefinementResult, TrialBlocks | None]) -> None:
        result, trials = payload
        setup, out = self.setup, self.out
        if self.rrd:
            from studies.outputs.recording import write_recording  # rerun's start-up, only when recording

            write_recording(out / "trials.rrd", setup, result, trials)
        if self.figures:
            plot_policy(setup, result, out / "policy.png")
            plot_returns(result.curve, out / "returns.png", f"{setup.spec.study}: return per iteration (seed {setup.spec.seed})",
                         float(result.initial.returns[0]), setup.demo_return)

    def _motion_rewards(self, payload: tuple[RefinementResult, TrialBlocks | None]) -> None:
        result, trials = payload
        setup, out = self.setup, self.out
        plot_motion(setup, result, out / "motion.png", list(setup.problem.relevant_viapoints()), BODY_POINTS_PER_MODULE)
        plot_rewards(setup, result, out / "rewards.png", trials)


def write_summary(out: Path, summary: Summary, figures: bool = True) -> None:
    """report.md, then summary.json: the last file a finished study writes. ``figures``: whether
    the study drew its figures (not with --no-figures)."""
    report = report_markdown(summary, recorded=(Path(out) / "trials.rrd").is_file(), figures=figures)
    atomic_write(Path(out) / "report.md", report.encode())
    atomic_write(Path(out) / "summary.json", summary.write_text().encode())


def _write_arrays(setup: StudySetup, result: RefinementResult, out: Path) -> None:
    problem = setup.problem
    with atomic_file(out / "results.npz") as stream:
        np.savez_compressed(
            stream,
            t=problem.t,
            profile=problem.profile.profile,
            demo_rewards=setup.demo_rewards.rewards,
            demo_tracked=setup.demo_tracked,
            initial_theta=result.initial_theta,
            initial_q=result.initial.q[0],
            initial_tracked=result.initial.tracked[0],
            initial_rewards=result.initial.rewards[0],
            final_thetas=result.final_thetas,
            final_q=result.final.q,
            final_tracked=result.final.tracked,
            final_rewards=result.final.rewards,
            curve=result.curve,
            stretch_limits=np.array(problem.robot.usage_limits),
        )


def drift_text(drift: dict) -> str:
    """'3.1e-16 m, 8.0e-16 rad (0 steps refused)' from a summary's tip_drift."""
    units = {"position_m": "m", "axis_rad": "rad", "rotation_rad": "rad", "error": ""}
    parts = [("not finite" if drift[k] is None else f"{drift[k]:.1e} {units[k]}").strip() for k in units if k in drift]
    return ", ".join(parts) + f" ({drift.get('refused_steps', 0)} steps refused by the lock guard)"


def report_markdown(summary: Summary, recorded: bool = True, figures: bool = True) -> str:
    """report.md of a study; ``recorded``: whether it wrote trials.rrd (not with --no-rrd);
    ``figures``: whether it drew its figures (not with --no-figures)."""
    c = summary.claims
    distance = summary.viapoint_distance
    final = np.array(distance.final)
    lines = [
        f"# {summary.study} study (seed {summary.seed}, {summary.runs} runs × {summary.iterations} iterations)"
        + (f": partial, interrupted after {summary.iterations_done} iterations (continue with --resume)" if summary.partial else ""),
        "",
        f"Scene `{summary.scene}`, demonstration `{summary.demo}`; wall time {summary.wall_time_s:.1f} s.",
        "",
        "| candidate | learned profile max |",
        "|---|---|",
        *[f"| {n} | {m:.3f} |" for n, m in zip(summary.candidates, summary.reward_profile_max)],
        "",
        f"- relevant via-points (profile max ≥ {RELEVANCE_THRESHOLD}): {', '.join(c.relevant_viapoints) or 'none'}; "
        f"largest profile of an irrelevant one: {c.irrelevant_profile_max:.3g}",
        f"- update rule: {summary.update_rule.get('name', 'paper')} ({summary.update_rule})",
        f"- returns (eq. 3): demonstration {summary.returns.demo:.2f}; initial policy {summary.returns.initial[0]:.2f}, "
        f"{c.initial_contact_steps} time steps in contact; final {np.mean(summary.returns.final):.2f} ± "
        f"{np.std(summary.returns.final):.2f} (mean ± std over {summary.runs} runs)",
        f"- runs whose final return beats the initial policy: {c.runs_improved} / {summary.runs}",
        f"- runs passing closer than the demonstration to every relevant via-point: {c.runs_closer_than_demo} / {summary.runs}",
        f"- runs passing closer than the initial policy to every relevant via-point: {c.runs_closer_than_initial} / {summary.runs}",
        f"- contact-free final runs: {c.runs_contact_free} / {summary.runs}",
        *([] if summary.module_stretch is None else [
            f"- final runs within the robot's limits ({summary.module_stretch.limits[0]:g}–{summary.module_stretch.limits[1]:g} "
            f"of the limit usage: a module's arc length in rest lengths, or a joint's position as a fraction of its range): "
            f"{c.runs_within_limits} / {summary.runs}; least {min(m[0] for m in summary.module_stretch.final):.3f}, greatest "
            f"{max(m[1] for m in summary.module_stretch.final):.3f} over every final motion"]),
        "- a run counts as closer only if its final motion is contact-free and within the limits",
        "",
        "| via-point | demonstration (m) | initial (m) | final, median over runs (m) |",
        "|---|---|---|---|",
        *[
            f"| {n} | {d:.4f} | {i:.4f} | {np.median(final[:, k]):.4f} |"
            for k, (n, d, i) in enumerate(zip(distance.names, distance.demo, distance.initial[0]))
        ],
    ]
    if summary.tip_drift is not None:
        task = summary.study_fields.get("locked_task")
        lines += ["", f"- largest drift of the locked task{f' ({task})' if task else ''} over every step of every trial: "
                      f"{drift_text(summary.tip_drift)}"]
    drawn = ("Figures: [returns](returns.png) (like Fig. 4), [rewards](rewards.png) (like Fig. 3), [motion](motion.png) "
             "(like Figs. 5, 6), [policy](policy.png) (Ω^q before and after)") if figures else "No figures (--no-figures)"
    lines += ["", drawn + ("; every trial: `trials.rrd` (rerun)." if recorded else "; no recording of the trials (--no-rrd).")]
    return "\n".join(lines) + "\n"


def headline(summary: Summary) -> str:
    """One line of a study's claims (the command line prints it)."""
    c, runs = summary.claims, summary.runs
    text = (
        f"{summary.study}: {runs} runs × {summary.iterations} iterations in {summary.wall_time_s:.1f} s; "
        f"improved {c.runs_improved}/{runs}, closer than demo {c.runs_closer_than_demo}/{runs}, "
        f"closer than initial {c.runs_closer_than_initial}/{runs}, contact-free {c.runs_contact_free}/{runs}"
        + ("" if c.runs_within_limits is None else f", within limits {c.runs_within_limits}/{runs}")
    )
    if summary.tip_drift is not None:
        text += f"; drift of the locked task {drift_text(summary.tip_drift)}"
    return text
