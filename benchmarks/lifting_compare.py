"""Lifting runs compared at equal env steps: one Markdown table of the measures the lifting study cites.

    python benchmarks/lifting_compare.py RUN_DIR [RUN_DIR ...] [--up-to ENV_STEPS] [--label NAME ...] \
        [--out results/fetch_lifting/compare.md]

Each run directory holds the ``metrics.csv`` that ``hme train`` writes. Every run is cut at the last row
with at most ``--up-to`` env steps (default: the shortest run's last row), so the columns compare the same
budget. Per run: the highest ``sr_nontrivial/C1`` and ``sr_nontrivial/S2``, their means over the last 3
and the last 10 evaluations, the first env step and wall time at which the 3-row mean reached C1 0.8 and
S2 0.5 ("reaches X" in the study), the episodes ended in a stack per start type (``ended/<start>/S2``
at the cut, a count since the run's start), the mean of ``train_sr/held/S2`` over the last 10 epochs
and that of ``lift_rate/coplanar`` over the training epochs. A start type a run never used is left out.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from hme.fetch.event_times import REACH_WINDOW, first_reach
from learning_curves import read_run

STARTS = ("coplanar", "held", "below", "grasp", "stack")


def cut(rows: list[dict[str, float]], up_to: float) -> list[dict[str, float]]:
    """The rows with at most ``up_to`` env steps; refuses a budget below a run's first evaluation."""
    kept = [row for row in rows if row["env_steps"] <= up_to]
    if not kept:
        first = rows[0]["env_steps"]
        raise SystemExit(f"error: --up-to {up_to:,.0f} is below a run's first row ({first:,.0f} env steps)")
    return kept


def column(rows: list[dict[str, float]], name: str) -> np.ndarray:
    """One metrics column as floats (NaN where a row lacks it)."""
    return np.array([row.get(name, math.nan) for row in rows])


def mean_of_last(values: np.ndarray, count: int) -> float:
    """Mean of the last ``count`` finite values (NaN when there are none)."""
    finite = values[np.isfinite(values)]
    return float(finite[-count:].mean()) if len(finite) else math.nan


def reach(rows: list[dict[str, float]], name: str, threshold: float) -> str:
    """'env steps (wall time)' of the first 3-row mean >= threshold, or 'not reached'."""
    steps = column(rows, "env_steps")
    hit = first_reach(steps, column(rows, name), threshold)
    if hit is None:
        return "not reached"
    wall = float(column(rows, "wall_s")[np.flatnonzero(steps == hit)[0]])
    return f"{hit:,} ({wall / 3600:.2f} h)"


def stacks_by_start(rows: list[dict[str, float]]) -> str:
    """Episodes ended in a stack by the last row, per start type the run has ('coplanar 1, held 61')."""
    counts = []
    for start in STARTS:
        values = column(rows, f"ended/{start}/S2")
        if np.isfinite(values).any():
            counts.append(f"{start} {int(values[np.isfinite(values)][-1])}")
    return ", ".join(counts) if counts else "-"


def fmt(value: float) -> str:
    return "-" if math.isnan(value) else f"{value:.3f}"


def table(labels: list[str], runs: list[list[dict[str, float]]]) -> list[str]:
    """The Markdown table, one row per run."""
    lines = [
        "| run | env steps | C1 highest | C1 last 3 / last 10 | S2 highest | S2 last 3 / last 10 "
        "| C1 reaches 0.8 | S2 reaches 0.5 | stacks ended, by start | `train_sr/held/S2` last 10 "
        "| `lift_rate/coplanar` mean |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    for label, rows in zip(labels, runs, strict=True):
        c1, s2 = column(rows, "sr_nontrivial/C1"), column(rows, "sr_nontrivial/S2")
        lines.append(
            f"| {label} | {int(rows[-1]['env_steps']):,} | {fmt(float(np.nanmax(c1)))} | "
            f"{fmt(mean_of_last(c1, REACH_WINDOW))} / {fmt(mean_of_last(c1, 10))} | "
            f"{fmt(float(np.nanmax(s2)))} | "
            f"{fmt(mean_of_last(s2, REACH_WINDOW))} / {fmt(mean_of_last(s2, 10))} | "
            f"{reach(rows, 'sr_nontrivial/C1', 0.8)} | {reach(rows, 'sr_nontrivial/S2', 0.5)} | "
            f"{stacks_by_start(rows)} | "
            f"{fmt(mean_of_last(column(rows, 'train_sr/held/S2'), 10))} | "
            f"{fmt(float(np.nanmean(column(rows, 'lift_rate/coplanar')[1:])))} |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (metrics.csv)")
    parser.add_argument("--up-to", type=float, help="env-step budget (default: the shortest run's last row)")
    parser.add_argument("--label", nargs="+", help="one label per run (default: the directory's name)")
    parser.add_argument("--out", type=Path, help="also write the table here (.md)")
    args = parser.parse_args()
    if args.label and len(args.label) != len(args.runs):
        raise SystemExit(f"error: --label needs {len(args.runs)} labels (one per run), got {len(args.label)}")
    everything = [read_run(run) for run in args.runs]
    up_to = args.up_to if args.up_to is not None else min(rows[-1]["env_steps"] for rows in everything)
    runs = [cut(rows, up_to) for rows in everything]
    lines = table(args.label or [run.name for run in args.runs], runs)
    print("\n".join(lines))
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
