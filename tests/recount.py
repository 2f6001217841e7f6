"""The claims of a finished study counted again from its results.npz and the scene's via-points,
with plain numpy (not the project's scoring), for the end-to-end tests."""

from pathlib import Path

import numpy as np


def closest(tracked: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Closest approach of paths (..., N, 3) to each point (V, 3): (..., V) metres."""
    return np.linalg.norm(tracked[..., :, None, :] - points, axis=-1).min(axis=-2)


def recount(out: Path) -> dict[str, int]:
    """Runs closer than the demonstration and than the initial policy to every relevant via-point,
    contact-free (the obstacle's binary reward 1 at every step) and improved (a higher return by
    eq. 3, Σ_t Σ_j μ̂_tj r_tj, recomputed from the profile and the rewards)."""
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
    return {
        "runs_closer_than_demo": int(np.sum(np.all(final[:, relevant] < demo[relevant], axis=1))),
        "runs_closer_than_initial": int(np.sum(np.all(final[:, relevant] < initial[relevant], axis=1))),
        "runs_contact_free": int(np.sum(np.all(a["final_rewards"][..., obstacle] == 1, axis=1))),
        "runs_improved": int(np.sum(returns > initial_return)),
    }
