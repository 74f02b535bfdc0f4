"""Times to an event with runs that never got there (:mod:`hme.experiments.censored`): the sooner/later
rule, Gehan's statistic and its exact permutation p-values, checked against hand counts."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from hme.experiments.censored import (
    MAX_PERMUTATIONS,
    EventTime,
    earlier_scores,
    gehan_test,
    sooner_by_seed,
)


def _at(*times: float | str) -> list[EventTime]:
    """``100`` is an observed time, ``">100"`` a run censored at 100."""
    return [
        EventTime(float(t[1:]), False) if isinstance(t, str) else EventTime(float(t), True) for t in times
    ]


def test_scores_settle_only_what_the_budgets_allow() -> None:
    first = _at(100, 500, ">300", ">300")
    second = _at(200, ">300")
    assert earlier_scores(first, second).tolist() == [
        [1, 1],  # 100 before 200, and before a run still waiting at 300
        [-1, 0],  # 500 after 200; against "> 300" it is open
        [-1, 0],  # "> 300" is after 200; two censored runs settle nothing
        [-1, 0],
    ]
    assert earlier_scores(_at(300), _at(">300")).tolist() == [[1]]  # got there by the other's budget
    assert earlier_scores(_at(300), _at(300)).tolist() == [[0]]


def test_gehan_matches_the_mann_whitney_count_without_censoring() -> None:
    a, b = [1.0, 4.0, 6.0], [2.0, 3.0, 7.0, 8.0]
    result = gehan_test(_at(*a), _at(*b))
    # pairs where a is earlier minus pairs where it is later
    by_hand = sum((x < y) - (x > y) for x in a for y in b)
    assert result.statistic == by_hand == 4
    # the exact permutation distribution, by brute force over the 35 splits
    pooled = a + b
    statistics = []
    for chosen in itertools.combinations(range(7), 3):
        first = [pooled[i] for i in chosen]
        rest = [pooled[i] for i in range(7) if i not in chosen]
        statistics.append(sum((x < y) - (x > y) for x in first for y in rest))
    statistics_array = np.array(statistics)
    assert result.p_earlier == pytest.approx(np.mean(statistics_array >= 4))
    assert result.p_two_sided == pytest.approx(np.mean(np.abs(statistics_array) >= 4))


def test_three_seeds_a_side_can_reach_one_in_twenty_and_no_lower() -> None:
    sooner = gehan_test(_at(100, 200, 300), _at(400, ">1000", ">1000"))
    assert sooner.statistic == 9 and sooner.p_earlier == pytest.approx(1 / 20)
    assert sooner.p_two_sided == pytest.approx(2 / 20)
    later = gehan_test(_at(">1000", ">1000", ">1000"), _at(100, 200, 300))
    assert later.statistic == -9 and later.p_earlier == 1.0
    nothing = gehan_test(_at(">1000", ">1000"), _at(">1000", ">1000"))
    assert nothing.statistic == 0 and nothing.p_earlier == 1.0 and nothing.p_two_sided == 1.0
    empty = gehan_test([], _at(100))
    assert math.isnan(empty.p_earlier) and math.isnan(empty.p_two_sided)


def test_seed_by_seed_pairs_equal_seeds_only() -> None:
    times = dict(enumerate(_at(100, ">1000", 900, 50)))
    reference = dict(enumerate(_at(200, 300, ">500")))  # no seed 3: it is not compared
    result = sooner_by_seed(times, reference)
    assert (result.sooner, result.later, result.undetermined, result.seeds) == (1, 1, 1, 3)
    assert sooner_by_seed({}, reference).seeds == 0


def test_bad_times_and_too_many_runs_are_refused() -> None:
    with pytest.raises(ValueError, match="finite and >= 0, got -1"):
        EventTime(-1.0, True)
    with pytest.raises(ValueError, match="finite and >= 0, got inf"):
        EventTime(math.inf, False)
    with pytest.raises(ValueError, match=f"more than {MAX_PERMUTATIONS}"):
        gehan_test(_at(*range(11)), _at(*range(11)))
