"""How one training cycle of the Fetch trainer runs: the steps a cycle is made of, and the loops that
drive them (sequential; overlapped in :mod:`hme.fetch.overlap`).

A cycle collects ``rollouts_per_world`` rollouts in every world (each stored as it ends), counts them,
runs ``updates_per_cycle`` SAC updates and updates the query probability. :class:`CycleSteps` names
these steps as public methods of the trainer; a :class:`CycleLoop` orders them (and may run some side
by side), so a new schedule is a new loop, not a change to the trainer.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

import numpy as np

if TYPE_CHECKING:
    from hme.agent.value_disagreement import QEnsemble
    from hme.fetch.episodes import CycleCounts, Profile, RolloutBatch
    from hme.rl.sac import SACAgent

ActFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``act(obs, achieved, goal)``: (B, action_dim) actions in [-1, 1]."""

StoreFn = Callable[["RolloutBatch"], None]
"""Takes one batched rollout as it ends."""


class CycleSteps(Protocol):
    """The steps of one training cycle, as public methods of the trainer that owns the data."""

    agent: SACAgent
    profile: Profile

    def act(self, obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The stochastic training policy (a loop may act with a copy of it instead)."""
        ...

    def collect(self, act: ActFn, store: StoreFn, profile: Profile) -> CycleCounts:
        """The cycle's rollouts in every world, each passed to ``store`` as it ends."""
        ...

    def store(
        self, batch: RolloutBatch, staged: list[RolloutBatch] | None = None, profile: Profile | None = None
    ) -> None:
        """Goal memory, graph and social episodes take one rollout; the replay and the normaliser too,
        or, with ``staged``, the rollout waits there for :meth:`merge`."""
        ...

    def merge(self, batch: RolloutBatch) -> None:
        """The replay and the observation normaliser take one staged rollout."""
        ...

    def has_data(self) -> bool:
        """Whether the replay holds anything to learn from."""
        ...

    def count(self, counts: CycleCounts) -> None:
        """Add the cycle's episodes, rollouts and env steps to the run's counters."""
        ...

    def update(self) -> None:
        """The cycle's SAC updates."""
        ...

    def update_queries(self) -> None:
        """The active-query probability after the cycle (a no-op without active queries)."""
        ...


#: The ``acl-vds`` Q-ensemble of a run, or None (what :meth:`CycleLoop.acting` is given and gives back).
EnsembleT = TypeVar("EnsembleT", bound="QEnsemble | None")


class CycleLoop(Protocol):
    """A schedule of the cycle's steps."""

    #: Whether collection runs while the agent updates (then the partner must not look at the agent).
    concurrent: bool

    def cycle(self, steps: CycleSteps, act: ActFn) -> int:
        """Run one cycle acting with ``act``; returns the episodes started."""
        ...

    def acting(self, agent: SACAgent, ensemble: EnsembleT) -> tuple[Any, EnsembleT]:
        """What collection acts and scores candidate goals (``acl-vds``) with: the agent and its
        Q-ensemble, or copies that the learner does not write while collection runs."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """The loop's own state for checkpoints (empty when it has none)."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output."""
        ...

    def close(self) -> None:
        """Stop what the loop started (threads)."""
        ...


class SequentialLoop:
    """The paper's schedule: collect (storing each rollout as it ends), count, update, then queries."""

    concurrent = False

    def cycle(self, steps: CycleSteps, act: ActFn) -> int:
        counts = steps.collect(act, steps.store, steps.profile)
        steps.count(counts)
        steps.update()
        steps.update_queries()
        return counts.episodes

    def acting(self, agent: SACAgent, ensemble: EnsembleT) -> tuple[SACAgent, EnsembleT]:
        return agent, ensemble

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Nothing to restore."""

    def close(self) -> None:
        """Nothing to stop."""


__all__ = ["ActFn", "CycleLoop", "CycleSteps", "SequentialLoop", "StoreFn"]
