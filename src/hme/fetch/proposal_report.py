"""What the partner proposed and what the agent reached of it, for ``hme report`` (Fetch runs that ask).

From each run's ``proposals.csv`` (:mod:`hme.fetch.proposals`, the first proposal of each configuration)
and ``discoveries.csv`` (the first stable reach of each configuration), per preset and class of the
proposed configurations: how many were proposed, how many the agent ever reached from a coplanar start
(the evaluation's start), how many of those it first reached only after they were proposed (the
partner's goals as stepping stones, not configurations it had found alone), and the env steps from the
first proposal to the first such reach. Also written as ``proposals.json``, one row per run and proposed
configuration.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hme.experiments.report import ReportSection, RunRecord
from hme.fetch.event_times import ClassStepStats, class_step_table, first_coplanar_steps, seed_steps_markdown
from hme.goals.evaluation import CLASS_NAMES
from hme.partners.simulated import OTHER_CLASS
from hme.train.run_dir import RunPaths, write_json


@dataclass(frozen=True)
class ProposedConfiguration:
    """One configuration a run's partner proposed: when first, and when the agent first reached it from a
    coplanar start (None: never, within the run)."""

    configuration: int
    label: str
    kind: str
    proposed_at: int
    reached_at: int | None

    @property
    def reached_after(self) -> bool:
        """Reached only after it was proposed (a reach by the end of the rollout it was proposed for counts:
        that rollout may be the one pursuing it)."""
        return self.reached_at is not None and self.reached_at >= self.proposed_at


def first_coplanar_reaches(record: RunRecord) -> dict[int, int] | None:
    """The env step of the run's first stable reach of each configuration from a coplanar start, or None
    when it has no ``discoveries.csv``."""
    return first_coplanar_steps(record, lambda row: row.configuration)


def configuration_label(code: int, label: str) -> str:
    """How a proposed configuration is named in the tables: its packed code and its class."""
    return f"{code} ({label})"


ReachesOfRuns = Mapping[Path, Mapping[int, int] | None]
"""Each run's :func:`first_coplanar_reaches`, by run directory (read once per report)."""


def proposal_reach_table(
    groups: Mapping[str, Sequence[RunRecord]],
    runs: Mapping[str, Sequence[RunProposals]],
    reference: str | None,
    reaches: ReachesOfRuns,
) -> tuple[dict[str, dict[str, ClassStepStats]], str | None]:
    """Env steps until every run of every preset (the individual agent's included) first reached each
    configuration any partner proposed, from a coplanar start (censored at its budget when never), and
    the seed-by-seed and rank comparisons against the individual agent."""
    proposed: dict[int, str] = {}
    for per_run in runs.values():
        for _, items in per_run:
            for item in items:
                proposed.setdefault(item.configuration, item.label)
    order = {name: index for index, name in enumerate((*CLASS_NAMES, OTHER_CLASS))}
    codes = sorted(proposed, key=lambda code: (order.get(proposed[code], len(order)), code))
    names = {configuration_label(code, proposed[code]): code for code in codes}

    def steps_of_run(record: RunRecord) -> dict[str, int] | None:
        reached = reaches[record.path]
        if reached is None:
            return None
        return {name: reached[code] for name, code in names.items() if code in reached}

    table, reference, _ = class_step_table(groups, reference, steps_of_run, labels=list(names))
    return table, reference


def proposed_configurations(
    record: RunRecord, reached: Mapping[int, int] | None
) -> list[ProposedConfiguration] | None:
    """The run's proposed configurations with their first coplanar-start reach (``reached``, its
    :func:`first_coplanar_reaches`), or None when it has no ``proposals.csv``."""
    from hme.fetch.proposals import read_proposals

    paths = RunPaths(record.path)
    if not paths.proposals.is_file():
        return None
    reached = reached or {}
    return [
        ProposedConfiguration(
            row.configuration, row.label, row.kind, row.env_step, reached.get(row.configuration)
        )
        for row in read_proposals(paths.proposals)
    ]


def _count(values: Sequence[float]) -> str:
    """Mean over seeds, and the per-seed values when they differ."""
    if len(set(values)) <= 1:
        return f"{values[0]:g}" if values else "0"
    return f"{np.mean(values):.3g} ({', '.join(f'{v:g}' for v in values)})"


RunProposals = tuple[int, list[ProposedConfiguration]]
"""A run's seed and its proposed configurations."""


def proposals_markdown(runs: Mapping[str, Sequence[RunProposals]]) -> str:
    """One row per preset and class of the proposed configurations (numbers: mean over seeds, per seed in
    brackets when they differ)."""
    header = [
        "preset",
        "class",
        "seeds",
        "proposed",
        "reached (coplanar start)",
        "first reached after the proposal",
        "env steps, proposal to that reach (median)",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, per_run in runs.items():
        labels = {item.label for _, items in per_run for item in items}
        for label in [c for c in (*CLASS_NAMES, OTHER_CLASS) if c in labels]:
            of_class = [[item for item in items if item.label == label] for _, items in per_run]
            delays = [
                item.reached_at - item.proposed_at
                for items in of_class
                for item in items
                if item.reached_after and item.reached_at is not None
            ]
            cells = [
                name,
                label,
                str(len(per_run)),
                _count([len(items) for items in of_class]),
                _count([sum(item.reached_at is not None for item in items) for items in of_class]),
                _count([sum(item.reached_after for item in items) for items in of_class]),
                f"{np.median(delays):.3g}" if delays else "-",
            ]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def proposals_section(
    groups: Mapping[str, Sequence[RunRecord]], out: Path, reference: str | None = None
) -> ReportSection:
    """The tables and ``proposals.json`` of the runs that log proposals (none: a one-line note)."""
    reaches = {
        record.path: first_coplanar_reaches(record) for records in groups.values() for record in records
    }
    runs: dict[str, list[RunProposals]] = {}
    for name, records in groups.items():
        for record in records:
            items = proposed_configurations(record, reaches[record.path])
            if items is not None:
                runs.setdefault(name, []).append((record.seed, items))
    title = "Fetch: the partner's proposals"
    if not runs:
        return ReportSection(
            title, "Not drawn: no run has a `proposals.csv` (only runs that ask write one).\n"
        )
    data: dict[str, Any] = {
        name: [
            {
                "seed": seed,
                "proposed": [
                    {
                        "configuration": item.configuration,
                        "class": item.label,
                        "kind": item.kind,
                        "proposed_at": item.proposed_at,
                        "reached_at": item.reached_at,
                    }
                    for item in items
                ],
            }
            for seed, items in per_run
        ]
        for name, per_run in runs.items()
    }
    reach, reference = proposal_reach_table(groups, runs, reference, reaches)
    write_json(
        out / "proposals.json",
        {
            "runs": data,
            "reach": {
                label: {name: st.to_json() for name, st in row.items()} for label, row in reach.items()
            },
            "reference": reference,
        },
    )
    text = proposals_markdown(runs) + (
        "\nConfigurations the partner proposed (frontier and beyond goals, each counted once, at its first "
        "proposal; `proposals.csv`), by class; reached: the agent ended an episode that started coplanar "
        "stably in it (`discoveries.csv`), before or after the proposal; first reached after the proposal: "
        "a goal it had not found alone by then. Env steps are the run's, all worlds counted. One row per "
        "run and configuration in `proposals.json`.\n"
    )
    if reach:
        text += (
            "\nEnv steps until each run first reached each configuration any partner proposed (code and "
            "class), from a coplanar start; `> B`: not by the end of the run (B env steps); the individual "
            "agent's runs are timed on the same configurations. Compared as the time to first discovery "
            "is (seed by seed, Gehan's test); configurations no run reached are left out:\n\n"
            + seed_steps_markdown(reach, reference, row_name="configuration")
        )
    return ReportSection(title, text)


__all__ = [
    "ProposedConfiguration",
    "configuration_label",
    "first_coplanar_reaches",
    "proposal_reach_table",
    "proposals_markdown",
    "proposals_section",
    "proposed_configurations",
]
