"""What the per-configuration logs of a Fetch run share (``discoveries.csv``, ``proposals.csv``): rows about
configurations kept during an epoch and appended at its end (so ``hme train --resume`` can drop the rows of
epochs after a checkpoint), their classes, and reading them back."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hme.goals.evaluation import CLASS_NAMES, classify_codes
from hme.partners.simulated import OTHER_CLASS
from hme.train.run_dir import MetricsFile, RunDirError


def class_labels(codes: np.ndarray, n_blocks: int) -> list[str]:
    """The class name of each packed configuration code, ``other`` for none."""
    ids = classify_codes(np.asarray(codes, dtype=np.int64), n_blocks).tolist()
    return [CLASS_NAMES[i] if i >= 0 else OTHER_CLASS for i in ids]


class EpochLog:
    """Rows about configurations kept during an epoch and appended to a run's CSV file at its end.

    Args:
        path: the file, or None to keep nothing (a trainer built without a run directory).
        n_blocks: blocks of the configurations (for their classes).
    """

    columns: tuple[str, ...] = ()
    """The file's header (``epoch`` first)."""

    def __init__(self, path: Path | None, n_blocks: int) -> None:
        self.path = None if path is None else Path(path)
        self.n_blocks = n_blocks
        self.pending: list[dict[str, Any]] = []

    def _write(self, epoch: int) -> int:
        """Append the kept rows under ``epoch`` (the header alone when the file is new and there are none);
        returns how many were written."""
        rows, self.pending = [{"epoch": epoch, **row} for row in self.pending], []
        if self.path is not None:
            MetricsFile(self.path, self.columns).extend([{c: row[c] for c in self.columns} for row in rows])
        return len(rows)


def read_log_rows(
    path: Path, file_name: str, columns: tuple[str, ...], optional: dict[str, str] | None = None
) -> list[dict[str, str]]:
    """The rows of a per-configuration log (``discoveries.csv``, ``proposals.csv``; ``path`` the file or the
    run directory holding ``file_name``) as text, the ``optional`` columns an older file lacks filled with
    their defaults; RunDirError when the file or a required column is missing."""
    path = Path(path)
    if path.is_dir():
        path = path / file_name
    if not path.is_file():
        raise RunDirError(f"{path} does not exist")
    table = MetricsFile(path)
    optional = optional or {}
    missing = [c for c in columns if c not in table.columns and c not in optional]
    if missing:
        raise RunDirError(f"{path} lacks the column(s) {', '.join(missing)}")
    return [
        {**optional, **{k: v for k, v in row.items() if v or k not in optional}} for row in table.read_raw()
    ]


def logged_configuration(row: dict[str, str]) -> tuple[int, int, int, int, str]:
    """The columns every per-configuration log starts with: epoch, episode, env step, code and class."""
    return (
        int(row["epoch"]),
        int(row["episode"]),
        int(row["env_step"]),
        int(row["configuration"]),
        row["class"],
    )


__all__ = ["EpochLog", "class_labels", "logged_configuration", "read_log_rows"]
