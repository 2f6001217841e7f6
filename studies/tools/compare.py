"""Which search refines best? Update rules, a context-free ablation and CMA-ES, on one scene or a suite.

On each scene, with the same policy parameters Θ, the same transferred initial policy, the same
seeds and the same budget of rollouts per run:

- one method per update rule, ``PRESET[+OPTION=VALUE...]`` (``studies.pipeline.rule``; by default
  the presets ``paper``, eq. 3 exactly, ``tip`` and ``tip_locked``), on the learned, context-dependent return;
- ``uniform``: the paper's rule on a uniform, context-free weighting of the same candidates
  (R = Σ_i Σ_j r_ij: every candidate counts everywhere, the irrelevant via-point too);
- ``cma``: CMA-ES (the ``cma`` package, ask/tell on Θ) on the learned return.

Every trial is scored with the learned return (eq. 3) for the curves and the table, whatever drove
the search; a run's final policy is the best it found by its own objective. Per scene the table has
the claim counts (runs closer than the demonstration and than the initial policy to every relevant
via-point, contact-free runs), the final return (mean ± std over runs), and the rollouts until a
method's mean best-so-far return reaches CMA-ES's final mean, also as a fraction of CMA-ES's
budget; across the scenes (``summary``) each method's summed claim counts, on how many scenes it
needs at most half of CMA-ES's rollouts, and the fraction summed over the scenes (a method that
never reaches CMA-ES's final mean counts its whole budget there: a lower bound of its cost).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from kinematics.cache import atomic_write
from studies.outputs.figures import pyplot, save_figure
from studies.pipeline.problem import Evaluation, Problem
from studies.pipeline.exploration import exploration_units
from studies.pipeline.refinement import Refinement, RefinementResult
from studies.pipeline.rule import PRESETS, parse_rule
from studies.pipeline.scene import Scene
from studies.outputs.results import summarize
from studies.outputs.schema import strict_json
from studies.pipeline.setup import StudySetup, StudySpec
from studies.runner.cluster import on_cluster, results
from studies.signals import deferred, raise_received
from studies.study import Study

BASELINES = ("uniform", "cma")
STUDY_RULE_COLOUR = "#b00020"  # the rule the study would use, in no colour of the palette


def default_methods() -> list[str]:
    """The presets, the context-free ablation and CMA-ES."""
    return list(PRESETS) + list(BASELINES)


class UniformProfile:
    """The ablation's weighting: every candidate weighs 1 at every step (context-free)."""

    def __init__(self, profile):
        self.profile = np.ones_like(profile.profile)
        self.n_components = 0

    def weigh(self, rewards: np.ndarray, context=None) -> np.ndarray:
        return np.sum(rewards, axis=(-2, -1))

    def at(self, context: np.ndarray) -> np.ndarray:
        """The weights at any contexts (..., N, I): 1 for every candidate, (..., N, P)."""
        return np.ones((*np.shape(context)[:-1], self.profile.shape[1]))


def _scores(problem: Problem, trials, limits: bool = True) -> np.ndarray:
    """What a trial scores in the comparison, (B,): its learned return, or −inf for a motion beyond the
    robot's limits (with ``limits``, as in a study: such a trial is no result)."""
    returns = problem.weigh(trials.tracked, trials.rewards)
    return np.where(problem.within_limits(trials), returns, -np.inf) if limits else returns


def _reward_weighted_em(setup: StudySetup, rule: str, seeds, ablated: bool) -> tuple[np.ndarray, np.ndarray]:
    """Scores (B, budget) (:func:`_scores`), and the best Θ (B, dim) of each run."""
    problem = setup.problem
    search_problem = problem.with_profile(UniformProfile(problem.profile)) if ablated else problem
    settings = replace(setup.settings, rule=parse_rule(rule))
    refinement = Refinement(search_problem, settings, seeds)
    scores = np.empty((settings.runs, settings.iterations))

    def score(iteration: int, trials: Evaluation) -> None:
        scores[:, iteration] = _scores(problem, trials, settings.rule.ranking.limits)

    refinement.run(score)
    return scores, refinement.search.best[0]


def cma_seed(sequence: np.random.SeedSequence) -> int:
    """The ``cma`` package's seed (a positive 31-bit integer) of one run's seed sequence."""
    return int(sequence.generate_state(1)[0]) % (2**31 - 1) + 1


LIMIT_PENALTY = 1e9  # CMA-ES's f of a motion beyond the limits: above every feasible −return


def _cma_es(problem: Problem, settings, seeds) -> tuple[np.ndarray, np.ndarray]:
    """CMA-ES minimising −return; a motion beyond the robot's limits is ranked below every motion within
    them, by how far it goes beyond (f = LIMIT_PENALTY · (1 + excess), the excess in limit usage: rest
    lengths of a continuum module, fractions of an arm joint's range)."""
    import cma  # on first use (start-up time)

    theta0 = problem.policy.encode()
    stds = settings.initial_exploration * exploration_units(problem)
    strategies = [
        cma.CMAEvolutionStrategy(theta0, 1.0, {"CMA_stds": stds, "seed": cma_seed(s),
                                               "verbose": -9, "maxfevals": settings.iterations})
        for s in seeds
    ]
    scores = np.zeros((settings.runs, settings.iterations))
    best = np.tile(theta0, (settings.runs, 1))
    best_score = np.full(settings.runs, -np.inf)
    used = 0
    while used < settings.iterations:
        population = [np.array(es.ask()) for es in strategies]  # (λ, dim) per run
        size = len(population[0])
        trials = problem.evaluate(np.concatenate(population))
        returns = _scores(problem, trials).reshape(settings.runs, size)
        low, high = problem.robot.usage_limits
        excess = (np.maximum(low - trials.stretch[:, 0], 0) + np.maximum(trials.stretch[:, 1] - high, 0)).reshape(settings.runs, size)
        f = np.where(np.isfinite(returns), -returns, LIMIT_PENALTY * (1 + excess))
        for es, candidates, values in zip(strategies, population, f):
            es.tell(list(candidates), list(values))
        take = min(size, settings.iterations - used)
        scores[:, used : used + take] = returns[:, :take]
        improved = returns[:, :take].max(axis=1) > best_score
        winners = np.argmax(returns[:, :take], axis=1)
        best[improved] = np.stack(population)[improved, winners[improved]]
        best_score = np.maximum(best_score, returns[:, :take].max(axis=1))
        used += take
    return scores, best


REACHED = 1e-9  # relative: a return re-evaluated for the final policy differs from its trial's by rounding only


def rollouts_to_reach(best_so_far_mean: np.ndarray, target: float) -> int | None:
    """First rollout (1-based) at which the mean best-so-far return reaches ``target`` (to within
    :data:`REACHED` of it, relative), or None."""
    reached = np.flatnonzero(best_so_far_mean >= target - REACHED * max(1.0, abs(target)))
    return int(reached[0]) + 1 if reached.size else None


def compare_scene(study: Study, spec: StudySpec, scene: Scene, names: list[str], quiet: bool = True) -> dict:
    """Every method of ``names`` on the ``scene`` of ``spec``: one table entry (JSON values) per method."""
    setup = study.build_setup(spec, scene)
    cells = []
    for method in names:
        raise_received()  # (a signal lost in CasADi: the comparison stops here)
        cells.append(method_cell(setup, method))
        _say(spec, method, cells[-1][1], setup.settings.runs, quiet)
    return scene_entry(setup, dict(zip(names, cells)))


def method_cell(setup: StudySetup, method: str) -> tuple[np.ndarray, dict]:
    """One method on one scene (a cell of the comparison): its best-so-far curve (B, budget) and its
    table row (JSON values)."""
    problem, settings = setup.problem, setup.settings
    initial = problem.evaluate(problem.policy.encode()[None])
    start = time.perf_counter()
    seeds = np.random.SeedSequence(setup.spec.seed).spawn(settings.runs)
    if method == "cma":
        scores, best = _cma_es(problem, settings, seeds)
    else:
        scores, best = _reward_weighted_em(setup, "paper" if method == "uniform" else method, seeds, method == "uniform")
    final = problem.evaluate(best)
    curve = np.maximum.accumulate(np.maximum(scores, float(initial.returns[0])), axis=1)
    final_returns = problem.weigh(final.tracked, final.rewards)
    return curve, {"final_return_mean": float(final_returns.mean()), "final_return_std": float(final_returns.std()),
                   **_claims(setup, initial, final, scores), "seconds": round(time.perf_counter() - start, 2)}


def _cell_on_worker(study: Study, spec: StudySpec, scene: Scene, method: str) -> tuple[np.ndarray, dict]:
    """:func:`method_cell` on a Dask worker, the setup made there."""
    return method_cell(study.build_setup(spec, scene), method)


def _say(spec: StudySpec, method: str, row: dict, runs: int, quiet: bool) -> None:
    if not quiet:
        print(f"{method} on scene {Path(spec.scene_path).stem}: final return {row['final_return_mean']:.2f} ± "
              f"{row['final_return_std']:.2f}, closer than demo {row['runs_closer_than_demo']}/{runs}")


def scene_entry(setup: StudySetup, cells: dict[str, tuple[np.ndarray, dict]]) -> dict:
    """A scene's table entry from its cells (method → curve, row)."""
    problem, settings, spec = setup.problem, setup.settings, setup.spec
    initial_return = float(problem.evaluate(problem.policy.encode()[None]).returns[0])
    rows = {method: dict(row) for method, (_, row) in cells.items()}
    cma_final = rows["cma"]["final_return_mean"] if "cma" in rows else None
    for method, (curve, _) in cells.items():
        reach = None if cma_final is None else rollouts_to_reach(curve.mean(axis=0), cma_final)
        rows[method]["rollouts_to_cma_final"] = reach
        rows[method]["fraction_of_cma_rollouts"] = None if reach is None else reach / settings.iterations
    return {"scene": str(setup.scene.path), "study": spec.study, "study_rule": settings.rule.label, "seed": spec.seed, "runs": settings.runs,
            "rollouts_per_run": settings.iterations, "initial_return": initial_return, "cma_final_return": cma_final,
            "methods": rows, "curves": {m: c.mean(axis=0).tolist() for m, (c, _) in cells.items()}}


def _compare_on_cluster(study: Study, specs: list[StudySpec], scenes: list[Scene], names: list[str], scheduler: str,
                        quiet: bool) -> list[dict]:
    """Every scene × method cell on the workers of the Dask ``scheduler``; the scenes' entries."""
    cells = [(spec, scene, method) for spec, scene in zip(specs, scenes) for method in names]
    with on_cluster(scheduler, "the comparison", "nothing was kept: run the command again") as client:
        done = []
        for (spec, _, method), cell in zip(cells, results(client, _cell_on_worker, [(study, *cell) for cell in cells])):
            done.append(cell)
            _say(spec, method, cell[1], cell[0].shape[0], quiet)
    return [scene_entry(study.build_setup(spec, scene), dict(zip(names, done[k * len(names):(k + 1) * len(names)])))
            for k, (spec, scene) in enumerate(zip(specs, scenes))]


def _claims(setup: StudySetup, initial, final, scores) -> dict:
    """The claim counts of a study's summary for one method's final policies."""
    result = RefinementResult(setup.problem.policy.encode(), initial, np.zeros((len(final.returns), 0)), final, scores)
    with np.errstate(invalid="ignore"):  # (a score of −inf, a trial beyond the limits: the curve's spread, unused here, is NaN)
        claims = summarize(setup, result, 0.0, setup.settings.iterations).claims
    return {"runs_closer_than_demo": claims.runs_closer_than_demo, "runs_closer_than_initial": claims.runs_closer_than_initial,
            "runs_contact_free": claims.runs_contact_free, "runs_within_limits": claims.runs_within_limits}


def run_compare(study: Study, specs: list[StudySpec], out: Path, names: list[str] | None = None,
                quiet: bool = False, scenes: list[Scene] | None = None, scheduler: str | None = None) -> dict:
    """Compare the methods on every scene of ``specs`` (``scenes``: those scenes, if read already);
    writes compare.json, compare.md and compare.png. ``scheduler``: a Dask scheduler whose workers
    run the scene × method cells (the same numbers)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = names or default_methods()
    scenes = scenes or [study.load_scene(spec.scene_path) for spec in specs]
    entries = ([compare_scene(study, spec, scene, names, quiet) for spec, scene in zip(specs, scenes)] if scheduler is None
               else _compare_on_cluster(study, specs, scenes, names, scheduler, quiet))
    table: dict[str, Any] = {"study": study.name, "methods": names, "scenes": entries}
    table["summary"] = summarize_scenes(table["scenes"])
    with deferred():  # the three files of one comparison, not a new compare.json beside an old compare.png
        atomic_write(out / "compare.json", strict_json(table, indent=2).encode())
        atomic_write(out / "compare.md", compare_markdown(table).encode())
        _plot(table, out / "compare.png")
    return table


CLAIM_COUNTS = ("runs_closer_than_demo", "runs_closer_than_initial", "runs_contact_free", "runs_within_limits")


def summarize_scenes(scenes: list[dict]) -> dict:
    """Each method across the scenes: its summed claim counts (of ``runs`` in all), and, where the
    scenes ran CMA-ES, on how many scenes it needed at most half of CMA-ES's rollouts and the summed
    fraction: Σ_scenes (rollouts to CMA-ES's final mean, or the whole budget if never) / Σ budgets."""
    summary: dict = {}
    for method in scenes[0]["methods"] if scenes else []:
        entries = [scene["methods"][method] for scene in scenes]
        row: dict = {"scenes": len(scenes), "runs": sum(scene["runs"] for scene in scenes),
                     **{key: sum(entry[key] for entry in entries) for key in CLAIM_COUNTS}}
        if all(scene["cma_final_return"] is not None for scene in scenes):
            used = [entry["rollouts_to_cma_final"] or scene["rollouts_per_run"] for entry, scene in zip(entries, scenes)]
            row["scenes_at_most_half_of_cma"] = sum(
                entry["rollouts_to_cma_final"] is not None and 2 * entry["rollouts_to_cma_final"] <= scene["rollouts_per_run"]
                for entry, scene in zip(entries, scenes))
            row["fraction_of_cma_rollouts_summed"] = sum(used) / sum(scene["rollouts_per_run"] for scene in scenes)
        summary[method] = row
    return summary


def _fraction(value: float | None) -> str:
    return "—" if value is None else f"{value:.2f}"


def compare_markdown(table: dict) -> str:
    lines = [f"# compare: {table['study']} study, every method on the same Θ, initial policy, seeds and budget", "",
             "Claims: runs closer than the demonstration / than the initial policy to every relevant via-point "
             "(counted only where contact-free and within the robot's limits), contact-free runs, runs within the limits. Rollouts: until the method's mean best-so-far return reaches CMA-ES's final mean "
             "(— never within the budget), and as a fraction of CMA-ES's rollouts.", ""]
    summary = table.get("summary") or summarize_scenes(table["scenes"])
    if len(table["scenes"]) > 1:
        lines += [f"## Across the {len(table['scenes'])} scenes", "",
                  "| method | closer than demo | closer than initial | contact-free | within limits | scenes at ≤ ½ of CMA-ES's rollouts | "
                  "fraction of CMA-ES's rollouts, summed |", "|---|---|---|---|---|---|---|"]
        for method, row in summary.items():
            claims = [f"{row[key]}/{row['runs']}" for key in CLAIM_COUNTS]
            half = row.get("scenes_at_most_half_of_cma")
            speed = ["—" if half is None else f"{half}/{row['scenes']}", _fraction(row.get("fraction_of_cma_rollouts_summed"))]
            lines.append("| " + " | ".join([method, *claims, *speed]) + " |")
        lines.append("")
    for scene in table["scenes"]:
        runs = scene["runs"]
        lines += [f"## `{Path(scene['scene']).name}` (seed {scene['seed']}, {runs} runs × {scene['rollouts_per_run']} rollouts; "
                  f"initial return {scene['initial_return']:.2f})", "",
                  "| method | closer than demo | closer than initial | contact-free | within limits | final return | rollouts to CMA-ES's final | fraction of CMA-ES's |",
                  "|---|---|---|---|---|---|---|---|"]
        for method, m in scene["methods"].items():
            reach = m["rollouts_to_cma_final"]
            lines.append(f"| {method} | {m['runs_closer_than_demo']}/{runs} | {m['runs_closer_than_initial']}/{runs} | "
                         f"{m['runs_contact_free']}/{runs} | {m['runs_within_limits']}/{runs} | {m['final_return_mean']:.2f} ± {m['final_return_std']:.2f} | "
                         f"{reach if reach is not None else '—'} | {_fraction(None if reach is None else reach / scene['rollouts_per_run'])} |")
        lines.append("")
    return "\n".join(lines)


def _plot(table: dict, path: Path) -> None:
    plt = pyplot()
    scenes = table["scenes"]
    columns = min(3, len(scenes))
    rows = -(-len(scenes) // columns)
    below = rows * columns == len(scenes)  # no empty panel for the legend: it goes below the panels
    legend_room = 0.1 + 0.17 * -(-(len(table["methods"]) + 1) // 3) if below else 0.0  # inches: rows of three entries
    figure, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.2 * rows + legend_room), squeeze=False)
    tab20 = plt.get_cmap("tab20").colors  # the strong ten, then the light ten, reds left out: red is the study rule's
    palette = [c for c in tab20[0::2] + tab20[1::2] if c not in (tab20[6], tab20[7])]
    style = {name: {"color": palette[i % len(palette)], "lw": 1.2} for i, name in enumerate(table["methods"])}
    style.get("cma", {}).update(color="black", lw=1.8, ls="--")
    for axis, scene in zip(axes.flat, scenes):
        for method, curve in scene["curves"].items():
            # the rule the study would use on this scene (its default, or the scene's) stands out; the
            # paper's rule and the baselines keep their weight, the other rules recede
            key = method == scene.get("study_rule") or method in ("paper", *BASELINES)
            width = {"lw": 2.6, "color": STUDY_RULE_COLOUR} if method == scene.get("study_rule") else {} if key else {"lw": 0.9, "alpha": 0.7}
            axis.plot(np.arange(1, len(curve) + 1), curve, label=method, **{**style.get(method, {}), **width})
        if scene["cma_final_return"] is not None:
            axis.axhline(scene["cma_final_return"], color="0.4", ls=":", lw=0.8,
                         label="goal: CMA-ES's final mean return")
        axis.set_title(f"scene {Path(scene['scene']).stem}", fontsize=9)
        axis.set_xlabel("rollouts per run")
        axis.set_ylabel("mean best return so far (eq. 3)")
        final = [c[-1] for c in scene["curves"].values()]
        axis.set_ylim(min(final) - 4, max(final) + 1)
    spare = list(axes.flat)[len(scenes):]
    for axis in spare:
        axis.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    if spare:  # the legend in the empty panels, clear of the curves
        spare[0].legend(handles, labels, loc="upper left", fontsize=8, ncol=2 if len(spare) > 1 else 1, frameon=False)
        figure.tight_layout()
    else:  # below the panels (inside one, it covered the curves)
        figure.legend(handles, labels, loc="lower center", fontsize=8, ncol=3, frameon=False)
        figure.tight_layout(rect=(0, legend_room / figure.get_figheight(), 1, 1))
    save_figure(figure, path)
