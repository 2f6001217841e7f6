"""The arm scenes' claims (the tip study on the Panda and the UR5, the mid-point study on the Panda),
each run with the scene's defaults at one seed and counted again from results.npz with Pinocchio and
numpy: the tracked point, the body, the limits and the lock from the joint angles, not from the
project's kinematics or its counting."""

import json
import tomllib
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from recount import closest
from studies.cli import main

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "studies" / "scenes"


def polyline_distance(points: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Distance from ``center`` (3,) to the polylines through points (..., P, 3): (...) m."""
    starts, ends = points[..., :-1, :], points[..., 1:, :]
    span = ends - starts
    length = np.maximum(np.sum(span**2, axis=-1), 1e-300)
    along = np.clip(np.sum((center - starts) * span, axis=-1) / length, 0.0, 1.0)
    return np.linalg.norm(starts + along[..., None] * span - center, axis=-1).min(axis=-1)


class Chain:
    """The URDF's chain to the tip frame, evaluated by Pinocchio: the body polyline (the root, each
    chain joint's origin that does not coincide with the one before, the tip frame's origin) and the
    tip frame's placement, for joint angles of the chain (n,)."""

    def __init__(self, urdf: Path, tip: str, locked: dict[str, float]):
        self.model = pin.buildModelFromUrdf(str(urdf))
        self.data = self.model.createData()
        self.tip = self.model.getFrameId(tip)
        joint, chain = self.model.frames[self.tip].parentJoint, []
        while joint > 0:
            chain.append(joint)
            joint = self.model.parents[joint]
        self.chain = chain[::-1]
        self.locked = {self.model.idx_qs[self.model.getJointId(name)]: value for name, value in locked.items()}
        self.lower = np.array([self.model.lowerPositionLimit[self.model.idx_qs[j]] for j in self.chain])
        self.upper = np.array([self.model.upperPositionLimit[self.model.idx_qs[j]] for j in self.chain])

    def _full(self, q: np.ndarray) -> np.ndarray:
        full = pin.neutral(self.model)
        for index, value in self.locked.items():
            full[index] = value
        for joint, value in zip(self.chain, q):
            full[self.model.idx_qs[joint]] = value
        return full

    def evaluate(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For q (..., n): vertices (..., P, 3) with every point of the chain (coincident ones kept),
        tip position (..., 3) and rotation (..., 3, 3)."""
        flat = q.reshape(-1, q.shape[-1])
        vertices, positions, rotations = [], [], []
        for row in flat:
            pin.framesForwardKinematics(self.model, self.data, self._full(row))
            tip = self.data.oMf[self.tip]
            vertices.append([np.zeros(3), *[self.data.oMi[j].translation.copy() for j in self.chain], tip.translation.copy()])
            positions.append(tip.translation.copy())
            rotations.append(tip.rotation.copy())
        shape = q.shape[:-1]
        return (np.array(vertices).reshape(*shape, -1, 3), np.array(positions).reshape(*shape, 3),
                np.array(rotations).reshape(*shape, 3, 3))

    def distinct(self, q: np.ndarray) -> np.ndarray:
        """Which of :meth:`evaluate`'s vertices are the body polyline's (P,) bool: those apart from the
        one before at a configuration away from any special pose."""
        vertices = self.evaluate(q)[0]
        return np.r_[True, np.linalg.norm(np.diff(vertices, axis=0), axis=1) > 1e-9]


def recount_arm(out: Path, point: float | None) -> dict:
    """The claims of an arm study in ``out``: the tracked point (the tip, or ``point`` s along the body
    polyline), contact of the body grown by [robot] body_radius with the study's obstacle, the URDF's
    joint limits and (a locked tip) the tip's largest drift from where the start put it."""
    summary = json.loads((out / "summary.json").read_text())
    scene = tomllib.loads(Path(summary["scene"]).read_text())
    with np.load(out / "results.npz") as arrays:
        a = {name: arrays[name] for name in arrays.files}
    robot = scene["robot"]
    chain = Chain(ROOT / "kinematics" / "data" / f"{robot['urdf']}.urdf", robot["tip_frame"], robot.get("locked", {}))
    keep = chain.distinct(np.asarray(robot["start"]) + 0.1)
    vertices, tip, rotation = chain.evaluate(a["final_q"])
    vertices = vertices[..., keep, :]
    if point is None:
        tracked = tip
    else:
        segment = int(np.floor(point))
        tracked = vertices[..., segment, :] + (point - segment) * (vertices[..., segment + 1, :] - vertices[..., segment, :])
    np.testing.assert_allclose(tracked, a["final_tracked"], atol=1e-9)  # the study tracked the point it names
    names = summary["candidates"]
    kept = [int(n.split("_")[1]) for n in names if n.startswith("viapoint_")]
    scene_viapoints = np.array(scene["rewards"]["viapoints"])[np.array(kept) - 1]
    viapoints, scale = np.array(summary["viapoints"]), summary["scale"]
    offset = viapoints - scale * scene_viapoints  # the placement: demonstration → robot frame
    np.testing.assert_allclose(offset, np.broadcast_to(offset[0], offset.shape), atol=1e-12)
    section = scene["midpoint"] if point is not None else None
    center = np.array(section["obstacle_center"] if section else scene["obstacle"]["center"]) * scale + offset[0]
    radius = (section["obstacle_radius"] if section else scene["obstacle"]["radius"]) * scale + robot["body_radius"]
    free = np.all(polyline_distance(vertices, center) > radius, axis=1)
    within = np.all((a["final_q"] >= chain.lower) & (a["final_q"] <= chain.upper), axis=(1, 2))
    relevant = np.array([n in summary["claims"]["relevant_viapoints"] for n in names if n.startswith("viapoint_")])
    final, initial, demo = closest(tracked, viapoints), closest(a["initial_tracked"], viapoints), closest(a["demo_tracked"], viapoints)
    valid = free & within
    initial_vertices = chain.evaluate(a["initial_q"])[0][..., keep, :]
    counted = {
        "runs_closer_than_demo": int(np.sum(valid & np.all(final[:, relevant] < demo[relevant], axis=1))),
        "runs_closer_than_initial": int(np.sum(valid & np.all(final[:, relevant] < initial[relevant], axis=1))),
        "runs_contact_free": int(np.sum(free)),
        "runs_within_limits": int(np.sum(within)),
        "initial_contact_steps": int(np.sum(polyline_distance(initial_vertices, center) <= radius)),
    }
    if point is not None:
        _, start_tip, _ = chain.evaluate(a["initial_q"][0])
        counted["drift_m"] = float(np.linalg.norm(tip - start_tip, axis=-1).max())
    return {"summary": summary, **counted}


def run(study: str, scene: str, out: Path) -> None:
    assert main(["study", study, "--scene", str(SCENES / scene), "--out", str(out), "--no-rrd", "--no-figures", "--quiet"]) == 0


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["panda.toml", "ur5.toml"])
def test_tip_study_on_an_arm_meets_the_claims(tmp_path, scene):
    """30 runs × 300 iterations (the scene's defaults), seed 0."""
    run("tip", scene, tmp_path)
    counted = recount_arm(tmp_path, None)
    claims = counted.pop("summary")["claims"]
    assert {key: claims[key] for key in counted} == counted
    assert counted["runs_closer_than_demo"] >= 27 and counted["runs_closer_than_initial"] >= 27
    assert counted["runs_contact_free"] == 30 and counted["runs_within_limits"] == 30


@pytest.mark.slow
def test_midpoint_study_on_the_panda_meets_the_claims(tmp_path):
    """20 runs × 100 iterations (the scene's defaults), seed 0: the transferred body touches the
    obstacle, every refined run avoids it, the hand holds."""
    run("midpoint", "panda.toml", tmp_path)
    counted = recount_arm(tmp_path, 3.5)
    summary = counted.pop("summary")
    drift = counted.pop("drift_m")
    assert {key: summary["claims"][key] for key in counted} == counted
    assert summary["tracked_point"] == 3.5 and summary["locked_task"] == "tip_position"
    assert counted["initial_contact_steps"] > 0
    assert counted["runs_closer_than_initial"] >= 18
    assert counted["runs_contact_free"] == 20 and counted["runs_within_limits"] == 20
    assert drift <= 1e-6 and summary["tip_drift"]["position_m"] <= 1e-6
