"""Reports over many runs: curves (mean ± std over seeds), final-value tables with Welch t-tests.

``write_report(DIR)`` finds every run directory under DIR (a ``config.json`` beside a
``metrics.csv``), groups runs by preset (and scale, when one preset appears at several), and writes
``DIR/report/``: one PNG of curves per metric against episodes, ``report.md`` (a final-value table
with a Welch t-test of every preset against the reference, and the figures), and ``summary.json``
(the same numbers, for scripts and tests).

The generic part knows nothing about mazes or Fetch. Kind-specific sections (the paper's figures and
tables) are functions registered with :func:`register_report_section`; built-in ones live in the
modules of :data:`REPORT_MODULES`, imported when runs of that kind are present.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hme.experiments.plugins import import_if_present, load_plugins
from hme.train.run_dir import read_config_json, read_json, read_metrics

#: Modules that register the kind-specific sections (imported when runs of that kind are reported).
REPORT_MODULES: dict[str, str] = {
    "maze": "hme.experiments.report_maze",
    "fetch": "hme.experiments.report_fetch",
}

#: Metrics plotted and tabulated by default, when present.
DEFAULT_METRICS: tuple[str, ...] = (
    "global_sr",
    "coverage",
    "known_goals",
    "social_fraction",
    "stepping_stones",
)

#: Columns that are bookkeeping, not results.
BOOKKEEPING: tuple[str, ...] = ("epoch", "episodes", "env_steps", "updates", "wall_s")

ALPHA = 0.05
REPORT_DIRNAME = "report"


def json_number(value: float) -> float | None:
    """A float for JSON: NaN written as null."""
    return None if math.isnan(value) else float(value)


@dataclass(frozen=True)
class RunRecord:
    """One run directory read back: its config (plain JSON data) and its metrics columns."""

    path: Path
    config: Mapping[str, Any]
    columns: Mapping[str, np.ndarray]

    @property
    def preset(self) -> str:
        return str(self.config["preset"])

    @property
    def kind(self) -> str:
        return str(self.config["kind"])

    @property
    def seed(self) -> int:
        return int(self.config["seed"])

    @property
    def scale(self) -> str:
        return str(self.config.get("scale", "paper"))

    def column(self, name: str) -> np.ndarray:
        """The metric column ``name`` (all NaN when the run does not have it)."""
        if name in self.columns:
            return self.columns[name]
        return np.full(len(self.columns["epoch"]), np.nan)


@dataclass(frozen=True)
class Curve:
    """A metric over epochs common to every run of a group: mean and std over seeds, at the mean x."""

    epochs: np.ndarray
    x: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    n: int


@dataclass(frozen=True)
class FinalStats:
    """One group's final values of one metric, and its Welch test against the reference group."""

    group: str
    metric: str
    values: np.ndarray
    epoch: int
    mean: float
    std: float
    t: float = math.nan
    p: float = math.nan

    @property
    def significant(self) -> bool:
        return bool(self.p < ALPHA)

    def to_json(self) -> dict[str, Any]:
        """Plain JSON data (NaN written as null)."""

        return {
            "epoch": self.epoch,
            "values": self.values.tolist(),
            "mean": json_number(self.mean),
            "std": json_number(self.std),
            "t": json_number(self.t),
            "p": json_number(self.p),
            "significant": self.significant,
        }


def table_json(table: Mapping[str, Mapping[str, FinalStats]]) -> dict[str, dict[str, dict[str, Any]]]:
    """A final-value table (metric -> group -> stats) as plain JSON data."""
    return {metric: {name: s.to_json() for name, s in by_group.items()} for metric, by_group in table.items()}


@dataclass
class ReportSection:
    """A part of the report: a title, Markdown text and the figures it embeds (paths under the report dir)."""

    title: str
    markdown: str = ""
    figures: list[Path] = field(default_factory=list)


@dataclass(frozen=True)
class ReportContext:
    """What a section function gets: the report directory, the groups of its kind, the reference group."""

    out_dir: Path
    groups: Mapping[str, Sequence[RunRecord]]
    reference: str | None
    x: str = "episodes"


SectionFunction = Callable[[ReportContext], list[ReportSection]]
_SECTIONS: dict[str, list[SectionFunction]] = {}


def register_report_section(kind: str, function: SectionFunction) -> None:
    """Add a kind-specific report section; ``function(context)`` returns sections (figures written)."""
    functions = _SECTIONS.setdefault(kind, [])
    if function not in functions:
        functions.append(function)


# ----------------------------------------------------------------------------------------------
# Reading runs


def find_runs(root: Path) -> list[RunRecord]:
    """Every run directory under ``root`` (itself included), sorted by path; the report dir is skipped."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root} is not a directory")
    records = []
    for config_path in sorted(root.rglob("config.json")):
        run_dir = config_path.parent
        parts = run_dir.relative_to(root).parts
        in_report = any(part == REPORT_DIRNAME or part.startswith(f"{REPORT_DIRNAME}-") for part in parts)
        if in_report or not (run_dir / "metrics.csv").is_file():
            continue
        rows = read_metrics(run_dir / "metrics.csv")
        if not rows:
            continue
        names = list(dict.fromkeys(key for row in rows for key in row))
        columns = {name: np.array([row.get(name, math.nan) for row in rows], dtype=float) for name in names}
        records.append(RunRecord(run_dir, read_config_json(run_dir), columns))
    return records


def group_runs(runs: Sequence[RunRecord], order: Sequence[str] = ()) -> dict[str, list[RunRecord]]:
    """Runs grouped by preset: presets of ``order`` first (in that order), then in first-seen order;
    a group is labelled ``preset@scale`` when a preset has runs at several scales."""
    rank = {preset: index for index, preset in enumerate(order)}
    runs = sorted(runs, key=lambda r: rank.get(r.preset, len(rank)))
    scales: dict[str, set[str]] = {}
    for record in runs:
        scales.setdefault(record.preset, set()).add(record.scale)
    groups: dict[str, list[RunRecord]] = {}
    for record in runs:
        label = record.preset if len(scales[record.preset]) == 1 else f"{record.preset}@{record.scale}"
        groups.setdefault(label, []).append(record)
    for records in groups.values():
        records.sort(key=lambda r: r.seed)
    return groups


def common_epochs(records: Sequence[RunRecord]) -> np.ndarray:
    """Epochs present in every run of a group, sorted."""
    sets = [set(record.columns["epoch"].astype(int).tolist()) for record in records]
    return np.array(sorted(set.intersection(*sets)), dtype=int) if sets else np.array([], dtype=int)


def _at_epochs(record: RunRecord, metric: str, epochs: np.ndarray) -> np.ndarray:
    index = {int(e): i for i, e in enumerate(record.columns["epoch"])}
    column = record.column(metric)
    return column[[index[int(e)] for e in epochs]]


def _std(values: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """Sample std (ddof=1) over finite values; 0 for a single value."""
    count = np.sum(np.isfinite(values), axis=axis)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        std = np.nanstd(values, axis=axis, ddof=1)
    return np.where(count == 1, 0.0, std) if axis is not None else (0.0 if count == 1 else float(std))


def curve(records: Sequence[RunRecord], metric: str, x: str = "episodes") -> Curve:
    """Mean ± std of ``metric`` over the runs, at each common epoch, against the mean of ``x``."""
    epochs = common_epochs(records)
    values = np.stack([_at_epochs(r, metric, epochs) for r in records]) if len(epochs) else np.zeros((0, 0))
    xs = np.stack([_at_epochs(r, x, epochs) for r in records]) if len(epochs) else np.zeros((0, 0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(values, axis=0) if len(epochs) else np.array([])
        x_mean = np.nanmean(xs, axis=0) if len(epochs) else np.array([])
    std = _std(values, axis=0) if len(epochs) else np.array([])
    return Curve(epochs, x_mean, mean, np.asarray(std, dtype=float), len(records))


def final_values(records: Sequence[RunRecord], metric: str) -> tuple[int, np.ndarray]:
    """The last common epoch of the group and each run's finite value of ``metric`` there."""
    epochs = common_epochs(records)
    if not len(epochs):
        return -1, np.array([])
    last = epochs[-1:]
    values = np.array([_at_epochs(r, metric, last)[0] for r in records])
    return int(last[0]), values[np.isfinite(values)]


def welch(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Welch's t-test (scipy, unequal variances); NaN when either side has < 2 values or no variance."""
    from scipy import stats

    if len(a) < 2 or len(b) < 2:
        return math.nan, math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result = stats.ttest_ind(a, b, equal_var=False)
    return float(result.statistic), float(result.pvalue)


def compare_final(
    groups: Mapping[str, Sequence[RunRecord]], metrics: Sequence[str], reference: str | None
) -> dict[str, dict[str, FinalStats]]:
    """``{metric: {group: FinalStats}}`` with Welch tests of every group against ``reference``."""
    if reference is not None and reference not in groups:
        raise ValueError(f"reference preset {reference!r} has no runs; groups: {', '.join(groups)}")
    table: dict[str, dict[str, FinalStats]] = {}
    for metric in metrics:
        finals = {name: final_values(records, metric) for name, records in groups.items()}
        ref_values = finals[reference][1] if reference is not None else np.array([])
        table[metric] = {}
        for name, (epoch, values) in finals.items():
            t, p = (
                welch(values, ref_values)
                if reference is not None and name != reference
                else (math.nan, math.nan)
            )
            mean = float(np.mean(values)) if len(values) else math.nan
            std = float(_std(values)) if len(values) else math.nan
            table[metric][name] = FinalStats(name, metric, values, epoch, mean, std, t, p)
    return table


def format_mean_std(stats: FinalStats, digits: int = 3) -> str:
    """``mean ± std`` with ``digits`` significant digits."""
    if math.isnan(stats.mean):
        return "n/a"
    return f"{stats.mean:.{digits}g} ± {stats.std:.{digits}g}"


def final_table_markdown(
    table: Mapping[str, Mapping[str, FinalStats]],
    groups: Mapping[str, Sequence[RunRecord]],
    reference: str | None,
) -> str:
    """A Markdown table: one row per group, ``mean ± std`` per metric, Welch p against the reference."""
    metrics = list(table)
    header = ["preset", "seeds", "epoch", *metrics]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, records in groups.items():
        epoch = next((table[m][name].epoch for m in metrics), -1)
        cells = [name + (" (reference)" if name == reference else ""), str(len(records)), str(epoch)]
        for metric in metrics:
            stats = table[metric][name]
            cell = format_mean_std(stats)
            if not math.isnan(stats.p):
                cell += f" (p={stats.p:.3g}{'*' if stats.significant else ''})"
            cells.append(cell)
        lines.append("| " + " | ".join(cells) + " |")
    note = (
        f"\nmean ± std (sample std) over seeds at the last epoch common to a preset's runs; p: Welch t-test "
        f"against `{reference}`, * when p < {ALPHA}."
        if reference
        else "\nmean ± std (sample std) over seeds at the last epoch common to a preset's runs."
    )
    untested = single_seed_note(groups, reference)
    return "\n".join(lines) + "\n" + note + "\n" + (f"\n{untested}" if untested else "")


def single_seed_note(groups: Mapping[str, Sequence[RunRecord]], reference: str | None) -> str:
    """A sentence naming the comparisons no t-test is possible for (one seed on a side), or ``""``."""
    if reference is None or len(groups) < 2:
        return ""
    need = "a Welch t-test needs at least 2 seeds on each side"
    if len(groups[reference]) < 2:
        return f"No t-test is possible: the reference `{reference}` has a single seed ({need}).\n"
    single = [f"`{name}`" for name, records in groups.items() if name != reference and len(records) < 2]
    if single:
        return f"No t-test for {', '.join(single)}: a single seed ({need}).\n"
    return ""


# ----------------------------------------------------------------------------------------------
# Figures


def figure_name(metric: str, prefix: str = "curve") -> str:
    """A file name for a metric's figure (``sr/cell3`` -> ``curve_sr_cell3.png``)."""
    return f"{prefix}_{re.sub(r'[^A-Za-z0-9_.-]+', '_', metric)}.png"


def plot_curves(
    groups: Mapping[str, Sequence[RunRecord]],
    metric: str,
    path: Path,
    *,
    x: str = "episodes",
    title: str = "",
) -> Path:
    """One figure: ``metric`` against ``x`` for every group, mean line and ± std band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6, 4), dpi=100)
    for name, records in groups.items():
        c = curve(records, metric, x)
        if not len(c.epochs):
            continue
        (line,) = axes.plot(c.x, c.mean, label=f"{name} (n={c.n})")
        axes.fill_between(c.x, c.mean - c.std, c.mean + c.std, color=line.get_color(), alpha=0.2)
    axes.set_xlabel(x)
    axes.set_ylabel(metric)
    axes.set_title(title or metric)
    axes.grid(alpha=0.3)
    axes.legend(fontsize="small")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path)
    plt.close(figure)
    return path


# ----------------------------------------------------------------------------------------------
# The report


def report_metrics(runs: Sequence[RunRecord], requested: Sequence[str] = ()) -> list[str]:
    """``requested`` if given (each must exist in some run), else the default metrics that are present,
    else every non-bookkeeping, non-profile column present in all runs."""
    present = set().union(*(record.columns for record in runs)) if runs else set()
    if requested:
        unknown = [metric for metric in requested if metric not in present]
        if unknown:
            raise ValueError(
                f"metric(s) {', '.join(unknown)} appear in no run; columns: {', '.join(sorted(present))}"
            )
        return list(requested)
    defaults = [metric for metric in DEFAULT_METRICS if metric in present]
    if defaults:
        return defaults
    shared = set.intersection(*(set(record.columns) for record in runs))
    return sorted(m for m in shared if m not in BOOKKEEPING and not m.startswith("profile/"))


def sweep_order(root: Path) -> list[str]:
    """The presets recorded in ``root/sweep.json`` by ``hme sweep`` (empty when there is none)."""
    sweep_file = Path(root) / "sweep.json"
    return list(read_json(sweep_file).get("presets", [])) if sweep_file.is_file() else []


def runs_of_kind(root: Path, runs: Sequence[RunRecord], kind: str | None) -> list[RunRecord]:
    """The runs of ``kind``; without ``kind``, all runs, provided they are of one kind.

    Runs of different kinds (a maze run and a Fetch run) have metrics that do not compare, so a folder
    holding several kinds is refused unless ``kind`` picks one.
    """
    kinds: dict[str, list[str]] = {}
    for record in runs:
        presets = kinds.setdefault(record.kind, [])
        if record.preset not in presets:
            presets.append(record.preset)
    if kind is not None:
        if kind not in kinds:
            raise ValueError(f"no {kind!r} runs under {root}; kinds there: {', '.join(sorted(kinds))}")
        return [record for record in runs if record.kind == kind]
    if len(kinds) > 1:
        listed = "; ".join(f"{k}: {', '.join(p)}" for k, p in sorted(kinds.items()))
        options = " or ".join(f"--kind {k}" for k in sorted(kinds))
        raise ValueError(
            f"{root} holds runs of {len(kinds)} kinds, whose metrics do not compare ({listed}); "
            f"report one kind at a time with {options}"
        )
    return list(runs)


def write_report(
    root: Path,
    *,
    reference: str | None = None,
    metrics: Sequence[str] = (),
    x: str = "episodes",
    kind: str | None = None,
) -> Path:
    """Write ``root/report/`` (figures, ``report.md``, ``summary.json``) and return the Markdown path.

    The reference preset of the t-tests defaults to the first preset of the sweep (``sweep.json``),
    else the first preset found. A folder with runs of several kinds needs ``kind`` (one report per
    kind, in ``root/report-<kind>/``; see :func:`runs_of_kind`).
    """
    from hme.train.run_dir import write_json

    root = Path(root)
    found = find_runs(root)
    if not found:
        raise FileNotFoundError(f"no run directories (config.json + metrics.csv) under {root}")
    runs = runs_of_kind(root, found, kind)
    mixed = len({record.kind for record in found}) > 1
    groups = group_runs(runs, sweep_order(root))
    reference = reference or next(iter(groups))
    if reference not in groups:
        raise ValueError(
            f"reference preset {reference!r} has no runs under {root}; presets: {', '.join(groups)}"
        )
    chosen = report_metrics(runs, metrics)
    out_dir = root / (f"{REPORT_DIRNAME}-{kind}" if mixed else REPORT_DIRNAME)
    out_dir.mkdir(parents=True, exist_ok=True)
    table = compare_final(groups, chosen, reference)
    sections = [
        ReportSection("Runs", _runs_markdown(root, groups)),
        ReportSection("Final values", final_table_markdown(table, groups, reference)),
    ]
    figures = [plot_curves(groups, metric, out_dir / figure_name(metric), x=x) for metric in chosen]
    sections.append(ReportSection(f"Curves (mean ± std over seeds, against {x})", "", figures))
    sections += _kind_sections(out_dir, groups, reference, x)
    markdown = _render(root, sections)
    report_path = out_dir / "report.md"
    from hme.files import atomic_write_text

    atomic_write_text(report_path, markdown)
    write_json(out_dir / "summary.json", _summary_json(table, groups, reference))
    return report_path


def _kind_sections(
    out_dir: Path, groups: Mapping[str, Sequence[RunRecord]], reference: str | None, x: str
) -> list[ReportSection]:
    load_plugins()
    sections = []
    kinds = list(dict.fromkeys(record.kind for records in groups.values() for record in records))
    for kind in kinds:
        if kind in REPORT_MODULES and kind not in _SECTIONS:
            module, reason = import_if_present(REPORT_MODULES[kind])
            if module is None:
                sections.append(ReportSection(f"{kind} figures", f"Not produced: {reason}.\n"))
                continue
        kind_groups = {name: records for name, records in groups.items() if records[0].kind == kind}
        kind_reference = reference if reference in kind_groups else next(iter(kind_groups), None)
        context = ReportContext(out_dir, kind_groups, kind_reference, x)
        for function in _SECTIONS.get(kind, []):
            sections += function(context)
    return sections


def scale_label(record: RunRecord) -> str:
    """The run's scale, marked ``shortened`` when its budget is below the preset's at that scale (e.g.
    ``hme demo``'s 6 paper-size epochs of a preset that runs 12): the sizes are the scale's, the budget
    is not."""
    from hme.experiments.config import ConfigError
    from hme.experiments.presets import resolve

    budget = record.config.get("epochs")
    try:
        preset_budget = resolve(record.preset, record.scale).epochs
    except (ConfigError, ValueError, TypeError):
        return record.scale
    if isinstance(budget, int) and budget < preset_budget:
        return f"{record.scale}, shortened ({budget} of the preset's {preset_budget} epochs)"
    return record.scale


def _runs_markdown(root: Path, groups: Mapping[str, Sequence[RunRecord]]) -> str:
    lines = ["| preset | kind | scale | seeds | epochs | directories |", "|---|---|---|---|---|---|"]
    for name, records in groups.items():
        seeds = ", ".join(str(r.seed) for r in records)
        epochs = sorted({int(r.columns["epoch"][-1]) for r in records})
        span = str(epochs[0]) if len(epochs) == 1 else f"{epochs[0]}–{epochs[-1]}"
        dirs = ", ".join(f"`{r.path.relative_to(root).as_posix() or '.'}`" for r in records)
        scales = " / ".join(dict.fromkeys(scale_label(r) for r in records))
        lines.append(f"| {name} | {records[0].kind} | {scales} | {seeds} | {span} | {dirs} |")
    return "\n".join(lines) + "\n"


def _render(root: Path, sections: Sequence[ReportSection]) -> str:
    parts = [f"# Report: {root.name}\n"]
    for section in sections:
        parts.append(f"## {section.title}\n")
        if section.markdown:
            parts.append(section.markdown)
        for figure in section.figures:
            parts.append(f"![{figure.stem}]({figure.name})\n")
    return "\n".join(parts)


def _summary_json(
    table: Mapping[str, Mapping[str, FinalStats]],
    groups: Mapping[str, Sequence[RunRecord]],
    reference: str | None,
) -> dict[str, Any]:
    return {
        "reference": reference,
        "alpha": ALPHA,
        "groups": {name: [str(r.path) for r in records] for name, records in groups.items()},
        "final": table_json(table),
    }
