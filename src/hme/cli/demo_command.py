"""``hme demo``: the Four Rooms comparison of the paper's maze proof of concept.

Two runs side by side, one process each: ``maze-four-rooms-p10`` (the agent asks the social partner in
10 % of its chain-cycles) and ``maze-four-rooms-p0`` (never), each :data:`DEMO_EPOCHS` paper-size epochs
(4 000 mini-episodes) of the preset's 12; :data:`MEASURED` is how long that takes. It prints coverage and
global SR per epoch as the runs go, then writes the report (Figure 7, the per-cell SR heat maps and
coverage curves of Figure 8) into the output directory and prints where. The report marks the runs'
scale ``paper, shortened``: paper-size epochs, a shorter budget.
"""

from __future__ import annotations

import time
from datetime import datetime
from pathlib import Path
from typing import Annotated

import typer

from hme.cli.app import app

DEMO_EPOCHS = 6
MEASURED = "about 80 s on an idle 2-core machine"
"""The demo's wall time at the default 6 epochs, measured from a clean clone (README)."""

DEMO_PRESETS: tuple[tuple[str, str], ...] = (
    ("maze-four-rooms-p10", "p = 10 %"),
    ("maze-four-rooms-p0", "p = 0"),
)


def _run_condition(preset: str, seed: int, epochs: int, out: str) -> str:
    """One run of the demo (in a worker process); returns its directory."""
    from hme.config.presets import resolve
    from hme.train.runner import run

    run(resolve(preset, "paper", seed=seed, epochs=epochs), Path(out), progress=False)
    return out


def _new_rows(path: Path, seen: int) -> list[dict[str, float]]:
    from hme.train.run_dir import read_metrics

    if not path.is_file():
        return []
    try:
        rows = read_metrics(path)
    except (OSError, ValueError):
        return []
    return rows[seen:]


@app.command("demo")
def demo(
    epochs: Annotated[
        int,
        typer.Option(
            min=1, help=f"Epochs of 4 000 mini-episodes per run (the default {DEMO_EPOCHS}: {MEASURED})."
        ),
    ] = DEMO_EPOCHS,
    seed: Annotated[int, typer.Option(min=0, help="Seed of both runs.")] = 0,
    out: Annotated[
        Path | None, typer.Option(help="Output directory (default runs/demo-<timestamp>).")
    ] = None,
) -> None:
    """Four Rooms: p = 10 % vs p = 0 side by side; prints coverage and SR per epoch, writes heat maps."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from hme.experiments.report import write_report

    root = out or Path("runs") / f"demo-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    if root.exists() and any(root.iterdir()):
        raise typer.BadParameter(
            f"{root} already exists and is not empty; choose another --out", param_hint="--out"
        )
    root.mkdir(parents=True, exist_ok=True)
    typer.echo(
        f"Four Rooms, {epochs} paper-size epochs of 4 000 mini-episodes, seed {seed}: "
        + " vs ".join(label for _, label in DEMO_PRESETS)
        + (f" ({MEASURED})" if epochs == DEMO_EPOCHS else "")
    )
    start = time.perf_counter()
    seen = dict.fromkeys([preset for preset, _ in DEMO_PRESETS], 0)
    with ProcessPoolExecutor(len(DEMO_PRESETS), mp_context=get_context("spawn")) as pool:
        futures = [
            pool.submit(_run_condition, preset, seed, epochs, str(root / preset))
            for preset, _ in DEMO_PRESETS
        ]
        while True:
            done = all(f.done() for f in futures)
            for preset, label in DEMO_PRESETS:
                for row in _new_rows(root / preset / "metrics.csv", seen[preset]):
                    seen[preset] += 1
                    coverage, sr = row.get("coverage", float("nan")), row.get("global_sr", float("nan"))
                    typer.echo(
                        f"  [{label:>8}] epoch {int(row['epoch']):>2}: coverage {coverage:.3f}"
                        f"  global SR {sr:.3f}  ({row['wall_s']:.0f} s)"
                    )
            if done:
                break
            time.sleep(1.0)
        for future in futures:
            future.result()
    report = write_report(root, reference=DEMO_PRESETS[-1][0])
    typer.echo(f"done in {time.perf_counter() - start:.0f} s. Heat maps and curves: {report.parent}")
    for png in sorted(report.parent.glob("fig*.png")):
        typer.echo(f"  {png}")
    typer.echo(f"Output directory: {root}")
