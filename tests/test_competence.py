"""The competence estimator: labels, anchor goal, batched queries, SAC auxiliary, and a learning test."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hme.agent.competence import (
    CompetenceConfig,
    CompetenceEstimator,
    build_competence_estimator,
    competence_auxiliary,
    start_configuration,
    train_step,
)
from hme.goals.evaluation import evaluation_classes
from hme.rl.config import NetworkConfig, SACConfig
from hme.rl.her import MultiCriteriaRelabeler
from hme.rl.networks import build_actor_critic
from hme.rl.normalizer import RunningNormalizer
from hme.rl.replay import RolloutReplay
from hme.rl.sac import SACAgent, TensorBatch
from hme.semantics.configuration import Configuration
from hme.semantics.layout import configuration_dim, incremental_reward, layout

torch.set_num_threads(1)
STEPS = 300
QUERY_ATOL = 64 * float(np.finfo(np.float32).eps)
"""How far two float32 evaluations of the same competences may differ when they take other code paths
(chunks of 4 rows against 11, a tiled against an expanded start): the matrix kernels pick their blocking,
hence the order of every sum, from the row count and the CPU's vector width, and a sum of w float32
terms in another order may differ by up to about w ulps of its magnitude. Over the estimator's layers
(widths of 16 here) that stays well under 64 ulps of the output scale, [0, 1] (measured: at most 2 ulps
on an AVX-512 CPU, a relative 2.4e-6 on an AVX2 one). Absolute, not relative: the 'reward'
target's competence can be ~0, where a relative tolerance means nothing. A chunking bug (a wrong row
offset) moves values by ~0.1."""


def _random_configurations(rng: np.random.Generator, n: int, n_blocks: int) -> np.ndarray:
    return rng.choice(np.array([-1, 1], np.int8), size=(n, configuration_dim(n_blocks)))


def _impossible_goals(n_blocks: int) -> np.ndarray:
    """Configurations where two blocks are each above the other: never reached."""
    lay = layout(n_blocks)
    rows = []
    for i, j in lay.close_pairs:
        row = Configuration.coplanar(n_blocks).to_array().copy()
        row[[lay.above_index(i, j), lay.above_index(j, i), lay.close_index(i, j)]] = 1
        rows.append(row)
    return np.stack(rows)


@pytest.mark.parametrize("target", ["success", "reward"])
def test_labels_are_success_or_the_per_object_reward(target: str) -> None:
    rng = np.random.default_rng(0)
    estimator = CompetenceEstimator(3, CompetenceConfig(target=target, hidden=16))
    final = _random_configurations(rng, 64, 3)
    goal = np.where(rng.random((64, 1)) < 0.3, final, _random_configurations(rng, 64, 3))
    labels = estimator.labels(torch.as_tensor(final), torch.as_tensor(goal)).numpy()
    expected = (
        (final == goal).all(axis=1).astype(np.float32)
        if target == "success"
        else incremental_reward(final, goal)
    )
    np.testing.assert_array_equal(labels, expected)
    assert (expected == 0).any() and (expected > 0).any()  # both kinds of label occur


def test_the_loss_is_anchored_on_the_original_goal_not_the_relabelled_one() -> None:
    rng = np.random.default_rng(1)
    estimator = CompetenceEstimator(2, CompetenceConfig(hidden=16))
    fields = {name: torch.zeros(8, 1) for name in TensorBatch._fields}
    achieved, relabelled, original, final = (
        torch.as_tensor(_random_configurations(rng, 8, 2), dtype=torch.float32) for _ in range(4)
    )
    fields.update(achieved=achieved, goal=relabelled, original_goal=original, final_achieved=final)
    batch = TensorBatch(**fields)
    aux = competence_auxiliary(estimator)
    got = aux.loss(estimator, batch)
    assert torch.equal(got, estimator.loss(achieved, original, final))
    assert not torch.equal(got, estimator.loss(achieved, relabelled, final))
    assert aux.name == "competence" and aux.lr == estimator.config.lr


def test_queries_are_batched_chunked_and_in_unit_interval(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(2)
    goals = _random_configurations(rng, 11, 3)
    start = start_configuration(3)
    assert start.tolist() == [-1, -1, -1, -1, -1, -1, -1, -1, -1, 1, 1, 1]  # coplanar, not all -1
    for target in ("success", "reward"):
        estimator = build_competence_estimator(12, CompetenceConfig(target=target, hidden=16), seed=3)
        whole = estimator.competence(goals, start)
        monkeypatch.setattr("hme.agent.competence.QUERY_CHUNK", 4)
        np.testing.assert_allclose(estimator.competence(goals, start), whole, rtol=0, atol=QUERY_ATOL)
        monkeypatch.undo()
        raw = estimator(
            torch.as_tensor(np.tile(start, (11, 1)), dtype=torch.float32), torch.as_tensor(goals).float()
        )
        direct = estimator.to_competence(raw).detach().numpy()
        np.testing.assert_allclose(whole, direct, rtol=0, atol=QUERY_ATOL)
        assert whole.shape == (11,) and ((whole >= 0) & (whole <= 1)).all()
    with pytest.raises(ValueError, match=r"goals must have shape \(G, 12\)"):
        estimator.competence(goals[:, :5], start)
    with pytest.raises(ValueError, match=r"start_configuration must have shape \(12,\)"):
        estimator.competence(goals, start[:5])
    same_seed = [build_competence_estimator(12, seed=5).competence(goals, start) for _ in range(2)]
    np.testing.assert_array_equal(*same_seed)


def test_trains_as_a_sac_auxiliary_and_checkpoints() -> None:
    rng = np.random.default_rng(4)
    n_blocks, goal_dim, obs_dim = 2, configuration_dim(2), 10 + 15 * 2
    replay = RolloutReplay(100, 10, obs_dim, goal_dim, 4)
    achieved = _random_configurations(rng, 8 * 11, n_blocks).reshape(8, 11, goal_dim)
    obs = rng.normal(size=(8, 11, obs_dim)).astype(np.float32)
    replay.store(obs, achieved, achieved[:, -1], rng.uniform(-1, 1, (8, 10, 4)).astype(np.float32))
    batch = MultiCriteriaRelabeler(n_blocks, strategy="future", k=1).sample(replay, 32, rng)

    def agent() -> SACAgent:
        nets = build_actor_critic(
            NetworkConfig(kind="relation", hidden=16),
            obs_dim=obs_dim,
            goal_dim=goal_dim,
            action_dim=4,
            seed=0,
        )
        estimator = build_competence_estimator(goal_dim, CompetenceConfig(hidden=16), seed=0)
        return SACAgent(
            nets,
            SACConfig(batch_size=32),
            RunningNormalizer(obs_dim),
            auxiliaries=[competence_auxiliary(estimator)],
        )

    first = agent()
    before = [p.clone() for p in first.auxiliaries[0].module.parameters()]
    metrics = first.update(batch)
    assert np.isfinite(metrics["aux/competence"])
    after = list(first.auxiliaries[0].module.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))
    second = agent()
    second.load_state_dict(first.state_dict())
    goals = _random_configurations(rng, 5, n_blocks)
    start = start_configuration(n_blocks)
    np.testing.assert_array_equal(
        first.auxiliaries[0].module.competence(goals, start),
        second.auxiliaries[0].module.competence(goals, start),
    )


@pytest.mark.parametrize("target", ["success", "reward"])
def test_learns_to_separate_easy_from_impossible_goals(target: str) -> None:
    """Synthetic rollouts from the coplanar start: coplanar goals (C1, C2) are reached 90 % of the time,
    goals with two blocks above each other never; the estimator must rank every easy goal above every
    impossible one and put them on either side of 0.5 (measured over 4 draws of data and initialisation:
    easy goals at least 0.74, impossible ones at most 0.36, for either target)."""
    n_blocks = 3
    rng = np.random.default_rng(5)
    classes = evaluation_classes(n_blocks)
    easy = np.concatenate([classes["C1"], classes["C2"]])
    impossible = _impossible_goals(n_blocks)
    start = start_configuration(n_blocks)
    estimator = CompetenceEstimator(n_blocks, CompetenceConfig(target=target, hidden=64), seed=0)
    optimizer = torch.optim.Adam(estimator.parameters(), lr=estimator.config.lr)
    batch = 128
    for _ in range(STEPS):
        pick_easy = rng.random(batch) < 0.5
        goal = np.where(
            pick_easy[:, None],
            easy[rng.integers(0, len(easy), batch)],
            impossible[rng.integers(0, len(impossible), batch)],
        )
        reached = pick_easy & (rng.random(batch) < 0.9)
        final = np.where(reached[:, None], goal, start)
        # ag_t: the start or the final configuration (a transition from somewhere in the rollout)
        achieved = np.where((rng.random(batch) < 0.5)[:, None], start, final)
        train_step(estimator, optimizer, achieved, goal, final)
    easy_c = estimator.competence(easy, start)
    impossible_c = estimator.competence(impossible, start)
    assert easy_c.min() > 0.5 > impossible_c.max(), (easy_c, impossible_c)
