"""Learning curves of recorded Fetch runs against env steps: one figure, one Markdown summary.

    python benchmarks/learning_curves.py RUN_DIR [RUN_DIR ...] --out results/fetch_learning/curve.png \
        [--columns sr_nontrivial/C1 sr_nontrivial/S2] [--label NAME ...]

Each run directory holds the ``metrics.csv`` and ``config.json`` that ``hme train`` writes. The figure has
one panel per column, runs as lines, env steps on the x-axis; the summary (printed, and written beside the
figure as ``.md``) gives, per run and column, the last row, the mean of the last 3 rows ("reaches X" in the
recorded studies means this mean is >= X) and the first env step at which that 3-row mean reached 0.5 and
0.8.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.ticker import FuncFormatter

from hme.fetch.event_times import REACH_WINDOW, first_reach

DEFAULT_COLUMNS = ("sr_nontrivial/C1", "sr_nontrivial/S2", "global_sr")
THRESHOLDS = (0.5, 0.8)


def read_run(run_dir: Path, name: str = "metrics.csv") -> list[dict[str, float]]:
    """The rows of ``run_dir/name`` (by default the run's ``metrics.csv``) as floats (empty cells: NaN)."""
    path = run_dir / name
    if not path.is_file():
        raise SystemExit(f"error: {path} does not exist; pass run directories written by `hme train`")
    with path.open(newline="") as handle:
        return [
            {key: float(value) if value not in ("", None) else math.nan for key, value in row.items()}
            for row in csv.DictReader(handle)
        ]


def summarise(label: str, rows: list[dict[str, float]], columns: list[str]) -> list[str]:
    """Markdown rows: last value, 3-row mean, first env step where the 3-row mean reached each threshold."""
    lines = []
    steps = np.array([row["env_steps"] for row in rows])
    for column in columns:
        values = np.array([row.get(column, math.nan) for row in rows])
        finite = np.isfinite(values)
        if not finite.any():
            lines.append(f"| {label} | {column} | no data | | " + " | ".join("" for _ in THRESHOLDS) + " |")
            continue
        first = []
        for threshold in THRESHOLDS:
            hit = first_reach(steps, values, threshold)
            first.append("not reached" if hit is None else f"{hit:,}")
        last = values[finite][-REACH_WINDOW:]
        lines.append(
            f"| {label} | {column} | {last[-1]:.3f} at {int(steps[finite][-1]):,} | {last.mean():.3f} | "
            + " | ".join(first)
            + " |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (metrics.csv, config.json)")
    parser.add_argument("--out", type=Path, required=True, help="figure path (.png); the .md goes beside it")
    parser.add_argument("--columns", nargs="+", default=list(DEFAULT_COLUMNS), help="metrics.csv columns")
    parser.add_argument("--label", nargs="+", help="one label per run (default: preset, scale and seed)")
    args = parser.parse_args()
    if args.label and len(args.label) != len(args.runs):
        raise SystemExit(f"error: --label needs {len(args.runs)} labels (one per run), got {len(args.label)}")
    labels = args.label or []
    if not labels:
        for run in args.runs:
            config = json.loads((run / "config.json").read_text()) if (run / "config.json").is_file() else {}
            labels.append(f"{config.get('preset', run.name)} s{config.get('seed', '?')}")
    runs = [read_run(run) for run in args.runs]

    fig, axes = plt.subplots(1, len(args.columns), figsize=(4.2 * len(args.columns), 3.4), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, column in zip(axes[0], args.columns, strict=True):
        rates = True  # a column whose every value lies in [0, 1] is drawn on the 0..1 scale of the others
        for index, (label, rows) in enumerate(zip(labels, runs, strict=True)):
            pairs = [(r["env_steps"], r[column]) for r in rows if not math.isnan(r.get(column, math.nan))]
            if pairs:
                steps, values = zip(*pairs, strict=True)
                rates = rates and min(values) >= 0.0 and max(values) <= 1.0
                ax.plot(steps, values, label=label, lw=1.2, color=colours[index % len(colours)])
        ax.set_title(column)
        ax.set_xlabel("env steps")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:g}k"))
        if rates:
            ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)

    header = "| run | column | last row | mean of last 3 | " + " | ".join(f"first >= {t}" for t in THRESHOLDS)
    lines = [header + " |", "|" + "---|" * (4 + len(THRESHOLDS))]
    for label, rows in zip(labels, runs, strict=True):
        lines.extend(summarise(label, rows, args.columns))
    text = "\n".join(lines) + "\n"
    args.out.with_suffix(".md").write_text(text)
    print(text)
    print(f"figure: {args.out}")


if __name__ == "__main__":
    main()
