"""Top-down videos of point-maze episodes, drawn with matplotlib (no OpenGL needed).

:func:`record_evaluation_episodes` runs the maze evaluation protocol for a few goal cells (from the start
cell along the agent's safest path, one deterministic mini-episode per sub-goal, stopping at the first
missed sub-goal) and keeps every step's position and heading; :func:`draw_episode_frames` draws them on
the maze (``layout.draw``): known cells tinted, the planned path outlined, the point with its heading and
trail, the current sub-goal and the goal. ``hme render DIR`` writes these frames for maze runs.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from hme.envs.maze import PointMazeVectorEnv
    from hme.envs.maze_layouts import MazeLayout
    from hme.maze.episodes import PolicyFn

HOLD_FRAMES = 12
"""Frames the last step of an episode stays on screen (with its verdict) before the next episode."""


@dataclass(frozen=True)
class MazeEpisode:
    """One recorded evaluation episode: the goal, the path followed, and every step's pose."""

    goal: int
    """The goal cell."""
    path: tuple[int, ...]
    """The sub-goal cells pursued in order (the last is ``goal``)."""
    poses: np.ndarray
    """(T + 1, 3) x, y, heading at the start and after every step."""
    sub_goal_index: np.ndarray
    """(T + 1,) index into ``path`` of the sub-goal pursued at each pose."""
    success: bool
    """Every sub-goal's cell reached and the last position within the evaluation threshold of the goal."""


def record_evaluation_episodes(
    env: PointMazeVectorEnv,
    policy: PolicyFn,
    paths: Sequence[Sequence[int]],
    steps: int,
    success_distance: float,
    seed: int,
) -> list[MazeEpisode]:
    """Run the evaluation protocol on a one-env ``env`` for each path of sub-goal cells, one after the other.

    Each episode starts with a seeded reset at the start cell (seed ``seed + i`` for the i-th path).
    """
    from hme.maze.episodes import run_mini_episodes

    if env.num_envs != 1:
        raise ValueError(f"record_evaluation_episodes needs a one-env maze env, got {env.num_envs} envs")
    deterministic = np.ones(1, dtype=bool)
    episodes = []
    for index, path in enumerate(paths):
        if not path:
            raise ValueError(f"path {index} has no sub-goal")
        env.reset(seed=seed + index, options={"goal_cells": np.array([path[0]])})
        poses: list[np.ndarray] = []
        which: list[np.ndarray] = []
        reached = True
        for position, cell in enumerate(path):
            episode = run_mini_episodes(env, policy, np.array([cell]), deterministic, steps)
            start = 0 if not poses else 1
            poses.append(episode.obs[0, start:, :3])
            which.append(np.full(steps + 1 - start, position))
            if episode.cells[0, -1] != cell:
                reached = False
                break
        final = env.positions[0]
        close = float(np.linalg.norm(final - env.layout.centre_of(path[-1]))) <= success_distance
        episodes.append(
            MazeEpisode(
                int(path[-1]),
                tuple(int(c) for c in path),
                np.concatenate(poses).astype(float),
                np.concatenate(which),
                reached and close,
            )
        )
    return episodes


def draw_episode_frames(
    layout: MazeLayout,
    episodes: Sequence[MazeEpisode],
    known_cells: Sequence[int] = (),
    *,
    width: int = 480,
    height: int = 480,
    title: str = "",
) -> Iterator[np.ndarray]:
    """``(height, width, 3)`` uint8 frames of ``episodes`` seen from above, one per step, plus a hold."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    if not (isinstance(width, int) and isinstance(height, int) and width >= 64 and height >= 64):
        raise ValueError(f"frame size must be ints of at least 64 pixels, got {width!r}x{height!r}")
    dpi = 100
    known = np.zeros(layout.num_cells)
    known[[c - 1 for c in known_cells if 1 <= c <= layout.num_cells]] = 1.0
    half = layout.cell_size / 2
    for episode in episodes:
        figure = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
        canvas = FigureCanvasAgg(figure)
        ax = figure.add_axes((0.02, 0.02, 0.96, 0.88))
        layout.draw(ax, known, cmap="Blues", vmin=-0.6, vmax=1.6, label_cells=False)
        for cell in episode.path:
            x, y = layout.centre_of(cell)
            ax.add_patch(
                Rectangle((x - half, y - half), 2 * half, 2 * half, fill=False, edgecolor="#e69f00", lw=1.5)
            )
        gx, gy = layout.centre_of(episode.goal)
        ax.plot([gx], [gy], marker="*", markersize=14, color="#d55e00", zorder=4)
        sub_goal = Circle((0, 0), 0.6, fill=False, edgecolor="#d55e00", lw=1.5, zorder=4)
        ax.add_patch(sub_goal)
        (trail,) = ax.plot([], [], color="#009e73", lw=1.2, zorder=5)
        body = Circle((0, 0), 0.5, color="#222222", zorder=6)
        ax.add_patch(body)
        (heading,) = ax.plot([], [], color="white", lw=1.5, zorder=7)
        ax.set_xticks([])
        ax.set_yticks([])
        text = figure.text(0.5, 0.95, "", ha="center", va="center", fontsize=max(5.0, min(10.0, width / 50)))
        last = len(episode.poses) - 1
        for t in [*range(len(episode.poses)), *([last] * HOLD_FRAMES)]:
            x, y, theta = episode.poses[t]
            body.center = (x, y)
            heading.set_data([x, x + 0.9 * np.cos(theta)], [y, y + 0.9 * np.sin(theta)])
            trail.set_data(episode.poses[: t + 1, 0], episode.poses[: t + 1, 1])
            index = int(episode.sub_goal_index[t])
            sub_goal.center = tuple(layout.centre_of(episode.path[index]))
            verdict = ("  reached" if episode.success else "  failed") if t == last else ""
            sub = f"sub-goal {index + 1}/{len(episode.path)}"
            text.set_text(f"{title}goal cell {episode.goal}, {sub}, step {t}{verdict}")
            canvas.draw()
            yield np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
