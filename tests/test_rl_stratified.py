"""Outcome-stratified replay: the draw's weighting, its determinism, strata after overwrites and loads."""

from __future__ import annotations

import numpy as np
import pytest

from hme.config.presets import resolve
from hme.config.run import ConfigError
from hme.rl.her import MultiCriteriaRelabeler
from hme.rl.replay import RolloutReplay
from hme.rl.stratified import StratifiedRollouts


def _replay(finals: list[int], capacity: int = 400) -> RolloutReplay:
    """Rollouts of 4 steps whose final achieved goal's first entry is ``finals[i]`` (the stratum)."""
    replay = RolloutReplay(capacity, 4, 3, 2, 1)
    n = len(finals)
    achieved = np.zeros((n, 5, 2), dtype=np.int8)
    achieved[:, -1, 0] = finals
    replay.store(
        np.zeros((n, 5, 3), np.float32), achieved, np.zeros((n, 2), np.int8), np.zeros((n, 4, 1), np.float32)
    )
    return replay


def _first(final: np.ndarray) -> np.ndarray:
    return final[:, 0].astype(np.int64)


@pytest.mark.parametrize(("power", "share"), [(0.0, 0.5), (1.0, 0.1), (0.5, 1 / (1 + 3))])
def test_strata_are_weighted_by_count_to_the_power(power: float, share: float) -> None:
    replay = _replay([1] * 9 + [0] * 81)  # 9 rollouts in stratum 1, 81 in stratum 0; stratum 2 empty
    strata = StratifiedRollouts(replay, _first, 3, power)
    strata.refresh()
    slots = strata.draw(20_000, np.random.default_rng(0))
    assert np.isclose((slots < 9).mean(), share, atol=0.015)  # +-4 sd of 20 000 draws
    assert set(np.unique(slots[slots < 9]).tolist()) == set(range(9))  # uniform within a stratum
    again = StratifiedRollouts(replay, _first, 3, power)
    again.refresh()
    assert np.array_equal(
        again.draw(500, np.random.default_rng(7)), strata.draw(500, np.random.default_rng(7))
    )


def test_overwritten_slots_take_the_new_rollouts_stratum() -> None:
    replay = _replay([1] * 10, capacity=40)  # 10 slots, all stratum 1
    strata = StratifiedRollouts(replay, _first, 2)
    strata.refresh()
    achieved = np.zeros((4, 5, 2), dtype=np.int8)
    replay.store(
        np.zeros((4, 5, 3), np.float32), achieved, np.zeros((4, 2), np.int8), np.zeros((4, 4, 1), np.float32)
    )
    strata.observe_store(4)
    assert strata.counts().tolist() == [4, 6]
    rebuilt = StratifiedRollouts(replay, _first, 2)
    rebuilt.refresh()
    assert np.array_equal(rebuilt.strata[: replay.size], strata.strata[: replay.size])
    slots = strata.draw(4000, np.random.default_rng(1))
    assert np.isclose(np.isin(slots, replay.newest_slots(4)).mean(), 0.5, atol=0.04)


def test_relabeler_draws_through_the_strata_only_when_set() -> None:
    relabeler = MultiCriteriaRelabeler(2)
    replay_fetch = RolloutReplay(4000, 4, 40, 5, 4)
    rng = np.random.default_rng(3)
    achieved = np.where(rng.random((100, 5, 5)) < 0.5, 1, -1).astype(np.int8)
    replay_fetch.store(
        rng.normal(size=(100, 5, 40)).astype(np.float32),
        achieved,
        achieved[:, -1],
        rng.uniform(-1, 1, (100, 4, 4)).astype(np.float32),
    )
    plain = relabeler.sample(replay_fetch, 64, np.random.default_rng(0))
    strata = StratifiedRollouts(replay_fetch, lambda f: (f[:, 0] > 0).astype(np.int64), 2)
    strata.refresh()
    relabeler.rollouts = strata
    stratified = relabeler.sample(replay_fetch, 64, np.random.default_rng(0))
    assert not np.array_equal(plain.obs, stratified.obs)
    relabeler.rollouts = None
    assert np.array_equal(relabeler.sample(replay_fetch, 64, np.random.default_rng(0)).obs, plain.obs)


def test_bad_settings_are_refused() -> None:
    replay = _replay([0])
    with pytest.raises(ValueError, match=r"power must be in \[0, 1\]"):
        StratifiedRollouts(replay, _first, 2, power=2.0)
    strata = StratifiedRollouts(replay, lambda f: f[:, 0].astype(np.int64) + 5, 2)
    with pytest.raises(ValueError, match=r"strata in 0\.\.1"):
        strata.refresh()
    with pytest.raises(ConfigError, match="mazes have none"):
        resolve("maze-four-rooms-p10", "tiny", ["trainer.replay.stratified=true"])
    with pytest.raises(ConfigError, match="stratum_power"):
        resolve("individual", "tiny", ["trainer.replay.stratum_power=1.5"])
