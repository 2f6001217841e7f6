"""The claims of a finished study counted again from its results.npz and the scene's via-points,
with plain numpy (not the project's scoring), for the end-to-end tests."""

import tomllib
from pathlib import Path

import numpy as np


def closest(tracked: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Closest approach of paths (..., N, 3) to each point (V, 3): (..., V) metres."""
    return np.linalg.norm(tracked[..., :, None, :] - points, axis=-1).min(axis=-2)


def arc_lengths(q: np.ndarray) -> np.ndarray:
    """Every module's arc length of configurations (..., 3n): (..., n) m. Each module is the circular
    arc from its base to its tip Q (chord |Q|), leaving the base along e3: the chord makes the
    angle α = atan2(√(Q1² + Q2²), Q3) with e3, which is half the bending angle, so the arc is
    |Q| · α / sin α (|Q| when straight)."""
    Q = q.reshape(*q.shape[:-1], -1, 3)
    chord = np.linalg.norm(Q, axis=-1)
    alpha = np.arctan2(np.hypot(Q[..., 0], Q[..., 1]), Q[..., 2])
    safe = np.where(alpha > 1e-9, alpha, 1.0)
    return np.where(alpha > 1e-9, chord * safe / np.sin(safe), chord)


def recount(out: Path) -> dict[str, int]:
    """Runs closer than the demonstration and than the initial policy to every relevant via-point
    (counted only where the run is valid: contact-free and within the limits), contact-free (the
    obstacle's binary reward 1 at every step), within the scene's module stretch limits at every step
    (the arc lengths recomputed from q), and improved (a higher return by eq. 3,
    Σ_t Σ_j μ̂_tj r_tj, recomputed from the profile and the rewards)."""
    import json

    summary = json.loads((Path(out) / "summary.json").read_text())
    with np.load(Path(out) / "results.npz") as arrays:
        a = {name: arrays[name] for name in arrays.files}
    names = summary["candidates"]
    viapoints = np.array(summary["viapoints"])
    relevant = np.array([n in summary["claims"]["relevant_viapoints"] for n in names if n.startswith("viapoint_")])
    final, initial, demo = closest(a["final_tracked"], viapoints), closest(a["initial_tracked"], viapoints), closest(a["demo_tracked"], viapoints)
    obstacle = names.index("obstacle")
    returns = np.sum(a["profile"] * a["final_rewards"], axis=(1, 2))
    initial_return = np.sum(a["profile"] * a["initial_rewards"])
    free = np.all(a["final_rewards"][..., obstacle] == 1, axis=1)
    robot = tomllib.loads(Path(summary["scene"]).read_text())["robot"]  # the limits as the scene states them
    low, high = robot.get("min_stretch", 0.25), robot.get("max_stretch", 2.5)  # (the scene format's defaults)
    stretch = arc_lengths(a["final_q"]) / robot["rest_length"]
    within = np.all((stretch >= low) & (stretch <= high), axis=(1, 2))
    valid = free & within
    return {
        "runs_closer_than_demo": int(np.sum(valid & np.all(final[:, relevant] < demo[relevant], axis=1))),
        "runs_closer_than_initial": int(np.sum(valid & np.all(final[:, relevant] < initial[relevant], axis=1))),
        "runs_contact_free": int(np.sum(free)),
        "runs_within_limits": int(np.sum(within)),
        "runs_improved": int(np.sum(returns > initial_return)),
    }
