"""The Q-ensemble of the ``acl-vds`` baseline (value disagreement sampling, Zhang et al. 2020; paper §4.2).

Three Q-networks besides the agent's critic, each a twin critic of the agent's network kind
(:func:`hme.rl.networks.build_actor_critic`, its own initialisation) with its own Polyak target. They learn
by TD on the agent's batches, with the agent's reward and policy, as its critic does:

    y_i = r + gamma (min Q'_i(s', a') - alpha log pi(a' | s')),   a' ~ pi(. | s'),

(the actions and the soft term of the agent's own target, :class:`~hme.rl.sac.NextPolicy`), MSE on both
heads; member i's value is min(q1_i, q2_i). They are trained as a SAC auxiliary (:func:`vds_auxiliary`),
so the agent's optimiser steps and checkpoints them. The authors instead put three heads on the detached
critic embedding, trained towards hard-copied targets that were never updated, with no reward and no
discount (docs/authors_code.md §8): a bug, not reproduced.

Goal choice (:func:`candidate_q_values`): every member's Q at (the episode's start observation, a
candidate goal, the deterministic action tanh(mean) of pi there), for all worlds x candidates in one
batched forward (chunked to bound memory); :func:`hme.agent.goal_selection.select_vds_goals` turns the
(E, C) values of a world into its goal.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from hme.agent.goal_selection import VDS_ENSEMBLE
from hme.rl.config import NetworkConfig
from hme.rl.networks import TwinCritic, build_actor_critic
from hme.rl.sac import AuxiliaryLoss, NextPolicy, SACAgent, TensorBatch

QUERY_CHUNK = 4096
"""(world, candidate) rows per forward pass in :func:`candidate_q_values` (bounds memory)."""


class QEnsemble(nn.Module):
    """E twin critics with their own Polyak targets; ``forward`` gives the (E, B) member values.

    Args:
        critics: the members (at least 2), e.g. from :func:`build_q_ensemble`.
        polyak: weight of the old target in the soft update (the agent's ``sac.polyak``).
        target_update_interval: soft-update the targets every this many steps (the agent's).
    """

    steps: torch.Tensor

    def __init__(self, critics: Sequence[TwinCritic], polyak: float, target_update_interval: int) -> None:
        super().__init__()
        if len(critics) < 2:
            raise ValueError(f"an ensemble needs at least 2 members, got {len(critics)}")
        if not 0.0 <= polyak < 1.0:
            raise ValueError(f"polyak must be in [0, 1), got {polyak!r}")
        interval = target_update_interval
        if isinstance(interval, bool) or not isinstance(interval, int) or interval < 1:
            raise ValueError(f"target_update_interval must be an integer >= 1, got {interval!r}")
        self.members = nn.ModuleList(critics)
        self.targets = copy.deepcopy(self.members).requires_grad_(False)
        self.polyak = float(polyak)
        self.target_update_interval = interval
        self.register_buffer("steps", torch.zeros((), dtype=torch.int64))

    @property
    def size(self) -> int:
        """Number of members E."""
        return len(self.members)

    @staticmethod
    def _values(
        critics: nn.ModuleList,
        obs: torch.Tensor,
        achieved: torch.Tensor,
        goal: torch.Tensor,
        action: torch.Tensor,
    ) -> torch.Tensor:
        return torch.stack([torch.min(*critic(obs, achieved, goal, action)) for critic in critics])

    def forward(
        self, obs: torch.Tensor, achieved: torch.Tensor, goal: torch.Tensor, action: torch.Tensor
    ) -> torch.Tensor:
        """(E, B) member values min(q1_i, q2_i) for normalised inputs."""
        return self._values(self.members, obs, achieved, goal, action)

    def td_loss(self, batch: TensorBatch, next_policy: NextPolicy) -> torch.Tensor:
        """Sum over members of the twin-head MSE towards each member's own soft TD target."""
        with torch.no_grad():
            next_values = self._values(
                self.targets, batch.next_obs, batch.next_achieved, batch.goal, next_policy.action
            )
            target = batch.reward + next_policy.gamma * (next_values + next_policy.entropy)
        loss = batch.reward.new_zeros(())
        for member, member_target in zip(self.members, target, strict=True):
            q1, q2 = member(batch.obs, batch.achieved, batch.goal, batch.action)
            loss = loss + (q1 - member_target).pow(2).mean() + (q2 - member_target).pow(2).mean()
        return loss

    @torch.no_grad()
    def after_step(self) -> None:
        """Count the step; every ``target_update_interval`` steps, the Polyak step of the targets."""
        self.steps += 1
        if int(self.steps) % self.target_update_interval == 0:
            online: list[torch.Tensor] = list(self.members.parameters())
            targets: list[torch.Tensor] = list(self.targets.parameters())
            torch._foreach_mul_(targets, self.polyak)
            torch._foreach_add_(targets, online, alpha=1.0 - self.polyak)


def build_q_ensemble(
    network: NetworkConfig,
    *,
    obs_dim: int,
    goal_dim: int,
    action_dim: int,
    seed: int,
    polyak: float,
    target_update_interval: int,
    size: int = VDS_ENSEMBLE,
) -> QEnsemble:
    """``size`` critics of the agent's network kind, each initialised from its own seed (from ``seed``)."""
    seeds = np.random.SeedSequence([int(seed), 0x5D5]).generate_state(size)
    critics = [
        build_actor_critic(
            network, obs_dim=obs_dim, goal_dim=goal_dim, action_dim=action_dim, seed=int(member_seed)
        ).critic
        for member_seed in seeds
    ]
    return QEnsemble(critics, polyak, target_update_interval)


def _td_loss(module: nn.Module, batch: TensorBatch, next_policy: NextPolicy) -> torch.Tensor:
    if not isinstance(module, QEnsemble):
        raise TypeError(f"the VDS loss needs a QEnsemble, got {type(module).__name__}")
    return module.td_loss(batch, next_policy)


def _after_step(module: nn.Module) -> None:
    if not isinstance(module, QEnsemble):
        raise TypeError(f"the VDS target update needs a QEnsemble, got {type(module).__name__}")
    module.after_step()


def vds_auxiliary(ensemble: QEnsemble, lr: float, name: str = "vds") -> AuxiliaryLoss:
    """The ensemble as a SAC auxiliary: TD-trained on every update's batch with the agent's next actions."""
    return AuxiliaryLoss(
        name=name, module=ensemble, loss=_td_loss, lr=lr, needs_next_policy=True, after_step=_after_step
    )


@torch.no_grad()
def candidate_q_values(
    agent: SACAgent,
    ensemble: QEnsemble,
    obs: np.ndarray,
    achieved: np.ndarray,
    goals: np.ndarray,
    chunk: int = QUERY_CHUNK,
) -> np.ndarray:
    """float64 (E, R, C) member values of C candidate goals for each of R start states.

    Args:
        agent: gives the normalisation and the policy (its deterministic action tanh(mean) at each row).
        ensemble: the Q-ensemble (on the agent's device).
        obs: (R, O) raw start observations.
        achieved: (R, D) start configurations.
        goals: (R, C, D) candidate goals of each start state.
        chunk: rows per forward pass.
    """
    obs, achieved, goals = np.asarray(obs), np.asarray(achieved), np.asarray(goals)
    if obs.ndim != 2 or achieved.ndim != 2 or goals.ndim != 3:
        raise ValueError(
            f"expected obs (R, O), achieved (R, D) and goals (R, C, D), got shapes {obs.shape}, "
            f"{achieved.shape}, {goals.shape}"
        )
    r, c, d = goals.shape
    if obs.shape[0] != r or achieved.shape != (r, d):
        raise ValueError(
            f"obs and achieved must have {r} rows of goals' width {d}, got {obs.shape} and {achieved.shape}"
        )
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")
    norm_obs, norm_achieved, norm_goals = agent.inputs(obs, achieved, goals.reshape(r * c, d))
    rows = torch.arange(r * c, device=norm_goals.device) // max(c, 1)
    out = torch.empty((ensemble.size, r * c), dtype=torch.float64)
    for begin in range(0, r * c, chunk):
        index = rows[begin : begin + chunk]
        o, ag, g = norm_obs[index], norm_achieved[index], norm_goals[begin : begin + chunk]
        mean, _ = agent.actor(o, ag, g)
        out[:, begin : begin + index.shape[0]] = ensemble(o, ag, g, torch.tanh(mean)).double().cpu()
    return out.reshape(ensemble.size, r, c).numpy()


__all__ = ["QUERY_CHUNK", "QEnsemble", "build_q_ensemble", "candidate_q_values", "vds_auxiliary"]
