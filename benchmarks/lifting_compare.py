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

With ``--blocks 3`` the table is the 3-block minimum's instead (S2 reaching 0.5, S3 and P3 last-3 means
>= 0.1, within the budget): per run, C1's last-3 mean, when S2 first reaches 0.5, the last-3 means and
highest values of S2, S3 and P3, the stacks of three ended by start type, the highest ``loss/critic``
against the median of the first 10 rows (a breakdown shows as a large ratio), and which parts of the
minimum the run meets at the cut. With ``--out`` the file's first line is the command that wrote it.
``--figure PATH`` (with ``--blocks 3``) draws what the minimum reads: the 3-row means of S2, S3 and P3
against env steps, the bars and the budget; a run directory holding ``metrics_extended.csv`` (rows a run
kept past the budget) is drawn from it, so the figure shows what came after the budget too.
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from hme.fetch.event_times import REACH_WINDOW, first_reach, trailing_mean
from learning_curves import read_run

STARTS = ("coplanar", "held", "below", "grasp", "stack")
BUILD_STARTS = ("coplanar", "stack", "stack_held", "pair_held")
MINIMUM_3BLOCKS = {"S2 reaches": 0.5, "S3 last 3": 0.1, "P3 last 3": 0.1}
"""The 3-block minimum of the lifting study: S2's first 3-row mean, S3's and P3's last-3 means."""
EXTENDED_ROWS = "metrics_extended.csv"
"""Rows a run kept past the budget of the study it was judged in, beside its cut ``metrics.csv``."""
BAR_TOLERANCE = 1e-9
"""A mean equal to a bar up to float rounding meets it (success rates are multiples of 1/40, and the mean
of 0.125, 0.075 and 0.1 is 0.1 plus or minus one ulp depending on the order)."""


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


def stacks_by_start(rows: list[dict[str, float]], label: str = "S2", starts: tuple[str, ...] = STARTS) -> str:
    """Episodes ended in ``label`` by the last row, per start type the run has ('coplanar 1, held 61')."""
    counts = []
    for start in starts:
        values = column(rows, f"ended/{start}/{label}")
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


def minimum_3blocks(rows: list[dict[str, float]]) -> dict[str, bool]:
    """Which parts of the 3-block minimum the rows meet (S2 reaching 0.5; S3, P3 last 3 >= 0.1)."""
    steps = column(rows, "env_steps")
    bar = {part: value - BAR_TOLERANCE for part, value in MINIMUM_3BLOCKS.items()}
    return {
        "S2 reaches": first_reach(steps, column(rows, "sr_nontrivial/S2"), bar["S2 reaches"]) is not None,
        "S3 last 3": mean_of_last(column(rows, "sr_nontrivial/S3"), REACH_WINDOW) >= bar["S3 last 3"],
        "P3 last 3": mean_of_last(column(rows, "sr_nontrivial/P3"), REACH_WINDOW) >= bar["P3 last 3"],
    }


def table_3blocks(labels: list[str], runs: list[list[dict[str, float]]]) -> list[str]:
    """The 3-block minimum's Markdown table, one row per run."""
    lines = [
        "| run | env steps | C1 last 3 | S2 reaches 0.5 | S2 last 3 / highest | S3 last 3 / highest "
        "| P3 last 3 / highest | stacks of three ended, by start | `loss/critic` highest / first-10 median "
        "| minimum met |",
        "|---|---:|---:|---:|---:|---:|---:|---|---:|---|",
    ]
    for label, rows in zip(labels, runs, strict=True):
        measures = {name: column(rows, f"sr_nontrivial/{name}") for name in ("C1", "S2", "S3", "P3")}
        loss = column(rows, "loss/critic")
        loss = loss[np.isfinite(loss)]
        ratio = f"{loss.max():.1f} / {np.median(loss[:10]):.1f}" if len(loss) else "-"
        met = minimum_3blocks(rows)
        verdict = (
            "yes"
            if all(met.values())
            else ", ".join(f"{part} {'yes' if ok else 'no'}" for part, ok in met.items())
        )
        last_and_highest = [
            f"{fmt(mean_of_last(measures[name], REACH_WINDOW))} / {fmt(float(np.nanmax(measures[name])))}"
            for name in ("S2", "S3", "P3")
        ]
        c1 = fmt(mean_of_last(measures["C1"], REACH_WINDOW))
        s2_reach = reach(rows, "sr_nontrivial/S2", MINIMUM_3BLOCKS["S2 reaches"])
        lines.append(
            f"| {label} | {int(rows[-1]['env_steps']):,} | {c1} | {s2_reach} | "
            f"{' | '.join(last_and_highest)} | "
            f"{stacks_by_start(rows, 'S3', BUILD_STARTS)} | {ratio} | {verdict} |"
        )
    return lines


def figure_3blocks(labels: list[str], run_dirs: list[Path], budget: float, out: Path) -> Figure:
    """One panel per measure of the 3-block minimum: each run's 3-row mean of ``sr_nontrivial/S2``, S3
    and P3 against env steps (all its rows, ``metrics_extended.csv`` where it has one), the bar as a
    dashed line and the budget as a dotted one; returns the figure, saved to ``out``."""
    bars = {
        "S2": MINIMUM_3BLOCKS["S2 reaches"],
        "S3": MINIMUM_3BLOCKS["S3 last 3"],
        "P3": MINIMUM_3BLOCKS["P3 last 3"],
    }
    runs = [
        read_run(run, EXTENDED_ROWS if (run / EXTENDED_ROWS).is_file() else "metrics.csv") for run in run_dirs
    ]
    fig, axes = plt.subplots(1, len(bars), figsize=(4.4 * len(bars), 3.6), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (name, bar) in zip(axes[0], bars.items(), strict=True):
        for index, (label, rows) in enumerate(zip(labels, runs, strict=True)):
            steps, values = column(rows, "env_steps"), column(rows, f"sr_nontrivial/{name}")
            finite = np.isfinite(values)
            ax.plot(
                steps[finite],
                trailing_mean(values[finite]),
                label=label,
                lw=1.2,
                color=colours[index % len(colours)],
            )
        ax.axhline(bar, color="black", ls="--", lw=0.8)
        ax.axvline(budget, color="black", ls=":", lw=0.8)
        ax.set_title(f"sr_nontrivial/{name}, {REACH_WINDOW}-row mean (bar {bar:g})")
        ax.set_xlabel("env steps")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:g}k"))
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return fig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (metrics.csv)")
    parser.add_argument("--up-to", type=float, help="env-step budget (default: the shortest run's last row)")
    parser.add_argument("--label", nargs="+", help="one label per run (default: the directory's name)")
    parser.add_argument("--out", type=Path, help="also write the table here (.md)")
    parser.add_argument(
        "--blocks", type=int, choices=(2, 3), default=2, help="3: the 3-block minimum's table (default: 2)"
    )
    parser.add_argument(
        "--figure", type=Path, help="with --blocks 3: also draw the minimum's curves here (.png)"
    )
    args = parser.parse_args()
    if args.figure and args.blocks != 3:
        raise SystemExit(
            f"error: --figure draws the 3-block minimum's curves; it needs --blocks 3, got {args.blocks}"
        )
    if args.label and len(args.label) != len(args.runs):
        raise SystemExit(f"error: --label needs {len(args.runs)} labels (one per run), got {len(args.label)}")
    everything = [read_run(run) for run in args.runs]
    up_to = args.up_to if args.up_to is not None else min(rows[-1]["env_steps"] for rows in everything)
    runs = [cut(rows, up_to) for rows in everything]
    if args.blocks == 3:
        missing = [
            run.name for run, rows in zip(args.runs, runs, strict=True) if "sr_nontrivial/S3" not in rows[0]
        ]
        if missing:
            raise SystemExit(
                f"error: --blocks 3 needs 3-block runs; no sr_nontrivial/S3 in {', '.join(missing)}"
            )
    labels = args.label or [run.name for run in args.runs]
    lines = (table_3blocks if args.blocks == 3 else table)(labels, runs)
    print("\n".join(lines))
    if args.figure:
        figure_3blocks(labels, args.runs, up_to, args.figure)
        print(f"figure: {args.figure}")
    if args.out:
        command = shlex.join(["python", "benchmarks/lifting_compare.py", *sys.argv[1:]])
        args.out.write_text(f"Command: `{command}`\n\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
