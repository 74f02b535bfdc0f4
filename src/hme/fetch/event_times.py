"""Env steps until an event of a class or configuration (first discovery, competence) in Fetch runs, for
``hme report``: per preset and class, the runs that got there and those that did not (censored at their
budget), compared with the individual agent by Welch's test, seed by seed and by Gehan's rank test
(:mod:`hme.experiments.censored`), as tables. The figures and sections are in :mod:`hme.fetch.report`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from hme.experiments.censored import EventTime, GehanResult, SeedComparison, gehan_test, sooner_by_seed
from hme.experiments.report import ALPHA, RunRecord, json_number, same_setting, welch
from hme.goals.evaluation import CLASS_NAMES, class_names
from hme.partners.simulated import OTHER_CLASS
from hme.train.run_dir import RunPaths

DISCOVERY_REFERENCE = "individual"
"""The preset the first-discovery and competence times are tested against (the report's reference when it
has no runs)."""

COMPETENCE_THRESHOLD = 0.5
"""The ``sr_nontrivial/<class>`` a class must reach (trailing mean of :data:`REACH_WINDOW` rows)."""

REACH_WINDOW = 3
"""Evaluation rows averaged before comparing with a threshold: "reaches X" means their mean is >= X."""


@dataclass(frozen=True)
class ClassStepStats:
    """One preset's env steps until an event (first discovery, competence) of one class, over its runs that
    record the event.

    ``values`` and ``seeds``: the runs where it happened (seed order); ``runs``: all runs that record it;
    ``censored``: ``(seed, budget)`` of the others, which did not get there within their last row's env
    steps (their time is "> budget"). ``t``, ``p``: Welch against the reference over the runs that got
    there; ``by_seed`` and ``gehan``: seed s against the reference's seed s, and Gehan's rank test, both
    counting the censored runs (:mod:`hme.experiments.censored`)."""

    group: str
    label: str
    values: np.ndarray
    seeds: tuple[int, ...]
    runs: int
    censored: tuple[tuple[int, int], ...] = ()
    t: float = math.nan
    p: float = math.nan
    by_seed: SeedComparison | None = None
    gehan: GehanResult | None = None

    @property
    def mean(self) -> float:
        return float(np.mean(self.values)) if len(self.values) else math.nan

    @property
    def std(self) -> float:
        return float(np.std(self.values, ddof=1)) if len(self.values) > 1 else math.nan

    @property
    def significant(self) -> bool:
        return bool(self.p < ALPHA)

    def event_times(self) -> dict[int, EventTime]:
        """Every recording run's time by seed, censored at its budget when it never got there."""
        times = {seed: EventTime(float(v), True) for seed, v in zip(self.seeds, self.values, strict=True)}
        return times | {seed: EventTime(float(budget), False) for seed, budget in self.censored}

    def to_json(self) -> dict[str, Any]:
        """Plain JSON data (NaN written as null)."""

        return {
            "values": [int(v) for v in self.values],
            "seeds": list(self.seeds),
            "reached": len(self.values),
            "runs": self.runs,
            "censored": [{"seed": seed, "budget": budget} for seed, budget in self.censored],
            "mean": json_number(self.mean),
            "std": json_number(self.std),
            "t": json_number(self.t),
            "p": json_number(self.p),
            "significant": self.significant,
            "by_seed": None if self.by_seed is None else asdict(self.by_seed),
            "gehan": None
            if self.gehan is None
            else {
                "statistic": self.gehan.statistic,
                "p_sooner": json_number(self.gehan.p_earlier),
                "p_two_sided": json_number(self.gehan.p_two_sided),
            },
        }


StepsOfRun = Mapping[str, int]
"""``{class: env step}`` of one run (classes where the event never happened are absent)."""


def first_coplanar_steps(record: RunRecord, key: Callable[[Any], Any]) -> dict[Any, int] | None:
    """The env step of the run's first stable reach of each ``key(discovery)`` (its class, its
    configuration) by an episode that started coplanar (:data:`hme.fetch.discoveries.DISCOVERY_START`),
    or None when the run has no ``discoveries.csv``."""
    from hme.fetch.discoveries import DISCOVERY_START, read_discoveries

    path = RunPaths(record.path).discoveries
    if not path.is_file():
        return None
    first: dict[Any, int] = {}
    for row in read_discoveries(path):
        if row.start == DISCOVERY_START:
            first[key(row)] = min(first.get(key(row), row.env_step), row.env_step)
    return first


def first_discovery_steps(record: RunRecord) -> dict[str, int] | None:
    """The env step of the run's first discovery of each class from a coplanar start, or None when it has
    no ``discoveries.csv``."""
    return first_coplanar_steps(record, lambda row: row.label)


def run_budget(record: RunRecord) -> int:
    """The env steps a run got to (its last finite ``env_steps``; 0 when it has none): a class it never got
    to takes longer than this."""
    steps = record.column("env_steps")
    steps = steps[np.isfinite(steps)]
    return int(steps[-1]) if len(steps) else 0


def run_start(record: RunRecord) -> int:
    """The env steps a run started from: for a run started ``--init-from`` another run, the source's (they
    count in its ``env_steps``; read from its epoch-0 row), else 0. Event times and budgets are counted from
    here, so that seeds whose sources trained for different lengths compare. A run with a source but no
    epoch-0 row (``eval_at_start`` off) keeps the source's steps in its times: 0."""
    if not record.config.get("init_from") or "epoch" not in record.columns:
        return 0
    steps = record.column("env_steps")[record.column("epoch") == 0]
    steps = steps[np.isfinite(steps)]
    return int(steps[0]) if len(steps) else 0


def trailing_mean(values: np.ndarray, window: int = REACH_WINDOW) -> np.ndarray:
    """Each row's mean of its last ``window`` rows (fewer at the start): the curve "reaches X" reads."""
    if not len(values):
        return np.zeros(0)
    sums = np.convolve(values, np.ones(window))[: len(values)]  # each row's sum of its last `window` rows
    return sums / np.minimum(np.arange(1, len(values) + 1), window)


def first_reach(
    steps: np.ndarray, values: np.ndarray, threshold: float, window: int = REACH_WINDOW
) -> int | None:
    """The first of ``steps`` where the mean of the last ``window`` finite ``values`` (fewer at the start)
    is >= ``threshold``; None when it never is."""
    finite = np.isfinite(values)
    steps, values = steps[finite], values[finite]
    if not len(values):
        return None
    hits = np.flatnonzero(trailing_mean(values, window) >= threshold)
    return int(steps[hits[0]]) if len(hits) else None


def competence_steps(record: RunRecord, threshold: float = COMPETENCE_THRESHOLD) -> dict[str, int] | None:
    """The env step at which each class's ``sr_nontrivial/<class>`` first reaches ``threshold`` (see
    :func:`first_reach`), or None when the run logs no ``sr_nontrivial`` column."""
    prefix = "sr_nontrivial/"
    labels = [name[len(prefix) :] for name in record.columns if name.startswith(prefix)]
    if not labels or "env_steps" not in record.columns:
        return None
    steps = record.column("env_steps")
    reached = {label: first_reach(steps, record.column(prefix + label), threshold) for label in labels}
    return {label: step for label, step in reached.items() if step is not None}


def discovery_classes(groups: Mapping[str, Sequence[RunRecord]], found: Sequence[str]) -> list[str]:
    """The classes of the table: those of the runs' block counts and those ``found`` in the files, in
    :data:`CLASS_NAMES` order, ``other`` last."""
    labels = set(found)
    for records in groups.values():
        for record in records:
            n_blocks = (record.config.get("trainer") or {}).get("n_blocks")
            if isinstance(n_blocks, int):
                labels.update(class_names(n_blocks))
    return [name for name in (*CLASS_NAMES, OTHER_CLASS) if name in labels]


def class_step_table(
    groups: Mapping[str, Sequence[RunRecord]],
    reference: str | None,
    steps_of_run: Callable[[RunRecord], StepsOfRun | None],
    labels: Sequence[str] | None = None,
) -> tuple[dict[str, dict[str, ClassStepStats]], str | None, list[str]]:
    """``({class: {preset: ClassStepStats}}, reference, runs that do not record the event)`` from
    ``steps_of_run`` of every run (None: the run does not record it), counted from the run's start
    (:func:`run_start`); presets with at least one run that
    records it; Welch tests against :data:`DISCOVERY_REFERENCE`, else ``reference``. The rows are the
    classes of the runs and of the events found, or ``labels`` (e.g. single configurations)."""
    steps: dict[str, list[tuple[int, int, StepsOfRun]]] = {}
    missing: list[str] = []
    for name, records in groups.items():
        for record in records:
            first = steps_of_run(record)
            if first is None:
                missing.append(f"{name} seed {record.seed}")
            else:
                start = run_start(record)
                since_start = {label: step - start for label, step in first.items()}
                steps.setdefault(name, []).append((record.seed, run_budget(record) - start, since_start))
    reference = event_reference(groups, reference, list(steps))
    found = [label for runs in steps.values() for _, _, first in runs for label in first]
    table: dict[str, dict[str, ClassStepStats]] = {}
    for label in discovery_classes(groups, found) if labels is None else labels:
        row = {}
        for name, runs in steps.items():
            hits = [(seed, first[label]) for seed, _, first in runs if label in first]
            values = np.array([step for _, step in hits], dtype=np.int64)
            censored = tuple((seed, budget) for seed, budget, first in runs if label not in first)
            row[name] = ClassStepStats(
                name, label, values, tuple(seed for seed, _ in hits), len(runs), censored
            )
        if reference is not None:
            base = row[reference]
            for name, stats in row.items():
                if name != reference and same_setting(groups[name], groups[reference]):
                    t, p = welch(stats.values.astype(float), base.values.astype(float))
                    times, base_times = stats.event_times(), base.event_times()
                    row[name] = replace(
                        stats,
                        t=t,
                        p=p,
                        by_seed=sooner_by_seed(times, base_times),
                        gehan=gehan_test(list(times.values()), list(base_times.values())),
                    )
        table[label] = row
    return table, reference, missing


def event_reference(
    groups: Mapping[str, Sequence[RunRecord]], reference: str | None, candidates: Sequence[str]
) -> str | None:
    """The group the event times are tested against: the one group of :data:`DISCOVERY_REFERENCE` at the
    reference's scale and partner, else ``reference``; None when neither is among ``candidates``."""
    individual = [
        name
        for name in candidates
        if groups[name][0].preset == DISCOVERY_REFERENCE
        and (reference is None or same_setting(groups[name], groups[reference]))
    ]
    if len(individual) == 1:
        return individual[0]
    return reference if reference in candidates else None


def discovery_table(
    groups: Mapping[str, Sequence[RunRecord]], reference: str | None
) -> tuple[dict[str, dict[str, ClassStepStats]], str | None, list[str]]:
    """:func:`class_step_table` of the first discoveries (runs without ``discoveries.csv`` left out)."""
    return class_step_table(groups, reference, first_discovery_steps)


def competence_table(
    groups: Mapping[str, Sequence[RunRecord]], reference: str | None
) -> tuple[dict[str, dict[str, ClassStepStats]], str | None, list[str]]:
    """:func:`class_step_table` of reaching :data:`COMPETENCE_THRESHOLD` in ``sr_nontrivial/<class>``."""
    return class_step_table(groups, reference, competence_steps)


def _steps(value: float) -> str:
    return f"{value:.3g}"


def class_steps_markdown(
    table: Mapping[str, Mapping[str, ClassStepStats]], reference: str | None, never: str = "not discovered"
) -> str:
    """One row per class, one column per preset: ``mean ± std (k/n)`` env steps; ``never`` when no run got
    there."""
    names = list(next(iter(table.values()))) if table else []
    header = ["class", *[name + (" (reference)" if name == reference else "") for name in names]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for label, row in table.items():
        cells = []
        for name in names:
            stats = row[name]
            found = f"{len(stats.values)}/{stats.runs}"
            if not len(stats.values):
                cells.append(f"{never} ({found})")
                continue
            cell = _steps(stats.mean) + (f" ± {_steps(stats.std)}" if len(stats.values) > 1 else "")
            cell += f" ({found}"
            if not math.isnan(stats.p):
                cell += f", p={stats.p:.3g}{'*' if stats.significant else ''}"
            cells.append(cell + ")")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def seed_steps_markdown(
    table: Mapping[str, Mapping[str, ClassStepStats]], reference: str | None, row_name: str = "class"
) -> str:
    """One row per class and preset, one column per seed: the env steps, ``> budget`` where the run never
    got there; against the reference, how many seeds got there sooner than its seed of the same number and
    Gehan's rank test (:mod:`hme.experiments.censored`). Classes that no run got to are left out."""
    rows = {label: row for label, row in table.items() if any(len(s.values) for s in row.values())}
    seeds = sorted({seed for row in rows.values() for stats in row.values() for seed in stats.event_times()})
    header = [row_name, "preset", *[f"seed {seed}" for seed in seeds]]
    if reference is not None:
        header.append(f"against `{reference}`")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for label, row in rows.items():
        for name, stats in row.items():
            times = stats.event_times()
            cells = [
                ""
                if seed not in times
                else _steps(times[seed].time)
                if times[seed].observed
                else f"> {_steps(times[seed].time)}"
                for seed in seeds
            ]
            if reference is not None:
                cells.append("reference" if name == reference else _against_reference(stats))
            lines.append(f"| {label} | {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _against_reference(stats: ClassStepStats) -> str:
    if stats.by_seed is None or stats.gehan is None:
        return "not comparable (another setting)"
    by_seed = stats.by_seed
    text = f"sooner in {by_seed.sooner} of {by_seed.seeds} seeds, later in {by_seed.later}"
    if math.isnan(stats.gehan.p_earlier):
        return text
    return text + f"; Gehan W={stats.gehan.statistic}, p(sooner)={stats.gehan.p_earlier:.3g}"


__all__ = [
    "COMPETENCE_THRESHOLD",
    "DISCOVERY_REFERENCE",
    "REACH_WINDOW",
    "ClassStepStats",
    "StepsOfRun",
    "class_step_table",
    "class_steps_markdown",
    "competence_steps",
    "competence_table",
    "discovery_classes",
    "discovery_table",
    "event_reference",
    "first_coplanar_steps",
    "first_discovery_steps",
    "first_reach",
    "run_budget",
    "run_start",
    "seed_steps_markdown",
]
