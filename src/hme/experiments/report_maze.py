"""Maze figures for ``hme report`` (paper A.1): Figure 7 and Figures 8-9, registered for kind ``maze``.

* Figure 7: global SR over epochs, one panel per maze, one curve per query probability p (mean ± std over
  seeds).
* Figures 8-9 (Four Rooms / Bottleneck = 8, Hard = 9, other mazes drawn the same way): per-cell SR heat
  maps at the last common epoch drawn on the maze (mean over seeds), p = 0 beside the smallest p > 0
  present (the paper's 1 %, else 10 %, ...), and the coverage curves of every p.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from hme.experiments.report import (
    ReportContext,
    ReportSection,
    RunRecord,
    common_epochs,
    curve,
    register_report_section,
)


def runs_by_maze(groups: Mapping[str, Sequence[RunRecord]]) -> dict[str, dict[float, list[RunRecord]]]:
    """``{maze: {p: [runs]}}`` from the report's groups (p read from each run's config), sorted by p."""
    out: dict[str, dict[float, list[RunRecord]]] = {}
    for records in groups.values():
        for record in records:
            trainer = record.config["trainer"]
            maze, p = str(trainer["maze"]), float(trainer["query_probability"])
            out.setdefault(maze, {}).setdefault(p, []).append(record)
    return {maze: dict(sorted(by_p.items())) for maze, by_p in out.items()}


def percent_label(p: float) -> str:
    return f"SP {100 * p:g} %"


def final_cell_sr(records: Sequence[RunRecord], n_cells: int) -> tuple[int, np.ndarray]:
    """The last common epoch and the per-cell SR there, mean over the runs (NaN where absent)."""
    epochs = common_epochs(records)
    if not len(epochs):
        return -1, np.full(n_cells, np.nan)
    last = int(epochs[-1])
    values = []
    for record in records:
        row = int(np.flatnonzero(record.columns["epoch"].astype(int) == last)[0])
        values.append([record.column(f"sr/cell{k}")[row] for k in range(1, n_cells + 1)])
    with np.errstate(all="ignore"):
        return last, np.nanmean(np.array(values, dtype=float), axis=0)


def plot_figure7(by_maze: Mapping[str, Mapping[float, Sequence[RunRecord]]], path: Path) -> Path:
    """Global SR over epochs per maze and p (mean ± std over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mazes = list(by_maze)
    figure, axes = plt.subplots(1, len(mazes), figsize=(4.2 * len(mazes), 3.4), dpi=100, squeeze=False)
    for ax, maze in zip(axes[0], mazes, strict=True):
        for p, records in by_maze[maze].items():
            c = curve(records, "global_sr", x="epoch")
            (line,) = ax.plot(c.epochs, c.mean, label=f"{percent_label(p)} (n={c.n})")
            ax.fill_between(c.epochs, c.mean - c.std, c.mean + c.std, color=line.get_color(), alpha=0.2)
        ax.set_title(maze)
        ax.set_xlabel("epoch (4 000 mini-episodes at paper scale)")
        ax.set_ylabel("global SR")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    figure.suptitle("Figure 7: global success rate over all cells")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path)
    plt.close(figure)
    return path


def plot_maze_figure(maze: str, by_p: Mapping[float, Sequence[RunRecord]], path: Path, title: str) -> Path:
    """Heat maps of the final per-cell SR (p = 0 and the smallest p > 0) and the coverage curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hme.envs.maze_layouts import get_layout

    layout = get_layout(maze)
    shown = [p for p in (0.0, next((p for p in by_p if p > 0), None)) if p is not None and p in by_p]
    figure, axes = plt.subplots(
        1, len(shown) + 1, figsize=(4.2 * (len(shown) + 1), 3.8), dpi=100, squeeze=False
    )
    drawn = None
    for ax, p in zip(axes[0], shown, strict=False):
        epoch, values = final_cell_sr(by_p[p], layout.num_cells)
        drawn = layout.draw(ax, values, cmap="viridis", fontsize=5 if layout.num_cells > 60 else 7)
        ax.set_title(f"{percent_label(p)}: SR per cell (epoch {epoch}, n={len(by_p[p])})", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    if drawn is not None:
        figure.colorbar(drawn["cells"], ax=axes[0][: len(shown)].tolist(), shrink=0.8, label="SR")
    ax = axes[0][-1]
    for p, records in by_p.items():
        c = curve(records, "coverage", x="epoch")
        (line,) = ax.plot(c.epochs, c.mean, label=percent_label(p))
        ax.fill_between(c.epochs, c.mean - c.std, c.mean + c.std, color=line.get_color(), alpha=0.2)
    ax.set_title("coverage (known cells / all cells)", fontsize=9)
    ax.set_xlabel("epoch")
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    figure.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, bbox_inches="tight")
    plt.close(figure)
    return path


def maze_sections(context: ReportContext) -> list[ReportSection]:
    """Figure 7 and one Figure 8/9 per maze, written into the report directory."""
    by_maze = runs_by_maze(context.groups)
    if not by_maze:
        return []
    fig7 = plot_figure7(by_maze, context.out_dir / "fig7_global_sr.png")
    maps = []
    for maze, by_p in by_maze.items():
        number = 9 if maze == "hard" else 8
        maps.append(
            plot_maze_figure(
                maze,
                by_p,
                context.out_dir / f"fig{number}_{maze}.png",
                f"Figure {number} ({maze}): SR per cell and coverage",
            )
        )
    text = "Mean ± std over seeds; heat maps show the mean per-cell SR at the last common epoch.\n"
    return [
        ReportSection("Maze: Figure 7 (global SR)", "", [fig7]),
        ReportSection("Maze: Figures 8-9 (SR per cell, coverage)", text, maps),
    ]


register_report_section("maze", maze_sections)
