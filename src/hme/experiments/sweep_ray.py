"""The Ray backend of sweeps: one Ray task per run, on a running Ray cluster or a local Ray instance.

Ray is an optional extra (``pip install "help-me-explore[ray]"``), imported only when this backend is
built. Each run is a task with its own resource request (``num_cpus``, ``num_gpus``), no automatic
retries (``max_retries=0``) and a fresh worker process (``max_calls=1``, as the local pool's
``max_tasks_per_child=1``), so a run under Ray gives the same metrics as under the local pool. The task
calls :func:`hme.experiments.sweep.execute_job`: it writes to the run directory itself, so every node
must see the sweep directory at the same path (a shared filesystem, as on a SLURM cluster).

A failed run (an exception, a killed worker, a lost node) is reported with its error while the others
go on; re-running the sweep resumes it from its last checkpoint. Ctrl-C cancels the pending runs and
interrupts the running ones, which stop with their last checkpoint on disk (a second Ctrl-C kills them).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import socket
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

from hme.experiments.sweep import JobResult, RunJob, execute_job

RAY_INSTALL = 'pip install "help-me-explore[ray]"'

#: The states a run of the backend goes through, in the order of the progress line.
PROGRESS_STATES: tuple[str, ...] = ("pending", "running", "done", "failed")

#: Environment variables the driver passes on to the runs (workers do not inherit the driver's).
FORWARDED_ENV: tuple[str, ...] = ("HME_PLUGINS",)


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped a Ray sweep: pending runs were cancelled, running ones stopped (all resumable)."""


def import_ray() -> ModuleType:
    """Import Ray, or raise ImportError with the install command (one line)."""
    try:
        import ray
    except ImportError:
        raise ImportError(f"--backend ray needs Ray, which is not installed: {RAY_INSTALL}") from None
    return ray


def default_cpus(config: Mapping[str, Any]) -> int:
    """CPUs one run keeps busy, from its resolved config (the request when --cpus-per-run is not given).

    A Fetch run steps its worlds on a physics pool of ``physics_threads`` threads (unset: one per world
    is what the pool can use) and updates on ``learners`` cores (one per learner process); with
    ``loop: sequential`` the two phases alternate, with ``loop: overlapped`` they run at the same time.
    Other runs (maze) use one core.
    """
    trainer = config.get("trainer") or {}
    if config.get("kind") != "fetch":
        return 1
    physics = int(trainer.get("physics_threads") or trainer.get("worlds") or 1)
    learners = int(trainer.get("learners") or 1)
    return physics + learners if trainer.get("loop") == "overlapped" else max(physics, learners)


def _ray_task(job: RunJob) -> Iterator[tuple[str, int, str] | JobResult]:
    """The task of one run: reports where it started, then runs the job and yields its result."""
    yield ("started", os.getpid(), socket.gethostname())
    yield execute_job(job)


class RayBackend:
    """Runs each sweep job as a Ray task (see the module docstring).

    Args:
        address: the cluster to join (``auto``: the one running on this machine, or ``RAY_ADDRESS``);
            None starts a local Ray instance for the sweep and stops it afterwards.
        cpus_per_run: CPUs requested per run (default: :func:`default_cpus` of each run's config).
        gpus_per_run: GPUs requested per run, fractions allowed (default: 1 for ``device: cuda`` runs,
            else 0); above 0 only for ``device: cuda`` runs.
        on_progress: called with the counts of :data:`PROGRESS_STATES` whenever they change.
        on_message: called with one-line notices (an interrupt, requests no node can satisfy).
        stop_timeout_s: after Ctrl-C, how long to wait for the running runs to stop before killing them.
    """

    def __init__(
        self,
        address: str | None = None,
        *,
        cpus_per_run: float | None = None,
        gpus_per_run: float | None = None,
        on_progress: Callable[[Mapping[str, int]], None] | None = None,
        on_message: Callable[[str], None] | None = None,
        stop_timeout_s: float = 120.0,
    ) -> None:
        if cpus_per_run is not None and not cpus_per_run > 0:
            raise ValueError(f"--cpus-per-run must be > 0, got {cpus_per_run}")
        if gpus_per_run is not None and not gpus_per_run >= 0:
            raise ValueError(f"--gpus-per-run must be >= 0, got {gpus_per_run}")
        if address is not None and not address.strip():
            raise ValueError("--address must name a cluster (HOST:PORT or auto), got an empty string")
        self.ray = import_ray()
        self.address = address
        self.cpus_per_run = cpus_per_run
        self.gpus_per_run = gpus_per_run
        self.on_progress = on_progress or (lambda counts: None)
        self.on_message = on_message or (lambda text: None)
        self.stop_timeout_s = stop_timeout_s

    def resources(self, job: RunJob) -> tuple[float, float]:
        """The (CPUs, GPUs) a job requests; raises ValueError for GPUs asked for a run not on CUDA."""
        device = job.config.get("device", "cpu")
        gpus = self.gpus_per_run if self.gpus_per_run is not None else (1.0 if device == "cuda" else 0.0)
        if gpus > 0 and device != "cuda":
            raise ValueError(
                f"--gpus-per-run {gpus:g} needs --device cuda; {job.preset} seed{job.seed} runs on {device}"
            )
        cpus = self.cpus_per_run if self.cpus_per_run is not None else default_cpus(job.config)
        return float(cpus), float(gpus)

    def run(self, jobs: Sequence[RunJob], on_result: Callable[[JobResult], None]) -> list[JobResult]:
        """Submit every job as a task and gather the results as they end (see the class docstring)."""
        requests = [self.resources(job) for job in jobs]  # bad requests fail before Ray starts
        ray = self.ray
        started_here = not ray.is_initialized()
        if started_here:
            self._connect()
        try:
            self._check_requests(requests, local=started_here and self.address is None)
            return _Gather(self, jobs, requests, on_result).run()
        finally:
            if started_here:
                ray.shutdown()

    def _connect(self) -> None:
        ray = self.ray
        options: dict[str, Any] = {"log_to_driver": False, "logging_level": logging.WARNING}
        if self.address is None:
            options["include_dashboard"] = False
        try:
            ray.init(address=self.address, **options)
        except Exception as exc:
            where = f"the Ray cluster at {self.address}" if self.address else "a local Ray instance"
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            raise ValueError(f"cannot connect to {where}: {type(exc).__name__}: {first}") from None

    def _check_requests(self, requests: Sequence[tuple[float, float]], local: bool) -> None:
        """Requests larger than every node: an error on a local instance, else a notice (nodes may join)."""
        nodes = [node.get("Resources", {}) for node in self.ray.nodes() if node.get("Alive")]
        for index, name in ((0, "CPU"), (1, "GPU")):
            largest = max((float(node.get(name, 0)) for node in nodes), default=0.0)
            wanted = max((request[index] for request in requests), default=0.0)
            if wanted <= largest:
                continue
            flag = f"--{name.lower()}s-per-run"
            if local:  # no node will ever join a Ray instance started for this sweep
                raise ValueError(
                    f"a run asks for {wanted:g} {name}s but this machine's Ray instance has {largest:g} "
                    f"(set {flag})"
                )
            self.on_message(
                f"no node of the Ray cluster has {wanted:g} {name}s (largest: {largest:g}); runs asking "
                f"for them wait until such a node joins ({flag} sets the request)"
            )


class _Gather:
    """One ``RayBackend.run``: the submitted tasks, their states, and the results so far."""

    def __init__(
        self,
        backend: RayBackend,
        jobs: Sequence[RunJob],
        requests: Sequence[tuple[float, float]],
        on_result: Callable[[JobResult], None],
    ) -> None:
        self.backend, self.ray, self.on_result = backend, backend.ray, on_result
        env = {name: os.environ[name] for name in FORWARDED_ENV if name in os.environ}
        # max_calls=1 (a fresh worker per run) can only be given here, not in .options()
        task = self.ray.remote(max_calls=1, max_retries=0)(_ray_task)
        self.tasks: dict[Any, RunJob] = {}
        self.where: dict[Any, str] = {}
        self.state = {(job.preset, job.seed): "pending" for job in jobs}
        self.results: list[JobResult] = []
        self.stopping = False
        for job, (cpus, gpus) in zip(jobs, requests, strict=True):
            options: dict[str, Any] = {
                "num_cpus": cpus,
                "num_gpus": gpus,
                "max_retries": 0,
                "name": f"hme:{job.preset}:seed{job.seed}",
            }
            if env:
                options["runtime_env"] = {"env_vars": env}
            # workers start in another directory (and on other nodes): give them an absolute path
            submitted = dataclasses.replace(job, out_dir=Path(job.out_dir).absolute())
            self.tasks[task.options(**options).remote(submitted)] = job
        self._progress()

    def run(self) -> list[JobResult]:
        try:
            while self.tasks:
                self._step(timeout_s=1.0)
        except KeyboardInterrupt:
            self._stop()
            raise SweepInterrupted() from None
        return self.results

    def _step(self, timeout_s: float) -> None:
        ready, _ = self.ray.wait(list(self.tasks), num_returns=1, timeout=timeout_s)
        for generator in ready:
            job = self.tasks[generator]
            key = (job.preset, job.seed)
            try:
                item = self.ray.get(next(generator))
            except StopIteration:
                item = JobResult(job, "failed", "the Ray task ended without a result")
            except Exception as exc:  # a killed worker, a lost node, a failed runtime env, a cancel
                if self.stopping:  # cancelled by the interrupt: stopped at its last checkpoint, not failed
                    del self.tasks[generator]
                    self.state[key] = "stopped"
                    continue
                where = self.where.get(generator, "before it started")
                lines = str(exc).strip().splitlines()
                detail = f"{type(exc).__name__}: {lines[0] if lines else ''}"
                item = JobResult(job, "failed", f"Ray task failed ({where}): {detail}\n{exc}")
            if isinstance(item, tuple):
                _, pid, host = item
                self.where[generator] = f"worker pid {pid} on {host}"
                self.state[key] = "running"
            else:
                result = dataclasses.replace(item, job=job)
                del self.tasks[generator]
                self.state[key] = "failed" if result.status == "failed" else "done"
                self.results.append(result)
                self.on_result(result)
            self._progress()

    def _progress(self) -> None:
        counts = {name: 0 for name in PROGRESS_STATES}
        for state in self.state.values():
            if state in counts:
                counts[state] += 1
        self.backend.on_progress(counts)

    def _stop(self) -> None:
        """Ctrl-C: cancel every task (pending ones never start, running ones get KeyboardInterrupt)."""
        running = sum(state == "running" for state in self.state.values())
        pending = sum(state == "pending" for state in self.state.values())
        self.backend.on_message(
            f"interrupted: cancelling {pending} pending run(s), stopping {running} running at their last "
            "checkpoint (Ctrl-C again kills them)"
        )
        self.stopping = True
        for generator in self.tasks:
            self.ray.cancel(generator)
        deadline = time.monotonic() + self.backend.stop_timeout_s
        try:
            while self.tasks and time.monotonic() < deadline:
                self._step(timeout_s=1.0)
        except KeyboardInterrupt:
            pass
        for generator in self.tasks:
            self.ray.cancel(generator, force=True)
