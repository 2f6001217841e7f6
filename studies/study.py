"""The base of every study: what a new study declares, in one module.

A study is a :class:`Study` subclass with

- ``name``, ``help``: its command ``ctxreward study <name>``;
- ``sections``: its own scene sections (name → :class:`~studies.pipeline.scene.StudySection` dataclass);
- ``Options``: a frozen dataclass of the options it has beyond every study's (a tracked point,
  displaced via-points, ...), with :meth:`add_arguments` / :meth:`options_from_arguments` for the
  command line and :meth:`options_record` / :meth:`options_from_record` for ``run.json``;
- :meth:`build_setup`: scene + demonstration → reward profile → transfer → problem and settings;
- :meth:`summary_fields`: top-level keys it adds to ``summary.json``;
- for a study made of several refinements (the generalisation), :meth:`parts` and :meth:`combine`.

``studies.registry`` finds the studies; ``studies.runner.run.run_study`` runs any of them, and the
command line, sweeps, checkpoints and results take everything else from these declarations.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, ClassVar

from studies.errors import OptionError
from studies.pipeline.scene import Scene, load_scene
from studies.outputs.schema import GeneralizeSummary, Summary
from studies.pipeline.setup import StudySetup, StudySpec


@dataclass(frozen=True)
class NoOptions:
    """A study with no options of its own."""


class Study:
    name: ClassVar[str]
    help: ClassVar[str]
    sections: ClassVar[dict[str, type]] = {}
    Options: ClassVar[type] = NoOptions
    body_snapshots: ClassVar[int] = 6  # time steps of every trial whose body the recording keeps
    sweepable: ClassVar[bool] = True  # one summary per run, so a sweep can tabulate it

    # --- options --------------------------------------------------------------------------------
    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """Command-line options of this study only."""

    def options_from_arguments(self, args: argparse.Namespace) -> Any:
        return self.Options()

    def options(self, spec: StudySpec) -> Any:
        """The spec's options, or the defaults."""
        if spec.options is None:
            return self.Options()
        if not isinstance(spec.options, self.Options):
            raise OptionError(f"the {self.name} study takes {self.Options.__name__} options, got {type(spec.options).__name__}")
        return spec.options

    def options_record(self, options: Any) -> dict[str, Any]:
        """The options as JSON values (run.json)."""
        return asdict(options if options is not None else self.Options())

    def options_from_record(self, record: dict[str, Any]) -> Any:
        names = {f.name for f in fields(self.Options)}
        if not isinstance(record, dict) or set(record) != names:
            raise OptionError(f"the {self.name} study's recorded options must have the keys {sorted(names)}, got {record!r}")
        return self.Options(**record)

    # --- building and running -------------------------------------------------------------------
    def load_scene(self, path: str | Path) -> Scene:
        """The scene with this study's sections read (other studies' sections are left alone)."""
        return load_scene(path, self.sections, other_sections=True)

    def needed_sections(self, spec: StudySpec) -> tuple[str, ...]:
        """The scene sections this study reads for ``spec`` (default: every one of :attr:`sections`),
        checked before its output directory is: a missing one is named first."""
        return tuple(self.sections)

    def build_setup(self, spec: StudySpec) -> StudySetup:
        """Everything the refinement needs, deterministic in ``spec``."""
        raise NotImplementedError

    def summary_fields(self, setup: StudySetup) -> dict[str, Any]:
        """Top-level keys this study adds to summary.json."""
        return {}

    def parts(self, spec: StudySpec) -> dict[str, StudySpec]:
        """The refinements a study is made of, by sub-directory name; empty (the default): one
        refinement, in the output directory itself."""
        return {}

    def combine(self, out: Path, summaries: list[Summary], figures: bool = True) -> GeneralizeSummary:
        """The top-level summary (and any files of its own in ``out``; figures only with ``figures``)
        of a study made of :meth:`parts`."""
        raise NotImplementedError(f"the {self.name} study has parts but does not combine them")
