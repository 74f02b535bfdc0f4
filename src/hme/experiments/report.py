"""Reports over many runs: curves (mean ± std over seeds), final-value tables with Welch t-tests.

``write_report(DIR)`` finds every run directory under DIR (a ``config.json`` beside a
``metrics.csv``), groups runs that are comparable and independent (:func:`group_runs`: one preset, scale,
partner kind and configuration per group, one run per seed), and writes ``DIR/report/``: one PNG of curves
per metric against episodes, ``report.md`` (how the runs were grouped, a final-value table with a Welch
t-test of every group against the reference, and the figures), and ``summary.json`` (the same numbers,
for scripts and tests).

The generic part knows nothing about mazes or Fetch. Kind-specific sections (the paper's figures and
tables) are functions registered with :func:`register_report_section`; built-in ones live in the
modules of :data:`REPORT_MODULES`, imported when runs of that kind are present.
"""

from __future__ import annotations

import json
import math
import re
import textwrap
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hme.config.plugins import import_if_present, load_plugins
from hme.train.run_dir import read_config_json, read_json, read_metrics

#: Modules that register the kind-specific sections (imported when runs of that kind are reported).
REPORT_MODULES: dict[str, str] = {
    "maze": "hme.maze.report",
    "fetch": "hme.fetch.report",
}

#: Metrics plotted and tabulated by default, when present.
DEFAULT_METRICS: tuple[str, ...] = (
    "global_sr",
    "coverage",
    "known_goals",
    "social_fraction",
    "query_proba",
    "stepping_stones",
)

#: Columns that are bookkeeping, not results.
BOOKKEEPING: tuple[str, ...] = ("epoch", "episodes", "env_steps", "updates", "wall_s")

ALPHA = 0.05
REPORT_DIRNAME = "report"

#: Config fields that do not change what a run computes (its budget, bookkeeping, where a human partner
#: connects, how many threads step the physics): runs that differ only there are the same experiment.
NOT_COMPARED: tuple[str, ...] = (
    "seed",
    "epochs",
    "checkpoint_every",
    "device",
    "partner.host",
    "partner.port",
    "partner.wait_s",
    "trainer.physics_threads",
)

#: Config fields that are part of the group key itself (the kind follows from the preset).
GROUP_KEY_FIELDS: tuple[str, ...] = ("preset", "scale", "kind", "partner.kind")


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

    @property
    def partner(self) -> str:
        """Who answered the agent's queries: ``simulated`` (also for configs written before the field)
        or ``human``."""
        return str((self.config.get("partner") or {}).get("kind", "simulated"))

    @property
    def last_epoch(self) -> int:
        return int(self.columns["epoch"][-1])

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
    colors: Mapping[str, str] = field(default_factory=dict)
    """One colour per group for every figure of the report (:func:`group_colors`)."""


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


def with_defaults(config: Mapping[str, Any]) -> Mapping[str, Any]:
    """The config validated, so that a field missing from an older ``config.json`` (added to the code
    later) reads as its default; the config as written when it does not validate (an unknown kind, a
    removed field)."""
    from hme.config.run import ConfigError, from_json_dict, to_json_dict

    try:
        return to_json_dict(from_json_dict(config))
    except (ConfigError, ValueError, TypeError, KeyError):
        return config


def comparable_config(config: Mapping[str, Any]) -> dict[str, str]:
    """The config's fields that decide what a run computes (defaults filled in, :func:`with_defaults`),
    flattened (``trainer.sac.lr``) to JSON text.

    Left out: :data:`NOT_COMPARED` and the group key (:data:`GROUP_KEY_FIELDS`); ``init_from`` counts only
    as set or not (each seed starts from its own run)."""
    flat: dict[str, str] = {}

    def visit(prefix: str, value: Any) -> None:
        if isinstance(value, Mapping):
            for key, sub in value.items():
                visit(f"{prefix}.{key}" if prefix else str(key), sub)
        elif prefix not in NOT_COMPARED and prefix not in GROUP_KEY_FIELDS:
            flat[prefix] = json.dumps(value if prefix != "init_from" else value is not None, sort_keys=True)

    visit("", with_defaults(config))
    return flat


def _variant_text(key: str, value: str) -> str:
    """``key=value`` for a group label (``trainer.`` left off, strings unquoted)."""
    shown = json.loads(value)
    name = key.removeprefix("trainer.")
    return f"{name}={shown if isinstance(shown, str) else json.dumps(shown)}"


COMMON_VARIANT = " [common]"
"""The label suffix of the configuration that has the most common value of every differing key."""


def variant_suffixes(flats: Sequence[Mapping[str, str]], differing: Sequence[str]) -> list[str]:
    """Each run's label suffix: `` [key=value, ...]`` for the keys where its configuration departs from
    the value most runs have (:data:`COMMON_VARIANT` where it departs nowhere); ``""`` without
    ``differing`` keys. Distinct configurations get distinct suffixes."""
    if not differing:
        return [""] * len(flats)
    common = {}
    for key in differing:
        counts: dict[str, int] = {}
        for flat in flats:
            counts[flat[key]] = counts.get(flat[key], 0) + 1
        common[key] = max(counts, key=lambda value: counts[value])  # first seen on a tie
    suffixes = []
    for flat in flats:
        departs = [_variant_text(key, flat[key]) for key in differing if flat[key] != common[key]]
        suffixes.append(" [" + ", ".join(departs) + "]" if departs else COMMON_VARIANT)
    return suffixes


@dataclass(frozen=True)
class Grouping:
    """How :func:`group_runs` grouped runs: the groups, and what it separated or dropped, and why.

    ``groups``: label -> runs, one run per seed (sorted by seed). ``by_scale`` / ``by_partner``: whether
    the report holds several scales / partner kinds (then every label names them). ``variants``:
    ``preset@scale+partner`` -> the configuration keys whose values differ between its runs (each value
    set is a group of its own). ``dropped``: (dropped run, kept run) pairs of duplicates, a run with the
    seed and configuration of a kept one."""

    groups: dict[str, list[RunRecord]]
    by_scale: bool
    by_partner: bool
    variants: dict[str, list[str]]
    dropped: list[tuple[RunRecord, RunRecord]]


def group_runs(runs: Sequence[RunRecord], order: Sequence[str] = ()) -> Grouping:
    """Group runs so that a group's runs are comparable and independent.

    Runs are pooled only when they share the preset, the scale, the partner kind (simulated or human) and
    the configuration (:func:`comparable_config`: a field missing from an older ``config.json`` reads as
    its default, one that only some runs have does not separate). Labels name what separates:
    ``preset@scale`` when the runs have several scales, ``+<partner>`` for non-simulated runs when they
    have several partner kinds, `` [key=value, ...]`` where a configuration departs from the most common
    one (:func:`variant_suffixes`). Within a group,
    a second run of a seed is a duplicate (a copy is not another seed): the run with the most epochs (the
    first by path on a tie) is kept. Presets of ``order`` come first (in that order), then first-seen
    order."""
    rank = {preset: index for index, preset in enumerate(order)}
    runs = sorted(runs, key=lambda r: rank.get(r.preset, len(rank)))
    by_scale = len({r.scale for r in runs}) > 1
    by_partner = len({r.partner for r in runs}) > 1

    cells: dict[tuple[str, str, str], list[RunRecord]] = {}
    presets = list(dict.fromkeys(record.preset for record in runs))
    # a preset's groups stay together, simulated partners before human ones
    for record in sorted(runs, key=lambda r: (presets.index(r.preset), r.partner != "simulated")):
        cells.setdefault((record.preset, record.scale, record.partner), []).append(record)
    groups: dict[str, list[RunRecord]] = {}
    variants: dict[str, list[str]] = {}
    for (preset, scale, partner), records in cells.items():
        base = (f"@{scale}" if by_scale else "") + (
            f"+{partner}" if by_partner and partner != "simulated" else ""
        )
        flats = [comparable_config(r.config) for r in records]
        shared = set.intersection(*(set(f) for f in flats))
        differing = sorted(k for k in shared if len({f[k] for f in flats}) > 1)
        if differing:
            variants[preset + base] = differing
        for record, suffix in zip(records, variant_suffixes(flats, differing), strict=True):
            groups.setdefault(preset + base + suffix, []).append(record)

    dropped: list[tuple[RunRecord, RunRecord]] = []
    for label, records in groups.items():
        kept: dict[int, RunRecord] = {}
        for record in records:  # runs are in path order: the first of the longest wins
            if record.seed not in kept or record.last_epoch > kept[record.seed].last_epoch:
                kept[record.seed] = record
        dropped += [(record, kept[record.seed]) for record in records if record is not kept[record.seed]]
        groups[label] = sorted(kept.values(), key=lambda r: r.seed)
    return Grouping(groups, by_scale, by_partner, variants, dropped)


def resolve_group(groups: Mapping[str, Sequence[RunRecord]], name: str) -> str:
    """The group label ``name`` stands for: a label, or a preset that has exactly one group.

    Raises ValueError naming the groups when the preset has several (say which one) or none."""
    if name in groups:
        return name
    matches = [label for label, records in groups.items() if records[0].preset == name]
    if len(matches) == 1:
        return matches[0]
    if matches:
        raise ValueError(
            f"reference preset {name!r} has {len(matches)} groups ({', '.join(matches)}); pass one of them"
        )
    raise ValueError(f"reference preset {name!r} has no runs; groups: {', '.join(groups)}")


def same_setting(a: Sequence[RunRecord], b: Sequence[RunRecord]) -> bool:
    """Whether two groups ran at one scale with one partner kind (else a t-test between them means
    nothing: the budget, sizes or answers differ)."""
    return bool(a and b and (a[0].scale, a[0].partner) == (b[0].scale, b[0].partner))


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
            tested = (
                reference is not None and name != reference and same_setting(groups[name], groups[reference])
            )
            t, p = welch(values, ref_values) if tested else (math.nan, math.nan)
            mean = float(np.mean(values)) if len(values) else math.nan
            std = float(_std(values)) if len(values) else math.nan
            table[metric][name] = FinalStats(name, metric, values, epoch, mean, std, t, p)
    return table


def format_mean_std(stats: FinalStats, digits: int = 3) -> str:
    """``mean ± std`` with ``digits`` significant digits; ``value (n = 1)`` for a single run, which has
    no spread to show."""
    if math.isnan(stats.mean):
        return "n/a"
    if len(stats.values) == 1:
        return f"{stats.mean:.{digits}g} (n = 1)"
    return f"{stats.mean:.{digits}g} ± {stats.std:.{digits}g}"


def final_table_markdown(
    table: Mapping[str, Mapping[str, FinalStats]],
    groups: Mapping[str, Sequence[RunRecord]],
    reference: str | None,
) -> str:
    """A Markdown table: one row per group, ``mean ± std`` per metric, Welch p against the reference."""
    metrics = list(table)
    header = ["group", "seeds", "epoch", *metrics]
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
        "\nmean ± std (sample std) over seeds at the last epoch common to a group's runs (a single run: "
        "its value, (n = 1))"
    )
    note += f"; p: Welch t-test against `{reference}`, * when p < {ALPHA}." if reference else "."
    untested = single_seed_note(groups, reference)
    return "\n".join(lines) + "\n" + note + "\n" + (f"\n{untested}" if untested else "")


def single_seed_note(groups: Mapping[str, Sequence[RunRecord]], reference: str | None) -> str:
    """Sentences naming the comparisons without a t-test (one seed on a side, or another scale or partner
    than the reference), or ``""``."""
    if reference is None or len(groups) < 2:
        return ""
    notes = []
    apart = [f"`{name}`" for name, records in groups.items() if not same_setting(records, groups[reference])]
    if apart:
        notes.append(
            f"No t-test for {', '.join(apart)}: another scale or partner than the reference `{reference}` "
            "(such runs are not compared).\n"
        )
    need = "a Welch t-test needs at least 2 seeds on each side"
    if len(groups[reference]) < 2:
        notes.append(f"No t-test is possible: the reference `{reference}` has a single seed ({need}).\n")
        return "".join(notes)
    single = [
        f"`{name}`"
        for name, records in groups.items()
        if name != reference and len(records) < 2 and same_setting(records, groups[reference])
    ]
    if single:
        notes.append(f"No t-test for {', '.join(single)}: a single seed ({need}).\n")
    return "".join(notes)


# ----------------------------------------------------------------------------------------------
# Figures


def figure_name(metric: str, prefix: str = "curve") -> str:
    """A file name for a metric's figure (``sr/cell3`` -> ``curve_sr_cell3.png``)."""
    return f"{prefix}_{re.sub(r'[^A-Za-z0-9_.-]+', '_', metric)}.png"


def group_colors(names: Sequence[str]) -> dict[str, str]:
    """One colour per group (matplotlib's tab10, tab20 beyond 10 groups), fixed for the whole report so
    a condition keeps its colour in every figure."""
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if len(names) <= 10 else "tab20"]
    return {name: matplotlib.colors.to_hex(cmap(index % cmap.N)) for index, name in enumerate(names)}


def colors_for(groups: Mapping[str, Any], colors: Mapping[str, str] | None) -> Mapping[str, str]:
    """``colors`` when it names every group, else :func:`group_colors` of the groups in their order."""
    if colors is not None and all(name in colors for name in groups):
        return colors
    return group_colors(list(groups))


def wrap_title(text: str, width_inches: float, fontsize: float = 12.0) -> str:
    """``text`` broken into lines that fit ``width_inches`` at ``fontsize`` points (a title wider than
    its figure is clipped when saved)."""
    chars = max(16, int(width_inches * 72 / (0.6 * fontsize)))
    return "\n".join(textwrap.wrap(text, chars)) if len(text) > chars else text


def new_figure(width: float, height: float, rows: int = 1, columns: int = 1) -> tuple[Any, Any]:
    """A figure (constrained layout: titles, labels and colour bars are fitted in) and its axes grid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(rows, columns, figsize=(width, height), dpi=100, squeeze=False, layout="constrained")


def save_figure(figure: Any, path: Path) -> Path:
    """Write ``figure`` to ``path`` and close it; the figure's label is the file name (to find it)."""
    import matplotlib.pyplot as plt

    figure.set_label(path.name)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path)
    plt.close(figure)
    return path


#: Beyond this many entries, or this many characters in one, a legend would cover (or squeeze out) the
#: axes: it goes below them, for the whole figure.
LEGEND_INSIDE_MAX = (6, 36)


def place_legends(figure: Any, axes: Sequence[Any], fontsize: str = "small") -> None:
    """A legend in each of ``axes`` when the labels are few and short; else one legend for the figure,
    below the axes, its labels wrapped to the figure's width and the figure made taller to hold it."""
    import matplotlib.font_manager

    entries: dict[str, Any] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            entries.setdefault(label, handle)
    if not entries:
        return
    count, chars = LEGEND_INSIDE_MAX
    if len(entries) <= count and max(len(label) for label in entries) <= chars:
        for ax in axes:
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=fontsize)
        return
    points = matplotlib.font_manager.FontProperties(size="x-small").get_size_in_points()
    width = max(16, int(figure.get_figwidth() * 72 / (0.6 * points)) - 6)
    labels = [textwrap.fill(label, width, subsequent_indent="  ") for label in entries]
    lines = sum(label.count("\n") + 1 for label in labels)
    figure.set_figheight(figure.get_figheight() + lines * points * 1.45 / 72 + 0.25)
    figure.legend(list(entries.values()), labels, loc="outside lower center", fontsize="x-small")


def set_title(ax: Any, text: str, fontsize: float = 12.0) -> None:
    """The axes title, wrapped to the axes' width."""
    width = ax.get_position().width * ax.figure.get_figwidth()
    ax.set_title(wrap_title(text, width, fontsize), fontsize=fontsize)


def plot_curves(
    groups: Mapping[str, Sequence[RunRecord]],
    metric: str,
    path: Path,
    *,
    x: str = "episodes",
    title: str = "",
    colors: Mapping[str, str] | None = None,
) -> Path:
    """One figure: ``metric`` against ``x`` for every group, mean line and ± std band, in the group's
    colour (``colors``, else :func:`group_colors`)."""
    colors = colors_for(groups, colors)
    figure, axes = new_figure(6, 4)
    ax = axes[0][0]
    for name, records in groups.items():
        c = curve(records, metric, x)
        if not len(c.epochs):
            continue
        ax.plot(c.x, c.mean, color=colors[name], label=f"{name} (n={c.n})")
        ax.fill_between(c.x, c.mean - c.std, c.mean + c.std, color=colors[name], alpha=0.2)
    ax.set_xlabel(x)
    ax.set_ylabel(metric)
    set_title(ax, title or metric)
    ax.grid(alpha=0.3)
    place_legends(figure, [ax])
    return save_figure(figure, path)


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

    Runs are grouped by :func:`group_runs`; a dropped duplicate run is named in a warning and in the
    report. The reference group of the t-tests (a label, or a preset with one group) defaults to the first
    preset of the sweep (``sweep.json``), else the first group found. A folder with runs of several kinds
    needs ``kind`` (one report per kind, in ``root/report-<kind>/``; see :func:`runs_of_kind`).
    """
    from hme.train.run_dir import write_json

    root = Path(root)
    found = find_runs(root)
    if not found:
        raise FileNotFoundError(f"no run directories (config.json + metrics.csv) under {root}")
    runs = runs_of_kind(root, found, kind)
    mixed = len({record.kind for record in found}) > 1
    grouping = group_runs(runs, sweep_order(root))
    groups = grouping.groups
    for dropped, kept in grouping.dropped:
        warnings.warn(
            f"report: {dropped.path} left out, a duplicate of {kept.path} (seed {kept.seed}, same "
            "configuration): a copy of a run is not another seed",
            stacklevel=2,
        )
    try:
        reference = resolve_group(groups, reference) if reference else next(iter(groups))
    except ValueError as error:
        raise ValueError(f"{error} (under {root})") from None
    chosen = report_metrics(runs, metrics)
    out_dir = root / (f"{REPORT_DIRNAME}-{kind}" if mixed else REPORT_DIRNAME)
    out_dir.mkdir(parents=True, exist_ok=True)
    colors = group_colors(list(groups))
    table = compare_final(groups, chosen, reference)
    sections = [
        ReportSection("Runs", _runs_markdown(root, groups)),
        ReportSection("Grouping", grouping_markdown(root, grouping)),
        ReportSection("Final values", final_table_markdown(table, groups, reference)),
    ]
    figures = [
        plot_curves(groups, metric, out_dir / figure_name(metric), x=x, colors=colors) for metric in chosen
    ]
    sections.append(ReportSection(f"Curves (mean ± std over seeds, against {x})", "", figures))
    sections += _kind_sections(out_dir, groups, reference, x, colors)
    markdown = _render(root, sections)
    report_path = out_dir / "report.md"
    from hme.files import atomic_write_text

    atomic_write_text(report_path, markdown)
    write_json(out_dir / "summary.json", _summary_json(root, table, grouping, reference))
    return report_path


def grouping_markdown(root: Path, grouping: Grouping) -> str:
    """What the report pooled, what it kept apart and why, and which duplicate runs it left out."""

    def where(record: RunRecord) -> str:
        return f"`{record.path.relative_to(root).as_posix() or '.'}`"

    lines = [
        "Runs are pooled only when they share the preset, the scale, the partner kind (simulated or human) "
        "and the configuration (fields that do not change what a run computes aside: "
        + ", ".join(f"`{name}`" for name in NOT_COMPARED)
        + "); n counts distinct seeds."
    ]
    if grouping.by_scale:
        scales = sorted({r.scale for records in grouping.groups.values() for r in records})
        lines.append(
            f"- Separated by scale: the runs have scales {', '.join(scales)}, whose budgets and sizes "
            "differ, so each group is one scale (`preset@scale`) and groups of different scales are not "
            "t-tested against each other."
        )
    if grouping.by_partner:
        lines.append(
            "- Separated by partner: runs answered by a human (`+human`) are not pooled with runs of the "
            "simulated partner, nor t-tested against them."
        )
    tables = []
    for base, keys in grouping.variants.items():
        labels = [label for label in grouping.groups if label.startswith(base + " [")]
        lines.append(
            f"- Separated by configuration: the `{base}` runs differ in "
            + ", ".join(f"`{key}`" for key in keys)
            + f", so they form {len(labels)} groups (each labelled by the values where it departs from the "
            f"most common one; `{base}{COMMON_VARIANT}` departs nowhere), shown in the table below."
        )
        rows = ["| group | seeds | " + " | ".join(keys) + " |", "|---|---|" + "---|" * len(keys)]
        for label in labels:
            flat = comparable_config(grouping.groups[label][0].config)
            seeds = ", ".join(str(r.seed) for r in grouping.groups[label])
            rows.append(f"| {label} | {seeds} | " + " | ".join(flat.get(key, "") for key in keys) + " |")
        tables.append("\n".join(rows))
    if grouping.dropped:
        lines.append(
            "- Left out as duplicates (the seed and configuration of a kept run; a copy is not another "
            "seed): "
            + "; ".join(
                f"{where(dropped)} (seed {dropped.seed}, kept {where(kept)})"
                for dropped, kept in grouping.dropped
            )
            + "."
        )
    if len(lines) == 1:
        lines.append("- Nothing was separated or left out: every group's runs have distinct seeds.")
    return "\n".join(lines) + "\n" + "".join(f"\n{table}\n" for table in tables)


def _kind_sections(
    out_dir: Path,
    groups: Mapping[str, Sequence[RunRecord]],
    reference: str | None,
    x: str,
    colors: Mapping[str, str],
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
        context = ReportContext(out_dir, kind_groups, kind_reference, x, colors)
        for function in _SECTIONS.get(kind, []):
            sections += function(context)
    return sections


def scale_label(record: RunRecord) -> str:
    """The run's scale, marked ``shortened`` when its budget is below the preset's at that scale (e.g.
    ``hme demo``'s 6 paper-size epochs of a preset that runs 12): the sizes are the scale's, the budget
    is not."""
    from hme.config.presets import resolve
    from hme.config.run import ConfigError

    budget = record.config.get("epochs")
    try:
        preset_budget = resolve(record.preset, record.scale).epochs
    except (ConfigError, ValueError, TypeError):
        return record.scale
    if isinstance(budget, int) and budget < preset_budget:
        return f"{record.scale}, shortened ({budget} of the preset's {preset_budget} epochs)"
    return record.scale


def _runs_markdown(root: Path, groups: Mapping[str, Sequence[RunRecord]]) -> str:
    lines = [
        "| group | kind | scale | partner | seeds | epochs | directories |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, records in groups.items():
        seeds = ", ".join(str(r.seed) for r in records)
        epochs = sorted({int(r.columns["epoch"][-1]) for r in records})
        span = str(epochs[0]) if len(epochs) == 1 else f"{epochs[0]}–{epochs[-1]}"
        dirs = ", ".join(f"`{r.path.relative_to(root).as_posix() or '.'}`" for r in records)
        scales = " / ".join(dict.fromkeys(scale_label(r) for r in records))
        partner = records[0].partner
        lines.append(f"| {name} | {records[0].kind} | {scales} | {partner} | {seeds} | {span} | {dirs} |")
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
    root: Path,
    table: Mapping[str, Mapping[str, FinalStats]],
    grouping: Grouping,
    reference: str | None,
) -> dict[str, Any]:
    return {
        "reference": reference,
        "alpha": ALPHA,
        "groups": {name: [str(r.path) for r in records] for name, records in grouping.groups.items()},
        "settings": {
            name: {
                "preset": records[0].preset,
                "scale": records[0].scale,
                "partner": records[0].partner,
                "seeds": [r.seed for r in records],
            }
            for name, records in grouping.groups.items()
        },
        "dropped_duplicates": [
            {"path": str(dropped.path), "kept": str(kept.path), "seed": dropped.seed}
            for dropped, kept in grouping.dropped
        ],
        "final": table_json(table),
    }
