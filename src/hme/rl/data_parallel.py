"""Data-parallel SAC updates: one update shared by L processes, one CPU core each (``trainer.learners``).

The updates are about 90 % of a Fetch training cycle at the sizes that learn, and one update is one
process's work (``torch.set_num_threads(1)``), so a single learner leaves every other core idle. With L
learners the main process (rank 0) and L - 1 learner processes each hold a replica of the agent (networks,
optimisers, alpha, auxiliaries, noise generator). For each update:

1. rank 0 samples and normalises the full batch of ``sac.batch_size`` transitions, as one learner does,
   and sends each learner process its contiguous block of rows (``rows r*B//L`` to ``(r+1)*B//L``);
2. every learner runs :meth:`hme.rl.sac.SACAgent.update_tensors` on its rows with a :class:`Shard`: its
   mean losses are weighted by its share of the batch, its action noise is its rows of the full batch's
   draw (so every replica's generator advances alike), and the gradients are summed over the learners
   (gloo ``allreduce``) before each optimiser step, twice per update (critic; then actor, alpha and
   auxiliaries together, with the update's metrics);
3. every replica applies the same summed gradients, so the replicas stay equal bit for bit, and rank 0's
   agent is the run's agent (acting, evaluation, checkpoints).

The summed gradient is that of the full batch's mean loss up to floating-point rounding: a run with L
learners learns as a one-learner run on the same batch would, but its numbers are not the same bits. The
same seed and L give the same metrics. Learner processes take rank 0's state before their first update
and again after a checkpoint is loaded (:meth:`DataParallelUpdates.invalidate`), and the state of its
noise generator before every run of updates (acting draws from it in between). They are started with
the ``spawn`` method, exit when rank 0 closes them or goes away, and a learner that fails makes rank 0's
next exchange raise with the learner's exit code.
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing
import multiprocessing.connection
import shutil
import sys
import tempfile
import traceback
from collections.abc import Callable
from datetime import timedelta
from pathlib import Path
from typing import Any, TypeVar

import torch
import torch.distributed as dist

from hme.rl.her import TransitionBatch
from hme.rl.sac import SACAgent, Shard, TensorBatch

_T = TypeVar("_T")

EXCHANGE_TIMEOUT_S = 600.0
"""Longest wait of one gloo exchange (a learner's first update includes its start-up)."""

_UPDATE_TAG = 0


def shard_rows(batch_size: int, learners: int, rank: int) -> slice:
    """The contiguous rows of a ``batch_size`` batch that learner ``rank`` of ``learners`` computes."""
    if not 0 <= rank < learners:
        raise ValueError(f"rank must be in [0, {learners}), got {rank}")
    if batch_size < learners:
        raise ValueError(f"a batch of {batch_size} transitions cannot be shared by {learners} learners")
    return slice(rank * batch_size // learners, (rank + 1) * batch_size // learners)


def _process_group(store_path: str, rank: int, learners: int) -> Any:
    """A gloo process group of its own (no global default group), met through a file store."""
    store = dist.FileStore(store_path, learners)  # type: ignore[attr-defined]
    return dist.ProcessGroupGloo(store, rank, learners, timedelta(seconds=EXCHANGE_TIMEOUT_S))


def _summing(group: Any) -> Callable[[list[torch.Tensor], torch.Tensor | None], torch.Tensor | None]:
    """``reduce(grads, extra)`` of a :class:`Shard`: one allreduce of the flattened gradients (and
    ``extra``), written back into the gradients in place; returns the summed ``extra``."""

    def reduce(grads: list[torch.Tensor], extra: torch.Tensor | None) -> torch.Tensor | None:
        parts = [g.reshape(-1) for g in grads] + ([] if extra is None else [extra.reshape(-1)])
        flat = torch.cat(parts)
        group.allreduce([flat]).wait()
        sizes = [p.numel() for p in parts]
        chunks = flat.split(sizes)
        torch._foreach_copy_(grads, [c.view_as(g) for c, g in zip(chunks, grads, strict=False)])
        return None if extra is None else chunks[-1].view_as(extra)

    return reduce


def _pack(batch: TensorBatch) -> tuple[torch.Tensor, list[tuple[int, ...]]]:
    """The batch's fields side by side in one (B, width) tensor, and each field's shape after B."""
    rows = batch.obs.shape[0]
    shapes = [tuple(field.shape[1:]) for field in batch]
    return torch.cat([field.reshape(rows, -1) for field in batch], dim=1), shapes


def _widths(shapes: list[tuple[int, ...]]) -> list[int]:
    """Columns of each field in a packed batch."""
    return [int(torch.Size(shape).numel()) for shape in shapes]


def _unpack(packed: torch.Tensor, shapes: list[tuple[int, ...]]) -> TensorBatch:
    rows = packed.shape[0]
    fields = packed.split(_widths(shapes), dim=1)
    return TensorBatch(*(f.reshape(rows, *shape) for f, shape in zip(fields, shapes, strict=True)))


def _serve(
    rank: int,
    learners: int,
    store_path: str,
    build_agent: Callable[[], Any],
    conn: multiprocessing.connection.Connection,
) -> None:
    """A learner process: builds its replica, then follows rank 0's messages until told to stop."""
    try:
        agent: SACAgent = build_agent()
        conn.send(("ready",))
        group = _process_group(store_path, rank, learners)
        reduce = _summing(group)
        while True:
            try:
                message = conn.recv()
            except EOFError:  # rank 0 went away
                return
            kind = message[0]
            if kind == "stop":
                return
            if kind == "state":
                agent.load_state_dict(message[1])
            elif kind == "get_state":
                conn.send(agent.state_dict())
            elif kind == "update":
                _, updates, batch_size, shapes, generator_state = message
                agent.generator.set_state(generator_state)
                rows = shard_rows(batch_size, learners, rank)
                shard = Shard(rows, batch_size, (rows.stop - rows.start) / batch_size, reduce)
                buffer = torch.empty(rows.stop - rows.start, sum(_widths(shapes)))
                for _ in range(updates):
                    group.recv([buffer], 0, _UPDATE_TAG).wait()
                    agent.update_tensors(_unpack(buffer, shapes), shard)
            else:
                raise ValueError(f"unknown message {kind!r}")
    except Exception:
        text = traceback.format_exc()
        sys.stderr.write(text)
        sys.stderr.flush()
        with contextlib.suppress(OSError):
            conn.send(("error", text))
        raise SystemExit(1) from None


class DataParallelUpdates:
    """Rank 0's side of data-parallel SAC updates: the learner processes and the batch hand-out.

    Args:
        agent: the run's agent (rank 0's replica; acting, evaluation and checkpoints use it).
        learners: processes sharing each update, this one included (>= 2).
        build_agent: a picklable callable that builds an identical agent in a fresh process (its state
            is then loaded from ``agent``).

    Use :meth:`begin` before a run of updates, then :meth:`update` once per batch.
    """

    def __init__(self, agent: SACAgent, learners: int, build_agent: Callable[[], Any]) -> None:
        if isinstance(learners, bool) or not isinstance(learners, int) or learners < 2:
            raise ValueError(f"learners must be an integer >= 2, got {learners!r}")
        if not dist.is_available():
            raise RuntimeError(
                "data-parallel updates need torch.distributed, which this torch build lacks; "
                "use trainer.learners=1"
            )
        if agent.device.type != "cpu":
            raise ValueError(f"data-parallel updates run on the CPU, got an agent on {agent.device}")
        shard_rows(agent.config.batch_size, learners, 0)  # refuses a batch smaller than the learners
        self.agent = agent
        self.learners = learners
        self._dir = Path(tempfile.mkdtemp(prefix="hme-learners-"))
        store_path = str(self._dir / "store")
        context = multiprocessing.get_context("spawn")
        self._conns: list[multiprocessing.connection.Connection] = []
        self._processes: list[Any] = []
        for rank in range(1, learners):
            parent, child = context.Pipe()
            process = context.Process(
                target=_serve,
                args=(rank, learners, store_path, build_agent, child),
                name=f"hme-learner-{rank}",
                daemon=True,
            )
            process.start()
            child.close()
            self._conns.append(parent)
            self._processes.append(process)
        self._group: Any = None
        self._store_path = store_path
        self._stale = True
        self._pending = 0  # updates announced by begin() and not run yet
        self._announce: int | None = None  # updates of begin() whose message waits for the first batch
        self._reduce: Any = None

    @property
    def pids(self) -> list[int]:
        """Process ids of the learner processes (rank 1 first)."""
        return [process.pid for process in self._processes]

    def invalidate(self) -> None:
        """The agent's state changed outside an update (a checkpoint was loaded): resend it first."""
        self._stale = True

    def begin(self, updates: int) -> None:
        """Announce ``updates`` updates (the learner processes then expect that many batches)."""
        if self._pending:
            raise RuntimeError(f"{self._pending} announced updates were not run before begin({updates})")
        if updates < 0:
            raise ValueError(f"updates must be >= 0, got {updates}")
        self._announce = updates
        self._pending = updates

    def _connect(self) -> None:
        """Wait until every learner process has built its replica, then meet them in the process group."""
        if self._group is not None:
            return
        for rank, (conn, process) in enumerate(zip(self._conns, self._processes, strict=True), start=1):
            while not conn.poll(0.5):
                if not process.is_alive():
                    raise RuntimeError(self._failure(rank))
            message = conn.recv()
            if message[0] == "error":
                raise RuntimeError(f"learner process {rank} failed to start:\n{message[1]}")
        self._group = self._checked(lambda: _process_group(self._store_path, 0, self.learners))
        self._reduce = _summing(self._group)

    def _send(self, message: tuple[Any, ...]) -> None:
        for rank, conn in enumerate(self._conns, start=1):
            try:
                conn.send(message)
            except (BrokenPipeError, ConnectionResetError, EOFError) as error:
                raise RuntimeError(self._failure(rank)) from error

    def _failure(self, rank: int | None = None) -> str:
        dead = [
            f"learner process {r} exited with code {p.exitcode}"
            for r, p in enumerate(self._processes, start=1)
            if (rank is None or r == rank) and not p.is_alive()
        ]
        what = "; ".join(dead) if dead else "a learner process stopped answering"
        return f"data-parallel update failed: {what} (its error, if any, is printed above)"

    def _checked(self, exchange: Callable[[], _T]) -> _T:
        """Run ``exchange``; an error it raises while a learner process is dead names that process."""
        try:
            return exchange()
        except RuntimeError as error:
            if all(process.is_alive() for process in self._processes):
                raise
            raise RuntimeError(self._failure()) from error

    def _send_shard(self, packed: torch.Tensor, batch_size: int, rank: int) -> Any:
        """Send learner ``rank`` its rows of the packed batch; returns the send's work handle."""
        return self._group.send(
            [packed[shard_rows(batch_size, self.learners, rank)].contiguous()], rank, _UPDATE_TAG
        )

    def update(self, batch: TransitionBatch) -> dict[str, float]:
        """One data-parallel SAC update on ``batch`` (the full batch, as one learner would take it)."""
        if self._pending <= 0:
            raise RuntimeError("update() called without begin(): announce the run of updates first")
        b = self.agent.to_tensors(batch)
        batch_size = b.obs.shape[0]
        if batch_size != self.agent.config.batch_size:
            raise ValueError(
                f"batch has {batch_size} transitions, the learner processes expect sac.batch_size = "
                f"{self.agent.config.batch_size}"
            )
        packed, shapes = _pack(b)
        if self._announce is not None:
            if self._stale:
                self._send(("state", self.agent.state_dict()))
                self._stale = False
            # acting draws from the agent's generator between runs of updates, so its state goes along
            generator = self.agent.generator.get_state()
            self._send(("update", self._announce, batch_size, shapes, generator))
            self._announce = None
            self._connect()
        sends = [
            self._checked(functools.partial(self._send_shard, packed, batch_size, r))
            for r in range(1, self.learners)
        ]
        rows = shard_rows(batch_size, self.learners, 0)
        shard = Shard(rows, batch_size, (rows.stop - rows.start) / batch_size, self._reduce)
        own = TensorBatch(*(field[rows] for field in b))
        metrics = self._checked(lambda: self.agent.update_tensors(own, shard))
        for work in sends:
            self._checked(work.wait)
        self._pending -= 1
        return metrics

    def replica_states(self) -> list[dict[str, Any]]:
        """The learner processes' agent states, rank 1 first (to check that the replicas agree)."""
        if self._pending:
            raise RuntimeError("replica_states() in the middle of announced updates")
        self._connect()
        self._send(("get_state",))
        return [conn.recv() for conn in self._conns]

    def close(self) -> None:
        """Stop the learner processes and remove the rendezvous files. Learners interrupted in the middle
        of announced updates (an error or Ctrl-C in the main process) wait for batches, not messages, so
        they are terminated at once."""
        for conn in self._conns:
            with contextlib.suppress(OSError, EOFError):
                conn.send(("stop",))
        for process in self._processes:
            process.join(timeout=0 if self._pending else 10)
            if process.is_alive():
                process.terminate()
                process.join(timeout=5)
        for conn in self._conns:
            conn.close()
        self._conns, self._processes = [], []
        self._group = None
        self._pending = 0
        shutil.rmtree(self._dir, ignore_errors=True)

    def __del__(self) -> None:
        if getattr(self, "_processes", None):
            self.close()


__all__ = ["EXCHANGE_TIMEOUT_S", "DataParallelUpdates", "shard_rows"]
