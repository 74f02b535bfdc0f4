"""Time goal-space generation, cache loading and the simulated partner's hot paths.

Usage::

    python benchmarks/bench_goal_spaces.py --out benchmarks/results/goal_spaces.md

Generation runs from scratch (no cache) in this one process; each number is the median of
``--repeats`` runs. ``observe`` is timed on a batch of 1 000 configurations of the 5-block oracle
(70 % oracle nodes, 30 % random ±1 vectors), both into a fresh partner and into one that has already
seen them.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hme.goals import generate_goal_space, goal_space_names, load_goal_space
from hme.partners.simulated import SimulatedSocialPartner
from hme.semantics.configuration import Configuration


def median_seconds(action: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        action()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def observation_batch(n_nodes_vectors: np.ndarray, rng: np.random.Generator, size: int = 1000) -> np.ndarray:
    nodes = n_nodes_vectors[rng.integers(n_nodes_vectors.shape[0], size=int(0.7 * size))]
    noise = rng.choice(np.array([-1, 1], dtype=np.int8), size=(size - nodes.shape[0], nodes.shape[1]))
    return np.concatenate([nodes, noise])[rng.permutation(size)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None, help="write the markdown report here")
    args = parser.parse_args()

    lines = [
        "| space | N | nodes | edges | generate (s) | load from cache (ms) |",
        "|---|---|---|---|---|---|",
    ]
    with tempfile.TemporaryDirectory() as root:
        for name in goal_space_names():
            for n_blocks in range(2, 6):
                seconds = median_seconds(lambda n=name, b=n_blocks: generate_goal_space(n, b), args.repeats)
                space = load_goal_space(name, n_blocks, root=root)  # writes the cache file
                loading = median_seconds(
                    lambda n=name, b=n_blocks: load_goal_space(n, b, root=root), args.repeats
                )
                size = f"{space.n_nodes} | {space.n_edges}"
                lines.append(f"| {name} | {n_blocks} | {size} | {seconds:.3f} | {1e3 * loading:.1f} |")

    oracle = generate_goal_space("oracle", 5)
    vectors = oracle.vectors()
    batch = observation_batch(vectors, np.random.default_rng(0))
    fresh = median_seconds(
        lambda: SimulatedSocialPartner(oracle, np.random.default_rng(0)).observe(batch), 5 * args.repeats
    )
    partner = SimulatedSocialPartner(oracle, np.random.default_rng(0))
    partner.observe(batch)
    warm = median_seconds(lambda: partner.observe(batch), 5 * args.repeats)
    construct = median_seconds(
        lambda: SimulatedSocialPartner(oracle, np.random.default_rng(0)), 5 * args.repeats
    )
    coplanar = Configuration.coplanar(5)
    frontier = median_seconds(lambda: [partner.propose_frontier() for _ in range(1000)], args.repeats) / 1000
    beyond = (
        median_seconds(lambda: [partner.propose_beyond(coplanar) for _ in range(1000)], args.repeats) / 1000
    )

    report = [
        "# Goal-space benchmarks",
        "",
        "Command: `python benchmarks/bench_goal_spaces.py --out benchmarks/results/goal_spaces.md`",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores (one used), "
        f"Python {platform.python_version()}, numpy {np.__version__}. Medians of {args.repeats} runs.",
        "",
        "## Generation (from scratch) and cache loading",
        "",
        *lines,
        "",
        "## Simulated partner on the 5-block oracle (13 086 nodes)",
        "",
        "| operation | time |",
        "|---|---|",
        f"| construct a partner (class ids of all nodes) | {1e3 * construct:.2f} ms |",
        f"| `observe` 1 000 configurations, fresh partner (incl. construction) | {1e3 * fresh:.2f} ms |",
        f"| `observe` the same 1 000 again (nothing new) | {1e3 * warm:.2f} ms |",
        f"| `propose_frontier()` | {1e6 * frontier:.1f} µs |",
        f"| `propose_beyond(coplanar)` | {1e6 * beyond:.1f} µs |",
        "",
    ]
    text = "\n".join(report)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
