"""The competence estimator of active queries and of the LP baselines: how well does the agent reach a goal?

A relation network over the ordered block pairs (i, j), built from the pieces of :mod:`hme.rl.networks`
(the authors' ``RnGoalValue``, docs/authors_code.md §4.3): per edge the four pair predicates [close(i, j),
above(i, j), on_table(min), on_table(max)] of the achieved configuration and of the goal, and one-hot
codes of i and j; two edge MLPs, self-attention over edges, sum, readout to one number.

Two targets, a config choice (:class:`CompetenceTarget`):

* ``success`` (the paper, §3.3): a binary classifier of episode success, BCE on logits; the
  competence is ``sigmoid(logit)``;
* ``reward`` (the authors' code): a regressor of the final per-object reward (0..N), MSE; the
  competence is ``clip(V / N, 0, 1)`` (their ``linear_fixed`` normalisation).

Training uses the sampled transition's achieved configuration ag_t and the rollout's *original* goal
(the anchor, never the HER-relabelled one); the label comes from the rollout's last achieved
configuration. Queries are batched: ``competence(goals, start)`` evaluates every goal from one start
configuration. The authors queried from ag = all -1, on_table included: a state with no block on
the table, which cannot occur (docs/authors_code.md §10.7). We query from the coplanar start
configuration, the one every episode starts from (:func:`start_configuration`).
"""

from __future__ import annotations

from enum import StrEnum

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

from hme.rl.networks import RelationIndex, _RelationTrunk, default_linear_init_, mlp, xavier_init_
from hme.rl.sac import AuxiliaryLoss, TensorBatch
from hme.semantics.configuration import Configuration
from hme.semantics.layout import layout, n_blocks_from_dim

QUERY_CHUNK = 4096
"""Goals evaluated per forward pass in :meth:`CompetenceEstimator.competence` (bounds memory)."""


class CompetenceTarget(StrEnum):
    """What the estimator learns to predict."""

    SUCCESS = "success"
    """The paper: success of the goal at the rollout's end (binary cross-entropy)."""
    REWARD = "reward"
    """The authors' code: the final per-object reward of the goal, 0..N (MSE)."""


class CompetenceConfig(BaseModel):
    """Shape and training of the competence estimator."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    target: CompetenceTarget = Field(
        CompetenceTarget.SUCCESS,
        description="'success': the paper's binary classifier; 'reward': the authors' per-object regressor",
    )
    hidden: int = Field(256, ge=1, description="hidden width of every MLP (authors: 256)")
    output_factor: int = Field(
        3, ge=1, description="edge width = factor x per-edge input width (authors: 3, i.e. 54 for 5 blocks)"
    )
    lr: float = Field(1e-3, gt=0.0, description="Adam learning rate (authors: 1e-3)")


def start_configuration(n_blocks: int) -> np.ndarray:
    """The coplanar start (every block on the table, nothing close or stacked), int8 (D,): where
    competence is queried (the authors' all -1 start is impossible, docs/authors_code.md §10.7)."""
    return Configuration.coplanar(n_blocks).to_array()


class CompetenceEstimator(nn.Module):
    """Relation-network competence of (achieved configuration, goal) pairs for N blocks.

    Args:
        n_blocks: blocks of the configurations (2..5).
        config: target and sizes.
        seed: seeds the initialisation (Xavier for the MLPs, PyTorch's default for the attention, as
            the actor and critic of :mod:`hme.rl.networks`).
    """

    edge_identity: torch.Tensor
    object_masks: torch.Tensor

    def __init__(self, n_blocks: int, config: CompetenceConfig | None = None, seed: int = 0) -> None:
        super().__init__()
        self.config = config or CompetenceConfig()
        self.target = CompetenceTarget(self.config.target)
        self.graph = RelationIndex(n_blocks)
        self.n_blocks = self.graph.n_blocks
        self.dim = layout(self.n_blocks).dim
        eye = torch.eye(self.n_blocks)
        self.register_buffer(
            "edge_identity",
            torch.cat([eye[self.graph.first], eye[self.graph.second]], dim=-1),
            persistent=False,
        )
        edge_in = 2 * RelationIndex.PREDICATES_PER_EDGE + 2 * self.n_blocks
        width = self.config.output_factor * edge_in
        self.trunk = _RelationTrunk(edge_in, width, self.config.hidden)
        self.readout = mlp([width, self.config.hidden, 1], relu_last=False)
        masks = torch.tensor(np.array(layout(self.n_blocks).object_masks), dtype=torch.bool)
        self.register_buffer("object_masks", masks, persistent=False)
        generator = torch.Generator().manual_seed(int(seed))
        xavier_init_(self, generator)
        default_linear_init_(self.trunk.attention, generator)

    # ------------------------------------------------------------------------------------ network
    def forward(self, achieved: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Raw output (B,): a logit (``success``) or a predicted per-object reward (``reward``)."""
        if achieved.shape != goal.shape or achieved.ndim != 2 or achieved.shape[-1] != self.dim:
            raise ValueError(
                f"achieved and goal must both have shape (B, {self.dim}), got {tuple(achieved.shape)} "
                f"and {tuple(goal.shape)}"
            )
        b = achieved.shape[0]
        preds = self.graph.pair_predicates
        edges = torch.cat(
            [
                achieved[:, preds],
                goal[:, preds],
                self.edge_identity.to(achieved.dtype).expand(b, *self.edge_identity.shape),
            ],
            dim=-1,
        )
        raw: torch.Tensor = self.readout(self.trunk(edges))
        return raw.squeeze(-1)

    def to_competence(self, raw: torch.Tensor) -> torch.Tensor:
        """Raw outputs -> competence in [0, 1]: sigmoid of a logit, or clip(V / N, 0, 1)."""
        if self.target is CompetenceTarget.SUCCESS:
            return torch.sigmoid(raw)
        return (raw / self.n_blocks).clamp(0.0, 1.0)

    # ----------------------------------------------------------------------------------- training
    def labels(self, final_achieved: torch.Tensor, anchor_goal: torch.Tensor) -> torch.Tensor:
        """Targets (B,): 1/0 success of the anchor goal at the rollout's end, or its per-object reward."""
        match = final_achieved == anchor_goal
        if self.target is CompetenceTarget.SUCCESS:
            return match.all(dim=-1).to(torch.float32)
        # block i is satisfied when all the predicates it takes part in match (layout.incremental_reward)
        wrong = (~match[:, None, :] & self.object_masks).any(dim=-1)
        return (~wrong).sum(dim=-1).to(torch.float32)

    def loss(
        self, achieved: torch.Tensor, anchor_goal: torch.Tensor, final_achieved: torch.Tensor
    ) -> torch.Tensor:
        """BCE-with-logits or MSE of the prediction at (ag_t, anchor goal) against the rollout's outcome."""
        raw = self(achieved, anchor_goal)
        target = self.labels(final_achieved, anchor_goal)
        if self.target is CompetenceTarget.SUCCESS:
            return nn.functional.binary_cross_entropy_with_logits(raw, target)
        return nn.functional.mse_loss(raw, target)

    def batch_loss(self, batch: TensorBatch) -> torch.Tensor:
        """:meth:`loss` on a SAC batch: its ag_t, original (anchor) goal and final achieved configuration."""
        return self.loss(batch.achieved, batch.original_goal, batch.final_achieved)

    # ------------------------------------------------------------------------------------ queries
    @torch.no_grad()
    def competence(self, goals: np.ndarray, start_configuration: np.ndarray) -> np.ndarray:
        """float64 (G,) competence in [0, 1] of every goal row, pursued from ``start_configuration`` (D,)."""
        goals = np.asarray(goals)
        start = np.asarray(start_configuration)
        if goals.ndim != 2 or goals.shape[1] != self.dim:
            raise ValueError(f"goals must have shape (G, {self.dim}), got {goals.shape}")
        if start.shape != (self.dim,):
            raise ValueError(f"start_configuration must have shape ({self.dim},), got {start.shape}")
        device = self.edge_identity.device
        out = np.empty(goals.shape[0], dtype=np.float64)
        start_row = torch.as_tensor(start, dtype=torch.float32, device=device)[None]
        for begin in range(0, goals.shape[0], QUERY_CHUNK):
            chunk = torch.as_tensor(goals[begin : begin + QUERY_CHUNK], dtype=torch.float32, device=device)
            raw = self(start_row.expand(chunk.shape[0], -1), chunk)
            out[begin : begin + chunk.shape[0]] = self.to_competence(raw).double().cpu().numpy()
        return out


def build_competence_estimator(
    goal_dim: int, config: CompetenceConfig | None = None, seed: int = 0
) -> CompetenceEstimator:
    """An estimator for configurations of length ``goal_dim`` (the block count is read off it)."""
    return CompetenceEstimator(n_blocks_from_dim(goal_dim), config, seed)


def _batch_loss(module: nn.Module, batch: TensorBatch) -> torch.Tensor:
    if not isinstance(module, CompetenceEstimator):
        raise TypeError(f"the competence loss needs a CompetenceEstimator, got {type(module).__name__}")
    return module.batch_loss(batch)


def competence_auxiliary(estimator: CompetenceEstimator, name: str = "competence") -> AuxiliaryLoss:
    """The estimator as an :class:`~hme.rl.sac.AuxiliaryLoss`: trained in every SAC update, same batch."""
    return AuxiliaryLoss(name=name, module=estimator, loss=_batch_loss, lr=estimator.config.lr)


def train_step(
    estimator: CompetenceEstimator,
    optimizer: torch.optim.Optimizer,
    achieved: np.ndarray | torch.Tensor,
    anchor_goal: np.ndarray | torch.Tensor,
    final_achieved: np.ndarray | torch.Tensor,
) -> float:
    """One optimiser step of :meth:`CompetenceEstimator.loss` on a batch outside SAC; returns the loss."""
    device = estimator.edge_identity.device

    def tensor(x: np.ndarray | torch.Tensor) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x).to(
            device, torch.float32
        )

    loss = estimator.loss(tensor(achieved), tensor(anchor_goal), tensor(final_achieved))
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return float(loss.detach())


__all__ = [
    "CompetenceConfig",
    "CompetenceEstimator",
    "CompetenceTarget",
    "build_competence_estimator",
    "competence_auxiliary",
    "start_configuration",
    "train_step",
]
