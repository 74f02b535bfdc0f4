"""Throughput of the batched Fetch Manipulate env against the raw physics limit, measured in one run.

For each (K worlds, threads): env steps/s of ``FetchManipulateVectorEnv.step`` (actions in, full
observations, configurations and rewards out) and of the bare physics on the same model and state,
``mujoco.batch.Batch.step(nstep=20)`` with the same thread count, fed the same random actions through
``mocap_pos``/``ctrl`` (two numpy writes per step). Both reset every 50 steps. The two are
interleaved in each repeat, so machine load hits both alike; the best repeat of each is kept. The env's
own per-step work without physics (action checks and writes, observations, configurations, rewards)
is timed separately: it bounds the ratio whatever the load.

Usage:  python benchmarks/bench_fetch_env.py [--envs 16 64] [--threads 1 2] [--repeats 3]
Writes benchmarks/results/fetch_env.json and prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from hme.envs import fetch_core as core
from hme.envs.fetch_core import ACTION_SCALE
from hme.envs.vector import FetchManipulateVectorEnv

RESET_EVERY = 50
WORLD_STEPS = 4800
"""World steps per measurement (K x env steps)."""


def busy_seconds() -> float:
    """CPU-seconds all processes have spent busy since boot (from /proc/stat)."""
    fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    user, nice, system, _idle, _iowait, irq, softirq, steal = (int(x) for x in fields[:8])
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def own_seconds() -> float:
    times = os.times()
    return times.user + times.system


def timed(run, steps: int) -> tuple[float, float]:
    """Seconds ``run(steps)`` takes, and the CPU-seconds other processes used meanwhile."""
    busy, own, start = busy_seconds(), own_seconds(), time.perf_counter()
    run(steps)
    wall = time.perf_counter() - start
    foreign = (busy_seconds() - busy) - (own_seconds() - own)
    return wall, max(foreign, 0.0)


def bench(num_envs: int, threads: int, n_blocks: int, repeats: int, seed: int) -> dict:
    env = FetchManipulateVectorEnv(num_envs, n_blocks=n_blocks, num_threads=threads)
    raw_env = FetchManipulateVectorEnv(num_envs, n_blocks=n_blocks, num_threads=threads)
    steps = max(WORLD_STEPS // num_envs, RESET_EVERY)
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, num_envs, 4)).astype(np.float32)

    def run_env(n: int) -> None:
        env.reset(seed=seed)
        for t in range(n):
            if t and t % RESET_EVERY == 0:
                env.reset()
            env.step(actions[t])

    batch = raw_env.batch
    raw_env.reset(seed=seed)
    start_rows = np.array(batch.state)
    mocap, ctrl, gripper = batch.bind("mocap_pos"), batch.bind("ctrl"), batch.bind("xpos")
    body = raw_env._ids.gripper_body

    def run_raw(n: int) -> None:
        batch.state[:] = start_rows
        for t in range(n):
            if t and t % RESET_EVERY == 0:
                batch.state[:] = start_rows
            mocap[:, 0] = gripper[:, body] + ACTION_SCALE * actions[t, :, :3]
            ctrl[:] = actions[t, :, 3:4] + 0.05
            batch.step(nstep=raw_env.n_substeps)

    def env_overhead(n: int) -> None:
        """The env's own work per step, without the physics: action checks and writes, obs, rewards."""
        goals = env.goals
        for t in range(n):
            clipped = core.check_actions(actions[t], num_envs, batched=True)
            core.apply_actions(env._world, env._ids, clipped)
            achieved = core.achieved_configurations(env._world, env._ids)
            core.observe(env._world, env._ids)
            env.compute_reward(achieved, goals, None)

    run_env(RESET_EVERY)  # warm up caches and bound fields
    run_raw(RESET_EVERY)
    overhead = min(timed(env_overhead, steps)[0] for _ in range(repeats)) / steps
    env_runs, raw_runs = [], []
    for _ in range(repeats):
        env_runs.append(timed(run_env, steps))
        raw_runs.append(timed(run_raw, steps))
    env.close()
    raw_env.close()
    best_env = min(env_runs)
    best_raw = min(raw_runs)
    wall_total = sum(w for w, _ in env_runs + raw_runs)
    return {
        "num_envs": num_envs,
        "threads": threads,
        "env_steps_per_measurement": steps * num_envs,
        "vector_env_steps_per_s": steps * num_envs / best_env[0],
        "raw_env_steps_per_s": steps * num_envs / best_raw[0],
        "raw_physics_steps_per_s": steps * num_envs * raw_env.n_substeps / best_raw[0],
        "ratio": best_raw[0] / best_env[0],
        "env_overhead_ms_per_step": 1e3 * overhead,
        "raw_physics_ms_per_step": 1e3 * best_raw[0] / steps,
        "all_vector_env_steps_per_s": [steps * num_envs / w for w, _ in env_runs],
        "all_raw_env_steps_per_s": [steps * num_envs / w for w, _ in raw_runs],
        "foreign_cpu_fraction": sum(f for _, f in env_runs + raw_runs) / (wall_total * (os.cpu_count() or 1)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[16, 64])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--n-blocks", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "fetch_env.json")
    args = parser.parse_args()

    load_before = Path("/proc/loadavg").read_text().split()[:3]
    grid = [(k, threads) for k in args.envs for threads in args.threads]
    rows = [bench(k, threads, args.n_blocks, args.repeats, args.seed) for k, threads in grid]
    load_after = Path("/proc/loadavg").read_text().split()[:3]
    result = {
        "command": (
            f"python benchmarks/bench_fetch_env.py --envs {' '.join(map(str, args.envs))} "
            f"--threads {' '.join(map(str, args.threads))} --n-blocks {args.n_blocks} "
            f"--repeats {args.repeats}"
        ),
        "machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine()},
        "versions": {
            "mujoco": mujoco.__version__,
            "numpy": np.__version__,
            "python": platform.python_version(),
        },
        "loadavg_before": load_before,
        "loadavg_after": load_after,
        "n_blocks": args.n_blocks,
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", dir=args.out.parent, suffix=".tmp", delete=False) as handle:
        json.dump(result, handle, indent=2)
    os.replace(handle.name, args.out)

    print(f"loadavg before {' '.join(load_before)}, after {' '.join(load_after)}")
    print(
        "| K | threads | vector env steps/s | raw physics (env steps/s) | raw physics steps/s | ratio "
        "| env overhead / physics per step | others' CPU |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['num_envs']} | {r['threads']} | {r['vector_env_steps_per_s']:,.0f} | "
            f"{r['raw_env_steps_per_s']:,.0f} | {r['raw_physics_steps_per_s']:,.0f} | {r['ratio']:.2f} | "
            f"{r['env_overhead_ms_per_step']:.2f} / {r['raw_physics_ms_per_step']:.1f} ms | "
            f"{100 * r['foreign_cpu_fraction']:.0f} % |"
        )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
