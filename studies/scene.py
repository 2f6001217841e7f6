"""A study's scene: via-points, obstacle, rewards, robot and refinement settings, from TOML.

Positions of via-points and the obstacle are in demonstration coordinates (WAM frame 0, metres);
a study scales them into the continuum robot's frame. Unknown or missing keys are errors.
"""

from __future__ import annotations

import hashlib
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

PACKAGE_DIR = Path(__file__).resolve().parent
DEFAULT_SCENE = PACKAGE_DIR / "scenes" / "paper.toml"


REWARD_COMPONENT_CHOICES = ("auto", "dirichlet")  # "auto": K^r of lowest BIC
CONTEXTS = ("time", "time+obstacle_distance")


class SceneError(ValueError):
    """A scene file that cannot be used, with what is wrong and what is expected."""


@dataclass(frozen=True)
class Demonstration:
    file: Path  # WAM joint trajectory CSV (t,q1..q7), relative paths resolved from the scene file
    link_radius: float  # m: WAM links are grown by this for the demonstration's contact check


@dataclass(frozen=True)
class Rewards:
    alpha: float  # 1/m in demonstration coordinates (eq. 4)
    components: int | str  # K^r, or "auto" (by BIC) or "dirichlet" (Dirichlet-process mixture)
    context: str  # "time", or "time+obstacle_distance" (a 2-D context, Section V)
    viapoints: tuple  # ((x, y, z), ...) demonstration coordinates


@dataclass(frozen=True)
class Obstacle:
    center: tuple  # (x, y, z) demonstration coordinates
    radius: float  # m, demonstration coordinates


@dataclass(frozen=True)
class Robot:
    modules: int
    rest_length: float  # m
    body_radius: float  # m


@dataclass(frozen=True)
class Policy:
    time_steps: int  # N: the demonstration is resampled to N steps
    components: int  # K^q


@dataclass(frozen=True)
class Refinement:
    best: int  # M
    initial_exploration: float  # std of the first samples, in rest lengths (q) and durations (t)
    min_exploration: float  # std of Σ0, same units
    runs: int
    iterations: int


@dataclass(frozen=True)
class Generalize:
    viapoint_sets: tuple  # (((x, y, z), ...), ...): displaced via-points, demonstration coordinates


@dataclass(frozen=True)
class Midpoint:
    point: float  # arc parameter s of the tracked body point
    lock: str  # the locked task: "tip_pose" (5-D, the paper's) or "tip_position" (3-D)
    viapoints: tuple  # 1-based indices of the via-points used as candidates
    tip_position: tuple  # (x, y, z) robot frame, metres: the locked tip
    tip_angles: tuple  # (θ1, θ2) radians: the locked tip axis
    tracking_gain: float  # 1/s: pull of the nullspace motion towards the policy's configuration
    obstacle_center: tuple  # (x, y, z) demonstration coordinates: the obstacle of this study (Fig. 6)
    obstacle_radius: float  # m, demonstration coordinates
    best: int  # M
    runs: int
    iterations: int
    initial_exploration: float
    min_exploration: float


@dataclass(frozen=True)
class Scene:
    path: Path
    name: str
    demonstration: Demonstration
    rewards: Rewards
    obstacle: Obstacle
    robot: Robot
    policy: Policy
    refinement: Refinement
    generalize: Generalize
    midpoint: Midpoint
    sha256: str = field(default="")


_SECTIONS = {
    "demonstration": Demonstration,
    "rewards": Rewards,
    "obstacle": Obstacle,
    "robot": Robot,
    "policy": Policy,
    "refinement": Refinement,
    "generalize": Generalize,
    "midpoint": Midpoint,
}


def _point(value, where: str) -> tuple:
    array = np.asarray(value, dtype=float) if _is_numeric_list(value) else None
    if array is None or array.shape != (3,) or not np.all(np.isfinite(array)):
        raise SceneError(f"{where} must be [x, y, z] (three finite numbers, metres), got {value!r}")
    return tuple(float(v) for v in array)


def _is_numeric_list(value) -> bool:
    return isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)


def _number(value, where: str, kind=float, positive: bool = True) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (kind is int and not isinstance(value, int)):
        raise SceneError(f"{where} must be {'an integer' if kind is int else 'a number'}, got {value!r}")
    if not np.isfinite(value) or (positive and value <= 0):
        raise SceneError(f"{where} must be a positive finite number, got {value!r}")
    return kind(value)


def _convert(section: str, key: str, value, path: Path):
    where = f"[{section}] {key}"
    if (section, key) == ("rewards", "components") and isinstance(value, str):
        if value not in REWARD_COMPONENT_CHOICES:
            raise SceneError(f"{where} must be a number of components or one of {list(REWARD_COMPONENT_CHOICES)}, got {value!r}")
        return value
    if (section, key) == ("rewards", "context"):
        if value not in CONTEXTS:
            raise SceneError(f"{where} must be one of {list(CONTEXTS)}, got {value!r}")
        return value
    if (section, key) == ("midpoint", "lock"):
        from nullspace.tasks import LOCKS

        if value not in LOCKS:
            raise SceneError(f"{where} must be one of {sorted(LOCKS)}, got {value!r}")
        return value
    if (section, key) == ("demonstration", "file"):
        if not isinstance(value, str):
            raise SceneError(f"{where} must be a path string, got {value!r}")
        return (path.parent / value).resolve()
    if key in ("viapoints",) and section == "rewards":
        if not isinstance(value, list) or not value:
            raise SceneError(f"{where} must be a non-empty list of [x, y, z] points")
        return tuple(_point(v, f"{where}[{i}]") for i, v in enumerate(value))
    if key == "viapoint_sets":
        if not isinstance(value, list) or not value:
            raise SceneError(f"{where} must be a non-empty list of via-point lists")
        return tuple(tuple(_point(p, f"{where}[{i}][{j}]") for j, p in enumerate(s)) for i, s in enumerate(value))
    if (section, key) == ("midpoint", "viapoints"):
        if not isinstance(value, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in value):
            raise SceneError(f"{where} must be a list of 1-based via-point indices, got {value!r}")
        return tuple(value)
    if key in ("center", "tip_position", "obstacle_center"):
        return _point(value, where)
    if key == "tip_angles":
        array = np.asarray(value, dtype=float) if _is_numeric_list(value) else None
        if array is None or array.shape != (2,):
            raise SceneError(f"{where} must be [θ1, θ2] in radians, got {value!r}")
        return tuple(float(v) for v in array)
    if key in ("modules", "components", "time_steps", "best", "runs", "iterations"):
        return _number(value, where, int)
    if key in ("point", "tracking_gain"):
        return _number(value, where, float, positive=False)
    return _number(value, where)


def load_scene(path: str | Path = DEFAULT_SCENE) -> Scene:
    """Read and validate a scene TOML file; raises :class:`SceneError` saying what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"scene file not found: {path}")
    raw = path.read_bytes()
    try:
        document = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise SceneError(f"scene {path} is not valid TOML: {error}") from None
    unknown = sorted(set(document) - set(_SECTIONS) - {"name"})
    if unknown:
        raise SceneError(f"scene {path}: unknown section(s) {unknown}; expected {sorted(_SECTIONS)} and 'name'")
    if not isinstance(document.get("name"), str):
        raise SceneError(f"scene {path}: missing 'name' (a string)")
    sections = {}
    for section, cls in _SECTIONS.items():
        table = document.get(section)
        if not isinstance(table, dict):
            raise SceneError(f"scene {path}: missing section [{section}]")
        expected = [f.name for f in fields(cls)]
        extra, missing = sorted(set(table) - set(expected)), [k for k in expected if k not in table]
        if extra:
            raise SceneError(f"scene {path}: unknown key(s) {extra} in [{section}]; expected {expected}")
        if missing:
            raise SceneError(f"scene {path}: missing key(s) {missing} in [{section}]")
        sections[section] = cls(**{k: _convert(section, k, table[k], path) for k in expected})
    scene = Scene(path=path.resolve(), name=document["name"], sha256=hashlib.sha256(raw).hexdigest(), **sections)
    _check_consistency(scene)
    return scene


def _check_consistency(scene: Scene) -> None:
    n_via = len(scene.rewards.viapoints)
    for i, viapoints in enumerate(scene.generalize.viapoint_sets):
        if len(viapoints) != n_via:
            raise SceneError(f"[generalize] viapoint_sets[{i}] has {len(viapoints)} points; [rewards] has {n_via}")
    if not all(1 <= i <= n_via for i in scene.midpoint.viapoints) or not scene.midpoint.viapoints:
        raise SceneError(f"[midpoint] viapoints must be indices in 1..{n_via}, got {list(scene.midpoint.viapoints)}")
    if not 0 < scene.midpoint.point <= scene.robot.modules:
        raise SceneError(f"[midpoint] point must be an arc parameter in (0, {scene.robot.modules}]")
    reward_components = scene.rewards.components if isinstance(scene.rewards.components, int) else 1
    if scene.policy.components > scene.policy.time_steps or reward_components > scene.policy.time_steps:
        raise SceneError("[policy] time_steps must be at least the number of GMM components")
