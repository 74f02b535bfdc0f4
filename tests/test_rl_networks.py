"""Networks: shapes for N = 2..5, GNN permutation invariance, dense == per-edge loop, seeded init."""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from hme.rl.config import NetworkConfig, NetworkKind
from hme.rl.networks import GraphIndex, build_actor_critic
from hme.semantics.layout import configuration_dim, layout

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from edge_loop_reference import loop_reference

torch.set_num_threads(1)
SMALL = {"hidden": 32}
ACTION_DIM = 4


def _inputs(n_blocks: int, batch: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    d = configuration_dim(n_blocks)
    obs = torch.as_tensor(rng.normal(size=(batch, 10 + 15 * n_blocks)), dtype=torch.float32)
    achieved = torch.as_tensor(rng.choice([-1.0, 1.0], size=(batch, d)), dtype=torch.float32)
    goal = torch.as_tensor(rng.choice([-1.0, 1.0], size=(batch, d)), dtype=torch.float32)
    action = torch.as_tensor(rng.uniform(-1, 1, size=(batch, ACTION_DIM)), dtype=torch.float32)
    return obs, achieved, goal, action


def _build(kind: str, n_blocks: int, seed: int = 0, **overrides):
    config = NetworkConfig(kind=kind, **{**SMALL, **overrides})
    return build_actor_critic(
        config,
        obs_dim=10 + 15 * n_blocks,
        goal_dim=configuration_dim(n_blocks),
        action_dim=ACTION_DIM,
        seed=seed,
    )


@pytest.mark.parametrize("kind", list(NetworkKind))
@pytest.mark.parametrize("n_blocks", [2, 3, 4, 5])
def test_shapes_and_log_std_clamp(kind: str, n_blocks: int) -> None:
    nets = _build(kind, n_blocks, log_std_min=-3.0, log_std_max=0.5)
    obs, achieved, goal, action = _inputs(n_blocks, batch=7)
    with torch.no_grad():
        mean, log_std = nets.actor(obs * 100, achieved, goal)  # large inputs push log_std to the clamps
    assert mean.shape == log_std.shape == (7, ACTION_DIM)
    assert float(log_std.min()) >= -3.0 and float(log_std.max()) <= 0.5
    q1, q2 = nets.critic(obs, achieved, goal, action)
    assert q1.shape == q2.shape == (7,)
    assert not torch.equal(q1, q2)  # two independent heads


def _permute(obs, config, perm: tuple[int, ...]):
    """Blocks relabelled: new block k is old block perm[k]; configuration entries follow."""
    n = len(perm)
    lay = layout(n)
    objects = obs[:, 10:].reshape(obs.shape[0], n, 15)[:, list(perm)]
    new_obs = torch.cat([obs[:, :10], objects.reshape(obs.shape[0], -1)], dim=1)
    index = [0] * lay.dim
    for a, b in lay.close_pairs:
        index[lay.close_index(a, b)] = lay.close_index(perm[a], perm[b])
    for a, b in lay.above_pairs:
        index[lay.above_index(a, b)] = lay.above_index(perm[a], perm[b])
    for a in range(n):
        index[lay.on_table_index(a)] = lay.on_table_index(perm[a])
    return new_obs, config[:, index]


@pytest.mark.parametrize("n_blocks", [3, 5])
def test_gnn_is_invariant_to_permuting_blocks(n_blocks: int) -> None:
    nets = _build("gnn", n_blocks)
    obs, achieved, goal, action = _inputs(n_blocks, batch=16, seed=1)
    q_ref = nets.critic(obs, achieved, goal, action)
    a_ref = nets.actor(obs, achieved, goal)
    perms = list(itertools.permutations(range(n_blocks)))[1:]
    if n_blocks == 5:
        perms = perms[::17]
    for perm in perms:
        p_obs, p_achieved = _permute(obs, achieved, perm)
        _, p_goal = _permute(obs, goal, perm)
        q = nets.critic(p_obs, p_achieved, p_goal, action)
        a = nets.actor(p_obs, p_achieved, p_goal)
        for x, y in zip(q + a, q_ref + a_ref, strict=True):
            torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-5)


def test_gnn_is_not_invariant_to_an_inconsistent_permutation() -> None:
    """Permuting the objects without relabelling the configuration changes the value (the test can fail)."""
    nets = _build("gnn", 3)
    obs, achieved, goal, action = _inputs(3, batch=16, seed=2)
    p_obs, _ = _permute(obs, achieved, (1, 2, 0))
    q, _ = nets.critic(p_obs, achieved, goal, action)
    q_ref, _ = nets.critic(obs, achieved, goal, action)
    assert not torch.allclose(q, q_ref, atol=1e-4)


@pytest.mark.parametrize("kind", ["gnn", "relation"])
@pytest.mark.parametrize("n_blocks", [2, 3, 4, 5])
def test_dense_network_equals_per_edge_loop(kind: str, n_blocks: int) -> None:
    nets = _build(kind, n_blocks, seed=3)
    loop_actor, loop_critic = loop_reference(nets.actor, nets.critic)
    obs, achieved, goal, action = _inputs(n_blocks, batch=9, seed=4)
    for x, y in zip(nets.actor(obs, achieved, goal), loop_actor(obs, achieved, goal), strict=True):
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-6)
    dense_q = nets.critic(obs, achieved, goal, action)
    loop_q = loop_critic(obs, achieved, goal, action)
    for x, y in zip(dense_q, loop_q, strict=True):
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-6)
    # gradients agree too (the benchmark trains both)
    dense_grad = torch.autograd.grad(dense_q[0].sum(), list(nets.critic.parameters()), allow_unused=True)
    loop_grad = torch.autograd.grad(loop_q[0].sum(), list(nets.critic.parameters()), allow_unused=True)
    for x, y in zip(dense_grad, loop_grad, strict=True):
        assert (x is None) == (y is None)
        if x is not None:
            torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-5)


def test_two_block_aggregation_is_the_max_bit_for_bit() -> None:
    """With one incoming edge per node the max is skipped; values and gradients must not change a bit."""
    graph = GraphIndex(2)
    generator = torch.Generator().manual_seed(0)
    messages = torch.randn(7, graph.n_edges, 5, generator=generator, requires_grad=True)
    weights = torch.randn(7, 2, 5, generator=generator)
    fast = graph.aggregate_max(messages)
    reduced = messages.reshape(7, 2, 1, 5).amax(dim=2)
    assert torch.equal(fast, reduced)
    (fast_grad,) = torch.autograd.grad((fast * weights).sum(), messages)
    (reduced_grad,) = torch.autograd.grad((reduced * weights).sum(), messages)
    assert torch.equal(fast_grad, reduced_grad)


@pytest.mark.parametrize("n_blocks", [2, 3, 5])
def test_gnn_edge_inputs_are_the_pair_predicates_and_both_blocks_bit_for_bit(n_blocks: int) -> None:
    """The one-gather edge inputs equal [ag[preds], g[preds], block(source), block(target)], edge by edge."""
    graph = GraphIndex(n_blocks)
    lay = layout(n_blocks)
    obs, achieved, goal, _ = _inputs(n_blocks, batch=6, seed=2)
    objects = obs[:, 10:].reshape(6, n_blocks, 15)
    edges = [(s, t) for t in range(n_blocks) for s in range(n_blocks) if s != t]
    inputs = graph.edge_inputs(obs, achieved, goal)
    assert inputs.shape == (6, len(edges), 40)
    for e, (s, t) in enumerate(edges):
        preds = [
            lay.close_index(s, t), lay.above_index(s, t), lay.above_index(t, s),
            lay.on_table_index(s), lay.on_table_index(t),
        ]  # fmt: skip
        expected = torch.cat([achieved[:, preds], goal[:, preds], objects[:, s], objects[:, t]], dim=1)
        assert torch.equal(inputs[:, e], expected)


def test_mlp_equals_module_calls_bit_for_bit_and_fires_layer_hooks() -> None:
    """The MLP's functional forward gives nn.Sequential's values and gradients; hooked layers still fire."""
    from hme.rl.networks import mlp

    net = mlp([7, 16, 9], relu_last=True)
    reference = torch.nn.Sequential(*net)  # the same layer modules, called one by one
    x = torch.randn(5, 7, generator=torch.Generator().manual_seed(1), requires_grad=True)
    fast, slow = net(x), reference(x)
    assert torch.equal(fast, slow)
    fast_grads = torch.autograd.grad(fast.square().sum(), [x, *net.parameters()])
    slow_grads = torch.autograd.grad(slow.square().sum(), [x, *net.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(fast_grads, slow_grads, strict=True))
    assert list(net.state_dict()) == ["0.weight", "0.bias", "2.weight", "2.bias"]
    seen = []
    handle = net[2].register_forward_hook(lambda module, inputs, output: seen.append(output.shape))
    net(x)
    handle.remove()
    assert seen == [torch.Size([5, 9])]


@pytest.mark.parametrize("kind", list(NetworkKind))
def test_initialisation_is_seeded(kind: str) -> None:
    a, b, c = _build(kind, 3, seed=5), _build(kind, 3, seed=5), _build(kind, 3, seed=6)
    for net in ("actor", "critic"):
        pa = list(getattr(a, net).parameters())
        pb = list(getattr(b, net).parameters())
        pc = list(getattr(c, net).parameters())
        assert all(torch.equal(x, y) for x, y in zip(pa, pb, strict=True))
        assert not all(torch.equal(x, y) for x, y in zip(pa, pc, strict=True))


def test_xavier_init_and_zero_biases() -> None:
    nets = _build("gnn", 2, hidden=256)
    first = nets.actor.edge[0]
    bound = float(np.sqrt(6.0 / (first.in_features + first.out_features)))
    largest = float(first.weight.detach().abs().max())
    assert 0.9 * bound < largest <= bound
    assert torch.count_nonzero(first.bias) == 0


def test_paper_gnn_widths() -> None:
    """A.6: hidden 256, output 3x input for the edge and node MLPs."""
    nets = _build("gnn", 5, hidden=256)
    edge = nets.actor.edge
    assert (edge[0].in_features, edge[0].out_features, edge[2].out_features) == (40, 256, 120)
    node = nets.actor.trunk.node
    assert (node[0].in_features, node[2].out_features) == (15 + 120 + 10, 3 * 145)
    critic_node = nets.critic.trunks[0].node
    assert critic_node[0].in_features == 15 + 120 + 10 + ACTION_DIM


def test_flat_network_without_achieved_goal() -> None:
    config = NetworkConfig(kind="flat", hidden=16, use_achieved=False)
    nets = build_actor_critic(config, obs_dim=6, goal_dim=2, action_dim=2, seed=0)
    obs, goal = torch.zeros(3, 6), torch.ones(3, 2)
    mean_a, _ = nets.actor(obs, torch.zeros(3, 2), goal)
    mean_b, _ = nets.actor(obs, torch.full((3, 2), 7.0), goal)  # achieved is ignored
    torch.testing.assert_close(mean_a, mean_b)


def test_bad_dimensions_are_refused() -> None:
    with pytest.raises(ValueError, match="obs_dim 85"):
        build_actor_critic(NetworkConfig(kind="gnn"), obs_dim=84, goal_dim=35, action_dim=4, seed=0)
    with pytest.raises(ValueError, match="configuration has length"):
        build_actor_critic(NetworkConfig(kind="relation"), obs_dim=85, goal_dim=34, action_dim=4, seed=0)
    with pytest.raises(ValueError, match="extra"):
        NetworkConfig(kind="gnn", hiden=3)
    with pytest.raises(ValueError, match="kind"):
        NetworkConfig(kind="transformer")
