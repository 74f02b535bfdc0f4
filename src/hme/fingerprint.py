"""A fingerprint of the machine type: which floating-point bits this CPU and these libraries produce.

A run's rows are bit-identical for the same seed only where the numerical kernels are: the same CPU
type (the instruction set that PyTorch, MKL, numpy and MuJoCo dispatch to: AVX-512 here, AVX2 on
many AMD CPUs) and the same library versions. :func:`machine_fingerprint` hashes the exact bits of a
few fixed computations of the kinds a run performs: two machines with the same fingerprint compute the
same bits there, so the recorded rows are expected to come out on both, and a test that compares with
committed rows can tell when it runs elsewhere (it then skips and says why):

* ``torch``: the GANGSTR networks at the tiny scale's shapes (GNN, hidden 64, 2 blocks, batch 1024), on
  one torch thread as runs use: three SAC updates (critic and actor forward, backward and Adam steps,
  Polyak targets) on fixed data, then one stochastic action; the bits of every loss, parameter, target
  and Adam moment and of the action.
* ``physics``: 2 Fetch Manipulate worlds with 2 blocks on one physics thread, reset with a fixed seed
  and stepped 25 times with fixed actions; the bits of every observation, reward and the final state.
* ``numpy``: float32 and float64 reductions, norms and transcendental functions (numpy's own SIMD
  loops, which the environments and goal selection use) and the running normaliser's statistics, on
  fixed random data. No matrix products: runs do those in torch, and numpy's BLAS threads would make
  the digest depend on the number of cores.

Every input comes from fixed seeds; one call takes a few seconds, most of it importing torch's optimiser
machinery the first time. ``hme fingerprint`` prints it;
``benchmarks/results/machine_fingerprint.json`` holds the fingerprint of the machine that produced the
recorded results.
"""

from __future__ import annotations

import hashlib
import platform
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

FINGERPRINT_VERSION = 1
"""Bumped whenever the fixed computations change (a new version gives every machine a new value)."""

DIGITS = 16
"""Hex digits kept of each SHA-256 digest."""


def _digest(chunks: Iterable[Any]) -> str:
    """SHA-256 over the raw bytes of arrays (C order, with dtype and shape) and the reprs of other
    values, in order."""
    h = hashlib.sha256()
    for chunk in chunks:
        if isinstance(chunk, np.ndarray):
            array = np.ascontiguousarray(chunk)
            h.update(f"{array.dtype.str}{array.shape}".encode())
            h.update(array.tobytes())
        else:
            h.update(repr(chunk).encode())
    return h.hexdigest()[:DIGITS]


def torch_part() -> str:
    """Digest of three SAC updates and one action of the tiny scale's GNN agent (2 blocks), on one torch
    thread as runs use (the matrix kernels' bits depend on the thread count)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _torch_digest()
    finally:
        torch.set_num_threads(threads)


def _torch_digest() -> str:
    import torch

    from hme.rl.config import NetworkConfig, NetworkKind, SACConfig
    from hme.rl.her import TransitionBatch
    from hme.rl.networks import build_actor_critic
    from hme.rl.normalizer import RunningNormalizer
    from hme.rl.sac import SACAgent
    from hme.semantics.layout import configuration_dim

    n_blocks, batch_size, action_dim = 2, 1024, 4
    obs_dim, goal_dim = 10 + 15 * n_blocks, configuration_dim(n_blocks)
    network = NetworkConfig(kind=NetworkKind.GNN, hidden=64)
    networks = build_actor_critic(network, obs_dim=obs_dim, goal_dim=goal_dim, action_dim=action_dim, seed=0)
    config = SACConfig(gamma=0.98, batch_size=batch_size)
    agent = SACAgent(networks, config, RunningNormalizer(obs_dim), seed=0)
    rng = np.random.default_rng(0)

    def configurations() -> np.ndarray:
        return np.where(rng.random((batch_size, goal_dim)) < 0.3, 1.0, -1.0).astype(np.float32)

    chunks: list[Any] = []
    for _ in range(3):
        obs = rng.normal(size=(batch_size, obs_dim)).astype(np.float32)
        next_obs = (obs + 0.1 * rng.normal(size=obs.shape)).astype(np.float32)
        achieved, goal, next_achieved = configurations(), configurations(), configurations()
        batch = TransitionBatch(
            obs=obs,
            achieved=achieved,
            goal=goal,
            action=rng.uniform(-1, 1, (batch_size, action_dim)).astype(np.float32),
            reward=(next_achieved == goal).all(axis=1).astype(np.float32),
            next_obs=next_obs,
            next_achieved=next_achieved,
            original_goal=goal,
            final_achieved=next_achieved,
        )
        agent.obs_normalizer.update(obs)
        losses = agent.update(batch)
        chunks += [(key, np.float64(losses[key]).tobytes().hex()) for key in sorted(losses)]
    modules = {"actor": agent.actor, "critic": agent.critic, "target": agent.critic_target}
    for name, module in modules.items():
        for key, tensor in module.state_dict().items():
            chunks += [f"{name}.{key}", tensor.detach().cpu().numpy()]
    for optimizer in (agent.actor_optimizer, agent.critic_optimizer):
        for state in optimizer.state_dict()["state"].values():
            chunks += [np.asarray(state[key].cpu()) for key in ("exp_avg", "exp_avg_sq")]
    obs = rng.normal(size=(8, obs_dim)).astype(np.float32)
    goals = configurations()[:8]
    with torch.no_grad():
        chunks.append(agent.act(obs, goals, goals, deterministic=False))
    return _digest(chunks)


def physics_part() -> str:
    """Digest of a fixed 25-step rollout of 2 Fetch Manipulate worlds (2 blocks, one physics thread)."""
    from hme.envs.vector import FetchManipulateVectorEnv

    env = FetchManipulateVectorEnv(2, n_blocks=2, num_threads=1)
    try:
        obs, _ = env.reset(seed=0)
        actions = np.random.default_rng(1).uniform(-1, 1, (25, 2, 4)).astype(np.float32)
        chunks: list[Any] = [obs[key] for key in sorted(obs)]
        for action in actions:
            obs, rewards, *_ = env.step(action)
            chunks += [obs[key] for key in sorted(obs)] + [np.asarray(rewards)]
        chunks.append(np.array(env.batch.state))
    finally:
        env.close()
    return _digest(chunks)


def numpy_part() -> str:
    """Digest of numpy float operations of the kinds the trainers and environments use (no BLAS)."""
    from hme.rl.normalizer import RunningNormalizer

    rng = np.random.default_rng(2)
    x = rng.normal(size=(1031, 37)).astype(np.float32)
    y = rng.normal(size=(1031, 37))
    chunks: list[Any] = []
    for a in (x, y):
        positive = np.abs(a) + 0.5
        chunks += [
            a.sum(axis=0),
            a.sum(axis=1),
            np.asarray(a.sum()),
            a.mean(axis=0),
            a.std(axis=0),
            np.exp(a),
            np.log(positive),
            np.tanh(a),
            np.sqrt(positive),
            np.sin(a),
            np.cos(a),
            np.arctan2(a, positive),
            np.linalg.norm(a, axis=1),
            np.clip(a, -1.5, 1.5),
        ]
    normalizer = RunningNormalizer(37)
    normalizer.update(x)
    normalizer.update(x[:100] * 3.0)
    chunks.append(normalizer.normalize(x))
    return _digest(chunks)


PARTS: dict[str, Callable[[], str]] = {"torch": torch_part, "physics": physics_part, "numpy": numpy_part}
"""The fixed computations, by name."""


def fingerprint_parts() -> dict[str, str]:
    """The digest of each fixed computation in :data:`PARTS`."""
    return {name: part() for name, part in PARTS.items()}


def combine(parts: dict[str, str]) -> str:
    """The fingerprint of the part digests (with :data:`FINGERPRINT_VERSION`)."""
    return _digest([FINGERPRINT_VERSION, *(f"{name}={parts[name]}" for name in sorted(parts))])


def machine_fingerprint() -> str:
    """This machine's fingerprint: 16 hex digits, equal on machines that compute the same bits."""
    return combine(fingerprint_parts())


VECTOR_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512bw", "avx512vl", "avx512_vnni")
"""The x86 vector extensions :func:`describe` reports (the kernels' instruction sets come from these)."""


def _cpuinfo(key: str) -> str | None:
    """The first ``key`` line of ``/proc/cpuinfo`` (Linux), else None."""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text(errors="replace").splitlines():
            if line.split(":", 1)[0].strip() == key:
                return line.split(":", 1)[1].strip()
    return None


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux), else what ``platform`` says."""
    return _cpuinfo("model name") or platform.processor() or platform.machine()


def vector_extensions() -> list[str]:
    """Which of :data:`VECTOR_FLAGS` the CPU has (empty where ``/proc/cpuinfo`` is missing)."""
    flags = set((_cpuinfo("flags") or "").split())
    return [flag for flag in VECTOR_FLAGS if flag in flags]


def _mkl_version() -> str | None:
    """The version of the MKL built into torch, as ``torch.__config__.show()`` names it."""
    import re

    import torch

    match = re.search(r"Math Kernel Library Version (\S+)", torch.__config__.show())
    return match.group(1).split("-")[0] if match else None


def _version(distribution: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(distribution)
    except PackageNotFoundError:
        return None


def describe() -> dict[str, Any]:
    """The fingerprint with its parts and what determines it: CPU, PyTorch's CPU capability, versions."""
    import gymnasium
    import mujoco
    import torch

    from hme.envs.vector import available_cpus

    parts = fingerprint_parts()
    return {
        "fingerprint": combine(parts),
        "version": FINGERPRINT_VERSION,
        "parts": parts,
        "cpu": cpu_model(),
        "machine": platform.machine(),
        "cpus": available_cpus(),
        "vector_extensions": vector_extensions(),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "versions": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "mkl": _mkl_version(),
            "numpy": np.__version__,
            "mujoco": mujoco.__version__,
            "gymnasium": gymnasium.__version__,
            "gymnasium-robotics": _version("gymnasium-robotics"),
        },
    }


__all__ = ["PARTS", "cpu_model", "describe", "fingerprint_parts", "machine_fingerprint"]
