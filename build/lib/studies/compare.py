"""Does the context-dependent reward help, and how does reward-weighted EM compare with CMA-ES?

On one scene, with the same policy parameters Θ, the same transferred initial policy and the same
budget of rollouts per run:

- ``paper``: reward-weighted EM (eq. 3) on the learned, context-dependent return;
- ``uniform``: the same search on a uniform, context-free weighting of the same candidates
  (R = Σ_i Σ_j r_ij: every candidate counts everywhere, the irrelevant via-point too);
- ``cma``: CMA-ES (the ``cma`` package, ask/tell on Θ) on the paper's return.

Every trial is scored with the paper's return for the curves and the table, whatever drove the
search; a run's final policy is the best it found by its own objective.
"""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import numpy as np

import cma
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from studies.io import atomic_write  # noqa: E402
from studies.problem import Evaluation, Problem  # noqa: E402
from studies.refinement import Refinement, exploration_units  # noqa: E402
from studies.setup import StudyDefinition, StudySpec  # noqa: E402

METHODS = ("paper", "uniform", "cma")


class UniformProfile:
    """The ablation's weighting: every candidate weighs 1 at every step (context-free)."""

    def __init__(self, profile):
        self.profile = np.ones_like(profile.profile)
        self.n_components = 0

    def weigh(self, rewards: np.ndarray, context=None) -> np.ndarray:
        return np.sum(rewards, axis=(-2, -1))


def paper_returns(problem: Problem, trials: Evaluation) -> np.ndarray:
    return problem.weigh(trials.tracked, trials.rewards)


def _reward_weighted_em(problem: Problem, scoring: Problem, settings, seeds) -> tuple[np.ndarray, np.ndarray]:
    refinement = Refinement(problem, settings, seeds)
    scores = np.empty((settings.runs, settings.iterations))
    while not refinement.done:
        trials = refinement.step()
        scores[:, refinement.iteration - 1] = paper_returns(scoring, trials)
    return scores, refinement.search.best[0]


def _cma_es(problem: Problem, settings, seeds) -> tuple[np.ndarray, np.ndarray]:
    theta0 = problem.policy.encode()
    stds = settings.initial_exploration * exploration_units(problem)
    strategies = [
        cma.CMAEvolutionStrategy(theta0, 1.0, {"CMA_stds": stds, "seed": int(s.generate_state(1)[0]) % (2**31 - 1) + 1,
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
        returns = paper_returns(problem, trials).reshape(settings.runs, size)
        for es, candidates, values in zip(strategies, population, returns):
            es.tell(list(candidates), list(-values))
        take = min(size, settings.iterations - used)
        scores[:, used : used + take] = returns[:, :take]
        improved = returns[:, :take].max(axis=1) > best_score
        winners = np.argmax(returns[:, :take], axis=1)
        best[improved] = np.stack(population)[improved, winners[improved]]
        best_score = np.maximum(best_score, returns[:, :take].max(axis=1))
        used += take
    return scores, best


def rollouts_to_reach(best_so_far_mean: np.ndarray, target: float) -> int | None:
    """First rollout (1-based) at which the mean best-so-far return reaches ``target``, or None."""
    reached = np.flatnonzero(best_so_far_mean >= target)
    return int(reached[0]) + 1 if reached.size else None


def run_compare(study: StudyDefinition, spec: StudySpec, out: Path, quiet: bool = False) -> dict:
    """Run the three methods and write compare.json, compare.md and compare.png into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    setup = study.build_setup(spec)
    problem, settings = setup.problem, setup.settings
    initial_return = float(problem.evaluate(problem.policy.encode()[None]).returns[0])
    results = {}
    for method in METHODS:
        start = time.perf_counter()
        seeds = np.random.SeedSequence(spec.seed).spawn(settings.runs)
        if method == "cma":
            scores, best = _cma_es(problem, settings, seeds)
        else:
            search_problem = problem if method == "paper" else problem.with_profile(UniformProfile(problem.profile))
            scores, best = _reward_weighted_em(search_problem, problem, settings, seeds)
        final = problem.evaluate(best)
        best_so_far = np.maximum.accumulate(np.maximum(scores, initial_return), axis=1)
        results[method] = {
            "seconds": time.perf_counter() - start,
            "final": paper_returns(problem, final),
            "curve": best_so_far.mean(axis=0),
            "curve_std": best_so_far.std(axis=0),
            "contact_free": problem.contact_free(final.body),
            "distance": problem.viapoint_distances(final.tracked),
        }
        if not quiet:
            print(f"{method}: final return {results[method]['final'].mean():.2f} ± {results[method]['final'].std():.2f}")
    paper_final = results["paper"]["final"].mean()
    cma_final = results["cma"]["final"].mean()
    names = [v.name for v in problem.viapoints]
    table = {
        "study": spec.study, "scene": str(setup.scene.path), "seed": spec.seed, "runs": settings.runs,
        "rollouts_per_run": settings.iterations, "initial_return": initial_return, "methods": {},
        "goal": {
            "target": "the CMA-ES final return (mean over runs)",
            "cma_final_return": float(cma_final),
            "rollouts_paper": rollouts_to_reach(results["paper"]["curve"], cma_final),
            "rollouts_cma": rollouts_to_reach(results["cma"]["curve"], cma_final),
        },
    }
    improvement_target = initial_return + 0.95 * (paper_final - initial_return)
    for method, r in results.items():
        table["methods"][method] = {
            "final_return_mean": float(r["final"].mean()), "final_return_std": float(r["final"].std()),
            "rollouts_to_95pct_of_paper_final": rollouts_to_reach(r["curve"], 0.95 * paper_final),
            # The return carries ~N·1 of obstacle reward for any contact-free motion, so 95% of it is
            # reached at once; 95% of the paper's *improvement* over the initial policy tells more.
            "rollouts_to_95pct_of_paper_improvement": rollouts_to_reach(r["curve"], improvement_target),
            "contact_free_runs": int(r["contact_free"].sum()),
            "closest_approach_median_m": dict(zip(names, np.median(r["distance"], axis=0).round(5).tolist())),
            "seconds": round(r["seconds"], 2),
        }
    goal = table["goal"]
    goal["met"] = goal["rollouts_paper"] is not None and (goal["rollouts_cma"] is None or goal["rollouts_paper"] < goal["rollouts_cma"])
    atomic_write(out / "compare.json", json.dumps(table, indent=2).encode())
    atomic_write(out / "compare.md", compare_markdown(table).encode())
    _plot(results, out / "compare.png", settings.iterations)
    return table


def compare_markdown(table: dict) -> str:
    names = list(next(iter(table["methods"].values()))["closest_approach_median_m"])
    lines = [
        f"# compare: {table['runs']} runs × {table['rollouts_per_run']} rollouts, seed {table['seed']}",
        "",
        f"Scene `{table['scene']}`; initial (transferred) policy return {table['initial_return']:.2f}; every return below is the paper's (eq. 3).",
        "",
        "| method | final return (mean ± std) | rollouts to 95% of the paper's final | rollouts to 95% of the paper's improvement | contact-free runs | "
        + " | ".join(f"closest approach {n}, median (mm)" for n in names) + " |",
        "|---|---|---|---|---|" + "---|" * len(names),
    ]
    for method, m in table["methods"].items():
        reach = m["rollouts_to_95pct_of_paper_final"]
        gain = m["rollouts_to_95pct_of_paper_improvement"]
        lines.append(
            f"| {method} | {m['final_return_mean']:.2f} ± {m['final_return_std']:.2f} | {reach if reach else 'never'} | "
            f"{gain if gain else 'never'} | "
            f"{m['contact_free_runs']}/{table['runs']} | " + " | ".join(f"{1e3 * m['closest_approach_median_m'][n]:.1f}" for n in names) + " |"
        )
    g = table["goal"]
    lines += ["", f"Goal (the CMA-ES final return, {g['cma_final_return']:.2f}): reached by the paper's method after "
              f"{g['rollouts_paper'] or 'never'} rollouts, by CMA-ES after {g['rollouts_cma'] or 'never'}: "
              f"{'met' if g['met'] else 'not met'}."]
    return "\n".join(lines) + "\n"


def _plot(results: dict, path: Path, budget: int) -> None:
    figure, axis = plt.subplots(figsize=(6, 3.5))
    rollouts = np.arange(1, budget + 1)
    for method, r in results.items():
        axis.plot(rollouts, r["curve"], label=method)
        axis.fill_between(rollouts, r["curve"] - r["curve_std"], r["curve"] + r["curve_std"], alpha=0.2)
    axis.set_xlabel("rollouts per run")
    axis.set_ylabel("best return so far (eq. 3)")
    axis.legend()
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    atomic_write(path, buffer.getvalue())
