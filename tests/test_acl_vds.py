"""The ``acl-vds`` baseline: the TD-trained Q-ensemble, its batched goal scoring, and tiny real Fetch runs.

Runs use the small settings of tests/test_hme_trainer.py (2 blocks, 2 worlds, short rollouts, real MuJoCo
and torch); the goal-choice tests use real networks with hand-set weights.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from hme.agent.value_disagreement import QEnsemble, build_q_ensemble, candidate_q_values, vds_auxiliary
from hme.config.presets import resolve
from hme.rl.config import NetworkConfig, SACConfig
from hme.rl.networks import build_actor_critic
from hme.rl.normalizer import RunningNormalizer
from hme.rl.sac import NextPolicy, SACAgent, TensorBatch
from hme.train.run_dir import read_metrics
from hme.train.runner import resume_config, run
from test_hme_trainer import _comparable, _config

OBS, GOAL, ACTION = 6, 5, 4
FLAT = NetworkConfig(kind="flat", hidden=8, flat_layers=1)
GOAL_ENTRY = 2
"""The goal entry on which the hand-set ensemble disagrees."""


def _ensemble(network: NetworkConfig = FLAT, interval: int = 1) -> QEnsemble:
    return build_q_ensemble(
        network,
        obs_dim=OBS,
        goal_dim=GOAL,
        action_dim=ACTION,
        seed=0,
        polyak=0.9,
        target_update_interval=interval,
    )


def _agent(ensemble: QEnsemble | None = None) -> SACAgent:
    networks = build_actor_critic(FLAT, obs_dim=OBS, goal_dim=GOAL, action_dim=ACTION, seed=1)
    auxiliaries = [] if ensemble is None else [vds_auxiliary(ensemble, lr=1e-3)]
    return SACAgent(networks, SACConfig(), RunningNormalizer(OBS), auxiliaries=auxiliaries, seed=2)


def _hand_set(ensemble: QEnsemble, scales: tuple[float, ...] = (0.0, 10.0, -10.0)) -> None:
    """Member i's two heads give scales[i] * relu(goal[GOAL_ENTRY]), whatever the state and action: the
    members disagree exactly on goals whose entry GOAL_ENTRY is +1."""
    goal_column = OBS + GOAL + GOAL_ENTRY  # flat input: [obs, achieved, goal, action]
    with torch.no_grad():
        for critic, scale in zip(ensemble.members, scales, strict=True):
            for head in (critic.q1, critic.q2):
                for p in head.parameters():
                    p.zero_()
                head[0].weight[0, goal_column] = 1.0
                head[2].weight[0, 0] = scale


def _tensor_batch(rng: np.random.Generator, n: int, reward: float) -> TensorBatch:
    def t(*shape: int) -> torch.Tensor:
        return torch.as_tensor(rng.standard_normal(shape), dtype=torch.float32)

    goal = torch.as_tensor(rng.choice([-1.0, 1.0], size=(n, GOAL)), dtype=torch.float32)
    return TensorBatch(
        obs=t(n, OBS),
        achieved=goal,
        goal=goal,
        action=torch.tanh(t(n, ACTION)),
        reward=torch.full((n,), reward),
        next_obs=t(n, OBS),
        next_achieved=goal,
        original_goal=goal,
        final_achieved=goal,
    )


@pytest.mark.parametrize("scale", ["tiny", "paper"])
def test_preset_resolves_at_both_scales(scale: str) -> None:
    trainer = resolve("acl-vds", scale).trainer
    assert trainer.n_blocks == (2 if scale == "tiny" else 5)
    assert trainer.goals.kind == "acl-vds" and trainer.goals.needs_value_ensemble
    assert trainer.goals.vds_candidates == 1000 and trainer.goals.vds_temperature == 1.0
    assert math.isinf(trainer.queries.beta) and not trainer.goals.needs_lp  # never asks, no LP
    with pytest.raises(ValueError, match="vds_temperature"):
        resolve("acl-vds", "tiny", ["trainer.goals.vds_temperature=0"])


def test_td_targets_carry_the_reward_and_the_targets_follow_by_polyak() -> None:
    """The authors' VDS loss had no reward and frozen targets (docs/authors_code.md §8): here each member
    learns r + gamma (min Q'_i + soft term), so with gamma = 0 every member's value goes to the reward."""
    ensemble = _ensemble(interval=2)
    optimizer = torch.optim.Adam([p for p in ensemble.parameters() if p.requires_grad], lr=1e-2)
    batch = _tensor_batch(np.random.default_rng(0), 64, reward=3.0)
    no_discount = NextPolicy(batch.action, torch.zeros(64), gamma=0.0)
    initial_targets = [p.clone() for p in ensemble.targets.parameters()]
    for step in range(300):
        loss = ensemble.td_loss(batch, no_discount)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        ensemble.after_step()
        if step == 0:  # interval 2: no target step yet
            assert all(
                torch.equal(a, b) for a, b in zip(ensemble.targets.parameters(), initial_targets, strict=True)
            )
    with torch.no_grad():
        values = ensemble(batch.obs, batch.achieved, batch.goal, batch.action)
    assert values.shape == (3, 64) and float((values - 3.0).abs().mean()) < 0.15
    assert int(ensemble.steps) == 300
    assert all(
        not torch.equal(a, b) for a, b in zip(ensemble.targets.parameters(), initial_targets, strict=True)
    )
    discounted = NextPolicy(batch.action, torch.zeros(64), gamma=0.9)  # bootstraps on the targets' ~3
    with torch.no_grad():
        assert float(ensemble.td_loss(batch, discounted)) > float(ensemble.td_loss(batch, no_discount))


def test_members_differ_and_are_trained_and_checkpointed_by_the_agent() -> None:
    ensemble = _ensemble()
    first, second = (torch.cat([p.flatten() for p in m.parameters()]) for m in ensemble.members[:2])
    assert not torch.equal(first, second)  # each member its own initialisation
    agent = _agent(ensemble)
    before = [p.clone() for p in ensemble.parameters()]
    rng = np.random.default_rng(1)
    from hme.rl.her import TransitionBatch

    def batch() -> TransitionBatch:
        goal = rng.choice([-1.0, 1.0], size=(32, GOAL)).astype(np.float32)
        return TransitionBatch(
            obs=rng.standard_normal((32, OBS)).astype(np.float32),
            achieved=goal,
            goal=goal,
            action=rng.uniform(-1, 1, (32, ACTION)).astype(np.float32),
            reward=rng.integers(0, 3, 32).astype(np.float32),
            next_obs=rng.standard_normal((32, OBS)).astype(np.float32),
            next_achieved=goal,
            original_goal=goal,
            final_achieved=goal,
        )

    metrics = agent.update(batch())
    assert math.isfinite(metrics["aux/vds"]) and metrics["aux/vds"] > 0
    changed = [not torch.equal(a, b) for a, b in zip(ensemble.parameters(), before, strict=True)]
    assert all(changed)  # members by Adam, targets by their Polyak step
    state = agent.state_dict()
    assert int(state["auxiliaries"]["vds"]["module"]["steps"]) == 1
    other = _agent(_ensemble())
    other.load_state_dict(state)
    for a, b in zip(
        other.auxiliaries[0].module.state_dict().values(), ensemble.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b)


def test_candidate_values_are_one_batched_forward_of_every_world_and_candidate() -> None:
    ensemble = _ensemble()
    agent = _agent(ensemble)
    rng = np.random.default_rng(2)
    obs = rng.standard_normal((3, OBS)).astype(np.float32)
    achieved = rng.choice([-1, 1], size=(3, GOAL)).astype(np.int8)
    goals = rng.choice([-1, 1], size=(3, 5, GOAL)).astype(np.int8)
    values = candidate_q_values(agent, ensemble, obs, achieved, goals, chunk=4)  # chunks straddle worlds
    assert values.shape == (3, 3, 5) and values.dtype == np.float64
    for world in range(3):
        world_obs, world_achieved = np.repeat(obs[world][None], 5, 0), np.repeat(achieved[world][None], 5, 0)
        o, ag, g = agent.inputs(world_obs, world_achieved, goals[world])
        action = agent.act(world_obs, world_achieved, goals[world], deterministic=True)
        with torch.no_grad():
            expected = ensemble(o, ag, g, torch.as_tensor(action)).double().numpy()
        np.testing.assert_allclose(values[:, world], expected, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="goals"):
        candidate_q_values(agent, ensemble, obs, achieved, goals[0])


def _vds_social(temperature: float):
    from hme.agent.goal_memory import GoalMemory
    from hme.agent.learning_progress import ActiveQueryConfig, QueryProbability
    from hme.fetch.social import INDIVIDUAL, GoalSourceConfig, SocialConfig, SocialEpisodes

    memory = GoalMemory(GOAL, np.int8)
    goals = -np.ones((4, GOAL), dtype=np.int8)
    goals[2, GOAL_ENTRY] = 1  # the only goal the hand-set ensemble disagrees on
    goals[:, 0] = [-1, 1, -1, 1]
    goals[:, 1] = [-1, -1, 1, 1]
    memory.add_reached([10, 11, 12, 13], goals)
    social = SocialEpisodes(
        2,
        SocialConfig(),
        QueryProbability(ActiveQueryConfig(beta=math.inf)),
        memory,
        seed=0,
        goals=GoalSourceConfig(kind="acl-vds", vds_candidates=100, vds_temperature=temperature),
    )
    ensemble = _ensemble()
    _hand_set(ensemble)
    agent = _agent()
    social.ensemble_q = lambda o, ag, g: candidate_q_values(agent, ensemble, o, ag, g)
    social.allowed = True
    n = 200
    rng = np.random.default_rng(3)
    start = (rng.standard_normal((n, OBS)).astype(np.float32), -np.ones((n, GOAL), dtype=np.int8))
    chosen = social.start(n, episodes_so_far=100, start_states=start)
    assert all(phase == INDIVIDUAL for phase, _ in chosen) and social.counts["social_episodes"] == 0
    return np.array([key for _, key in chosen])


def test_goal_choice_follows_the_ensemble_disagreement() -> None:
    """Disagreement std([0, 10, -10]) = 8.2 on goal 12, 0 elsewhere: at temperature 1 the softmax picks
    it nearly always; at a high temperature the choice is close to uniform over the 4 known goals."""
    sharp = _vds_social(temperature=1.0)
    assert np.mean(sharp == 12) > 0.95
    flat = _vds_social(temperature=1e4)
    assert 0.1 < np.mean(flat == 12) < 0.45 and set(flat.tolist()) == {10, 11, 12, 13}


def test_acl_vds_goals_need_the_ensemble() -> None:
    from hme.agent.goal_memory import GoalMemory
    from hme.agent.learning_progress import ActiveQueryConfig, QueryProbability
    from hme.fetch.social import GoalSourceConfig, SocialConfig, SocialEpisodes

    memory = GoalMemory(GOAL, np.int8)
    memory.add_reached([1], -np.ones((1, GOAL), dtype=np.int8))
    social = SocialEpisodes(
        2,
        SocialConfig(),
        QueryProbability(ActiveQueryConfig(beta=math.inf)),
        memory,
        0,
        GoalSourceConfig(kind="acl-vds"),
    )
    social.allowed = True
    with pytest.raises(ValueError, match="ensemble"):
        social.start(1, 10)


def test_tiny_run_trains_the_ensemble_scores_goals_and_never_asks() -> None:
    from hme.fetch.trainer import FetchTrainer
    from hme.train.trainer import TrainerContext

    trainer = FetchTrainer(_config("acl-vds", 1), TrainerContext(None, logging.getLogger("test"), "cpu"))
    try:
        ensemble = trainer.agent.auxiliaries[0].module
        assert isinstance(ensemble, QEnsemble) and ensemble.size == 3
        assert type(ensemble.members[0]) is type(trainer.agent.critic)  # the agent's network kind
        before = [p.clone() for p in ensemble.parameters()]
        scored: list[tuple[int, ...]] = []
        score = trainer.social.ensemble_q

        def recording(obs: np.ndarray, achieved: np.ndarray, goals: np.ndarray) -> np.ndarray:
            scored.append(goals.shape)
            return score(obs, achieved, goals)

        trainer.social.ensemble_q = recording
        metrics = trainer.train_epoch(0)
    finally:
        trainer.close()
    assert math.isfinite(metrics["aux/vds"]) and metrics["aux/vds"] > 0
    assert all(not torch.equal(a, b) for a, b in zip(ensemble.parameters(), before, strict=True))
    assert int(ensemble.steps) == metrics["updates"]
    assert scored and all(shape[1:] == (1000, 5) for shape in scored)  # 1 000 candidates per world
    assert metrics["social_episodes"] == 0 and metrics["frontier_proposals"] == 0
    assert metrics["query_proba"] == 0.0 and "aux/competence" not in metrics


def test_resume_equals_uninterrupted_run(tmp_path: Path) -> None:
    """2 epochs in one go == 1 epoch + resume + 1 epoch: the ensemble, its targets and step count are in
    the agent's checkpoint."""
    whole = run(_config("acl-vds", 2), tmp_path / "whole", progress=False)
    split_dir = tmp_path / "split"
    run(_config("acl-vds", 1), split_dir, progress=False)
    run(resume_config(split_dir, epochs=2), split_dir, resume=True, progress=False)
    rows_whole = read_metrics(whole.paths.metrics)
    assert _comparable(read_metrics(split_dir / "metrics.csv")) == _comparable(rows_whole)
    assert rows_whole[-1]["aux/vds"] > 0 and rows_whole[-1]["social_fraction"] == 0.0
