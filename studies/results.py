"""What a study writes: summary.json, results.npz, report.md, returns.png, rewards.png (DESIGN.md)."""

from __future__ import annotations

import json
import os
import tempfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

from studies.refinement import RefinementResult

# A candidate whose learned profile never reaches this is irrelevant for the task.
RELEVANCE_THRESHOLD = 0.05


def package_versions() -> dict[str, str]:
    versions = {}
    for name in ("ctxreward", "casadi", "pin", "rerun-sdk", "numpy", "scikit-learn"):
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename: never a half-written file."""
    path = Path(path)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def _list(array) -> list:
    return np.asarray(array).tolist()


def summarize(setup, result: RefinementResult, wall_time: float) -> dict:
    """The machine-readable record of a study (the keys of DESIGN.md)."""
    problem, spec = setup.problem, setup.spec
    demo = setup.demo_rewards
    names = [c.name for c in problem.candidates]
    profile_max = problem.profile.profile.max(axis=0)
    obstacle_columns = [j for j, c in enumerate(problem.candidates) if c in problem.obstacles]
    demo_contact_free = bool(np.all(demo.rewards[:, obstacle_columns] == 1)) if obstacle_columns else True
    initial_distance = problem.viapoint_distances(result.initial.tracked)
    final_distance = problem.viapoint_distances(result.final.tracked)
    demo_distance = problem.viapoint_distances(setup.demo_tracked)
    initial_free = problem.contact_free(result.initial.body)
    final_free = problem.contact_free(result.final.body)
    viapoint_names = [v.name for v in problem.viapoints]
    viapoint_profile_max = profile_max[[names.index(name) for name in viapoint_names]]
    relevant = list(np.flatnonzero(viapoint_profile_max >= RELEVANCE_THRESHOLD))
    closer = np.all(final_distance[:, relevant] < demo_distance[relevant], axis=1) if relevant else np.zeros(len(final_distance), bool)
    summary = {
        "study": spec.study,
        "seed": spec.seed,
        "runs": setup.settings.runs,
        "iterations": setup.settings.iterations,
        "scene": str(setup.scene.path),
        "demo": str(setup.demo_file),
        "hashes": {"scene_sha256": setup.scene.sha256, "demo_sha256": setup.demo_sha256},
        "versions": package_versions(),
        "wall_time_s": round(wall_time, 3),
        "partial": False,
        "candidates": names,
        "viapoints": _list([v.point for v in problem.viapoints]),
        "scale": setup.scale,
        "tracked_point": problem.tracked_point,
        "reward_profile_max": _list(profile_max),
        "reward_components": problem.profile.n_components,
        "reward_context": setup.scene.rewards.context,
        "return": {
            "demo": setup.demo_return,
            "initial": _list(np.repeat(result.initial.returns, setup.settings.runs)),
            "final": _list(result.final.returns),
            "curve_mean": _list(result.curve.mean(axis=0)),
            "curve_std": _list(result.curve.std(axis=0)),
        },
        "viapoint_distance": {
            "names": viapoint_names,
            "demo": _list(demo_distance),
            "initial": _list(np.repeat(initial_distance, setup.settings.runs, axis=0)),
            "final": _list(final_distance),
        },
        "contact_free": {
            "demo": demo_contact_free,
            "initial": _list(np.repeat(initial_free, setup.settings.runs)),
            "final": _list(final_free),
        },
        "claims": {
            "relevant_viapoints": [viapoint_names[i] for i in relevant],
            "irrelevant_profile_max": float(max(viapoint_profile_max[viapoint_profile_max < RELEVANCE_THRESHOLD], default=0.0)),
            "initial_contact_steps": int(np.sum(result.initial.rewards[0][:, obstacle_columns] == 0)) if obstacle_columns else 0,
            "runs_improved": int(np.sum(result.final.returns > result.initial.returns[0])),
            "runs_closer_than_demo": int(np.sum(closer)),
            "runs_closer_than_initial": int(np.sum(np.all(final_distance[:, relevant] < initial_distance[0, relevant], axis=1))) if relevant else 0,
            "runs_contact_free": int(np.sum(final_free)),
        },
    }
    if result.drift is not None:
        summary["tip_drift"] = {k: (int(np.sum(v)) if k.endswith("_steps") else float(np.max(v))) for k, v in result.drift.items()}
        summary["tip_drift_per_run"] = {k: _list(v) for k, v in result.drift.items()}
    return summary


def write_results(setup, result: RefinementResult, out: Path, wall_time: float, extra: dict | None = None) -> dict:
    """Write every output file of a study into ``out`` (atomically) and return the summary."""
    out = Path(out)
    summary = summarize(setup, result, wall_time)
    if extra:
        summary.update(extra)
    problem = setup.problem
    with tempfile.TemporaryFile() as buffer:
        np.savez_compressed(
            buffer,
            t=problem.t,
            profile=problem.profile.profile,
            demo_rewards=setup.demo_rewards.rewards,
            demo_tracked=setup.demo_tracked,
            initial_theta=result.initial_theta,
            initial_q=result.initial.q[0],
            initial_tracked=result.initial.tracked[0],
            initial_rewards=result.initial.rewards[0],
            final_thetas=result.final_thetas,
            final_q=result.final.q,
            final_tracked=result.final.tracked,
            final_rewards=result.final.rewards,
            curve=result.curve,
        )
        buffer.seek(0)
        atomic_write(out / "results.npz", buffer.read())
    from studies.figures import plot_returns, plot_rewards

    plot_returns(result.curve, out / "returns.png", title=f"{summary['study']}: return per iteration")
    plot_rewards(setup, result, out / "rewards.png")
    atomic_write(out / "report.md", report_markdown(summary).encode())
    atomic_write(out / "summary.json", json.dumps(summary, indent=2).encode())
    return summary


def drift_text(drift: dict) -> str:
    """'3.1e-16 m, 8.0e-16 rad (0 steps refused)' from a summary's tip_drift."""
    units = {"position_m": "m", "axis_rad": "rad", "error": ""}
    parts = [f"{drift[k]:.1e} {units[k]}".strip() for k in units if k in drift]
    return ", ".join(parts) + f" ({drift.get('refused_steps', 0)} steps refused by the lock guard)"


def report_markdown(summary: dict) -> str:
    c = summary["claims"]
    distance = summary["viapoint_distance"]
    final = np.array(distance["final"])
    lines = [
        f"# {summary['study']} study (seed {summary['seed']}, {summary['runs']} runs × {summary['iterations']} iterations)",
        "",
        f"Scene `{summary['scene']}`, demonstration `{summary['demo']}`; wall time {summary['wall_time_s']:.1f} s.",
        "",
        "| candidate | learned profile max |",
        "|---|---|",
        *[f"| {n} | {m:.3f} |" for n, m in zip(summary["candidates"], summary["reward_profile_max"])],
        "",
        f"- relevant via-points (profile max ≥ {RELEVANCE_THRESHOLD}): {', '.join(c['relevant_viapoints']) or 'none'}; "
        f"largest profile of an irrelevant one: {c['irrelevant_profile_max']:.3g}",
        f"- initial policy: return {summary['return']['initial'][0]:.2f}, {c['initial_contact_steps']} time steps in contact",
        f"- runs whose final return beats the initial policy: {c['runs_improved']} / {summary['runs']}",
        f"- runs passing closer than the demonstration to every relevant via-point: {c['runs_closer_than_demo']} / {summary['runs']}",
        f"- runs passing closer than the initial policy to every relevant via-point: {c['runs_closer_than_initial']} / {summary['runs']}",
        f"- contact-free final runs: {c['runs_contact_free']} / {summary['runs']}",
        "",
        "| via-point | demonstration (m) | initial (m) | final, median over runs (m) |",
        "|---|---|---|---|",
        *[
            f"| {n} | {d:.4f} | {i:.4f} | {np.median(final[:, k]):.4f} |"
            for k, (n, d, i) in enumerate(zip(distance["names"], distance["demo"], distance["initial"][0]))
        ],
    ]
    if "tip_drift" in summary:
        lines += ["", f"- largest drift of the locked task over every step of every trial: {drift_text(summary['tip_drift'])}"]
    return "\n".join(lines) + "\n"
