"""``hme eval-goals`` and ``hme goal-space info|export``: evaluation classes and the partner's goal spaces.

Bad values (an unknown space, a block count outside 2..5) exit with status 2 and a message.
"""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from hme.cli.app import app

if TYPE_CHECKING:
    from hme.goals.spaces import GoalSpace

goal_space_app = typer.Typer(
    help="Inspect and export the social partner's goal spaces (oracle, oracle-wl, minimal).",
    no_args_is_help=True,
)
app.add_typer(goal_space_app, name="goal-space")

NBlocks = Annotated[int, typer.Option("--n-blocks", help="Number of blocks (2..5).")]
AsJson = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]
SpaceName = Annotated[str, typer.Argument(help="Goal space: oracle, oracle-wl or minimal.")]


class ExportFormat(StrEnum):
    graphml = "graphml"
    json = "json"


def _bad(message: str) -> typer.Exit:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    return typer.Exit(2)


def _print_table(rows: list[tuple[str, object]]) -> None:
    width = max(len(label) for label, _ in rows)
    for label, value in rows:
        typer.echo(f"{label:<{width}}  {value}")


@app.command("eval-goals")
def eval_goals(n_blocks: NBlocks = 5, as_json: AsJson = False) -> None:
    """Count the configurations of each evaluation class (paper Table 1; C3 is not in the global score)."""
    from hme.goals.evaluation import class_counts

    try:
        counts = class_counts(n_blocks)
    except ValueError as exc:
        raise _bad(str(exc)) from None
    if as_json:
        typer.echo(json.dumps(counts))
        return
    _print_table([*counts.items(), ("total", sum(counts.values()))])


def _load(name: str, n_blocks: int) -> GoalSpace:  # GoalSpace is imported lazily
    from hme.goals.spaces import load_goal_space

    try:
        return load_goal_space(name, n_blocks)
    except ValueError as exc:
        raise _bad(str(exc)) from None


@goal_space_app.command("info")
def goal_space_info(name: SpaceName, n_blocks: NBlocks = 5, as_json: AsJson = False) -> None:
    """Nodes, edges, directedness and evaluation-class coverage of a goal space."""
    from hme.goals.evaluation import count_by_class

    space = _load(name, n_blocks)
    info = {**space.summary(), "class_counts": count_by_class(space.vectors())}
    if as_json:
        typer.echo(json.dumps(info))
        return
    _print_table([(key, value) for key, value in info.items() if key != "class_counts"])
    typer.echo("evaluation configurations contained:")
    _print_table([(f"  {label}", count) for label, count in info["class_counts"].items()])


@goal_space_app.command("export")
def goal_space_export(
    name: SpaceName,
    out: Annotated[Path, typer.Option("--out", help="File to write.")],
    n_blocks: NBlocks = 5,
    file_format: Annotated[
        ExportFormat, typer.Option("--format", help="graphml or json (nodes labelled by their ±1 vector).")
    ] = ExportFormat.json,
) -> None:
    """Write a goal space as GraphML or JSON."""
    space = _load(name, n_blocks)
    if file_format is ExportFormat.graphml:
        space.write_graphml(out)
    else:
        space.write_json(out)
    typer.echo(f"wrote {space.name} ({space.n_nodes} nodes, {space.n_edges} edges) to {out}")
