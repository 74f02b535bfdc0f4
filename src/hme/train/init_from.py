"""Starting a run from another run's learned state (``hme train --init-from DIR``): a curriculum step.

A block-count curriculum (ReNN, Li et al. 2020; SIR, Li et al. 2021) trains on few blocks first and then
goes on with more. The GNN's weights do not depend on the number of blocks (every block and every pair
shares them), so a 2-block run's networks can drive a 3-block world if both runs have the same widths.
This module checks the source before anything is written and hands the source's trainer state to the
new run's trainer, whose ``init_from`` method maps it
(:meth:`hme.fetch.trainer.FetchTrainer.init_from`).

Only a new run is initialised: its own epochs, RNGs, replay and goal memory start afresh, and
``init_from`` stays in its ``config.json``, so a resumed run continues from its own checkpoints.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hme.config.run import ConfigError, RunConfig
from hme.train.run_dir import CheckpointError, RunPaths, load_checkpoint, resume_config


@dataclass(frozen=True)
class InitSource:
    """The run a new run starts from: its config and its latest checkpoint's trainer state."""

    root: Path
    config: RunConfig
    trainer_state: dict[str, Any]
    epoch: int


def load_init_source(config: RunConfig) -> InitSource | None:
    """The source named by ``config.init_from`` (None when it names none), after every check: a run
    directory with a readable latest checkpoint, of a kind whose trainer can start from it, compatible
    with ``config`` as that trainer says (:class:`ConfigError` otherwise, naming both values)."""
    if config.init_from is None:
        return None
    from hme.train.trainer import get_trainer

    paths = RunPaths(Path(config.init_from))
    if not paths.config.is_file():
        raise ConfigError(f"--init-from {paths.root}: not a run directory (no config.json)")
    source = resume_config(paths.root)
    if source.kind != config.kind:
        raise ConfigError(
            f"--init-from {paths.root}: the source is a {source.kind!r} run, this run is {config.kind!r}"
        )
    check = getattr(get_trainer(config.kind).factory, "check_init_source", None)
    if check is None:
        raise ConfigError(f"trainers of kind {config.kind!r} cannot start from another run (--init-from)")
    try:
        check(source, config)
    except ValueError as err:
        raise ConfigError(f"--init-from {paths.root}: {err}") from None
    if not paths.latest.is_file():
        raise ConfigError(f"--init-from {paths.root}: the run has no checkpoint ({paths.latest} is missing)")
    try:
        checkpoint = load_checkpoint(paths.latest)
    except CheckpointError as err:
        raise ConfigError(f"--init-from {paths.root}: {err}") from None
    return InitSource(paths.root, source, checkpoint["trainer"], int(checkpoint["epoch"]))


__all__ = ["InitSource", "load_init_source"]
