"""End-to-end throughput of the Fetch training loop: env steps/s, updates/s and the per-phase profile.

Runs the real trainer (:class:`hme.train.fetch_trainer.FetchTrainer`) of a preset for a few cycles and reports
where the time goes: ``physics`` (vector-env steps and resets), ``inference`` (one batched actor call per
step), ``updates`` (SAC + multi-criteria HER sampling) and ``bookkeeping`` (goal memory, graph, replay,
normaliser, planning). Options of using 2 cores are measured as separate modes:

* ``sequential``: one process, physics on ``--physics-threads`` threads of the vector env's pool, then the
  learner (one torch thread). ``--physics-threads 2`` is the "2 physics threads + sequential learner" option.
* ``overlap``: an upper bound of "a collector process beside a learner process": the collection of a cycle
  and the updates of a cycle timed in two processes running at the same time (each one thread); the loop
  would take max(collect, update) per cycle instead of their sum. (With cycle k collecting with the weights
  of cycle k-1, the overlap needs the collector to lag by one cycle, which changes what the paper runs.)

Usage::

    python benchmarks/bench_training_loop.py --preset individual --scale tiny --cycles 6 \
        --physics-threads 1 --out benchmarks/results/training_loop.json
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing as mp
import os
import platform
import time
from pathlib import Path
from typing import Any


def _trainer(preset: str, scale: str, overrides: list[str], seed: int) -> Any:
    from hme.experiments.presets import resolve
    from hme.train.fetch_trainer import FetchTrainer
    from hme.train.trainer import TrainerContext

    config = resolve(preset, scale, overrides, seed=seed, epochs=1)
    return FetchTrainer(config, TrainerContext(None, logging.getLogger("bench"), "cpu"))


def sequential(preset: str, scale: str, overrides: list[str], cycles: int) -> dict[str, Any]:
    """Warm the replay with one cycle, then time ``cycles`` cycles of the real loop."""
    trainer = _trainer(preset, scale, [*overrides, "trainer.warmup_episodes=0"], seed=0)
    try:
        trainer._cycle(trainer.act)
        trainer.profile.take()
        before = dict(trainer.counters)
        start = time.perf_counter()
        cpu_start = time.process_time()
        for _ in range(cycles):
            trainer._cycle(trainer.act)
        wall = time.perf_counter() - start
        cpu = time.process_time() - cpu_start
        profile = trainer.profile.take()
        steps = trainer.counters["env_steps"] - before["env_steps"]
        updates = trainer.counters["updates"] - before["updates"]
        return {
            "mode": "sequential",
            "cycles": cycles,
            "wall_s": wall,
            "process_cpu_s": cpu,
            "env_steps": steps,
            "updates": updates,
            "env_steps_per_s": steps / wall,
            "updates_per_s": updates / wall,
            "physics_steps_per_s": steps / profile["profile/physics"],
            "update_ms": 1000 * profile["profile/updates"] / max(updates, 1),
            "profile_s": profile,
            "profile_fraction": {key: value / wall for key, value in profile.items()},
        }
    finally:
        trainer.close()


def _phase_worker(preset: str, scale: str, overrides: list[str], cycles: int, phase: str, queue: Any) -> None:
    import torch

    torch.set_num_threads(1)
    trainer = _trainer(preset, scale, [*overrides, "trainer.warmup_episodes=0"], seed=0)
    trainer.runner.collect(
        trainer.settings.rollouts_per_world,
        trainer.act,
        trainer.memory,
        trainer.graph,
        trainer.collect_rng,
        trainer._store,
        trainer.profile,
    )
    start = time.perf_counter()
    for _ in range(cycles):
        if phase == "collect":
            trainer.runner.collect(
                trainer.settings.rollouts_per_world,
                trainer.act,
                trainer.memory,
                trainer.graph,
                trainer.collect_rng,
                trainer._store,
                trainer.profile,
            )
        else:
            for _ in range(trainer.settings.updates_per_cycle):
                batch = trainer.sampler.sample(
                    trainer.replay, trainer.agent.config.batch_size, trainer.her_rng
                )
                trainer.agent.update(batch)
    queue.put((phase, time.perf_counter() - start))
    trainer.close()


def overlap(preset: str, scale: str, overrides: list[str], cycles: int) -> dict[str, Any]:
    """Collection and updates of ``cycles`` cycles in two processes at once."""
    context = mp.get_context("spawn")
    queue = context.Queue()
    workers = [
        context.Process(target=_phase_worker, args=(preset, scale, overrides, cycles, phase, queue))
        for phase in ("collect", "update")
    ]
    start = time.perf_counter()
    for worker in workers:
        worker.start()
    times = dict(queue.get() for _ in workers)
    for worker in workers:
        worker.join()
    wall = time.perf_counter() - start
    return {
        "mode": "overlap",
        "cycles": cycles,
        "collect_s": times["collect"],
        "update_s": times["update"],
        "cycle_s_bound": max(times.values()) / cycles,
        "wall_s_incl_startup": wall,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--preset", default="individual")
    parser.add_argument("--scale", default="tiny")
    parser.add_argument("--cycles", type=int, default=6)
    parser.add_argument("--physics-threads", type=int, nargs="+", default=[1])
    parser.add_argument("--overlap", action="store_true", help="also measure the two-process overlap bound")
    parser.add_argument("--set", dest="overrides", action="append", default=[], help="key.sub=value")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    import torch

    torch.set_num_threads(1)
    results: dict[str, Any] = {
        "command": "python benchmarks/bench_training_loop.py " + " ".join(os.sys.argv[1:]),
        "machine": {
            "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
            "loadavg_before": Path("/proc/loadavg").read_text().split()[:3],
        },
        "preset": args.preset,
        "scale": args.scale,
        "overrides": args.overrides,
        "runs": [],
    }
    for threads in args.physics_threads:
        overrides = [*args.overrides, f"trainer.physics_threads={threads}"]
        row = sequential(args.preset, args.scale, overrides, args.cycles)
        row["physics_threads"] = threads
        results["runs"].append(row)
        print(json.dumps(row, indent=1), flush=True)
    if args.overlap:
        row = overlap(args.preset, args.scale, [*args.overrides, "trainer.physics_threads=1"], args.cycles)
        results["runs"].append(row)
        print(json.dumps(row, indent=1), flush=True)
    results["machine"]["loadavg_after"] = Path("/proc/loadavg").read_text().split()[:3]
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        temp = args.out.with_suffix(".tmp")
        temp.write_text(json.dumps(results, indent=1) + "\n")
        os.replace(temp, args.out)


if __name__ == "__main__":
    main()
