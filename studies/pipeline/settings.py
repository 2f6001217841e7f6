"""The table of a study's numeric settings: each one's type and bounds, written once.

Every edge reads a setting through its entry here: the command line (:meth:`Setting.argument`),
a scene key (:meth:`Setting.scene_key`), run.json (:meth:`Setting.accepts`) and
:class:`~studies.pipeline.setup.StudySpec` itself (:meth:`Setting.check`), so a bound is never
written twice and a value refused at one edge is refused at all of them.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from studies.errors import OptionError, SceneError


@dataclass(frozen=True)
class Setting:
    """A number in [low, high] (an integer when ``integer``), or one of ``words``."""

    name: str
    low: float
    high: float
    integer: bool = True
    words: tuple[str, ...] = ()  # text values it also takes (K^r: "auto", "dirichlet")
    unit: str = ""

    @property
    def expected(self) -> str:
        kind = "an integer" if self.integer else "a number"
        unit = f" {self.unit}" if self.unit else ""
        words = "".join(f" or {word!r}" for word in self.words)
        return f"{kind} in {self.bounds}{unit}{words}"

    @property
    def bounds(self) -> str:
        return f"[{int(self.low)}, {int(self.high)}]" if self.integer else f"[{self.low:g}, {self.high:g}]"

    def accepts(self, value: Any) -> bool:
        """Whether ``value`` (a JSON or Python value) is a valid setting."""
        if isinstance(value, str):
            return value in self.words
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (self.integer and not isinstance(value, int)):
            return False
        return math.isfinite(value) and self.low <= value <= self.high

    def check(self, value: Any, where: str | None = None) -> Any:
        """``value``, or an :class:`OptionError` saying what is expected (``where``: the option's name)."""
        if not self.accepts(value):
            raise OptionError(f"{where or self.name} must be {self.expected}, got {value!r:.80}")
        return value

    def argument(self, text: str) -> Any:
        """An argparse ``type``: the setting from command-line text."""
        value: Any = text if text in self.words else _number(text, self.integer)
        if not self.accepts(value):
            raise argparse.ArgumentTypeError(f"expected {self.expected}, got {text!r}")
        return value

    def scene_key(self, value: Any, where: str, path: Path) -> Any:
        """A scene reader (:func:`~studies.pipeline.scene.scene_field`): the setting from a TOML value."""
        if not self.accepts(value):
            raise SceneError(f"{where} must be {self.expected}, got {value!r:.80}")
        return float(value) if not self.integer else value


def _number(text: str, integer: bool) -> Any:
    try:
        return int(text) if integer else float(text)
    except ValueError:
        return None


MAX_RUNS, MAX_ITERATIONS = 10_000, 100_000  # beyond these a study runs out of memory or of time

RUNS = Setting("runs", 1, MAX_RUNS)
ITERATIONS = Setting("iterations", 1, MAX_ITERATIONS)
SEED = Setting("seed", 0, 2**63 - 1)  # of numpy's SeedSequence
REWARD_COMPONENTS = Setting("reward_components", 1, 50, words=("auto", "dirichlet"))  # K^r: "auto" by BIC
BEST = Setting("best", 1, 1000)  # M, the elites of eq. 3
EXPLORATION = Setting("exploration", 1e-6, 1, integer=False, unit="rest lengths")  # std of the samples, and of Σ0
