"""Active queries: the P_query formula and clipping, beta = 0 and inf, snapshots and LP, state round trip."""

from __future__ import annotations

import copy as copy_module
import math

import numpy as np
import pytest

from hme.agent.learning_progress import (
    ActiveQueryConfig,
    LPAggregate,
    QueryProbability,
    beta_for_share,
    expected_share,
    query_probability,
)


def test_formula_mean_of_absolute_change_and_signed_sum_clipped() -> None:
    lp = np.array([0.02, -0.04, 0.0, 0.02])
    assert query_probability(lp, 50.0, "mean_abs") == pytest.approx(math.exp(-50 * 0.02))
    assert query_probability(lp, 50.0, LPAggregate.SIGNED_SUM) == pytest.approx(1.0)  # exp(+0) = 1
    assert query_probability(np.array([0.1, 0.05]), 20.0, "signed_sum") == pytest.approx(math.exp(-3.0))
    # a competence drop makes the literal sum negative: exp(> 0) is clipped to 1
    assert query_probability(np.array([-0.1, -0.2]), 20.0, "signed_sum") == 1.0
    # no progress at all: always ask; beta = 0 asks whatever the progress, beta = inf never
    assert query_probability(np.zeros(3), 200.0, "mean_abs") == 1.0
    assert query_probability(np.array([0.5]), 0.0, "mean_abs") == 1.0
    assert query_probability(np.zeros(3), math.inf, "mean_abs") == 0.0
    assert query_probability(np.array([-1.0]), math.inf, "signed_sum") == 0.0
    with pytest.raises(ValueError, match="beta must be >= 0"):
        query_probability(lp, -1.0, "mean_abs")


def _known(n: int) -> np.ndarray:
    """n distinct dummy goals: row i is filled with i (the competence below reads it back)."""
    return np.repeat(np.arange(n, dtype=np.float64)[:, None], 3, axis=1)


def _competence(level: float):
    """Competence of goal i = level * (i + 1) / 10, clipped to 1."""
    return lambda goals: np.minimum(level * (goals[:, 0] + 1) / 10, 1.0)


def test_snapshots_every_window_and_lp_on_the_same_goals() -> None:
    tracker = QueryProbability(ActiveQueryConfig(beta=50.0, window_episodes=100))
    rng = np.random.default_rng(0)
    assert tracker.probability == 0.0  # before the first LP estimate the agent does not ask
    assert not tracker.update(0, _known(0), _competence(0.1), rng)  # nothing known: no snapshot
    assert tracker.update(10, _known(2), _competence(0.1), rng)
    assert tracker.probability == 0.0 and tracker.n_estimates == 0
    assert not tracker.update(50, _known(4), _competence(0.2), rng)  # not due before 110 episodes
    assert tracker.update(110, _known(4), _competence(0.2), rng)
    # LP only on the 2 goals of the previous snapshot (0.01, 0.02), re-evaluated now (0.02, 0.04)
    np.testing.assert_array_equal(tracker.lp_indices, [0, 1])
    np.testing.assert_allclose(tracker.lp_values, [0.01, 0.02])
    assert tracker.probability == pytest.approx(math.exp(-50 * 0.015))
    np.testing.assert_allclose(tracker.goal_lp(np.array([1, 3, 0])), [0.02, np.nan, 0.01])
    # next window: the 4 goals of the last snapshot, no progress -> P = 1
    assert tracker.update(210, _known(6), _competence(0.2), rng)
    np.testing.assert_array_equal(tracker.lp_indices, [0, 1, 2, 3])
    np.testing.assert_allclose(tracker.lp_values, 0.0)
    assert tracker.probability == 1.0
    metrics = tracker.metrics()
    assert metrics["query_proba"] == 1.0 and metrics["lp/goals"] == 4.0


def test_uniform_subset_of_known_goals() -> None:
    tracker = QueryProbability(ActiveQueryConfig(beta=20.0, window_episodes=1, subset_size=3))
    rng = np.random.default_rng(1)
    tracker.update(0, _known(10), _competence(0.1), rng)
    first = tracker.snapshot_indices.copy()
    assert first.size == 3 and np.unique(first).size == 3 and first.max() < 10
    tracker.update(1, _known(10), _competence(0.3), rng)
    np.testing.assert_array_equal(tracker.lp_indices, first)
    np.testing.assert_allclose(tracker.lp_values, 0.2 * (first + 1) / 10)
    # the paper's literal sum, with the same subset: exp(-beta * sum)
    summed = QueryProbability(
        ActiveQueryConfig(beta=20.0, window_episodes=1, subset_size=3, aggregate="signed_sum")
    )
    summed.update(0, _known(10), _competence(0.1), np.random.default_rng(1))
    summed.update(1, _known(10), _competence(0.3), np.random.default_rng(1))
    assert summed.probability == pytest.approx(math.exp(-20 * summed.lp_values.sum()))


@pytest.mark.parametrize(
    ("config", "expected"),
    [
        (ActiveQueryConfig(beta=0.0), 1.0),  # social: asks from the end of warm-up on
        (ActiveQueryConfig(beta=math.inf), 0.0),  # individual: never asks
        (ActiveQueryConfig(mode="fixed", fixed_probability=0.1), 0.1),
    ],
)
def test_special_cases_hold_before_and_after_estimates(config: ActiveQueryConfig, expected: float) -> None:
    tracker = QueryProbability(config.model_copy(update={"window_episodes": 10}))
    rng = np.random.default_rng(2)
    assert tracker.probability == expected
    for episodes, level in ((0, 0.1), (10, 0.9), (20, 0.9)):
        tracker.update(episodes, _known(5), _competence(level), rng)
        assert tracker.probability == expected
    decisions = tracker.decide(10_000, rng)
    assert decisions.mean() == pytest.approx(expected, abs=0.02)
    assert not tracker.decide(100, rng, allowed=False).any()  # warm-up, or no stepping stone


def test_decisions_follow_p_and_the_rng_stream_ignores_allowed() -> None:
    tracker = QueryProbability(ActiveQueryConfig(mode="fixed", fixed_probability=0.3))
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    tracker.decide(7, a, allowed=False)
    tracker.decide(7, b, allowed=True)
    assert a.random() == b.random()
    assert tracker.decide(20_000, a).mean() == pytest.approx(0.3, abs=0.015)


def test_state_dict_round_trip_resumes_exactly() -> None:
    config = ActiveQueryConfig(beta=100.0, window_episodes=5, subset_size=4)
    rng = np.random.default_rng(4)
    tracker = QueryProbability(config)
    tracker.update(0, _known(8), _competence(0.1), rng)
    tracker.update(5, _known(9), _competence(0.15), rng)
    copy = QueryProbability(config)
    copy.load_state_dict(tracker.state_dict())
    rng_copy = copy_module.deepcopy(rng)
    for t, level in ((10, 0.3), (15, 0.32)):
        tracker.update(t, _known(12), _competence(level), rng)
        copy.update(t, _known(12), _competence(level), rng_copy)
    mine, theirs = tracker.state_dict(), copy.state_dict()
    assert mine.keys() == theirs.keys()
    for key, value in mine.items():
        if isinstance(value, np.ndarray):
            assert value.dtype == theirs[key].dtype
            np.testing.assert_array_equal(value, theirs[key])
        else:
            assert value == theirs[key], key
    assert tracker.n_estimates == 3 and tracker.probability < 1.0
    infinite = QueryProbability(ActiveQueryConfig(beta=math.inf))
    QueryProbability(ActiveQueryConfig(beta=math.inf)).load_state_dict(infinite.state_dict())
    with pytest.raises(ValueError, match="taken with config"):
        QueryProbability(ActiveQueryConfig(beta=50.0)).load_state_dict(tracker.state_dict())


def test_bad_inputs_are_refused() -> None:
    tracker = QueryProbability()
    rng = np.random.default_rng(5)
    with pytest.raises(ValueError, match=r"known_goals must be a \(n, D\) array"):
        tracker.update(0, np.zeros(3), _competence(0.1), rng)
    tracker.update(0, _known(4), _competence(0.1), rng)
    with pytest.raises(ValueError, match="append-only"):
        tracker.update(10_000, _known(2), _competence(0.1), rng)
    with pytest.raises(ValueError, match="competence returned shape"):
        tracker.update(10_000, _known(4), lambda goals: np.zeros(1), rng)
    with pytest.raises(ValueError):
        ActiveQueryConfig(beta=-1.0)


def test_one_batched_query_per_snapshot_without_duplicates() -> None:
    sizes: list[int] = []

    def counted(goals: np.ndarray) -> np.ndarray:
        sizes.append(goals.shape[0])
        return _competence(0.1)(goals)

    tracker = QueryProbability(ActiveQueryConfig(window_episodes=1))
    rng = np.random.default_rng(6)
    for episodes, n_known in ((0, 3), (1, 5), (2, 9)):
        tracker.update(episodes, _known(n_known), counted, rng)
    assert sizes == [3, 5, 9]  # all known goals: the previous set is a prefix, evaluated once


def test_observe_mode_estimates_progress_and_never_asks() -> None:
    tracker = QueryProbability(ActiveQueryConfig(mode="observe", beta=50.0, window_episodes=10))
    active = QueryProbability(ActiveQueryConfig(mode="active", beta=50.0, window_episodes=10))
    rng, rng_active = np.random.default_rng(5), np.random.default_rng(5)
    assert tracker.needs_competence and tracker.metrics()["lp/estimates"] == 0.0
    for episodes, level in ((0, 0.1), (10, 0.3), (20, 0.35)):
        tracker.update(episodes, _known(5), _competence(level), rng)
        active.update(episodes, _known(5), _competence(level), rng_active)
    # the same estimates as the active tracker, P kept at 0
    np.testing.assert_array_equal(tracker.lp_values, active.lp_values)
    assert tracker.probability == 0.0 and active.probability > 0.0
    assert not tracker.decide(1000, rng).any()
    metrics = tracker.metrics()
    assert metrics["lp/estimates"] == 2.0 and metrics["lp/mean_abs"] == active.metrics()["lp/mean_abs"]
    assert "lp/estimates" not in active.metrics()  # the other modes' columns stay as they were


def test_beta_for_share_solves_the_mean_query_probability() -> None:
    # one estimate: the closed form
    assert beta_for_share(np.array([0.02]), 0.07) == pytest.approx(-math.log(0.07) / 0.02, rel=1e-7)
    progress = np.array([0.001, 0.01, 0.03, 0.05])
    beta = beta_for_share(progress, 0.07)
    assert expected_share(progress, beta) == pytest.approx(0.07, abs=1e-9)
    assert np.mean(np.exp(-beta * progress)) == pytest.approx(0.07, abs=1e-9)
    # slower progress needs a larger beta for the same share
    assert beta_for_share(progress / 10, 0.07) == pytest.approx(10 * beta, rel=1e-6)
    with pytest.raises(ValueError, match="share must be in"):
        beta_for_share(progress, 0.0)
    with pytest.raises(ValueError, match="no learning-progress estimate"):
        beta_for_share(np.array([]), 0.07)
    with pytest.raises(ValueError, match="50% of the 2 LP estimates show no progress"):
        beta_for_share(np.array([0.0, 0.01]), 0.07)
    with pytest.raises(ValueError, match="1-D array of finite"):
        beta_for_share(np.array([math.nan]), 0.07)
