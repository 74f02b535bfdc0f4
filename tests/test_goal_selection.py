"""Baseline goal sources on hand-built values: acl-lp, acl-vds, Go-Explore stepping stones."""

from __future__ import annotations

import numpy as np
import pytest

from hme.agent.goal_memory import GoalMemory
from hme.agent.goal_selection import (
    argmax_random_ties,
    select_lp_goals,
    select_stepping_stones,
    select_vds_goals,
    softmax_sample,
    uniform_candidates,
    value_disagreement,
)
from hme.goals.spaces import generate_goal_space
from hme.partners.simulated import SimulatedSocialPartner
from hme.semantics.configuration import Configuration
from hme.semantics.layout import configuration_dim


def test_lp_picks_the_highest_absolute_lp_among_the_candidates() -> None:
    # one goal with a large negative LP (competence dropping) beats every other when it is a candidate
    lp = np.array([0.01, -0.5, 0.2, np.nan, 0.0])
    picks = select_lp_goals(lp, 2000, np.random.default_rng(0), n_candidates=5)
    # with 5 uniform candidates among 5 goals, goal 1 is present with probability 1 - (4/5)^5 = 0.672;
    # otherwise goal 2 wins whenever present, and a NaN (no estimate yet) only wins against nothing better
    assert np.mean(picks == 1) == pytest.approx(1 - 0.8**5, abs=0.03)
    assert np.mean(picks == 2) == pytest.approx(0.8**5 - 0.6**5, abs=0.03)
    assert set(np.unique(picks)) <= {0, 1, 2, 3, 4}
    # candidates are exactly what the rng draws first: the pick is the best of those
    rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(1)
    picks = select_lp_goals(lp, 50, rng_a, n_candidates=3)
    candidates = uniform_candidates(lp.size, (50, 3), rng_b)
    score = np.where(np.isnan(lp), -np.inf, np.abs(lp))
    np.testing.assert_array_equal(score[picks], score[candidates].max(axis=1))
    assert (candidates == picks[:, None]).any(axis=1).all()
    assert select_lp_goals(lp, 0, rng_a).shape == (0,)


def test_ties_are_broken_uniformly_and_nan_never_wins() -> None:
    rng = np.random.default_rng(2)
    scores = np.tile(np.array([[1.0, np.nan, 1.0, 0.5]]), (4000, 1))
    picks = argmax_random_ties(scores, rng)
    assert set(np.unique(picks)) == {0, 2}
    assert np.mean(picks == 0) == pytest.approx(0.5, abs=0.03)
    assert argmax_random_ties(np.array([[np.nan, np.nan]]), rng)[0] in (0, 1)


def test_vds_scores_the_ensemble_std_and_samples_its_softmax() -> None:
    q = np.array([[1.0, 0.0, 2.0], [1.0, 1.0, -2.0], [1.0, 2.0, 0.0]])  # 3 members x 3 candidates
    np.testing.assert_allclose(value_disagreement(q), [0.0, np.sqrt(2 / 3), np.sqrt(8 / 3)])
    candidates = np.array([7, 3, 9])
    picks = select_vds_goals(candidates, q, 30_000, np.random.default_rng(3), temperature=0.5)
    scores = np.array([0.0, np.sqrt(2 / 3), np.sqrt(8 / 3)]) / 0.5
    expected = np.exp(scores) / np.exp(scores).sum()
    frequencies = [np.mean(picks == c) for c in candidates]
    np.testing.assert_allclose(frequencies, expected, atol=0.01)
    # a high temperature flattens the distribution, a low one concentrates it on the largest disagreement
    flat = select_vds_goals(candidates, q, 30_000, np.random.default_rng(4), temperature=1e6)
    np.testing.assert_allclose([np.mean(flat == c) for c in candidates], 1 / 3, atol=0.01)
    sharp = select_vds_goals(candidates, q, 1000, np.random.default_rng(5), temperature=1e-3)
    assert (sharp == 9).all()
    with pytest.raises(ValueError, match=r"q_values must have shape \(E, 3\)"):
        select_vds_goals(candidates, q[:, :2], 1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="temperature must be a positive"):
        softmax_sample(np.ones(3), 1, 0.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="ensemble of E >= 2"):
        value_disagreement(q[:1])


def _memory(visits: list[int]) -> GoalMemory:
    """Goals keyed 0..n-1 in that order, goal k visited visits[k] times (0: told by the partner only)."""
    memory = GoalMemory(goal_dim=2, dtype=np.float32)
    for key, count in enumerate(visits):
        row = np.full((1, 2), key, np.float32)
        if count:
            memory.add_reached([key] * count, np.repeat(row, count, axis=0))
        else:
            memory.internalize([key], row)
    return memory


def test_go_explore_stepping_stones_by_mode() -> None:
    memory = _memory([5, 0, 3, 1, 0])  # keys 1 and 4 never visited (told only)
    rng = np.random.default_rng(6)
    uniform = select_stepping_stones("uniform", memory, 5000, rng)
    assert {k: round(uniform.count(k) / 5000, 1) for k in range(5)} == dict.fromkeys(range(5), 0.2)
    novelty = select_stepping_stones("novelty", memory, 2000, rng)
    assert set(novelty) == {1, 4} and abs(novelty.count(1) / 2000 - 0.5) < 0.05
    assert set(select_stepping_stones("novelty", memory, 2000, rng, novelty_pool=3)) == {1, 3, 4}
    lp = np.array([0.0, 0.0, 0.9, 0.0, 0.0])
    by_lp = select_stepping_stones("lp", memory, 1000, rng, goal_lp=lp, lp_candidates=50)
    assert set(by_lp) == {2}  # 50 candidates among 5 goals: goal 2 is always among them
    with pytest.raises(ValueError, match=r"needs goal_lp of shape \(5,\)"):
        select_stepping_stones("lp", memory, 1, rng)
    assert select_stepping_stones("uniform", GoalMemory(2), 3, rng) == [None, None, None]
    with pytest.raises(ValueError, match="stepping-stone mode must be one of"):
        select_stepping_stones("random", memory, 1, rng)  # type: ignore[arg-type]


def test_social_stepping_stone_is_the_partners_frontier_as_a_configuration_code() -> None:
    space = generate_goal_space("minimal", 2)
    partner = SimulatedSocialPartner(space, np.random.default_rng(7))
    rng = np.random.default_rng(8)
    memory = GoalMemory(configuration_dim(2))
    with pytest.raises(ValueError, match="needs the social partner"):
        select_stepping_stones("social", memory, 1, rng)
    assert select_stepping_stones("social", memory, 2, rng, partner=partner) == [None, None]
    start = Configuration.coplanar(2)
    partner.observe(start.to_array()[None])
    stones = select_stepping_stones("social", memory, 3, rng, partner=partner)
    assert stones == [start.code] * 3  # the only reached node with unreached successors
    assert partner.counters()["frontier_proposals"] == 3
