"""A study's update rule: a preset plus options, written ``PRESET[+OPTION=VALUE...]``.

A rule has three parts, each the object of the layer that implements it: the search's
:class:`~policy.refine.SearchOptions` (how eq. 3 weighs the elites, per phase, mirrored, mean trials,
adaptive floor), the :class:`~studies.pipeline.ranking.Ranking` (what a trial is worth) and the
:class:`~studies.pipeline.exploration.Exploration` (how the noise is shaped). Every option has one
flat name (:data:`OPTIONS`), the same in a scene's ``rule``, on the command line (``--rule``), in
``compare --methods`` and in summary.json's ``update_rule``.

Presets (:data:`PRESETS`): ``paper``, eq. 3 (``paper+limits=false``: exactly, the robot's limits ignored as in the paper); ``tip``, the default of the studies whose tip
moves; ``tip_locked``, the default of the tip-locked studies. ``docs/method.md`` says why each
option is there; ``docs/record/`` what was measured.
"""

from __future__ import annotations

import re

from dataclasses import dataclass, fields, replace
from typing import Any

from policy import SearchOptions
from studies.errors import OptionError
from studies.pipeline.exploration import Exploration
from studies.pipeline.ranking import Ranking

# flat option name → (part, field of that part)
OPTIONS: dict[str, tuple[str, str]] = {
    **{f.name: ("search", f.name) for f in fields(SearchOptions)},
    **{f.name: ("ranking", f.name) for f in fields(Ranking)},
    "nullspace_exploration": ("exploration", "nullspace"),
}


@dataclass(frozen=True)
class UpdateRule:
    """A preset and the options set on it: ``search``, ``ranking``, ``exploration``."""

    preset: str = "paper"
    search: SearchOptions = SearchOptions()
    ranking: Ranking = Ranking()
    exploration: Exploration = Exploration()

    def __post_init__(self) -> None:
        if self.ranking.relative and self.search.weighting == "proportional":
            raise OptionError("relative credit can be negative: it needs weighting = exponential or rank, not proportional")

    def value(self, option: str) -> Any:
        part, name = OPTIONS[option]
        return getattr(getattr(self, part), name)

    def settings(self) -> dict[str, Any]:
        """Every setting spelled out, as JSON values (summary.json's and run.json's ``update_rule``):
        ``name`` the preset, ``label`` the text that gives the rule back, then every option."""
        return {"name": self.preset, "label": self.label, **{option: self.value(option) for option in OPTIONS}}

    def overrides(self) -> dict[str, Any]:
        """The options that differ from the preset's."""
        preset = PRESETS[self.preset]
        return {option: self.value(option) for option in OPTIONS if self.value(option) != preset.value(option)}

    @property
    def label(self) -> str:
        """``PRESET[+OPTION=VALUE...]``: the text that gives this rule back (:func:`parse_rule`)."""
        return "+".join([self.preset, *(f"{k}={_text(v)}" for k, v in self.overrides().items())])

    def with_options(self, **options: Any) -> "UpdateRule":
        """This rule with some options set (flat names); a wrong name or value is an :class:`OptionError`."""
        unknown = sorted(set(options) - set(OPTIONS))
        if unknown:
            raise OptionError(f"unknown update-rule option(s) {unknown}; expected some of {list(OPTIONS)}")
        parts: dict[str, dict[str, Any]] = {}
        for option, value in options.items():
            part, name = OPTIONS[option]
            if isinstance(self.value(option), float) and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)  # 1 for a weight is 1.0: the same setting, recorded the same way
            parts.setdefault(part, {})[name] = value
        try:
            return replace(self, **{part: replace(getattr(self, part), **changes) for part, changes in parts.items()})
        except (ValueError, TypeError) as error:
            raise OptionError(str(error)) from None


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    return str(value).replace("e+", "e")  # 1e+20 as 1e20: a '+' separates options


PRESETS: dict[str, UpdateRule] = {
    "paper": UpdateRule("paper"),
    # The tip studies: rank weights per phase on the harmonic relative credit, a noise-free trial of the
    # mean every 10th, mirrored trials, the adaptive floor, and the redundancy explored 10 times wider.
    "tip": UpdateRule("tip", SearchOptions("rank", per_phase=True, mean_every=10, mirror=True, adapt_floor=True),
                      Ranking(relative=True, credit_power=-1.0), Exploration(10.0)),
    # The tip-locked studies, whose rollout couples the phases through the integration: exponential weights
    # on the whole trial, a credit of power −3, the pass guard, and the redundancy explored 6 times wider.
    "tip_locked": UpdateRule("tip_locked", SearchOptions("exponential", mirror=True),
                             Ranking(relative=True, credit_power=-3.0, pass_guard=1.0), Exploration(6.0)),
}


def _value(text: str) -> Any:
    """An option's value from text: true/false, an integer, a number, or a word."""
    lowered = text.strip().lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text.strip()


def parse_rule(text: str) -> UpdateRule:
    """``PRESET[+OPTION=VALUE...]`` → the rule, e.g. ``tip_locked+pass_guard=0+nullspace_exploration=3``."""
    if not isinstance(text, str) or not text.strip():
        raise OptionError(f"an update rule is PRESET[+OPTION=VALUE...] with PRESET one of {list(PRESETS)}, got {text!r}")
    preset, *assignments = [part.strip() for part in re.split(r"(?<![0-9.][eE])\+", text)]  # (not 1e+20's '+')
    if preset not in PRESETS:
        raise OptionError(f"unknown update-rule preset {preset!r} in {text!r}; expected one of {list(PRESETS)}")
    if any(not part for part in assignments):
        raise OptionError(f"update rule {text!r}: an empty option between '+' signs")
    options: dict[str, Any] = {}
    for assignment in assignments:
        name, equals, value = assignment.partition("=")
        if not equals or not name.strip() or not value.strip():
            raise OptionError(f"update rule {text!r}: {assignment!r} is not OPTION=VALUE")
        if name.strip() in options:
            raise OptionError(f"update rule {text!r}: {name.strip()} is set twice")
        options[name.strip()] = _value(value)
    try:
        return PRESETS[preset].with_options(**options)
    except OptionError as error:
        hint = (f" (the preset {preset!r} keeps its other settings: set those that depend on the one you change too; "
                f"every preset's settings: docs/method.md)") if "needs" in str(error) else ""
        raise OptionError(f"update rule {text!r}: {error}{hint}") from None


def rule_from_settings(settings: dict[str, Any]) -> UpdateRule:
    """The rule of a ``settings()`` record (run.json)."""
    if not isinstance(settings, dict) or settings.get("name") not in PRESETS:
        raise OptionError(f"an update rule's settings need 'name', one of {list(PRESETS)}, got {settings!r}")
    try:
        return PRESETS[settings["name"]].with_options(**{k: v for k, v in settings.items() if k not in ("name", "label")})
    except OptionError as error:
        raise OptionError(f"the recorded update rule {settings!r}: {error}") from None
