"""Data-parallel SAC updates (``trainer.learners``): the summed update is the one-learner update up to
rounding, the replicas stay equal bit for bit, runs repeat, and failures are reported, not hung on."""

from __future__ import annotations

import logging
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import torch

from fetch_settings import SMALL_FETCH, SMALL_HME, comparable_rows
from hme.config.presets import resolve
from hme.config.run import ConfigError
from hme.rl.config import NetworkConfig, SACConfig
from hme.rl.data_parallel import DataParallelUpdates, shard_rows
from hme.rl.her import MultiCriteriaRelabeler, TransitionBatch
from hme.rl.networks import build_actor_critic
from hme.rl.normalizer import RunningNormalizer
from hme.rl.replay import RolloutReplay
from hme.rl.sac import SACAgent
from hme.semantics.layout import configuration_dim
from hme.train.run_dir import read_metrics
from hme.train.runner import run

N_BLOCKS = 2
OBS_DIM = 10 + 15 * N_BLOCKS
GOAL_DIM = configuration_dim(N_BLOCKS)
BATCH = 96


def build_agent(seed: int = 1, auto_alpha: bool = True) -> SACAgent:
    """A small GNN agent; module level, so a learner process can build its replica from it."""
    torch.set_num_threads(1)
    nets = build_actor_critic(
        NetworkConfig(kind="gnn", hidden=32), obs_dim=OBS_DIM, goal_dim=GOAL_DIM, action_dim=4, seed=seed
    )
    normalizer = RunningNormalizer(OBS_DIM)
    normalizer.update(np.random.default_rng(9).normal(size=(100, OBS_DIM)))
    config = SACConfig(batch_size=BATCH, auto_alpha=auto_alpha)
    return SACAgent(nets, config, normalizer, seed=seed)


def failing_build() -> SACAgent:
    raise RuntimeError("replica construction failed on purpose")


def _batches(n: int) -> list[TransitionBatch]:
    rng = np.random.default_rng(0)
    replay = RolloutReplay(400, 10, OBS_DIM, GOAL_DIM, 4)
    achieved = rng.choice(np.array([-1, 1], np.int8), size=(8, 11, GOAL_DIM))
    obs = rng.normal(size=(8, 11, OBS_DIM)).astype(np.float32)
    replay.store(obs, achieved, achieved[:, -1], rng.uniform(-1, 1, (8, 10, 4)).astype(np.float32))
    sampler = MultiCriteriaRelabeler(N_BLOCKS, strategy="future", k=1)
    return [sampler.sample(replay, BATCH, rng) for _ in range(n)]


def _tensors(agent: SACAgent) -> dict[str, torch.Tensor]:
    modules = {"actor": agent.actor, "critic": agent.critic, "target": agent.critic_target}
    named = {f"{m}.{k}": v for m, module in modules.items() for k, v in module.state_dict().items()}
    return {**named, "log_alpha": agent.log_alpha.detach()}


def test_shard_rows_cover_the_batch_once() -> None:
    for batch, learners in ((96, 2), (97, 3), (5, 5)):
        rows = [shard_rows(batch, learners, r) for r in range(learners)]
        covered = np.concatenate([np.arange(batch)[s] for s in rows])
        assert covered.tolist() == list(range(batch))
    with pytest.raises(ValueError, match="cannot be shared by 4 learners"):
        shard_rows(3, 4, 0)
    with pytest.raises(ValueError, match="rank"):
        shard_rows(8, 2, 2)


@pytest.mark.parametrize("learners", [2, 3])
def test_summed_update_is_the_one_learner_update_and_replicas_agree(learners: int) -> None:
    batches = _batches(3)
    single, parallel = build_agent(), build_agent()
    updates = DataParallelUpdates(parallel, learners, partial(build_agent))
    try:
        for i, batch in enumerate(batches):
            if i in (0, 2):  # two runs of updates, with acting before each (it draws from the generator)
                for agent in (single, parallel):
                    agent.act(batch.obs[:5], batch.achieved[:5], batch.goal[:5])
                updates.begin(2 if i == 0 else 1)
            expected, got = single.update(batch), updates.update(batch)
            assert expected.keys() == got.keys()
            for key in expected:  # the weighted sum of per-learner means is the full batch's mean
                assert got[key] == pytest.approx(expected[key], rel=1e-5, abs=1e-6), (i, key)
            if i == 0:  # one step from the same weights: the same parameters up to rounding
                a, b = _tensors(single), _tensors(parallel)
                for name in a:
                    scale = float(a[name].abs().max()) + 1e-8
                    assert float((a[name] - b[name]).abs().max()) <= 1e-4 * scale, name
        replicas = updates.replica_states()
        main = parallel.state_dict()
        assert len(replicas) == learners - 1
        for replica in replicas:  # the same summed gradients everywhere: the same bits everywhere
            for section in ("actor", "critic", "critic_target"):
                assert all(torch.equal(replica[section][k], main[section][k]) for k in main[section])
            assert torch.equal(replica["log_alpha"], main["log_alpha"])
            assert torch.equal(replica["generator"], main["generator"])  # every learner drew the full noise
            assert replica["updates"] == main["updates"] == len(batches)
    finally:
        updates.close()


def test_replicas_take_a_loaded_state_before_the_next_update() -> None:
    batches = _batches(4)
    reference = build_agent()
    for batch in batches[:2]:
        reference.update(batch)
    agent = build_agent()
    updates = DataParallelUpdates(agent, 2, partial(build_agent))
    try:
        updates.begin(1)
        updates.update(batches[0])
        agent.load_state_dict(reference.state_dict())  # e.g. a resumed checkpoint
        updates.invalidate()
        updates.begin(2)
        for batch in batches[2:]:
            updates.update(batch)
        replica = updates.replica_states()[0]
        main = agent.state_dict()
        assert replica["updates"] == main["updates"] == 4
        assert all(torch.equal(replica["critic"][k], main["critic"][k]) for k in main["critic"])
    finally:
        updates.close()


def test_a_failing_learner_process_is_reported() -> None:
    updates = DataParallelUpdates(build_agent(), 2, failing_build)
    try:
        updates.begin(1)
        with pytest.raises(RuntimeError, match="failed on purpose"):
            updates.update(_batches(1)[0])
    finally:
        updates.close()


def test_misuse_is_refused() -> None:
    agent = build_agent()
    with pytest.raises(ValueError, match="learners must be an integer >= 2"):
        DataParallelUpdates(agent, 1, partial(build_agent))
    updates = DataParallelUpdates(agent, 2, partial(build_agent))
    try:
        with pytest.raises(RuntimeError, match="without begin"):
            updates.update(_batches(1)[0])
        updates.begin(1)
        with pytest.raises(RuntimeError, match="not run before"):
            updates.begin(1)
    finally:
        updates.close()


def test_learners_option_is_validated() -> None:
    assert resolve("individual", "tiny").trainer.learners == 1
    with pytest.raises(ConfigError, match="learners"):
        resolve("individual", "tiny", ["trainer.learners=0"])
    with pytest.raises(ConfigError, match="at most 32 learners"):
        resolve("individual", "tiny", [*SMALL_FETCH, "trainer.learners=33"])
    from hme.fetch.trainer import FetchTrainer
    from hme.train.trainer import TrainerContext

    config = resolve("individual", "tiny", [*SMALL_FETCH, "trainer.learners=2"], seed=0, epochs=1)
    with pytest.raises(ValueError, match=r"set trainer\.learners=1"):
        FetchTrainer(config, TrainerContext(None, logging.getLogger("test"), "cuda"))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("preset", "small"), [("individual", SMALL_FETCH), ("hme-50", SMALL_HME)], ids=["individual", "hme-50"]
)
def test_two_learner_runs_repeat_and_differ_from_one_learner(
    preset: str, small: list[str], tmp_path: Path
) -> None:
    def rows(name: str, learners: int) -> list[dict[str, float]]:
        config = resolve(preset, "tiny", [*small, f"trainer.learners={learners}"], seed=3, epochs=2)
        return comparable_rows(read_metrics(run(config, tmp_path / name, progress=False).paths.metrics))

    a, b, one = rows("a", 2), rows("b", 2), rows("one", 1)
    assert a == b
    assert a[-1]["updates"] == one[-1]["updates"] > 0
    assert a[-1]["env_steps"] == one[-1]["env_steps"]
    assert a[-1]["loss/critic"] != one[-1]["loss/critic"]  # other float sums
    assert a[-1]["loss/critic"] == pytest.approx(one[-1]["loss/critic"], rel=0.5)
