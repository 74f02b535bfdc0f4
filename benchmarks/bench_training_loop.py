"""End-to-end throughput of the Fetch training loop: env steps/s, updates/s and the per-phase profile.

Runs the real trainer (:class:`hme.fetch.trainer.FetchTrainer`) of a preset for a few cycles and reports
where the time goes: ``physics`` (vector-env steps and resets), ``inference`` (one batched actor call per
step), ``updates`` (SAC + multi-criteria HER sampling) and ``bookkeeping`` (goal memory, graph, replay,
normaliser, planning). Modes, all measured in the same run:

* ``sequential``: ``trainer.loop=sequential``, physics on ``--physics-threads`` threads of the vector env's
  pool, then the learner (one torch thread); the per-phase times are the phases measured alone.
* ``overlapped`` (``--loops sequential overlapped``): ``trainer.loop=overlapped``, collection in a second
  thread beside the updates (:mod:`hme.fetch.overlap`). Reports the wall time per cycle against the longer
  phase of the sequential run of the same settings (``cycle_over_longer_phase``) and the cores the process
  used on average (process CPU time / wall time, every thread counted).
* ``learners`` (``--learners 1 2``): each loop again with ``trainer.learners`` data-parallel learner
  processes (:mod:`hme.rl.data_parallel`); cores used then counts the learner processes' CPU time too,
  read from ``/proc``, and ``speedup_over_sequential`` compares with the one-learner sequential cycle.
* The loop settings of a scale are built side by side and their cycles timed in turn, one cycle of each
  per round (``"timed": "interleaved"`` in their rows), so that the ratios between them compare cycles
  run within seconds of each other: this VM's speed drifts by 10-20 % over minutes.
* ``overlap`` (``--overlap``): the older two-process bound: the collection and the updates of a cycle timed
  in two processes running at the same time.
* ``collection`` (``--collection-worlds K ...``): collection alone (:meth:`EpisodeRunner.collect` with the
  policy's batched inference, planning, resets and the trainer's bookkeeping) against the raw
  ``mujoco.batch`` physics of the same model, K and thread count: ``Batch.step(nstep=20)`` after writing
  the actions into ``mocap_pos``/``ctrl``, the state restored every rollout. Two raw runs: uniform random
  actions (as ``bench_fetch_env.py``), and the actions the collection itself just took, replayed (the
  untrained policy's actions make contact-rich, costlier physics than uniform ones, so this one isolates
  what collection adds to the physics). Interleaved in each repeat, the best repeat of each kept; for each
  ``--scales`` entry (tiny: 2 blocks, small: 3 blocks).
* ``learner`` (``--report``): the trainer's own SAC update on batches its HER sampler draws from its replay,
  against a one-thread ``torch.matmul`` at the update's largest Linear call (FLOPs from the Linear layers,
  as ``bench_sac_update.py`` counts them), sampling timed apart.

``--report`` runs, for every ``--scales`` entry, the learner, the collection at the scale's own number of
worlds and the loops, and ends with the four ratios of the loop measured in that one run: collection / raw
physics, learner / matmul, cycle / longer phase, and cores used (the ``ratios`` entry of the JSON).

Usage::

    python benchmarks/bench_training_loop.py --preset individual --scale tiny --cycles 6 \
        --physics-threads 1 --loops sequential overlapped --out benchmarks/results/training_loop.json
    python benchmarks/bench_training_loop.py --collection-worlds 4 16 64 --scales tiny small \
        --physics-threads 1 --loops --out benchmarks/results/collection.json
    python benchmarks/bench_training_loop.py --report --scales tiny small --loops sequential overlapped \
        --learners 1 2 --cycles 3 --physics-threads 1 --out benchmarks/results/training_loop_report.json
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
    from hme.config.presets import resolve
    from hme.fetch.trainer import FetchTrainer
    from hme.train.trainer import TrainerContext

    config = resolve(preset, scale, overrides, seed=seed, epochs=1)
    return FetchTrainer(config, TrainerContext(None, logging.getLogger("bench"), "cpu"))


def _learner_cpu_s(trainer: Any) -> float:
    """CPU seconds used so far by the trainer's learner processes (``trainer.learners`` > 1; Linux)."""
    if trainer._parallel is None:
        return 0.0
    ticks = os.sysconf("SC_CLK_TCK")
    total = 0
    for pid in trainer._parallel.pids:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        total += int(fields[11]) + int(fields[12])  # utime, stime
    return total / ticks


class TimedLoop:
    """One loop setting's trainer (``trainer.loop``, ``trainer.learners``), warmed by one cycle (which fills
    the replay and starts any learner processes), whose cycles are then timed one at a time.

    A trainer between cycles uses no CPU (its collector thread, physics pool and learner processes wait),
    so the settings of one scale live side by side and their cycles are timed in turn
    (:func:`loop_rows`)."""

    def __init__(self, preset: str, scale: str, overrides: list[str], loop: str, learners: int) -> None:
        settings = [
            *overrides,
            "trainer.warmup_episodes=0",
            f"trainer.loop={loop}",
            f"trainer.learners={learners}",
        ]
        self.learners = learners
        self.mode = loop if learners == 1 else f"{loop}, {learners} learners"
        self.trainer = _trainer(preset, scale, settings, seed=0)
        self.trainer._cycle(self.trainer.act)
        self.trainer.profile.take()
        self.cycles, self.wall, self.cpu, self.env_steps, self.updates = 0, 0.0, 0.0, 0, 0
        self.profile: dict[str, float] = {}

    def time_cycle(self) -> None:
        """Run and time one more cycle."""
        trainer = self.trainer
        before = dict(trainer.counters)
        learner_cpu = _learner_cpu_s(trainer)
        start, cpu_start = time.perf_counter(), time.process_time()
        trainer._cycle(trainer.act)
        self.wall += time.perf_counter() - start
        self.cpu += time.process_time() - cpu_start + _learner_cpu_s(trainer) - learner_cpu
        for key, value in trainer.profile.take().items():
            self.profile[key] = self.profile.get(key, 0.0) + value
        self.env_steps += trainer.counters["env_steps"] - before["env_steps"]
        self.updates += trainer.counters["updates"] - before["updates"]
        self.cycles += 1

    def row(self) -> dict[str, Any]:
        """The timed cycles' throughput and per-phase profile."""
        profile, wall, cycles = self.profile, self.wall, self.cycles
        collect = profile.get("profile/collection")  # the overlapped loop's collector, beside the updates
        if collect is None:
            collect = sum(profile[f"profile/{phase}"] for phase in ("physics", "inference", "bookkeeping"))
        return {
            "mode": self.mode,
            "learners": self.learners,
            "cycles": cycles,
            "cycle_s": wall / cycles,
            "cores_used": self.cpu / wall,
            "collect_s_per_cycle": collect / cycles,
            "update_s_per_cycle": profile["profile/updates"] / cycles,
            "wall_s": wall,
            "process_cpu_s": self.cpu,  # the learner processes' CPU time included
            "env_steps": self.env_steps,
            "updates": self.updates,
            "env_steps_per_s": self.env_steps / wall,
            "updates_per_s": self.updates / wall,
            "physics_steps_per_s": self.env_steps / profile["profile/physics"],
            "update_ms": 1000 * profile["profile/updates"] / max(self.updates, 1),
            "profile_s": profile,
            "profile_fraction": {key: value / wall for key, value in profile.items()},
        }

    def close(self) -> None:
        self.trainer.close()


def loop_rows(
    preset: str, scale: str, overrides: list[str], cycles: int, loops: list[str], learners: list[int]
) -> list[dict[str, Any]]:
    """Every loop with every number of learners, each with its speed-up over the one-learner sequential
    loop and (overlapped) its cycle over the longer phase of the sequential loop with the same learners.

    The settings' cycles are timed in turn (a cycle of each, ``cycles`` times), so that a slow spell of the
    machine falls on every setting alike instead of on whichever ran then: the ratios compare cycles
    measured within seconds of each other."""
    timers: list[TimedLoop] = []
    try:
        for count in learners:
            for loop in loops:
                timers.append(TimedLoop(preset, scale, overrides, loop, count))
        for _ in range(cycles):
            for timer in timers:
                timer.time_cycle()
        rows = [timer.row() for timer in timers]
    finally:
        for timer in timers:
            timer.close()
    by_loop = {row["mode"]: {**row, "scale": scale, "timed": "interleaved"} for row in rows}
    sequential_rows = {r["learners"]: r for r in by_loop.values() if r["mode"].startswith("sequential")}
    for mode, row in by_loop.items():
        if mode != "sequential" and 1 in sequential_rows:  # against the one-learner sequential loop
            row["speedup_over_sequential"] = sequential_rows[1]["cycle_s"] / row["cycle_s"]
        alone = sequential_rows.get(row["learners"])
        if mode.startswith("overlapped") and alone is not None:  # same learners, phases alone
            longer = max(alone["collect_s_per_cycle"], alone["update_s_per_cycle"])
            row["cycle_over_longer_phase"] = row["cycle_s"] / longer
    return list(by_loop.values())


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
        trainer.store,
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
                trainer.store,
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


def collection(
    preset: str, scale: str, worlds: int, threads: int, rollouts: int, repeats: int, overrides: list[str]
) -> dict[str, Any]:
    """Env steps/s of the trainer's collection and of raw ``mujoco.batch`` physics (same model, K, threads)"""
    import numpy as np

    from hme.envs import fetch_core as core
    from hme.envs.fetch_core import ACTION_SCALE
    from hme.envs.vector import FetchManipulateVectorEnv

    settings = [
        *overrides,
        f"trainer.worlds={worlds}",
        f"trainer.physics_threads={threads}",
        f"trainer.rollouts_per_world={rollouts}",
        "trainer.warmup_episodes=0",
    ]
    trainer = _trainer(preset, scale, settings, seed=0)
    s = trainer.settings
    raw_env = FetchManipulateVectorEnv(worlds, n_blocks=s.n_blocks, num_threads=threads)
    steps = rollouts * s.rollout_length
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, worlds, 4)).astype(np.float32)
    batch = raw_env.batch
    raw_env.reset(seed=0)
    start_rows = np.array(batch.state)
    mocap, ctrl, gripper = batch.bind("mocap_pos"), batch.bind("ctrl"), batch.bind("xpos")
    body = raw_env._ids.gripper_body

    taken: list[np.ndarray] = []

    def store(rollout: Any) -> None:
        taken.append(rollout.action)
        trainer.store(rollout)

    def run_collect() -> None:
        taken.clear()
        trainer.runner.collect(
            rollouts,
            trainer.act,
            trainer.memory,
            trainer.graph,
            trainer.collect_rng,
            store,
            trainer.profile,
            trainer.social,
            trainer.counters["episodes"],
        )

    def run_raw() -> None:
        for t in range(steps):
            if t % s.rollout_length == 0:
                batch.state[:] = start_rows
            mocap[:, 0] = gripper[:, body] + ACTION_SCALE * actions[t, :, :3]
            ctrl[:] = actions[t, :, 3:4] + 0.05
            batch.step(nstep=raw_env.n_substeps)

    def run_replayed() -> None:
        """The collection's own actions (steps, K, 4), written as the env writes them."""
        replayed = np.concatenate(taken, axis=1).transpose(1, 0, 2)
        for t in range(steps):
            if t % s.rollout_length == 0:
                batch.state[:] = start_rows
            core.apply_actions(raw_env._world, raw_env._ids, replayed[t])
            batch.step(nstep=raw_env.n_substeps)

    def timed(run: Any) -> float:
        start = time.perf_counter()
        run()
        return time.perf_counter() - start

    try:
        run_collect()  # goals in memory, caches warm
        run_raw()
        run_replayed()
        trainer.profile.take()
        collect_s, raw_s, replayed_s, profiles = [], [], [], []
        for _ in range(repeats):
            collect_s.append(timed(run_collect))
            profiles.append(trainer.profile.take())
            raw_s.append(timed(run_raw))
            replayed_s.append(timed(run_replayed))
    finally:
        trainer.close()
        raw_env.close()
    best = int(np.argmin(collect_s))
    env_steps = steps * worlds
    return {
        "mode": "collection",
        "scale": scale,
        "n_blocks": s.n_blocks,
        "worlds": worlds,
        "threads": threads,
        "env_steps_per_measurement": env_steps,
        "collection_env_steps_per_s": env_steps / collect_s[best],
        "raw_physics_env_steps_per_s": env_steps / min(raw_s),
        "raw_physics_same_actions_env_steps_per_s": env_steps / min(replayed_s),
        "ratio": min(raw_s) / collect_s[best],
        "ratio_same_actions": min(replayed_s) / collect_s[best],
        "collection_ms_per_step": {
            key.removeprefix("profile/"): 1e3 * value / steps
            for key, value in profiles[best].items()
            if value > 0
        },
        "raw_physics_ms_per_step": 1e3 * min(raw_s) / steps,
        "raw_physics_same_actions_ms_per_step": 1e3 * min(replayed_s) / steps,
        "all_collection_s": collect_s,
        "all_raw_s": raw_s,
        "all_raw_same_actions_s": replayed_s,
    }


def learner(preset: str, scale: str, overrides: list[str], updates: int, repeats: int) -> dict[str, Any]:
    """The trainer's own SAC update against a one-thread ``torch.matmul`` at its largest Linear call.

    After one warm cycle (which fills the replay), ``updates`` batches are sampled from the run's replay with
    its own HER sampler, and each round times, one after the other: the matmul reference, the sampling of
    ``updates`` batches and ``updates`` SAC updates on the sampled batches (normalisation and the move to
    tensors included, as in the trainer). FLOPs are counted from the Linear layers actually called
    (``bench_sac_update.update_flops``); the rates are by process CPU time, medians over the rounds."""
    import statistics

    import torch

    from bench_sac_update import Timing, matmul_rates, update_flops

    trainer = _trainer(preset, scale, [*overrides, "trainer.warmup_episodes=0", "trainer.learners=1"], seed=0)
    device = torch.device("cpu")
    try:
        trainer._cycle(trainer.act)
        size = trainer.agent.config.batch_size

        def sample(_: object) -> object:
            return trainer.sampler.sample(trainer.replay, size, trainer.her_rng)

        batches = [sample(None) for _ in range(updates)]
        flops, largest = update_flops(trainer.agent, batches[0])
        update_timing, sample_timing, rates = Timing(), Timing(), []
        for _ in range(repeats):
            rates.append(matmul_rates(largest, device)[1])
            sample_timing.measure(sample, range(updates), device)
            update_timing.measure(trainer.agent.update, batches, device)
        network = trainer.settings.network
    finally:
        trainer.close()
    rate = statistics.median(rates)
    update_s, sample_s = update_timing.cpu_s, sample_timing.cpu_s
    return {
        "mode": "learner",
        "scale": scale,
        "n_blocks": trainer.settings.n_blocks,
        "network": network.kind,
        "hidden": network.hidden,
        "batch": size,
        "updates_per_round": updates,
        "rounds": repeats,
        "gflop_per_update": flops / 1e9,
        "largest_linear_call": list(largest),
        "matmul_gflop_per_s": rate / 1e9,
        "update_ms": 1e3 * update_s,
        "her_sampling_ms": 1e3 * sample_s,
        "fraction_of_matmul_update": flops / update_s / rate,
        "fraction_of_matmul": flops / (update_s + sample_s) / rate,
    }


def ratios(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The four ratios of the training loop, one entry per scale and setting, from the rows of one run."""
    out = []

    def entry(row: dict[str, Any], ratio: str, setting: str, value: float) -> None:
        out.append({"scale": row["scale"], "ratio": ratio, "setting": setting, "value": value})

    for r in rows:
        if r["mode"] == "collection":
            setting = f"K = {r['worlds']}, {r['threads']} physics thread(s)"
            entry(r, "collection / raw physics (random actions)", setting, r["ratio"])
            entry(r, "collection / raw physics (the collection's actions)", setting, r["ratio_same_actions"])
        elif r["mode"] == "learner":
            setting = f"{r['network']}, hidden {r['hidden']}, batch {r['batch']}"
            entry(r, "learner / matmul (update + HER sampling)", setting, r["fraction_of_matmul"])
        elif "cores_used" in r:  # a loop's row
            setting = f"{r['mode']}, {r['physics_threads']} physics thread(s)"
            if "cycle_over_longer_phase" in r:
                entry(r, "cycle / longer phase", setting, r["cycle_over_longer_phase"])
            entry(r, "cores used", setting, r["cores_used"])
    return out


def _print_collection(rows: list[dict[str, Any]]) -> None:
    print(
        "| scale | K | threads | collection env steps/s | raw physics, random actions | ratio "
        "| raw physics, the collection's actions | ratio | collection ms per step |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        parts = ", ".join(f"{key} {value:.2f}" for key, value in r["collection_ms_per_step"].items())
        print(
            f"| {r['scale']} ({r['n_blocks']} blocks) | {r['worlds']} | {r['threads']} | "
            f"{r['collection_env_steps_per_s']:,.0f} | {r['raw_physics_env_steps_per_s']:,.0f} | "
            f"{r['ratio']:.2f} | {r['raw_physics_same_actions_env_steps_per_s']:,.0f} | "
            f"{r['ratio_same_actions']:.2f} | {parts} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--preset", default="individual")
    parser.add_argument("--scale", default="tiny")
    parser.add_argument("--cycles", type=int, default=6)
    parser.add_argument("--physics-threads", type=int, nargs="+", default=[1])
    parser.add_argument(
        "--loops",
        nargs="*",
        default=["sequential"],
        choices=["sequential", "overlapped"],
        help="trainer.loop values to time end to end (none: skip)",
    )
    parser.add_argument(
        "--learners",
        type=int,
        nargs="+",
        default=[1],
        help="trainer.learners values to time with each loop (data-parallel updates)",
    )
    parser.add_argument("--overlap", action="store_true", help="also measure the two-process overlap bound")
    parser.add_argument(
        "--report",
        action="store_true",
        help="for every --scales entry: the learner against matmul, the collection at the scale's own K "
        "against the raw physics, and the loops; then the four ratios of the loop in one table",
    )
    parser.add_argument(
        "--learner-updates", type=int, default=5, help="updates per timed round of the learner (--report)"
    )
    parser.add_argument(
        "--collection-worlds", type=int, nargs="*", default=[], help="K values of the collection benchmark"
    )
    parser.add_argument("--scales", nargs="+", default=["tiny", "small"], help="scales of the collection")
    parser.add_argument("--rollouts", type=int, default=2, help="rollouts per world per collection")
    parser.add_argument("--repeats", type=int, default=3, help="repeats of the collection benchmark")
    parser.add_argument("--set", dest="overrides", action="append", default=[], help="key.sub=value")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    import torch

    from hme.config.presets import resolve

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
        "versions": {"python": platform.python_version(), "torch": torch.__version__},
        "runs": [],
    }

    def add(row: dict[str, Any]) -> None:
        row["loadavg"] = Path("/proc/loadavg").read_text().split()[:3]
        results["runs"].append(row)
        print(json.dumps(row), flush=True)

    collection_rows = []

    def add_collection(scale: str, worlds: int) -> None:
        for threads in args.physics_threads:
            row = collection(args.preset, scale, worlds, threads, args.rollouts, args.repeats, args.overrides)
            collection_rows.append(row)
            add(row)

    for scale in args.scales if args.report else [args.scale]:
        if args.report:
            add(learner(args.preset, scale, args.overrides, args.learner_updates, args.repeats))
            own = resolve(args.preset, scale, args.overrides, seed=0, epochs=1)
            add_collection(scale, own.trainer.worlds)  # the scale's own K
        for threads in args.physics_threads:
            overrides = [*args.overrides, f"trainer.physics_threads={threads}"]
            for row in loop_rows(args.preset, scale, overrides, args.cycles, args.loops, args.learners):
                row["physics_threads"] = threads
                add(row)
    for scale in args.scales if args.collection_worlds else ():
        for worlds in args.collection_worlds:
            add_collection(scale, worlds)
    if args.overlap:
        row = overlap(args.preset, args.scale, [*args.overrides, "trainer.physics_threads=1"], args.cycles)
        results["runs"].append(row)
        print(json.dumps(row, indent=1), flush=True)
    results["machine"]["loadavg_after"] = Path("/proc/loadavg").read_text().split()[:3]
    machine = results["machine"]
    print(f"loadavg before {machine['loadavg_before']}, after {machine['loadavg_after']}")
    if collection_rows:
        _print_collection(collection_rows)
    results["ratios"] = ratios(results["runs"])
    if results["ratios"]:
        print("| scale | ratio | setting | value |\n|---|---|---|---|")
        for r in results["ratios"]:
            print(f"| {r['scale']} | {r['ratio']} | {r['setting']} | {r['value']:.2f} |")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        temp = args.out.with_suffix(".tmp")
        temp.write_text(json.dumps(results, indent=1) + "\n")
        os.replace(temp, args.out)


if __name__ == "__main__":
    main()
