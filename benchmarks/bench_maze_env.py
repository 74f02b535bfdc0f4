"""Env steps per second of the point maze on both backends (numpy batched, MuJoCo looping over worlds).

Run: ``python benchmarks/bench_maze_env.py [--seconds 2] [--out benchmarks/results/maze_env.md]``.
One env step = one ``PointMazeVectorEnv.step`` row (so a call with B envs counts B steps), uniform random
actions in [-1, 1]², everything the trainer gets back included (observation dict, reward, info).
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from hme.envs.maze import PointMazeVectorEnv

CASES = [  # (maze, backend, num_envs)
    ("four-rooms", "numpy", 1),
    ("four-rooms", "numpy", 8),
    ("four-rooms", "numpy", 50),
    ("four-rooms", "numpy", 400),
    ("hard", "numpy", 1),
    ("hard", "numpy", 50),
    ("hard", "numpy", 400),
    ("four-rooms", "mujoco", 1),
    ("four-rooms", "mujoco", 50),
    ("hard", "mujoco", 50),
]


def loadavg() -> str:
    """The 1/5/15-minute load averages (the 2 cores are shared), or 'n/a' off Linux."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def steps_per_second(maze: str, backend: str, num_envs: int, seconds: float, seed: int = 0) -> float:
    """Best of three timed windows of about ``seconds / 3`` each (the least disturbed by other load)."""
    env = PointMazeVectorEnv(num_envs, maze=maze, backend=backend)
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(256, num_envs, 2))
    for a in actions[:20]:  # warm-up
        env.step(a)
    best = 0.0
    for _ in range(3):
        calls, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds / 3:
            for a in actions[:32]:
                env.step(a)
            calls += 32
            if calls % 640 == 0:  # the protocol's teleport every 20 steps
                env.reset(
                    options={
                        "reset_mask": np.ones(num_envs, dtype=bool),
                        "goal_cells": np.ones(num_envs, int),
                    }
                )
        best = max(best, calls * num_envs / (time.perf_counter() - start))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="timing budget per case")
    parser.add_argument("--out", type=Path, default=None, help="also write the markdown table here")
    args = parser.parse_args()

    lines = [
        "# Point maze env steps/s",
        "",
        "command: `python benchmarks/bench_maze_env.py "
        + f"--seconds {args.seconds:g}{'' if args.out is None else f' --out {args.out}'}`",
        "",
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs visible; "
        f"python {platform.python_version()}, numpy {np.__version__}",
        f"load average before: {loadavg()}",
        "",
        "| maze | backend | B (envs) | env steps/s |",
        "|---|---|---|---|",
    ]
    print("\n".join(lines), flush=True)
    for maze, backend, num_envs in CASES:
        rate = steps_per_second(maze, backend, num_envs, args.seconds)
        row = f"| {maze} | {backend} | {num_envs} | {rate:,.0f} |"
        print(row, flush=True)
        lines.append(row)
    lines += ["", f"load average after: {loadavg()}"]
    print(lines[-1])
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile("w", dir=args.out.parent, delete=False, suffix=".tmp") as tmp:
            tmp.write("\n".join(lines) + "\n")
        os.replace(tmp.name, args.out)


if __name__ == "__main__":
    main()
