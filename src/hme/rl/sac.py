"""Soft actor-critic with twin critics, Polyak targets and optional entropy tuning (paper A.6; the authors'
code: docs/authors_code.md §5.1).

Normalisation lives here, in one place: the agent owns the observation normaliser (and, for vector goals,
a goal normaliser applied to achieved and desired goals alike). :meth:`SACAgent.act` and
:meth:`SACAgent.update` take raw arrays; the trainer only feeds new data to
``agent.obs_normalizer.update(...)`` (and ``agent.goal_normalizer``). Configuration goals (±1) are not
normalised, as in the authors' code.

One update, top to bottom: the critic target under no_grad (``r + gamma (min Q'(s', a') - alpha log pi)``,
no terminal mask: rollouts have a fixed horizon), the twin-critic MSE step, the actor step (critic frozen),
the alpha step when auto-tuned, the auxiliary modules' steps, and the Polyak update of the target critics
every ``target_update_interval`` updates (``target <- polyak * target + (1 - polyak) * online``).
An auxiliary may also receive the update's :class:`NextPolicy` (the actions the actor drew at s' for the
critic target), e.g. to train a Q-ensemble by TD on the same policy (``acl-vds``).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from hme.rl.config import SACConfig
from hme.rl.her import TransitionBatch
from hme.rl.networks import ActorCritic
from hme.rl.normalizer import RunningNormalizer

LOG_PROB_EPS = 1e-6
"""Added inside log(1 - tanh(u)^2), as the authors do."""


class TensorBatch(NamedTuple):
    """A :class:`TransitionBatch` on the agent's device; obs normalised, goals normalised iff the agent has
    a goal normaliser (applied to every goal-like field)."""

    obs: torch.Tensor
    achieved: torch.Tensor
    goal: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_obs: torch.Tensor
    next_achieved: torch.Tensor
    original_goal: torch.Tensor
    final_achieved: torch.Tensor


class NextPolicy(NamedTuple):
    """What one update's critic target drew from the actor at s' (no gradient), for TD-trained auxiliaries."""

    action: torch.Tensor
    """(B, action_dim) a' ~ pi(. | s', g), the action of the critic target."""
    entropy: torch.Tensor
    """(B,) the soft term -alpha log pi(a' | s', g) of the target (zeros when alpha = 0)."""
    gamma: float
    """The discount of the agent."""


@dataclass
class AuxiliaryLoss:
    """An extra network trained in every SAC update on the same batch (e.g. the competence estimator).

    ``loss(module, batch)`` returns a scalar tensor (``loss(module, batch, next_policy)`` with
    ``needs_next_policy``); the agent owns an Adam optimiser for ``module`` and checkpoints both (the
    module's buffers and frozen parameters included). ``after_step(module)``, if given, runs after every
    optimiser step (e.g. the Polyak step of the module's own targets). The metric ``aux/<name>`` reports
    the loss.
    """

    name: str
    module: nn.Module
    loss: Callable[..., torch.Tensor]
    lr: float = 1e-3
    needs_next_policy: bool = False
    after_step: Callable[[nn.Module], None] | None = None


def tanh_gaussian_sample(
    mean: torch.Tensor,
    log_std: torch.Tensor,
    generator: torch.Generator | None,
    shard: Shard | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reparameterised ``a = tanh(mean + std * eps)`` and its log-probability (B,).

    With a ``shard``, ``mean`` holds its rows of the full batch: the noise of the whole batch is drawn and
    the shard's rows kept, so every learner's generator advances alike and the draws are the full batch's.
    """
    std = log_std.exp()
    if shard is None:
        noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
    else:
        full = (shard.batch_size, *mean.shape[1:])
        noise = torch.randn(full, generator=generator, device=mean.device, dtype=mean.dtype)[shard.rows]
    pre_tanh = mean + std * noise
    action = torch.tanh(pre_tanh)
    log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    log_prob = log_prob - torch.log(1 - action.pow(2) + LOG_PROB_EPS).sum(-1)
    return action, log_prob


def tanh_gaussian_action(
    mean: torch.Tensor, log_std: torch.Tensor, generator: torch.Generator | None
) -> torch.Tensor:
    """The action of :func:`tanh_gaussian_sample` alone (same noise draw, same bits), for acting: the
    log-probability's operations cost as much as the action's at the batch sizes of collection."""
    noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
    return torch.tanh(mean + log_std.exp() * noise)


def largest_return(max_reward: float, alpha: float, action_dim: int, gamma: float) -> float:
    """The largest expected soft return a critic can be right about: every step the highest reward and
    the highest entropy bonus (``alpha`` times the entropy of the uniform law on [-1, 1]^action_dim),
    discounted without end (the target has no terminal mask). A mean Q above it means divergence."""
    if not 0.0 <= gamma < 1.0:
        return math.inf
    return (max_reward + alpha * action_dim * math.log(2.0)) / (1.0 - gamma)


class Shard(NamedTuple):
    """One learner's part of a data-parallel update (:mod:`hme.rl.data_parallel`).

    The learner holds ``rows`` of a batch of ``batch_size`` transitions. Its losses (means over its rows)
    are scaled by ``weight`` = rows / batch_size before the backward pass, so that ``reduce`` (the sum over
    learners of every learner's flat gradients, the same bits on each) gives the gradient of the full
    batch's mean loss. ``reduce(grads, extra)`` sums the flat tensor ``extra`` (weighted metrics) along."""

    rows: slice
    batch_size: int
    weight: float
    reduce: Callable[[list[torch.Tensor], torch.Tensor | None], torch.Tensor | None]


class SACAgent:
    """SAC learner for goal-conditioned policies.

    Args:
        networks: actor and twin critic from :func:`hme.rl.networks.build_actor_critic` (moved to the
            device; the target critic is a copy).
        config: SAC hyper-parameters.
        obs_normalizer: normaliser of observations (the agent uses it; the trainer updates its statistics).
        goal_normalizer: normaliser of vector goals, or None for configurations.
        auxiliaries: extra networks trained in every update.
        seed: seeds the action noise (a torch Generator on the device).
        max_reward: the highest reward of one step; needed by ``config.clip_target`` (the target's
            ceiling is :meth:`largest_return` of it).
    """

    def __init__(
        self,
        networks: ActorCritic,
        config: SACConfig,
        obs_normalizer: RunningNormalizer,
        goal_normalizer: RunningNormalizer | None = None,
        auxiliaries: Sequence[AuxiliaryLoss] = (),
        seed: int = 0,
        max_reward: float | None = None,
    ) -> None:
        if config.clip_target and max_reward is None:
            raise ValueError(
                "sac.clip_target needs the highest reward of one step: pass max_reward to SACAgent"
            )
        self.config = config
        self.max_reward = max_reward
        self.device = torch.device(config.device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(
                f"device {config.device!r} requested but CUDA is not available; use device='cpu'"
            )
        self.actor = networks.actor.to(self.device)
        self.critic = networks.critic.to(self.device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.obs_normalizer = obs_normalizer
        self.goal_normalizer = goal_normalizer
        self.action_dim = self.actor.action_dim
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.lr_actor)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=config.lr_critic)
        self.target_entropy = (
            -float(self.action_dim) if config.target_entropy is None else float(config.target_entropy)
        )
        self.log_alpha = torch.tensor(
            math.log(max(config.alpha, 1e-12)), device=self.device, requires_grad=config.auto_alpha
        )
        self.alpha_optimizer = (
            torch.optim.Adam([self.log_alpha], lr=config.lr_alpha) if config.auto_alpha else None
        )
        names = [aux.name for aux in auxiliaries]
        if len(set(names)) != len(names):
            raise ValueError(f"auxiliary names must be unique, got {names}")
        self.auxiliaries = list(auxiliaries)
        for aux in self.auxiliaries:
            aux.module.to(self.device)
        self.aux_optimizers = [
            torch.optim.Adam(aux.module.parameters(), lr=aux.lr) for aux in self.auxiliaries
        ]
        self.generator = torch.Generator(device=self.device).manual_seed(int(seed))
        self._critic_params: list[torch.Tensor] = list(self.critic.parameters())
        self._target_params: list[torch.Tensor] = list(self.critic_target.parameters())
        self.updates = 0

    @property
    def alpha(self) -> float:
        """Current entropy coefficient (0 when configured so)."""
        return (
            0.0
            if self.config.alpha == 0 and not self.config.auto_alpha
            else float(self.log_alpha.detach().exp())
        )

    def largest_return(self, max_reward: float) -> float:
        """:func:`largest_return` at this agent's alpha (now), action size and gamma."""
        return largest_return(max_reward, self.alpha, self.action_dim, self.config.gamma)

    # ------------------------------------------------------------------------------------- inputs
    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(x, dtype=np.float32), device=self.device)

    def _obs(self, obs: np.ndarray) -> torch.Tensor:
        return self._tensor(self.obs_normalizer.normalize(obs))

    def _goal(self, goal: np.ndarray) -> torch.Tensor:
        if self.goal_normalizer is None:
            return self._tensor(goal)
        return self._tensor(self.goal_normalizer.normalize(goal))

    def inputs(
        self, obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Raw (B, ·) arrays as network inputs: normalised as the agent's networks see them, on the device."""
        return self._obs(obs), self._goal(achieved), self._goal(goal)

    def to_tensors(self, batch: TransitionBatch) -> TensorBatch:
        """Normalise a numpy batch and move it to the device."""
        return TensorBatch(
            obs=self._obs(batch.obs),
            achieved=self._goal(batch.achieved),
            goal=self._goal(batch.goal),
            action=self._tensor(batch.action),
            reward=self._tensor(batch.reward),
            next_obs=self._obs(batch.next_obs),
            next_achieved=self._goal(batch.next_achieved),
            original_goal=self._goal(batch.original_goal),
            final_achieved=self._goal(batch.final_achieved),
        )

    # ---------------------------------------------------------------------------------------- act
    @torch.inference_mode()  # no autograd bookkeeping at all: the actions leave as numpy arrays
    def act(
        self,
        obs: np.ndarray,
        achieved: np.ndarray,
        goal: np.ndarray,
        deterministic: bool | np.ndarray = False,
    ) -> np.ndarray:
        """float32 (B, action_dim) actions in [-1, 1] for raw (B, ·) inputs.

        ``deterministic`` is one flag for the batch or a (B,) boolean mask (e.g. chains heading to a
        frontier goal act deterministically beside chains exploring): ``tanh(mean)`` where true, a sample
        elsewhere. The noise is drawn for every row either way, so the generator advances the same.
        """
        obs = np.asarray(obs)
        if obs.ndim != 2:
            raise ValueError(
                f"act expects batched inputs of shape (B, obs_dim), got obs of shape {obs.shape}"
            )
        mask = np.asarray(deterministic, dtype=bool)
        if mask.ndim == 1 and mask.shape != (obs.shape[0],):
            raise ValueError(f"deterministic mask must have shape ({obs.shape[0]},), got {mask.shape}")
        if mask.ndim > 1:
            raise ValueError(f"deterministic must be a bool or a (B,) mask, got shape {mask.shape}")
        mean, log_std = self.actor(*self.inputs(obs, achieved, goal))
        if mask.ndim == 0 and mask:
            return torch.tanh(mean).cpu().numpy()
        sampled = tanh_gaussian_action(mean, log_std, self.generator)
        if mask.ndim == 1:
            rows = torch.as_tensor(mask, device=self.device)[:, None]
            sampled = torch.where(rows, torch.tanh(mean), sampled)
        return sampled.cpu().numpy()

    # ------------------------------------------------------------------------------------- update
    def update(self, batch: TransitionBatch) -> dict[str, float]:
        """One SAC update on ``batch``; returns losses and statistics as floats."""
        return self.update_tensors(self.to_tensors(batch))

    def update_tensors(self, b: TensorBatch, shard: Shard | None = None) -> dict[str, float]:
        """One SAC update on a batch already on the device; with ``shard``, this learner's part of a
        data-parallel update (every learner then applies the same summed gradients)."""
        alpha = self._alpha_tensor()
        bootstrap, next_policy = self._bootstrap(b, alpha, self.generator, shard)
        target = self._clipped(bootstrap)

        q1, q2 = self.critic(b.obs, b.achieved, b.goal, b.action)
        critic_loss = (q1 - target).pow(2).mean() + (q2 - target).pow(2).mean()
        self.critic_optimizer.zero_grad(set_to_none=True)
        self._backward(critic_loss, shard)
        if shard is not None:
            shard.reduce(self._grads(self._critic_params), None)
        self.critic_optimizer.step()

        for p in self._critic_params:
            p.requires_grad_(False)
        mean, log_std = self.actor(b.obs, b.achieved, b.goal)
        new_action, log_prob = tanh_gaussian_sample(mean, log_std, self.generator, shard)
        q1_pi, q2_pi = self.critic(b.obs, b.achieved, b.goal, new_action)
        actor_loss = (alpha * log_prob - torch.min(q1_pi, q2_pi)).mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        self._backward(actor_loss, shard)
        for p in self._critic_params:
            p.requires_grad_(True)
        # the alpha and auxiliary losses do not depend on the actor's weights, so their gradients are taken
        # before any of the three steps, and a data-parallel update sums them all in one exchange
        stats: dict[str, torch.Tensor] = {
            "loss/critic": critic_loss.detach(),
            "loss/actor": actor_loss.detach(),
            "q/mean": q1.detach().mean(),
            "target/mean": target.mean(),
            "entropy": -log_prob.detach().mean(),
        }
        optimizers: list[torch.optim.Optimizer] = [self.actor_optimizer]
        if self.alpha_optimizer is not None:
            alpha_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
            self.alpha_optimizer.zero_grad(set_to_none=True)
            self._backward(alpha_loss, shard)
            optimizers.append(self.alpha_optimizer)
            stats["loss/alpha"] = alpha_loss.detach()
        for aux, optimizer in zip(self.auxiliaries, self.aux_optimizers, strict=True):
            loss = aux.loss(aux.module, b, next_policy) if aux.needs_next_policy else aux.loss(aux.module, b)
            optimizer.zero_grad(set_to_none=True)
            self._backward(loss, shard)
            optimizers.append(optimizer)
            stats[f"aux/{aux.name}"] = loss.detach()
        if shard is not None:
            params = [p for opt in optimizers for group in opt.param_groups for p in group["params"]]
            summed = shard.reduce(self._grads(params), torch.stack(list(stats.values())) * shard.weight)
            stats = dict(zip(stats, summed.unbind(), strict=True))  # type: ignore[union-attr]
        self.actor_optimizer.step()
        if self.alpha_optimizer is not None:
            self.alpha_optimizer.step()
        for aux, optimizer in zip(self.auxiliaries, self.aux_optimizers, strict=True):
            optimizer.step()
            if aux.after_step is not None:
                aux.after_step(aux.module)

        metrics = {key: float(value) for key, value in stats.items()}
        metrics["alpha"] = self.alpha
        self.updates += 1
        if self.updates % self.config.target_update_interval == 0:
            self.update_target()
        return metrics

    def _alpha_tensor(self) -> torch.Tensor | float:
        """The entropy weight of the losses (no gradient; 0.0 when there is none)."""
        return self.log_alpha.detach().exp() if (self.config.auto_alpha or self.config.alpha > 0) else 0.0

    @torch.no_grad()
    def _bootstrap(
        self,
        b: TensorBatch,
        alpha: torch.Tensor | float,
        generator: torch.Generator | None,
        shard: Shard | None = None,
    ) -> tuple[torch.Tensor, NextPolicy]:
        """(B,) critic target ``r + gamma (min Q'(s', a') - alpha log pi(a' | s'))`` before any clip, a'
        drawn from ``generator``, and what it drew."""
        next_mean, next_log_std = self.actor(b.next_obs, b.next_achieved, b.goal)
        next_action, next_log_prob = tanh_gaussian_sample(next_mean, next_log_std, generator, shard)
        q1_next, q2_next = self.critic_target(b.next_obs, b.next_achieved, b.goal, next_action)
        next_policy = NextPolicy(next_action, -alpha * next_log_prob, self.config.gamma)
        return b.reward + self.config.gamma * (torch.min(q1_next, q2_next) + next_policy.entropy), next_policy

    def _clipped(self, target: torch.Tensor) -> torch.Tensor:
        """``target`` capped at the largest return where ``clip_target`` is on, else itself."""
        if not self.config.clip_target:
            return target
        return target.clamp(max=self.largest_return(float(self.max_reward)))  # type: ignore[arg-type]

    @torch.no_grad()
    def td_errors(self, batch: TransitionBatch, seed: int = 0) -> dict[str, np.ndarray]:
        """Per row of ``batch``, what the next update's critic loss is made of: the target, Q1 and Q2 of
        the stored action, and the squared errors summed over both critics (``loss/critic`` is their
        mean); ``bootstrap`` is the target before ``clip_target`` caps it (the same where it is off).
        Draws a' from its own generator (``seed``), so the agent's noise stream is untouched."""
        b = self.to_tensors(batch)
        generator = torch.Generator(device=self.device).manual_seed(int(seed))
        bootstrap, _ = self._bootstrap(b, self._alpha_tensor(), generator)
        target = self._clipped(bootstrap)
        q1, q2 = self.critic(b.obs, b.achieved, b.goal, b.action)
        squared = (q1 - target).pow(2) + (q2 - target).pow(2)
        rows = {"target": target, "bootstrap": bootstrap, "q1": q1, "q2": q2, "squared_error": squared}
        return {name: value.cpu().numpy() for name, value in rows.items()}

    @staticmethod
    def _backward(loss: torch.Tensor, shard: Shard | None) -> None:
        (loss if shard is None else loss * shard.weight).backward()

    @staticmethod
    def _grads(params: list[torch.Tensor]) -> list[torch.Tensor]:
        """The gradients of ``params`` that the backward passes reached (the same ones on every learner:
        they run the same graph), left out as the optimisers leave them out."""
        return [p.grad for p in params if p.grad is not None]

    @torch.no_grad()
    def action_gap(self, batch: TransitionBatch, n_random: int = 16, seed: int = 0) -> dict[str, float]:
        """How much the critic tells actions apart on ``batch``: min(Q1, Q2) of the deterministic action
        minus the mean over ``n_random`` uniform random actions (``q/action_gap``), the spread (std) of Q
        over those random actions (``q/random_std``), and the probe's mean Q (``q/probe``). A critic that
        cannot see what an action does has a gap and a spread near 0. Uses its own generator (``seed``),
        so the agent's noise stream is untouched."""
        b = self.to_tensors(batch)
        mean, _ = self.actor(b.obs, b.achieved, b.goal)
        q_policy = torch.min(*self.critic(b.obs, b.achieved, b.goal, torch.tanh(mean)))
        generator = torch.Generator(device=self.device).manual_seed(int(seed))
        n = b.obs.shape[0]
        actions = torch.rand((n_random * n, self.action_dim), generator=generator, device=self.device)
        repeat = [x.repeat(n_random, 1) for x in (b.obs, b.achieved, b.goal)]
        q_random = torch.min(*self.critic(*repeat, actions * 2 - 1)).reshape(n_random, n)
        return {
            "q/action_gap": float((q_policy - q_random.mean(0)).mean()),
            "q/random_std": float(q_random.std(0).mean()),
            "q/probe": float(q_policy.mean()),
        }

    @torch.no_grad()
    def update_target(self) -> None:
        """Polyak step of the target critics: target <- polyak * target + (1 - polyak) * online."""
        torch._foreach_mul_(self._target_params, self.config.polyak)
        torch._foreach_add_(self._target_params, self._critic_params, alpha=1.0 - self.config.polyak)

    # --------------------------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, Any]:
        """A snapshot (deep copy) of everything to continue training bit for bit: networks, optimisers,
        alpha, auxiliaries, normalisers, RNG state and the update count."""
        return copy.deepcopy(
            {
                "actor": self.actor.state_dict(),
                "critic": self.critic.state_dict(),
                "critic_target": self.critic_target.state_dict(),
                "actor_optimizer": self.actor_optimizer.state_dict(),
                "critic_optimizer": self.critic_optimizer.state_dict(),
                "log_alpha": self.log_alpha.detach().clone(),
                "alpha_optimizer": None
                if self.alpha_optimizer is None
                else self.alpha_optimizer.state_dict(),
                "auxiliaries": {
                    aux.name: {"module": aux.module.state_dict(), "optimizer": opt.state_dict()}
                    for aux, opt in zip(self.auxiliaries, self.aux_optimizers, strict=True)
                },
                "obs_normalizer": self.obs_normalizer.state_dict(),
                "goal_normalizer": None
                if self.goal_normalizer is None
                else self.goal_normalizer.state_dict(),
                "generator": self.generator.get_state(),
                "updates": self.updates,
            }
        )

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` of an agent built with the same networks and options.

        Structural mismatches (auto_alpha, auxiliaries, goal normaliser) are refused before anything loads.
        """
        if (state["alpha_optimizer"] is None) != (self.alpha_optimizer is None):
            raise ValueError("checkpoint and agent disagree on auto_alpha")
        saved = state["auxiliaries"]
        if sorted(saved) != sorted(aux.name for aux in self.auxiliaries):
            raise ValueError(
                f"checkpoint has auxiliaries {sorted(saved)}, "
                f"agent has {sorted(a.name for a in self.auxiliaries)}"
            )
        if (state["goal_normalizer"] is None) != (self.goal_normalizer is None):
            raise ValueError("checkpoint and agent disagree on having a goal normaliser")
        state = copy.deepcopy(state)  # the agent never shares tensors with the caller's dict
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        if self.alpha_optimizer is not None:
            self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
        for aux, opt in zip(self.auxiliaries, self.aux_optimizers, strict=True):
            aux.module.load_state_dict(saved[aux.name]["module"])
            opt.load_state_dict(state["auxiliaries"][aux.name]["optimizer"])
        self.obs_normalizer.load_state_dict(state["obs_normalizer"])
        if self.goal_normalizer is not None:
            self.goal_normalizer.load_state_dict(state["goal_normalizer"])
        self.generator.set_state(state["generator"])
        self.updates = int(state["updates"])
