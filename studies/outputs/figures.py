"""Figures of a study (matplotlib, no display): returns like Fig. 4, rewards like Fig. 3."""

from __future__ import annotations

import io
from pathlib import Path

from functools import lru_cache

import numpy as np

from kinematics.cache import atomic_write
from studies.outputs import palette

DEMONSTRATION_HEX = palette.hex_color(palette.DEMONSTRATION)
TRANSFERRED_HEX = palette.hex_color(palette.TRANSFERRED)
REFINED_HEX = palette.hex_color(palette.REFINED)
RELEVANT_HEX = palette.hex_color(palette.RELEVANT_VIAPOINT)
IRRELEVANT_HEX = palette.hex_color(palette.IRRELEVANT_VIAPOINT)
OBSTACLE_HEX = palette.hex_color(palette.OBSTACLE)
LOCKED_HEX = palette.hex_color(palette.LOCKED_TIP)


@lru_cache(maxsize=1)
def pyplot():
    """matplotlib.pyplot on the Agg backend (no display), imported on first use: its start-up is slow."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot

    return matplotlib.pyplot


def collections():
    """``matplotlib.collections`` (imported with pyplot, on first use): many lines or polygons as
    one artist, where matplotlib's cost is per artist."""
    pyplot()
    import matplotlib.collections

    return matplotlib.collections


def pyplot_lines():
    """``matplotlib.lines`` (imported with pyplot, on first use): the legend's proxy lines."""
    pyplot()
    import matplotlib.lines

    return matplotlib.lines


def warm_up() -> None:
    """Import pyplot and draw one small figure (a 3D axis, text, a PNG), so that fonts, renderer
    and encoder are loaded before a study's figures are due (``studies.outputs.results.StudyOutputs``)."""
    plt = pyplot()
    figure = plt.figure(figsize=(1, 1))
    figure.add_subplot(1, 2, 1).plot([0, 1], [0, 1], label="x")
    figure.add_subplot(1, 2, 2, projection="3d").plot([0, 1], [0, 1], [0, 1])
    figure.axes[0].legend(fontsize=7)
    figure.suptitle("warm up")
    figure.savefig(io.BytesIO(), format="png", dpi=20)
    plt.close(figure)


def margins(figure, left: float = 0.75, right: float = 0.2, bottom: float = 0.5, top: float = 0.35,
            between_x: float = 0.0, between_y: float = 0.0) -> None:
    """Place the axes with fixed margins in inches (around the grid and between its cells). A fixed
    layout instead of ``tight_layout``, which draws the whole figure once more to measure it."""
    width, height = figure.get_size_inches()
    grid = figure.axes[0].get_subplotspec().get_gridspec() if figure.axes and figure.axes[0].get_subplotspec() else None
    rows, columns = grid.get_geometry() if grid is not None else (1, 1)
    cell_x = (width - left - right - between_x * (columns - 1)) / columns
    cell_y = (height - bottom - top - between_y * (rows - 1)) / rows
    figure.subplots_adjust(left=left / width, right=1 - right / width, bottom=bottom / height, top=1 - top / height,
                           wspace=between_x / cell_x, hspace=between_y / cell_y)


def save_figure(figure, path: Path) -> None:
    """Write ``figure`` as a PNG at ``path`` (atomically) and close it."""
    plt = pyplot()
    buffer = io.BytesIO()
    # zlib level 1 instead of 6: the same pixels in somewhat larger files, written in less time
    figure.savefig(buffer, format="png", dpi=110, pil_kwargs={"compress_level": 1})
    plt.close(figure)
    atomic_write(path, buffer.getvalue())


def plot_returns(curve: np.ndarray, path: Path, title: str, initial: float, demo: float) -> None:
    """Like Fig. 4: the best return found so far by each run, mean ± std over runs, and the sampled
    trials' mean, per iteration; curve (B, I) the trials' returns; references: the initial policy's
    and the demonstration's returns."""
    plt = pyplot()
    figure, axis = plt.subplots(figsize=(6.4, 3.8))
    runs, count = curve.shape
    iterations = np.arange(1, count + 1)
    best = np.maximum.accumulate(np.maximum(curve, initial), axis=1)
    mean, std = best.mean(axis=0), best.std(axis=0)
    axis.plot(iterations, curve.mean(axis=0), color="0.6", lw=0.7, label="sampled trial, mean over runs")
    axis.plot(iterations, mean, color="k", label=f"best so far, mean ± std over {runs} runs")
    axis.fill_between(iterations, mean - std, mean + std, color="0.6", alpha=0.35)
    axis.axhline(initial, color=TRANSFERRED_HEX, ls="--", lw=1, label=f"initial (transferred) policy {initial:.2f}")
    axis.axhline(demo, color=DEMONSTRATION_HEX, ls=":", lw=1, label=f"demonstration {demo:.2f}")
    if count:  # the whole band in view
        low = min(initial, demo, float(np.percentile(curve, 5)), float((mean - std).min()))
        high = max(initial, demo, float(best.max()), float((mean + std).max()))
    else:  # interrupted before its first iteration: the references only
        low, high = min(initial, demo), max(initial, demo)
    high = max(high, low + 1e-6)
    axis.set_ylim(low - 0.05 * (high - low), high + 0.45 * (high - low))  # room above the curves for the legend
    axis.set_xlabel("iteration (one trial per run)")
    axis.set_ylabel("return R (eq. 3)")
    axis.set_title(title, fontsize=10)
    axis.legend(fontsize=7, loc="upper left", ncol=2)
    margins(figure)
    save_figure(figure, path)


def plot_returns_of_sets(curves: list[np.ndarray], initials: list[float], demos: list[float], titles: list[str],
                         path: Path) -> None:
    """The best-so-far return of several studies (curves: (B, I) each) side by side on one y-scale."""
    plt = pyplot()
    figure, axes = plt.subplots(1, len(curves), figsize=(4 * len(curves), 3.4), sharey=True, squeeze=False)
    for axis, curve, initial, demo, title in zip(axes[0], curves, initials, demos, titles):
        best = np.maximum.accumulate(np.maximum(curve, initial), axis=1)
        iterations = np.arange(1, curve.shape[1] + 1)
        mean, std = best.mean(axis=0), best.std(axis=0)
        axis.plot(iterations, mean, color="k", label=f"best so far, mean ± std over {curve.shape[0]} runs")
        axis.fill_between(iterations, mean - std, mean + std, color="0.6", alpha=0.35)
        axis.axhline(initial, color=TRANSFERRED_HEX, ls="--", lw=1, label="initial policy")
        axis.axhline(demo, color=DEMONSTRATION_HEX, ls=":", lw=1, label="demonstration")
        axis.set_title(title, fontsize=9)
        axis.set_xlabel("iteration")
    axes[0, 0].set_ylabel("return R (eq. 3)")
    axes[0, 0].legend(fontsize=7, loc="lower right")
    margins(figure, between_x=0.15)
    save_figure(figure, path)


def _sphere(axis, center: np.ndarray, radius: float, clip: bool = False) -> None:
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi, 12))
    axis.plot_surface(center[0] + radius * np.cos(u) * np.sin(v), center[1] + radius * np.sin(u) * np.sin(v),
                      center[2] + radius * np.cos(v), color=OBSTACLE_HEX, alpha=0.35, linewidth=0, axlim_clip=clip)


def _discs(axis, body: np.ndarray, per_module: int, radius: float, color, alpha: float, clip: bool = False) -> None:
    """The body's cross-section (a circle of ``radius`` m, perpendicular to the backbone) at each
    module end: body (P, 3) backbone points, every ``per_module``-th a module end."""
    angle = np.linspace(0, 2 * np.pi, 25)
    circles = []
    for k in range(0, len(body), per_module):
        tangent = body[min(k + 1, len(body) - 1)] - body[max(k - 1, 0)]
        tangent /= np.linalg.norm(tangent)
        u = np.cross(tangent, [1.0, 0.0, 0.0] if abs(tangent[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(tangent, u)
        circles += [body[k] + radius * (np.cos(angle)[:, None] * u + np.sin(angle)[:, None] * v), np.full((1, 3), np.nan)]
    # one artist: NaN rows separate the circles
    axis.plot(*np.concatenate(circles).T, color=color, lw=0.9, alpha=alpha, axlim_clip=clip)


def _cube(points: np.ndarray, margin: float, least: float) -> tuple[np.ndarray, float]:
    """The centre and half side of a cube around ``points`` (M, 3): ``margin`` × their extent on each
    side, and at least ``least`` m of half side."""
    center = (points.min(axis=0) + points.max(axis=0)) / 2
    return center, max((0.5 + margin) * float(np.ptp(points, axis=0).max()), least)


def _frame(axis, center: np.ndarray, half: float) -> None:
    for setter, c in zip((axis.set_xlim, axis.set_ylim, axis.set_zlim), center):
        setter(c - half, c + half)
    axis.set_box_aspect((1, 1, 1), zoom=1.1)  # equal scales: the discs and the obstacle are drawn to scale
    axis.set_xlabel("x (m)", fontsize=8, labelpad=1)
    axis.set_ylabel("y (m)", fontsize=8, labelpad=1)
    axis.set_zlabel("z (m)", fontsize=8, labelpad=1)
    axis.tick_params(labelsize=7, pad=0)
    axis.locator_params(nbins=4)


def _draw_motion(axis, setup, result, per_module: int, steps: np.ndarray, relevant: np.ndarray, clip: bool) -> None:
    """One 3-D panel of ``motion.png``: the body at ``steps`` and the tracked path of the transferred
    and the best refined motion, the demonstration, the via-points, the obstacle, the locked tip."""
    problem = setup.problem
    best = int(np.argmax(result.final.returns))
    for evaluation, b, color in ((result.initial, 0, TRANSFERRED_HEX), (result.final, best, REFINED_HEX)):
        for body in problem.body(evaluation, steps)[b]:
            axis.plot(*body.T, color=color, lw=0.8, alpha=0.5, axlim_clip=clip)
            _discs(axis, body, per_module, problem.robot.body_radius, color, 0.6, clip)
            axis.scatter(*body[::per_module].T, color=color, s=6, depthshade=False, axlim_clip=clip)  # joints, module ends
        axis.plot(*evaluation.tracked[b].T, color=color, lw=2.0, axlim_clip=clip)
    axis.plot(*setup.demo_tracked.T, color=DEMONSTRATION_HEX, ls="--", lw=1.4, axlim_clip=clip)
    points = np.array([v.point for v in problem.viapoints]).reshape(-1, 3)
    for keep, color in ((True, RELEVANT_HEX), (False, IRRELEVANT_HEX)):
        if (relevant == keep).any():
            axis.scatter(*points[relevant == keep].T, color=color, s=45, marker="X", depthshade=False, axlim_clip=clip)
    for obstacle in problem.obstacles:
        _sphere(axis, obstacle.center, obstacle.radius, clip)
    locked = problem.locked_tip()
    position, tip_axis = locked if locked is not None else (None, None)
    if position is not None:
        if tip_axis is not None:
            axis.quiver(*position, *(0.04 * tip_axis), color=LOCKED_HEX, lw=2, axlim_clip=clip)
        axis.scatter(*position, color=LOCKED_HEX, s=30, depthshade=False, axlim_clip=clip)


def plot_motion(setup, result, path: Path, relevant: list[bool], per_module: int, snapshots: int = 5) -> None:
    """Like Figs. 5 and 6 (colours: :mod:`studies.outputs.palette`): left, the whole robot; right, a
    close-up of the relevant via-points and the obstacle. Both draw the body with its cross-section at
    each module end (to scale, equal axes), at a few steps of the transferred and the best refined
    motion, their tracked paths, the scaled demonstration, the via-points (relevant red, irrelevant
    grey), the obstacle and what a lock holds of the tip; one legend below the panels."""
    plt = pyplot()
    lines = pyplot_lines()
    problem = setup.problem
    best = int(np.argmax(result.final.returns))
    steps = np.linspace(0, len(problem.t) - 1, snapshots).round().astype(int)
    is_relevant = np.asarray(relevant, dtype=bool)
    points = np.array([v.point for v in problem.viapoints]).reshape(-1, 3)
    obstacle_extremes = [o.center + sign * o.radius for o in problem.obstacles for sign in (-1.0, 1.0)]
    figure = plt.figure(figsize=(10.5, 5.6))
    overview = figure.add_subplot(1, 2, 1, projection="3d")
    closeup = figure.add_subplot(1, 2, 2, projection="3d")
    _draw_motion(overview, setup, result, per_module, steps, is_relevant, clip=False)
    _draw_motion(closeup, setup, result, per_module, steps, is_relevant, clip=True)
    robot = np.concatenate([problem.body_points(result.initial.q[0]).reshape(-1, 3),
                            problem.body_points(result.final.q[best]).reshape(-1, 3)])
    region = np.concatenate([points[is_relevant], np.reshape(obstacle_extremes, (-1, 3))])
    _frame(overview, *_cube(np.concatenate([robot, region, points]), 0.02, 0.0))
    radius = problem.robot.body_radius
    center, half = _cube(region, 0.25, max(4 * radius, 0.01))
    _frame(closeup, center, half)
    overview.set_title(f"{setup.spec.study}: the body at {snapshots} steps", fontsize=9)
    closeup.set_title(f"close-up: via-points and obstacle ({2 * half * 100:.3g} cm cube)", fontsize=9)
    segment = problem.robot.segment_name
    handles = [lines.Line2D([], [], color=DEMONSTRATION_HEX, ls="--", lw=1.4, label="demonstration (scaled)")]
    for label, color in (("transferred", TRANSFERRED_HEX), ("refined (best run)", REFINED_HEX)):
        handles += [lines.Line2D([], [], color=color, lw=2.0, label=f"{label}: tracked point"),
                    lines.Line2D([], [], color=color, lw=0.8, marker="o", markerfacecolor="none",
                                 label=f"{label}: body, {segment} ends ({radius * 1e3:.0f} mm, to scale)")]
    for keep, color, name in ((True, RELEVANT_HEX, "relevant via-point"), (False, IRRELEVANT_HEX, "irrelevant via-point")):
        if (is_relevant == keep).any():
            handles.append(lines.Line2D([], [], color=color, marker="X", ls="none", label=name))
    for obstacle in problem.obstacles:
        handles.append(lines.Line2D([], [], color=OBSTACLE_HEX, marker="o", ls="none", markersize=9, alpha=0.5,
                                    label=f"obstacle, radius {obstacle.radius * 1e3:.0f} mm (to scale)"))
    locked = problem.locked_tip()
    if locked is not None and locked[0] is not None:
        pose = locked[1] is not None
        handles.append(lines.Line2D([], [], color=LOCKED_HEX, marker="o", lw=2 if pose else 0,
                                    label="locked tip pose" if pose else "locked tip position"))
    figure.legend(handles=handles, fontsize=7.5, loc="lower center", ncol=3, frameon=False)
    figure.subplots_adjust(left=0.0, right=0.97, bottom=0.16, top=0.95, wspace=0.05)
    save_figure(figure, path)


def _ellipse(mean: np.ndarray, covariance: np.ndarray, points: int = 60) -> np.ndarray:
    """The 1-σ ellipse (points, 2) of a 2-D Gaussian."""
    angle = np.linspace(0.0, 2 * np.pi, points)
    values, vectors = np.linalg.eigh(covariance)
    circle = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return mean + circle @ (vectors * np.sqrt(np.maximum(values, 0))).T


def _gaussians(axis, gmm, output: int, color: str, label: str | None = None) -> None:
    """Every component of ``gmm`` as its 1-σ ellipse in the plane (input 0, output ``output``):
    the fills as one collection and the outlines as one line broken by NaNs (two artists, not two
    per component: matplotlib's cost is per artist)."""
    index = [0, gmm.n_inputs + output]
    ellipses = [_ellipse(mean[index], covariance[np.ix_(index, index)]) for mean, covariance in zip(gmm.means, gmm.covariances)]
    axis.add_collection(collections().PolyCollection(ellipses, facecolors=color, alpha=0.15, linewidths=0))
    outline = np.concatenate([np.vstack([e, [np.nan, np.nan]]) for e in ellipses])
    axis.plot(*outline.T, color=color, lw=0.8, label=label)


def plot_policy(setup, result, path: Path) -> None:
    """Like Fig. 3-right: each q_k(t) of the initial and the best refined policy with the Gaussians
    of Ω^q before and after refinement (1-σ ellipses in the (t, q_k) planes)."""
    plt = pyplot()
    problem = setup.problem
    policy, t = problem.policy, problem.t
    best = int(np.argmax(result.final.returns))
    after = policy.decode_gmm(result.final_thetas[best])
    outputs = policy.n_outputs
    columns = 3
    rows = -(-outputs // columns)
    figure, axes = plt.subplots(rows, columns, figsize=(9, 2.1 * rows), sharex=True, squeeze=False)
    for k, axis in enumerate(axes.flat):
        if k >= outputs:
            axis.axis("off")
            continue
        _gaussians(axis, policy.gmm, k, TRANSFERRED_HEX, r"$\Omega^q$ before refinement (1-σ)")
        _gaussians(axis, after, k, REFINED_HEX, r"$\Omega^q$ after refinement, best run (1-σ)")
        axis.plot(t, result.initial.q[0, :, k], color=TRANSFERRED_HEX, lw=1.2, label="q(t) initial (transferred)")
        axis.plot(t, result.final.q[best, :, k], color=REFINED_HEX, lw=1.2, label="q(t) refined (best run)")
        axis.set_ylabel(f"q{k + 1} (m)", fontsize=8)
        axis.locator_params(nbins=4)  # fewer tick objects: they are most of a small panel's drawing time
    figure.legend(*axes[0, 0].get_legend_handles_labels(), fontsize=8, loc="upper center", ncol=4, frameon=False,
                  bbox_to_anchor=(0.5, 1 - 0.3 / figure.get_size_inches()[1]))  # above the panels, clear of the ellipses
    for axis in axes[-1]:
        axis.set_xlabel("t (s)")
    figure.suptitle(f"{setup.spec.study}: policy $\\Omega^q$ before and after refinement", fontsize=10)
    margins(figure, left=0.8, top=0.7, between_x=0.95, between_y=0.12)
    save_figure(figure, path)


INTERMEDIATE_TRIALS = 8  # rewards.png: the best run's trials drawn, evenly spread over the iterations


def plot_rewards(setup, result, path: Path, log=None) -> None:
    """Like Fig. 3: left, the demonstrated candidates, the learned profile and the Ω^r Gaussians;
    right, the rewards before and after refinement and, with the study's ``TrialLog``, the best
    run's trials at a few iterations (the progression)."""
    plt = pyplot()
    problem = setup.problem
    t = problem.t
    names = [c.name for c in problem.candidates]
    demo = setup.demo_rewards
    figure, axes = plt.subplots(len(names), 2, figsize=(9, 1.8 * len(names) + 0.7), sharex=True, squeeze=False)
    best = int(np.argmax(result.final.returns))
    for j, name in enumerate(names):
        left, right = axes[j]
        demo_index = [c.name for c in demo.candidates].index(name) if name in [c.name for c in demo.candidates] else None
        if demo_index is not None:
            left.plot(demo.t, demo.rewards[:, demo_index], color=DEMONSTRATION_HEX, label="demonstration (WAM)")
        left.plot(t, problem.profile.profile[:, j], "-.", color="k", label="profile μ̂ʳ")
        if problem.profile.gmm.n_inputs == 1:
            _gaussians(left, problem.profile.gmm, j, "tab:purple", r"$\Omega^r$ components")
        left.set_ylabel(name)
        left.set_ylim(-0.05, 1.05)
        if log is not None and log.filled > 1 and best in log.runs:  # as the paper: the trials, darker as they come later
            row = int(np.flatnonzero(log.runs == best)[0])
            shown = np.linspace(0, log.filled - 1, INTERMEDIATE_TRIALS).round().astype(int)
            segments = np.stack(np.broadcast_arrays(log.reward_times[None], log.rewards[row, shown, j]), axis=-1)
            grey = [str(0.85 - 0.6 * k / max(len(shown) - 1, 1)) for k in range(len(shown))]
            right.add_collection(collections().LineCollection(segments, colors=grey, linewidths=0.7))
            if j == 0:
                right.plot([], [], color="0.5", lw=0.7, label="best run's trials " + ", ".join(str(k + 1) for k in np.unique(shown))
                           + " (later: darker)")
        right.plot(t, result.initial.rewards[0, :, j], color=TRANSFERRED_HEX, label="before (transferred)")
        right.plot(t, result.final.rewards[best, :, j], color=REFINED_HEX, label="after (refined, best run)")
        right.set_ylim(-0.05, 1.05)
        for axis in (left, right):
            axis.locator_params(nbins=4)  # fewer tick objects: they are most of a small panel's drawing time
    axes[0, 0].set_title("demonstration (WAM) and learned profile")
    axes[0, 1].set_title("target robot: before, during and after refinement")
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    below = 0.7  # inches under the panels: the two legends, clear of every curve
    for column, anchor in ((0, 0.02), (1, 0.52)):
        figure.legend(*axes[0, column].get_legend_handles_labels(), fontsize=7.5, loc="lower left", frameon=False,
                      bbox_to_anchor=(anchor, 0.0), ncol=1)
    margins(figure, left=0.85, top=0.3, bottom=0.45 + below, between_x=0.45, between_y=0.12)
    save_figure(figure, path)
