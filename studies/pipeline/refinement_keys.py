"""The refinement's keys of a study's scene section (the scene schema of ``[refinement]``,
``[midpoint]``, ...): a study section that derives from :class:`RefinementKeys` has them without
declaring them. Their bounds are the settings table's (``studies.pipeline.settings``)."""

from __future__ import annotations

from dataclasses import dataclass

from studies.pipeline.rule import PRESETS, UpdateRule, parse_rule
from studies.pipeline.scene import StudySection, parsed_string, scene_field
from studies.pipeline.settings import BEST, EXPLORATION, ITERATIONS, RUNS

RULE = parsed_string(parse_rule, f"PRESET[+OPTION=VALUE...] with PRESET one of {list(PRESETS)}")  # a scene's rule


@dataclass(frozen=True, kw_only=True)
class RefinementKeys(StudySection):
    """The refinement's keys of a study's scene section (``[refinement]``, ``[midpoint]``, ...): a
    study section that derives from this class has them without declaring them."""

    best: int = scene_field(BEST.scene_key)  # M
    runs: int = scene_field(RUNS.scene_key)
    iterations: int = scene_field(ITERATIONS.scene_key)
    initial_exploration: float = scene_field(EXPLORATION.scene_key)  # std of the first samples, in rest lengths (q) and durations (t)
    min_exploration: float = scene_field(EXPLORATION.scene_key)  # std of Σ0, same units
    rule: UpdateRule = scene_field(RULE, PRESETS["tip"])  # update rule PRESET[+OPTION=VALUE...] (studies.pipeline.rule); optional


@dataclass(frozen=True, kw_only=True)
class LockedRefinementKeys(RefinementKeys):
    """The same keys for a tip-locked study, whose default rule is the ``tip_locked`` preset."""

    rule: UpdateRule = scene_field(RULE, PRESETS["tip_locked"])
