"""Sweeps: many (preset, seed) runs under one directory, run by a pluggable backend.

``DIR/<preset>/seed<k>/`` is one run directory per preset and seed 0..K-1. Every config is resolved
in the calling process first, so a bad preset or ``--set`` fails before any run starts. A job runs
fresh, resumes an interrupted run, or is skipped when its run is finished with the same config.

The :class:`Backend` protocol is the only thing a cluster backend has to implement: it gets picklable
:class:`RunJob` values and must call :func:`execute_job` on each, somewhere. The Ray backend is in
:mod:`hme.experiments.sweep_ray` (imported only when chosen).
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

from hme.config.presets import resolve
from hme.config.run import ConfigError, config_differences, from_json_dict, to_json_dict
from hme.train.init_from import load_init_source
from hme.train.run_dir import read_config_json, read_json, read_status, write_json

SEED_FIELD = "{seed}"
"""The placeholder of ``--init-from`` templates that each run's seed replaces."""

JobStatus = Literal["finished", "skipped", "failed"]


@dataclass(frozen=True)
class RunJob:
    """One run of a sweep: where it goes and its resolved config (plain JSON data, so it pickles)."""

    preset: str
    seed: int
    out_dir: Path
    config: Mapping[str, Any]


@dataclass(frozen=True)
class JobResult:
    """How a job ended: ``finished`` (ran to its budget now), ``skipped`` (was already done) or ``failed``."""

    job: RunJob
    status: JobStatus
    message: str = ""
    last_row: Mapping[str, float] = field(default_factory=dict)


class Backend(Protocol):
    """Runs sweep jobs; must call :func:`execute_job` once per job and report every result."""

    def run(self, jobs: Sequence[RunJob], on_result: Callable[[JobResult], None]) -> list[JobResult]:
        """Execute ``jobs`` (in any order), calling ``on_result`` as each ends; return all results."""
        ...


class LocalProcessBackend:
    """A local process pool (spawn context): one fresh process per run, ``max_workers`` at a time."""

    def __init__(self, max_workers: int = 1) -> None:
        if max_workers < 1:
            raise ValueError(f"--jobs must be >= 1, got {max_workers}")
        self.max_workers = max_workers

    def run(self, jobs: Sequence[RunJob], on_result: Callable[[JobResult], None]) -> list[JobResult]:
        results: list[JobResult] = []
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(
            max_workers=self.max_workers, mp_context=context, max_tasks_per_child=1
        ) as pool:
            futures = {pool.submit(execute_job, job): job for job in jobs}
            for future in concurrent.futures.as_completed(futures):
                try:
                    result = future.result()
                except Exception as exc:  # the worker process died (e.g. killed, out of memory)
                    result = JobResult(futures[future], "failed", f"worker process failed: {exc!r}")
                results.append(result)
                on_result(result)
        return results


def plan_sweep(
    presets: Sequence[str],
    seeds: int,
    out_dir: Path,
    *,
    scale: str = "paper",
    overrides: Sequence[str] = (),
    epochs: int | None = None,
    device: str | None = None,
    init_from: str | None = None,
) -> list[RunJob]:
    """Resolve every (preset, seed) config; raises ConfigError before anything runs. ``init_from``: a
    directory template with ``{seed}`` (:data:`SEED_FIELD`), seed s of every preset starting from the run
    it names for s (``hme train --init-from``), every source checked here."""
    if init_from is not None and SEED_FIELD not in init_from:
        raise ConfigError(
            f"--init-from {init_from!r} must name each seed's source with {SEED_FIELD}, e.g. "
            f"sources/seed{SEED_FIELD} (seed s of every preset starts from the source run of seed s)"
        )
    if seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {seeds}")
    if not presets:
        raise ValueError("--presets needs at least one preset name")
    if len(set(presets)) != len(presets):
        raise ValueError(f"--presets lists a preset twice: {', '.join(presets)}")
    jobs = []
    for preset in presets:
        for seed in range(seeds):
            options = list(overrides)
            if init_from is not None:
                options.append(f"init_from={Path(init_from.replace(SEED_FIELD, str(seed))).resolve()}")
            config = resolve(preset, scale, options, seed=seed, epochs=epochs, device=device)
            load_init_source(config)  # a missing or incompatible source fails the sweep before it runs
            jobs.append(RunJob(preset, seed, Path(out_dir) / preset / f"seed{seed}", to_json_dict(config)))
    return jobs


def job_state(job: RunJob) -> tuple[Literal["fresh", "resume", "done", "conflict"], str]:
    """What a job needs: a ``fresh`` run, a ``resume``, nothing (``done``), or a ``conflict`` with a
    different config already in its directory (the reason is the second item)."""
    if not (job.out_dir / "config.json").is_file():
        return "fresh", ""
    config = from_json_dict(job.config)
    changes = config_differences(from_json_dict(read_config_json(job.out_dir)), config)
    if changes:
        return "conflict", f"{job.out_dir} holds a run with a different config: {'; '.join(changes)}"
    status = read_status(job.out_dir)
    if status is not None and status.get("finished") and status.get("epoch") == config.epochs:
        return "done", f"already finished ({config.epochs} epochs)"
    return "resume", ""


def execute_job(job: RunJob) -> JobResult:
    """Run, resume or skip one job (what a backend's worker calls); errors become a ``failed`` result."""
    from hme.train.runner import run

    try:
        state, reason = job_state(job)
        if state == "conflict":
            return JobResult(job, "failed", reason)
        if state == "done":
            return JobResult(job, "skipped", reason)
        result = run(from_json_dict(job.config), job.out_dir, resume=state == "resume", progress=False)
        return JobResult(job, "finished", "resumed" if state == "resume" else "", result.last_row)
    except Exception as exc:
        return JobResult(job, "failed", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=5)}")


def record_sweep(
    out_dir: Path,
    presets: Sequence[str],
    seeds: int,
    scale: str,
    overrides: Sequence[str],
    init_from: str | None = None,
) -> None:
    """Write ``DIR/sweep.json``; presets of earlier sweeps in the same directory keep their order first."""
    path = Path(out_dir) / "sweep.json"
    previous = read_json(path) if path.is_file() else {}
    ordered = list(previous.get("presets", []))
    ordered += [preset for preset in presets if preset not in ordered]
    record = {"presets": ordered, "seeds": seeds, "scale": scale, "overrides": list(overrides)}
    write_json(path, record | ({} if init_from is None else {"init_from": init_from}))


def sweep(
    presets: Sequence[str],
    seeds: int,
    out_dir: Path,
    *,
    scale: str = "paper",
    overrides: Sequence[str] = (),
    epochs: int | None = None,
    device: str | None = None,
    backend: Backend | None = None,
    on_result: Callable[[JobResult], None] = lambda result: None,
    init_from: str | None = None,
) -> list[JobResult]:
    """Plan and run a sweep (default backend: :class:`LocalProcessBackend` with one worker)."""
    jobs = plan_sweep(
        presets,
        seeds,
        out_dir,
        scale=scale,
        overrides=overrides,
        epochs=epochs,
        device=device,
        init_from=init_from,
    )
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    record_sweep(out_dir, presets, seeds, scale, overrides, init_from)
    backend = backend or LocalProcessBackend()
    results, pending = [], []
    for job in jobs:  # settle finished and conflicting runs here, without starting a process
        state, reason = job_state(job)
        if state in ("done", "conflict"):
            results.append(JobResult(job, "skipped" if state == "done" else "failed", reason))
            on_result(results[-1])
        else:
            pending.append(job)
    results += backend.run(pending, on_result) if pending else []
    order = {(job.preset, job.seed): index for index, job in enumerate(jobs)}
    return sorted(results, key=lambda result: order[(result.job.preset, result.job.seed)])
