"""``hme train``, ``hme eval``, ``hme presets``, ``hme sweep`` and ``hme report``.

Heavy modules (torch, the trainers) are imported inside the commands, so ``hme --help`` stays fast.
Configuration problems exit with status 2 and a message; failed runs with status 1.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from hme.cli.app import app
from hme.cli.app import fail as _fail

T = TypeVar("T")


def _guarded(action: Callable[[], T]) -> T:
    """Run ``action``, turning the project's expected errors into a message and an exit status."""
    from hme.config.run import ConfigError
    from hme.train.run_dir import CheckpointError, RunDirError

    try:
        return action()
    except (ConfigError, RunDirError) as exc:
        raise _fail(str(exc), 2) from None
    except (CheckpointError, FileNotFoundError, ValueError, TypeError) as exc:
        raise _fail(str(exc), 1) from None


def default_out_dir(preset: str, scale: str, seed: int) -> Path:
    """``runs/<preset>-<scale>-seed<S>-<YYYYmmdd-HHMMSS>``."""
    return Path("runs") / f"{preset}-{scale}-seed{seed}-{time.strftime('%Y%m%d-%H%M%S')}"


@app.command("train")
def train(
    preset: Annotated[
        str | None, typer.Option("--preset", help="Condition to run (see `hme presets`).")
    ] = None,
    scale: Annotated[
        str,
        typer.Option(
            "--scale",
            help="Size: paper (default; a maze epoch takes about 10 s on an idle 2-core CPU), small "
            "(Fetch only: 3 blocks) or tiny (tests and demos).",
        ),
    ] = "paper",
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Run directory (default runs/<preset>-<scale>-seed<S>-<time>)."),
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Run seed (default 0, written into the run).")
    ] = None,
    epochs: Annotated[
        int | None, typer.Option("--epochs", help="Budget in epochs (overrides the preset's).")
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override a config value: key.sub=value (repeatable).")
    ] = None,
    device: Annotated[str | None, typer.Option("--device", help="cpu or cuda.")] = None,
    resume: Annotated[
        Path | None, typer.Option("--resume", help="Continue (or extend to --epochs) the run in DIR.")
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Resume even if the config differs from the stored one.")
    ] = False,
    init_from: Annotated[
        Path | None,
        typer.Option(
            "--init-from",
            help="Start a new run from the networks and normaliser of the run in DIR (same network widths, "
            "any number of blocks: a curriculum step); DIR's env steps count in this run's budget.",
        ),
    ] = None,
    progress: Annotated[
        bool, typer.Option("--progress/--no-progress", help="Show the progress line.")
    ] = True,
    partner: Annotated[
        str | None,
        typer.Option(
            "--partner",
            help="Who answers the agent's queries: simulated (default) or human (a person, through a web "
            "page whose address the run prints; needs the 'human' extra).",
        ),
    ] = None,
    port: Annotated[
        int | None, typer.Option("--port", help="Port of the human partner's page (default 8765).")
    ] = None,
    host: Annotated[
        str | None,
        typer.Option(
            "--host",
            help="Address of the human partner's page (default 127.0.0.1); any other address requires a "
            "token, which the printed URL carries.",
        ),
    ] = None,
) -> None:
    """Train a preset in a new run directory, or resume one."""
    from rich.console import Console

    from hme.config.presets import resolve
    from hme.train.runner import resume_config, run

    console = Console(stderr=True)

    overrides = [*(set_ or []), *_partner_overrides(partner, port, host)]
    if init_from is not None:
        if resume is not None:
            raise typer.BadParameter(
                f"--init-from {init_from} starts a new run; it cannot be combined with --resume {resume}"
            )
        overrides.append(f"init_from={init_from.resolve()}")

    def action() -> Any:
        if resume is not None:
            if out is not None:
                raise typer.BadParameter("--out cannot be combined with --resume (the run directory is DIR)")
            if preset is not None:
                config = resolve(preset, scale, overrides, seed=seed, epochs=epochs, device=device)
            else:
                if seed is not None:
                    raise typer.BadParameter(
                        "--seed cannot change when resuming; it is part of the run's config"
                    )
                config = resume_config(resume, epochs=epochs, overrides=overrides, device=device)
            _check_partner_options(config, port, host)
            return run(config, resume, resume=True, force=force, progress=progress, console=console)
        if preset is None:
            raise typer.BadParameter("give --preset NAME (see `hme presets`) or --resume DIR")
        config = resolve(
            preset, scale, overrides, seed=seed if seed is not None else 0, epochs=epochs, device=device
        )
        _check_partner_options(config, port, host)
        directory = out if out is not None else default_out_dir(preset, scale, config.seed)
        return run(config, directory, progress=progress, console=console)

    result = _guarded(action)
    state = "finished" if result.finished else "stopped"
    typer.echo(f"{state} at epoch {result.epoch}: {result.paths.root}")


def _partner_overrides(partner: str | None, port: int | None, host: str | None) -> list[str]:
    """``--partner``, ``--port`` and ``--host`` as ``--set partner.*`` overrides."""
    from hme.config.partner import PARTNER_KINDS

    if partner is not None and partner not in PARTNER_KINDS:
        raise typer.BadParameter(f"--partner must be one of {', '.join(PARTNER_KINDS)}, got {partner!r}")
    values = {"kind": partner, "port": port, "host": host}
    return [f"partner.{key}={value}" for key, value in values.items() if value is not None]


def _check_partner_options(config: Any, port: int | None, host: str | None) -> None:
    if (port is not None or host is not None) and not config.partner.serves_page:
        raise typer.BadParameter("--port and --host are for a human partner; add --partner human")


def _parse_options(items: list[str]) -> dict[str, Any]:
    options: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise typer.BadParameter(f"--option expects key=value, got {item!r}")
        try:
            options[key] = json.loads(raw)
        except json.JSONDecodeError:
            options[key] = raw
    return options


@app.command("eval")
def evaluate(
    run_dir: Annotated[Path, typer.Argument(help="Run directory.")],
    goals: Annotated[
        str | None, typer.Option("--goals", help="Goal set to evaluate on (trainer-specific, e.g. oracle).")
    ] = None,
    checkpoint: Annotated[str, typer.Option("--checkpoint", help="latest or epoch_<k>.")] = "latest",
    option: Annotated[
        list[str] | None, typer.Option("--option", help="Extra evaluation option key=value for the trainer.")
    ] = None,
    device: Annotated[str | None, typer.Option("--device", help="cpu or cuda (default: the run's).")] = None,
    seed: Annotated[
        int | None,
        typer.Option(
            "--seed",
            min=0,
            help="Draw other evaluation starts and goals from this seed. Default: the run's own draws for "
            "the checkpoint's epoch, so the metrics equal that epoch's metrics.csv row.",
        ),
    ] = None,
) -> None:
    """Evaluate a run's checkpoint; prints the metrics and saves them under DIR/evals/.

    By default the evaluation reproduces the run's metrics.csv row of the checkpoint's epoch (same starts
    and goals, drawn from the run seed and the epoch) and says whether it does; --seed S draws fresh ones.
    """
    from hme.train.runner import evaluate_run, row_differences
    from hme.train.trainer import PROFILE_PREFIX

    options = _parse_options(option or [])
    if goals is not None:
        options["goals"] = goals
    result = _guarded(
        lambda: evaluate_run(run_dir, options or None, checkpoint=checkpoint, device=device, seed=seed)
    )
    epoch = result["epoch"]
    typer.echo(f"{run_dir} {result['checkpoint']} (epoch {epoch}) options {result['options']}")
    for key, value in result["metrics"].items():
        typer.echo(f"  {key:<32} {value:.6g}" if isinstance(value, float) else f"  {key:<32} {value}")
    typer.echo(f"wrote {result['path']}")
    if result["options"]:
        typer.echo(f"not compared with the run's row of epoch {epoch}: the options change the evaluation")
        return
    differences = row_differences(run_dir, epoch, result["metrics"])
    compared = [key for key in result["metrics"] if not key.startswith(PROFILE_PREFIX)]
    timings = "" if len(compared) == len(result["metrics"]) else ", timings not compared"
    if differences is None:
        typer.echo(f"the run's metrics.csv has no row of epoch {epoch} to compare with")
    elif not differences:
        typer.echo(f"equals the run's metrics.csv row of epoch {epoch} ({len(compared)} metrics{timings})")
    else:
        typer.echo(
            f"differs from the run's metrics.csv row of epoch {epoch} in {len(differences)} of "
            f"{len(compared)} metrics{timings} (another machine type, other library versions or changed "
            f"code give other numbers): {'; '.join(differences)}"
        )


@app.command("presets")
def presets() -> None:
    """List every preset (one line each) and preset family (with its pattern)."""
    from hme.config.presets import list_presets, load_preset_modules

    singles, families = list_presets()
    width = max([len(p.name) for p in singles] + [len(f.display) for f in families] + [10])
    for preset in singles:
        typer.echo(f"{preset.name:<{width}}  {preset.kind:<6}  {preset.description}")
    for family in families:
        typer.echo(
            f"{family.display:<{width}}  {family.kind:<6}  {family.description} (e.g. {family.example})"
        )
    for _module_name, reason in sorted(load_preset_modules().items()):
        typer.secho(f"note: {reason}; its presets are not listed", fg=typer.colors.YELLOW, err=True)


def _asks_for_a_person(item: str) -> bool:
    """Whether one ``--set`` item makes the partner a person."""
    from hme.config.partner import HUMAN

    key, _, value = item.partition("=")
    return key.strip() == "partner.kind" and value.strip().strip("\"'") == HUMAN


@app.command("sweep")
def sweep_command(
    presets_: Annotated[
        str, typer.Option("--presets", help="Comma-separated presets, e.g. hme-50,individual.")
    ],
    seeds: Annotated[int, typer.Option("--seeds", help="Number of seeds: runs seeds 0..K-1.")],
    out: Annotated[Path, typer.Option("--out", help="Sweep directory; runs go to DIR/<preset>/seed<k>/.")],
    scale: Annotated[str, typer.Option("--scale", help="paper, small (Fetch only) or tiny.")] = "paper",
    jobs: Annotated[
        int | None,
        typer.Option("--jobs", help="Runs at a time with --backend local (one process each; default 1)."),
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override for every run: key.sub=value (repeatable).")
    ] = None,
    epochs: Annotated[int | None, typer.Option("--epochs", help="Budget in epochs for every run.")] = None,
    device: Annotated[str | None, typer.Option("--device", help="cpu or cuda.")] = None,
    backend: Annotated[
        str,
        typer.Option(
            "--backend", help="local (a process pool on this machine) or ray (one Ray task per run)."
        ),
    ] = "local",
    address: Annotated[
        str | None,
        typer.Option(
            "--address",
            help="Ray cluster to join: HOST:PORT, or auto for the one running here (default: start a "
            "local Ray instance).",
        ),
    ] = None,
    cpus_per_run: Annotated[
        float | None,
        typer.Option(
            "--cpus-per-run", help="CPUs a Ray run asks for (default: the cores its training loop uses)."
        ),
    ] = None,
    gpus_per_run: Annotated[
        float | None,
        typer.Option(
            "--gpus-per-run",
            help="GPUs a Ray run asks for, fractions allowed (default 1 with --device cuda, else 0).",
        ),
    ] = None,
    init_from: Annotated[
        str | None,
        typer.Option(
            "--init-from",
            help="Start seed s of every preset from the run DIR names with {seed} replaced by s (e.g. "
            "sources/seed{seed}; a curriculum step, as hme train --init-from).",
        ),
    ] = None,
) -> None:
    """Run presets x seeds; re-running skips finished runs and resumes interrupted ones.

    --backend ray runs each run as a Ray task (needs the 'ray' extra); every node must see --out at
    the same path (a shared filesystem).
    """
    from hme.experiments.sweep import JobResult, sweep

    names = [name.strip() for name in presets_.split(",") if name.strip()]
    if any(_asks_for_a_person(item) for item in set_ or []):
        raise _fail("hme sweep runs without a person; train one run with `hme train --partner human`", 2)

    def report(result: JobResult) -> None:
        row = result.last_row
        shown = " ".join(
            f"{k}={row[k]:.3g}" for k in ("episodes", "global_sr", "known_goals", "coverage") if k in row
        )
        first_line = result.message.splitlines()[0] if result.message else ""
        typer.echo(
            f"{result.status:<8} {result.job.preset} seed{result.job.seed} {first_line} {shown}".rstrip()
        )

    chosen = _sweep_backend(backend, jobs, address, cpus_per_run, gpus_per_run)
    results = _stoppable(
        lambda: sweep(
            names,
            seeds,
            out,
            scale=scale,
            overrides=set_ or [],
            epochs=epochs,
            device=device,
            backend=chosen,
            on_result=report,
            init_from=init_from,
        )
    )
    failed = [r for r in results if r.status == "failed"]
    for result in failed:
        typer.secho(f"failed: {result.job.out_dir}\n{result.message}", fg=typer.colors.RED, err=True)
    typer.echo(f"{len(results) - len(failed)} of {len(results)} runs done under {out}")
    if failed:
        raise typer.Exit(1)


def _sweep_backend(
    name: str, jobs: int | None, address: str | None, cpus_per_run: float | None, gpus_per_run: float | None
) -> Any:
    """The sweep's backend from the command line; Ray is imported only for ``--backend ray``."""
    from hme.experiments.sweep import LocalProcessBackend

    ray_flags = {"--address": address, "--cpus-per-run": cpus_per_run, "--gpus-per-run": gpus_per_run}
    if name == "local":
        given = [flag for flag, value in ray_flags.items() if value is not None]
        if given:
            raise _fail(f"{', '.join(given)} apply to --backend ray only (the backend is local)", 2)
        return _guarded(lambda: LocalProcessBackend(jobs if jobs is not None else 1))
    if name != "ray":
        raise _fail(f"--backend must be local or ray, got {name!r}", 2)
    if jobs is not None:
        raise _fail(
            f"--jobs {jobs} sizes the local pool; with --backend ray the cluster's resources and "
            "--cpus-per-run / --gpus-per-run decide how many runs run at once",
            2,
        )
    from hme.experiments.sweep_ray import PROGRESS_STATES, RayBackend

    def progress(counts: Any) -> None:
        typer.echo("runs: " + ", ".join(f"{counts[state]} {state}" for state in PROGRESS_STATES), err=True)

    def message(text: str) -> None:
        typer.secho(text, fg=typer.colors.YELLOW, err=True)

    try:
        return _guarded(
            lambda: RayBackend(
                address,
                cpus_per_run=cpus_per_run,
                gpus_per_run=gpus_per_run,
                on_progress=progress,
                on_message=message,
            )
        )
    except ImportError as exc:
        raise _fail(str(exc), 2) from None


def _stoppable(action: Callable[[], T]) -> T:
    """``_guarded(action)``; a sweep the Ray backend stopped on Ctrl-C exits with status 130."""
    from hme.experiments.sweep_ray import SweepInterrupted

    try:
        return _guarded(action)
    except SweepInterrupted:
        typer.secho(
            "interrupted: run the same command again to resume the stopped runs from their last checkpoint",
            fg=typer.colors.YELLOW,
            err=True,
        )
        raise typer.Exit(130) from None


@app.command("report")
def report_command(
    directory: Annotated[Path, typer.Argument(help="Directory holding run directories (e.g. a sweep).")],
    reference: Annotated[
        str | None, typer.Option("--reference", help="Preset the t-tests compare against.")
    ] = None,
    metric: Annotated[
        list[str] | None, typer.Option("--metric", help="Metric to plot and tabulate (repeatable).")
    ] = None,
    x: Annotated[str, typer.Option("--x", help="X axis of the curves (a metrics column).")] = "episodes",
    kind: Annotated[
        str | None,
        typer.Option(
            "--kind",
            help="Report only the runs of this trainer kind (fetch or maze), into DIR/report-<kind>/; "
            "needed when DIR mixes kinds.",
        ),
    ] = None,
) -> None:
    """Write DIR/report/: curves, a final-value table with Welch t-tests, and kind-specific figures."""
    from hme.experiments.report import write_report

    path = _guarded(
        lambda: write_report(directory, reference=reference, metrics=metric or [], x=x, kind=kind)
    )
    typer.echo(f"report written to {path}")
