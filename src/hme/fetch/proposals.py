"""The proposal log of a Fetch run with a social partner: ``proposals.csv``, one row per configuration the
partner proposed for the first time.

What the partner proposes is HME's mechanism: frontier goals (stepping stones the agent reached) and beyond
goals (one step further in the partner's goal space). With ``discoveries.csv`` the log answers which of the
partner's goals the agent ever reached, and how long after they were first proposed. Columns
(:data:`PROPOSAL_COLUMNS`):

* ``epoch``: the epoch whose training proposed it;
* ``episode``: episodes started so far when it was proposed (the episode that asked, for a frontier goal
  and for a beyond goal proposed at an episode's start);
* ``env_step``: env steps of the run up to the end of the first batched rollout stored after it was proposed
  (the one it was proposed for or during; ``discoveries.csv`` counts to the end of a rollout too);
* ``configuration``: the packed code, the goal memory's key;
* ``class``: its evaluation class (:data:`hme.goals.evaluation.CLASS_NAMES`), or ``other``;
* ``kind``: ``frontier`` or ``beyond``.

Later proposals of a configuration already logged add no row (the ``proposed/<class>`` columns of
``metrics.csv`` count every proposal). Rows are kept during an epoch and appended with the discoveries,
before the checkpoint; on resume the runner drops the rows of epochs after the checkpoint, so a resumed run's
file equals an uninterrupted run's. Nothing here draws a random number.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from hme.fetch.configuration_log import EpochLog, class_labels, logged_configuration, read_log_rows
from hme.train.run_dir import RunPaths

PROPOSAL_COLUMNS: tuple[str, ...] = ("epoch", "episode", "env_step", "configuration", "class", "kind")
ProposalKind = Literal["frontier", "beyond"]
PROPOSAL_KINDS: tuple[str, ...] = ("frontier", "beyond")


class ProposalLog(EpochLog):
    """The rows of ``proposals.csv`` of one run: the first proposal of each configuration, stamped with the
    env steps at the end of its rollout, written once per epoch."""

    columns = PROPOSAL_COLUMNS

    def __init__(self, path: Path | None, n_blocks: int) -> None:
        super().__init__(path, n_blocks)
        self.logged: set[int] = set()
        self._unstamped = 0  # rows at the end of ``pending`` still waiting for their rollout's env steps

    def propose(self, code: int, kind: ProposalKind, episode: int) -> None:
        """Keep a row for configuration ``code`` unless it was proposed before."""
        if code in self.logged:
            return
        if kind not in PROPOSAL_KINDS:
            raise ValueError(f"proposal kind {kind!r}, expected one of {', '.join(PROPOSAL_KINDS)}")
        self.logged.add(code)
        (label,) = class_labels(np.array([code]), self.n_blocks)
        self.pending.append(
            {"episode": int(episode), "configuration": int(code), "class": label, "kind": kind}
        )
        self._unstamped += 1

    def stamp(self, env_step: int) -> None:
        """Give the rows proposed since the last stamp the env steps at the end of the running rollout."""
        for row in self.pending[len(self.pending) - self._unstamped :]:
            row["env_step"] = int(env_step)
        self._unstamped = 0

    def flush(self, epoch: int, env_step: int) -> int:
        """Append the kept rows under ``epoch`` (rows still unstamped get ``env_step``); returns how many."""
        self.stamp(env_step)
        return self._write(epoch)

    def state_dict(self) -> dict[str, Any]:
        return {"logged": np.array(sorted(self.logged), dtype=np.int64)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.logged = {int(code) for code in np.asarray(state["logged"]).tolist()}
        self.pending, self._unstamped = [], 0


@dataclass(frozen=True)
class Proposal:
    """One row of ``proposals.csv`` read back."""

    epoch: int
    episode: int
    env_step: int
    configuration: int
    label: str
    kind: str


def read_proposals(path: Path) -> list[Proposal]:
    """``proposals.csv`` (or a run directory holding one) as :class:`Proposal` rows, in file order."""
    rows = read_log_rows(path, RunPaths(Path()).proposals.name, PROPOSAL_COLUMNS)
    return [Proposal(*logged_configuration(row), row["kind"]) for row in rows]


__all__ = ["PROPOSAL_COLUMNS", "PROPOSAL_KINDS", "Proposal", "ProposalLog", "read_proposals"]
