"""The results schema: what ``summary.json`` holds, as typed dataclasses with to/from JSON.

Documented key by key in ``docs/results.md``. Keys are only ever added, never renamed; a reader
can check ``schema_version`` (this module's :data:`SCHEMA_VERSION`). A study may add top-level keys
of its own (``Summary.study_fields``, e.g. the midpoint study's locked task); they keep their names.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from studies.errors import InputError

SCHEMA_VERSION = 1


def strict_json(record: Any, **options: Any) -> str:
    """``record`` as strict JSON text: NaN and infinity are refused (a ValueError), never written as
    the bare tokens that strict parsers reject. Every JSON file the project writes goes through here."""
    return json.dumps(record, allow_nan=False, **options)


def read_json(text: str) -> Any:
    """JSON text as Python values; NaN, Infinity and -Infinity tokens are refused (a ValueError)."""
    def refuse(token: str) -> None:
        raise ValueError(f"{token} is not a JSON number")
    return json.loads(text, parse_constant=refuse)


def digest(record: dict[str, Any]) -> str:
    """The sha256 of a JSON record (its keys sorted), but its own ``digest`` key: summary.json and
    run.json hold theirs, so that an edit of either is seen."""
    return hashlib.sha256(strict_json({k: v for k, v in record.items() if k != "digest"}, sort_keys=True).encode()).hexdigest()


def with_digest(record: dict[str, Any]) -> str:
    """``record`` as JSON text, its :func:`digest` added."""
    return strict_json({**record, "digest": digest(record)}, indent=2)


@dataclass
class Returns:
    """Returns of eq. 3."""

    demo: float  # the demonstration, against the study's candidates
    initial: list[float]  # per run: the transferred policy
    final: list[float]  # per run: its best policy
    curve_mean: list[float]  # per iteration: mean over runs of the trial's return
    curve_std: list[float]


@dataclass
class ViapointDistance:
    """Closest approach (m) of the tracked point to each via-point."""

    names: list[str]
    demo: list[float]  # per via-point
    initial: list[list[float]]  # per run, per via-point
    final: list[list[float]]


@dataclass
class ContactFree:
    demo: bool
    initial: list[bool]  # per run
    final: list[bool]


@dataclass
class ModuleStretch:
    """The shortest and longest module arc length over a motion, in rest lengths."""

    limits: list[float]  # [min_stretch, max_stretch] of the scene's [robot]
    initial: list[list[float]]  # per run: [shortest, longest] over the transferred policy's motion
    final: list[list[float]]  # per run: the same over its final motion
    final_within_limits: list[bool]  # per run: every module within the limits at every step


@dataclass
class Claims:
    """The paper's claims, counted over the runs. A run counts as closer (than the demonstration,
    than the initial policy) only if its final motion is also contact-free and within the limits."""

    relevant_viapoints: list[str]  # profile max ≥ the relevance threshold
    irrelevant_profile_max: float  # largest profile of an irrelevant via-point
    initial_contact_steps: int  # time steps the transferred policy touches an obstacle
    runs_improved: int  # final return > initial
    runs_closer_than_demo: int  # valid, and closer than the demonstration to every relevant via-point
    runs_closer_than_initial: int  # valid, and closer than the initial policy to every relevant via-point
    runs_contact_free: int
    runs_within_limits: int | None = None  # every module within the robot's limits at every step (None: not recorded)


_NESTED = {"return": Returns, "viapoint_distance": ViapointDistance, "contact_free": ContactFree, "claims": Claims}
_OPTIONAL_NESTED = {"module_stretch": ModuleStretch}  # added later: a summary without it still reads


@dataclass
class Summary:
    """One study (or one via-point set of a generalisation)."""

    study: str
    seed: int
    runs: int
    iterations: int
    scene: str  # scene file
    demo: str  # demonstration file
    hashes: dict[str, str | None]  # scene_sha256, demo_sha256, urdf_sha256, robot_urdf_sha256 (None: a continuum robot), source_sha256
    versions: dict[str, str]  # package versions
    wall_time_s: float
    partial: bool  # an interrupted study: resume it
    candidates: list[str]  # reward candidates, in the columns' order
    viapoints: list[list[float]]  # in the robot's frame (scaled), m
    scale: float  # robot frame / demonstration frame
    tracked_point: float | str  # arc parameter s of the tracked point, or the name of an arm's frame
    reward_profile_max: list[float]  # per candidate
    reward_components: int  # K^r
    reward_context: str
    returns: Returns  # JSON key "return"
    viapoint_distance: ViapointDistance
    contact_free: ContactFree
    claims: Claims
    iterations_done: int
    module_stretch: ModuleStretch | None = None
    update_rule: dict[str, Any] = field(default_factory=dict)  # the refinement's rule and its settings
    timings_s: dict[str, float] = field(default_factory=dict)  # wall_time_s split: setup, refinement, outputs
    tip_drift: dict[str, float | None] | None = None  # locked-task drift over every step of every trial (null: not finite)
    tip_drift_per_run: dict[str, list] | None = None
    study_fields: dict[str, Any] = field(default_factory=dict)  # a study's own top-level keys
    schema_version: int = SCHEMA_VERSION

    def to_json(self) -> dict[str, Any]:
        record: dict[str, Any] = {}
        for f in fields(self):
            if f.name == "study_fields":
                continue
            value = getattr(self, f.name)
            if value is None:
                continue
            record["return" if f.name == "returns" else f.name] = asdict(value) if f.name in _FIELD_OF else value
        clash = set(self.study_fields) & set(record)
        if clash:
            raise ValueError(f"study fields {sorted(clash)} would overwrite summary keys")
        record.update(self.study_fields)
        return record

    @classmethod
    def from_json(cls, record: dict[str, Any]) -> "Summary":
        record = dict(record)
        names = {f.name for f in fields(cls)} - {"study_fields", "returns"}
        values: dict[str, Any] = {}
        for key, nested in _NESTED.items():
            values["returns" if key == "return" else key] = nested(**record.pop(key))
        for key, nested in _OPTIONAL_NESTED.items():
            if key in record:
                values[key] = nested(**record.pop(key))
        for name in names - set(values):
            if name in record:
                values[name] = record.pop(name)
        values["study_fields"] = record
        return cls(**values)

    def write_text(self) -> str:
        return with_digest(self.to_json())


_FIELD_OF = {"returns", "viapoint_distance", "contact_free", "claims", "module_stretch"}


@dataclass
class GeneralizeSummary:
    """A generalisation: one :class:`Summary` per via-point set (each also in ``set_<k>/``)."""

    sets: list[Summary]
    study: str = "generalize"
    schema_version: int = SCHEMA_VERSION

    def to_json(self) -> dict[str, Any]:
        return {"study": self.study, "schema_version": self.schema_version, "sets": [s.to_json() for s in self.sets]}

    @classmethod
    def from_json(cls, record: dict[str, Any]) -> "GeneralizeSummary":
        return cls([Summary.from_json(s) for s in record["sets"]], record.get("study", "generalize"),
                   record.get("schema_version", SCHEMA_VERSION))

    def write_text(self) -> str:
        return with_digest(self.to_json())


class EditedSummary(InputError):
    """A summary.json whose digest does not match its contents (edited, or damaged)."""


def read_summary(path: Path) -> Summary | GeneralizeSummary:
    """A ``summary.json`` of either kind, as ctxreward wrote it: else :class:`EditedSummary`."""
    try:
        record = read_json(Path(path).read_text())
    except (ValueError, RecursionError) as error:  # not JSON (cut short, say), not UTF-8, nested too deep, a NaN
        raise EditedSummary(f"{Path(path).name} is damaged ({type(error).__name__}: {str(error)[:100]}): {path}") from None
    if not isinstance(record, dict) or record.get("digest") != digest(record):
        raise EditedSummary(f"{Path(path).name} was edited after the study wrote it (it does not hold the digest of its "
                            f"contents): {path}")
    del record["digest"]
    return GeneralizeSummary.from_json(record) if "sets" in record else Summary.from_json(record)
