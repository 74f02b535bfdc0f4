"""Actor and twin-critic networks: the paper's dense GNN, the authors' relation network, a flat MLP.

Every actor maps ``(obs, achieved, goal) -> (mean, log_std)`` of a Gaussian over pre-tanh actions, with
``log_std`` clamped; every twin critic maps ``(obs, achieved, goal, action) -> (q1, q2)``, each of shape
(B,). Inputs are already normalised (see :class:`hme.rl.sac.SACAgent`).

Object-centred networks read the Fetch observation layout (docs/authors_code.md §1.3): ``obs[:, :10]`` is the
body and ``obs[:, 10+15i : 25+15i]`` the features of block i; goals are configurations in the layout of
:mod:`hme.semantics.layout`. They work for any N in 2..5 and are dense: edges are gathered with index
tensors and reduced with reshapes, never looped over.

All Linear layers get Xavier-uniform weights and zero biases from a seeded generator (paper A.6), except
the relation network's attention projections, which keep PyTorch's default scheme as in the authors' code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn.functional import linear

from hme.rl.config import NetworkConfig, NetworkKind
from hme.semantics.layout import layout, n_blocks_from_dim

BODY_DIM = 10
"""Body features at the start of the Fetch observation."""
OBJECT_DIM = 15
"""Features per block: pos, euler, velr*dt, velp*dt - grip_velp, pos - grip_pos."""


# ------------------------------------------------------------------------------------------- base
class Actor(nn.Module):
    """Gaussian policy head over pre-tanh actions."""

    action_dim: int
    log_std_min: float
    log_std_max: float

    def forward(
        self, obs: torch.Tensor, achieved: torch.Tensor, goal: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mean, log_std)``, each (B, action_dim); log_std clamped to [log_std_min, log_std_max]."""
        raise NotImplementedError

    def _split_head(self, head: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = head.chunk(2, dim=-1)
        return mean, log_std.clamp(self.log_std_min, self.log_std_max)


class TwinCritic(nn.Module):
    """Two Q-functions evaluated together."""

    def forward(
        self, obs: torch.Tensor, achieved: torch.Tensor, goal: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(q1, q2)``, each (B,)."""
        raise NotImplementedError


@dataclass(frozen=True)
class ActorCritic:
    """A matched actor and twin critic built by :func:`build_actor_critic`."""

    actor: Actor
    critic: TwinCritic


class MLP(nn.Sequential):
    """Linear and ReLU layers in sequence (the parameters and state-dict keys of an ``nn.Sequential``).

    The forward pass calls the functional operations itself instead of each layer module: at the batch
    sizes of acting (a few rows) a module call costs about as much as the layer's arithmetic, and the
    operations, hence the results, are the same. A layer with hooks of its own (a FLOP counter, an
    activation probe) is called as a module, so that they fire."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self._modules.values():
            if layer._forward_hooks or layer._forward_pre_hooks:
                x = layer(x)
            elif isinstance(layer, nn.Linear):
                x = linear(x, layer.weight, layer.bias)
            elif isinstance(layer, nn.ReLU):
                x = torch.relu(x)
            else:
                x = layer(x)
        return x


def mlp(sizes: list[int], relu_last: bool) -> MLP:
    """Linear layers of the given widths with ReLU between them (and after the last if ``relu_last``)."""
    layers: list[nn.Module] = []
    for k in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[k], sizes[k + 1]))
        if k < len(sizes) - 2 or relu_last:
            layers.append(nn.ReLU())
    return MLP(*layers)


def xavier_init_(module: nn.Module, generator: torch.Generator) -> None:
    """Xavier-uniform weights and zero biases for every Linear in ``module`` not under a ``_default_init``."""
    skip = {id(m) for sub in module.modules() if getattr(sub, "_default_init", False) for m in sub.modules()}
    for m in module.modules():
        if isinstance(m, nn.Linear) and id(m) not in skip:
            nn.init.xavier_uniform_(m.weight, generator=generator)
            nn.init.zeros_(m.bias)


def default_linear_init_(module: nn.Module, generator: torch.Generator) -> None:
    """PyTorch's default Linear init (Kaiming-uniform, a = sqrt(5)), drawn from ``generator``."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.kaiming_uniform_(m.weight, a=math.sqrt(5), generator=generator)
            bound = 1.0 / math.sqrt(m.in_features)
            with torch.no_grad():
                m.bias.uniform_(-bound, bound, generator=generator)


def _split_obs(obs: torch.Tensor, n_blocks: int) -> tuple[torch.Tensor, torch.Tensor]:
    expected = BODY_DIM + OBJECT_DIM * n_blocks
    if obs.shape[-1] != expected:
        raise ValueError(f"{n_blocks} blocks need observations of width {expected}, got {obs.shape[-1]}")
    body = obs[:, :BODY_DIM]
    objects = obs[:, BODY_DIM:].reshape(obs.shape[0], n_blocks, OBJECT_DIM)
    return body, objects


# ------------------------------------------------------------------------------------ paper GNN
class GraphIndex(nn.Module):
    """Index tensors of the complete directed graph on N blocks, target-major.

    Edge e = (source, target); edges are ordered by target, then source, so the N-1 messages arriving at a
    node are contiguous and aggregation is a reshape. ``pair_predicates[e]`` lists, for the edge's pair,
    the configuration entries [close(s, t), above(s, t), above(t, s), on_table(s), on_table(t)].
    """

    PREDICATES_PER_EDGE = 5

    pair_predicates: torch.Tensor
    edge_columns: torch.Tensor

    def __init__(self, n_blocks: int) -> None:
        super().__init__()
        lay = layout(n_blocks)
        self.n_blocks = lay.n_blocks
        edges = [(s, t) for t in range(self.n_blocks) for s in range(self.n_blocks) if s != t]
        self.n_edges = len(edges)
        preds = [
            [
                lay.close_index(s, t),
                lay.above_index(s, t),
                lay.above_index(t, s),
                lay.on_table_index(s),
                lay.on_table_index(t),
            ]
            for s, t in edges
        ]
        pairs = torch.tensor(preds)
        # Row e: the positions of edge e's inputs in [achieved, goal, obs[:, BODY_DIM:]] (see edge_inputs).
        source, target = (torch.tensor(nodes)[:, None] for nodes in zip(*edges, strict=True))
        block = 2 * lay.dim + torch.arange(OBJECT_DIM)
        columns = [pairs, lay.dim + pairs, block + OBJECT_DIM * source, block + OBJECT_DIM * target]
        self.register_buffer("pair_predicates", pairs, persistent=False)
        self.register_buffer("edge_columns", torch.cat(columns, dim=1), persistent=False)

    def edge_inputs(self, obs: torch.Tensor, achieved: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """(B, E, 2*5 + 2*15) per-edge input: pair predicates in ag and g, source and target features.

        One gather from the concatenated inputs (``edge_columns``) instead of four indexing calls and a
        concatenation of their results: at the batch sizes of acting, each call costs more than its data."""
        return torch.cat([achieved, goal, obs[:, BODY_DIM:]], dim=1)[:, self.edge_columns]

    def aggregate_max(self, messages: torch.Tensor) -> torch.Tensor:
        """(B, E, M) messages -> (B, N, M): max over each node's incoming edges.

        With 2 blocks each node has one incoming edge, whose message is its max: the reshape alone gives
        the same values and gradients, bit for bit, without the reduction and its backward mask.
        """
        b, _, m = messages.shape
        if self.n_blocks == 2:
            return messages.reshape(b, 2, m)
        return messages.reshape(b, self.n_blocks, self.n_blocks - 1, m).amax(dim=2)


class _GNNTrunk(nn.Module):
    """Node MLP over [object, max of incoming messages, globals], summed over nodes."""

    def __init__(self, message_dim: int, global_dim: int, hidden: int, factor: int) -> None:
        super().__init__()
        node_in = OBJECT_DIM + message_dim + global_dim
        self.node = mlp([node_in, hidden, factor * node_in], relu_last=True)
        self.out_dim = factor * node_in

    @staticmethod
    def node_inputs(objects: torch.Tensor, aggregated: torch.Tensor, globals_: torch.Tensor) -> torch.Tensor:
        """(B, N, 15 + M + G): each node's features, its max message and the broadcast globals."""
        b, n, _ = objects.shape
        return torch.cat([objects, aggregated, globals_[:, None, :].expand(b, n, globals_.shape[-1])], dim=-1)

    def forward(self, node_inputs: torch.Tensor) -> torch.Tensor:
        nodes: torch.Tensor = self.node(node_inputs)
        return nodes.sum(dim=1)


class GNNActor(Actor):
    """The paper's message-passing GNN policy (A.4): edge MLP -> max per node -> node MLP (+body) -> sum."""

    def __init__(self, n_blocks: int, action_dim: int, config: NetworkConfig) -> None:
        super().__init__()
        self.graph = GraphIndex(n_blocks)
        self.action_dim = action_dim
        self.log_std_min, self.log_std_max = config.log_std_min, config.log_std_max
        edge_in = 2 * GraphIndex.PREDICATES_PER_EDGE + 2 * OBJECT_DIM
        self.edge = mlp([edge_in, config.hidden, config.output_factor * edge_in], relu_last=True)
        self.trunk = _GNNTrunk(config.output_factor * edge_in, BODY_DIM, config.hidden, config.output_factor)
        self.readout = mlp([self.trunk.out_dim, config.hidden, 2 * action_dim], relu_last=False)

    def forward(
        self, obs: torch.Tensor, achieved: torch.Tensor, goal: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        body, objects = _split_obs(obs, self.graph.n_blocks)
        messages = self.edge(self.graph.edge_inputs(obs, achieved, goal))
        pooled = self.trunk(_GNNTrunk.node_inputs(objects, self.graph.aggregate_max(messages), body))
        return self._split_head(self.readout(pooled))


class GNNCritic(TwinCritic):
    """Twin GNN Q-functions (GANGSTR's layout): one shared edge MLP, twin node MLPs and readouts.

    Body and action are the global features of the node MLPs.
    """

    def __init__(self, n_blocks: int, action_dim: int, config: NetworkConfig) -> None:
        super().__init__()
        self.graph = GraphIndex(n_blocks)
        edge_in = 2 * GraphIndex.PREDICATES_PER_EDGE + 2 * OBJECT_DIM
        message_dim = config.output_factor * edge_in
        self.edge = mlp([edge_in, config.hidden, message_dim], relu_last=True)
        trunks = [
            _GNNTrunk(message_dim, BODY_DIM + action_dim, config.hidden, config.output_factor)
            for _ in range(2)
        ]
        self.trunks = nn.ModuleList(trunks)
        self.readouts = nn.ModuleList(
            [mlp([trunk.out_dim, config.hidden, 1], relu_last=False) for trunk in trunks]
        )

    def forward(
        self, obs: torch.Tensor, achieved: torch.Tensor, goal: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        body, objects = _split_obs(obs, self.graph.n_blocks)
        messages = self.edge(self.graph.edge_inputs(obs, achieved, goal))
        aggregated = self.graph.aggregate_max(messages)
        node_inputs = _GNNTrunk.node_inputs(objects, aggregated, torch.cat([body, action], dim=-1))
        q1, q2 = (
            readout(trunk(node_inputs)).squeeze(-1)
            for trunk, readout in zip(self.trunks, self.readouts, strict=True)
        )
        return q1, q2


# ----------------------------------------------------------------------------- relation network
class RelationIndex(nn.Module):
    """Edges (i, j), i != j, in permutations order, with the authors' per-edge predicates.

    ``pair_predicates[e]`` = [close(i, j), above(i, j), on_table(min(i, j)), on_table(max(i, j))] (notes
    §5.2; the min/max order is the authors').
    """

    PREDICATES_PER_EDGE = 4

    first: torch.Tensor
    second: torch.Tensor
    pair_predicates: torch.Tensor

    def __init__(self, n_blocks: int) -> None:
        super().__init__()
        lay = layout(n_blocks)
        self.n_blocks = lay.n_blocks
        edges = list(lay.above_pairs)
        self.n_edges = len(edges)
        preds = [
            [
                lay.close_index(i, j),
                lay.above_index(i, j),
                lay.on_table_index(min(i, j)),
                lay.on_table_index(max(i, j)),
            ]
            for i, j in edges
        ]
        self.register_buffer("first", torch.tensor([i for i, _ in edges]), persistent=False)
        self.register_buffer("second", torch.tensor([j for _, j in edges]), persistent=False)
        self.register_buffer("pair_predicates", torch.tensor(preds), persistent=False)

    def edge_inputs(
        self, globals_: torch.Tensor, objects: torch.Tensor, achieved: torch.Tensor, goal: torch.Tensor
    ) -> torch.Tensor:
        """(B, E, G + 2*4 + 2*15): globals, pair predicates in ag and g, both objects' features."""
        b = objects.shape[0]
        return torch.cat(
            [
                globals_[:, None, :].expand(b, self.n_edges, globals_.shape[-1]),
                achieved[:, self.pair_predicates],
                goal[:, self.pair_predicates],
                objects[:, self.first],
                objects[:, self.second],
            ],
            dim=-1,
        )


class EdgeSelfAttention(nn.Module):
    """Single-head self-attention over the edges: dense(softmax(Q K^T / sqrt(w)) V)."""

    _default_init = True

    def __init__(self, width: int) -> None:
        super().__init__()
        self.query = nn.Linear(width, width)
        self.key = nn.Linear(width, width)
        self.value = nn.Linear(width, width)
        self.dense = nn.Linear(width, width)
        self.scale = 1.0 / math.sqrt(width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scores = torch.matmul(self.query(x), self.key(x).transpose(-1, -2)) * self.scale
        attended: torch.Tensor = self.dense(torch.matmul(scores.softmax(dim=-1), self.value(x)))
        return attended


class RelationTrunk(nn.Module):
    """Two edge MLPs, self-attention over edges, sum over edges: (B, E, in) -> (B, width)."""

    def __init__(self, edge_in: int, width: int, hidden: int) -> None:
        super().__init__()
        self.mp1 = mlp([edge_in, hidden, width], relu_last=True)
        self.mp2 = mlp([width, hidden, width], relu_last=True)
        self.attention = EdgeSelfAttention(width)

    def forward(self, edge_inputs: torch.Tensor) -> torch.Tensor:
        attended: torch.Tensor = self.attention(self.mp2(self.mp1(edge_inputs)))
        return attended.sum(dim=1)


_RelationTrunk = RelationTrunk  # the name hme.agent.competence imports


def _relation_width(config: NetworkConfig) -> int:
    """Authors: 3 x the actor's per-edge input width, for actor and critic alike."""
    return config.output_factor * (BODY_DIM + 2 * RelationIndex.PREDICATES_PER_EDGE + 2 * OBJECT_DIM)


class RelationActor(Actor):
    """The authors' relation-network policy (docs/authors_code.md §5.2)."""

    def __init__(self, n_blocks: int, action_dim: int, config: NetworkConfig) -> None:
        super().__init__()
        self.graph = RelationIndex(n_blocks)
        self.action_dim = action_dim
        self.log_std_min, self.log_std_max = config.log_std_min, config.log_std_max
        width = _relation_width(config)
        edge_in = BODY_DIM + 2 * RelationIndex.PREDICATES_PER_EDGE + 2 * OBJECT_DIM
        self.trunk = RelationTrunk(edge_in, width, config.hidden)
        self.readout = mlp([width, config.hidden, 2 * action_dim], relu_last=False)

    def forward(
        self, obs: torch.Tensor, achieved: torch.Tensor, goal: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        body, objects = _split_obs(obs, self.graph.n_blocks)
        pooled = self.trunk(self.graph.edge_inputs(body, objects, achieved, goal))
        return self._split_head(self.readout(pooled))


class RelationCritic(TwinCritic):
    """The authors' relation-network critic: one trunk (body and action on every edge), two Q heads."""

    def __init__(self, n_blocks: int, action_dim: int, config: NetworkConfig) -> None:
        super().__init__()
        self.graph = RelationIndex(n_blocks)
        width = _relation_width(config)
        edge_in = BODY_DIM + action_dim + 2 * RelationIndex.PREDICATES_PER_EDGE + 2 * OBJECT_DIM
        self.trunk = RelationTrunk(edge_in, width, config.hidden)
        self.heads = nn.ModuleList([mlp([width, config.hidden, 1], relu_last=False) for _ in range(2)])

    def forward(
        self, obs: torch.Tensor, achieved: torch.Tensor, goal: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        body, objects = _split_obs(obs, self.graph.n_blocks)
        globals_ = torch.cat([body, action], dim=-1)
        pooled = self.trunk(self.graph.edge_inputs(globals_, objects, achieved, goal))
        return self.heads[0](pooled).squeeze(-1), self.heads[1](pooled).squeeze(-1)


# ------------------------------------------------------------------------------------------ flat
class FlatActor(Actor):
    """MLP policy over [obs, (achieved), goal]."""

    def __init__(self, obs_dim: int, goal_dim: int, action_dim: int, config: NetworkConfig) -> None:
        super().__init__()
        self.use_achieved = config.use_achieved
        self.action_dim = action_dim
        self.log_std_min, self.log_std_max = config.log_std_min, config.log_std_max
        in_dim = obs_dim + goal_dim * (2 if self.use_achieved else 1)
        self.net = mlp([in_dim] + [config.hidden] * config.flat_layers + [2 * action_dim], relu_last=False)

    def forward(
        self, obs: torch.Tensor, achieved: torch.Tensor, goal: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        parts = [obs, achieved, goal] if self.use_achieved else [obs, goal]
        return self._split_head(self.net(torch.cat(parts, dim=-1)))


class FlatCritic(TwinCritic):
    """Two independent MLP Q-functions over [obs, (achieved), goal, action]."""

    def __init__(self, obs_dim: int, goal_dim: int, action_dim: int, config: NetworkConfig) -> None:
        super().__init__()
        self.use_achieved = config.use_achieved
        in_dim = obs_dim + goal_dim * (2 if self.use_achieved else 1) + action_dim
        sizes = [in_dim] + [config.hidden] * config.flat_layers + [1]
        self.q1 = mlp(sizes, relu_last=False)
        self.q2 = mlp(sizes, relu_last=False)

    def forward(
        self, obs: torch.Tensor, achieved: torch.Tensor, goal: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        parts = [obs, achieved, goal, action] if self.use_achieved else [obs, goal, action]
        x = torch.cat(parts, dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


# --------------------------------------------------------------------------------------- factory
def build_actor_critic(
    config: NetworkConfig, *, obs_dim: int, goal_dim: int, action_dim: int, seed: int
) -> ActorCritic:
    """Build and initialise a matched actor and twin critic.

    Args:
        config: network family and sizes.
        obs_dim: observation width; object-centred kinds need ``10 + 15 N``.
        goal_dim: goal width; object-centred kinds need a configuration length (N = 2..5 is inferred).
        action_dim: action width.
        seed: seeds the initialisation (actor and critic from one generator, in that order).
    """
    for name, value in [("obs_dim", obs_dim), ("goal_dim", goal_dim), ("action_dim", action_dim)]:
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    kind = NetworkKind(config.kind)
    if kind is NetworkKind.FLAT:
        actor: Actor = FlatActor(obs_dim, goal_dim, action_dim, config)
        critic: TwinCritic = FlatCritic(obs_dim, goal_dim, action_dim, config)
    else:
        n_blocks = n_blocks_from_dim(goal_dim)
        if obs_dim != BODY_DIM + OBJECT_DIM * n_blocks:
            raise ValueError(
                f"a {kind.value} network for {n_blocks} blocks (goal_dim {goal_dim}) needs obs_dim "
                f"{BODY_DIM + OBJECT_DIM * n_blocks}, got {obs_dim}"
            )
        if kind is NetworkKind.GNN:
            actor, critic = GNNActor(n_blocks, action_dim, config), GNNCritic(n_blocks, action_dim, config)
        else:
            actor, critic = (
                RelationActor(n_blocks, action_dim, config),
                RelationCritic(n_blocks, action_dim, config),
            )
    generator = torch.Generator().manual_seed(int(seed))
    for net in (actor, critic):
        xavier_init_(net, generator)
        for sub in net.modules():
            if getattr(sub, "_default_init", False):
                default_linear_init_(sub, generator)
    return ActorCritic(actor=actor, critic=critic)
