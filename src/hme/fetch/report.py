"""Fetch figures and table for ``hme report`` (paper §4.2-4.3), registered for kind ``fetch``.

* Table 2: share of social episodes (``100 * social_fraction``) and global SR (``global_sr``) at the last
  epoch common to a preset's runs, mean ± std over seeds, Welch t-test against the reference preset
  (alpha 0.05, scipy); also written as ``table2.json``.
* Figure 2a: global SR against episodes; Figure 2b: stepping stones (``stepping_stones``).
* Figure 3: configurations discovered of the hardest classes (``discovered/S3``, ``discovered/S2&S3``,
  ``discovered/S4``, ``discovered/S5``) against episodes; Figure 5: their final counts as bars, from
  ``ended/<class>`` (episodes ending in the class, what the paper counts) when logged, else
  ``discovered/<class>``.
* Figure 4: per-class SR (``sr/<class>``) against episodes, one panel per preset.
* Time to first discovery: from each run's ``discoveries.csv`` (:mod:`hme.fetch.discoveries`), the env step
  of its first discovery of each class by an episode that started coplanar: one point per seed and preset
  (``fig_time_to_discovery.png``), and a table of mean ± std over the seeds that discovered the class, how
  many did, and a Welch t-test against ``individual`` (else the reference preset) when both sides have 2
  such seeds; also written as ``time_to_discovery.json``. A seed-by-seed table keeps the runs that never
  got there as "> budget" (censored) and compares them with the reference seed by seed and by Gehan's
  rank test (:mod:`hme.experiments.censored`).
* Time to competence: the env step at which each class's ``sr_nontrivial/<class>`` first reaches 0.5 (mean
  of the last 3 evaluation rows, what "reaches" means in the recorded studies), in the same layout
  (``fig_time_to_competence.png``, ``time_to_competence.json``).

The trainer adds columns progressively, so every column may be missing: a run without
``social_fraction`` (an individual run, or one written before the column existed) counts as 0 social
episodes and the page says which runs; a figure whose columns no run has is skipped with a note.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hme.experiments.report import (
    ALPHA,
    Curve,
    FinalStats,
    ReportContext,
    ReportSection,
    RunRecord,
    colors_for,
    compare_final,
    curve,
    final_values,
    format_mean_std,
    new_figure,
    place_legends,
    plot_curves,
    register_report_section,
    save_figure,
    set_title,
    single_seed_note,
    table_json,
    wrap_title,
)
from hme.fetch.event_times import (
    COMPETENCE_THRESHOLD,
    REACH_WINDOW,
    ClassStepStats,
    class_steps_markdown,
    competence_table,
    discovery_table,
    seed_steps_markdown,
)
from hme.goals.evaluation import CLASS_NAMES
from hme.partners.simulated import OTHER_CLASS
from hme.train.run_dir import write_json

HARD_CLASSES: tuple[str, ...] = ("S3", "S2&S3", "S4", "S5")
"""The classes of the paper's Figures 3 and 5 (hardly discovered by random actions)."""

TABLE2_ROWS: tuple[tuple[str, str, float], ...] = (
    ("% social episodes", "social_fraction", 100.0),
    ("global SR", "global_sr", 1.0),
)
"""(row label, metrics column, scale) of Table 2."""


def class_colors() -> dict[str, str]:
    """One colour per evaluation class (``other`` included), the same in every panel of Figure 4."""
    import matplotlib

    cmap = matplotlib.colormaps["tab20"]
    return {name: matplotlib.colors.to_hex(cmap(i)) for i, name in enumerate((*CLASS_NAMES, OTHER_CLASS))}


def has_column(groups: Mapping[str, Sequence[RunRecord]], name: str) -> bool:
    """Whether any run of any group logged the column ``name``."""
    return any(name in record.columns for records in groups.values() for record in records)


def with_social_default(
    groups: Mapping[str, Sequence[RunRecord]],
) -> tuple[dict[str, list[RunRecord]], list[str]]:
    """The groups with ``social_fraction`` = 0 added to runs that lack the column, and those runs' paths."""
    filled: dict[str, list[RunRecord]] = {}
    missing: list[str] = []
    for name, records in groups.items():
        filled[name] = []
        for record in records:
            if "social_fraction" not in record.columns:
                columns = dict(record.columns)
                columns["social_fraction"] = np.zeros(len(record.columns["epoch"]))
                record = replace(record, columns=columns)
                missing.append(f"{name} seed {record.seed}")
            filled[name].append(record)
    return filled, missing


def table2(
    groups: Mapping[str, Sequence[RunRecord]], reference: str | None
) -> dict[str, dict[str, FinalStats]]:
    """``{column: {preset: FinalStats}}`` of Table 2, in the metrics' own units (fractions)."""
    return compare_final(groups, [column for _, column, _ in TABLE2_ROWS], reference)


def table2_markdown(
    table: Mapping[str, Mapping[str, FinalStats]],
    groups: Mapping[str, Sequence[RunRecord]],
    reference: str | None,
) -> str:
    """The paper's layout: one column per preset, rows = seeds, epoch, % social episodes, global SR."""
    names = list(groups)
    header = ["", *[name + (" (reference)" if name == reference else "") for name in names]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines.append("| seeds | " + " | ".join(str(len(groups[name])) for name in names) + " |")
    epochs = [str(table["global_sr"][name].epoch) for name in names]
    lines.append("| epoch | " + " | ".join(epochs) + " |")
    for label, column, scale in TABLE2_ROWS:
        cells = []
        for name in names:
            stats = table[column][name]
            scaled = replace(stats, mean=stats.mean * scale, std=stats.std * scale)
            cell = format_mean_std(scaled)
            if not math.isnan(stats.p):
                cell += f" (p={stats.p:.3g}{'*' if stats.significant else ''})"
            cells.append(cell)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    untested = single_seed_note(groups, reference)
    return "\n".join(lines) + "\n" + (f"\n{untested}" if untested else "")


def table2_json(table: Mapping[str, Mapping[str, FinalStats]], reference: str | None) -> dict[str, Any]:
    """Table 2 as plain data (fractions, not percentages); NaN written as null."""
    return {"reference": reference, "alpha": ALPHA, "rows": table_json(table)}


def plot_class_steps(
    table: Mapping[str, Mapping[str, ClassStepStats]],
    path: Path,
    *,
    ylabel: str,
    title: str,
    never: str = "not reached",
    colors: Mapping[str, str] | None = None,
) -> Path:
    """Env steps per class (x), one point per seed, one colour (``colors``) and offset per preset; a run
    that never got there is an open triangle at its budget.

    When no seed of any preset got there, the axes say ``never`` instead of standing empty."""
    labels = [label for label, row in table.items() if any(len(s.values) for s in row.values())]
    names = list(next(iter(table.values()))) if table else []
    colors = colors_for(dict.fromkeys(names), colors)
    width = max(5.0, 1.8 + 0.9 * len(labels) * max(1, len(names)) / 2)
    figure, axes = new_figure(width, 4.0)
    ax = axes[0][0]
    step = 0.8 / max(1, len(names))
    values_drawn: list[int] = []
    censored_drawn = False
    for k, name in enumerate(names):
        xs, ys = [], []
        for i, label in enumerate(labels):
            values = table[label][name].values
            xs += [i - 0.4 + step * (k + 0.5)] * len(values)
            ys += values.tolist()
        values_drawn += ys
        runs = next(iter(table.values()))[name].runs
        ax.scatter(xs, ys, s=18, alpha=0.8, color=colors[name], label=f"{name} (n={runs})")
        cx, cy = [], []
        for i, label in enumerate(labels):
            budgets = [budget for _, budget in table[label][name].censored]
            cx += [i - 0.4 + step * (k + 0.5)] * len(budgets)
            cy += budgets
        if cy:
            values_drawn += cy
            ax.scatter(cx, cy, s=30, marker="^", facecolors="none", edgecolors=colors[name], alpha=0.8)
            censored_drawn = True
    if labels:
        ax.set_xticks(np.arange(len(labels)))
        ax.set_xticklabels(labels)
        ax.set_xlim(-0.6, len(labels) - 0.4)
        positive = [v for v in values_drawn if v > 0]
        if min(values_drawn) > 0:
            ax.set_yscale("log")
        elif positive:  # a class got there at step 0: a log axis would hide it
            ax.set_yscale("symlog", linthresh=min(positive))
    else:
        ax.set_xticks(np.arange(len(table)))
        ax.set_xticklabels(list(table))
        ax.set_yticks([])
        ax.text(
            0.5,
            0.5,
            f"{never}\n(no seed of any preset, for any class)",
            transform=ax.transAxes,
            ha="center",
            va="center",
            fontsize=13,
        )
    if censored_drawn:
        ax.scatter(
            [],
            [],
            s=30,
            marker="^",
            facecolors="none",
            edgecolors="grey",
            label="never got there (at its budget)",
        )
    ax.set_xlabel("class")
    ax.set_ylabel(ylabel)
    set_title(ax, title)
    ax.grid(alpha=0.3, axis="y")
    place_legends(figure, [ax], fontsize="x-small")
    return save_figure(figure, path)


@dataclass(frozen=True)
class ClassStepReport:
    """What one env-steps-until section is called and how its files and table read."""

    title: str
    stem: str
    never: str
    ylabel: str
    figure_title: str
    event: str
    absent: str


DISCOVERY_REPORT = ClassStepReport(
    title="Fetch: time to first discovery",
    stem="time_to_discovery",
    never="not discovered",
    ylabel="env steps at first discovery",
    figure_title="Time to first discovery (one point per seed)",
    event="to the end of the first rollout of an episode that started coplanar (the evaluation's start) to "
    "reach a configuration of the class stably, from each run's `discoveries.csv`",
    absent="No `discoveries.csv`",
)
COMPETENCE_REPORT = ClassStepReport(
    title=f"Fetch: time to competence (sr_nontrivial >= {COMPETENCE_THRESHOLD})",
    stem="time_to_competence",
    never="not reached",
    ylabel=f"env steps until sr_nontrivial >= {COMPETENCE_THRESHOLD}",
    figure_title=f"Time to sr_nontrivial >= {COMPETENCE_THRESHOLD} (one point per seed)",
    event=f"at the first evaluation row where the mean of the last {REACH_WINDOW} rows of "
    f"`sr_nontrivial/<class>` is >= {COMPETENCE_THRESHOLD}",
    absent="No `sr_nontrivial` columns",
)


def class_step_section(
    table: Mapping[str, Mapping[str, ClassStepStats]],
    reference: str | None,
    missing: Sequence[str],
    out: Path,
    spec: ClassStepReport,
    colors: Mapping[str, str] | None = None,
) -> ReportSection:
    """The figure, the table and ``<stem>.json`` of one env-steps-until table."""
    if not table or not any(row for row in table.values()):
        return ReportSection(
            spec.title, f"Not drawn: {spec.absent[0].lower() + spec.absent[1:]} in any run.\n"
        )
    write_json(
        out / f"{spec.stem}.json",
        {
            "reference": reference,
            "alpha": ALPHA,
            "rows": {label: {name: s.to_json() for name, s in row.items()} for label, row in table.items()},
        },
    )
    text = class_steps_markdown(table, reference, spec.never) + (
        f"\nEnv steps (all worlds) {spec.event}, counted from the run's start (a run started with "
        "`--init-from` another run from the source's last step, so that sources of other lengths compare): "
        "mean ± std (sample std) over the seeds that got there, "
        f"(k/n): k of the n seeds that record it got there (the others did not, within their budget)"
    )
    if reference is not None:
        text += (
            f"; p: Welch t-test against `{reference}` (scipy, unequal variances), when both have at least 2 "
            f"seeds that got there, * when p < {ALPHA}"
        )
    text += ".\n"
    text += "\nSeed by seed (`> B`: the run ended at B env steps without getting there):\n\n"
    text += seed_steps_markdown(table, reference)
    if reference is not None:
        text += (
            f"\nSooner / later: seed s against `{reference}` seed s, counting only what the budgets settle "
            "(a run that never got there is later than one that did before its budget; two such runs, or "
            "one that got there after the other's budget, settle nothing). Gehan W: Gehan's generalized "
            "Wilcoxon statistic over every pair of runs of the two presets (+1 sooner, -1 later, 0 not "
            "settled), p(sooner): its exact one-sided permutation p-value (with 3 seeds a side it cannot "
            "go below 0.05).\n"
        )
    if missing:
        text += f"\n{spec.absent} (left out): " + ", ".join(missing) + ".\n"
    figure = plot_class_steps(
        table,
        out / f"fig_{spec.stem}.png",
        ylabel=spec.ylabel,
        title=spec.figure_title,
        never=spec.never,
        colors=colors,
    )
    return ReportSection(spec.title, text, [figure])


def discovery_section(
    groups: Mapping[str, Sequence[RunRecord]],
    reference: str | None,
    out: Path,
    colors: Mapping[str, str] | None = None,
) -> ReportSection:
    """The time-to-first-discovery figure and table (``time_to_discovery.json`` too)."""
    return class_step_section(*discovery_table(groups, reference), out, DISCOVERY_REPORT, colors)


def competence_section(
    groups: Mapping[str, Sequence[RunRecord]],
    reference: str | None,
    out: Path,
    colors: Mapping[str, str] | None = None,
) -> ReportSection:
    """The time-to-competence figure and table (``time_to_competence.json`` too)."""
    return class_step_section(*competence_table(groups, reference), out, COMPETENCE_REPORT, colors)


# ---------------------------------------------------------------------------------------------- figures
def _has_values(c: Curve) -> bool:
    return len(c.epochs) > 0 and bool(np.isfinite(c.mean).any())


def plot_panels(
    panels: Sequence[tuple[str, Sequence[tuple[str, Curve]]]],
    path: Path,
    *,
    ylabel: str,
    title: str,
    x: str,
    ylim: tuple[float, float] | None = None,
    colors: Mapping[str, str] | None = None,
    count_in_label: bool = True,
) -> Path:
    """A row-major grid of panels (at most 3 per row), each with labelled mean ± std curves; a label has
    one colour (``colors``, else by first appearance) in every panel. ``count_in_label``: each curve's
    label says its number of runs (leave it off when the panel title says it)."""
    labels = list(dict.fromkeys(label for _, curves in panels for label, _ in curves))
    colors = colors_for(dict.fromkeys(labels), colors)
    columns = min(3, len(panels))
    rows = math.ceil(len(panels) / columns)
    figure, axes = new_figure(4.4 * columns, 3.4 * rows + 0.4, rows, columns)
    for ax, (panel_title, curves) in zip(axes.flat, panels, strict=False):
        for label, c in curves:
            ax.plot(c.x, c.mean, color=colors[label], label=f"{label} (n={c.n})" if count_in_label else label)
            ax.fill_between(c.x, c.mean - c.std, c.mean + c.std, color=colors[label], alpha=0.2)
        ax.set_title(wrap_title(panel_title, 4.0, 10), fontsize=10)
        ax.set_xlabel(x)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if ylim is not None:
            ax.set_ylim(*ylim)
    place_legends(figure, list(axes.flat)[: len(panels)], fontsize="x-small")
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    figure.suptitle(wrap_title(title, 4.4 * columns))
    return save_figure(figure, path)


def plot_final_bars(
    groups: Mapping[str, Sequence[RunRecord]],
    columns: Sequence[str],
    path: Path,
    *,
    title: str,
    colors: Mapping[str, str] | None = None,
) -> Path:
    """Grouped bars: the final value of each column (mean ± std over seeds) for every preset, in the
    preset's colour (``colors``)."""
    colors = colors_for(groups, colors)
    figure, axes = new_figure(max(4.5, 1.6 + 1.3 * len(columns) * max(1, len(groups)) / 2), 3.8)
    ax = axes[0][0]
    width = 0.8 / max(1, len(groups))
    positions = np.arange(len(columns))
    for k, (name, records) in enumerate(groups.items()):
        finals = [final_values(records, column)[1] for column in columns]
        means = [float(v.mean()) if len(v) else math.nan for v in finals]  # no bar without data
        stds = [float(v.std(ddof=1)) if len(v) > 1 else 0.0 for v in finals]
        ax.bar(
            positions + k * width,
            means,
            width,
            yerr=stds,
            capsize=3,
            color=colors[name],
            label=f"{name} (n={len(records)})",
        )
    ax.set_xticks(positions + width * (len(groups) - 1) / 2)
    ax.set_xticklabels([column.split("/", 1)[-1] for column in columns])
    ax.set_ylabel("count at the last common epoch")
    set_title(ax, title)
    ax.grid(alpha=0.3, axis="y")
    place_legends(figure, [ax], fontsize="x-small")
    return save_figure(figure, path)


def _class_curves(
    groups: Mapping[str, Sequence[RunRecord]], prefix: str, classes: Sequence[str], x: str
) -> list[tuple[str, list[tuple[str, Curve]]]]:
    """One panel per class with data: the curve of ``prefix/<class>`` for every preset."""
    panels = []
    for name in classes:
        curves = [(group, curve(records, f"{prefix}/{name}", x)) for group, records in groups.items()]
        curves = [(group, c) for group, c in curves if _has_values(c)]
        if curves:
            panels.append((name, curves))
    return panels


# ---------------------------------------------------------------------------------------------- sections
def fetch_sections(context: ReportContext) -> list[ReportSection]:
    """Table 2 and Figures 2a, 2b, 3, 4, 5, written into the report directory."""
    groups, reference, x, out = context.groups, context.reference, context.x, context.out_dir
    from hme.fetch.proposal_report import proposals_section

    if not groups:
        return []
    colors = colors_for(groups, context.colors)
    return [
        _table2_section(groups, reference, out),
        _figure2_section(groups, x, out, colors),
        _discoveries_section(groups, x, out, colors),
        discovery_section(groups, reference, out, colors),
        competence_section(groups, reference, out, colors),
        proposals_section(groups, out, reference),
        _figure4_section(groups, x, out),
    ]


def _table2_section(
    groups: Mapping[str, Sequence[RunRecord]], reference: str | None, out: Path
) -> ReportSection:
    """Table 2 (final global SR and social share per condition, Welch tests), also as ``table2.json``."""
    filled, missing_social = with_social_default(groups)
    table = table2(filled, reference)
    write_json(out / "table2.json", table2_json(table, reference))
    notes = [
        f"Mean ± std (sample std) over seeds at the last epoch common to a group's runs; p: Welch t-test "
        f"against `{reference}` (scipy, unequal variances), * when p < {ALPHA}. The share of social "
        "episodes is `100 * social_fraction` (social episodes / all episodes since the start)."
    ]
    if missing_social:
        notes.append(
            "No `social_fraction` column (counted as 0 % social episodes): " + ", ".join(missing_social) + "."
        )
    if not has_column(groups, "global_sr"):
        notes.append("No run has a `global_sr` column yet.")
    return ReportSection(
        "Fetch: Table 2", table2_markdown(table, filled, reference) + "\n" + "\n\n".join(notes) + "\n"
    )


def _figure2_section(
    groups: Mapping[str, Sequence[RunRecord]], x: str, out: Path, colors: Mapping[str, str]
) -> ReportSection:
    """Figure 2a (global SR) and 2b (stepping stones) over training."""
    figures_2 = []
    skipped = []
    for column, name, title in (
        ("global_sr", "fig2a_global_sr.png", "Figure 2a: global success rate"),
        ("stepping_stones", "fig2b_stepping_stones.png", "Figure 2b: stepping stones"),
    ):
        if has_column(groups, column):
            figures_2.append(plot_curves(groups, column, out / name, x=x, title=title, colors=colors))
        else:
            skipped.append(f"`{column}` ({title.split(':')[0]})")
    text = f"Not drawn, no run has the column: {', '.join(skipped)}.\n" if skipped else ""
    return ReportSection("Fetch: Figure 2 (global SR, stepping stones)", text, figures_2)


def _discoveries_section(
    groups: Mapping[str, Sequence[RunRecord]], x: str, out: Path, colors: Mapping[str, str]
) -> ReportSection:
    """Figure 3 (configurations discovered per hard class over training) and Figure 5 (final counts)."""
    discovered = _class_curves(groups, "discovered", HARD_CLASSES, x)
    present = [panel for panel, _ in discovered]
    absent = [name for name in HARD_CLASSES if name not in present]
    figures_35 = []
    text = "Distinct configurations discovered per class (Figure 3) and final counts (Figure 5).\n"
    if discovered:
        figures_35.append(
            plot_panels(
                discovered,
                out / "fig3_discoveries.png",
                ylabel="configurations discovered",
                x=x,
                title="Figure 3: discoveries of the hardest classes",
                colors=colors,
            )
        )
        counted = "ended" if any(has_column(groups, f"ended/{name}") for name in present) else "discovered"
        figures_35.append(
            plot_final_bars(
                groups,
                [f"{counted}/{name}" for name in present],
                out / "fig5_final_counts.png",
                title=f"Figure 5: final `{counted}/<class>` counts",
                colors=colors,
            )
        )
        text += f"Figure 5 counts `{counted}/<class>`" + (
            " (episodes that ended in the class, as the paper counts).\n"
            if counted == "ended"
            else " (no run logs `ended/<class>` yet).\n"
        )
    if absent:
        text += (
            f"No data for {', '.join(absent)} (the class needs more blocks, or the column is not logged).\n"
        )
    return ReportSection("Fetch: Figures 3 and 5 (discoveries)", text, figures_35)


def _figure4_section(groups: Mapping[str, Sequence[RunRecord]], x: str, out: Path) -> ReportSection:
    """Figure 4: success rate per evaluation class, one panel per condition."""
    per_preset = []
    for group, records in groups.items():
        curves = [(name, curve(records, f"sr/{name}", x)) for name in CLASS_NAMES]
        per_preset.append(
            (f"{group} (n={len(records)})", [(name, c) for name, c in curves if _has_values(c)])
        )
    if any(curves for _, curves in per_preset):
        figure4 = plot_panels(
            per_preset,
            out / "fig4_sr_per_class.png",
            ylabel="success rate",
            x=x,
            title="Figure 4: success rate per evaluation class",
            ylim=(-0.03, 1.03),
            colors=class_colors(),
            count_in_label=False,
        )
        return ReportSection("Fetch: Figure 4 (SR per class)", "", [figure4])
    return ReportSection("Fetch: Figure 4 (SR per class)", "Not drawn: no run has `sr/<class>` columns.\n")


register_report_section("fetch", fetch_sections)

__all__ = [
    "HARD_CLASSES",
    "TABLE2_ROWS",
    "class_colors",
    "class_step_section",
    "competence_section",
    "discovery_section",
    "fetch_sections",
    "plot_class_steps",
    "plot_final_bars",
    "plot_panels",
    "table2",
    "table2_json",
    "table2_markdown",
    "with_social_default",
]
