"""The base of every study: what a new study declares, in one module.

A study is a :class:`Study` subclass with

- ``name``, ``help``: its command ``ctxreward study <name>``;
- ``sections``: its own scene sections (name → :class:`~studies.pipeline.scene.StudySection` dataclass);
- ``Options``: a frozen dataclass of the options it has beyond every study's (a tracked point,
  displaced via-points, ...), with :meth:`add_arguments` / :meth:`options_from_arguments` for the
  command line and :meth:`options_record` / :meth:`options_from_record` for ``run.json``;
- :meth:`build_setup`: scene + demonstration → reward profile → transfer → problem and settings;
- :meth:`summary_fields`: top-level keys it adds to ``summary.json`` (part of its provenance:
  ``studies.runner.same_study``);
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
from studies.pipeline.refinement import RefinementSettings
from studies.pipeline.refinement_keys import RefinementKeys
from studies.pipeline.scene import Scene, load_scene
from studies.outputs.schema import GeneralizeSummary, Summary
from studies.pipeline.rule import UpdateRule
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

    def build_setup(self, spec: StudySpec, scene: Scene) -> StudySetup:
        """Everything the refinement needs, deterministic in ``spec`` and its ``scene`` (read already:
        :meth:`load_scene` of ``spec.scene_path``)."""
        raise NotImplementedError

    def setup(self, spec: StudySpec) -> StudySetup:
        """:meth:`build_setup` with the spec's scene read here (for a caller that has not read it)."""
        return self.build_setup(spec, self.load_scene(spec.scene_path))

    @property
    def refinement_section(self) -> str:
        """The name of this study's section with the refinement's keys (``RefinementKeys``)."""
        return next(name for name, cls in self.sections.items() if issubclass(cls, RefinementKeys))

    def settings(self, spec: StudySpec, scene: Scene) -> RefinementSettings:
        """The refinement's settings: the spec's, else those of its :attr:`refinement_section`."""
        section = scene.section(self.refinement_section)
        return RefinementSettings(section.runs if spec.runs is None else spec.runs,
                                  section.iterations if spec.iterations is None else spec.iterations, section.best,
                                  section.initial_exploration, section.min_exploration,
                                  spec.rule if isinstance(spec.rule, UpdateRule) else section.rule)

    def summary_fields(self, spec: StudySpec, scene: Scene) -> dict[str, Any]:
        """Top-level keys this study adds to summary.json: what its own options make of the scene,
        found without building the setup (they are part of its provenance)."""
        return {}

    def parts(self, spec: StudySpec, scene: Scene) -> dict[str, StudySpec]:
        """The refinements a study is made of, by sub-directory name; empty (the default): one
        refinement, in the output directory itself."""
        return {}

    def combine(self, out: Path, summaries: list[Summary], figures: bool = True) -> GeneralizeSummary:
        """The top-level summary (and any files of its own in ``out``; figures only with ``figures``)
        of a study made of :meth:`parts`."""
        raise NotImplementedError(f"the {self.name} study has parts but does not combine them")
