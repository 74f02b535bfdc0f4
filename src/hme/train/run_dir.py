"""Run directories: the resolved config, the metrics table, checkpoints, status, log and TensorBoard events.

Layout of a run directory::

    config.json            the resolved RunConfig
    metrics.csv            one row per evaluation (epoch 0 = before training)
    discoveries.csv        Fetch: one row per configuration first reached stably (hme.fetch.discoveries)
    proposals.csv          Fetch, runs that ask: a row per configuration first proposed (hme.fetch.proposals)
    status.json            epoch of the latest checkpoint, the budget, finished or not
    log.txt                the run's log
    tensorboard/           TensorBoard events (every metrics column, global_step = epoch)
    checkpoints/latest.pt  everything needed to resume (written every epoch)
    checkpoints/epoch_<k>.pt   every ``checkpoint_every`` epochs, without the trainer's latest-only parts

Every file is written atomically (temporary file in the same directory, fsync, ``os.replace``), so
a crash leaves either the old or the new version, never a torn one. Checkpoints are pickles
(``torch.save``): load only run directories you trust.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import math
import os
import shutil
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hme.config.run import ConfigError, RunConfig, apply_overrides, build_config
from hme.files import atomic_write, atomic_write_text

if TYPE_CHECKING:
    from rich.console import Console

CHECKPOINT_FORMAT = 1
LEADING_COLUMNS: tuple[str, ...] = ("epoch", "episodes", "env_steps", "updates", "wall_s")
_DISK_MARGIN_BYTES = 8 * 2**20


class RunDirError(ValueError):
    """A run directory that cannot be used as asked (exists, is not a run, has no config)."""


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, unreadable or cannot be written."""


@dataclass(frozen=True)
class RunPaths:
    """The paths of one run directory (nothing is created by constructing it)."""

    root: Path

    @property
    def config(self) -> Path:
        return self.root / "config.json"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.csv"

    @property
    def discoveries(self) -> Path:
        return self.root / "discoveries.csv"

    @property
    def proposals(self) -> Path:
        return self.root / "proposals.csv"

    @property
    def status(self) -> Path:
        return self.root / "status.json"

    @property
    def log(self) -> Path:
        return self.root / "log.txt"

    @property
    def tensorboard(self) -> Path:
        return self.root / "tensorboard"

    @property
    def checkpoints(self) -> Path:
        return self.root / "checkpoints"

    @property
    def latest(self) -> Path:
        return self.checkpoints / "latest.pt"

    def periodic(self, epoch: int) -> Path:
        """``checkpoints/epoch_<epoch>.pt``."""
        return self.checkpoints / f"epoch_{epoch}.pt"

    def checkpoint(self, name: str) -> Path:
        """A checkpoint by name: ``latest`` or ``epoch_<k>`` (with or without ``.pt``); another name is a
        :class:`RunDirError` (a usage error) that lists the run's checkpoints."""
        stem = name.removesuffix(".pt")
        if stem != "latest" and not (stem.startswith("epoch_") and stem[6:].isdigit()):
            raise RunDirError(
                f"checkpoint name must be 'latest' or 'epoch_<k>', got {name!r} ({self.checkpoint_list()})"
            )
        return self.checkpoints / f"{stem}.pt"

    def checkpoint_names(self) -> list[str]:
        """The run's checkpoints by name: ``latest`` first, then ``epoch_<k>`` by epoch."""
        return _checkpoint_names(self.checkpoints)

    def checkpoint_list(self) -> str:
        """``this run has latest, epoch_10, epoch_20`` (or ``this run has no checkpoint``)."""
        names = self.checkpoint_names()
        if not names:
            return "this run has no checkpoint"
        shown = ", ".join(names) if len(names) <= 4 else f"{', '.join(names[:3])}, ... {names[-1]}"
        return f"this run has {shown}"


def is_run_dir(path: Path) -> bool:
    """True when ``path`` holds a ``config.json`` and a ``metrics.csv``."""
    paths = RunPaths(Path(path))
    return paths.config.is_file() and paths.metrics.is_file()


# ----------------------------------------------------------------------------------------------
# Atomic writes (hme.files)


def write_json(path: Path, data: Any) -> None:
    """Atomically write ``data`` as indented JSON."""
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def read_json(path: Path) -> Any:
    """Read a JSON file, with an error naming the file when it is missing or malformed."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RunDirError(f"{path} does not exist") from None
    except json.JSONDecodeError as exc:
        raise RunDirError(f"{path} is not valid JSON: {exc}") from None


def read_config_json(root: Path) -> dict[str, Any]:
    """The run's ``config.json`` as plain data (no trainer import needed)."""
    paths = RunPaths(Path(root))
    if not paths.config.is_file():
        raise RunDirError(f"{root} is not a run directory: it has no config.json")
    data = read_json(paths.config)
    if not isinstance(data, dict):
        raise RunDirError(f"{paths.config} does not hold a config object")
    return data


def read_status(root: Path) -> dict[str, Any] | None:
    """The run's ``status.json`` (epoch of the latest checkpoint, epochs, finished), or None if absent."""
    path = RunPaths(Path(root)).status
    return read_json(path) if path.is_file() else None


# ----------------------------------------------------------------------------------------------
# Metrics


def format_value(value: Any) -> str:
    """A metrics cell: ints as ints, floats with ``repr`` (exact round trip), NaN as ``nan``, text as is."""
    if value is None:
        return ""
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, int):
        return str(value)
    value = float(value)
    if math.isnan(value):
        return "nan"
    return repr(value)


class MetricsFile:
    """``metrics.csv``: one row per evaluation; each append is fsynced; columns can grow.

    A row with a column the file does not have yet rewrites the file atomically with the union of
    the columns (older rows get empty cells). Column order: :data:`LEADING_COLUMNS`, then first seen.
    Any table with an ``epoch`` column (``discoveries.csv``) uses it too, so that :meth:`truncate_after`
    drops its rows written after a checkpoint; ``columns`` are the header of a file not written yet.
    """

    def __init__(self, path: Path, columns: Sequence[str] = ()) -> None:
        self.path = Path(path)
        self.columns: list[str] = list(columns)
        if self.path.is_file():
            with self.path.open(newline="", encoding="utf-8") as handle:
                header = next(csv.reader(handle), None)
            self.columns = list(header or [])

    def append(self, row: Mapping[str, Any]) -> None:
        """Append one row (flushed and fsynced before returning)."""
        self.extend([row])

    def extend(self, rows: Sequence[Mapping[str, Any]]) -> None:
        """Append rows (one fsync for all); a file not written yet gets its header even with no rows."""
        new = list(dict.fromkeys(key for row in rows for key in row if key not in self.columns))
        if new or not self.path.is_file():
            self._rewrite(self.read_raw(), extra_columns=new, last=rows)
            return
        if not rows:
            return
        with self.path.open("a", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            for row in rows:
                writer.writerow([format_value(row.get(column)) for column in self.columns])
            handle.flush()
            os.fsync(handle.fileno())

    def truncate_after(self, epoch: int) -> int:
        """Drop rows whose epoch is greater than ``epoch``; returns how many were dropped."""
        rows = self.read_raw()
        kept = [row for row in rows if int(row["epoch"]) <= epoch]
        if len(kept) != len(rows):
            self._rewrite(kept, extra_columns=[])
        return len(rows) - len(kept)

    def read_raw(self) -> list[dict[str, str]]:
        """The rows as strings, exactly as stored."""
        if not self.path.is_file():
            return []
        with self.path.open(newline="", encoding="utf-8") as handle:
            return list(csv.DictReader(handle))

    def _rewrite(
        self,
        rows: list[dict[str, str]],
        extra_columns: list[str],
        last: Sequence[Mapping[str, Any]] = (),
    ) -> None:
        columns = list(self.columns) + list(extra_columns)
        leading = [c for c in LEADING_COLUMNS if c in columns]
        columns = leading + [c for c in columns if c not in leading]
        buffer = io.StringIO()
        writer = csv.writer(buffer)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([row.get(column) or "" for column in columns])
        for last_row in last:
            writer.writerow([format_value(last_row.get(column)) for column in columns])
        atomic_write_text(self.path, buffer.getvalue())
        self.columns = columns


def read_metrics(path: Path) -> list[dict[str, float]]:
    """``metrics.csv`` (or a run directory) as rows of floats; empty cells are NaN."""
    path = Path(path)
    if path.is_dir():
        path = RunPaths(path).metrics
    if not path.is_file():
        raise RunDirError(f"{path} does not exist")
    return [
        {key: float(value) if value not in ("", None) else math.nan for key, value in row.items()}
        for row in MetricsFile(path).read_raw()
    ]


# ----------------------------------------------------------------------------------------------
# Checkpoints


def estimate_nbytes(value: Any) -> int:
    """Rough serialised size of a state: array and tensor bytes plus a little per Python object."""
    nbytes = getattr(value, "nbytes", None)
    if isinstance(nbytes, int):
        return nbytes
    if hasattr(value, "element_size") and hasattr(value, "numel"):
        return int(value.element_size() * value.numel())
    if isinstance(value, bytes | bytearray | str):
        return len(value)
    if isinstance(value, Mapping):
        return sum(estimate_nbytes(k) + estimate_nbytes(v) for k, v in value.items())
    if isinstance(value, list | tuple | set | frozenset):
        return sum(estimate_nbytes(v) for v in value) + 8 * len(value)
    return 16


def check_free_disk(directory: Path, needed: int) -> None:
    """Raise :class:`CheckpointError` when ``directory``'s file system has less than ``needed`` bytes free."""
    free = shutil.disk_usage(directory).free
    if free < needed + _DISK_MARGIN_BYTES:
        raise CheckpointError(
            f"not enough free disk space in {directory} to write a checkpoint: need about "
            f"{(needed + _DISK_MARGIN_BYTES) / 2**20:.1f} MiB, {free / 2**20:.1f} MiB free; free some space "
            "(or set checkpoint_every=0 to keep only latest.pt) and resume with `hme train --resume`"
        )


def save_checkpoint(path: Path, checkpoint: Mapping[str, Any]) -> None:
    """Atomically ``torch.save`` ``checkpoint`` to ``path`` after checking the free disk space."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    check_free_disk(path.parent, estimate_nbytes(checkpoint))
    try:
        atomic_write(path, lambda handle: torch.save(dict(checkpoint), handle))
    except OSError as exc:
        raise CheckpointError(f"could not write checkpoint {path}: {exc}") from exc


def build_checkpoint(
    *,
    epoch: int,
    config: Mapping[str, Any],
    runner: Mapping[str, Any],
    trainer: Mapping[str, Any],
    drop: frozenset[str] = frozenset(),
) -> dict[str, Any]:
    """The checkpoint dict; ``drop`` removes the trainer's latest-only parts (for periodic checkpoints)."""
    return {
        "format": CHECKPOINT_FORMAT,
        "epoch": epoch,
        "config": dict(config),
        "runner": dict(runner),
        "trainer": {key: value for key, value in trainer.items() if key not in drop},
    }


def _checkpoint_names(directory: Path) -> list[str]:
    """The checkpoints in ``directory`` by name: ``latest`` first, then ``epoch_<k>`` by epoch."""
    found = {path.stem for path in directory.glob("*.pt")} if directory.is_dir() else set()
    periodic = [stem for stem in found if stem.startswith("epoch_") and stem[6:].isdigit()]
    periodic.sort(key=lambda stem: int(stem[6:]))
    return (["latest"] if "latest" in found else []) + periodic


def _other_checkpoints_hint(path: Path) -> str:
    """What to do instead of loading the unreadable ``path``, given the checkpoints beside it."""
    others = [name for name in _checkpoint_names(path.parent) if name != path.stem]
    fallback = "latest" if "latest" in others else (others[-1] if others else None)
    if path.stem == "latest":
        if fallback is None:
            return "the run keeps no other checkpoint: restart it in a new directory"
        advice = "the run cannot resume from it (restart it in a new directory); "
    else:
        advice = ""
    if fallback is None:
        return f"{advice}the run has no other checkpoint"
    count = f"newest of {len(others)} others" if len(others) > 1 else "the only other one"
    return f"{advice}hme eval/render can use --checkpoint {fallback} ({count})"


def _load_problem(exc: BaseException) -> str:
    """What is wrong with a file ``torch.load`` refused, in a few words (the full text goes to the log)."""
    text = str(exc)
    if isinstance(exc, PermissionError):
        return "permission denied"
    if isinstance(exc, EOFError | OSError) or "zip archive" in text or "central directory" in text:
        return "truncated or damaged"
    if type(exc).__name__ == "UnpicklingError":
        return "not a torch checkpoint"
    return f"torch.load raised {type(exc).__name__}"


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save_checkpoint` (tensors on the CPU).

    A missing, truncated or foreign file raises :class:`CheckpointError` naming the file.
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch and pickle raise many types for a truncated or foreign file
        problem = f"checkpoint {path} is corrupt or unreadable ({_load_problem(exc)})"
        # torch's own text stays in __cause__ (hme eval writes it to log.txt)
        raise CheckpointError(f"{problem}; {_other_checkpoints_hint(path)}") from exc
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not an hme checkpoint of format {CHECKPOINT_FORMAT}")
    missing = [key for key in ("epoch", "config", "runner", "trainer") if key not in data]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks {', '.join(missing)}")
    return data


# ----------------------------------------------------------------------------------------------
# Logging

_LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


@contextlib.contextmanager
def run_logging(paths: RunPaths, console: Console | None = None) -> Iterator[logging.Logger]:
    """Send the ``hme`` loggers to ``log.txt`` (appending) and, when ``console`` is given, to it via rich."""
    logger = logging.getLogger("hme")
    handlers: list[logging.Handler] = []
    file_handler = logging.FileHandler(paths.log, mode="a", encoding="utf-8")
    file_handler.setFormatter(logging.Formatter(_LOG_FORMAT))
    handlers.append(file_handler)
    if console is not None:
        from rich.logging import RichHandler

        handlers.append(RichHandler(console=console, show_path=False, markup=False))
    previous_level = logger.level
    logger.setLevel(logging.INFO)
    for handler in handlers:
        logger.addHandler(handler)
    try:
        yield logger.getChild("run")
    finally:
        for handler in handlers:
            logger.removeHandler(handler)
            handler.close()
        logger.setLevel(previous_level)


def resume_config(
    run_dir: Path, *, epochs: int | None = None, overrides: Sequence[str] = (), device: str | None = None
) -> RunConfig:
    """The stored config of ``run_dir`` with a new budget, device or ``--set`` overrides applied."""
    data = read_config_json(run_dir)
    if epochs is not None:
        data["epochs"] = epochs
    if device is not None:
        data["device"] = device
    kind = data.get("kind")
    if overrides:
        if not isinstance(kind, str):
            raise ConfigError(f"{run_dir}/config.json has no valid 'kind'")
        data = apply_overrides(data, overrides, kind)
    return build_config(data)
