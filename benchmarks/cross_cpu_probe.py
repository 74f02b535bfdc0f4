"""Fingerprints of each numerical layer of a Fetch run, to tell which one a CPU type or a setting changes.

Every part starts from inputs built with integer arithmetic only (numpy ``Generator.integers`` scaled
by powers of two), so the inputs are the same bits on every machine and a hash that changes points at the
layer that computed it, not at the layers before:

- ``physics_state``: MuJoCo alone: qpos/qvel of 4 two-block worlds after 40 steps of fixed actions;
- ``observation``: the observations of that rollout (numpy's float64 ``arctan2`` of the Euler angles on
  top of MuJoCo's state);
- ``numpy_log`` / ``numpy_exp`` / ``numpy_arctan2`` / ``numpy_power`` / ``numpy_sincos``: the float64
  ufuncs of the code path on fixed inputs (edge costs of the semantic graph, goal-selection softmax,
  block angles, the graph's batched EMA decay ``decay**counts``, the point maze's headings);
- ``normaliser``: ``RunningNormalizer`` update and normalise on a fixed batch;
- ``her``: one ``MultiCriteriaRelabeler`` batch from a replay of fixed rollouts;
- ``linear``: float32 ``torch.nn.functional.linear`` (weights and bias) at five layer shapes of the tiny
  GNN (MKL's GEMM);
- ``torch_tanh`` / ``torch_exp`` / ``torch_log`` / ``torch_sqrt`` / ``torch_sum``: float32 pointwise
  functions and reductions on 4096 values (ATen's vectorised kernels, or MKL's vector math where
  torch calls it: ``tanh``, ``exp``, ``log``, ``sqrt``);
- ``forward``: the tiny individual preset's actor and critic outputs on a fixed batch;
- ``backward``: the critic's gradients of a fixed loss on that batch;
- ``adam``: the critic's weights and one weight's Adam state after two Adam steps with fixed gradients;
- ``sac_update``: all weights after 5 full SAC updates of ``SACAgent`` on fixed batches.

The first 12 hex digits of a SHA-256 are printed per part (one JSON object with ``--json``). Run it with
and without a setting (``ATEN_CPU_CAPABILITY=avx2 python benchmarks/cross_cpu_probe.py``) to see which
parts that setting changes; benchmarks/results/cross_cpu/README.md lists what was found.

Usage::

    python benchmarks/cross_cpu_probe.py [--json]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
from collections.abc import Iterable
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from hme.config.run import RunConfig
    from hme.rl.her import TransitionBatch

N_BLOCKS = 2
WORLDS = 4
STEPS = 40
BATCH = 256
LINEAR_SHAPES = (  # (leading dims of the input, in, out) of the tiny GNN's layers at batch BATCH
    ((BATCH, N_BLOCKS), 40, 64),
    ((BATCH, N_BLOCKS), 64, 435),
    ((BATCH, N_BLOCKS), 149, 64),
    ((BATCH,), 435, 64),
    ((BATCH,), 64, 8),
)
ENV_VARS = (
    "ATEN_CPU_CAPABILITY",
    "MKL_CBWR",
    "MKL_ENABLE_INSTRUCTIONS",
    "ONEDNN_MAX_CPU_ISA",
    "NPY_DISABLE_CPU_FEATURES",
    "OPENBLAS_CORETYPE",
)


def digest(arrays: Iterable[np.ndarray | torch.Tensor]) -> str:
    """First 12 hex digits of the SHA-256 of the arrays' bytes, in order."""
    h = hashlib.sha256()
    for a in arrays:
        if isinstance(a, torch.Tensor):
            a = a.detach().cpu().numpy()
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:12]


def exact_uniform(rng: np.random.Generator, shape: tuple[int, ...], low: float, high: float) -> np.ndarray:
    """float64 values on a 2**-20 grid of [low, high), drawn with integer arithmetic only."""
    steps = rng.integers(0, 2**20, size=shape)
    return low + (high - low) * (steps.astype(np.float64) / 2**20)


def rollout() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(qpos/qvel of the last step, observations (WORLDS, STEPS+1, obs_dim), achieved configurations)."""
    from hme.envs.vector import FetchManipulateVectorEnv

    env = FetchManipulateVectorEnv(WORLDS, n_blocks=N_BLOCKS, num_threads=1)
    obs, _ = env.reset(seed=0)
    actions = exact_uniform(np.random.default_rng(1), (STEPS, WORLDS, 4), -1.0, 1.0)
    observations = [obs["observation"]]
    achieved = [obs["achieved_goal"]]
    for step in actions:
        obs, *_ = env.step(step)
        observations.append(obs["observation"])
        achieved.append(obs["achieved_goal"])
    state = np.concatenate([env._world.qpos.copy(), env._world.qvel.copy()], axis=1)
    env.close()
    return state, np.stack(observations, axis=1), np.stack(achieved, axis=1)


def tiny_config() -> RunConfig:
    from hme.config.presets import resolve

    return resolve("individual", "tiny", seed=0, epochs=1, device="cpu")


def fixed_batch(obs_dim: int, goal_dim: int, rng: np.random.Generator) -> TransitionBatch:
    from hme.rl.her import TransitionBatch

    def configs() -> np.ndarray:
        return rng.integers(0, 2, size=(BATCH, goal_dim)).astype(np.float32)

    goal = configs()
    return TransitionBatch(
        obs=exact_uniform(rng, (BATCH, obs_dim), -1.0, 1.0).astype(np.float32),
        achieved=configs(),
        goal=goal,
        action=exact_uniform(rng, (BATCH, 4), -1.0, 1.0).astype(np.float32),
        reward=rng.integers(0, 3, size=BATCH).astype(np.float32),
        next_obs=exact_uniform(rng, (BATCH, obs_dim), -1.0, 1.0).astype(np.float32),
        next_achieved=configs(),
        original_goal=goal,
        final_achieved=configs(),
    )


def probe() -> dict[str, str]:
    """Hash of every part, in the order of the module docstring."""
    from hme.envs.fetch_core import ACTION_DIM, observation_dim
    from hme.fetch.trainer import build_agent
    from hme.rl.her import MultiCriteriaRelabeler
    from hme.rl.normalizer import RunningNormalizer
    from hme.rl.replay import RolloutReplay
    from hme.semantics.layout import layout

    torch.set_num_threads(1)
    out: dict[str, str] = {}
    state, observations, achieved = rollout()
    out["physics_state"] = digest([state])
    out["observation"] = digest([observations, achieved])

    rng = np.random.default_rng(2)
    sr = exact_uniform(rng, (4096,), 0.0, 1.0)
    out["numpy_log"] = digest([-np.log(np.clip(sr, 1e-3, 1 - 1e-3))])
    out["numpy_exp"] = digest([np.exp(exact_uniform(rng, (4096,), -30.0, 0.0))])
    y, x = exact_uniform(rng, (4096,), -1.0, 1.0), exact_uniform(rng, (4096,), -1.0, 1.0)
    out["numpy_arctan2"] = digest([np.arctan2(y, x)])
    counts = rng.integers(1, 200, size=4096)
    out["numpy_power"] = digest([0.99**counts])
    heading = exact_uniform(rng, (4096,), -np.pi, np.pi)
    out["numpy_sincos"] = digest([np.sin(heading), np.cos(heading)])

    obs_dim, dim = observation_dim(N_BLOCKS), layout(N_BLOCKS).dim
    normaliser = RunningNormalizer(obs_dim)
    data = exact_uniform(rng, (WORLDS * (STEPS + 1), obs_dim), -3.0, 3.0)
    normaliser.update(data)
    normaliser.update(data[:17] * 0.5)
    out["normaliser"] = digest([normaliser.mean, normaliser.std, normaliser.normalize(data)])

    replay = RolloutReplay(10 * STEPS * 8, STEPS, obs_dim, dim, ACTION_DIM, achieved_dtype=np.int8)
    for _ in range(8):
        replay.store(
            exact_uniform(rng, (4, STEPS + 1, obs_dim), -1.0, 1.0).astype(np.float32),
            rng.integers(0, 2, size=(4, STEPS + 1, dim)).astype(np.int8),
            rng.integers(0, 2, size=(4, dim)).astype(np.int8),
            exact_uniform(rng, (4, STEPS, ACTION_DIM), -1.0, 1.0).astype(np.float32),
        )
    sampler = MultiCriteriaRelabeler(N_BLOCKS, "final", 4.0, "incremental")
    out["her"] = digest(sampler.sample(replay, BATCH, np.random.default_rng(3)))

    products = []
    for rows, inner, width in LINEAR_SHAPES:
        x = torch.from_numpy(exact_uniform(rng, (*rows, inner), -1.0, 1.0).astype(np.float32))
        w = torch.from_numpy(exact_uniform(rng, (width, inner), -0.1, 0.1).astype(np.float32))
        bias = torch.from_numpy(exact_uniform(rng, (width,), -0.1, 0.1).astype(np.float32))
        products.append(torch.nn.functional.linear(x, w, bias))
    out["linear"] = digest(products)
    t = torch.from_numpy(exact_uniform(rng, (4096,), -4.0, 4.0).astype(np.float32))
    out["torch_tanh"] = digest([torch.tanh(t)])
    out["torch_exp"] = digest([torch.exp(t)])
    out["torch_log"] = digest([torch.log(t.abs() + 1e-3)])
    out["torch_sqrt"] = digest([torch.sqrt(t.abs())])
    out["torch_sum"] = digest([t.sum(), t.reshape(64, 64).mean(0)])

    config = tiny_config()
    agent = build_agent(config, "cpu")[0]
    agent.obs_normalizer.update(data[:, :obs_dim])
    batch = fixed_batch(obs_dim, dim, rng)
    b = agent.to_tensors(batch)
    mean, log_std = agent.actor(b.obs, b.achieved, b.goal)
    q1, q2 = agent.critic(b.obs, b.achieved, b.goal, b.action)
    out["forward"] = digest([mean, log_std, q1, q2])
    loss = (q1 - b.reward).pow(2).mean() + (q2 - b.reward).pow(2).mean()
    agent.critic_optimizer.zero_grad(set_to_none=True)
    loss.backward()
    params = list(agent.critic.parameters())
    out["backward"] = digest([p.grad for p in params])
    for p in params:  # fixed gradients, so that this part depends on the Adam arithmetic alone
        p.grad = torch.from_numpy(exact_uniform(rng, tuple(p.shape), -1.0, 1.0).astype(np.float32))
    for _ in range(2):
        agent.critic_optimizer.step()
    out["adam"] = digest([*params, *agent.critic_optimizer.state_dict()["state"][0].values()])

    agent = build_agent(config, "cpu")[0]
    agent.obs_normalizer.update(data[:, :obs_dim])
    for _ in range(5):
        agent.update(fixed_batch(obs_dim, dim, rng))
    out["sac_update"] = digest([*agent.actor.parameters(), *agent.critic.parameters()])
    return out


def cpu_model() -> str:
    """The CPU's model name (Linux), else the platform's processor string."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    settings = {name: os.environ[name] for name in ENV_VARS if name in os.environ}
    hashes = probe()
    machine = {"cpu": cpu_model(), "torch_capability": torch.backends.cpu.get_cpu_capability()}
    if args.json:
        print(json.dumps({"settings": settings, **machine, **hashes}))
        return
    print(f"{machine['cpu']}; torch CPU capability {machine['torch_capability']}")
    print(f"settings: {settings or 'none'}")
    for name, value in hashes.items():
        print(f"{name:<16} {value}")


if __name__ == "__main__":
    main()
