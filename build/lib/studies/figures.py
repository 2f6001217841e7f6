"""Figures of a study (matplotlib, no display): returns like Fig. 4, rewards like Fig. 3."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from studies.io import atomic_write  # noqa: E402


def _save(figure, path: Path) -> None:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    atomic_write(path, buffer.getvalue())


def plot_returns(curve: np.ndarray, path: Path, title: str = "return", label: str | None = None) -> None:
    """Mean ± std over runs of the return per iteration, curve (B, I)."""
    figure, axis = plt.subplots(figsize=(6, 3.5))
    iterations = np.arange(1, curve.shape[1] + 1)
    mean, std = curve.mean(axis=0), curve.std(axis=0)
    axis.plot(iterations, mean, color="k", label=label)
    axis.fill_between(iterations, mean - std, mean + std, color="0.7", alpha=0.6)
    axis.set_xlabel("iteration")
    axis.set_ylabel("return R (eq. 3)")
    axis.set_title(title)
    figure.tight_layout()
    _save(figure, path)


def plot_rewards(setup, result, path: Path) -> None:
    """Left: demonstrated candidates and learned profile; right: rewards before and after refinement."""
    problem = setup.problem
    t = problem.t
    names = [c.name for c in problem.candidates]
    demo = setup.demo_rewards
    figure, axes = plt.subplots(len(names), 2, figsize=(9, 1.8 * len(names)), sharex=True, squeeze=False)
    best = int(np.argmax(result.final.returns))
    for j, name in enumerate(names):
        left, right = axes[j]
        demo_index = [c.name for c in demo.candidates].index(name) if name in [c.name for c in demo.candidates] else None
        if demo_index is not None:
            left.plot(demo.t, demo.rewards[:, demo_index], color="tab:blue", label="demonstration")
        left.plot(t, problem.profile.profile[:, j], "-.", color="tab:green", label="profile μ̂ʳ")
        left.set_ylabel(name)
        left.set_ylim(-0.05, 1.05)
        for trial in result.final.rewards[:, :, j]:
            right.plot(t, trial, color="0.75", linewidth=0.6)
        right.plot(t, result.initial.rewards[0, :, j], color="tab:blue", label="before")
        right.plot(t, result.final.rewards[best, :, j], color="k", label="after (best run)")
        right.set_ylim(-0.05, 1.05)
    axes[0, 0].set_title("demonstration (WAM) and learned profile")
    axes[0, 1].set_title("STIFF-FLOP: before, after (grey: all runs)")
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[0, 1].legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    figure.tight_layout()
    _save(figure, path)
