"""SAC: a real learning test (flat SAC + HER on a point-mass reach), determinism, checkpoints, options."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from hme.rl.config import NetworkConfig, SACConfig
from hme.rl.her import DistanceReward, FutureRelabeler, MultiCriteriaRelabeler, TransitionBatch
from hme.rl.networks import build_actor_critic
from hme.rl.normalizer import RunningNormalizer
from hme.rl.replay import RolloutReplay
from hme.rl.sac import AuxiliaryLoss, SACAgent, TensorBatch
from hme.semantics.layout import configuration_dim, incremental_reward

torch.set_num_threads(1)

# ------------------------------------------------------------------------- point-mass reach task
HORIZON, STEP, RADIUS, N_ENVS = 20, 0.15, 0.1, 16


def _point_mass_rollouts(agent: SACAgent, rng: np.random.Generator, deterministic: bool):
    """N_ENVS rollouts of a 2-D point in [-1, 1]^2 (pos += 0.15 a), goals uniform in the box."""
    pos = rng.uniform(-1, 1, (N_ENVS, 2)).astype(np.float32)
    goal = rng.uniform(-1, 1, (N_ENVS, 2)).astype(np.float32)
    obs = np.zeros((N_ENVS, HORIZON + 1, 2), np.float32)
    actions = np.zeros((N_ENVS, HORIZON, 2), np.float32)
    obs[:, 0] = pos
    for t in range(HORIZON):
        actions[:, t] = agent.act(pos, pos, goal, deterministic=deterministic)
        pos = np.clip(pos + STEP * actions[:, t], -1, 1).astype(np.float32)
        obs[:, t + 1] = pos
    success = np.linalg.norm(pos - goal, axis=1) <= RADIUS
    return obs, goal, actions, success


def _success_rate(agent: SACAgent) -> float:
    rng = np.random.default_rng(1000)  # the same 128 evaluation goals for every agent
    return float(np.mean([_point_mass_rollouts(agent, rng, True)[3] for _ in range(8)]))


def _point_mass_agent(seed: int) -> SACAgent:
    config = NetworkConfig(kind="flat", hidden=64, use_achieved=False)
    nets = build_actor_critic(config, obs_dim=2, goal_dim=2, action_dim=2, seed=seed)
    return SACAgent(nets, SACConfig(gamma=0.9), RunningNormalizer(2), RunningNormalizer(2), seed=seed)


def _train_point_mass(
    k: float, cycles: int = 40, updates: int = 20, seed: int = 0, gaps: list[float] | None = None
) -> tuple[float, float]:
    """(untrained, trained) success rates; ``gaps`` receives q/action_gap before and after training."""
    rng = np.random.default_rng(seed)
    agent = _point_mass_agent(seed)
    replay = RolloutReplay(100_000, HORIZON, 2, 2, 2, achieved_dtype=np.float32)
    sampler = FutureRelabeler(DistanceReward(RADIUS), strategy="future", k=k)
    untrained = _success_rate(agent)
    probe = None
    for cycle in range(cycles):
        obs, goal, actions, _ = _point_mass_rollouts(agent, rng, deterministic=False)
        replay.store(obs, obs, goal, actions)
        agent.obs_normalizer.update(obs)
        agent.goal_normalizer.update(obs)
        if cycle == 0:
            probe = sampler.sample(replay, 256, np.random.default_rng(99))
            if gaps is not None:
                gaps.append(agent.action_gap(probe)["q/action_gap"])
        for _ in range(updates):
            agent.update(sampler.sample(replay, agent.config.batch_size, rng))
    if gaps is not None:
        gaps.append(agent.action_gap(probe)["q/action_gap"])
    return untrained, _success_rate(agent)


@pytest.mark.slow
def test_flat_sac_her_learns_point_mass_reach() -> None:
    """800 updates reach ~1.0 success (untrained ~0.01); without relabelling the same budget stays near 0.

    Seed 0 runs; the thresholds hold with wide margins over seeds (measured, seeds 0, 1, 2: trained 0.97,
    0.98, 0.98; without relabelling 0.008, 0.016, 0.0; action gap 0.008 -> 0.73, 0.023 -> 0.65,
    0.002 -> 0.73), so another CPU's rounding cannot flip them."""
    gaps: list[float] = []
    untrained, trained = _train_point_mass(k=4, gaps=gaps)
    assert untrained < 0.1
    # A critic that learned what actions do prefers the policy's action to random ones.
    assert abs(gaps[0]) < 0.05 < gaps[1], gaps
    assert trained >= 0.8, f"success rate {trained:.2f} after training (untrained {untrained:.2f})"
    _, without_her = _train_point_mass(k=0)
    assert without_her < trained - 0.5, (without_her, trained)


# ----------------------------------------------------------------------------------- GNN agents
N_BLOCKS = 2
OBS_DIM = 10 + 15 * N_BLOCKS
GOAL_DIM = configuration_dim(N_BLOCKS)


def _configuration_batches(n: int, seed: int = 0) -> list[TransitionBatch]:
    rng = np.random.default_rng(seed)
    replay = RolloutReplay(400, 10, OBS_DIM, GOAL_DIM, 4)
    achieved = rng.choice(np.array([-1, 1], np.int8), size=(8, 11, GOAL_DIM))
    obs = rng.normal(size=(8, 11, OBS_DIM)).astype(np.float32)
    replay.store(obs, achieved, achieved[:, -1], rng.uniform(-1, 1, (8, 10, 4)).astype(np.float32))
    sampler = MultiCriteriaRelabeler(N_BLOCKS, strategy="future", k=1)
    return [sampler.sample(replay, 64, rng) for _ in range(n)]


def _gnn_agent(seed: int, kind: str = "gnn", **sac) -> SACAgent:
    nets = build_actor_critic(
        NetworkConfig(kind=kind, hidden=32), obs_dim=OBS_DIM, goal_dim=GOAL_DIM, action_dim=4, seed=seed
    )
    normalizer = RunningNormalizer(OBS_DIM)
    normalizer.update(np.random.default_rng(9).normal(size=(100, OBS_DIM)))
    return SACAgent(nets, SACConfig(batch_size=64, **sac), normalizer, seed=seed)


def _parameters(agent: SACAgent) -> list[torch.Tensor]:
    return [
        p.detach().clone() for m in (agent.actor, agent.critic, agent.critic_target) for p in m.parameters()
    ]


@pytest.mark.parametrize("kind", ["gnn", "relation", "flat"])
def test_same_seed_gives_identical_parameters(kind: str) -> None:
    batches = _configuration_batches(4)
    a, b, c = _gnn_agent(1, kind), _gnn_agent(1, kind), _gnn_agent(2, kind)
    for batch in batches:
        ma, mb = a.update(batch), b.update(batch)
        assert ma == mb
        c.update(batch)
    assert all(torch.equal(x, y) for x, y in zip(_parameters(a), _parameters(b), strict=True))
    assert not all(torch.equal(x, y) for x, y in zip(_parameters(a), _parameters(c), strict=True))


def test_state_dict_resumes_bit_for_bit() -> None:
    batches = _configuration_batches(5)
    a = _gnn_agent(1, auto_alpha=True)
    for batch in batches[:3]:
        a.update(batch)
    state = a.state_dict()
    b = _gnn_agent(7, auto_alpha=True)  # different seed: everything must come from the state
    b.load_state_dict(state)
    for batch in batches[3:]:
        assert a.update(batch) == b.update(batch)
    assert all(torch.equal(x, y) for x, y in zip(_parameters(a), _parameters(b), strict=True))
    obs = batches[0].obs[:4]
    np.testing.assert_array_equal(
        a.act(obs, batches[0].achieved[:4], batches[0].goal[:4]),
        b.act(obs, batches[0].achieved[:4], batches[0].goal[:4]),
    )
    with pytest.raises(ValueError, match="auto_alpha"):
        _gnn_agent(7).load_state_dict(state)


def test_polyak_target_update_and_interval() -> None:
    agent = _gnn_agent(3, polyak=0.95, target_update_interval=2)
    batch = _configuration_batches(1)[0]
    before = _parameters(agent)
    online0 = [p.detach().clone() for p in agent.critic.parameters()]
    target0 = [p.detach().clone() for p in agent.critic_target.parameters()]
    assert all(torch.equal(x, y) for x, y in zip(online0, target0, strict=True))  # hard copy at start
    agent.update(batch)
    assert all(torch.equal(x, y) for x, y in zip(agent.critic_target.parameters(), target0, strict=True))
    agent.update(batch)  # second update: the target moves by 5 % towards the online critic
    for target, old, online in zip(
        agent.critic_target.parameters(), target0, agent.critic.parameters(), strict=True
    ):
        torch.testing.assert_close(target, 0.95 * old + 0.05 * online)
    assert not all(torch.equal(x, y) for x, y in zip(_parameters(agent), before, strict=True))


def test_auto_alpha_moves_alpha_and_fixed_alpha_does_not() -> None:
    batches = _configuration_batches(3)
    tuned, fixed = _gnn_agent(4, auto_alpha=True), _gnn_agent(4)
    for batch in batches:
        metrics = tuned.update(batch)
        fixed.update(batch)
    assert "loss/alpha" in metrics and tuned.alpha != pytest.approx(0.2)
    assert fixed.alpha == pytest.approx(0.2)


def test_auxiliary_module_is_trained_and_checkpointed() -> None:
    """A competence-style regressor of the final incremental reward of the original goal."""

    def competence_loss(module: nn.Module, batch: TensorBatch) -> torch.Tensor:
        target = torch.as_tensor(
            incremental_reward(batch.final_achieved.cpu().numpy(), batch.original_goal.cpu().numpy())
        )
        prediction = module(torch.cat([batch.achieved, batch.original_goal], dim=-1)).squeeze(-1)
        return (prediction - target).pow(2).mean()

    def make() -> AuxiliaryLoss:
        torch.manual_seed(0)
        return AuxiliaryLoss("competence", nn.Linear(2 * GOAL_DIM, 1), competence_loss, lr=1e-2)

    batches = _configuration_batches(30)
    agent = SACAgent(
        build_actor_critic(
            NetworkConfig(kind="gnn", hidden=16), obs_dim=OBS_DIM, goal_dim=GOAL_DIM, action_dim=4, seed=0
        ),
        SACConfig(),
        RunningNormalizer(OBS_DIM),
        auxiliaries=[make()],
    )
    losses = [agent.update(batch)["aux/competence"] for batch in batches]
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])
    state = agent.state_dict()
    assert "competence" in state["auxiliaries"]
    with pytest.raises(ValueError, match="auxiliaries"):
        _gnn_agent(0).load_state_dict(state)


def test_act_shapes_bounds_and_determinism() -> None:
    agent = _gnn_agent(5)
    batch = _configuration_batches(1)[0]
    stochastic = agent.act(batch.obs[:10], batch.achieved[:10], batch.goal[:10])
    deterministic = agent.act(batch.obs[:10], batch.achieved[:10], batch.goal[:10], deterministic=True)
    again = agent.act(batch.obs[:10], batch.achieved[:10], batch.goal[:10], deterministic=True)
    assert stochastic.shape == deterministic.shape == (10, 4) and stochastic.dtype == np.float32
    assert np.abs(stochastic).max() <= 1 and np.abs(deterministic).max() <= 1
    np.testing.assert_array_equal(deterministic, again)
    assert not np.array_equal(stochastic, deterministic)
    mask = np.arange(10) % 2 == 0
    mixed = agent.act(batch.obs[:10], batch.achieved[:10], batch.goal[:10], deterministic=mask)
    np.testing.assert_array_equal(mixed[mask], deterministic[mask])
    assert not np.array_equal(mixed[~mask], deterministic[~mask])
    with pytest.raises(ValueError, match="mask must have shape"):
        agent.act(batch.obs[:10], batch.achieved[:10], batch.goal[:10], deterministic=mask[:3])
    with pytest.raises(ValueError, match="batched"):
        agent.act(batch.obs[0], batch.achieved[0], batch.goal[0])


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="extra"):
        SACConfig(gama=0.9)
    with pytest.raises(ValueError, match="polyak"):
        SACConfig(polyak=1.0)
    with pytest.raises(ValueError, match="device"):
        SACConfig(device="tpu")


def test_action_gap_is_deterministic_and_leaves_the_noise_stream_alone() -> None:
    agent = _point_mass_agent(0)
    rng = np.random.default_rng(0)
    obs, goal, actions, _ = _point_mass_rollouts(agent, rng, deterministic=False)
    replay = RolloutReplay(10_000, HORIZON, 2, 2, 2, achieved_dtype=np.float32)
    replay.store(obs, obs, goal, actions)
    probe = FutureRelabeler(DistanceReward(RADIUS)).sample(replay, 64, np.random.default_rng(1))
    state = agent.generator.get_state()
    first = agent.action_gap(probe, n_random=8, seed=3)
    assert torch.equal(agent.generator.get_state(), state)
    assert agent.action_gap(probe, n_random=8, seed=3) == first
    assert set(first) == {"q/action_gap", "q/random_std", "q/probe"}
    assert first["q/random_std"] > 0


def test_td_errors_are_what_the_next_update_minimises_and_leave_the_noise_stream_alone() -> None:
    batch = _configuration_batches(1)[0]
    agent = _gnn_agent(0)
    for warm in _configuration_batches(3, seed=1):  # a critic and a target that differ
        agent.update(warm)
    state = agent.generator.get_state()
    rows = agent.td_errors(batch, seed=5)
    assert torch.equal(agent.generator.get_state(), state)
    assert {name: value.shape for name, value in rows.items()} == {
        name: (64,) for name in ("target", "bootstrap", "q1", "q2", "squared_error")
    }
    np.testing.assert_array_equal(rows["bootstrap"], rows["target"])  # no clip: the same
    np.testing.assert_allclose(
        rows["squared_error"],
        (rows["q1"] - rows["target"]) ** 2 + (rows["q2"] - rows["target"]) ** 2,
        rtol=1e-5,
    )
    again = agent.td_errors(batch, seed=5)
    assert all(np.array_equal(rows[name], again[name]) for name in rows)
    # the update's a' comes from the agent's generator: drawn from the same seed, its loss is their mean
    agent.generator.manual_seed(5)
    loss = agent.update(batch)["loss/critic"]
    assert loss == pytest.approx(float(rows["squared_error"].mean()), rel=1e-5)
    assert loss > 0


def test_clip_target_needs_the_highest_reward() -> None:
    nets = build_actor_critic(
        NetworkConfig(kind="gnn", hidden=32), obs_dim=OBS_DIM, goal_dim=GOAL_DIM, action_dim=4, seed=0
    )
    with pytest.raises(ValueError, match=r"sac\.clip_target needs the highest reward of one step"):
        SACAgent(nets, SACConfig(clip_target=True), RunningNormalizer(OBS_DIM))


def test_a_clipped_target_stops_at_the_largest_return_and_leaves_the_rest() -> None:
    """With a ceiling under the batch's rewards (the highest reward declared 0.01, gamma 0.99, no entropy
    bonus: a ceiling of 1), the rows above it are clipped to it and the others keep their target."""
    batch = _configuration_batches(1)[0]
    assert batch.reward.max() >= 2
    targets = {}
    for clip in (False, True):
        nets = build_actor_critic(
            NetworkConfig(kind="gnn", hidden=32), obs_dim=OBS_DIM, goal_dim=GOAL_DIM, action_dim=4, seed=0
        )
        normalizer = RunningNormalizer(OBS_DIM)
        normalizer.update(np.random.default_rng(9).normal(size=(100, OBS_DIM)))
        config = SACConfig(batch_size=64, alpha=0.0, clip_target=clip)
        agent = SACAgent(nets, config, normalizer, seed=0, max_reward=0.01)
        assert agent.largest_return(0.01) == pytest.approx(1.0)
        rows = agent.td_errors(batch, seed=1)
        targets[clip] = rows["target"]
        np.testing.assert_array_equal(rows["bootstrap"], targets[False])  # before the clip: unclipped
        agent.update(batch)  # the update takes the same target
    above = targets[False] > 1.0
    assert above.any() and (~above).any()
    np.testing.assert_allclose(targets[True][above], 1.0, rtol=1e-6)
    np.testing.assert_array_equal(targets[True][~above], targets[False][~above])
