"""Hindsight relabelling on hand-built rollouts: future/final, one future time, pair predicates, rewards."""

from __future__ import annotations

import numpy as np
import pytest

from hme.rl.her import (
    DistanceReward,
    FutureRelabeler,
    MultiCriteriaRelabeler,
    TransitionBatch,
    goal_statistics,
)
from hme.rl.replay import RolloutReplay
from hme.semantics.layout import layout

T = 10
BATCH = 20_000


def _time_stamped_vector_replay(n_rollouts: int = 5) -> RolloutReplay:
    """achieved[r, s] = (s, 10 r), goal = (-100, -100), obs[r, s] = (s, r), action[r, s] = s."""
    replay = RolloutReplay(
        n_rollouts * T, T, obs_dim=2, achieved_dim=2, action_dim=1, achieved_dtype=np.float32
    )
    s = np.arange(T + 1, dtype=np.float32)
    r = np.arange(n_rollouts, dtype=np.float32)
    obs = np.stack(np.broadcast_arrays(s[None, :], r[:, None]), axis=-1)
    achieved = np.stack(np.broadcast_arrays(s[None, :], 10 * r[:, None]), axis=-1)
    goal = np.full((n_rollouts, 2), -100.0, dtype=np.float32)
    action = np.broadcast_to(s[None, :T, None], (n_rollouts, T, 1))
    replay.store(obs, achieved, goal, action)
    return replay


@pytest.mark.parametrize("strategy", ["future", "final"])
def test_future_relabeler_on_a_time_stamped_rollout(strategy: str) -> None:
    replay = _time_stamped_vector_replay()
    sampler = FutureRelabeler(DistanceReward(threshold=0.9), strategy=strategy, k=4)
    assert sampler.relabel_probability == pytest.approx(0.8)
    batch = sampler.sample(replay, BATCH, np.random.default_rng(0))
    t, r = batch.obs[:, 0], batch.obs[:, 1]
    np.testing.assert_array_equal(batch.next_obs[:, 0], t + 1)
    np.testing.assert_array_equal(batch.action[:, 0], t)
    np.testing.assert_array_equal(batch.achieved, np.stack([t, 10 * r], axis=1))
    np.testing.assert_array_equal(batch.next_achieved, np.stack([t + 1, 10 * r], axis=1))
    np.testing.assert_array_equal(batch.final_achieved, np.stack([np.full_like(t, T), 10 * r], axis=1))
    assert (batch.original_goal == -100).all()
    assert set(np.unique(t)) == set(range(T))

    relabelled = batch.goal[:, 0] != -100
    assert relabelled.mean() == pytest.approx(0.8, abs=0.015)
    assert (batch.goal[~relabelled] == -100).all()
    future_t = batch.goal[relabelled, 0]
    np.testing.assert_array_equal(batch.goal[relabelled, 1], 10 * r[relabelled])  # same rollout
    if strategy == "final":
        assert (future_t == T).all()
    else:
        assert (future_t >= t[relabelled] + 1).all() and (future_t <= T).all()
        offsets = future_t - t[relabelled]
        assert offsets.min() == 1 and offsets.max() == T  # both ends of [t+1, T] occur
        from_zero = future_t[t[relabelled] == 0]
        assert set(np.unique(from_zero)) == set(range(1, T + 1))
    # distance 0.9 reward: success only when the relabelled goal is ag_{t+1} itself
    expected = (relabelled & (batch.goal[:, 0] == t + 1)).astype(np.float32)
    np.testing.assert_array_equal(batch.reward, expected)


def test_future_relabeler_without_relabelling_and_custom_reward() -> None:
    replay = _time_stamped_vector_replay()
    sampler = FutureRelabeler(DistanceReward(0.9, success=0.0, failure=-1.0), k=0)
    batch = sampler.sample(replay, 500, np.random.default_rng(1))
    assert (batch.goal == -100).all() and (batch.reward == -1).all()


def test_samplers_are_deterministic_given_the_generator() -> None:
    replay = _time_stamped_vector_replay()
    sampler = FutureRelabeler(DistanceReward(), k=4)
    a = sampler.sample(replay, 64, np.random.default_rng(7))
    b = sampler.sample(replay, 64, np.random.default_rng(7))
    c = sampler.sample(replay, 64, np.random.default_rng(8))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.obs, c.obs)


# ---------------------------------------------------------------------------- multi-criteria HER
N_BLOCKS = 3


def _time_stamped_configuration_replay() -> RolloutReplay:
    """Every predicate of ag_s holds the value s, the goal holds -1: a relabelled entry names its time."""
    lay = layout(N_BLOCKS)
    obs_dim = 10 + 15 * N_BLOCKS
    replay = RolloutReplay(4 * T, T, obs_dim, lay.dim, 4)
    s = np.arange(T + 1)
    obs = np.zeros((4, T + 1, obs_dim), np.float32)
    obs[..., 0] = s
    achieved = np.broadcast_to(s[None, :, None], (4, T + 1, lay.dim)).astype(np.int8)
    replay.store(obs, achieved, np.full((4, lay.dim), -1, np.int8), np.zeros((4, T, 4), np.float32))
    return replay


@pytest.mark.parametrize("strategy", ["future", "final"])
def test_multi_criteria_relabels_per_object_from_one_future_time(strategy: str) -> None:
    lay = layout(N_BLOCKS)
    sampler = MultiCriteriaRelabeler(N_BLOCKS, strategy=strategy, k=1)
    batch = sampler.sample(_time_stamped_configuration_replay(), BATCH, np.random.default_rng(2))
    t = batch.obs[:, 0]
    relabelled = batch.goal != -1  # (B, D)
    selected = relabelled[:, lay.on_table_slice]  # on_table(i) concerns block i alone
    # each object independently with p = 0.5
    np.testing.assert_allclose(selected.mean(axis=0), 0.5, atol=0.015)
    assert (selected[:, 0] & selected[:, 1]).mean() == pytest.approx(0.25, abs=0.015)
    assert (~selected.any(axis=1)).mean() == pytest.approx(0.125, abs=0.01)
    # a pair predicate is relabelled when either of its objects is
    for i, j in lay.close_pairs:
        np.testing.assert_array_equal(relabelled[:, lay.close_index(i, j)], selected[:, i] | selected[:, j])
    for i, j in lay.above_pairs:
        np.testing.assert_array_equal(relabelled[:, lay.above_index(i, j)], selected[:, i] | selected[:, j])
    # all relabelled predicates of a sample come from one time in [t+1, T]
    values = np.where(relabelled, batch.goal, np.nan)
    any_relabelled = relabelled.any(axis=1)
    future_t = np.nanmax(values[any_relabelled], axis=1)
    np.testing.assert_array_equal(np.nanmin(values[any_relabelled], axis=1), future_t)
    assert (future_t >= t[any_relabelled] + 1).all() and (future_t <= T).all()
    if strategy == "final":
        assert (future_t == T).all()
    else:
        assert len(np.unique(future_t)) == T
    # incremental reward: block i is satisfied iff it was selected and the goal comes from t+1
    from_next = np.zeros(BATCH, bool)
    from_next[any_relabelled] = future_t == t[any_relabelled] + 1
    expected = (selected & from_next[:, None]).sum(axis=1).astype(np.float32)
    np.testing.assert_array_equal(batch.reward, expected)


def _stacking_rollout():
    """Two blocks, T = 4: apart, together, block 0 lifted, block 0 on block 1, held.

    Layout for 2 blocks: [close(0,1), above(0,1), above(1,0), on_table(0), on_table(1)].
    """
    achieved = np.array(
        [
            [-1, -1, -1, 1, 1],
            [1, -1, -1, 1, 1],
            [1, -1, -1, -1, 1],
            [1, 1, -1, -1, 1],
            [1, 1, -1, -1, 1],
        ],
        dtype=np.int8,
    )
    goal = np.array([1, -1, -1, 1, -1], dtype=np.int8)  # close, block 0 on the table, block 1 not
    replay = RolloutReplay(4, 4, 40, 5, 4)
    obs = np.zeros((1, 5, 40), np.float32)
    obs[0, :, 0] = np.arange(5)
    replay.store(obs, achieved[None], goal[None], np.zeros((1, 4, 4), np.float32))
    return replay, achieved, goal


@pytest.mark.parametrize(
    ("k", "reward", "expected_by_t"),
    [
        (0, "incremental", [1, 0, 0, 0]),  # original goal: only block 0 matches, only at ag_1
        (0, "sparse", [0, 0, 0, 0]),
        (1e9, "incremental", [0, 0, 2, 2]),  # both blocks relabelled with ag_T: matched from ag_3 on
        (1e9, "sparse", [0, 0, 1, 1]),
    ],
)
def test_multi_criteria_rewards_on_a_hand_built_stacking_rollout(k, reward, expected_by_t) -> None:
    replay, achieved, goal = _stacking_rollout()
    sampler = MultiCriteriaRelabeler(2, strategy="final", k=k, reward=reward)
    batch = sampler.sample(replay, 400, np.random.default_rng(3))
    t = batch.obs[:, 0].astype(int)
    assert set(t) == {0, 1, 2, 3}
    np.testing.assert_array_equal(batch.reward, np.asarray(expected_by_t, np.float32)[t])
    np.testing.assert_array_equal(batch.goal, np.broadcast_to(achieved[4] if k else goal, (400, 5)))
    np.testing.assert_array_equal(batch.original_goal, np.broadcast_to(goal, (400, 5)))
    np.testing.assert_array_equal(batch.final_achieved, np.broadcast_to(achieved[4], (400, 5)))
    np.testing.assert_array_equal(batch.next_achieved, achieved[t + 1])


def test_one_object_relabelled_takes_its_pair_predicates() -> None:
    """Block 1 alone selected: close(0,1), above(0,1), above(1,0), on_table(1) come from ag_T."""
    sampler = MultiCriteriaRelabeler(2, strategy="final", k=1)
    mask = sampler.predicate_mask(np.array([[False, True], [True, False], [False, False]]))
    np.testing.assert_array_equal(
        mask, [[True, True, True, False, True], [True, True, True, True, False], [False] * 5]
    )


def test_samplers_refuse_bad_input() -> None:
    replay, _, _ = _stacking_rollout()
    with pytest.raises(ValueError, match="3 blocks need 12"):
        MultiCriteriaRelabeler(3).sample(replay, 8, np.random.default_rng(0))
    with pytest.raises(TypeError, match="Generator"):
        MultiCriteriaRelabeler(2).sample(replay, 8, np.random.RandomState(0))
    with pytest.raises(ValueError, match="empty"):
        MultiCriteriaRelabeler(2).sample(RolloutReplay(8, 4, 40, 5, 4), 8, np.random.default_rng(0))
    with pytest.raises(ValueError, match="batch_size"):
        MultiCriteriaRelabeler(2).sample(replay, 0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="future"):
        MultiCriteriaRelabeler(2, strategy="episode")
    with pytest.raises(ValueError, match="k must be"):
        FutureRelabeler(DistanceReward(), k=-1)


def test_goal_statistics_counts_trivial_and_reaching_transitions() -> None:
    goal = np.array([[1, 1], [1, 1], [1, 1], [1, 1]], dtype=np.float32)
    achieved = np.array([[1, 1], [-1, 1], [-1, 1], [1, 1]], dtype=np.float32)
    next_achieved = np.array([[1, 1], [1, 1], [-1, 1], [1, -1]], dtype=np.float32)
    zeros = np.zeros((4, 1), dtype=np.float32)
    batch = TransitionBatch(zeros, achieved, goal, zeros, zeros[:, 0], zeros, next_achieved, goal, goal)
    stats = goal_statistics(batch)
    assert stats == {"her/trivial_share": 0.25, "her/positives_per_batch": 1.0}
