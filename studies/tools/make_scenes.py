"""Make the scene suite ``studies/scenes/suite_*.toml`` with their demonstrations (deterministic).

Every scene is built the way ``scenes/paper.toml`` was, from a :class:`Recipe`:

1. Via-points (demonstration coordinates, WAM frame 0): one irrelevant, far from the motion, and
   two relevant ones that the demonstration passes at about 3 cm (its tool path goes through
   waypoints 3 cm from them, on a minimum-jerk timing: ``studies.tools.make_demo``).
2. The demonstration: joint trajectory by the project's position IK on the shipped WAM URDF.
3. The tip study's obstacle: the transferred policy (the scaled demonstration by least-squares IK
   of the continuum robot, ``studies.builtin.tip``) is rolled out, and the obstacle is put against its
   body, below its tip, at the time the tip passes the via-point named by ``contact_at``: the
   transferred body touches it for a few steps while the tip passes that via-point, so that
   escaping contact and passing the via-point compete.
4. The midpoint study's obstacle: the same against the tip-locked transfer (``studies.builtin.midpoint``),
   on the body above the tracked point.

Each obstacle is placed by trying a few arc positions, directions around the body and depths in a
fixed order, and taking the first that passes every check (:func:`check_scene`): demonstration
2–4 cm from each relevant via-point and more than 0.3 m from the irrelevant one; no WAM link
(grown by the link radius) touches either obstacle; the transferred body touches each obstacle
for 4–20 steps around the passage of the named via-point; the transferred path of each study passes
each relevant via-point at no less than a third of the (scaled) demonstration's distance, so that
"closer than the initial policy" is a claim with room to be tested (a transferred path is the GMR
of a 3-component fit, which cuts the demonstration's corners and can pass a via-point far closer
than the demonstration). Run

    python -m studies.tools.make_scenes

to regenerate the suite (a test checks every shipped suite scene against the same checks),

    python -m studies.tools.make_scenes --held-out DIR                    # the three held-out recipes
    python -m studies.tools.make_scenes --held-out DIR --random 12 --seed 1  # 12 random recipes that pass

to make scenes the suite never saw, for checking that a rule or a setting chosen on the suite
holds elsewhere. With ``--urdf`` (a shipped arm's name such as ``panda`` or ``ur5``, or a URDF path),
``--tip-frame`` and ``--placement`` (and ``--start``, ``--locked``, ``--body-radius`` as needed), the
held-out or random recipes are made for that arm instead (:class:`ArmTarget`): the same
demonstrations and the same checks, against the arm's transferred motion (its chain polyline for
the body, s along it for the arcs). An arm's scene has a [midpoint] where one passes the checks
(:func:`add_arm_midpoint`: the hand's position locked, the point with 70 % of the chain's length
tracked, the demonstration centred where that point can go and scaled by the first of
:data:`MIDPOINT_SCALES` that works); else it
has the tip study alone, and says why:

    python -m studies.tools.make_scenes --held-out DIR --random 4 --seed 7 --urdf panda --tip-frame panda_hand \
        --placement 0.45,0,0.35 --start=0,-0.785,0,-2.356,0,1.571,0.785 --locked panda_finger_joint1=0.02

With ``--demo FILE`` (a demonstration of one's own, e.g. from ``ctxreward demo``), one scene for it:
the via-points are put on its tool path (:func:`viapoints_for`) instead of the path through them,
and the obstacles are placed and checked as above:

    python -m studies.tools.make_scenes --demo my_demo.csv --out my_scene.toml

The checks do not tell whether a scene's claims can be reached at all (that would take a witness
policy). ``ctxreward probe --scene FILE`` (``studies.tools.probe``), a long CMA-ES search
aimed at the claims themselves, is the practical test (docs/record/ has what it found).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from kinematics import WamArm
from kinematics.arm_robot import ArmRobot
from kinematics.errors import InputError
from policy import ObstacleReward
from studies.tools.make_demo import make_demonstration, write_csv
from studies.builtin.midpoint import STUDY as MIDPOINT
from studies.pipeline.scene import PACKAGE_DIR, SHIPPED_URDFS
from studies.pipeline.setup import StudySpec
from studies.builtin.tip import STUDY as TIP
from studies.pipeline.transfer import Placement, make_robot

LINK_RADIUS = 0.04  # m: the WAM links grown for the demonstration's contact check
OFFSET = 0.03  # m: the demonstration passes this far from each relevant via-point
MIDPOINT_RADIUS = 0.035  # m: the midpoint study's obstacle (demonstration coordinates)
CONTACT_STEPS = (4, 20)  # transferred body in contact for this many of the 200 steps (paper.toml: 9)
ROOM = 1 / 3  # the transferred path passes each relevant via-point at least this share of the demonstration's distance
TRACKED_SHARE = 0.7  # an arm's midpoint study tracks the first point (s on a 0.1 grid) this share of its chain's length out
MIDPOINT_SCALES = (0.4, 0.3, 0.5, 0.25)  # an arm's tracked path / the demonstration, tried in this order


@dataclass(frozen=True)
class ArmTarget:
    """A serial arm as the target robot of a recipe: the [robot] keys of its scenes (``studies.pipeline.scene.Robot``)."""

    urdf: str  # a shipped robot's name ("panda", "ur5": kinematics/data/<name>.urdf) or a URDF path
    tip_frame: str
    placement: tuple  # (x, y, z) m, the arm's base frame: where the scaled demonstration's centroid goes
    start: tuple | None = None  # joint values (rad or m); default: the middle of each joint's range
    locked: tuple = ()  # ((joint name, value), ...): joints off the chain to the tip held still
    body_radius: float = 0.04  # m: the links' radius around the chain polyline

    @property
    def shipped(self) -> bool:
        return "/" not in self.urdf and not self.urdf.endswith(".urdf") and (SHIPPED_URDFS / f"{self.urdf}.urdf").is_file()

    @property
    def label(self) -> str:
        """The arm's name in scene names: the shipped name, or the URDF file's stem."""
        return self.urdf if self.shipped else Path(self.urdf).stem

    def urdf_value(self, scenes: Path) -> str:
        """[robot] urdf as a scene in ``scenes`` writes it: the shipped name, or the path relative to that folder."""
        return self.urdf if self.shipped else Path(os.path.relpath(Path(self.urdf).resolve(), scenes.resolve())).as_posix()


@dataclass(frozen=True)
class Recipe:
    name: str
    irrelevant: tuple  # (x, y, z) m: via-point 1, far from the motion
    relevant: tuple  # ((x, y, z), (x, y, z)) m: via-points 2 and 3, in the order they are passed
    offsets: tuple  # two unit-ish directions: where the demonstration's waypoint is, from each
    start: tuple  # (x, y, z) m: the tool's first and last positions
    end: tuple
    phases: tuple  # (p2, p3) ∈ (0, 1): when via-points 2 and 3 are passed (minimum-jerk phase)
    contact_at: int  # 2 or 3: the via-point whose passage the tip study's obstacle overlaps
    radius: float  # m: the tip study's obstacle radius (demonstration coordinates)
    modules: int = 3
    rest_length: float = 0.1
    midpoint_contact_at: int = 2
    arm: ArmTarget | None = None  # the target robot: this arm instead of a continuum robot of ``modules``


def for_arm(recipe: Recipe, arm: ArmTarget) -> Recipe:
    """The same recipe (via-points, demonstration, obstacle radius and timing) with ``arm`` as the target
    robot, named ``<name>_<arm>`` (a four-module recipe's suffix dropped: modules mean nothing to an arm)."""
    return replace(recipe, name=f"{recipe.name.removesuffix('_four_modules')}_{arm.label}", arm=arm)


RECIPES = (
    Recipe("suite_a", (-0.10, 0.32, 0.95), ((0.42, -0.14, 0.76), (0.30, 0.10, 0.62)), ((0, 0.6, -1), (0.3, 0.5, 1)),
           (0.20, -0.30, 0.62), (0.10, 0.32, 0.60), (0.32, 0.70), contact_at=2, radius=0.04),
    Recipe("suite_b", (-0.10, 0.32, 0.95), ((0.42, -0.14, 0.76), (0.30, 0.10, 0.62)), ((0, 0.6, -1), (0.3, 0.5, 1)),
           (0.20, -0.30, 0.62), (0.10, 0.32, 0.60), (0.32, 0.70), contact_at=3, radius=0.04, midpoint_contact_at=3),
    Recipe("suite_c", (-0.15, -0.30, 0.90), ((0.36, 0.06, 0.74), (0.27, -0.18, 0.64)), ((1, 0, 0.5), (0, -0.4, -1)),
           (0.28, 0.28, 0.56), (0.12, -0.32, 0.58), (0.45, 0.76), contact_at=2, radius=0.05),
    Recipe("suite_d", (-0.15, -0.30, 0.90), ((0.36, 0.06, 0.74), (0.27, -0.18, 0.64)), ((0.5, 0, 1), (0.2, 0, -1)),
           (0.28, 0.28, 0.56), (0.12, -0.32, 0.58), (0.25, 0.60), contact_at=3, radius=0.03, midpoint_contact_at=3),
    Recipe("suite_e", (0.05, 0.40, 0.95), ((0.45, -0.02, 0.58), (0.36, 0.20, 0.52)), ((0.3, 0, 1), (-0.3, 0.3, 1)),
           (0.35, -0.22, 0.48), (0.20, 0.32, 0.46), (0.38, 0.72), contact_at=2, radius=0.035),
    Recipe("suite_f_four_modules", (-0.10, -0.30, 0.95), ((0.40, -0.06, 0.70), (0.31, 0.20, 0.64)), ((0, -0.6, 1), (0.4, 0.3, 1)),
           (0.25, -0.25, 0.60), (0.15, 0.30, 0.55), (0.40, 0.66), contact_at=3, radius=0.045, modules=4, rest_length=0.075,
           midpoint_contact_at=3),
)


# Scenes made the same way but not shipped, to check what was tuned on the suite against scenes it
# never saw: ``python -m studies.tools.make_scenes --held-out DIR`` writes them into DIR/scenes, DIR/data.
HELD_OUT = (
    Recipe("held_out_g", (0.00, -0.40, 0.95), ((0.44, 0.10, 0.70), (0.33, -0.12, 0.60)), ((0, -0.6, 1), (0.3, -0.5, 1)),
           (0.22, 0.30, 0.60), (0.12, -0.30, 0.58), (0.30, 0.68), contact_at=2, radius=0.045),
    Recipe("held_out_h", (-0.12, 0.35, 0.92), ((0.38, -0.20, 0.72), (0.40, 0.12, 0.66)), ((0.5, 0, 1), (0, 0.5, 1)),
           (0.25, -0.35, 0.58), (0.20, 0.35, 0.55), (0.35, 0.62), contact_at=3, radius=0.035, midpoint_contact_at=3),
    Recipe("held_out_j_four_modules", (-0.10, -0.32, 0.95), ((0.36, -0.10, 0.74), (0.30, 0.16, 0.66)),
           ((0, -0.6, 1), (0.4, 0.3, 1)), (0.24, -0.28, 0.62), (0.14, 0.30, 0.58), (0.36, 0.64), contact_at=3, radius=0.04,
           modules=4, rest_length=0.075, midpoint_contact_at=3),
)


def random_recipe(name: str, rng: np.random.Generator) -> Recipe:
    """A recipe drawn like the suite's: relevant via-points in front of the WAM at least 15 cm
    apart, the irrelevant one high up on the far side, random offset directions, timings, contact
    via-point and obstacle radius (3–5 cm); a 4-module robot three times in ten. The checks of
    :func:`make_scene` still decide whether it becomes a scene."""
    while True:
        v2 = np.array([rng.uniform(0.34, 0.45), rng.uniform(-0.2, 0.12), rng.uniform(0.62, 0.76)])
        v3 = np.array([rng.uniform(0.27, 0.38), rng.uniform(-0.2, 0.22), rng.uniform(0.52, 0.68)])
        if np.linalg.norm(v2 - v3) >= 0.15:
            break
    side = np.sign(v3[1] - v2[1])  # the motion runs from -side to +side in y
    irrelevant = (rng.uniform(-0.15, 0.05), -side * rng.uniform(0.3, 0.4), rng.uniform(0.9, 0.95))
    start = (rng.uniform(0.2, 0.35), -side * rng.uniform(0.22, 0.35), rng.uniform(0.48, 0.62))
    end = (rng.uniform(0.1, 0.2), side * rng.uniform(0.28, 0.35), rng.uniform(0.46, 0.6))
    offsets = tuple(tuple(np.round(rng.normal(size=3), 2)) for _ in range(2))
    p2 = rng.uniform(0.25, 0.45)
    phases = (p2, rng.uniform(p2 + 0.2, 0.78))
    four = bool(rng.random() < 0.3)
    return Recipe(name + ("_four_modules" if four else ""), irrelevant, (tuple(v2), tuple(v3)), offsets, start, end, phases,
                  contact_at=int(rng.integers(2, 4)), radius=float(np.round(rng.uniform(0.03, 0.05), 3)),
                  modules=4 if four else 3, rest_length=0.075 if four else 0.1, midpoint_contact_at=int(rng.integers(2, 4)))


def make_random_scenes(root: Path, count: int, seed: int, attempts: int = 100, arm: ArmTarget | None = None) -> list[Path]:
    """Up to ``count`` scenes from :func:`random_recipe` that pass the checks, written into
    ``root/scenes`` and ``root/data`` (rejected recipes leave nothing behind), from ``attempts`` draws;
    with ``arm``, for that arm (:func:`for_arm`: the same draws as without it, for the same seed)."""
    if count < 1 or attempts < count:
        raise ValueError(f"need 1 <= count <= attempts, got count {count} and attempts {attempts}")
    rng = np.random.default_rng(seed)
    made: list[Path] = []
    for attempt in range(1, attempts + 1):
        if len(made) == count:
            break
        recipe = random_recipe(f"random_{seed}_{attempt}", rng)
        if arm is not None:
            recipe = for_arm(recipe, arm)
        path = make_or_reject(recipe, root)
        if path is not None:
            made.append(path)
    return made


def make_or_reject(recipe: Recipe, root: Path) -> Path | None:
    """:func:`make_scene`, or None where the recipe fails a check or a study refuses its scene (module
    lengths, an arm's reach, say): then it says why in one line and leaves no file behind."""
    try:
        return make_scene(recipe, root)
    except (RuntimeError, InputError) as error:
        print(f"rejected {recipe.name}: {error}")
        for leftover in (root / "scenes" / f"{recipe.name}.toml", root / "data" / f"{recipe.name}.csv"):
            leftover.unlink(missing_ok=True)
        return None


def waypoints(recipe: Recipe) -> np.ndarray:
    """The tool path's waypoints (4, 3): start, 3 cm off each relevant via-point, end."""
    near = [np.array(v) + OFFSET * np.array(d, float) / np.linalg.norm(d) for v, d in zip(recipe.relevant, recipe.offsets)]
    return np.array([recipe.start, *near, recipe.end], dtype=float)


def _list(values) -> str:
    return "[" + ", ".join(f"{v:.4f}" for v in values) + "]"


def _arm_robot_text(arm: ArmTarget, scenes: Path) -> str:
    """An arm's [robot] section, for a scene written into ``scenes``."""
    lines = ["[robot]", f"urdf = {json.dumps(arm.urdf_value(scenes))}", f"tip_frame = {json.dumps(arm.tip_frame)}"]
    if arm.locked:  # (a JSON string is a TOML basic string: names and paths quoted as they are)
        lines.append("locked = { " + ", ".join(f"{json.dumps(name)} = {float(value)!r}" for name, value in arm.locked) + " }")
    if arm.start is not None:
        lines.append(f"start = [{', '.join(repr(float(v)) for v in arm.start)}]")
    lines += [f"placement = {_list(arm.placement)}", f"body_radius = {arm.body_radius!r}"]
    return "\n".join(lines)


def _scene_document(recipe: Recipe, obstacle: tuple, comment: str, demo_file: str, robot: str, more: str = "") -> str:
    """A recipe's scene TOML: ``comment`` first, its demonstration file, via-points and tip study's
    obstacle ((center, radius), demonstration coordinates), the ``robot`` section, the policy and the
    refinement as paper.toml's, then ``more`` (other study sections)."""
    viapoints = "\n".join(f"    {_list(v)},   # {i + 1}{': irrelevant' if i == 0 else ''}"
                          for i, v in enumerate((recipe.irrelevant, *recipe.relevant)))
    return f'''{comment}
name = "{recipe.name}"

[demonstration]
file = {json.dumps(demo_file)}
link_radius = {LINK_RADIUS}

[rewards]
alpha = 20.0
components = 5
context = "time"
viapoints = [
{viapoints}
]

[obstacle]
center = {_list(obstacle[0])}
radius = {obstacle[1]:.4f}

{robot}

[policy]
time_steps = 200
components = 3

[refinement]
best = 10
initial_exploration = 0.01
min_exploration = 0.005
runs = 30
iterations = 300
{more}'''


@dataclass(frozen=True)
class ArmMidpoint:
    """An arm's [midpoint]: the hand's position locked (3-D), the point ``point`` (s along the chain)
    following the demonstration scaled by ``scale`` and centred at ``placement`` (m, base frame)."""

    point: float
    placement: tuple
    scale: float


def _midpoint_section(point: float, lock: str, keys: list[str], obstacle: tuple) -> str:
    """A [midpoint] section: the tracked ``point`` and the ``lock``, the relevant via-points, the
    study's own ``keys`` (lines), then its obstacle ((center, radius), demonstration coordinates)
    and the tip-locked refinement of paper.toml."""
    return "\n".join(["", "[midpoint]", f"point = {float(point)!r}", f"lock = {json.dumps(lock)}", "viapoints = [2, 3]", *keys,
                      "tracking_gain = 5.0", f"obstacle_center = {_list(obstacle[0])}", f"obstacle_radius = {obstacle[1]:.4f}",
                      "best = 3", "runs = 20", "iterations = 100", "initial_exploration = 0.02", "min_exploration = 0.01", ""])


def arm_scene_text(recipe: Recipe, obstacle: tuple, scenes: Path, midpoint: tuple[ArmMidpoint, tuple] | None = None) -> str:
    """The scene TOML of an arm's recipe with the tip study's obstacle ((center, radius),
    demonstration coordinates), to be written into ``scenes``; with ``midpoint`` (its keys and
    obstacle), a [midpoint] section too."""
    assert recipe.arm is not None
    comment = f"""# Scene {recipe.name}, made by `python -m studies.tools.make_scenes --urdf ...` (see that module): built like
# paper.toml for the arm {recipe.arm.label} (tip frame {recipe.arm.tip_frame}), with the tip study's obstacle against
# the transferred body while the tip passes via-point {recipe.contact_at}"""
    more = ""
    if midpoint is not None:
        keys, midpoint_obstacle = midpoint
        comment += (f",\n# and the midpoint study's (the hand's position locked, s = {keys.point:g} along the chain tracked) "
                    f"while its tracked point passes via-point {recipe.midpoint_contact_at}")
        more = _midpoint_section(keys.point, "tip_position", [f"placement = {_list(keys.placement)}", f"scale = {keys.scale:g}"],
                                 midpoint_obstacle)
    return _scene_document(recipe, obstacle, comment + ".", f"../data/{recipe.name}.csv", _arm_robot_text(recipe.arm, scenes), more)


def scene_text(recipe: Recipe, obstacle: tuple, midpoint_obstacle: tuple, demo_file: str | None = None) -> str:
    """The scene TOML of a recipe with its two obstacles ((center, radius), demonstration coordinates);
    ``demo_file``: its [demonstration] file, relative to the scene's folder (default ``../data/<name>.csv``)."""
    shipped = f"../data/{recipe.name}.csv"
    n = recipe.modules
    comment = f"""# {"Suite scene" if demo_file in (None, shipped) else "Scene"} {recipe.name}, made by `python -m studies.tools.make_scenes` (see that module): built like
# paper.toml, with the tip study's obstacle against the transferred body while the tip passes
# via-point {recipe.contact_at}, and the midpoint study's while its tracked point passes via-point {recipe.midpoint_contact_at}."""
    robot = f"[robot]\nmodules = {n}\nrest_length = {recipe.rest_length}\nbody_radius = 0.012"
    midpoint = _midpoint_section(1.5 if n == 3 else 2.0, "tip_pose",
                                 [f"tip_position = [0.0, 0.0, {n * recipe.rest_length:.4f}]", "tip_angles = [0.0, 0.0]"],
                                 midpoint_obstacle)
    return _scene_document(recipe, obstacle, comment, demo_file or shipped, robot, midpoint)


def _transferred(study, path: Path):
    """Setup and the transferred policy's evaluation (B = 1) of a study on a scene file."""
    setup = study.setup(StudySpec(study.name, scene_path=path))
    problem = setup.problem
    return setup, problem.evaluate(problem.policy.encode()[None])


def _passage_step(setup, index: int) -> int:
    """The step at which the demonstration (robot frame) is closest to via-point ``index`` (1-based)."""
    viapoint = next(v for v in setup.problem.viapoints if v.name == f"viapoint_{index}")
    return int(np.argmin(np.linalg.norm(setup.demo_tracked - viapoint.point, axis=1)))


def _placements(setup, evaluation, step: int, arcs: np.ndarray, radius: float):
    """Candidate obstacle centres (robot frame) beside the body at ``step``, in a fixed order: the
    arcs that move fastest first (the body sweeps past the obstacle, so the contact is brief), on
    the side of the body (perpendicular to its tangent and its motion), then around it."""
    robot = setup.problem.robot
    q = evaluation.q[0]
    speed = [np.linalg.norm(robot.point(q[min(step + 1, len(q) - 1)], s) - robot.point(q[max(step - 1, 0)], s)) for s in arcs]
    for s in np.asarray(arcs)[np.argsort(speed, kind="stable")[::-1]]:
        point = robot.point(q[step], s)
        tangent = robot.point(q[step], min(s + 0.05, robot.tip_parameter)) - robot.point(q[step], s - 0.05)
        tangent /= np.linalg.norm(tangent)
        motion = robot.point(q[min(step + 1, len(q) - 1)], s) - robot.point(q[max(step - 1, 0)], s)
        motion -= (motion @ tangent) * tangent
        motion /= np.linalg.norm(motion)
        side = np.cross(tangent, motion)
        for angle in np.radians([0, 180, 30, -30, 150, -150, 60, -60]):
            direction = np.cos(angle) * side + np.sin(angle) * motion
            for depth in (0.05, 0.02, 0.1, 0.15, 0.25):
                yield point + direction * (radius + robot.body_radius) * (1 - depth)


def place_obstacle(path: Path, study, arcs: np.ndarray, radius: float, contact_at: int) -> tuple:
    """The first placement that passes the checks: (center, radius) in demonstration coordinates.

    The transferred policy does not depend on the obstacle, so every candidate is checked against
    one rollout of it."""
    setup, evaluation = _transferred(study, path)
    step = _passage_step(setup, contact_at)
    scaled = radius * setup.scale
    links = setup.demo_rewards.link_points
    body_radius = setup.problem.robot.body_radius
    placed = Placement(setup.scale, setup.offset)
    for center in _placements(setup, evaluation, step, arcs, scaled):
        obstacle = (tuple(np.round(placed.inverse(center), 4)), radius)
        in_robot = ObstacleReward(placed(np.array(obstacle[0])), scaled, body_radius)
        in_demo = ObstacleReward(np.array(obstacle[0]), radius, LINK_RADIUS)
        contact = np.flatnonzero(in_robot.clearance(setup.problem.body(evaluation)[0]) <= 0)
        if (in_demo.clearance(links).min() > 0 and CONTACT_STEPS[0] <= len(contact) <= CONTACT_STEPS[1]
                and contact.min() - 5 <= step <= contact.max() + 5):
            return obstacle
    raise RuntimeError(f"{path.stem}: no obstacle placement for the {study.name} study passes the checks")


def check_study(study, path: Path, contact_at: int, transferred: tuple | None = None) -> list[str]:
    """What is wrong with one study of a scene (empty when it is fine); ``transferred``: its
    (setup, evaluation) if already built."""
    setup, evaluation = transferred or _transferred(study, path)
    demo, problem = setup.demo_rewards, setup.problem
    problems = []
    obstacle = demo.obstacle
    if obstacle.clearance(demo.link_points).min() <= 0:
        problems.append(f"{study.name}: a WAM link touches the obstacle")
    clearance = problem.obstacles[0].clearance(problem.body(evaluation)[0])
    contact = np.flatnonzero(clearance <= 0)
    step = _passage_step(setup, contact_at)
    if not CONTACT_STEPS[0] <= len(contact) <= CONTACT_STEPS[1]:
        problems.append(f"{study.name}: the transferred body is in contact for {len(contact)} steps, expected {CONTACT_STEPS}")
    elif not contact.min() - 5 <= step <= contact.max() + 5:
        problems.append(f"{study.name}: contact (steps {contact.min()}–{contact.max()}) does not overlap the passage of "
                        f"via-point {contact_at} (step {step})")
    relevant = problem.relevant_viapoints()
    initial = problem.viapoint_distances(evaluation.tracked)[0]
    demonstrated = problem.viapoint_distances(setup.demo_tracked[None])[0]
    for v, keep, d0, dd in zip(problem.viapoints, relevant, initial, demonstrated):
        if keep and d0 < ROOM * dd:
            problems.append(f"{study.name}: the transferred path passes {v.name} at {d0 * 1e3:.1f} mm, less than "
                            f"{ROOM:.2f} of the demonstration's {dd * 1e3:.1f} mm: no room to get closer than the initial policy")
    return problems


def check_scene(path: Path, contact_at: int = 2, midpoint_contact_at: int | None = 2) -> list[str]:
    """Every check of a suite scene; an empty list when it passes. ``midpoint_contact_at`` None: a
    scene without [midpoint] (an arm's), whose tip study alone is checked."""
    scene = TIP.load_scene(path)
    transferred = _transferred(TIP, path)
    setup = transferred[0]
    tool = setup.demo_rewards.tool
    distance = [np.linalg.norm(tool - np.array(v), axis=1).min() for v in scene.rewards.viapoints]
    problems = []
    if distance[0] <= 0.3:
        problems.append(f"the demonstration passes {distance[0]:.3f} m from the irrelevant via-point (expected > 0.3)")
    for i, d in enumerate(distance[1:], start=2):
        if not 0.02 < d < 0.04:
            problems.append(f"the demonstration passes {d:.3f} m from via-point {i} (expected 0.02–0.04)")
    problems += check_study(TIP, path, contact_at, transferred)
    return problems if midpoint_contact_at is None else problems + check_study(MIDPOINT, path, midpoint_contact_at)


def make_scene(recipe: Recipe, root: Path = PACKAGE_DIR) -> Path:
    """Write ``root/data/<name>.csv`` and ``root/scenes/<name>.toml`` (default: the shipped suite's
    folders); raises if the checks fail."""
    (root / "scenes").mkdir(parents=True, exist_ok=True)
    (root / "data").mkdir(parents=True, exist_ok=True)
    t, joints = make_demonstration(WamArm(), waypoints(recipe), np.array([0.0, *recipe.phases, 1.0]))
    write_csv(root / "data" / f"{recipe.name}.csv", t, joints)
    path = root / "scenes" / f"{recipe.name}.toml"
    far = ((0.0, 0.0, -2.0), 0.01)  # out of the way while the other obstacle is placed
    if recipe.arm is not None:
        path.write_text(arm_scene_text(recipe, far, path.parent))
        tip = make_robot(TIP.load_scene(path)).tip_parameter  # s of the tip: the arm's chain segments
        tip_obstacle = place_obstacle(path, TIP, tip * np.array([0.75, 0.7, 0.8, 0.65, 0.85, 0.6, 0.9]), recipe.radius,
                                      recipe.contact_at)
        path.write_text(arm_scene_text(recipe, tip_obstacle, path.parent))
        problems = check_scene(path, recipe.contact_at, None)
        if problems:
            raise RuntimeError(f"{recipe.name}: " + "; ".join(problems))
        add_arm_midpoint(recipe, path, tip_obstacle)
        return path
    return place_obstacles(recipe, path)


def arm_tracked_point(robot: ArmRobot, samples: int = 100) -> tuple[float, tuple]:
    """An arm's tracked point for its midpoint study and where its path goes: the first s on a 0.1
    grid out along the chain with :data:`TRACKED_SHARE` of its length, and the centroid (m, base
    frame) of the places it reaches with the hand held where it starts and every joint within its
    limits (``samples`` configurations drawn uniformly in the limits, each brought onto the held
    hand by bounded least squares; a fixed seed)."""
    grid = np.round(np.arange(0.1, robot.tip_parameter, 0.1), 1)
    point = float(next(s for s in grid if robot.reach(s) >= TRACKED_SHARE * robot.reach()))
    hand = robot.tip_position(robot.start())
    low, high = np.where(np.isfinite(robot.lower), robot.lower, -np.pi), np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    rng = np.random.default_rng(0)
    reached = []
    for _ in range(samples):
        held = least_squares(lambda q: robot.tip_position(q) - hand, rng.uniform(low, high),
                             jac=lambda q: robot.point_jacobian(q, robot.tip_parameter), bounds=(robot.lower, robot.upper))
        if np.linalg.norm(held.fun) < 1e-6:
            reached.append(robot.point(held.x, point))
    if not reached:
        raise RuntimeError(f"no configuration within the limits holds the hand at {np.round(hand, 3).tolist()} m")
    centroid = np.array(reached).mean(axis=0)
    return point, tuple(round(float(v), 3) for v in centroid)


def add_arm_midpoint(recipe: Recipe, path: Path, tip_obstacle: tuple) -> bool:
    """Give the arm scene ``path`` (its tip study's obstacle placed) a [midpoint]: the tracked point of
    :func:`arm_tracked_point`, its path centred where that point goes with the hand held and scaled
    by the first of :data:`MIDPOINT_SCALES` whose obstacle (placed as the continuum robot's, on the
    body beyond the tracked point) passes the checks. Where none does, the scene keeps its tip study
    alone, and one line says why; returns whether it has a [midpoint]."""
    far = ((0.0, 0.0, -2.0), 0.01)  # out of the way while the obstacle is placed
    robot = make_robot(TIP.load_scene(path))
    assert isinstance(robot, ArmRobot)
    try:
        point, placement = arm_tracked_point(robot)
    except RuntimeError as error:
        print(f"{recipe.name}: no [midpoint] ({error})")
        return False
    arcs = point + (robot.tip_parameter - point) * np.array([0.0, 0.1, 0.2, 0.35, 0.5, 0.65, 0.8])
    problems: list[str] = []
    for scale in MIDPOINT_SCALES:
        keys = ArmMidpoint(point, placement, scale)
        path.write_text(arm_scene_text(recipe, tip_obstacle, path.parent, (keys, far)))
        try:
            obstacle = place_obstacle(path, MIDPOINT, arcs, MIDPOINT_RADIUS, recipe.midpoint_contact_at)
            path.write_text(arm_scene_text(recipe, tip_obstacle, path.parent, (keys, obstacle)))
            problems = check_study(MIDPOINT, path, recipe.midpoint_contact_at)
        except (RuntimeError, InputError) as error:
            problems = [str(error)]
        if not problems:
            return True
    path.write_text(arm_scene_text(recipe, tip_obstacle, path.parent))
    print(f"{recipe.name}: no [midpoint] (at scale {MIDPOINT_SCALES[-1]:g}: {'; '.join(problems)})")
    return False


def place_obstacles(recipe: Recipe, path: Path, demo_file: str | None = None) -> Path:
    """Write the scene of a continuum robot's ``recipe`` to ``path`` (its demonstration ``demo_file``,
    relative to the scene's folder, already written), its two obstacles placed; raises if the checks fail."""
    far = ((0.0, 0.0, -2.0), 0.01)  # out of the way while the other obstacle is placed
    path.write_text(scene_text(recipe, far, far, demo_file))
    n = recipe.modules
    tip_obstacle = place_obstacle(path, TIP, n * np.array([0.75, 0.7, 0.8, 0.65, 0.85, 0.6, 0.9]), recipe.radius,
                                  recipe.contact_at)
    point = 1.5 if n == 3 else 2.0
    arcs = point + (n - point) * np.array([0.0, 0.1, 0.2, 0.35, 0.5, 0.65, 0.8])
    midpoint_obstacle = place_obstacle(path, MIDPOINT, arcs, MIDPOINT_RADIUS, recipe.midpoint_contact_at)
    path.write_text(scene_text(recipe, tip_obstacle, midpoint_obstacle, demo_file))
    problems = check_scene(path, recipe.contact_at, recipe.midpoint_contact_at)
    if problems:
        raise RuntimeError(f"{recipe.name}: " + "; ".join(problems))
    return path


# Where the relevant via-points of a demonstration of one's own go (shares of its tool path's length),
# tried in this order, each with the obstacles against the passage of via-point 2, then 3.
DEMO_PASSAGES = ((0.35, 0.65), (0.3, 0.7), (0.4, 0.6), (0.25, 0.75), (0.45, 0.8), (0.2, 0.55))


def viapoints_for(tool: np.ndarray, shares: tuple) -> tuple[tuple, tuple]:
    """Via-points for a tool path (N, 3) m: the irrelevant one (more than 0.35 m from the path, high
    up), and two relevant ones OFFSET from the path at ``shares`` of its length, on the outside of
    its bend (a transferred path, the GMR of a few components, cuts corners: it passes them
    farther than the demonstration, so that there is room to get closer)."""
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(tool, axis=0), axis=1))])
    relevant = []
    for share in shares:
        i = int(np.searchsorted(along, share * along[-1]))
        before = tool[int(np.searchsorted(along, along[i] - 0.05))]
        after = tool[min(int(np.searchsorted(along, along[i] + 0.05)), len(tool) - 1)]
        tangent = (after - before) / np.linalg.norm(after - before)
        outward = tool[i] - (before + after) / 2
        outward -= (outward @ tangent) * tangent
        if np.linalg.norm(outward) < 1e-4:  # straight here: up, off the path
            outward = np.array([0.0, 0.0, 1.0]) - tangent[2] * tangent
        relevant.append(tuple(np.round(tool[i] + OFFSET * outward / np.linalg.norm(outward), 4)))
    centre = tool.mean(axis=0)
    for direction in ((-1, 0, 1), (0, -1, 1), (0, 1, 1), (-1, -1, 1), (-1, 1, 1), (1, 0, 1), (0, 0, 1), (-1, 0, 0)):
        irrelevant = centre + 0.5 * np.array(direction, float) / np.linalg.norm(direction)
        if np.linalg.norm(tool - irrelevant, axis=1).min() > 0.35:
            return tuple(np.round(irrelevant, 4)), tuple(relevant)
    raise RuntimeError("no place for the irrelevant via-point 0.35 m from the demonstration")


def make_scene_for_demo(demo: Path, out: Path, modules: int = 3, radius: float = 0.04) -> Path:
    """A scene ``out`` for the demonstration CSV ``demo`` (which it names, relative to ``out``'s folder):
    via-points from :func:`viapoints_for`, obstacles placed and checked as for the suite's scenes,
    trying :data:`DEMO_PASSAGES`; raises :class:`InputError` where none passes the checks."""
    from studies.pipeline.demo import load_demonstration

    arm = WamArm()
    tool = arm.tool_positions(load_demonstration(demo, arm).joints)
    out.parent.mkdir(parents=True, exist_ok=True)
    demo_file = Path(os.path.relpath(demo.resolve(), out.parent.resolve())).as_posix()
    failures = []
    for shares in DEMO_PASSAGES:
        irrelevant, relevant = viapoints_for(tool, shares)
        for contact_at in (2, 3):
            recipe = Recipe(out.stem, irrelevant, relevant, ((0, 0, 1), (0, 0, 1)), tuple(tool[0]), tuple(tool[-1]), shares,
                            contact_at=contact_at, radius=radius, modules=modules, rest_length=0.1 if modules == 3 else 0.075,
                            midpoint_contact_at=contact_at)
            try:
                return place_obstacles(recipe, out, demo_file)
            except RuntimeError as error:
                failures.append(f"via-points at {shares[0]:.2f}, {shares[1]:.2f} of the path, obstacle at via-point {contact_at}: {error}")
    out.unlink(missing_ok=True)
    raise InputError(f"{demo}: no placement of via-points and obstacles passes the checks; the last: {failures[-1]}")


def _floats(text: str, what: str, count: int | None = None) -> tuple:
    """``"a,b,c"`` → (a, b, c), finite; raises ValueError saying what was expected."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if not values or (count is not None and len(values) != count) or not np.all(np.isfinite(values)):
        raise ValueError(f"{what} must be {count or 'some'} comma-separated finite numbers, got {text!r}")
    return values


def _locked(texts: list[str]) -> tuple:
    """``["name=value", ...]`` → ((name, value), ...)."""
    pairs = []
    for text in texts:
        name, _, value = text.partition("=")
        if not name.strip() or not value:
            raise ValueError(f"--locked must be JOINT=VALUE (radians or metres), got {text!r}")
        pairs.append((name.strip(), _floats(value, f"--locked {name.strip()}", 1)[0]))
    return tuple(pairs)


def arm_from_arguments(args) -> ArmTarget | None:
    """The :class:`ArmTarget` of ``--urdf`` and its keys, or None without ``--urdf``; raises ValueError."""
    if args.urdf is None:
        given = [flag for flag, value in (("--tip-frame", args.tip_frame), ("--placement", args.placement), ("--start", args.start),
                                          ("--locked", args.locked), ("--body-radius", args.body_radius)) if value]
        if given:
            raise ValueError(f"{', '.join(given)} describe an arm: give --urdf too")
        return None
    if not args.tip_frame or args.placement is None:
        raise ValueError("--urdf needs --tip-frame FRAME and --placement X,Y,Z (the arm's base frame, metres)")
    radius = 0.04 if args.body_radius is None else args.body_radius
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"--body-radius must be a positive length in metres, got {radius}")
    return ArmTarget(args.urdf, args.tip_frame, _floats(args.placement, "--placement", 3),
                     None if args.start is None else _floats(args.start, "--start"), _locked(args.locked or []), radius)


if __name__ == "__main__":
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="python -m studies.tools.make_scenes", description="make the scene suite")
    parser.add_argument("--held-out", type=Path, metavar="DIR",
                        help="write the held-out scenes (made the same way, not shipped) into DIR/scenes and DIR/data instead")
    parser.add_argument("--random", type=int, metavar="N",
                        help="with --held-out DIR: write N random scenes (random_recipe, checked the same way) instead")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random recipes (default 0)")
    own = parser.add_argument_group("a demonstration of one's own")
    own.add_argument("--demo", type=Path, metavar="FILE",
                     help="a WAM demonstration CSV (ctxreward demo): write one scene for it, its via-points and obstacles placed")
    own.add_argument("--out", type=Path, metavar="SCENE.toml", help="with --demo: the scene file to write")
    own.add_argument("--modules", type=int, choices=(3, 4), default=3, help="with --demo: the continuum robot's modules (default 3)")
    arm = parser.add_argument_group("an arm as the target robot (with --held-out DIR)")
    arm.add_argument("--urdf", help="a shipped arm's name (panda, ur5) or a URDF path: the scenes' target robot")
    arm.add_argument("--tip-frame", help="the arm's tip frame (a link name of the URDF)")
    arm.add_argument("--placement", metavar="X,Y,Z", help="m, the arm's base frame: where the scaled demonstration's centroid goes")
    arm.add_argument("--start", metavar="Q1,Q2,...", help="the arm's start configuration (default: mid-range); "
                                                           "write --start=-0.1,... when it starts with a minus sign")
    arm.add_argument("--locked", action="append", metavar="JOINT=VALUE", help="a joint off the chain held still (repeat for several)")
    arm.add_argument("--body-radius", type=float, help="m, the links' radius around the chain polyline (default 0.04)")
    args = parser.parse_args()
    try:
        target = arm_from_arguments(args)
    except ValueError as error:
        parser.error(str(error))
    if args.demo is not None:
        others = [flag for flag, value in (("--held-out", args.held_out), ("--random", args.random), ("--urdf", target)) if value]
        if others or args.out is None:
            parser.error("--demo FILE needs --out SCENE.toml" + (f", and not {', '.join(others)}" if others else ""))
        if args.out.exists():
            parser.error(f"--out {args.out} exists; remove it or give another file")
        try:
            print(f"wrote {make_scene_for_demo(args.demo, args.out, args.modules)}")
        except InputError as error:
            print(f"make_scenes: error: {error}", file=sys.stderr)
            raise SystemExit(2)
        raise SystemExit(0)
    if args.out is not None or args.modules != 3:
        parser.error("--out and --modules go with --demo FILE")
    if target is not None and args.held_out is None:
        parser.error("--urdf needs --held-out DIR: arm scenes are not written into the shipped suite")
    if args.random is not None:
        if args.random < 1:
            parser.error(f"--random N needs a positive number of scenes, got {args.random}")
        if args.held_out is None:
            parser.error("--random N needs --held-out DIR: random scenes are not written into the shipped suite")
        for path in make_random_scenes(args.held_out, args.random, args.seed, arm=target):
            print(f"wrote {path}")
    else:
        if target is None:  # the suite's and the held-out recipes pass their checks: a failure is a bug, with its traceback
            for recipe in HELD_OUT if args.held_out else RECIPES:
                print(f"wrote {make_scene(recipe, args.held_out or PACKAGE_DIR)}")
        else:  # on an arm they may not (they were drawn for the continuum robot): each is made or rejected
            for recipe in HELD_OUT:
                written = make_or_reject(for_arm(recipe, target), args.held_out)
                if written is not None:
                    print(f"wrote {written}")
