"""Replay ring buffer: wrap-around, checkpoint round trip, memory sizes, input checks; the normaliser."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hme.rl.normalizer import RunningNormalizer
from hme.rl.replay import RolloutReplay, available_memory_bytes

T, OBS, AG, ACT = 3, 4, 5, 2


def _rollouts(first_id: int, count: int):
    """Rollouts whose every entry carries its id, so slots can be identified."""
    ids = np.arange(first_id, first_id + count)
    obs = np.broadcast_to(ids[:, None, None], (count, T + 1, OBS)).astype(np.float32)
    achieved = np.broadcast_to(ids[:, None, None] % 100, (count, T + 1, AG)).astype(np.int8)
    goal = np.broadcast_to(ids[:, None] % 100, (count, AG)).astype(np.int8)
    action = np.broadcast_to(ids[:, None, None], (count, T, ACT)).astype(np.float32)
    return obs, achieved, goal, action


def _buffer(capacity_rollouts: int = 4) -> RolloutReplay:
    return RolloutReplay(capacity_rollouts * T + (T - 1), T, OBS, AG, ACT)


def _ids(replay: RolloutReplay) -> list[int]:
    return [int(x) for x in replay.arrays().obs[:, 0, 0]]


def test_capacity_rounds_down_to_whole_rollouts() -> None:
    replay = _buffer(4)
    assert replay.capacity == 4 and replay.size == 0 and replay.n_transitions == 0


def test_ring_buffer_wraps_around_oldest_first() -> None:
    replay = _buffer(4)
    replay.store(*_rollouts(0, 3))
    assert _ids(replay) == [0, 1, 2] and replay.n_transitions == 3 * T
    replay.store(*_rollouts(3, 3))  # 3 fills the last slot, 4 and 5 overwrite 0 and 1
    assert _ids(replay) == [4, 5, 2, 3]
    assert [int(replay.arrays().obs[s, 0, 0]) for s in replay.newest_slots(4)] == [2, 3, 4, 5]
    assert replay.size == 4 and replay.rollouts_stored == 6
    arrays = replay.arrays()
    assert arrays.obs.shape == (4, T + 1, OBS) and arrays.action.shape == (4, T, ACT)
    assert arrays.achieved.dtype == np.int8 and arrays.goal.shape == (4, AG)


def test_storing_more_than_capacity_keeps_the_newest() -> None:
    replay = _buffer(4)
    replay.store(*_rollouts(0, 1))
    replay.store(*_rollouts(10, 6))
    assert sorted(_ids(replay)) == [12, 13, 14, 15]
    assert [int(replay.arrays().obs[s, 0, 0]) for s in replay.newest_slots(4)] == [12, 13, 14, 15]
    assert replay.rollouts_stored == 7


def test_state_dict_round_trip_is_exact() -> None:
    a = _buffer(4)
    a.store(*_rollouts(0, 5))
    b = _buffer(4)
    b.store(*_rollouts(50, 2))
    b.load_state_dict(a.state_dict())
    for x, y in zip(a.arrays(), b.arrays(), strict=True):
        np.testing.assert_array_equal(x, y)
    a.store(*_rollouts(7, 2))
    b.store(*_rollouts(7, 2))
    assert _ids(a) == _ids(b) and a.rollouts_stored == b.rollouts_stored
    # loading a smaller state clears the slots it does not fill
    c = _buffer(4)
    c.store(*_rollouts(0, 1))
    b.load_state_dict(c.state_dict())
    assert b.size == 1 and _ids(b) == [0]
    with pytest.raises(ValueError, match="does not match"):
        RolloutReplay(40, 4, OBS, AG, ACT).load_state_dict(a.state_dict())


def test_float_achieved_goals_for_mazes() -> None:
    replay = RolloutReplay(100, 20, 6, 2, 2, achieved_dtype=np.float32)
    obs = np.zeros((2, 21, 6), np.float32)
    achieved = np.linspace(0, 1, 2 * 21 * 2, dtype=np.float32).reshape(2, 21, 2)
    replay.store(obs, achieved, np.array([[0.25, 0.5], [1.5, 2.0]]), np.zeros((2, 20, 2), np.float32))
    np.testing.assert_array_equal(replay.arrays().achieved, achieved)
    assert replay.arrays().goal.dtype == np.float32


def test_one_million_transitions_of_five_blocks_fit_in_half_a_gigabyte() -> None:
    for horizon in (40, 200):  # the paper's rollouts and the authors' episodes
        nbytes = RolloutReplay.estimate_nbytes(1_000_000, horizon, obs_dim=85, achieved_dim=35, action_dim=4)
        assert nbytes <= 0.5e9, (horizon, nbytes)
    # the estimate is what a buffer really allocates
    replay = RolloutReplay(400, 40, 85, 35, 4)
    allocated = sum(a.nbytes for a in (replay._obs, replay._achieved, replay._goal, replay._action))
    assert replay.nbytes == allocated == RolloutReplay.estimate_nbytes(400, 40, 85, 35, 4)


def test_refuses_a_buffer_larger_than_memory() -> None:
    available = available_memory_bytes()
    assert available is not None and available > 0
    with pytest.raises(MemoryError, match=r"needs .* GiB but only .* GiB"):
        RolloutReplay(10**13, 40, 85, 35, 4)


def test_bad_inputs_are_refused() -> None:
    replay = _buffer(4)
    obs, achieved, goal, action = _rollouts(0, 2)
    with pytest.raises(ValueError, match=r"action must have shape \(2, 3, 2\)"):
        replay.store(obs, achieved, goal, action[:, :2])
    with pytest.raises(ValueError, match="cannot represent"):
        replay.store(obs, achieved.astype(np.float32) + 0.5, goal, action)
    bad_obs = obs.copy()
    bad_obs[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        replay.store(bad_obs, achieved, goal, action)
    with pytest.raises(ValueError, match="at least one rollout"):
        RolloutReplay(2, 3, OBS, AG, ACT)
    assert replay.size == 0


# ------------------------------------------------------------------------------------- normaliser
def test_normalizer_matches_numpy_statistics_whatever_the_split() -> None:
    rng = np.random.default_rng(0)
    data = rng.normal(loc=[0.0, 3.0, -2.0], scale=[1.0, 0.001, 4.0], size=(1000, 3))
    whole, parts = RunningNormalizer(3), RunningNormalizer(3)
    whole.update(data)
    for chunk in np.array_split(data, [1, 7, 300, 301]):
        parts.update(chunk)
    np.testing.assert_allclose(whole.mean, data.mean(0), rtol=1e-6)
    np.testing.assert_allclose(parts.mean, data.mean(0), rtol=1e-6)
    expected_std = np.maximum(data.std(0), 0.01)  # eps bounds the tiny std
    np.testing.assert_allclose(parts.std, expected_std, rtol=1e-5)
    assert parts.std[1] == pytest.approx(0.01)


def test_normalizer_clips_and_agrees_between_numpy_and_torch() -> None:
    norm = RunningNormalizer(2, eps=0.01, clip=5.0)
    np.testing.assert_array_equal(norm.normalize(np.array([[1.0, -2.0]])), [[1.0, -2.0]])  # identity at first
    norm.update(np.array([[0.0, 0.0], [2.0, 2.0]]))
    x = np.array([[1.0, 100.0], [-50.0, 1.5]], dtype=np.float32)
    out = norm.normalize(x)
    np.testing.assert_allclose(out, [[0.0, 5.0], [-5.0, 0.5]])
    np.testing.assert_allclose(norm.normalize_torch(torch.as_tensor(x)).numpy(), out)
    unclipped = RunningNormalizer(2, clip=None)
    unclipped.update(np.array([[0.0, 0.0], [2.0, 2.0]]))
    assert unclipped.normalize(x)[0, 1] == pytest.approx(99.0)


def test_normalizer_state_dict_round_trip_is_exact() -> None:
    rng = np.random.default_rng(1)
    a = RunningNormalizer(4)
    a.update(rng.normal(size=(50, 4)))
    b = RunningNormalizer(4)
    b.load_state_dict(a.state_dict())
    extra = rng.normal(size=(20, 4))
    a.update(extra)
    b.update(extra)
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.std, b.std)
    assert a.count == b.count == 70
    with pytest.raises(ValueError, match="size 4"):
        RunningNormalizer(3).load_state_dict(a.state_dict())
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 4\)"):
        a.update(np.zeros((2, 3)))
