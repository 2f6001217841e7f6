"""The update rule: presets plus options, the ranking (relative credit, pass credit and guard) and
the exploration shape, and how scenes, the command line, run.json and summary.json name them."""

import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from policy import SearchOptions
from studies.errors import OptionError, SceneError
from studies.pipeline.exploration import Exploration
from studies.pipeline.ranking import Ranking, relative_credit
from studies.pipeline.rule import OPTIONS, PRESETS, UpdateRule, parse_rule, rule_from_settings


def test_relative_credit_is_the_weighted_log_of_each_terms_change():
    reference = np.array([8.0, 2.0, 190.0])
    terms = np.array([[9.0, 1.5, 200.0], [8.0, 2.0, 190.0]])
    expected = np.sum(reference * np.log(terms / reference), axis=-1)
    np.testing.assert_allclose(relative_credit(terms, reference), expected, rtol=1e-14)
    assert relative_credit(reference, reference) == 0.0
    # to first order it is the change of the plain sum Σ_j R_j ...
    step = np.array([1e-4, -2e-4, 3e-4])
    assert relative_credit(reference + step, reference) == pytest.approx(step.sum(), rel=1e-3)
    # ... but a trade that keeps the sum is worse than the reference, and worse the more lopsided it is
    trades = reference + np.array([[1.0, -1.0, 0.0], [1.9, -1.9, 0.0]])
    credit = relative_credit(trades, reference)
    assert credit[1] < credit[0] < 0.0
    # per phase: (B, K, P) against (K, P)
    phases = np.stack([terms, terms[::-1]], axis=1)
    np.testing.assert_allclose(relative_credit(phases, np.stack([reference, reference]))[:, 0], expected)


def test_relative_credit_ignores_terms_too_small_to_count():
    """A candidate whose term is below 1/1000 of the total (an irrelevant via-point) cannot move the ranking."""
    reference = np.array([8.0, 2.0, 1e-9])
    np.testing.assert_array_equal(relative_credit(np.array([8.0, 2.0, 1e-6]), reference), 0.0)
    assert np.isfinite(relative_credit(np.array([0.0, 0.0, 0.0]), reference))
    with pytest.raises(ValueError, match="non-negative"):
        relative_credit(np.array([-1.0, 2.0, 0.0]), reference)


def test_relative_credit_of_a_power_ranks_like_the_weighted_power_mean_of_the_ratios():
    reference = np.array([8.0, 2.0, 190.0])
    terms = np.array([[9.0, 1.5, 200.0], [8.5, 2.5, 189.0], [12.0, 1.0, 201.0], [7.9, 2.1, 191.0]])
    ratios, weights = terms / reference, reference / reference.sum()
    for power in (-2.0, -1.0, -0.5, 0.5, 1.0):
        credit = relative_credit(terms, reference, power=power)
        # the closed form Σ_j R⁰_j ((R_j / R⁰_j)^p − 1) / p ...
        np.testing.assert_allclose(credit, np.sum(reference * (ratios**power - 1.0), axis=-1) / power, rtol=1e-12)
        # ... orders the trials as their weighted power mean M_p = (Σ_j w_j x_j^p)^(1/p) does
        power_mean = np.sum(weights * ratios**power, axis=-1) ** (1.0 / power)
        np.testing.assert_array_equal(np.argsort(credit), np.argsort(power_mean))
        step = np.array([1e-4, -2e-4, 3e-4])  # first order: the change of Σ_j R_j, for every power
        assert relative_credit(reference + step, reference, power=power) == pytest.approx(step.sum(), rel=1e-3)
    # p = 1 is the return's own change; p → 0 the logarithm
    np.testing.assert_allclose(relative_credit(terms, reference, power=1.0), terms.sum(-1) - reference.sum(), atol=1e-12)
    np.testing.assert_allclose(relative_credit(terms, reference, power=-1e-5), relative_credit(terms, reference), atol=1e-4)
    # the lower the power, the more a lopsided trade costs: 1.5 of via-point 2's 2.0 for 1.5 more at via-point 1
    trade = reference + np.array([1.5, -1.5, 0.0])
    assert relative_credit(trade, reference, power=-1.0) < relative_credit(trade, reference) < 0.0
    assert relative_credit(trade, reference, power=1.0) == pytest.approx(0.0, abs=1e-12)
    for bad in (1.5, np.nan, np.inf):
        with pytest.raises(ValueError, match="power"):
            relative_credit(terms, reference, power=bad)



@pytest.mark.parametrize("field", ["pass_credit", "pass_guard"])
@pytest.mark.parametrize("weight", [-1.0, float("nan"), float("inf"), True, "1"])
def test_pass_weights_must_be_weights(field, weight):
    with pytest.raises(ValueError, match=f"{field} must be a weight in \\[0, 1000\\]"):
        Ranking(relative=True, **{field: weight})


@pytest.mark.parametrize("field", ["pass_credit", "pass_guard", "credit_power"])
def test_the_relative_credits_options_need_the_relative_credit(field):
    with pytest.raises(ValueError, match=f"{field} .*needs relative = true"):
        Ranking(**{field: -1.0 if field == "credit_power" else 1.0})


@pytest.mark.parametrize("power", [2.0, float("nan"), True, "−1", -31, -1000])
def test_a_credit_power_outside_its_range_or_not_a_number_is_refused(power):
    with pytest.raises(ValueError, match=r"credit_power must be a number in \[-30, 1\]"):
        Ranking(relative=True, credit_power=power)


@pytest.mark.parametrize("gamma", [0.5, 0.0, float("nan"), float("inf"), True, "10", 101, 1e8])
def test_nullspace_exploration_must_be_in_its_range(gamma):
    with pytest.raises(ValueError, match=r"nullspace_exploration must be a number in \[1, 100\]"):
        Exploration(gamma)


def test_the_presets_are_eq3_and_the_two_documented_defaults():
    """Every setting of each preset, spelled out as summary.json records it (docs/method.md)."""
    common = {"beta": 10.0, "pass_credit": 0.0, "limits": True, "contact": False}  # every preset keeps the robot's limits
    assert PRESETS["paper"].settings() == {"name": "paper", "label": "paper", **common, "weighting": "proportional", "per_phase": False, "mean_every": 0,
                                           "mirror": False, "adapt_floor": False, "relative": False, "credit_power": 0.0,
                                           "pass_guard": 0.0, "nullspace_exploration": 1.0}
    assert PRESETS["tip"].settings() == {"name": "tip", "label": "tip", **common, "weighting": "rank", "per_phase": True, "mean_every": 10,
                                         "mirror": True, "adapt_floor": True, "relative": True, "credit_power": -1.0,
                                         "pass_guard": 0.0, "nullspace_exploration": 10.0}
    assert PRESETS["tip_locked"].settings() == {"name": "tip_locked", "label": "tip_locked", **common, "weighting": "exponential", "per_phase": False,
                                                "mean_every": 0, "mirror": True, "adapt_floor": False, "relative": True,
                                                "credit_power": -3.0, "pass_guard": 1.0, "nullspace_exploration": 6.0}
    assert PRESETS["paper"].search == SearchOptions() and PRESETS["paper"].ranking == Ranking()  # eq. 3: every default
    assert parse_rule("paper+limits=false").ranking == Ranking(limits=False)  # the paper's own, which ignores the limits
    assert set(PRESETS["paper"].settings()) == {"name", "label", *OPTIONS}


def test_a_rule_is_a_preset_plus_options_and_its_label_gives_it_back():
    rule = parse_rule("tip_locked + pass_guard=0 + nullspace_exploration=3 + mirror=false")
    assert rule.ranking == Ranking(relative=True, credit_power=-3.0)
    assert rule.exploration.nullspace == 3 and rule.search.mirror is False and rule.search.weighting == "exponential"
    assert rule.overrides() == {"mirror": False, "pass_guard": 0.0, "nullspace_exploration": 3.0}
    assert all(type(rule.value(k)) is type(PRESETS["tip_locked"].value(k)) for k in OPTIONS)  # 0 for a weight is 0.0
    assert rule.label == "tip_locked+mirror=false+pass_guard=0.0+nullspace_exploration=3.0"
    assert parse_rule(rule.label) == rule
    assert parse_rule("tip").label == "tip" and parse_rule("tip") == PRESETS["tip"]
    back = rule_from_settings(json.loads(json.dumps(rule.settings())))  # run.json round trip
    assert back == rule and back.settings() == rule.settings()
    assert parse_rule("paper+weighting=rank").search == SearchOptions("rank")


@settings(max_examples=200, deadline=None)
@given(preset=st.sampled_from(sorted(PRESETS)), option=st.sampled_from(sorted(OPTIONS)),
       number=st.floats(allow_nan=False, allow_infinity=False))
def test_every_accepted_number_in_a_label_gives_the_rule_back(preset, option, number):
    """1e+20 is written 1e20, and 1e-05 read as one value: the label of any rule parses back to it."""
    if not isinstance(PRESETS[preset].value(option), float):
        return
    try:
        rule = PRESETS[preset].with_options(**{option: number})
    except OptionError:
        return  # a value the option refuses
    assert parse_rule(rule.label) == rule


@pytest.mark.parametrize("text, message", [
    ("nope", "unknown update-rule preset 'nope'"), ("", "PRESET"), ("tip+nope=1", r"unknown update-rule option\(s\) \['nope'\]"),
    ("tip+mirror", "is not OPTION=VALUE"), ("tip++beta=2", "an empty option"),
    ("tip_locked+relative=false", r"'tip_locked\+relative=false': credit_power is .* keeps its other settings"),
    ("tip+beta=2+beta=3", "beta is set twice"), ("tip+beta=-1", r"beta must be a number in \(0, 1000\]"),
    ("tip+beta=1e308", "beta must be a number in"), ("tip+credit_power=-1000", r"credit_power must be a number in \[-30, 1\]"),
    ("tip+weighting=proportional", "relative credit can be negative"), ("tip+mean_every=2.5", "mean_every"),
    ("paper+pass_guard=1", "needs relative = true"), ("tip+mirror=yes", "mirror must be true or false"),
])
def test_a_bad_rule_is_one_clear_error(text, message):
    with pytest.raises(OptionError, match=message):
        parse_rule(text)


def test_relative_credit_needs_weights_that_accept_negative_values():
    with pytest.raises(OptionError, match="proportional"):
        UpdateRule("paper", SearchOptions("proportional"), Ranking(relative=True))


def test_a_scene_sets_the_rule_and_a_bad_one_names_its_key(tmp_path):
    from studies import registry
    from studies.pipeline.scene import DEFAULT_SCENE
    from studies.pipeline.setup import StudySpec

    text = DEFAULT_SCENE.read_text().replace("../data/", str(DEFAULT_SCENE.parent.parent / "data") + "/")
    tuned = tmp_path / "tuned.toml"
    tuned.write_text(text.replace("[refinement]\n", '[refinement]\nrule = "tip+nullspace_exploration=1+beta=2"\n'))
    tip = registry.get("tip")
    rule = tip.setup(StudySpec("tip", scene_path=tuned)).settings.rule
    assert rule.label == "tip+beta=2.0+nullspace_exploration=1.0"
    assert tip.setup(StudySpec("tip", scene_path=tuned, rule="paper")).settings.rule == PRESETS["paper"]  # the command line wins
    assert registry.get("midpoint").setup(StudySpec("midpoint", scene_path=tuned)).settings.rule == PRESETS["tip_locked"]
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[refinement]\n", '[refinement]\nrule = "tip+pass_credit=-1"\n'))
    with pytest.raises(SceneError, match=r"\[refinement\] rule: .*pass_credit must be a weight"):
        registry.load_scene(bad)
    bad.write_text(text.replace("[refinement]\n", '[refinement]\nrule = ["tip"]\n'))
    with pytest.raises(SceneError, match=r"\[refinement\] rule must be a string"):
        registry.load_scene(bad)


@pytest.mark.slow
def test_the_command_line_takes_a_rule_with_options_and_refuses_a_bad_one(tmp_path, capsys):
    from studies.cli import main

    assert main(["study", "tip", "--runs", "2", "--iterations", "3", "--no-rrd", "--no-figures", "--quiet", "--out", str(tmp_path / "a"),
                 "--rule", "tip+pass_guard=1"]) == 0
    settings = json.loads((tmp_path / "a" / "summary.json").read_text())["update_rule"]
    assert settings == parse_rule("tip+pass_guard=1").settings() and settings["pass_guard"] == 1
    with pytest.raises(SystemExit) as exit:
        main(["study", "tip", "--rule", "tip+gamma=3", "--out", str(tmp_path / "b")])
    assert exit.value.code == 2 and "unknown update-rule option(s) ['gamma']" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_contact_as_feasibility_marks_exactly_the_trials_whose_body_touches_the_obstacle():
    """``contact=true``: a trial is feasible only where the body clears the obstacle at every step,
    counted from the polyline's distances by ``Problem.contact_free`` (a second implementation); with
    the limits too, in three tiers (contact-free within the limits, in contact within them, beyond
    them); without either option every trial may be preferred (eq. 3)."""
    from studies import registry
    from studies.pipeline.setup import StudySpec

    problem = registry.get("tip").setup(StudySpec("tip")).problem
    rng = np.random.default_rng(4)
    thetas = problem.policy.encode() + rng.normal(scale=3e-3, size=(24, problem.policy.dim))
    trials = problem.evaluate(thetas)
    free = problem.contact_free(problem.body(trials))
    assert 0 < free.sum() < len(free)  # some trials touch the obstacle (the transferred body does): both cases
    within = problem.within_limits(trials)
    tiers = [2 if f and w else 1 if w else 0 for f, w in zip(free, within)]  # contact-free, in contact, beyond the limits
    assert list(Ranking(contact=True).feasible(problem, trials)) == tiers
    assert list(Ranking(contact=True, limits=False).feasible(problem, trials)) == list(free)
    assert list(Ranking().feasible(problem, trials)) == list(within)
    assert Ranking(limits=False).feasible(problem, trials) is None
    assert parse_rule("paper+limits=false").ranking.contact is False  # eq. 3 exactly: contact only lowers the return
    with pytest.raises(OptionError, match="contact must be true or false"):
        parse_rule("tip+contact=1")
