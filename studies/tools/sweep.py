"""Sweeps: a grid of studies (seeds × scenes × settings) through joblib, on local processes or on a
Dask distributed cluster, summarised in one table (CSV and markdown) of headline numbers.

Each study of the grid writes its own directory under the sweep's, named by a hash of what
determines its numbers (the scene's and demonstration's contents, the study, seed, runs and
iterations); a study already finished there (a summary that is not partial) is read back instead
of run again, so an interrupted sweep is re-run with the same command and only does what is left,
and an edited scene gets a new directory. A finished cell is run again (and the sweep says so) when
its summary is damaged or was made with other settings, inputs or code than the cell's now. A cell that fails
is marked in the table (``error``) and the others still run.
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
from joblib import delayed

from kinematics.cache import atomic_write
from studies import registry
from studies.runner import checkpoint
from studies.runner.orphans import exit_with
from studies.runner.run import StudyInterrupted, run_study
from studies.runner.outdir import OutputDirectory
from studies.runner.cluster import on_cluster, results
from studies.runner.parallel import gathered, in_parallel
from studies.pipeline.provenance import readable_sha256
from studies.runner.same_study import finished_differences
from studies.errors import OptionError
from studies.outputs.schema import Summary, read_summary
from studies.pipeline.scene import Scene
from studies.pipeline.setup import StudySpec

COLUMNS = (
    "study", "scene", "seed", "runs", "iterations", "wall_time_s", "return_initial", "return_final_mean",
    "return_final_std", "runs_improved", "runs_closer_than_demo", "runs_closer_than_initial", "runs_contact_free",
    "runs_within_limits", "irrelevant_profile_max", "tip_drift_position_m", "tip_drift_axis_rad", "directory", "error",
)


def grid(study: str, scenes: list[Path], seeds: list[int], runs: list[int | None], iterations: list[int | None]) -> list[StudySpec]:
    """Every combination, in a fixed order."""
    return [StudySpec(study, Path(scene), None, seed, r, i) for scene, seed, r, i in itertools.product(scenes, seeds, runs, iterations)]


def scenes_of(specs: list[StudySpec], read: list[Scene] | None = None) -> list[Scene]:
    """The scene of each spec, each file read once (``read``: scenes read already)."""
    by_path = {scene.path: scene for scene in read or []}
    for spec in specs:
        path = Path(spec.scene_path).resolve()
        if path not in by_path:
            by_path[path] = registry.get(spec.study).load_scene(path)
    return [by_path[Path(spec.scene_path).resolve()] for spec in specs]


def cell_name(spec: StudySpec, scene: Scene) -> str:
    """``<study>_<scene>_seed<S>_runs<R>_it<I>_<hash>``: the hash covers the inputs' contents (``scene``: the spec's)."""
    runs = "default" if spec.runs is None else spec.runs
    iterations = "default" if spec.iterations is None else spec.iterations
    study = registry.get(spec.study)
    demo = spec.demo_file(scene)
    key = hashlib.sha256()
    for part in (scene.sha256, readable_sha256(demo) or "",
                 json.dumps([spec.study, spec.seed, spec.runs, spec.iterations, spec.reward_components, spec.rule_label,
                             study.options_record(spec.options)], default=str)):
        key.update(part.encode())
    stem = Path(spec.scene_path).stem[:40]  # (the hash tells scenes apart: a long name would pass the file system's limit)
    return f"{spec.study}_{stem}_seed{spec.seed}_runs{runs}_it{iterations}_{key.hexdigest()[:10]}"


def finished_summary(directory: Path, spec: StudySpec, scene: Scene) -> tuple[Summary | None, str]:
    """A cell's finished summary, or None with the reason it must run (again): damaged or edited
    (its digest), or made with anything other than what the cell would use now (``studies.runner.same_study``:
    another cell's copy, another rule, demonstration, URDF, lock, or other code)."""
    path = directory / "summary.json"
    if not path.is_file():
        return None, ""
    try:
        summary = read_summary(path)  # (its digest: an edit, or damage, is refused)
        if not isinstance(summary, Summary):
            raise TypeError("a generalisation's summary, not one study's")
    except (ValueError, TypeError, KeyError, AttributeError, RecursionError) as error:  # damaged, edited, or not a summary
        return None, f"its summary.json is damaged ({type(error).__name__}: {str(error)[:200]})"
    if summary.partial:
        return None, ""
    differ = finished_differences(summary, registry.get(spec.study), spec, scene)
    if differ:
        return None, f"its summary.json was made with other settings than this cell's ({', '.join(differ)})"
    return summary, ""


def run_cell(spec: StudySpec, scene: Scene, out: Path, rrd: bool, figures: bool = True) -> dict:
    """One study of the grid (in whatever process joblib or Dask gives it), of ``scene``: its headline
    row; a failure is reported in the row's ``error``, not raised."""
    directory = Path(out) / cell_name(spec, scene)
    try:
        summary, again = finished_summary(directory, spec, scene)
        if summary is not None:
            return headline_row(summary, directory)
        if again:
            print(f"sweep: running {directory.name} again: {again}")
        resume = not again and checkpoint.resumable(directory)  # an interrupted cell continues
        result = run_study(registry.get(spec.study), spec, directory, scene=scene, rrd=rrd, figures=figures, quiet=True, resume=resume, overwrite=not resume)
    except StudyInterrupted:  # the sweep was asked to stop
        raise
    except Exception as error:  # one failing cell must not stop the others
        return {column: "" for column in COLUMNS} | {"study": spec.study, "scene": Path(spec.scene_path).name, "seed": spec.seed,
                                                     "directory": directory.name, "error": f"{type(error).__name__}: {error}"}
    assert isinstance(result, Summary)
    return headline_row(result, directory)


def _run_cell_in_worker(spec: StudySpec, scene: Scene, out: Path, rrd: bool, figures: bool, parent: int) -> dict:
    """:func:`run_cell` where joblib runs it: a local worker exits as soon as the sweep's process is gone."""
    exit_with(parent)
    return run_cell(spec, scene, out, rrd, figures)


def headline_row(summary: Summary, directory: Path) -> dict:
    claims, returns = summary.claims, summary.returns
    drift = summary.tip_drift or {}
    return {
        "study": summary.study, "scene": Path(summary.scene).name, "seed": summary.seed, "runs": summary.runs,
        "iterations": summary.iterations, "wall_time_s": summary.wall_time_s,
        "return_initial": round(returns.initial[0], 4), "return_final_mean": round(float(np.mean(returns.final)), 4),
        "return_final_std": round(float(np.std(returns.final)), 4),
        "runs_improved": claims.runs_improved, "runs_closer_than_demo": claims.runs_closer_than_demo,
        "runs_closer_than_initial": claims.runs_closer_than_initial, "runs_contact_free": claims.runs_contact_free,
        "runs_within_limits": "" if claims.runs_within_limits is None else claims.runs_within_limits,
        "irrelevant_profile_max": claims.irrelevant_profile_max,
        "tip_drift_position_m": drift.get("position_m", ""), "tip_drift_axis_rad": drift.get("axis_rad", ""),
        "directory": directory.name, "error": "",
    }


def run_sweep(specs: list[StudySpec], out: Path, jobs: int = 1, scheduler: str | None = None, rrd: bool = False,
              figures: bool = True, quiet: bool = False, scenes: list[Scene] | None = None) -> list[dict]:
    """Run every study (``jobs`` local processes, or every worker of the Dask ``scheduler``) and write
    the table. ``scenes``: the specs' scenes, if read already (each file is read once)."""
    out = Path(out)
    cells = list(zip(specs, scenes_of(specs, scenes)))
    first: dict[str, StudySpec] = {}
    for spec, scene in cells:  # the same study twice would be one cell, run by two workers at once
        name = cell_name(spec, scene)
        other = first.setdefault(name, spec)
        if other is not spec:
            raise OptionError(f"the sweep holds the same study twice, cell {name}: {other.scene_path} and "
                              f"{spec.scene_path} are the same scene; give each scene once")
    with OutputDirectory(out):
        return _run_cells(cells, out, jobs, scheduler, rrd, figures, quiet)


def _run_cells(cells: list[tuple[StudySpec, Scene]], out: Path, jobs: int, scheduler: str | None, rrd: bool, figures: bool,
               quiet: bool) -> list[dict]:
    calls = [(spec, scene, out, rrd, figures, os.getpid()) for spec, scene in cells]
    if scheduler is None:
        rows = in_parallel((delayed(_run_cell_in_worker)(*call) for call in calls), jobs, progress_line(len(cells), quiet))
    else:
        rows = _run_on_cluster(calls, scheduler, quiet)
    write_table(rows, out)
    return rows


def progress_line(count: int, quiet: bool) -> Callable[[int, dict], str] | None:
    """The sweep's line as the ``done``-th of its ``count`` cells' rows comes (None: ``quiet``)."""
    if quiet:
        return None
    return lambda done, row: f"sweep: {done}/{count} {row['directory']}" + (" failed" if row["error"] else "")


def _run_on_cluster(calls: list[tuple], scheduler: str, quiet: bool) -> list[dict]:
    """The cells on the workers of the Dask ``scheduler`` (``studies.runner.cluster``)."""
    with on_cluster(scheduler, "the sweep", "the finished cells are kept: run the same command again",
                    passing=(StudyInterrupted,)) as client:
        if not quiet:
            print(f"sweep of {len(calls)} studies on the Dask cluster at {client.scheduler.address}")
        return gathered(results(client, _run_cell_in_worker, calls), progress_line(len(calls), quiet))


def write_table(rows: list[dict], out: Path) -> None:
    """``sweep.csv`` and ``sweep.md`` with one row per study."""
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=COLUMNS)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write(Path(out) / "sweep.csv", text.getvalue().encode())
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_cell(row[c]) for c in COLUMNS) + " |" for row in rows]
    atomic_write(Path(out) / "sweep.md", ("\n".join(lines) + "\n").encode())


def _cell(value) -> str:
    """A table cell: a float with 4 significant digits, a return (hundreds) with 4 decimals, as sweep.csv
    holds it, so that two different cells never read the same."""
    if not isinstance(value, float):
        return str(value)
    return f"{value:.4f}" if abs(value) >= 1 else f"{value:.4g}"
