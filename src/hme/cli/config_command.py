"""``hme config``: the resolved config of a preset, exactly as ``hme train`` would write ``config.json``,
and with ``--keys`` every key ``--set`` accepts, with its type, default and help; nothing runs."""

from __future__ import annotations

import json
from typing import Annotated, Any

import typer

from hme.cli.app import app, fail

#: How each key fixed by the preset is chosen instead of ``--set``.
_CHOSEN_BY = {"preset": "--preset", "scale": "--scale", "kind": "the preset"}


@app.command("config")
def config_command(
    preset: Annotated[str, typer.Argument(help="Condition (see `hme presets`).")],
    scale: Annotated[str, typer.Option("--scale", help="paper (default), small (Fetch) or tiny.")] = "paper",
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override a config value: key.sub=value (repeatable).")
    ] = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Run seed (default 0).")] = None,
    epochs: Annotated[int | None, typer.Option("--epochs", help="Budget in epochs.")] = None,
    device: Annotated[str | None, typer.Option("--device", help="cpu or cuda.")] = None,
    keys: Annotated[
        bool,
        typer.Option(
            "--keys", help="List every key --set accepts, with its value here, type, default and help."
        ),
    ] = False,
) -> None:
    """Print the config `hme train --preset PRESET` would run with these options (its config.json, as JSON),
    or with --keys every valid key; fails like `hme train` on a bad preset, scale or --set, exit status 2."""
    from hme.config.presets import resolve
    from hme.config.run import ConfigError, config_keys, flatten, to_json_dict

    try:
        config = resolve(
            preset, scale, set_ or [], seed=0 if seed is None else seed, epochs=epochs, device=device
        )
    except (ConfigError, ValueError, TypeError) as exc:
        raise fail(str(exc), 2) from None
    data = to_json_dict(config)
    if not keys:
        typer.echo(json.dumps(data, indent=2, sort_keys=False))
        return
    values = flatten(data)
    listed = config_keys(config.kind)
    typer.echo(
        f"# {len(listed)} keys of preset {config.preset} (kind {config.kind}, scale {config.scale}): "
        "KEY = value here [type; default]; change one with --set KEY=VALUE"
    )
    for key in listed:
        default = "no default" if key.required else f"default {_json(key.default)}"
        chosen = f"; chosen with {_CHOSEN_BY[key.key]}" if key.key in _CHOSEN_BY else ""
        typer.echo(f"{key.key} = {_json(values.get(key.key))}  [{key.type}; {default}{chosen}]")
        if key.help:
            typer.echo(f"    {key.help}")


def _json(value: Any) -> str:
    return json.dumps(value)
