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

import numpy as np

from hme.fetch.configuration_log import EpochLog, class_labels, logged_configuration, read_log_rows
from hme.fetch.social import PHASE_NAMES
from hme.train.run_dir import RunPaths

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
    "read_discoveries",
]
