"""A study's scene, from TOML: the sections every study reads, and the sections of each study.

Common sections: ``name``, [demonstration], [rewards], [obstacle], [robot], [policy]. A study
declares its own sections (``[refinement]`` of the tip study, ``[midpoint]``, ...) as dataclasses
whose fields say how each key is read (:func:`scene_field`); :func:`load_scene` validates the
sections it is given, and a study asks for its own with :meth:`Scene.section`.

Positions of via-points and obstacles are in demonstration coordinates (WAM frame 0, metres); a
study scales them into the target robot's frame (and, for an arm, places them where [robot]
placement says). [robot] describes a continuum robot (modules, rest_length) or a serial arm from a
URDF (urdf, tip_frame, placement); unknown or missing keys are errors.
"""

from __future__ import annotations

import hashlib
import tomllib
from collections.abc import Callable, Mapping
import dataclasses
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from kinematics.errors import file_problem
from studies.errors import InputError, SceneError
from studies.pipeline.settings import REWARD_COMPONENTS

PACKAGE_DIR = Path(__file__).resolve().parents[1]  # studies/
DEFAULT_SCENE = PACKAGE_DIR / "scenes" / "paper.toml"


def suite_scenes() -> list[Path]:
    """The scene suite made by ``studies.tools.make_scenes``: ``scenes/suite_*.toml``."""
    return sorted((PACKAGE_DIR / "scenes").glob("suite_*.toml"))

CONTEXTS = ("time", "time+obstacle_distance")

Reader = Callable[[Any, str, Path], Any]  # (TOML value, "[section] key", scene file) -> value


def scene_field(read: Reader, default: Any = dataclasses.MISSING) -> Any:
    """A dataclass field read from a scene key by ``read`` (which raises :class:`SceneError`); with
    a ``default``, the key may be left out (fields with defaults come last in their dataclass)."""
    return field(default=default, metadata={"read": read})


# --- readers of one key ---------------------------------------------------------------------------

def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _number(value, where: str, integer: bool, minimum: float | None, strict: bool):
    if not _is_number(value) or (integer and not isinstance(value, int)):
        raise SceneError(f"{where} must be {'an integer' if integer else 'a number'}, got {value!r}")
    if isinstance(value, float) and not np.isfinite(value):
        raise SceneError(f"{where} must be finite, got {value!r}")
    if minimum is not None and (value <= minimum if strict else value < minimum):
        kind = "an integer" if integer else "a number"
        bound = "positive" if strict and minimum == 0 else "non-negative" if minimum == 0 else f">= {minimum:g}"
        raise SceneError(f"{where} must be {kind} {bound}, got {value!r}" if bound.startswith(">") else
                         f"{where} must be a {bound} {'integer' if integer else 'number'}, got {value!r}")
    return int(value) if integer else float(value)


def positive(value, where: str, path: Path) -> float:
    """A finite number > 0."""
    return _number(value, where, False, 0.0, True)


def non_negative(value, where: str, path: Path) -> float:
    """A finite number >= 0."""
    return _number(value, where, False, 0.0, False)


def count(value, where: str, path: Path) -> int:
    """An integer >= 1."""
    return _number(value, where, True, 1, False)


def within(read: Reader, low: float, high: float, unit: str = "") -> Reader:
    """``read``, and then a value in [low, high] (a sane range: beyond it a study means nothing or
    runs out of memory, so the key is named before anything is built)."""
    def bounded(value, where: str, path: Path):
        number = read(value, where, path)
        if not low <= number <= high:
            raise SceneError(f"{where} must be in [{low:g}, {high:g}]{' ' + unit if unit else ''}, got {value!r}")
        return number
    return bounded


COORDINATE_LIMIT = 100.0  # m: a position farther than this from the origin is a typo, not a scene


def xyz(value, where: str, path: Path | None = None) -> tuple:
    """[x, y, z], three finite numbers (metres)."""
    if not (isinstance(value, list) and len(value) == 3 and all(_is_number(v) and abs(v) <= COORDINATE_LIMIT for v in value)):
        raise SceneError(f"{where} must be [x, y, z] (three finite numbers, metres, within ±{COORDINATE_LIMIT:g}), got {value!r}")
    return tuple(float(v) for v in value)


def xyz_list(value, where: str, path: Path) -> tuple:
    """A non-empty list of [x, y, z]."""
    if not isinstance(value, list) or not value:
        raise SceneError(f"{where} must be a non-empty list of [x, y, z] points")
    return tuple(xyz(v, f"{where}[{i}]") for i, v in enumerate(value))


def xyz_sets(value, where: str, path: Path) -> tuple:
    """A non-empty list of non-empty lists of [x, y, z]."""
    if not isinstance(value, list) or not value:
        raise SceneError(f"{where} must be a non-empty list of via-point lists")
    return tuple(xyz_list(s, f"{where}[{i}]", path) for i, s in enumerate(value))


def _pair(value, where: str, what: str) -> tuple:
    if not (isinstance(value, list) and len(value) == 2 and all(_is_number(v) and abs(v) <= COORDINATE_LIMIT for v in value)):
        raise SceneError(f"{where} must be {what} (within ±{COORDINATE_LIMIT:g}), got {value!r}")
    return tuple(float(v) for v in value)


def angles(value, where: str, path: Path) -> tuple:
    """[θ1, θ2] in radians."""
    return _pair(value, where, "[θ1, θ2] in radians")


def plane_point(value, where: str, path: Path) -> tuple:
    """[x, y] in metres."""
    return _pair(value, where, "[x, y] (two finite numbers, metres)")


def indices(value, where: str, path: Path) -> tuple:
    """A non-empty list of 1-based indices."""
    if not (isinstance(value, list) and value and all(isinstance(i, int) and not isinstance(i, bool) for i in value)):
        raise SceneError(f"{where} must be a non-empty list of 1-based via-point indices, got {value!r}")
    return tuple(value)


def one_of(choices) -> Reader:
    """A string among ``choices``."""
    def read(value, where: str, path: Path) -> str:
        if value not in choices:
            raise SceneError(f"{where} must be one of {sorted(choices)}, got {value!r}")
        return value
    return read


def parsed_string(parse: Callable[[str], Any], expected: str) -> Reader:
    """A string read by ``parse`` into what it names (``parse`` raises an :class:`InputError` saying why not)."""
    def read(value, where: str, path: Path):
        if not isinstance(value, str):
            raise SceneError(f"{where} must be a string, {expected}, got {value!r}")
        try:
            return parse(value)
        except InputError as error:
            raise SceneError(f"{where}: {error}") from None
    return read


def relative_path(value, where: str, path: Path) -> Path:
    """A path string, resolved from the scene file's folder."""
    if not isinstance(value, str):
        raise SceneError(f"{where} must be a path string, got {value!r}")
    return (path.parent / value).resolve()


class StudySection:
    """Base of a study's own scene section: a frozen dataclass whose fields are made with :func:`scene_field`."""

    def check(self, scene: "Scene") -> None:
        """Rules across sections (e.g. via-point indices within [rewards]); raise :class:`SceneError`."""


# --- the common sections --------------------------------------------------------------------------

@dataclass(frozen=True)
class Demonstration:
    file: Path = scene_field(relative_path)  # WAM joint trajectory CSV (t,q1..q7)
    link_radius: float = scene_field(within(positive, 0, 1, "m"))  # m: WAM links are grown by this for the demonstration's contact check


@dataclass(frozen=True)
class Rewards:
    alpha: float = scene_field(within(positive, 1e-3, 1e4, "1/m"))  # 1/m in demonstration coordinates (eq. 4)
    components: int | str = scene_field(REWARD_COMPONENTS.scene_key)  # K^r, "auto" (by BIC) or "dirichlet"
    context: str = scene_field(one_of(CONTEXTS))  # "time", or "time+obstacle_distance" (a 2-D context)
    viapoints: tuple = scene_field(xyz_list)  # ((x, y, z), ...) demonstration coordinates


@dataclass(frozen=True)
class Obstacle:
    center: tuple = scene_field(xyz)  # (x, y, z) demonstration coordinates
    radius: float = scene_field(within(positive, 1e-4, 10, "m"))  # m, demonstration coordinates


SHIPPED_URDFS = PACKAGE_DIR.parent / "kinematics" / "data"  # a bare name such as "panda" is <name>.urdf here


def urdf_path(value, where: str, path: Path) -> Path:
    """A URDF: a shipped robot's name ("panda", "ur5", "wam7": ``kinematics/data/<name>.urdf``) or a
    path resolved from the scene file's folder."""
    if not isinstance(value, str) or not value:
        raise SceneError(f"{where} must be a shipped robot's name or a URDF path string, got {value!r}")
    shipped = SHIPPED_URDFS / f"{value}.urdf"
    if "/" not in value and not value.endswith(".urdf") and shipped.is_file():
        return shipped
    resolved = (path.parent / value).resolve()
    if not resolved.is_file():
        names = sorted(p.stem for p in SHIPPED_URDFS.glob("*.urdf"))
        raise SceneError(f"{where} = {value!r}: no such file {resolved} (paths are relative to the scene's folder); "
                         f"expected a URDF path or one of {names}")
    return resolved


def name_string(value, where: str, path: Path) -> str:
    """A non-empty string (a frame name)."""
    if not isinstance(value, str) or not value:
        raise SceneError(f"{where} must be a non-empty string, got {value!r}")
    return value


def joint_values(value, where: str, path: Path) -> tuple:
    """A table joint name → value (rad or m): ((name, value), ...)."""
    if not (isinstance(value, dict) and all(_is_number(v) and np.isfinite(v) for v in value.values())):
        raise SceneError(f"{where} must be a table of joint name = value (radians or metres), got {value!r}")
    return tuple((str(k), float(v)) for k, v in value.items())


def numbers(value, where: str, path: Path) -> tuple:
    """A non-empty list of finite numbers (joint values, rad or m)."""
    if not (isinstance(value, list) and value and all(_is_number(v) and np.isfinite(v) for v in value)):
        raise SceneError(f"{where} must be a non-empty list of finite numbers (joint values), got {value!r}")
    return tuple(float(v) for v in value)


CONTINUUM_KEYS = ("modules", "rest_length", "min_stretch", "max_stretch")
ARM_KEYS = ("urdf", "tip_frame", "locked", "start", "placement")


@dataclass(frozen=True)
class Robot:
    """A continuum robot (modules, rest_length[, min_stretch, max_stretch]) or, with ``urdf``, a serial
    arm (urdf, tip_frame, placement[, locked, start]); body_radius for both."""

    body_radius: float = scene_field(within(positive, 1e-4, 1, "m"))  # m
    modules: int | None = scene_field(within(count, 1, 12), None)
    rest_length: float | None = scene_field(within(positive, 1e-3, 10, "m"), None)  # m
    min_stretch: float | None = scene_field(positive, None)  # shortest module arc length a motion may need, in rest lengths (default 0.25)
    max_stretch: float | None = scene_field(within(positive, 0, 100), None)  # longest, in rest lengths (default 2.5)
    urdf: Path | None = scene_field(urdf_path, None)  # an arm: a shipped name ("panda", "ur5") or a URDF path
    tip_frame: str | None = scene_field(name_string, None)  # the arm's tip frame (a link name)
    locked: tuple = scene_field(joint_values, ())  # joints held still, {name = value}; joints off the chain default to 0
    start: tuple | None = scene_field(numbers, None)  # the arm's start configuration, joint values (default: mid-range)
    placement: tuple | None = scene_field(xyz, None)  # m, the arm's base frame: where the scaled demonstration's centroid goes

    @property
    def is_arm(self) -> bool:
        """Whether the section describes an arm (it names a URDF)."""
        return self.urdf is not None

    @property
    def stretch_range(self) -> tuple[float, float]:
        """(min_stretch, max_stretch) with their defaults (0.25, 2.5)."""
        return (0.25 if self.min_stretch is None else self.min_stretch, 2.5 if self.max_stretch is None else self.max_stretch)


@dataclass(frozen=True)
class Policy:
    time_steps: int = scene_field(within(count, 1, 5000))  # N: the demonstration is resampled to N steps
    components: int = scene_field(within(count, 1, 50))  # K^q


COMMON_SECTIONS: dict[str, type] = {
    "demonstration": Demonstration, "rewards": Rewards, "obstacle": Obstacle, "robot": Robot, "policy": Policy,
}


@dataclass(frozen=True)
class Scene:
    path: Path
    name: str
    demonstration: Demonstration
    rewards: Rewards
    obstacle: Obstacle
    robot: Robot
    policy: Policy
    sections: Mapping[str, Any] = field(default_factory=dict)  # the study sections present, read
    sha256: str = ""

    def section(self, name: str) -> Any:
        """A study section, e.g. ``scene.section("midpoint")``; a clear error if the file has none."""
        if name not in self.sections:
            raise SceneError(f"scene {self.path} has no [{name}] section, which this study needs")
        return self.sections[name]


def read_section(cls: type, table, section: str, path: Path) -> Any:
    """One TOML table as the dataclass ``cls`` (every field read by its :func:`scene_field` reader)."""
    if not isinstance(table, dict):
        raise SceneError(f"scene {path}: [{section}] must be a table")
    expected = [f.name for f in fields(cls)]
    required = [f.name for f in fields(cls) if f.default is dataclasses.MISSING]
    extra, missing = sorted(set(table) - set(expected)), [k for k in required if k not in table]
    if extra:
        raise SceneError(f"scene {path}: unknown key(s) {extra} in [{section}]; expected {expected}")
    if missing:
        raise SceneError(f"scene {path}: missing key(s) {missing} in [{section}]")
    try:
        return cls(**{f.name: f.metadata["read"](table[f.name], f"[{section}] {f.name}", path) for f in fields(cls)
                      if f.name in table})
    except SceneError as error:
        raise SceneError(f"scene {path}: {error}") from None


def load_scene(path: str | Path = DEFAULT_SCENE, sections: Mapping[str, type] | None = None,
               other_sections: bool = False) -> Scene:
    """Read and validate a scene TOML file; raises :class:`SceneError` saying what is wrong.

    ``sections``: the study sections to read (name → dataclass), each checked if the file has it.
    A section that is neither common nor in ``sections`` is an error, unless ``other_sections``
    (a study reading only its own sections of a file that also serves other studies)."""
    path = Path(path)
    sections = dict(sections or {})
    problem = file_problem(path, "scene file")
    if problem:
        raise SceneError(problem)
    raw = path.read_bytes()
    try:
        document = tomllib.loads(raw.decode("utf-8-sig"))  # (-sig: a byte-order mark, as some editors write)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise SceneError(f"scene {path} is not valid TOML: {error}") from None
    known = set(COMMON_SECTIONS) | set(sections) | {"name"}
    unknown = sorted(set(document) - known)
    if unknown and not other_sections:
        raise SceneError(f"scene {path}: unknown section(s) {unknown}; expected {sorted(known - {'name'})} and 'name'")
    if "name" not in document:
        raise SceneError(f"scene {path}: missing 'name' (a string)")
    if not isinstance(document["name"], str):
        raise SceneError(f"scene {path}: 'name' must be a string, got {document['name']!r:.80}")
    common = {}
    for name, cls in COMMON_SECTIONS.items():
        if name not in document:
            raise SceneError(f"scene {path}: missing section [{name}]")
        common[name] = read_section(cls, document[name], name, path)
    study = {name: read_section(cls, document[name], name, path) for name, cls in sections.items() if name in document}
    scene = Scene(path=path.resolve(), name=document["name"], sections=study, sha256=hashlib.sha256(raw).hexdigest(), **common)
    _check_common(scene)
    for value in study.values():
        value.check(scene)
    return scene


STEPS_PER_COMPONENT = 10  # time steps the policy needs per GMM component to be fitted


def _check_common(scene: Scene) -> None:
    reward_components = scene.rewards.components if isinstance(scene.rewards.components, int) else 1
    needed = STEPS_PER_COMPONENT * max(scene.policy.components, reward_components)
    if scene.policy.time_steps < needed:
        raise SceneError(f"scene {scene.path}: [policy] time_steps must be at least {needed} "
                         f"({STEPS_PER_COMPONENT} per GMM component), got {scene.policy.time_steps}")
    robot = scene.robot
    given = {f.name for f in fields(robot) if getattr(robot, f.name) not in (None, ())}
    if robot.is_arm:
        wrong, missing = sorted(given & set(CONTINUUM_KEYS)), [k for k in ("tip_frame", "placement") if k not in given]
        kind = "an arm ([robot] urdf given)"
    else:
        wrong, missing = sorted(given & set(ARM_KEYS)), [k for k in ("modules", "rest_length") if k not in given]
        kind = "a continuum robot (no [robot] urdf)"
    if wrong:
        raise SceneError(f"scene {scene.path}: [robot] key(s) {wrong} do not apply to {kind}")
    if missing:
        raise SceneError(f"scene {scene.path}: missing key(s) {missing} in [robot] for {kind}")
    low, high = robot.stretch_range
    if not robot.is_arm and not low < 1.0 < high:
        raise SceneError(f"scene {scene.path}: [robot] min_stretch < 1 < max_stretch is needed, "
                         f"got {low} and {high}")

