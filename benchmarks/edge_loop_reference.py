"""Per-edge Python-loop forward passes of hme's object-centred networks, the way the authors wrote them.

Each wrapper shares the parameters of a dense network from :mod:`hme.rl.networks` and recomputes its
forward pass with explicit loops over edges and nodes (slicing the inputs per edge, one MLP call per edge,
stacking), as akakzia/help_me_explore: rl_modules/rn_models.py does. They serve as the reference of the
dense implementation: ``tests/test_rl_networks.py`` checks that both agree, and
``benchmarks/bench_sac_update.py`` times SAC updates with both. Not part of the package on purpose.
"""

from __future__ import annotations

import torch

from hme.rl.networks import (
    BODY_DIM,
    OBJECT_DIM,
    Actor,
    GNNActor,
    GNNCritic,
    RelationActor,
    RelationCritic,
    TwinCritic,
)
from hme.semantics.layout import layout


def _object(obs: torch.Tensor, i: int) -> torch.Tensor:
    return obs[:, BODY_DIM + OBJECT_DIM * i : BODY_DIM + OBJECT_DIM * (i + 1)]


def _gnn_pair_predicates(n_blocks: int, s: int, t: int) -> list[int]:
    lay = layout(n_blocks)
    return [
        lay.close_index(s, t),
        lay.above_index(s, t),
        lay.above_index(t, s),
        lay.on_table_index(s),
        lay.on_table_index(t),
    ]


def _gnn_messages(
    edge_mlp: torch.nn.Module, n: int, obs: torch.Tensor, achieved: torch.Tensor, goal: torch.Tensor
) -> dict[int, torch.Tensor]:
    """Max over the incoming messages of each target node, edge by edge."""
    incoming: dict[int, list[torch.Tensor]] = {t: [] for t in range(n)}
    for s in range(n):
        for t in range(n):
            if s == t:
                continue
            ids = _gnn_pair_predicates(n, s, t)
            edge_in = torch.cat([achieved[:, ids], goal[:, ids], _object(obs, s), _object(obs, t)], dim=-1)
            incoming[t].append(edge_mlp(edge_in))
    return {t: torch.stack(msgs, dim=1).max(dim=1).values for t, msgs in incoming.items()}


def _gnn_pooled(trunk: torch.nn.Module, n: int, obs, aggregated, globals_) -> torch.Tensor:
    nodes = [trunk.node(torch.cat([_object(obs, i), aggregated[i], globals_], dim=-1)) for i in range(n)]
    return torch.stack(nodes, dim=1).sum(dim=1)


class LoopGNNActor(Actor):
    """The paper GNN policy, one edge and one node at a time."""

    def __init__(self, dense: GNNActor) -> None:
        super().__init__()
        self.dense = dense
        self.action_dim = dense.action_dim
        self.log_std_min, self.log_std_max = dense.log_std_min, dense.log_std_max

    def forward(self, obs, achieved, goal):
        n = self.dense.graph.n_blocks
        aggregated = _gnn_messages(self.dense.edge, n, obs, achieved, goal)
        pooled = _gnn_pooled(self.dense.trunk, n, obs, aggregated, obs[:, :BODY_DIM])
        return self._split_head(self.dense.readout(pooled))


class LoopGNNCritic(TwinCritic):
    """The paper GNN twin critic, one edge and one node at a time."""

    def __init__(self, dense: GNNCritic) -> None:
        super().__init__()
        self.dense = dense

    def forward(self, obs, achieved, goal, action):
        n = self.dense.graph.n_blocks
        aggregated = _gnn_messages(self.dense.edge, n, obs, achieved, goal)
        globals_ = torch.cat([obs[:, :BODY_DIM], action], dim=-1)
        q = [
            readout(_gnn_pooled(trunk, n, obs, aggregated, globals_)).squeeze(-1)
            for trunk, readout in zip(self.dense.trunks, self.dense.readouts, strict=True)
        ]
        return q[0], q[1]


def _relation_pooled(trunk: torch.nn.Module, n: int, globals_, obs, achieved, goal) -> torch.Tensor:
    lay = layout(n)
    edges = []
    for i, j in lay.above_pairs:
        ids = [lay.close_index(i, j), lay.above_index(i, j), lay.on_table_index(min(i, j)),
               lay.on_table_index(max(i, j))]  # fmt: skip
        edge_in = torch.cat(
            [globals_, achieved[:, ids], goal[:, ids], _object(obs, i), _object(obs, j)], dim=-1
        )
        edges.append(trunk.mp2(trunk.mp1(edge_in)))
    x = torch.stack(edges, dim=1)
    return trunk.attention(x).sum(dim=1)


class LoopRelationActor(Actor):
    """The authors' relation-network policy with per-edge MLP calls."""

    def __init__(self, dense: RelationActor) -> None:
        super().__init__()
        self.dense = dense
        self.action_dim = dense.action_dim
        self.log_std_min, self.log_std_max = dense.log_std_min, dense.log_std_max

    def forward(self, obs, achieved, goal):
        n = self.dense.graph.n_blocks
        pooled = _relation_pooled(self.dense.trunk, n, obs[:, :BODY_DIM], obs, achieved, goal)
        return self._split_head(self.dense.readout(pooled))


class LoopRelationCritic(TwinCritic):
    """The authors' relation-network critic with per-edge MLP calls."""

    def __init__(self, dense: RelationCritic) -> None:
        super().__init__()
        self.dense = dense

    def forward(self, obs, achieved, goal, action):
        n = self.dense.graph.n_blocks
        globals_ = torch.cat([obs[:, :BODY_DIM], action], dim=-1)
        pooled = _relation_pooled(self.dense.trunk, n, globals_, obs, achieved, goal)
        return self.dense.heads[0](pooled).squeeze(-1), self.dense.heads[1](pooled).squeeze(-1)


def loop_reference(actor: Actor, critic: TwinCritic) -> tuple[Actor, TwinCritic]:
    """Loop versions sharing the parameters of a dense GNN or relation actor and critic."""
    if isinstance(actor, GNNActor) and isinstance(critic, GNNCritic):
        return LoopGNNActor(actor), LoopGNNCritic(critic)
    if isinstance(actor, RelationActor) and isinstance(critic, RelationCritic):
        return LoopRelationActor(actor), LoopRelationCritic(critic)
    raise TypeError(f"no loop reference for {type(actor).__name__} / {type(critic).__name__}")
