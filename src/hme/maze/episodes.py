"""Vectorised maze episodes: K chains of 20-step mini-episodes in lockstep, and the per-cell evaluation.

The protocol (docs/mazes.md §2.3-§2.5, §3.2) is a small state machine per chain, run between mini-episodes in
Python (K decisions per 20 batched steps); the steps themselves are batched over chains: one policy call
and one env step per time step for all K chains.

Chain episodes (each starts at the chain's current cell, which is the start cell after a reset):

* **individual**: a goal drawn uniformly from the known goals, pursued along the planner's path (one of
  the k shortest paths with probability ``shortest_ratio``, else the safest) with the stochastic policy,
  one mini-episode per sub-goal, stopping at the first failure; then reset. No path: one direct attempt.
* **social**: the partner's frontier, reached with the deterministic policy along the safest path (stop
  and reset at the first failure); then the partner's beyond chain, pursued with the stochastic policy
  until one fails (tagged ``beyond_fail``: no goal edge; reset). A fully reached chain is followed by a
  new chain from the current cell, without reset.
* **internalization** (off by default): a stored (last reached, failed beyond goal) pair: the path to the
  reached cell, then one attempt at the goal, stochastic.

A "reset" teleports the point to the start cell keeping its heading (HMEpp ``reset_goal``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from hme.agent.goal_memory import integer_key

if TYPE_CHECKING:
    from hme.agent.goal_memory import GoalMemory
    from hme.agent.semantic_graph import SemanticGraph
    from hme.envs.maze import PointMazeVectorEnv
    from hme.partners.maze import MazeSocialPartner

PolicyFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``policy(obs (B, 6), achieved (B, 2), goal (B, 2), deterministic (B,) bool) -> actions (B, 2)``."""

# kinds of mini-episodes (codes stored per mini-episode)
INDIVIDUAL, FRONTIER, BEYOND, INTERNALIZE = 0, 1, 2, 3
KIND_NAMES = ("individual", "frontier", "beyond", "internalize")


class MiniEpisodes(NamedTuple):
    """A batch of B mini-episodes of T steps (replay layout plus the cells the graph needs)."""

    obs: np.ndarray
    """(B, T+1, 6) float32."""
    achieved: np.ndarray
    """(B, T+1, 2) float32 positions."""
    goals: np.ndarray
    """(B, 2) float32 goal positions (cell centres)."""
    actions: np.ndarray
    """(B, T, 2) float32."""
    cells: np.ndarray
    """(B, T+1) int64 cell ids along the mini-episode."""
    goal_cells: np.ndarray
    """(B,) int64."""


def run_mini_episodes(
    env: PointMazeVectorEnv, policy: PolicyFn, goal_cells: np.ndarray, deterministic: np.ndarray, steps: int
) -> MiniEpisodes:
    """One mini-episode of ``steps`` steps in every env of ``env`` towards ``goal_cells``, batched."""
    obs = env.set_goal_cells(np.asarray(goal_cells, dtype=np.int64))
    n = env.num_envs
    observations = np.empty((n, steps + 1, obs["observation"].shape[1]), dtype=np.float32)
    achieved = np.empty((n, steps + 1, 2), dtype=np.float32)
    actions = np.empty((n, steps, 2), dtype=np.float32)
    cells = np.empty((n, steps + 1), dtype=np.int64)
    goals = obs["desired_goal"]
    observations[:, 0], achieved[:, 0], cells[:, 0] = obs["observation"], obs["achieved_goal"], env.cells
    for t in range(steps):
        action = policy(obs["observation"], obs["achieved_goal"], goals, deterministic)
        actions[:, t] = action
        obs, _, _, _, info = env.step(action)
        observations[:, t + 1], achieved[:, t + 1], cells[:, t + 1] = (
            obs["observation"],
            obs["achieved_goal"],
            info["cell"],
        )
    return MiniEpisodes(
        observations,
        achieved,
        goals.astype(np.float32),
        actions,
        cells,
        np.asarray(goal_cells, dtype=np.int64).copy(),
    )


def evaluate_paths(
    env: PointMazeVectorEnv,
    policy: PolicyFn,
    sub_goals: list[list[int]],
    steps: int,
    success_distance: float,
    seed: int,
) -> np.ndarray:
    """Score 1/0 for each path, one env per path (HMEpp evaluation, docs/mazes.md §3.2), batched over paths.

    Every env starts at the start cell (seeded reset), pursues its sub-goals with the deterministic policy,
    one mini-episode each, and stops at the first sub-goal whose cell it misses; the score is 1 when the
    whole path was followed and the final position is within ``success_distance`` of the last goal.
    """
    n = env.num_envs
    if len(sub_goals) != n or any(not path for path in sub_goals):
        raise ValueError(
            f"give one non-empty list of sub-goals per env ({n}), got {[len(p) for p in sub_goals]}"
        )
    lengths = np.array([len(path) for path in sub_goals])
    table = np.array([path + [path[-1]] * (lengths.max() - len(path)) for path in sub_goals], dtype=np.int64)
    env.reset(seed=seed, options={"goal_cells": table[:, 0]})
    alive = np.ones(n, dtype=bool)
    score = np.zeros(n)
    deterministic = np.ones(n, dtype=bool)
    centres = env.layout.centre_of(table[np.arange(n), lengths - 1])
    for r in range(int(lengths.max())):
        episode = run_mini_episodes(env, policy, table[:, r], deterministic, steps)
        last = lengths == r + 1
        final = alive & last
        distance = np.linalg.norm(env.positions[final] - centres[final], axis=1)
        score[final] = distance <= success_distance
        alive &= ~last & (episode.cells[:, -1] == table[:, r])
        if not alive.any():
            break
    return score


@dataclass
class ChainState:
    """Where one chain is in its current episode."""

    mode: int = INDIVIDUAL
    """The chain's mode this cycle: INDIVIDUAL, FRONTIER (social) or INTERNALIZE."""
    kind: int = INDIVIDUAL
    """Kind of the mini-episodes in ``queue``."""
    queue: deque[int] = field(default_factory=deque)
    """Goals of the mini-episodes still planned in this phase."""
    needs_reset: bool = True
    internalize_goal: int | None = None


@dataclass(frozen=True)
class PlannerOptions:
    """How individual episodes plan (GANGSTR ``sr_and_k_distance``, docs/mazes.md §2.4)."""

    shortest_ratio: float = 0.5
    shortest_k: int = 5
    shortest_cutoff: int = 10
    max_path_nodes: int = 100


@dataclass
class EpisodeCounts:
    """Cumulative counters of started episodes and mini-episodes by kind."""

    episodes: int = 0
    social_episodes: int = 0
    internalization_episodes: int = 0
    rollouts_by_kind: list[int] = field(default_factory=lambda: [0, 0, 0, 0])
    beyond_failures: int = 0


class ChainScheduler:
    """Decides every chain's next mini-episode goal and advances its episode on the outcome."""

    def __init__(
        self,
        num_chains: int,
        start_cell: int,
        graph: SemanticGraph[int],
        memory: GoalMemory,
        partner: MazeSocialPartner,
        rng: np.random.Generator,
        planner: PlannerOptions,
        internalization_queue: deque[tuple[int, int]] | None,
    ) -> None:
        self.start_cell = start_cell
        self.graph, self.memory, self.partner, self.rng = graph, memory, partner, rng
        self.planner = planner
        self.internalization_queue = internalization_queue
        self.chains = [ChainState() for _ in range(num_chains)]
        self.counts = EpisodeCounts()

    def begin_cycle(self, modes: np.ndarray) -> None:
        """New cycle: every chain resets and takes its mode (K,) of INDIVIDUAL, FRONTIER, INTERNALIZE."""
        self.chains = [ChainState(mode=int(mode)) for mode in modes]

    # ------------------------------------------------------------------ choosing goals

    def next_goals(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(goal_cells, deterministic, kinds, reset_mask)`` for the next mini-episode of every chain.

        ``cells`` are the chains' current cells; chains in ``reset_mask`` must be teleported to the start
        before the mini-episode.
        """
        k_total = len(self.chains)
        goals = np.empty(k_total, dtype=np.int64)
        kinds = np.empty(k_total, dtype=np.int64)
        reset = np.zeros(k_total, dtype=bool)
        for k, chain in enumerate(self.chains):
            if not chain.queue:
                if chain.needs_reset:
                    reset[k] = True
                    chain.needs_reset = False
                current = self.start_cell if reset[k] else int(cells[k])
                self._start_episode(chain, current)
            goals[k] = chain.queue[0]
            kinds[k] = chain.kind
        return goals, kinds == FRONTIER, kinds, reset

    def _start_episode(self, chain: ChainState, current: int) -> None:
        self.counts.episodes += 1
        if chain.mode == FRONTIER and self._start_social(chain, current):
            self.counts.social_episodes += 1
        elif chain.mode == INTERNALIZE and self._start_internalization(chain, current):
            self.counts.internalization_episodes += 1
        else:
            self._start_individual(chain, current)

    def _start_social(self, chain: ChainState, current: int) -> bool:
        frontier = self.partner.propose_frontier(current) if current in self.graph else None
        if frontier is None:
            return False
        path = self.graph.safest_path(current, frontier) or [current, frontier]
        if len(path) > 1:
            chain.kind, chain.queue = FRONTIER, deque(path[1:])
            return True
        beyond = self.partner.propose_beyond_chain(frontier)
        if not beyond:
            return False
        chain.kind, chain.queue = BEYOND, deque(beyond)
        return True

    def _start_internalization(self, chain: ChainState, current: int) -> bool:
        if not self.internalization_queue:
            return False
        reached, goal = self.internalization_queue.popleft()
        path = self.graph.safest_path(current, reached) or [current, reached]
        chain.kind = INTERNALIZE
        if len(path) > 1:
            chain.queue, chain.internalize_goal = deque(path[1:]), goal
        else:
            chain.queue, chain.internalize_goal = deque([goal]), None
        return True

    def _start_individual(self, chain: ChainState, current: int) -> None:
        goal = (
            self.start_cell if len(self.memory) == 0 else integer_key(self.memory.sample(1, self.rng).keys[0])
        )
        path = None
        if goal != current and goal in self.graph and current in self.graph:
            p = self.planner
            path = self.graph.sample_path(
                current,
                goal,
                self.rng,
                shortest_ratio=p.shortest_ratio,
                k=p.shortest_k,
                max_nodes=p.max_path_nodes,
                cutoff=p.shortest_cutoff,
            )
        chain.kind = INDIVIDUAL
        chain.queue = deque(path[1:] if path is not None and len(path) > 1 else [goal])

    # ------------------------------------------------------------------ outcomes

    def advance(
        self, goals: np.ndarray, kinds: np.ndarray, start_cells: np.ndarray, end_cells: np.ndarray
    ) -> np.ndarray:
        """Advance every chain on its mini-episode's outcome (success = end cell is the goal cell).

        Returns (K,) bool ``beyond_fail`` tags. A failed beyond goal and the cell it was tried from enter
        the internalization queue (when there is one).
        """
        beyond_fail = np.zeros(len(self.chains), dtype=bool)
        for k, chain in enumerate(self.chains):
            self.counts.rollouts_by_kind[int(kinds[k])] += 1
            success = int(end_cells[k]) == int(goals[k])
            chain.queue.popleft()
            if not success:
                if chain.kind == BEYOND:
                    beyond_fail[k] = True
                    self.counts.beyond_failures += 1
                    if self.internalization_queue is not None:
                        self.internalization_queue.append((int(start_cells[k]), int(goals[k])))
                chain.queue.clear()
                chain.internalize_goal = None
                chain.needs_reset = True
                continue
            if chain.queue:
                continue
            if chain.kind in (FRONTIER, BEYOND):
                beyond = self.partner.propose_beyond_chain(int(end_cells[k]))
                if beyond:
                    chain.kind, chain.queue = BEYOND, deque(beyond)
                    continue
            elif chain.kind == INTERNALIZE and chain.internalize_goal is not None:
                chain.queue = deque([chain.internalize_goal])
                chain.internalize_goal = None
                continue
            chain.needs_reset = True
        return beyond_fail
