"""The discovery log of a Fetch run: ``discoveries.csv``, one row per configuration first reached stably.

A configuration is *discovered* by the first rollout that ends stably in it, by the rule that marks it
reached in the goal memory (:meth:`hme.agent.goal_memory.GoalMemory.first_reaches`); a goal the partner
told before (internalized) is discovered when it is first reached. Columns (:data:`DISCOVERY_COLUMNS`):

* ``epoch``: the epoch whose training reached it (the random warm-up runs in epoch 1);
* ``episode``: the number of the episode that reached it (1-based, in the order episodes start, worlds in
  index order within a batched rollout: the ``episodes`` counter counts that episode from its start on);
* ``env_step``: env steps of the run up to the end of the batched rollout that reached it, all worlds
  counted (the ``env_steps`` counter advances by worlds × ``rollout_length`` per batched rollout);
* ``configuration``: the packed code, the goal memory's key;
* ``class``: its evaluation class (:data:`hme.goals.evaluation.CLASS_NAMES`), or ``other``;
* ``source``: how that rollout was driven: ``warmup`` (random actions), ``individual`` (the agent's own goal,
  from its goal source), ``frontier``, ``beyond`` or ``consolidation`` (the partner's goals), Go-Explore's
  ``stepping_stone`` and ``explore`` (:data:`hme.fetch.social.PHASE_NAMES`);
* ``start``: how that rollout's episode started (:data:`hme.fetch.starts.START_NAMES`): ``coplanar``
  (always, unless ``trainer.starts`` draws other starts), ``held``, ``stack`` or ``below``. Files written
  before this column existed read as ``coplanar``.

Rows of one rollout come in world order. They are kept in memory during an epoch and appended (fsynced)
when the epoch's training ends, before its checkpoint; on resume the runner drops the rows of epochs after
the checkpoint (:meth:`hme.train.run_dir.MetricsFile.truncate_after`), so a resumed run's file equals an
uninterrupted run's. Nothing here draws a random number.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hme.fetch.social import PHASE_NAMES
from hme.goals.evaluation import CLASS_NAMES, classify_codes
from hme.partners.simulated import OTHER_CLASS
from hme.train.run_dir import MetricsFile, RunDirError, RunPaths

DISCOVERY_COLUMNS: tuple[str, ...] = (
    "epoch",
    "episode",
    "env_step",
    "configuration",
    "class",
    "source",
    "start",
)
DISCOVERY_START = "coplanar"
"""The start type whose episodes count as discoveries in reports: the evaluation's (the paper's), so that
held, stacked or below starts (``trainer.starts``) do not make a configuration count as found."""
OPTIONAL_COLUMNS: dict[str, str] = {"start": DISCOVERY_START}
"""Columns that older files lack, and the value they read as."""
WARMUP = "warmup"
"""The ``source`` of rollouts of the random-action warm-up."""
SOURCES: tuple[str, ...] = (WARMUP, *PHASE_NAMES.values())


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


class DiscoveryLog(EpochLog):
    """The rows of ``discoveries.csv`` of one run: recorded per rollout, written once per epoch."""

    columns = DISCOVERY_COLUMNS

    def record(
        self,
        codes: np.ndarray,
        episodes: np.ndarray,
        env_step: int,
        sources: list[str],
        starts: list[str] | None = None,
    ) -> None:
        """Keep one row per discovered configuration (aligned ``codes``, ``episodes``, ``sources`` and
        ``starts``; ``starts`` None: all coplanar)."""
        classes = class_labels(codes, self.n_blocks)
        starts = [OPTIONAL_COLUMNS["start"]] * len(sources) if starts is None else starts
        for code, episode, label, source, start in zip(
            np.asarray(codes).tolist(), np.asarray(episodes).tolist(), classes, sources, starts, strict=True
        ):
            self.pending.append(
                {
                    "episode": int(episode),
                    "env_step": int(env_step),
                    "configuration": int(code),
                    "class": label,
                    "source": source,
                    "start": start,
                }
            )

    def flush(self, epoch: int) -> int:
        """Append the kept rows under ``epoch``; returns how many were written."""
        return self._write(epoch)


@dataclass(frozen=True)
class Discovery:
    """One row of ``discoveries.csv`` read back."""

    epoch: int
    episode: int
    env_step: int
    configuration: int
    label: str
    source: str
    start: str = "coplanar"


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


def read_discoveries(path: Path) -> list[Discovery]:
    """``discoveries.csv`` (or a run directory holding one) as :class:`Discovery` rows, in file order."""
    rows = read_log_rows(path, RunPaths(Path()).discoveries.name, DISCOVERY_COLUMNS, OPTIONAL_COLUMNS)
    return [Discovery(*logged_configuration(row), row["source"], row["start"]) for row in rows]


__all__ = [
    "DISCOVERY_COLUMNS",
    "DISCOVERY_START",
    "OPTIONAL_COLUMNS",
    "SOURCES",
    "WARMUP",
    "Discovery",
    "DiscoveryLog",
    "EpochLog",
    "class_labels",
    "logged_configuration",
    "read_discoveries",
    "read_log_rows",
]
