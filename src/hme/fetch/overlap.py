"""The overlapped training loop of the Fetch trainer (``trainer.loop: overlapped``).

Collection (physics and batched policy inference) runs in a second thread while the main thread runs the
cycle's SAC updates; ``mujoco.batch`` steps and torch ops release the GIL, so the two use two cores. The
schedule is fixed, so the same seed gives the same metrics. Cycles are separated by a barrier; in cycle k:

* the collector acts with a :class:`PolicySnapshot` taken at the start of cycle k: the actor weights left
  by cycle k-1's updates (the weights sequential collection acts with too) and the observation normaliser
  with the data of cycles up to k-1, frozen for the whole cycle (sequential collection sees the statistics
  grow after every rollout). Its action noise comes from its own torch generator (checkpointed);
* the updates sample the replay as it stood after cycle k-1, normalised with those same statistics:
  cycle k's rollouts are staged by the collector and merged into the replay and the normaliser at the
  barrier, rollout by rollout in collection order, as sequential mode stores them. The one exception is a
  cycle that starts with an empty replay (a run's first cycle): its updates wait for the merge;
* the goal memory, the semantic graph and the social episodes are updated by the collector after every
  rollout, in the order sequential mode uses (the learner never touches them); the active-query update
  and the counters run at the barrier, after both threads are done. Evaluations stay sequential.

So the weights a rollout is collected with are as old as in sequential mode, but the updates of cycle k
learn from data up to cycle k-1 instead of k. Checkpoints are taken between cycles, where nothing is
staged, so a killed and resumed run gives the rows of an uninterrupted one.
"""

from __future__ import annotations

import concurrent.futures
import copy
import time
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch

from hme.fetch.episodes import Profile, RolloutBatch
from hme.seeding import FetchStream, stream_state

if TYPE_CHECKING:
    from torch import nn

    from hme.agent.value_disagreement import QEnsemble
    from hme.fetch.cycles import ActFn, CycleSteps, EnsembleT
    from hme.rl.sac import SACAgent


class PolicySnapshot:
    """The actor, normalisers and extra modules the collector acts with while the learner trains the
    originals: copies refreshed at every cycle barrier (:meth:`refresh`), never written by the learner.

    It offers what :func:`hme.agent.value_disagreement.candidate_q_values` reads from an agent
    (``inputs``, ``actor``), so ``acl-vds`` scores its candidate goals with the snapshot too.
    """

    def __init__(self, agent: SACAgent, seed: int, modules: tuple[nn.Module, ...] = ()) -> None:
        self.device = agent.device
        self.actor = copy.deepcopy(agent.actor).requires_grad_(False)
        self.obs_normalizer = copy.deepcopy(agent.obs_normalizer)
        self.goal_normalizer = copy.deepcopy(agent.goal_normalizer)
        self._sources = (agent.actor, *modules)
        self.modules = tuple(copy.deepcopy(module).requires_grad_(False) for module in modules)
        self._targets = (self.actor, *self.modules)
        state = stream_state(seed, FetchStream.SNAPSHOT)  # the collector's action noise
        self.generator = torch.Generator(device=self.device).manual_seed(int(state[0]) << 32 | int(state[1]))

    @torch.no_grad()
    def refresh(self, agent: SACAgent) -> None:
        """Copy the agent's current weights and normaliser statistics."""
        for target, source in zip(self._targets, self._sources, strict=True):
            for dst, src in zip(target.state_dict().values(), source.state_dict().values(), strict=True):
                dst.copy_(src)
        self.obs_normalizer.load_state_dict(agent.obs_normalizer.state_dict())
        if self.goal_normalizer is not None and agent.goal_normalizer is not None:
            self.goal_normalizer.load_state_dict(agent.goal_normalizer.state_dict())

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(x, dtype=np.float32), device=self.device)

    def inputs(
        self, obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Raw (B, ·) arrays as network inputs, normalised as :meth:`hme.rl.sac.SACAgent.inputs` does."""
        normalize = (lambda x: x) if self.goal_normalizer is None else self.goal_normalizer.normalize
        return (
            self._tensor(self.obs_normalizer.normalize(obs)),
            self._tensor(normalize(achieved)),
            self._tensor(normalize(goal)),
        )

    @torch.inference_mode()
    def act(self, obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """float32 (B, action_dim) sampled actions in [-1, 1] (the stochastic training policy)."""
        from hme.rl.sac import tanh_gaussian_action

        mean, log_std = self.actor(*self.inputs(obs, achieved, goal))
        return tanh_gaussian_action(mean, log_std, self.generator).cpu().numpy()

    def state_dict(self) -> dict[str, Any]:
        """The noise generator's state (the weights are refreshed from the agent at every cycle)."""
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.generator.set_state(state["generator"])


class OverlappedLoop:
    """Runs the cycle's steps (:class:`~hme.fetch.cycles.CycleSteps`) with collection in a worker thread;
    a :class:`~hme.fetch.cycles.CycleLoop`.

    Args:
        agent: the trainer's agent (the snapshot copies its actor and normalisers).
        seed: the run seed (the snapshot's noise stream derives from it).
        ensemble: the ``acl-vds`` Q-ensemble, or None; its snapshot scores candidate goals during collection.
    """

    concurrent = True

    def __init__(self, agent: SACAgent, seed: int, ensemble: QEnsemble | None = None) -> None:
        self.snapshot = PolicySnapshot(agent, seed, () if ensemble is None else (ensemble,))
        self._pool: ThreadPoolExecutor | None = None

    def acting(self, agent: SACAgent, ensemble: EnsembleT) -> tuple[PolicySnapshot, EnsembleT]:
        """Collection acts, and ``acl-vds`` scores its candidates, with the snapshot and its copies."""
        # the snapshot's first module is its copy of the ensemble it was built with
        return self.snapshot, cast("EnsembleT", None if ensemble is None else self.snapshot.modules[0])

    def _executor(self) -> ThreadPoolExecutor:
        """The collector thread. It sets the main thread's torch thread count for itself: OpenMP and MKL
        keep that count per thread, and a new thread left at the default (every CPU) ran the actor's
        matrix products on a team of spinning threads, 10x slower on 2 busy cores."""
        if self._pool is None:
            self._pool = concurrent.futures.ThreadPoolExecutor(
                max_workers=1,
                thread_name_prefix="collector",
                initializer=torch.set_num_threads,
                initargs=(torch.get_num_threads(),),
            )
        return self._pool

    def cycle(self, steps: CycleSteps, act: ActFn) -> int:
        """One cycle: collection in the worker beside the updates, then the barrier (merge, counters).

        ``act`` is the trainer's stochastic policy (replaced by the snapshot's) or the warm-up's random
        actions. Returns the episodes started."""
        self.snapshot.refresh(steps.agent)
        policy = self.snapshot.act if act == steps.act else act
        staged: list[RolloutBatch] = []
        profile = Profile()
        store = partial(steps.store, staged=staged, profile=profile)

        def collect() -> Any:
            begin = time.perf_counter()
            counts = steps.collect(policy, store, profile)
            return counts, time.perf_counter() - begin

        learn_now = steps.has_data()
        future = self._executor().submit(collect)
        try:
            if learn_now:
                steps.update()
        except BaseException:
            concurrent.futures.wait([future])  # the collector must be done before the error leaves
            raise
        waited = time.perf_counter()
        counts, collect_s = future.result()
        waited = time.perf_counter() - waited
        with steps.profile("bookkeeping"):
            for batch in staged:
                steps.merge(batch)
        steps.count(counts)
        if not learn_now:
            steps.update()
        steps.update_queries()
        seconds = steps.profile.seconds
        for phase, value in profile.seconds.items():
            seconds[phase] += value
        for name, value in (("collection", collect_s), ("barrier_wait", waited)):
            seconds[name] = seconds.get(name, 0.0) + value
        return int(counts.episodes)

    def state_dict(self) -> dict[str, Any]:
        return {"snapshot": self.snapshot.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.snapshot.load_state_dict(state["snapshot"])

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
