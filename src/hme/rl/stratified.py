"""Outcome-stratified choice of replay rollouts: draw a stratum first, then a rollout within it.

Uniform replay draws a rollout in proportion to how many are stored, so an outcome reached a handful of
times among thousands of rollouts (a stack, at 2 blocks) is almost never in a batch. DECSTR (the same
authors' earlier work on this task) instead drew the episodes of a batch per goal it had reached at the
end: first an outcome, then an episode among those that ended in it. :class:`StratifiedRollouts` does that
for the rollouts of a :class:`~hme.rl.replay.RolloutReplay`: each stored rollout gets a stratum (an int
from ``stratum_of`` of its final achieved goal, e.g. the evaluation class of the configuration it ended
in), a stratum is drawn with probability proportional to ``count ** power`` over the non-empty strata
(``power`` 0: uniform over strata, DECSTR's; 1: uniform over rollouts, plain replay's weighting), then a
rollout uniformly within it.

Strata are derived from the replay's own contents, so they need no checkpoint of their own:
:meth:`StratifiedRollouts.refresh` recomputes them from a loaded replay.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hme.rl.replay import RolloutReplay

StratumFn = Callable[[np.ndarray], np.ndarray]
"""``stratum_of(final_achieved (n, D)) -> (n,) non-negative int64 strata``, vectorised."""


class StratifiedRollouts:
    """Strata of a replay's stored rollouts and the stratified draw of rollout slots.

    Args:
        replay: the replay whose slots are drawn (its stores must be followed by :meth:`observe_store`).
        stratum_of: the stratum of final achieved goals (module docstring).
        n_strata: strata are 0..n_strata-1.
        power: a stratum's weight is ``count ** power`` (0: uniform over non-empty strata).
    """

    def __init__(
        self, replay: RolloutReplay, stratum_of: StratumFn, n_strata: int, power: float = 0.0
    ) -> None:
        if n_strata < 1:
            raise ValueError(f"n_strata must be at least 1, got {n_strata}")
        if not 0.0 <= power <= 1.0:
            raise ValueError(
                f"power must be in [0, 1] (0: uniform over strata, 1: over rollouts), got {power}"
            )
        self.replay = replay
        self.stratum_of = stratum_of
        self.n_strata = n_strata
        self.power = power
        self.strata = np.zeros(replay.capacity, dtype=np.int64)
        self._order: np.ndarray | None = None  # slots sorted by stratum, rebuilt after a store
        self._starts = np.zeros(n_strata, dtype=np.int64)
        self._counts = np.zeros(n_strata, dtype=np.int64)

    def observe_store(self, count: int) -> None:
        """The replay just stored ``count`` rollouts: give their slots their strata."""
        slots = self.replay.newest_slots(min(count, self.replay.size))
        self._assign(slots)

    def refresh(self) -> None:
        """Recompute every stored rollout's stratum (after the replay was loaded)."""
        self._assign(np.arange(self.replay.size))

    def _assign(self, slots: np.ndarray) -> None:
        if slots.size:
            final = self.replay.arrays().achieved[slots, -1]
            strata = np.asarray(self.stratum_of(final), dtype=np.int64)
            if strata.shape != slots.shape or strata.min() < 0 or strata.max() >= self.n_strata:
                raise ValueError(f"stratum_of must give {slots.shape} strata in 0..{self.n_strata - 1}")
            self.strata[slots] = strata
        self._order = None

    def counts(self) -> np.ndarray:
        """(n_strata,) rollouts stored per stratum."""
        return np.bincount(self.strata[: self.replay.size], minlength=self.n_strata)

    def draw(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """(batch_size,) rollout slots: a stratum per sample, then a rollout within it (two uniforms each)."""
        if self._order is None:
            stored = self.strata[: self.replay.size]
            self._order = np.argsort(stored, kind="stable")
            self._counts = np.bincount(stored, minlength=self.n_strata)
            self._starts = np.concatenate([[0], np.cumsum(self._counts)[:-1]])
        weights = np.where(self._counts > 0, self._counts.astype(np.float64) ** self.power, 0.0)
        cumulative = np.cumsum(weights / weights.sum())
        stratum = np.minimum(
            np.searchsorted(cumulative, rng.random(batch_size), side="right"), self.n_strata - 1
        )
        stratum = np.where(self._counts[stratum] > 0, stratum, np.argmax(self._counts))  # rounding at the top
        within = np.floor(rng.random(batch_size) * self._counts[stratum]).astype(np.int64)
        return self._order[self._starts[stratum] + np.minimum(within, self._counts[stratum] - 1)]


__all__ = ["StratifiedRollouts", "StratumFn"]
