"""End-to-end studies: outputs, the rerun recording read back, reproducibility, the paper's claims."""

import json
import subprocess
import sys

import numpy as np
import pytest
from rerun.chunk import RrdReader

from studies import registry
from studies.cli import main, parse_viapoints
from studies.builtin.generalize import GeneralizeOptions
from studies.outputs.recording import count_trials
from studies.errors import SceneError
from studies.pipeline.rule import parse_rule
from studies.pipeline.setup import StudySpec
from studies.runner import run as runner
from recount import recount


def run_study(spec, out, **options):
    return runner.run_study(registry.get(spec.study), spec, out, **options)


@pytest.fixture(scope="module")
def small_tip(tmp_path_factory):
    out = tmp_path_factory.mktemp("tip")
    summary = run_study(StudySpec("tip", runs=3, iterations=12, seed=5), out, rrd=True, quiet=True)
    return out, summary


@pytest.mark.slow
def test_study_writes_every_output(small_tip):
    out, summary = small_tip
    for name in ("summary.json", "results.npz", "report.md", "returns.png", "rewards.png", "motion.png", "policy.png", "trials.rrd"):
        assert (out / name).stat().st_size > 0
    assert "`trials.rrd` (rerun)" in (out / "report.md").read_text()
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["return"]["final"] == summary.returns.final
    assert on_disk["partial"] is False and len(on_disk["return"]["curve_mean"]) == 12
    assert on_disk["candidates"] == ["viapoint_1", "viapoint_2", "viapoint_3", "obstacle"]
    timings = on_disk["timings_s"]
    assert sorted(timings) == ["outputs", "refinement", "setup"] and min(timings.values()) > 0
    assert sum(timings.values()) == pytest.approx(on_disk["wall_time_s"], abs=2e-3)
    with np.load(out / "results.npz") as results:
        assert results["final_q"].shape == (3, 200, 9) and results["curve"].shape == (3, 12)


@pytest.mark.slow
def test_recording_holds_every_trial(small_tip):
    out, _ = small_tip
    counts = count_trials(out / "trials.rrd")
    assert sorted(counts) == [f"/runs/{b:02d}/return" for b in range(3)]
    assert sum(counts.values()) == 3 * 12


@pytest.mark.slow
def test_recorded_returns_are_the_study_returns(small_tip):
    from rerun.chunk import RrdReader

    out, summary = small_tip
    curve = np.load(out / "results.npz")["curve"]
    assert curve.shape == (3, 12)
    rows: dict[str, list] = {}
    for chunk in RrdReader(out / "trials.rrd").stream():
        if chunk.entity_path.startswith("/runs/") and chunk.entity_path.endswith("/return") and chunk.timeline_names:
            table = chunk.to_record_batch().to_pydict()
            column = next(k for k in table if k.endswith("scalars"))
            rows.setdefault(chunk.entity_path, []).extend(zip(table["iteration"], np.ravel(table[column]), strict=True))
    assert sorted(rows) == [f"/runs/{run:02d}/return" for run in range(3)]  # every run found, none other
    for run in range(3):
        iterations, returns = zip(*sorted(rows[f"/runs/{run:02d}/return"]), strict=True)
        assert list(iterations) == list(range(12))  # one row per iteration, none twice
        np.testing.assert_allclose(returns, curve[run])


def recorded_means(path) -> dict[str, dict[int, np.ndarray]]:
    """runs/<b>/mean of a recording: entity → {iteration: dots (M, 3)}."""
    means: dict[str, dict[int, np.ndarray]] = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.endswith("/mean") and "iteration" in chunk.timeline_names:
            table = chunk.to_record_batch().to_pydict()
            column = next(k for k in table if k.endswith("positions"))
            for iteration, dots in zip(table["iteration"], table[column], strict=True):
                means.setdefault(chunk.entity_path, {})[iteration] = np.array(dots)
    return means


@pytest.mark.slow
def test_recording_draws_the_mean_each_trial_was_sampled_around(tmp_path):
    """runs/<b>/mean at every MEAN_EVERY-th iteration: the path of the rollout of the Θ̂ that iteration's
    trial was drawn around; at iteration 0 the transferred policy's (every run's), at MEAN_EVERY that of
    a refinement replayed to before that trial (not after it)."""
    from studies.outputs.recording import MEAN_DOTS
    from studies.outputs.trial_log import MEAN_EVERY
    from studies.pipeline.refinement import Refinement

    spec = StudySpec("tip", runs=2, iterations=MEAN_EVERY + 2, seed=5)
    run_study(spec, tmp_path, rrd=True, figures=False, quiet=True)
    means = recorded_means(tmp_path / "trials.rrd")
    assert sorted(means) == [f"/runs/{b:02d}/mean" for b in range(2)]
    assert all(sorted(m) == [0, MEAN_EVERY] for m in means.values())
    initial = np.load(tmp_path / "results.npz")["initial_tracked"]
    dots = np.unique(np.linspace(0, len(initial) - 1, MEAN_DOTS).round().astype(int))
    setup = registry.get("tip").setup(spec)
    refinement = Refinement(setup.problem, setup.settings, np.random.SeedSequence(5).spawn(2))
    for _ in range(MEAN_EVERY):
        refinement.step()
    before = refinement.sampling_mean().tracked[:, dots]
    refinement.step()
    after = refinement.sampling_mean().tracked[:, dots]
    assert np.abs(before - after).max() > 1e-3  # that trial moved a mean: the two can be told apart
    for b in range(2):
        np.testing.assert_allclose(means[f"/runs/{b:02d}/mean"][0], initial[dots], atol=1e-6)  # float32
        np.testing.assert_allclose(means[f"/runs/{b:02d}/mean"][MEAN_EVERY], before[b], atol=1e-6)


def test_trial_log_blocks_put_back_every_mean_whatever_the_blocks_bounds(tmp_path):
    """Blocks of 25 iterations and a last short one, written and read back: the means (every MEAN_EVERY-th
    iteration) come back, each in its iteration's record, and the other records hold none."""
    from types import SimpleNamespace

    from studies.outputs.trial_log import TrialBlocks, TrialLayout, TrialLog, write_block

    layout = TrialLayout(np.linspace(0, 1, 5), body_points=4, candidates=3, snapshots=2)
    log = TrialLog(np.arange(2), layout, capacity=25)
    rng = np.random.default_rng(0)
    trials = SimpleNamespace(tracked=np.zeros((2, 5, 3)), rewards=np.zeros((2, 5, 3)), returns=np.zeros(2))
    given, blocks = {}, []
    for iteration in range(57):
        if log.wants_mean(iteration):
            given[iteration] = rng.random((2, 5, 3))
            log.add_mean(iteration, given[iteration])
        log.add(iteration, trials, np.zeros((2, 2, 4, 3)))
        if log.full or iteration == 56:
            start, records = log.take()
            write_block(tmp_path / f"block_{start}.npy", "stamp", records)
            blocks.append((start, tmp_path / f"block_{start}.npy"))
    assert [start for start, _ in blocks] == [0, 25, 50] and sorted(given) == [0, 20, 40]
    records = np.concatenate([r for _, r in TrialBlocks(layout, [(np.arange(2), blocks)], 57).groups()])
    for iteration in range(57):
        expected = given[iteration][:, layout.mean_steps].astype(np.float32) if iteration in given else np.zeros((2, 5, 3))
        np.testing.assert_array_equal(records[:, iteration]["mean"], expected)


THREE_D = {"LineStrips3D", "Points3D", "Ellipsoids3D", "Transform3D"}  # archetypes a 3-D view draws


def read_blueprint(path) -> dict:
    """The default blueprint stored in an rrd file, as plain values: ``views`` (each with its kind,
    name, origin, queries, eye and the name of the tab it is in), ``tabs`` (names, in order),
    ``active_tab``, ``time_panel`` (its timeline) and ``blueprint_panel`` (its state)."""
    reader = RrdReader(path)
    values: dict[str, dict] = {}
    for chunk in reader.stream(store=reader.blueprints()[0]):
        batch = chunk.to_record_batch()
        record = values.setdefault(chunk.entity_path.lstrip("/"), {})
        for name in batch.schema.names:
            if ":" in name and not name.startswith("rerun."):
                record[name.split(":")[-1]] = batch.column(name).to_pylist()[-1]

    def view(key: str, tab: str) -> dict:
        own = values[key]
        return {"kind": own["class_identifier"][0], "name": own["display_name"][0], "origin": own["space_origin"][0],
                "queries": values[key + "/ViewContents"]["query"], "eye": values.get(key + "/EyeControls3D"), "tab": tab}

    def views_in(key: str, tab: str) -> list[dict]:
        if key.startswith("view/"):
            return [view(key, tab)]
        return [v for child in values[key]["contents"] for v in views_in(child, tab)]

    root = values["viewport"]["root_container"]
    tabs_key = next(k for k, v in values.items() if v.get("container_kind") == [1])  # the Tabs container
    assert root is not None and values[tabs_key].get("contents")
    tabs = [values[child]["display_name"][0] for child in values[tabs_key]["contents"]]
    return {"views": [v for child, name in zip(values[tabs_key]["contents"], tabs) for v in views_in(child, name)],
            "tabs": tabs, "active_tab": values[values[tabs_key]["active_tab"][0]]["display_name"][0],
            "time_panel": values["time_panel"]["timeline"][0], "blueprint_panel": values["blueprint_panel"]["state"][0]}


def query_matches(query: str, entity: str, origin: str) -> bool:
    """rerun 0.41's matching: an exact path or a trailing /** (paths from the root, $origin substituted)."""
    path = "/" + query.lstrip("+- ").replace("$origin", origin).strip("/ ")
    if path.endswith("/**"):
        prefix = path[:-3].rstrip("/")
        return entity == prefix or entity.startswith(prefix + "/")
    return entity == path


def in_view(view: dict, entity: str) -> bool:
    """Selected by an inclusion and by no exclusion (a query that starts with "-")."""
    queries = view["queries"]
    return (any(query_matches(q, entity, view["origin"]) for q in queries if not q.startswith("-"))
            and not any(query_matches(q, entity, view["origin"]) for q in queries if q.startswith("-")))


def test_view_membership_honours_exclusions():
    view = {"origin": "/", "queries": ["runs/**", "- runs/01/**"]}
    assert in_view(view, "/runs/00/tracked") and not in_view(view, "/runs/01/tracked") and not in_view(view, "/scene/obstacle")
    assert not query_matches("runs/*/tracked", "/runs/00/tracked", "/")  # rerun 0.41 matches no wildcard inside a path


@pytest.mark.slow
def test_recording_blueprint_shows_every_entity_in_a_view_of_its_timeline(small_tip):
    """Every query is one rerun 0.41 matches; the timelines are in tabs named after them; every entity
    logged on a timeline is in a view of that timeline's tab, and in no view of another's; every static
    entity (the scene, the demonstration) is in every 3-D view; a 3-D view shows 3-D entities, a time
    series view scalars; a text view shows a static hint that names its tab's timeline; the 3-D views are
    framed on the robot's workspace."""
    out, _ = small_tip
    blueprint = read_blueprint(out / "trials.rrd")
    views = blueprint["views"]
    timelines: dict[str, set] = {}  # entity → the timelines it is logged on (empty: static)
    kinds: dict[str, set] = {}  # entity → its archetypes
    positions = []
    texts: dict[str, str] = {}  # entity → its text document
    for chunk in RrdReader(out / "trials.rrd").stream():
        if chunk.entity_path.startswith("/__"):
            continue
        timelines.setdefault(chunk.entity_path, set()).update(chunk.timeline_names)
        names = chunk.to_record_batch().schema.names
        kinds.setdefault(chunk.entity_path, set()).update(n.split(":")[0] for n in names if ":" in n)
        if any(n.startswith("TextDocument:") and n.endswith("text") for n in names):
            table = chunk.to_record_batch().to_pydict()
            texts[chunk.entity_path] = str(np.ravel(table[next(n for n in names if n.startswith("TextDocument:") and n.endswith("text"))])[0])
        if chunk.entity_path.startswith("/motion/") and any(n.endswith("strips") for n in names):
            table = chunk.to_record_batch().to_pydict()
            positions += [p for row in table[next(n for n in names if n.endswith("strips"))] for strip in row for p in strip]
    for view in views:
        for query in view["queries"]:
            body = query.lstrip("+- ")
            assert "*" not in body.replace("/**", "") and body.count("**") <= 1 and (body.endswith("/**") or "**" not in body), query
    assert {f"/runs/{b:02d}/tracked" for b in range(3)} | {f"/runs/{b:02d}/return" for b in range(3)} <= set(timelines)
    # two tabs, one per timeline, named after it; the viewer opens on the trials, with the time panel on their timeline
    assert [tab.split()[0] for tab in blueprint["tabs"]] == ["iteration", "step"]
    assert all(tab.split()[1] == "timeline:" for tab in blueprint["tabs"])
    assert blueprint["active_tab"] == blueprint["tabs"][0] and blueprint["time_panel"] == "iteration"
    assert blueprint["blueprint_panel"] == 3  # expanded: a run can be picked there
    for view in views:
        timeline = view["tab"].split()[0]
        shown = [e for e in timelines if in_view(view, e)]
        assert shown, view["name"]
        assert all(timelines[e] <= {timeline} for e in shown), (view["name"], [e for e in shown if not timelines[e] <= {timeline}])
        if view["kind"] == "TextDocument":  # a hint, static, that says which timeline the tab needs
            assert shown and all(not timelines[e] and f"`{timeline}` timeline" in texts[e] for e in shown), view["name"]
            continue
        drawable = [e for e in shown if kinds[e] & ({"Scalars"} if view["kind"] == "TimeSeries" else THREE_D)]
        assert any(timelines[e] for e in drawable), view["name"]  # something of its own timeline to draw
        if view["kind"] == "3D":
            assert all(in_view(view, e) for e in timelines if not timelines[e] and kinds[e] & THREE_D), view["name"]  # the whole scene
            eye = view["eye"]
            positions_ = np.array(positions)
            assert eye is not None and np.all(np.array(eye["look_target"][0]) >= positions_.min(axis=0) - 0.05)
            assert np.all(np.array(eye["look_target"][0]) <= positions_.max(axis=0) + 0.05)
    for entity, on in timelines.items():
        for timeline in on:
            assert any(in_view(v, entity) for v in views if v["tab"].split()[0] == timeline), entity
    assert {v["kind"] for v in views} == {"3D", "TimeSeries", "TextDocument"}
    assert any(v["kind"] == "TextDocument" and v["tab"].startswith("step") for v in views)  # the tab that opens empty says why
    assert not any(e.startswith("/scene") for e in timelines if timelines[e])  # the scene is static


@pytest.mark.slow
@pytest.mark.parametrize("rule", ["paper", "tip_locked", "tip"])  # eq. 3; relative credit of whole trials with mirrored trials, the pass guard and shaped exploration; per phase with mean trials and the adaptive floor
def test_same_seed_same_numbers_any_jobs(tmp_path, rule):
    spec = StudySpec("tip", runs=4, iterations=10, seed=3, rule=rule)
    one = run_study(spec, tmp_path / "a", rrd=False, figures=False, quiet=True)
    two = run_study(spec, tmp_path / "b", rrd=False, figures=False, jobs=2, quiet=True)
    again = run_study(spec, tmp_path / "c", rrd=False, figures=False, quiet=True)
    for key in ("returns", "viapoint_distance", "contact_free"):
        assert getattr(one, key) == getattr(two, key) == getattr(again, key)
    assert one.update_rule == parse_rule(rule).settings()


@pytest.mark.slow
def test_tip_study_shows_the_papers_claims(tmp_path):
    """Default scene, 30 runs × 300 iterations (Sections IV-A, IV-B)."""
    s = run_study(StudySpec("tip"), tmp_path, rrd=False, figures=False, quiet=True, jobs=2)  # the same numbers for any --jobs
    c = s.claims
    names = s.candidates
    assert s.reward_profile_max[names.index("viapoint_1")] < 0.05
    assert min(s.reward_profile_max[names.index(v)] for v in ("viapoint_2", "viapoint_3")) > 0.2
    assert c.relevant_viapoints == ["viapoint_2", "viapoint_3"]
    assert s.contact_free.demo and c.initial_contact_steps > 0  # as in Fig. 3
    counted = recount(tmp_path)  # from results.npz with plain numpy, not the project's counting
    assert counted == {key: getattr(c, key) for key in counted}
    assert counted["runs_improved"] == 30 and counted["runs_contact_free"] == 30 and counted["runs_within_limits"] == 30
    assert counted["runs_closer_than_demo"] >= 27 and counted["runs_closer_than_initial"] >= 27


@pytest.mark.slow
def test_generalize_shows_the_papers_claims(tmp_path):
    """The three displaced via-point sets of the scene (Section IV-C)."""
    assert main(["study", "generalize", "--out", str(tmp_path), "--no-rrd", "--no-figures", "--quiet", "--jobs", "2"]) == 0
    top = json.loads((tmp_path / "summary.json").read_text())
    assert len(top["sets"]) == 3
    for k, s in enumerate(top["sets"], start=1):
        counted = recount(tmp_path / f"set_{k}")  # from results.npz with plain numpy, not the project's counting
        assert counted == {key: s["claims"][key] for key in counted}
        assert counted["runs_improved"] == 30 and counted["runs_contact_free"] == 30 and counted["runs_within_limits"] == 30
        assert counted["runs_closer_than_demo"] >= 27 and counted["runs_closer_than_initial"] >= 27
    report = (tmp_path / "report.md").read_text()
    assert report.count("](set_") == 3 and "No figures (--no-figures)" in report
    set_report = (tmp_path / "set_1" / "report.md").read_text()
    assert "trials.rrd" not in set_report and "--no-rrd" in set_report  # no link to a recording that was not written
    assert f"{np.mean(top['sets'][1]['return']['final']):.2f} ±" in report


def test_viapoint_string():
    assert parse_viapoints("1,2,3; 4,5,6") == ((1.0, 2.0, 3.0), (4.0, 5.0, 6.0))
    with pytest.raises(ValueError, match="point 2"):
        parse_viapoints("1,2,3;4,5")


@pytest.mark.slow  # the command in a new process
def test_console_command_reports_bad_input_in_one_line(tmp_path):
    scene = tmp_path / "bad.toml"
    scene.write_text('name = "x"\n[rewards]\nalfa = 3\n')
    result = subprocess.run(
        [sys.executable, "-m", "studies.cli", "study", "tip", "--scene", str(scene), "--quiet"],
        capture_output=True, text=True,
    )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr


def test_demonstration_return_uses_the_study_candidates():
    from policy import ViaPointReward, evaluate_rewards
    tip = registry.get("tip").setup(StudySpec("tip"))
    np.testing.assert_allclose(tip.demo_return, tip.problem.profile.weigh(tip.demo_rewards.rewards), rtol=1e-12)
    displaced = ((-0.10, -0.30, 0.95), (0.36, -0.10, 0.74), (0.30, 0.22, 0.64))
    moved = registry.get("generalize").setup(StudySpec("generalize", options=GeneralizeOptions(viapoints=displaced)))
    demo = moved.demo_rewards
    candidates = [ViaPointReward(np.array(p), 20.0) for p in displaced] + [demo.candidates[-1]]
    expected = moved.problem.profile.weigh(evaluate_rewards(candidates, demo.tool, demo.link_points))
    np.testing.assert_allclose(moved.demo_return, expected, rtol=1e-12)
    assert abs(moved.demo_return - tip.demo_return) > 0.5


def test_the_refinement_loop_tells_its_callbacks_every_iteration_and_checkpoint():
    """Refinement.run: each iteration's beginning, the trials of every iteration in order (the curve's
    columns), the progress every k iterations and once more where it ends (with the iteration of the
    one before), and a stop asked before each iteration."""
    from studies.pipeline.refinement import Refinement

    setup = registry.get("tip").setup(StudySpec("tip", runs=2, iterations=12, seed=1))
    refinement, told, saved, began = Refinement(setup.problem, setup.settings, np.random.SeedSequence(1).spawn(2)), [], [], []
    refinement.run(lambda iteration, trials: told.append((iteration, trials.returns)),
                   lambda progress, since: saved.append((since, progress.iteration)), checkpoint_every=5,
                   stop=lambda: refinement.iteration >= 7, before=lambda iteration: began.append((iteration, refinement.iteration)))
    assert [iteration for iteration, _ in told] == list(range(7)) and saved == [(0, 5), (5, 7)]
    assert began == [(i, i) for i in range(7)]  # as each iteration begins, before its step
    np.testing.assert_array_equal(np.stack([returns for _, returns in told], axis=1), refinement.curve[:, :7])
    refinement.run(checkpoint=lambda progress, since: saved.append((since, progress.iteration)), checkpoint_every=5)
    assert saved[2:] == [(7, 12)] and refinement.done  # (12 - 7 < 5: only the last)
    refinement.run(checkpoint=lambda progress, since: saved.append((since, progress.iteration)))
    assert len(saved) == 3  # nothing done, nothing saved


@pytest.mark.parametrize("rule", ["paper+weighting=exponential+relative=true", "tip", "tip_locked"])
def test_relative_rules_continue_bit_for_bit_from_a_checkpoint(rule):
    """The relative credit's reference (the initial policy's terms) is recomputed by a resumed
    refinement: 6 + 6 iterations from a checkpoint give the numbers of 12 straight."""
    from dataclasses import replace

    from studies.pipeline.refinement import Refinement

    setup = registry.get("tip").setup(StudySpec("tip", runs=3, iterations=12, seed=5))
    settings = replace(setup.settings, rule=parse_rule(rule))
    seeds = np.random.SeedSequence(5).spawn(3)
    straight = Refinement(setup.problem, settings, seeds)
    straight.run()
    first, saved = Refinement(setup.problem, settings, seeds), []
    first.run(checkpoint=lambda progress, since: saved.append(progress), stop=lambda: first.iteration >= 6)
    assert [progress.iteration for progress in saved] == [6]  # stopped: its progress handed out once, as it ends
    resumed = Refinement(setup.problem, settings, seeds, progress=saved[0])
    resumed.run()
    np.testing.assert_array_equal(resumed.curve, straight.curve)
    np.testing.assert_array_equal(resumed.search.best[0], straight.search.best[0])
    # and the ranking is not the return: the best trial by relative credit is what a run keeps
    best = straight.problem.evaluate(straight.search.best[0])
    ranked, _ = straight.ranking(best)
    np.testing.assert_array_equal(ranked, straight.search.best[1])
    assert np.all(np.abs(ranked - best.returns) > 100)  # credit relative to the initial policy, not the ~200 of eq. 3


@pytest.mark.parametrize("study", ["tip", "midpoint"])
def test_pass_terms_are_the_closest_approach_reward_times_the_profile_mass(study):
    """A straight path past via-point 2 at h = 4 mm, closest at step 60: its pass term is
    m_2 exp(−α h) in closed form, and the phase whose window holds step 60 has m_i2 exp(−α h)."""
    setup = registry.get(study).setup(StudySpec(study, runs=2, iterations=2, seed=1))
    problem = setup.problem
    via = problem.viapoints[1]
    n = len(problem.t)
    normal, along, h = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), 0.004
    path = via.point + h * normal + np.outer((np.arange(n) - 60) * 1e-3, along)  # (N, 3), 1 mm per step
    whole, phases = problem.pass_terms(path[None])
    column = [c.name for c in problem.candidates].index(via.name)
    mass = problem.profile.profile[:, column].sum()
    assert whole[0, 1] == pytest.approx(mass * np.exp(-via.alpha * h), rel=1e-12)
    windows = np.cumsum(problem.phase_weights, axis=1) if problem.time_coupled else problem.phase_weights
    masses = windows @ problem.profile.profile[:, column]
    holds = windows[:, 60] >= 0.5 * windows.max(axis=1)
    np.testing.assert_allclose(phases[0, holds, 1], masses[holds] * np.exp(-via.alpha * h), rtol=1e-12)
    assert np.all(phases[0, ~holds, 1] < masses[~holds] * np.exp(-via.alpha * h))  # the pass is outside those windows
    import copy

    no_viapoints = copy.copy(problem)
    no_viapoints.candidates = list(problem.obstacles)
    assert [a.shape for a in no_viapoints.pass_terms(path[None])] == [(1, 0), (1, len(problem.phase_weights), 0)]


@pytest.mark.parametrize("rule", ["tip+nullspace_exploration=1+pass_credit=1", "tip_locked+pass_guard=0+nullspace_exploration=1+pass_credit=1"])
def test_pass_credit_ranks_by_the_terms_and_the_closest_passes(rule):
    """The ranking of a pass rule is the relative credit of [reward terms, w · m_j exp(−α d*_j)], with
    the closest approaches d*_j taken from ``viapoint_distances`` and the masses from the profile."""
    from dataclasses import replace

    from studies.pipeline.ranking import relative_credit
    from studies.pipeline.refinement import Refinement

    setup = registry.get("tip").setup(StudySpec("tip", runs=4, iterations=3, seed=2))
    refinement = Refinement(setup.problem, replace(setup.settings, rule=parse_rule(rule)), np.random.SeedSequence(2).spawn(4))
    trials = refinement.step()
    problem, power = setup.problem, parse_rule(rule).ranking.credit_power
    columns = [[c.name for c in problem.candidates].index(v.name) for v in problem.viapoints]
    masses = problem.profile.profile[:, columns].sum(axis=0)
    alphas = np.array([v.alpha for v in problem.viapoints])

    def with_passes(evaluation):
        closest = problem.viapoint_distances(evaluation.tracked)  # (B, V)
        return np.concatenate([evaluation.terms, parse_rule(rule).ranking.pass_credit * masses * np.exp(-alphas * closest)], axis=-1)

    expected = relative_credit(with_passes(trials), with_passes(refinement.initial)[0], power=power)
    np.testing.assert_allclose(refinement.ranking(trials)[0], expected, rtol=1e-12)
    without = relative_credit(trials.terms, refinement.initial.terms[0], power=power)
    assert not np.allclose(expected, without)


def test_pass_guard_ranks_by_the_terms_and_the_passes_capped_at_the_initial_policys():
    """The guard's ranking is the relative credit of [reward terms, w · m_j exp(−α max(d*_j, d⁰_j))],
    recomputed from ``viapoint_distances``; with the reward terms held at the initial policy's, a
    path that passes every relevant via-point no farther than the initial policy has credit 0 and
    one that passes any of them farther has credit < 0: the guard never pays for a closer pass."""
    from dataclasses import replace
    from types import SimpleNamespace

    from studies.pipeline.ranking import relative_credit
    from studies.pipeline.refinement import Refinement

    rule = parse_rule("tip_locked+pass_guard=2+nullspace_exploration=1")
    setup = registry.get("midpoint").setup(StudySpec("midpoint", runs=4, iterations=3, seed=2))
    problem = setup.problem
    refinement = Refinement(problem, replace(setup.settings, rule=rule), np.random.SeedSequence(2).spawn(4))
    trials = refinement.step()
    columns = [[c.name for c in problem.candidates].index(v.name) for v in problem.viapoints]
    masses = problem.profile.profile[:, columns].sum(axis=0)
    alphas = np.array([v.alpha for v in problem.viapoints])
    initial_closest = problem.viapoint_distances(refinement.initial.tracked)  # (1, V)

    def guarded(evaluation):
        closest = np.maximum(problem.viapoint_distances(evaluation.tracked), initial_closest)
        return np.concatenate([evaluation.terms, rule.ranking.pass_guard * masses * np.exp(-alphas * closest)], axis=-1)

    expected = relative_credit(guarded(trials), guarded(refinement.initial)[0], power=rule.ranking.credit_power)
    np.testing.assert_allclose(refinement.ranking(trials)[0], expected, rtol=1e-12)
    unguarded = Refinement(problem, replace(setup.settings, rule=parse_rule("tip_locked+pass_guard=0+nullspace_exploration=1")), np.random.SeedSequence(2).spawn(4))
    assert not np.allclose(expected, unguarded.ranking(trials)[0])

    # the initial reward terms along shifted paths: only a farther pass of a relevant via-point costs credit
    rng = np.random.default_rng(7)
    initial = refinement.initial
    shifts = rng.normal(scale=0.002, size=(40, 1, 3))
    paths = initial.tracked + shifts  # (40, N, 3)
    held = SimpleNamespace(terms=np.repeat(initial.terms, 40, axis=0), phase_terms=np.repeat(initial.phase_terms, 40, axis=0),
                           tracked=paths)
    credit, _ = refinement.ranking(held)
    relevant = problem.relevant_viapoints()
    farther = np.any(problem.viapoint_distances(paths)[:, relevant] > initial_closest[:, relevant], axis=1)
    assert 0 < farther.sum() < 40  # both kinds of path are tried
    assert np.all(credit[farther] < 0)
    np.testing.assert_allclose(credit[~farther], 0.0, atol=1e-12)


def test_exploration_shape_widens_only_the_tracked_points_redundant_directions():
    """S_i = J_i⁺ J_i + γ (I − J_i⁺ J_i) at each component's mean: J_i S_i = J_i (the tip's spread is
    the isotropic noise's), S_i v = γ v on a nullspace basis from the SVD of J_i, and the search's
    first exploration covariance is u² (P_R + γ² N Nᵀ) on μ_i^O and u² I on a_i,1."""
    from dataclasses import replace

    from studies.pipeline.exploration import Exploration, exploration_units
    from studies.pipeline.refinement import Refinement

    setup = registry.get("tip").setup(StudySpec("tip", runs=2, iterations=2, seed=1))
    problem, gamma = setup.problem, parse_rule("tip").exploration.nullspace
    policy = problem.policy
    O, D = policy.n_outputs, policy.n_dims
    shape = Exploration(gamma).shape(problem)
    refinement = Refinement(problem, replace(setup.settings, rule=parse_rule("tip")), np.random.SeedSequence(1).spawn(2))
    units = exploration_units(problem)
    for i, mean in enumerate(policy.gmm.means[:, policy.n_inputs :]):
        block = slice(i * (O + D), (i + 1) * (O + D))
        S = shape[block, block][:O, :O]
        J = problem.robot.point_jacobian(mean, problem.tracked_point)
        np.testing.assert_allclose(J @ S, J, atol=1e-12)
        _, singular, vt = np.linalg.svd(J)
        null = vt[len(singular):].T  # (O, O − 3)
        np.testing.assert_allclose(S @ null, gamma * null, atol=1e-12)
        np.testing.assert_array_equal(shape[block, block][O:, O:], np.eye(D))
        u = setup.settings.initial_exploration * units[block][:O]
        assert np.all(u == u[0])  # q's unit is the rest length for every coordinate
        range_projector = np.eye(O) - null @ null.T
        expected = u[0] ** 2 * (range_projector + gamma**2 * null @ null.T)
        np.testing.assert_allclose(refinement.search.initial_covariance[i][:O, :O], expected, rtol=1e-10, atol=1e-16)
    assert np.count_nonzero(shape - np.diag(np.diag(shape))) and not np.any(shape[: O + D, O + D :])  # no term across phases
    assert refinement.settings.rule.settings()["nullspace_exploration"] == gamma > 1
    assert Exploration(1.0).shape(problem) is None  # γ = 1: eq. 3's isotropic noise, no shape


def test_a_locked_studys_redundant_directions_leave_the_lock_and_the_tracked_point_alone():
    """Midpoint study (tip pose locked, 5-D; mid-point tracked, 3-D; 9 joint values): at each
    component's mean the shape keeps the lock's and the mid-point's Jacobians, J S = J, and widens
    the one direction left (the SVD nullspace of both stacked) by γ."""
    from studies.pipeline.exploration import Exploration

    problem = registry.get("midpoint").setup(StudySpec("midpoint", runs=2, iterations=2, seed=1)).problem
    policy = problem.policy
    O, D = policy.n_outputs, policy.n_dims
    shape = Exploration(7.0).shape(problem)
    for i, mean in enumerate(policy.gmm.means[:, policy.n_inputs :]):
        S = shape[i * (O + D) : i * (O + D) + O, i * (O + D) : i * (O + D) + O]
        lock, point = problem.locked.jacobian(mean), problem.robot.point_jacobian(mean, problem.tracked_point)
        np.testing.assert_allclose(lock @ S, lock, atol=1e-12)
        np.testing.assert_allclose(point @ S, point, atol=1e-12)
        _, singular, vt = np.linalg.svd(np.vstack([lock, point]))
        assert len(vt) - np.count_nonzero(singular > 1e-9) == 1
        np.testing.assert_allclose(S @ vt[-1], 7.0 * vt[-1], atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("study", ["tip", "midpoint"])
def test_a_run_alone_in_its_chunk_gives_the_numbers_it_gives_in_a_larger_one(tmp_path, study):
    """--runs 3 --jobs 2: chunks of two runs and of one; every array the same, bit for bit, as --jobs 1."""
    from studies import registry
    from studies.runner.run import run_study as run

    spec = StudySpec(study, runs=3, iterations=12, seed=1)
    for jobs in (1, 2):
        run(registry.get(study), spec, tmp_path / str(jobs), rrd=False, figures=False, jobs=jobs, quiet=True)
    with np.load(tmp_path / "1" / "results.npz") as one, np.load(tmp_path / "2" / "results.npz") as two:
        assert set(one.files) == set(two.files)
        for name in one.files:
            assert np.array_equal(one[name], two[name]), name
