"""``hme choose-beta``: the social sensitivity beta that gives a wanted share of social episodes, from the
learning progress a run measured without asking (``--set trainer.queries.mode=observe``)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated

import typer

from hme.cli.app import app, fail

PAPER_SHARE = 0.07
"""The paper's share of social episodes with beta = 50 on Fetch (Table 2: about 7 %)."""


def measured_progress(run: Path, up_to_epoch: int | None = None) -> tuple[list[int], list[float]]:
    """``(episodes, lp/mean_abs)`` of each new LP estimate in ``run``'s metrics (rows where
    ``lp/estimates`` went up), from rows up to epoch ``up_to_epoch`` (all rows if None). Raises ValueError
    naming what is missing."""
    from hme.train.run_dir import RunDirError, RunPaths, read_metrics

    paths = RunPaths(run)
    if not paths.metrics.is_file():
        raise ValueError(f"{run}: no metrics.csv (not a run directory?)")
    try:
        rows = read_metrics(paths.metrics)
    except RunDirError as err:
        raise ValueError(f"{run}: {err}") from None
    if not rows or "lp/estimates" not in rows[-1]:
        raise ValueError(
            f"{run}: no `lp/estimates` column; measure the learning progress in a run with "
            "--set trainer.queries.mode=observe"
        )
    if up_to_epoch is not None:
        rows = [row for row in rows if row["epoch"] <= up_to_epoch]
    episodes, progress, seen = [], [], 0.0
    for row in rows:
        count = row.get("lp/estimates", math.nan)
        if isinstance(count, float) and count > seen:
            seen = count
            episodes.append(int(row["episodes"]))
            progress.append(float(row["lp/mean_abs"]))
    return episodes, progress


@app.command("choose-beta")
def choose_beta(
    runs: Annotated[
        list[Path],
        typer.Argument(help="Runs trained with --set trainer.queries.mode=observe (estimates pooled)."),
    ],
    share: Annotated[
        float, typer.Option(help="Wanted share of social episodes (default: the paper's 7 % at beta = 50).")
    ] = PAPER_SHARE,
    up_to_epoch: Annotated[
        int | None,
        typer.Option(help="Use only rows up to this epoch (fix beta from the first epochs)."),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Choose beta so that P = exp(-beta * mean|LP|), averaged over the LP estimates the runs measured, gives
    SHARE social episodes: the rule that fixes an HME study's beta before its runs (docs/hme_protocol.md)."""
    import numpy as np

    from hme.agent.learning_progress import beta_for_share, expected_share

    if up_to_epoch is not None and up_to_epoch < 0:
        raise fail(f"--up-to-epoch must be >= 0, got {up_to_epoch}", 2)
    try:
        measured = [(run, *measured_progress(run, up_to_epoch)) for run in runs]
        progress = [p for _, _, values in measured for p in values]
        beta = beta_for_share(np.array(progress), share)
    except ValueError as err:
        raise fail(str(err), 2) from None
    at_paper_beta = expected_share(np.array(progress), 50.0)
    if as_json:
        typer.echo(
            json.dumps(
                {
                    "runs": [str(run) for run in runs],
                    "share": share,
                    "beta": beta,
                    "up_to_epoch": up_to_epoch,
                    "estimates": [
                        {"run": str(run), "episodes": e, "lp_mean_abs": p}
                        for run, episodes, values in measured
                        for e, p in zip(episodes, values, strict=True)
                    ],
                    "share_at_beta_50": at_paper_beta,
                },
                indent=1,
            )
        )
        return
    for run, episodes, values in measured:
        typer.echo(f"{len(values)} LP estimates in {run}:")
        typer.echo("  episodes   mean|LP|    P at beta")
        for e, p in zip(episodes, values, strict=True):
            typer.echo(f"  {e:>8}   {p:>8.5f}   {math.exp(-beta * p):>8.3f}")
    typer.echo(f"beta = {beta:.4g} gives {share:.1%} social episodes over these windows")
    typer.echo(f"(beta = 50 would give {at_paper_beta:.1%}; before the first estimate P = 0 at any beta)")
