"""The generalisation study (Section IV-C): the reward profile of the original demonstration,
refined against displaced via-points, one tip study per via-point set in ``OUT/set_<k>``."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kinematics.cache import atomic_write
from studies.errors import OptionError, SceneError
from studies.outputs.figures import plot_returns_of_sets
from studies.pipeline.scene import COORDINATE_LIMIT, Scene, StudySection, xyz_sets, scene_field
from studies.outputs.schema import GeneralizeSummary, Summary
from studies.pipeline.setup import StudySetup, StudySpec
from studies.study import Study
from studies.builtin.tip import RefinementSection, build_tip_setup


@dataclass(frozen=True)
class GeneralizeSection(StudySection):
    """``[generalize]``: the displaced via-point sets (demonstration coordinates)."""

    viapoint_sets: tuple = scene_field(xyz_sets)  # (((x, y, z), ...), ...)

    def check(self, scene: Scene) -> None:
        n_via = len(scene.rewards.viapoints)
        for i, viapoints in enumerate(self.viapoint_sets):
            if len(viapoints) != n_via:
                raise SceneError(f"scene {scene.path}: [generalize] viapoint_sets[{i}] has {len(viapoints)} points; [rewards] has {n_via}")


@dataclass(frozen=True)
class GeneralizeOptions:
    sets: tuple | None = None  # via-point sets to refine against (default: the scene's)
    viapoints: tuple | None = None  # the one set a set's study refines against (set by the study itself)


def parse_viapoints(text: str) -> tuple:
    """``"x,y,z;x,y,z"`` → ((x, y, z), ...) in metres (demonstration coordinates)."""
    points = []
    for i, part in enumerate(text.split(";")):
        try:
            point = tuple(float(v) for v in part.split(","))
        except ValueError:
            point = ()
        if len(point) != 3 or not np.all(np.isfinite(point)):
            raise OptionError(f"--viapoints: point {i + 1} {part.strip()!r} is not three numbers x,y,z (expected \"x,y,z;x,y,z;...\")")
        if max(abs(v) for v in point) > COORDINATE_LIMIT:  # as a scene's positions
            raise OptionError(f"--viapoints: point {i + 1} {part.strip()!r} is farther than ±{COORDINATE_LIMIT:g} m (metres, demonstration coordinates)")
        points.append(point)
    return tuple(points)


def _as_tuples(value):
    return tuple(_as_tuples(v) for v in value) if isinstance(value, (list, tuple)) else value


class GeneralizeStudy(Study):
    name = "generalize"
    help = "displaced via-points (Section IV-C)"
    sections = {"refinement": RefinementSection, "generalize": GeneralizeSection}

    def needed_sections(self, spec: StudySpec) -> tuple[str, ...]:
        return ("refinement",) if self.options(spec).sets else tuple(self.sections)
    Options = GeneralizeOptions
    sweepable = False

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--viapoints", type=str, help='one displaced set "x,y,z;x,y,z;x,y,z" (default: the scene\'s sets); '
                                                         'write --viapoints="-0.1,..." when it starts with a minus sign')

    def options_from_arguments(self, args: argparse.Namespace) -> GeneralizeOptions:
        return GeneralizeOptions(sets=(parse_viapoints(args.viapoints),) if args.viapoints else None)

    def options_from_record(self, record: dict[str, Any]) -> GeneralizeOptions:
        options = super().options_from_record(record)
        return GeneralizeOptions(_as_tuples(options.sets), _as_tuples(options.viapoints))

    def build_setup(self, spec: StudySpec, scene: Scene) -> StudySetup:
        return build_tip_setup(self, spec, scene, viapoints=self._viapoints(spec))

    def _viapoints(self, spec: StudySpec) -> tuple:
        """The displaced via-points of one set's study."""
        viapoints = self.options(spec).viapoints
        if viapoints is None:
            raise OptionError("a generalisation set needs its displaced via-points (GeneralizeOptions.viapoints)")
        return viapoints

    def summary_fields(self, spec: StudySpec, scene: Scene) -> dict[str, Any]:
        return {"displaced_viapoints": [list(p) for p in self._viapoints(spec)]}

    def parts(self, spec: StudySpec, scene: Scene) -> dict[str, StudySpec]:
        """One tip study per via-point set (the spec's, else the scene's), in ``set_<k>``."""
        sets = self.options(spec).sets or scene.section("generalize").viapoint_sets
        for k, viapoints in enumerate(sets):
            if len(viapoints) != len(scene.rewards.viapoints):
                raise OptionError(f"via-point set {k + 1} has {len(viapoints)} points; the scene has {len(scene.rewards.viapoints)}")
        return {f"set_{k}": spec.with_(options=GeneralizeOptions(viapoints=tuple(viapoints))) for k, viapoints in enumerate(sets, start=1)}

    def combine(self, out: Path, summaries: list[Summary], figures: bool = True) -> GeneralizeSummary:
        """summary.json and report.md with every set, and (with ``figures``) returns.png of every set on one scale."""
        top = GeneralizeSummary(summaries)
        if figures:
            curves = []
            for k in range(1, len(summaries) + 1):
                with np.load(out / f"set_{k}" / "results.npz") as results:
                    curves.append(results["curve"])
            plot_returns_of_sets(curves, [s.returns.initial[0] for s in summaries], [s.returns.demo for s in summaries],
                                 [f"set {k}" for k in range(1, len(summaries) + 1)], out / "returns.png")
        atomic_write(out / "report.md", generalize_report(top, figures).encode())
        atomic_write(out / "summary.json", top.write_text().encode())
        return top


def generalize_report(top: GeneralizeSummary, figures: bool = True) -> str:
    """The top-level report of a generalisation: one row per via-point set (and a link to its figure)."""
    first = top.sets[0]
    lines = [f"# generalize study (seed {first.seed}, {len(top.sets)} via-point sets, {first.runs} runs × {first.iterations} iterations each)",
             "", f"Scene `{first.scene}`; update rule {first.update_rule.get('name', 'paper')}. Every set's own report: `set_<k>/report.md`.",
             "", "| set | displaced via-points (demonstration frame, m) | demonstration return | initial | final (mean ± std) | "
             "improved | closer than demo | closer than initial | contact-free |", "|---|---|---|---|---|---|---|---|---|"]
    for k, s in enumerate(top.sets, start=1):
        c, runs = s.claims, s.runs
        points = "; ".join(",".join(f"{v:.2f}" for v in p) for p in s.study_fields.get("displaced_viapoints", []))
        lines.append(f"| [{k}](set_{k}/report.md) | {points} | {s.returns.demo:.2f} | {s.returns.initial[0]:.2f} | "
                     f"{np.mean(s.returns.final):.2f} ± {np.std(s.returns.final):.2f} | {c.runs_improved}/{runs} | "
                     f"{c.runs_closer_than_demo}/{runs} | {c.runs_closer_than_initial}/{runs} | {c.runs_contact_free}/{runs} |")
    lines += ["", "Figure: [returns of every set on one scale](returns.png)." if figures else "No figures (--no-figures)."]
    return "\n".join(lines) + "\n"


STUDY = GeneralizeStudy()
