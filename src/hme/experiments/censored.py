"""Comparing times to an event (a first discovery, reaching a success rate) when some runs never get there.

A run that ends before the event happened says only that its time is *more than* its budget: the time is
right-censored at the budget. Dropping such runs (or giving them the budget as their time) favours the
condition that misses more often, so the comparisons here keep them as "> budget":

* :func:`sooner_by_seed`: seed s of one condition against seed s of the reference (both started alike, e.g.
  from source seed s of a curriculum), counted as sooner, later, or undetermined (both censored, or one
  censored below the other's time);
* :func:`gehan_test`: Gehan's generalized Wilcoxon rank statistic (Gehan 1965) with an exact permutation
  p-value: the rank comparison of two samples of censored times that needs no model of the times.

With the same budget for every run, Gehan's statistic is the Mann-Whitney U of the times with every
censored run tied above every observed one. With 3 seeds a side the smallest one-sided p is 1/20 = 0.05:
the test can only support a claim that every seed of one side agrees with.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

MAX_PERMUTATIONS = 200_000
"""Largest number of group assignments :func:`gehan_test` enumerates (C(20, 10) = 184 756)."""


@dataclass(frozen=True)
class EventTime:
    """One run's time to the event: ``time`` when it happened, else the run's budget with ``observed``
    False (the true time is larger)."""

    time: float
    observed: bool

    def __post_init__(self) -> None:
        if not math.isfinite(self.time) or self.time < 0:
            raise ValueError(f"an event time must be finite and >= 0, got {self.time}")


def earlier_scores(first: Sequence[EventTime], second: Sequence[EventTime]) -> np.ndarray:
    """(len(first), len(second)) matrix: +1 where the first's time is surely earlier than the second's, -1
    where surely later, 0 where the censoring leaves it open (or the times are equal)."""
    t1 = np.array([e.time for e in first], dtype=np.float64)[:, None]
    o1 = np.array([e.observed for e in first], dtype=bool)[:, None]
    t2 = np.array([e.time for e in second], dtype=np.float64)[None, :]
    o2 = np.array([e.observed for e in second], dtype=bool)[None, :]
    # an observed time is surely earlier than an observed larger one, or than a run censored at or after it
    earlier = o1 & ((o2 & (t1 < t2)) | (~o2 & (t1 <= t2)))
    later = o2 & ((o1 & (t2 < t1)) | (~o1 & (t2 <= t1)))
    return earlier.astype(np.int64) - later.astype(np.int64)


@dataclass(frozen=True)
class SeedComparison:
    """Seed-by-seed outcome of one condition against the reference over the seeds both ran."""

    sooner: int
    later: int
    undetermined: int

    @property
    def seeds(self) -> int:
        return self.sooner + self.later + self.undetermined


def sooner_by_seed(times: dict[int, EventTime], reference: dict[int, EventTime]) -> SeedComparison:
    """How often seed s of ``times`` got there surely sooner / surely later than seed s of ``reference``."""
    shared = sorted(set(times) & set(reference))
    if not shared:
        return SeedComparison(0, 0, 0)
    scores = np.diag(earlier_scores([times[s] for s in shared], [reference[s] for s in shared]))
    sooner, later = int((scores > 0).sum()), int((scores < 0).sum())
    return SeedComparison(sooner, later, len(shared) - sooner - later)


@dataclass(frozen=True)
class GehanResult:
    """Gehan's statistic (sum of :func:`earlier_scores`; positive: the first sample earlier) and its exact
    permutation p-values, one-sided for "the first is earlier" and two-sided."""

    statistic: int
    p_earlier: float
    p_two_sided: float


def gehan_test(first: Sequence[EventTime], second: Sequence[EventTime]) -> GehanResult:
    """Gehan's rank test of two samples of censored times, p-values over every split of the pooled runs
    into groups of the two sizes (NaN when either sample is empty)."""
    n1, n2 = len(first), len(second)
    if n1 == 0 or n2 == 0:
        return GehanResult(0, math.nan, math.nan)
    n = n1 + n2
    splits = math.comb(n, n1)
    if splits > MAX_PERMUTATIONS:
        raise ValueError(
            f"gehan_test enumerates every split: {n1} + {n2} runs give {splits}, more than {MAX_PERMUTATIONS}"
        )
    pooled = [*first, *second]
    scores = earlier_scores(pooled, pooled)
    chosen = np.array(list(itertools.combinations(range(n), n1)), dtype=np.int64)
    members = np.zeros((splits, n), dtype=np.int64)
    members[np.arange(splits)[:, None], chosen] = 1
    # W of a split: the scores of its first group against the rest
    statistics = np.einsum("ki,ij,kj->k", members, scores, 1 - members)
    observed = int(statistics[0])  # combinations start with (0, ..., n1 - 1): the samples as given
    return GehanResult(
        observed,
        float(np.mean(statistics >= observed)),
        float(np.mean(np.abs(statistics) >= abs(observed))),
    )


__all__ = [
    "MAX_PERMUTATIONS",
    "EventTime",
    "GehanResult",
    "SeedComparison",
    "earlier_scores",
    "gehan_test",
    "sooner_by_seed",
]
