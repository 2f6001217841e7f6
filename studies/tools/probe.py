"""Can a scene's claims be met at all? A long search aimed at the claims themselves.

The refinement maximises the learned return (eq. 3); the claims are about closest passes and
contact. Where a rule misses a claim, either no policy of the same Θ meets it (the scene's limit)
or the rule does not find one. The probe tells them apart with CMA-ES (the ``cma`` package) on an
objective made of the claims, from the transferred policy, lexicographic in effect:

    f(Θ) = max_j d*_j(Θ) / d̄_j + [P(Θ) > 0] · (100 + 1000 · P(Θ)) + [E(Θ) > 0] · (10⁴ + 10⁵ · E(Θ))
           + 10⁶ · max(0, drift(Θ) − 10⁻⁶)

- P: the body's penetration of the obstacles, Σ_t Σ_o max(0, −clearance_o(t)) in metres (0 when
  contact-free); any contact costs more than any pass ratio (CMA-ES ranks: every contact-free
  policy ranks above every one in contact), and less penetration is better among those;
- E: how far the motion goes beyond the robot's limits, the largest excess of its limit usage over
  the steps (rest lengths of a continuum module's arc length, fractions of an arm joint's range;
  0 within them); a motion beyond them ranks below every motion within them, as in a study, whose
  claims count a run only where it stays within the limits;
- d*_j: the closest approach of the tracked point to relevant via-point j (the claims' measure),
  d̄_j its target: the smaller of the demonstration's and the initial policy's (``against="both"``,
  the tip study's claims) or the initial policy's (``"initial"``, the tip-locked studies' claims);
- drift: a locked task's largest drift (tip-locked studies only; the claims allow 10⁻⁶).

A policy meets the claims exactly when it is contact-free, within the robot's limits, within the
drift and f < 1 without the penalties: every max ratio below 1. Each restart is one CMA-ES run (restarts in lockstep, one
batched evaluation per generation) with its own seed; the probe reports per restart the best
policy found, whether it meets the claims, and when it first did. A restart that meets them is a
witness: the claim is within reach of Θ. None meeting them in a long budget (thousands of
rollouts, against the refinement's hundreds) is evidence, not proof, that it is not.

``objective="return"`` probes the learned return instead: the same search with −R(Θ)/R(Θ₀) (eq. 3,
relative to the transferred policy's) in place of the pass ratio, the same penalties for contact,
limits and drift, so it looks for the best contact-free return within the limits, and reports
whether that policy meets the claims. Where the claims probe finds witnesses and the return probe's
best policies miss the claims, the learned return's own optimum does not meet them: no rule that
maximises it can, however long it runs.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from kinematics.cache import atomic_write
from studies import registry
from studies.runner import cluster
from studies.tools.compare import cma_seed
from studies.outputs.schema import strict_json
from studies.errors import OptionError
from studies.signals import deferred
from studies.pipeline.problem import Evaluation
from studies.pipeline.refinement import exploration_units
from studies.pipeline.setup import StudySetup, StudySpec

CONTACT_OFFSET = 100.0  # any contact: more than any pass ratio
CONTACT_WEIGHT = 1e3  # per metre of penetration, among policies in contact
LIMITS_OFFSET = 1e4  # any motion beyond the robot's limits: more than any contact
LIMITS_WEIGHT = 1e5  # per unit of limit usage beyond the limits
DRIFT_LIMIT = 1e-6  # the tip-locked claims' drift bound (m and rad)
DRIFT_WEIGHT = 1e6
AGAINST = ("both", "initial", "demo")
OBJECTIVES = ("claims", "return")


@dataclass
class RestartResult:
    seed: int
    meets_claims: bool
    contact_free: bool
    within_limits: bool  # the robot within its limits at every step (a witness must be)
    closest_m: list[float]  # (relevant via-points,) closest approach of the best policy found
    ratio: float  # max_j d*_j / d̄_j of that policy
    penetration_m: float
    drift: float | None  # largest locked-task drift, where there is a lock
    learned_return: float  # its eq. 3 return
    rollouts: int
    first_meeting_rollout: int | None  # 1-based rollout of the restart at which a policy first met the claims
    theta: list[float]  # (dim,) the best policy found: a witness where it meets the claims


@dataclass
class ProbeResult:
    scene: str
    study: str
    objective: str  # what CMA-ES minimised: "claims" (f of the module docstring) or "return"
    against: str
    relevant_viapoints: list[str]
    target_m: list[float]  # d̄_j
    demo_m: list[float]
    initial_m: list[float]
    rollouts_per_restart: int
    restarts: list[RestartResult]

    @property
    def witnesses(self) -> int:
        return sum(r.meets_claims for r in self.restarts)


class ClaimsObjective:
    """f(Θ) of the module docstring, on a study's problem; batched: (B, dim) → (B,)."""

    def __init__(self, setup: StudySetup, against: str, objective: str = "claims"):
        if against not in AGAINST:
            raise OptionError(f"--against must be one of {', '.join(AGAINST)}, got {against!r}")
        if objective not in OBJECTIVES:
            raise OptionError(f"--objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
        problem = setup.problem
        self.objective = objective
        self.initial_return = float(problem.evaluate(problem.policy.encode()[None]).returns[0])
        self.problem = problem
        self.relevant = np.flatnonzero(problem.relevant_viapoints())
        if not len(self.relevant):
            raise OptionError(f"scene {setup.scene.path}: no relevant via-point, so there is no pass claim to probe")
        self.demo = problem.viapoint_distances(setup.demo_tracked)[self.relevant]
        self.initial = problem.viapoint_distances(problem.evaluate(problem.policy.encode()[None]).tracked)[0, self.relevant]
        self.target = {"both": np.minimum(self.demo, self.initial), "initial": self.initial, "demo": self.demo}[against]

    def parts(self, trials: Evaluation) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """Per policy (B,): the worst pass ratio, the penetration (m), contact-free, the excess beyond
        the robot's limits (its limit usage's units; 0 within them), the drift (or None)."""
        problem = self.problem
        closest = problem.viapoint_distances(trials.tracked)[:, self.relevant]
        body = problem.body(trials)
        penetration = sum(np.maximum(0.0, -o.clearance(body)).sum(axis=-1) for o in problem.obstacles)
        penetration = np.broadcast_to(np.asarray(penetration, dtype=float), (len(closest),))
        drift = None
        if trials.drift:  # the largest drift magnitude; names ending in _steps are counts
            drift = np.max([np.asarray(v, dtype=float) for k, v in trials.drift.items() if not k.endswith("_steps")], axis=0)
        low, high = problem.robot.usage_limits
        excess = np.maximum(low - trials.stretch[:, 0], trials.stretch[:, 1] - high)
        beyond = np.where(problem.within_limits(trials), 0.0, np.nan_to_num(excess, nan=1.0))  # > 0 beyond (NaN: 1)
        return (closest / self.target).max(axis=1), penetration, problem.contact_free(body), beyond, drift

    def value(self, trials: Evaluation, ratio: np.ndarray, penetration: np.ndarray, beyond: np.ndarray,
              drift: np.ndarray | None) -> np.ndarray:
        """f (B,): the worst pass ratio, or −R/R(Θ₀) for the return, plus the penalties."""
        excess = 0.0 if drift is None else np.maximum(0.0, drift - DRIFT_LIMIT)
        aim = ratio if self.objective == "claims" else -trials.returns / self.initial_return
        return (aim + np.where(penetration > 0, CONTACT_OFFSET + CONTACT_WEIGHT * penetration, 0.0)
                + np.where(beyond > 0, LIMITS_OFFSET + LIMITS_WEIGHT * beyond, 0.0) + DRIFT_WEIGHT * excess)

    def meets(self, ratio: np.ndarray, free: np.ndarray, beyond: np.ndarray, drift: np.ndarray | None) -> np.ndarray:
        within = True if drift is None else drift <= DRIFT_LIMIT
        return (ratio < 1.0) & free & (beyond == 0) & within


def probe(setup: StudySetup, rollouts: int = 5000, restarts: int = 3, seed: int = 0, step: float = 0.02,
          against: str | None = None, objective: str = "claims", scheduler: str | None = None) -> ProbeResult:
    """CMA-ES on the claims, or on the learned return (``objective``; module docstring): ``restarts``
    runs of ``rollouts`` each, from the transferred policy, initial step ``step`` in exploration units
    (the robot's q_scale for q: a rest length, or 1 rad on an arm; durations for t).
    ``against`` (default: the study's claims): "both" for the tip studies, "initial" for tip-locked ones.
    ``scheduler``: a Dask scheduler whose workers run the restarts, one task each (the same numbers)."""
    if against is None:
        against = "initial" if setup.problem.locked_tip() is not None else "both"
    if rollouts < 1 or restarts < 1 or not (np.isfinite(step) and step > 0):
        raise OptionError(f"the probe needs rollouts ≥ 1, restarts ≥ 1 and a positive step; got {rollouts}, {restarts}, {step}")
    goal = ClaimsObjective(setup, against, objective)
    problem = goal.problem
    seeds = [cma_seed(s) for s in np.random.SeedSequence(seed).spawn(restarts)]
    if scheduler is None:
        best_theta, used, first_meeting = _search(goal, seeds, rollouts, step)
    else:
        with cluster.on_cluster(scheduler, "the probe", "nothing was kept: run the command again") as client:
            found = list(cluster.results(client, _restart_on_worker, [(setup.spec, against, objective, s, rollouts, step) for s in seeds]))
        best_theta, used, first_meeting = np.concatenate([f[0] for f in found]), np.concatenate([f[1] for f in found]), \
            [meeting for f in found for meeting in f[2]]
    final = problem.evaluate(best_theta)
    ratio, penetration, free, beyond, drift = goal.parts(final)
    meets = goal.meets(ratio, free, beyond, drift)
    closest = problem.viapoint_distances(final.tracked)[:, goal.relevant]
    learned = problem.weigh(final.tracked, final.rewards)
    results = [
        RestartResult(seeds[r], bool(meets[r]), bool(free[r]), bool(beyond[r] == 0), closest[r].tolist(), float(ratio[r]), float(penetration[r]),
                      None if drift is None else float(drift[r]), float(learned[r]), int(used[r]), first_meeting[r],
                      best_theta[r].tolist())
        for r in range(restarts)
    ]
    names = [problem.viapoints[j].name for j in goal.relevant]
    return ProbeResult(str(setup.scene.path), setup.spec.study, goal.objective, against, names, goal.target.tolist(), goal.demo.tolist(),
                       goal.initial.tolist(), rollouts, results)


def _search(goal: ClaimsObjective, seeds: list[int], rollouts: int, step: float) -> tuple[np.ndarray, np.ndarray, list[int | None]]:
    """One CMA-ES run per seed, in lockstep (one batched evaluation per generation): the best Θ of
    each (R, dim), its rollouts (R,) and the 1-based rollout at which it first met the claims (or None)."""
    import cma  # on first use (start-up time)

    problem = goal.problem
    restarts = len(seeds)
    theta0 = problem.policy.encode()
    # each restart its own random stream (numpy's global one, which the option "seed" seeds, would be
    # shared by the restarts in lockstep: a restart's numbers would depend on the others)
    strategies = [cma.CMAEvolutionStrategy(theta0, step, {"CMA_stds": exploration_units(problem), "randn": np.random.RandomState(s).randn,
                                                          "seed": np.nan, "verbose": -9}) for s in seeds]
    used = np.zeros(restarts, dtype=int)
    first_meeting: list[int | None] = [None] * restarts
    best_value = np.full(restarts, np.inf)
    best_theta = np.tile(theta0, (restarts, 1))
    while used.min() < rollouts:
        active = [r for r in range(restarts) if used[r] < rollouts]
        population = [np.array(strategies[r].ask()) for r in active]
        sizes = [len(p) for p in population]
        trials = problem.evaluate(np.concatenate(population))
        ratio, penetration, free, beyond, drift = goal.parts(trials)
        values = goal.value(trials, ratio, penetration, beyond, drift)
        meets = goal.meets(ratio, free, beyond, drift)
        start = 0
        for r, candidates, size in zip(active, population, sizes):
            part = slice(start, start + size)
            strategies[r].tell(list(candidates), list(values[part]))
            take = min(size, rollouts - used[r])  # rollouts beyond the budget are told but not counted
            counted = values[part][:take]
            if first_meeting[r] is None and meets[part][:take].any():
                first_meeting[r] = int(used[r] + np.argmax(meets[part][:take])) + 1
            winner = int(np.argmin(counted))
            if counted[winner] < best_value[r]:
                best_value[r], best_theta[r] = counted[winner], candidates[winner]
            used[r] += take
            start += size
    return best_theta, used, first_meeting


def _restart_on_worker(spec: StudySpec, against: str, objective: str, seed: int, rollouts: int,
                       step: float) -> tuple[np.ndarray, np.ndarray, list[int | None]]:
    """One restart (:func:`_search`) on a Dask worker, the setup made there."""
    return _search(ClaimsObjective(registry.get(spec.study).setup(spec), against, objective), [seed], rollouts, step)


def write_probe(result: ProbeResult, out: Path) -> None:
    """probe.json and probe.md in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with deferred():  # both files of one probe
        atomic_write(out / "probe.json", strict_json({**asdict(result), "witnesses": result.witnesses}, indent=2).encode())
        atomic_write(out / "probe.md", probe_markdown(result).encode())


def probe_markdown(result: ProbeResult) -> str:
    mm = lambda values: ", ".join(f"{1000 * v:.2f}" for v in values)  # noqa: E731
    lines = [
        f"# {'claims' if result.objective == 'claims' else 'learned-return'} probe: {result.study} study, `{result.scene}`",
        "",
        *([] if result.objective == "claims" else
          ["CMA-ES maximised the learned return (contact-free and within the limits first); the rows say whether "
           "the best policy of each restart meets the claims.", ""]),
        f"Relevant via-points {', '.join(result.relevant_viapoints)}: targets {mm(result.target_m)} mm "
        f"(against {result.against}; demonstration {mm(result.demo_m)}, initial policy {mm(result.initial_m)}).",
        f"**{result.witnesses} of {len(result.restarts)} restarts met every claim** in {result.rollouts_per_restart} rollouts each.",
        "",
        "| restart seed | meets the claims | first met at rollout | closest passes (mm) | worst ratio | contact-free | within limits | learned return |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in result.restarts:
        lines.append(f"| {r.seed} | {'yes' if r.meets_claims else 'no'} | {r.first_meeting_rollout or '—'} | {mm(r.closest_m)} | "
                     f"{r.ratio:.3f} | {'yes' if r.contact_free else 'no'} | {'yes' if r.within_limits else 'no'} | {r.learned_return:.2f} |")
    return "\n".join(lines) + "\n"
