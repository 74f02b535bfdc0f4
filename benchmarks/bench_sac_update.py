"""SAC update throughput: dense object-centred networks vs the authors' per-edge loop, with FLOP/s.

For the paper GNN and the relation network (5 blocks by default), one full SAC update (target, twin critics,
actor, Polyak step) is timed at batch 256 on one thread, with the dense implementation of
:mod:`hme.rl.networks` and with the per-edge-loop reference of ``edge_loop_reference.py`` sharing the same
weights. FLOPs are counted from the Linear layer shapes actually called during one update (2 x in x out per
row; x3 when the call is back-propagated, x1 under no_grad) and reported as a fraction of the FLOP/s of
``torch.matmul`` of a (B*20) x 256 by 256 x 256 float32 product timed in the same run.

Usage::

    python benchmarks/bench_sac_update.py [--batch 256] [--blocks 5] [--device cpu] [--updates 20]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from edge_loop_reference import loop_reference
from hme.rl.config import NetworkConfig, SACConfig
from hme.rl.her import MultiCriteriaRelabeler, TransitionBatch
from hme.rl.networks import ActorCritic, build_actor_critic
from hme.rl.normalizer import RunningNormalizer
from hme.rl.replay import RolloutReplay
from hme.rl.sac import SACAgent
from hme.semantics.layout import configuration_dim


def _batches(n_blocks: int, batch: int, count: int, seed: int = 0) -> list[TransitionBatch]:
    rng = np.random.default_rng(seed)
    d, obs_dim = configuration_dim(n_blocks), 10 + 15 * n_blocks
    replay = RolloutReplay(64 * 40, 40, obs_dim, d, 4)
    achieved = rng.choice(np.array([-1, 1], np.int8), size=(64, 41, d))
    replay.store(
        rng.normal(size=(64, 41, obs_dim)).astype(np.float32),
        achieved,
        achieved[:, -1],
        rng.uniform(-1, 1, (64, 40, 4)).astype(np.float32),
    )
    sampler = MultiCriteriaRelabeler(n_blocks, strategy="future", k=4)
    return [sampler.sample(replay, batch, rng) for _ in range(count)]


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


class LinearFlopCounter:
    """Counts Linear FLOPs: 2 x in x out per row, x3 when the output is back-propagated."""

    def __init__(self, modules: list[nn.Module]) -> None:
        self.flops = 0
        self._handles = [
            m.register_forward_hook(self._hook)
            for net in modules
            for m in net.modules()
            if isinstance(m, nn.Linear)
        ]

    def _hook(self, module: nn.Linear, inputs: tuple[torch.Tensor, ...], output: torch.Tensor) -> None:
        rows = inputs[0].numel() // module.in_features
        self.flops += 2 * module.in_features * module.out_features * rows * (3 if output.requires_grad else 1)

    def close(self) -> None:
        for h in self._handles:
            h.remove()


def _agent(nets: ActorCritic, n_blocks: int, batch: int, device: str) -> SACAgent:
    normalizer = RunningNormalizer(10 + 15 * n_blocks)
    normalizer.update(np.random.default_rng(1).normal(size=(1000, 10 + 15 * n_blocks)))
    return SACAgent(nets, SACConfig(batch_size=batch, device=device), normalizer, seed=0)


class Timing:
    """Per-update seconds of one variant over interleaved rounds, by wall clock and by process CPU time."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def measure(self, agent: SACAgent, batches: list[TransitionBatch]) -> None:
        _sync(agent.device)
        wall, cpu = time.perf_counter(), time.process_time()
        for b in batches:
            agent.update(b)
        _sync(agent.device)
        self.wall.append((time.perf_counter() - wall) / len(batches))
        self.cpu.append((time.process_time() - cpu) / len(batches))

    @property
    def wall_s(self) -> float:
        return statistics.median(self.wall)

    @property
    def cpu_s(self) -> float:
        return statistics.median(self.cpu)


def update_flops(agent: SACAgent, batch: TransitionBatch) -> int:
    counter = LinearFlopCounter([agent.actor, agent.critic, agent.critic_target])
    agent.update(batch)
    counter.close()
    return counter.flops


def matmul_rates(rows: int, device: torch.device, reps: int = 40) -> tuple[float, float]:
    """FLOP/s of (rows x 256) @ (256 x 256) float32 by wall clock and by process CPU time."""
    a = torch.randn(rows, 256, device=device)
    b = torch.randn(256, 256, device=device)
    for _ in range(5):
        torch.matmul(a, b)
    _sync(device)
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(reps):
        torch.matmul(a, b)
    _sync(device)
    flops = 2 * rows * 256 * 256 * reps
    return flops / (time.perf_counter() - wall), flops / max(time.process_time() - cpu, 1e-9)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--blocks", type=int, default=5)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--updates", type=int, default=10, help="updates per timed round")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-loop", action="store_true", help="skip the per-edge-loop reference")
    parser.add_argument("--out", type=Path, default=None, help="append the Markdown table to this file")
    args = parser.parse_args()
    torch.set_num_threads(1)
    device = torch.device(args.device)
    n_edges = args.blocks * (args.blocks - 1)
    batches = _batches(args.blocks, args.batch, args.updates)
    load_before = Path("/proc/loadavg").read_text().split()[:3]

    agents: dict[tuple[str, str], SACAgent] = {}
    flops: dict[str, int] = {}
    for kind in ("gnn", "relation"):
        nets = build_actor_critic(
            NetworkConfig(kind=kind), obs_dim=10 + 15 * args.blocks, goal_dim=configuration_dim(args.blocks),
            action_dim=4, seed=0,
        )  # fmt: skip
        agents[kind, "dense"] = _agent(nets, args.blocks, args.batch, args.device)
        if not args.no_loop:
            loop_nets = build_actor_critic(
                NetworkConfig(kind=kind), obs_dim=10 + 15 * args.blocks,
                goal_dim=configuration_dim(args.blocks), action_dim=4, seed=0,
            )  # fmt: skip
            agents[kind, "per-edge loop"] = _agent(
                ActorCritic(*loop_reference(loop_nets.actor, loop_nets.critic)),
                args.blocks,
                args.batch,
                args.device,
            )
        flops[kind] = update_flops(agents[kind, "dense"], batches[0])
    for agent in agents.values():  # warm-up
        for b in batches[:2]:
            agent.update(b)

    timings = {key: Timing() for key in agents}
    matmul_wall, matmul_cpu = [], []
    for round_ in range(args.repeats):  # interleaved, so load changes hit every variant alike
        rate = matmul_rates(args.batch * 20, device)
        matmul_wall.append(rate[0])
        matmul_cpu.append(rate[1])
        for key, agent in agents.items():
            timings[key].measure(agent, batches)
        summary = ", ".join(f"{k[0]}/{k[1]} {t.cpu[-1] * 1e3:.0f} ms" for k, t in timings.items())
        print(f"round {round_ + 1}/{args.repeats} (CPU ms/update): {summary}", flush=True)
    rate_wall, rate_cpu = statistics.median(matmul_wall), statistics.median(matmul_cpu)
    load_after = Path("/proc/loadavg").read_text().split()[:3]

    lines = [
        f"### batch {args.batch}, {args.blocks} blocks ({n_edges} edges), device {args.device}, 1 thread",
        "",
        f"- `python benchmarks/bench_sac_update.py --batch {args.batch} --blocks {args.blocks} "
        f"--device {args.device} --updates {args.updates} --repeats {args.repeats}`",
        f"- {platform.machine()}, {os.cpu_count()} logical CPUs, torch {torch.__version__}; "
        f"/proc/loadavg before {' '.join(load_before)}, after {' '.join(load_after)}",
        f"- medians over {args.repeats} interleaved rounds of {args.updates} updates; wall clock and process "
        "CPU time (CPU time excludes the time other processes held the core)",
        f"- reference: torch.matmul ({args.batch * 20} x 256) @ (256 x 256) float32: "
        f"{rate_wall / 1e9:.1f} GFLOP/s wall, {rate_cpu / 1e9:.1f} GFLOP/s CPU time",
        "",
        "| network | implementation | GFLOP / update | ms / update (wall) | ms / update (CPU) "
        "| fraction of matmul (wall) | fraction of matmul (CPU) | speed-up vs loop (CPU) |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for (kind, label), timing in timings.items():
        loop = timings.get((kind, "per-edge loop"))
        speedup = f"{loop.cpu_s / timing.cpu_s:.2f}x" if loop is not None else "–"
        f = flops[kind]
        lines.append(
            f"| {kind} | {label} | {f / 1e9:.2f} | {timing.wall_s * 1e3:.1f} | {timing.cpu_s * 1e3:.1f} | "
            f"{f / timing.wall_s / rate_wall:.2f} | {f / timing.cpu_s / rate_cpu:.2f} | {speedup} |"
        )
    table = "\n".join(lines)
    print(table)
    if args.out is not None:
        with args.out.open("a", encoding="utf-8") as out:
            out.write(table + "\n\n")


if __name__ == "__main__":
    main()
