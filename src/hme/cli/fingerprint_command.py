"""``hme fingerprint``: this machine's fingerprint (:mod:`hme.fingerprint`), and whether it is the one that
produced a set of recorded rows."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from hme.cli.app import app, fail


@app.command("fingerprint")
def fingerprint(
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the fingerprint, its parts and the machine as JSON.")
    ] = False,
    compare: Annotated[
        Path | None,
        typer.Option(
            help="A recorded fingerprint file (e.g. benchmarks/results/machine_fingerprint.json): "
            "say whether this machine has the same one; exit status 1 if not."
        ),
    ] = None,
) -> None:
    """Hash the bits of a fixed SAC update, physics rollout and numpy computation: machines with the same
    fingerprint give the same rows for the same seed; elsewhere only statistics over seeds carry over."""
    from hme.fingerprint import describe

    recorded = None
    if compare is not None:
        try:
            recorded = json.loads(compare.read_text())["fingerprint"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise fail(f"cannot read a fingerprint from {compare}: {exc}", 2) from None
    info = describe()
    if as_json:
        typer.echo(json.dumps(info, indent=1))
    else:
        typer.echo(f"fingerprint  {info['fingerprint']}  (version {info['version']})")
        for name, digest in info["parts"].items():
            typer.echo(f"  {name:<8}   {digest}")
        typer.echo(f"cpu          {info['cpu']} ({info['machine']}, {info['cpus']} CPUs)")
        typer.echo("extensions   " + (" ".join(info["vector_extensions"]) or "unknown"))
        typer.echo(f"torch        {info['torch_cpu_capability']} kernels")
        typer.echo("versions     " + ", ".join(f"{k} {v}" for k, v in info["versions"].items()))
    if recorded is not None:
        same = recorded == info["fingerprint"]
        verdict = (
            "the same machine type" if same else "another machine type: rows differ, statistics carry over"
        )
        typer.echo(f"{compare}: {recorded}: {verdict}", err=as_json)
        if not same:
            raise typer.Exit(1)
