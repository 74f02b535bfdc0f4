"""SAC update throughput: dense object-centred networks vs the authors' per-edge loop, with FLOP/s, HER
sampling timed apart, and optionally torch.compile.

For each chosen network (paper GNN and relation network; 5 blocks and hidden 256 by default), one full SAC
update (target, twin critics, actor, Polyak step) is timed on pre-sampled batches on one thread, with the
dense implementation of :mod:`hme.rl.networks`, with the per-edge-loop reference of
``edge_loop_reference.py`` sharing the same weights, and (``--compile``) with the dense actor, critic and
target critic wrapped by ``torch.compile`` (same parameters; the first update's wall time, a cold
compilation in a fresh inductor cache included, is reported as the compile time, and its losses are
checked against an eager agent's from the same weights on the same batch).

FLOPs are counted from the Linear layer shapes actually called during one update (2 x in x out per row;
x3 when the call is back-propagated, x1 under no_grad). The reference rate is ``torch.matmul`` in float32
on one thread at the shape of that network's largest Linear call (rows x in @ in x out, the one with the
most rows x in x out), timed in the same interleaved rounds: the fraction of it tells how close the update
comes to what the hardware does on its biggest product.

HER sampling (``MultiCriteriaRelabeler.sample``) is timed apart on a replay of random rollouts
(2000 x 40 steps by default), with the strategy and k of :class:`hme.rl.config.HERConfig` (the Fetch
presets' default) unless given; the table adds it to the update, as one learner step of the trainer costs.

Usage::

    python benchmarks/bench_sac_update.py [--batch 256] [--blocks 5] [--hidden 256] [--kinds gnn relation]
        [--device cpu] [--updates 10] [--repeats 5] [--no-loop] [--compile]
        [--her-strategy final|future] [--her-k 4] [--rollouts 2000] [--out FILE]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from edge_loop_reference import loop_reference
from hme.rl.config import HERConfig, HERStrategy, NetworkConfig, SACConfig
from hme.rl.her import MultiCriteriaRelabeler, TransitionBatch
from hme.rl.networks import ActorCritic, build_actor_critic
from hme.rl.normalizer import RunningNormalizer
from hme.rl.replay import RolloutReplay
from hme.rl.sac import SACAgent
from hme.semantics.layout import configuration_dim

HORIZON = 40
"""Steps per rollout of the Fetch tasks."""

CHECK_TOLERANCE = 1e-4
"""Relative tolerance of the compiled update's losses against the eager ones."""


def _obs_dim(n_blocks: int) -> int:
    return 10 + 15 * n_blocks


def random_replay(n_blocks: int, rollouts: int, seed: int = 0, chunk: int = 250) -> RolloutReplay:
    """A replay of ``rollouts`` random rollouts of 40 steps (stored by chunks to bound temporary memory)."""
    rng = np.random.default_rng(seed)
    d, obs_dim = configuration_dim(n_blocks), _obs_dim(n_blocks)
    replay = RolloutReplay(rollouts * HORIZON, HORIZON, obs_dim, d, 4)
    for start in range(0, rollouts, chunk):
        n = min(chunk, rollouts - start)
        achieved = rng.choice(np.array([-1, 1], np.int8), size=(n, HORIZON + 1, d))
        replay.store(
            rng.normal(size=(n, HORIZON + 1, obs_dim)).astype(np.float32),
            achieved,
            achieved[:, -1],
            rng.uniform(-1, 1, (n, HORIZON, 4)).astype(np.float32),
        )
    return replay


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


class LinearFlopCounter:
    """Counts Linear FLOPs (2 x in x out per row, x3 when the output is back-propagated) and records the
    (rows, in, out) shape of every call, to find the largest product."""

    def __init__(self, modules: list[nn.Module]) -> None:
        self.flops = 0
        self.shapes: list[tuple[int, int, int]] = []
        self._handles = [
            m.register_forward_hook(self._hook)
            for net in modules
            for m in net.modules()
            if isinstance(m, nn.Linear)
        ]

    def _hook(self, module: nn.Linear, inputs: tuple[torch.Tensor, ...], output: torch.Tensor) -> None:
        rows = inputs[0].numel() // module.in_features
        self.shapes.append((rows, module.in_features, module.out_features))
        self.flops += 2 * module.in_features * module.out_features * rows * (3 if output.requires_grad else 1)

    @property
    def largest(self) -> tuple[int, int, int]:
        """(rows, in, out) of the call with the most rows x in x out."""
        return max(self.shapes, key=math.prod)

    def close(self) -> None:
        for h in self._handles:
            h.remove()


def _agent(nets: ActorCritic, n_blocks: int, batch: int, device: str) -> SACAgent:
    normalizer = RunningNormalizer(_obs_dim(n_blocks))
    normalizer.update(np.random.default_rng(1).normal(size=(1000, _obs_dim(n_blocks))))
    return SACAgent(nets, SACConfig(batch_size=batch, device=device), normalizer, seed=0)


def _nets(kind: str, hidden: int, n_blocks: int) -> ActorCritic:
    return build_actor_critic(
        NetworkConfig(kind=kind, hidden=hidden), obs_dim=_obs_dim(n_blocks),
        goal_dim=configuration_dim(n_blocks), action_dim=4, seed=0,
    )  # fmt: skip


def compile_agent(agent: SACAgent) -> None:
    """Wrap the agent's actor, critic and target critic in ``torch.compile``.

    An ``OptimizedModule`` holds the very module it wraps, so the optimisers and the Polyak step (which
    hold parameter lists taken at construction) keep acting on the same tensors.
    """
    agent.actor = torch.compile(agent.actor)
    agent.critic = torch.compile(agent.critic)
    agent.critic_target = torch.compile(agent.critic_target)


class Timing:
    """Per-call seconds of one variant over interleaved rounds, by wall clock and by process CPU time."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def measure(self, fn: Callable[[Any], object], items: Sequence[Any], device: torch.device) -> None:
        """Time ``fn(item)`` for every item and record the per-call means."""
        _sync(device)
        wall, cpu = time.perf_counter(), time.process_time()
        for item in items:
            fn(item)
        _sync(device)
        self.wall.append((time.perf_counter() - wall) / len(items))
        self.cpu.append((time.process_time() - cpu) / len(items))

    @property
    def wall_s(self) -> float:
        return statistics.median(self.wall)

    @property
    def cpu_s(self) -> float:
        return statistics.median(self.cpu)


def update_flops(agent: SACAgent, batch: TransitionBatch) -> tuple[int, tuple[int, int, int]]:
    """FLOPs of one update and the (rows, in, out) shape of its largest Linear call."""
    counter = LinearFlopCounter([agent.actor, agent.critic, agent.critic_target])
    agent.update(batch)
    counter.close()
    return counter.flops, counter.largest


def matmul_rates(shape: tuple[int, int, int], device: torch.device) -> tuple[float, float]:
    """FLOP/s of (rows x in) @ (in x out) float32 by wall clock and by process CPU time."""
    rows, n_in, n_out = shape
    a = torch.randn(rows, n_in, device=device)
    b = torch.randn(n_in, n_out, device=device)
    one = 2 * rows * n_in * n_out
    reps = int(min(200, max(5, 5e9 // one)))  # about 5 GFLOP per measurement
    for _ in range(3):
        torch.matmul(a, b)
    _sync(device)
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(reps):
        torch.matmul(a, b)
    _sync(device)
    flops = one * reps
    return flops / (time.perf_counter() - wall), flops / max(time.process_time() - cpu, 1e-9)


def _compiled_graphs() -> int:
    """Graphs torch.compile has captured so far in this process (to catch recompilation while timing)."""
    from torch._dynamo.utils import counters

    return int(counters["stats"]["unique_graphs"])


def _short(error: BaseException, width: int = 160) -> str:
    """The first line of an error, cut to ``width`` and safe in a Markdown cell."""
    lines = str(error).strip().splitlines()
    text = f"{type(error).__name__}: {lines[0] if lines else ''}".replace("|", "/")
    return text if len(text) <= width else text[: width - 1] + "…"


def compiled_variant(
    kind: str, args: argparse.Namespace, batches: list[TransitionBatch]
) -> tuple[SACAgent | None, float, str]:
    """A compiled dense agent warmed up on ``batches``, its compile seconds, and a note: the loss check
    against an eager agent from the same weights on ``batches[0]``, or why compilation failed."""
    eager = _agent(_nets(kind, args.hidden, args.blocks), args.blocks, args.batch, args.device)
    agent = _agent(_nets(kind, args.hidden, args.blocks), args.blocks, args.batch, args.device)
    reference = eager.update(batches[0])
    try:
        compile_agent(agent)
        start = time.perf_counter()
        metrics = agent.update(batches[0])
        compile_s = time.perf_counter() - start
        for b in batches[1:3]:  # later calls must hit the compiled graphs
            agent.update(b)
    except Exception as error:  # inductor needs a working C++ toolchain; report rather than crash
        return None, math.nan, f"compile failed: {_short(error)}"
    diffs = {
        name: abs(metrics[name] - reference[name]) / max(abs(reference[name]), 1e-12)
        for name in ("loss/critic", "loss/actor")
    }
    ok = all(d <= CHECK_TOLERANCE for d in diffs.values())
    detail = ", ".join(
        f"{name} eager {reference[name]:.6g} compiled {metrics[name]:.6g} (rel. diff {d:.1e})"
        for name, d in diffs.items()
    )
    return agent, compile_s, f"{'OK' if ok else 'MISMATCH'} within {CHECK_TOLERANCE:g}: {detail}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--blocks", type=int, default=5)
    parser.add_argument("--hidden", type=int, default=256, help="NetworkConfig.hidden")
    parser.add_argument("--kinds", nargs="+", default=["gnn", "relation"], choices=["gnn", "relation"])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--updates", type=int, default=10, help="updates (and HER samples) per timed round")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-loop", action="store_true", help="skip the per-edge-loop reference")
    parser.add_argument("--compile", action="store_true", help="add a torch.compile variant per network")
    parser.add_argument("--her-strategy", choices=[s.value for s in HERStrategy], default=None)
    parser.add_argument("--her-k", type=float, default=None)
    parser.add_argument("--rollouts", type=int, default=2000, help="random rollouts in the replay")
    parser.add_argument("--out", type=Path, default=None, help="append the Markdown table to this file")
    args = parser.parse_args()
    torch.set_num_threads(1)
    inductor_cache = None
    if args.compile:
        import torch._inductor.config as inductor_config

        inductor_config.compile_threads = 1  # no pool of compile workers beside the benchmark
        # a fresh cache, so the compile time is a cold compilation's, not a lookup of earlier runs' code
        inductor_cache = tempfile.TemporaryDirectory(prefix="bench_sac_inductor_")
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = inductor_cache.name
    device = torch.device(args.device)
    n_edges = args.blocks * (args.blocks - 1)
    her = HERConfig()
    strategy = HERStrategy(args.her_strategy) if args.her_strategy is not None else her.strategy
    her_k = args.her_k if args.her_k is not None else her.k
    replay = random_replay(args.blocks, args.rollouts)
    sampler = MultiCriteriaRelabeler(args.blocks, strategy, her_k, her.reward)
    rng = np.random.default_rng(0)
    batches = [sampler.sample(replay, args.batch, rng) for _ in range(args.updates)]
    load_before = Path("/proc/loadavg").read_text().split()[:3]

    agents: dict[tuple[str, str], SACAgent] = {}
    flops: dict[str, int] = {}
    largest: dict[str, tuple[int, int, int]] = {}
    for kind in args.kinds:
        agents[kind, "dense"] = _agent(
            _nets(kind, args.hidden, args.blocks), args.blocks, args.batch, args.device
        )
        if not args.no_loop:
            loop_nets = _nets(kind, args.hidden, args.blocks)
            agents[kind, "per-edge loop"] = _agent(
                ActorCritic(*loop_reference(loop_nets.actor, loop_nets.critic)),
                args.blocks,
                args.batch,
                args.device,
            )
        flops[kind], largest[kind] = update_flops(agents[kind, "dense"], batches[0])
    for agent in agents.values():  # warm-up
        for b in batches[:2]:
            agent.update(b)

    compile_s: dict[str, float] = {}
    compile_note: dict[str, str] = {}
    if args.compile:
        for kind in args.kinds:
            agent, compile_s[kind], compile_note[kind] = compiled_variant(kind, args, batches)
            print(
                f"torch.compile {kind}: first update {compile_s[kind]:.1f} s; {compile_note[kind]}",
                flush=True,
            )
            if agent is not None:
                agents[kind, "dense, torch.compile"] = agent

    graphs_before = _compiled_graphs()
    timings = {key: Timing() for key in agents}
    sampling = Timing()
    matmul_wall: dict[str, list[float]] = {kind: [] for kind in args.kinds}
    matmul_cpu: dict[str, list[float]] = {kind: [] for kind in args.kinds}
    for round_ in range(args.repeats):  # interleaved, so load changes hit every variant alike
        for kind in args.kinds:
            rate = matmul_rates(largest[kind], device)
            matmul_wall[kind].append(rate[0])
            matmul_cpu[kind].append(rate[1])
        sampling.measure(lambda _: sampler.sample(replay, args.batch, rng), range(args.updates), device)
        for key, agent in agents.items():
            timings[key].measure(agent.update, batches, agent.device)
        summary = ", ".join(f"{k[0]}/{k[1]} {t.cpu[-1] * 1e3:.0f} ms" for k, t in timings.items())
        print(
            f"round {round_ + 1}/{args.repeats} (CPU ms/update): {summary}; "
            f"HER sample {sampling.cpu[-1] * 1e3:.1f} ms",
            flush=True,
        )
    rate_wall = {kind: statistics.median(v) for kind, v in matmul_wall.items()}
    rate_cpu = {kind: statistics.median(v) for kind, v in matmul_cpu.items()}
    load_after = Path("/proc/loadavg").read_text().split()[:3]
    recompiled = _compiled_graphs() - graphs_before
    if inductor_cache is not None:
        inductor_cache.cleanup()

    command = (
        f"python benchmarks/bench_sac_update.py --batch {args.batch} --blocks {args.blocks} "
        f"--hidden {args.hidden} --kinds {' '.join(args.kinds)} --device {args.device} "
        f"--updates {args.updates} --repeats {args.repeats} "
        f"--her-strategy {strategy.value} --her-k {her_k:g} --rollouts {args.rollouts}"
        + (" --no-loop" if args.no_loop else "")
        + (" --compile" if args.compile else "")
    )
    references = "; ".join(
        f"{kind}: ({r} x {i}) @ ({i} x {o}) {rate_wall[kind] / 1e9:.1f} GFLOP/s wall, "
        f"{rate_cpu[kind] / 1e9:.1f} GFLOP/s CPU time"
        for kind, (r, i, o) in largest.items()
    )
    lines = [
        f"### batch {args.batch}, {args.blocks} blocks ({n_edges} edges), hidden {args.hidden}, "
        f"device {args.device}, 1 thread",
        "",
        f"- `{command}`",
        f"- {platform.machine()}, {os.cpu_count()} logical CPUs, torch {torch.__version__}; "
        f"/proc/loadavg before {' '.join(load_before)}, after {' '.join(load_after)}",
        f"- medians over {args.repeats} interleaved rounds of {args.updates} updates; wall clock and process "
        "CPU time (CPU time excludes the time other processes held the core)",
        f"- reference: torch.matmul float32 at each network's largest Linear call (rows x in @ in x out): "
        f"{references}",
        f"- HER: MultiCriteriaRelabeler({strategy.value}, k = {her_k:g}, {her.reward.value}) on "
        f"{args.rollouts} random rollouts of {HORIZON} steps: {sampling.wall_s * 1e3:.2f} ms wall, "
        f"{sampling.cpu_s * 1e3:.2f} ms CPU per sample of {args.batch}",
    ]
    if args.compile:
        lines.append(f"- graphs compiled during the timed rounds (0: no recompilation): {recompiled}")
    for kind, note in compile_note.items():
        first = (
            ""
            if math.isnan(compile_s[kind])
            else f"first update {compile_s[kind]:.1f} s wall (compilation); "
        )
        lines.append(f"- torch.compile {kind}: {first}{note}")
    lines += [
        "",
        "| network | implementation | GFLOP / update | ms / update (wall) | ms / update (CPU) "
        "| HER sample ms (CPU) | update + sample ms (CPU) | fraction of matmul, update (wall) "
        "| fraction of matmul, update (CPU) | fraction of matmul, update + sampling (CPU) "
        "| speed-up vs loop (CPU) | compile s |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    sample_s = sampling.cpu_s
    for kind in args.kinds:
        for label in ("dense", "per-edge loop", "dense, torch.compile"):
            timing = timings.get((kind, label))
            if timing is None:
                if label == "dense, torch.compile" and kind in compile_note:  # compilation failed
                    lines.append(f"| {kind} | {label}: {compile_note[kind]} |" + " – |" * 10)
                continue
            loop = timings.get((kind, "per-edge loop"))
            speedup = f"{loop.cpu_s / timing.cpu_s:.2f}x" if loop is not None else "–"
            compiled = f"{compile_s[kind]:.1f}" if label == "dense, torch.compile" else "–"
            f = flops[kind]
            lines.append(
                f"| {kind} | {label} | {f / 1e9:.2f} | "
                f"{timing.wall_s * 1e3:.1f} | {timing.cpu_s * 1e3:.1f} | "
                f"{sample_s * 1e3:.1f} | {(timing.cpu_s + sample_s) * 1e3:.1f} | "
                f"{f / timing.wall_s / rate_wall[kind]:.2f} | {f / timing.cpu_s / rate_cpu[kind]:.2f} | "
                f"{f / (timing.cpu_s + sample_s) / rate_cpu[kind]:.2f} | {speedup} | {compiled} |"
            )
    table = "\n".join(lines)
    print(table)
    if args.out is not None:
        with args.out.open("a", encoding="utf-8") as out:
            out.write(table + "\n\n")


if __name__ == "__main__":
    main()
