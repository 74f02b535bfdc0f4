"""Maze figures for ``hme report`` (paper A.1): Figure 7 and Figures 8-9, registered for kind ``maze``.

* Figure 7: global SR over epochs, one panel per maze, one curve per query probability p (mean ± std over
  seeds).
* Figures 8-9 (Four Rooms / Bottleneck = 8, Hard = 9, other mazes drawn the same way): per-cell SR heat
  maps at the last common epoch drawn on the maze (mean over seeds), p = 0 beside the smallest p > 0
  present (the paper's 1 %, else 10 %, ...), and the coverage curves of every p.

A panel holds one setting: groups that the report keeps apart (another scale, partner or configuration,
:func:`hme.experiments.report.group_runs`) get panels and figures of their own, never a shared curve.
Each curve has its group's colour, the one it has in every figure of the report.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hme.experiments.report import (
    ReportContext,
    ReportSection,
    RunRecord,
    colors_for,
    common_epochs,
    comparable_config,
    curve,
    new_figure,
    register_report_section,
    save_figure,
    set_title,
    variant_suffixes,
    wrap_title,
)


@dataclass(frozen=True)
class MazeCondition:
    """One curve of the maze figures: a report group, its query probability and its runs."""

    group: str
    p: float
    records: Sequence[RunRecord]


#: Config keys a maze figure's curves differ in (each curve is one p of one maze).
CURVE_KEYS: tuple[str, ...] = ("trainer.maze", "trainer.query_probability")


def runs_by_maze(groups: Mapping[str, Sequence[RunRecord]]) -> dict[tuple[str, str], list[MazeCondition]]:
    """``{(maze, setting): [conditions sorted by p]}`` from the report's groups (maze and p read from the
    group's config).

    A panel holds the groups of one maze whose scale, partner and configuration (p aside) agree;
    ``setting`` says which when the report has several: the scale and partner part of the group labels
    (``@tiny``, ``+human``) and `` [key=value, ...]`` for the configuration keys where a panel departs
    from the maze's other panels (:func:`hme.experiments.report.variant_suffixes`)."""
    cells: dict[tuple[str, str], list[tuple[str, Sequence[RunRecord], dict[str, str]]]] = {}
    for label, records in groups.items():
        if not records:
            continue
        preset = records[0].preset
        suffix = label[len(preset) :] if label.startswith(preset) else ""
        base = suffix.split(" [", 1)[0]  # the scale / partner part; the configuration is compared below
        maze = str(records[0].config["trainer"]["maze"])
        config = {k: v for k, v in comparable_config(records[0].config).items() if k not in CURVE_KEYS}
        cells.setdefault((maze, base), []).append((label, records, config))
    out: dict[tuple[str, str], list[MazeCondition]] = {}
    for (maze, base), members in cells.items():
        configs = [config for _, _, config in members]
        shared = set.intersection(*(set(config) for config in configs))
        differing = sorted(k for k in shared if len({config[k] for config in configs}) > 1)
        for (label, records, _), suffix in zip(members, variant_suffixes(configs, differing), strict=True):
            setting = base + suffix
            p = float(records[0].config["trainer"]["query_probability"])
            out.setdefault((maze, setting), []).append(MazeCondition(label, p, records))
    return {key: sorted(conditions, key=lambda c: c.p) for key, conditions in out.items()}


def panel_title(maze: str, setting: str) -> str:
    return f"{maze}{setting}"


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


def plot_figure7(
    by_maze: Mapping[tuple[str, str], Sequence[MazeCondition]],
    path: Path,
    colors: Mapping[str, str] | None = None,
) -> Path:
    """Global SR over epochs per maze (and setting) and p (mean ± std over seeds)."""
    panels = list(by_maze)
    colors = colors_for({c.group: c for conditions in by_maze.values() for c in conditions}, colors)
    figure, axes = new_figure(4.2 * len(panels), 3.8, 1, len(panels))
    for ax, panel in zip(axes[0], panels, strict=True):
        for condition in by_maze[panel]:
            c = curve(condition.records, "global_sr", x="epoch")
            color = colors[condition.group]
            ax.plot(c.epochs, c.mean, color=color, label=f"{percent_label(condition.p)} (n={c.n})")
            ax.fill_between(c.epochs, c.mean - c.std, c.mean + c.std, color=color, alpha=0.2)
        set_title(ax, panel_title(*panel))
        ax.set_xlabel(wrap_title("epoch (4 000 mini-episodes at paper scale)", 3.6, 10))
        ax.set_ylabel("global SR")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    figure.suptitle(wrap_title("Figure 7: global success rate over all cells", 4.2 * len(panels)))
    return save_figure(figure, path)


def plot_maze_figure(
    maze: str,
    conditions: Sequence[MazeCondition],
    path: Path,
    title: str,
    colors: Mapping[str, str] | None = None,
) -> Path:
    """Heat maps of the final per-cell SR (p = 0 and the smallest p > 0) and the coverage curves."""
    from hme.envs.maze_layouts import get_layout

    layout = get_layout(maze)
    colors = colors_for({c.group: c for c in conditions}, colors)
    zero = next((c for c in conditions if c.p == 0), None)
    positive = next((c for c in conditions if c.p > 0), None)
    shown = [c for c in (zero, positive) if c is not None]
    figure, axes = new_figure(4.2 * (len(shown) + 1), 4.0, 1, len(shown) + 1)
    drawn = None
    for ax, condition in zip(axes[0], shown, strict=False):
        epoch, values = final_cell_sr(condition.records, layout.num_cells)
        drawn = layout.draw(ax, values, cmap="viridis", fontsize=5 if layout.num_cells > 60 else 7)
        n = len(condition.records)
        set_title(ax, f"{percent_label(condition.p)}: SR per cell (epoch {epoch}, n={n})", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    if drawn is not None:
        figure.colorbar(drawn["cells"], ax=axes[0][: len(shown)].tolist(), shrink=0.8, label="SR")
    ax = axes[0][-1]
    for condition in conditions:
        c = curve(condition.records, "coverage", x="epoch")
        color = colors[condition.group]
        ax.plot(c.epochs, c.mean, color=color, label=f"{percent_label(condition.p)} (n={c.n})")
        ax.fill_between(c.epochs, c.mean - c.std, c.mean + c.std, color=color, alpha=0.2)
    set_title(ax, "coverage (known cells / all cells)", fontsize=9)
    ax.set_xlabel("epoch")
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    figure.suptitle(wrap_title(title, 4.2 * (len(shown) + 1)))
    return save_figure(figure, path)


def maze_sections(context: ReportContext) -> list[ReportSection]:
    """Figure 7 and one Figure 8/9 per maze (and setting), written into the report directory."""
    by_maze = runs_by_maze(context.groups)
    if not by_maze:
        return []
    colors = colors_for(context.groups, context.colors)
    fig7 = plot_figure7(by_maze, context.out_dir / "fig7_global_sr.png", colors)
    maps = []
    for (maze, setting), conditions in by_maze.items():
        number = 9 if maze == "hard" else 8
        stem = re.sub(r"[^A-Za-z0-9.-]+", "_", panel_title(maze, setting)).strip("_")
        maps.append(
            plot_maze_figure(
                maze,
                conditions,
                context.out_dir / f"fig{number}_{stem}.png",
                f"Figure {number} ({panel_title(maze, setting)}): SR per cell and coverage",
                colors,
            )
        )
    text = "Mean ± std over seeds; heat maps show the mean per-cell SR at the last common epoch.\n"
    if len({setting for _, setting in by_maze}) > 1:
        text += (
            "Groups the report keeps apart (see Grouping) are drawn in panels and figures of their own: "
            + ", ".join(f"`{panel_title(*panel)}`" for panel in by_maze)
            + ".\n"
        )
    return [
        ReportSection("Maze: Figure 7 (global SR)", "", [fig7]),
        ReportSection("Maze: Figures 8-9 (SR per cell, coverage)", text, maps),
    ]


register_report_section("maze", maze_sections)
