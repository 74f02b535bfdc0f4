"""The ``--device cuda`` learner: one SAC update from identical weights and batch matches the CPU update.

The action noise of an update comes from a device generator, whose CUDA stream differs from the CPU one, so
both agents here draw the same noise from one CPU generator (``tanh_gaussian_sample`` patched). The CUDA
comparison is skipped without CUDA; the CPU-against-CPU case checks the harness itself.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import hme.rl.sac as sac_module
from hme.envs.fetch_core import ACTION_DIM, observation_dim
from hme.rl.config import NetworkConfig, SACConfig
from hme.rl.her import TransitionBatch
from hme.rl.networks import build_actor_critic
from hme.rl.normalizer import RunningNormalizer
from hme.rl.sac import SACAgent
from hme.semantics.layout import layout

N_BLOCKS = 3
RELATIVE = 1e-4


def _batch(size: int, seed: int) -> TransitionBatch:
    rng = np.random.default_rng(seed)
    obs_dim, dim = observation_dim(N_BLOCKS), layout(N_BLOCKS).dim

    def goals() -> np.ndarray:
        return rng.choice([-1.0, 1.0], size=(size, dim)).astype(np.float32)

    return TransitionBatch(
        obs=rng.normal(size=(size, obs_dim)).astype(np.float32),
        achieved=goals(),
        goal=goals(),
        action=rng.uniform(-1, 1, size=(size, ACTION_DIM)).astype(np.float32),
        reward=rng.integers(0, N_BLOCKS + 1, size=size).astype(np.float32),
        next_obs=rng.normal(size=(size, obs_dim)).astype(np.float32),
        next_achieved=goals(),
        original_goal=goals(),
        final_achieved=goals(),
    )


def _agent(kind: str, device: str, batch: TransitionBatch) -> SACAgent:
    """The same weights, optimiser state and normaliser whatever the device."""
    config = NetworkConfig(kind=kind, hidden=64)
    networks = build_actor_critic(
        config, obs_dim=batch.obs.shape[1], goal_dim=batch.goal.shape[1], action_dim=ACTION_DIM, seed=5
    )
    normalizer = RunningNormalizer(batch.obs.shape[1])
    normalizer.update(batch.obs)
    return SACAgent(networks, SACConfig(device=device, auto_alpha=True, batch_size=256), normalizer, seed=0)


@pytest.fixture
def shared_noise(monkeypatch: pytest.MonkeyPatch) -> None:
    """``tanh_gaussian_sample`` drawing its noise from a CPU generator per agent generator, all seeded alike,
    so agents on any device see the same noise in the same order."""
    generators: dict[int, torch.Generator] = {}

    def sample(
        mean: torch.Tensor, log_std: torch.Tensor, generator: torch.Generator | None, shard: None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        cpu_generator = generators.setdefault(id(generator), torch.Generator().manual_seed(11))
        noise = torch.randn(mean.shape, generator=cpu_generator, dtype=mean.dtype).to(mean.device)
        action = torch.tanh(mean + log_std.exp() * noise)
        log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - torch.log(1 - action.pow(2) + sac_module.LOG_PROB_EPS).sum(-1)
        return action, log_prob

    monkeypatch.setattr(sac_module, "tanh_gaussian_sample", sample)


def _parameters(agent: SACAgent) -> dict[str, torch.Tensor]:
    modules = {"actor": agent.actor, "critic": agent.critic, "critic_target": agent.critic_target}
    out = {
        f"{name}.{key}": p.detach().cpu().double()
        for name, module in modules.items()
        for key, p in module.named_parameters()
    }
    out["log_alpha"] = agent.log_alpha.detach().cpu().double()
    return out


def _compare(kind: str, device: str) -> tuple[dict[str, float], dict[str, float]]:
    """Largest relative parameter difference and the losses' relative differences after one update."""
    batch = _batch(256, seed=1)
    cpu, other = _agent(kind, "cpu", batch), _agent(kind, device, batch)
    before = _parameters(cpu)
    assert all(torch.equal(before[key], value) for key, value in _parameters(other).items())
    cpu_metrics, other_metrics = cpu.update(batch), other.update(batch)
    after_cpu, after_other = _parameters(cpu), _parameters(other)
    assert any(not torch.equal(before[key], after_cpu[key]) for key in before)  # the update moved weights
    errors = {
        key: float((after_other[key] - value).norm() / value.norm().clamp_min(1e-12))
        for key, value in after_cpu.items()
    }
    losses = {
        key: abs(other_metrics[key] - value) / max(abs(value), 1e-6) for key, value in cpu_metrics.items()
    }
    return errors, losses


@pytest.mark.parametrize("kind", ["gnn", "relation"])
def test_harness_gives_identical_updates_on_the_cpu(kind: str, shared_noise: None) -> None:
    errors, losses = _compare(kind, "cpu")
    assert max(errors.values()) == 0.0 and max(losses.values()) == 0.0


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
@pytest.mark.parametrize("kind", ["gnn", "relation"])
def test_cuda_update_matches_the_cpu_update(kind: str, shared_noise: None) -> None:
    tf32 = torch.backends.cuda.matmul.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = False  # full fp32 matmuls, as on the CPU
    try:
        errors, losses = _compare(kind, "cuda")
    finally:
        torch.backends.cuda.matmul.allow_tf32 = tf32
    worst = max(errors, key=errors.__getitem__)
    assert errors[worst] <= RELATIVE, f"{worst} differs by {errors[worst]:.2e} (relative) after one update"
    assert max(losses.values()) <= 10 * RELATIVE, losses
