"""The batched episode runner of the Fetch trainer: K worlds, each following its own planner path.

Words as in docs/design.md. A **rollout** is ``rollout_length`` steps towards one (sub-)goal; an **episode**
is everything from one reset to the next: a planner path of sub-goals towards one long-term goal, pursued one
rollout per sub-goal without reset, stopping at the first failed sub-goal (GANGSTR ``guided_rollout``,
docs/authors_code.md §3.2). The K worlds of one :class:`~hme.envs.vector.FetchManipulateVectorEnv` run their
rollouts in lock step: every step is one batched actor call and one batched physics step for all K worlds.
When a world's episode ends (path done or a sub-goal failed), the world starts a new episode at its next
rollout while the others go on with theirs, so no world idles. A cycle gives each world a budget of
``rollouts_per_world`` rollouts; episodes still running when it is spent are cut (GANGSTR's
``num_rollouts_per_mpi``), and the next cycle starts every world afresh.

Planning happens once per world and episode (a Python loop over the worlds that start an episode: graph
search is per world by nature, and it runs once per rollout, not per step).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Hashable
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, NamedTuple

import numpy as np

from hme.agent.semantic_graph import cap_path
from hme.agent.stability import reached_stably
from hme.fetch.social import EXPLORE, FRONTIER, INDIVIDUAL, STEPPING_STONE
from hme.fetch.starts import build_targets
from hme.semantics.configuration import pack_configurations, unpack_configurations

if TYPE_CHECKING:
    from collections.abc import Iterator

    from hme.agent.goal_memory import GoalMemory
    from hme.agent.semantic_graph import SemanticGraph
    from hme.envs.vector import FetchManipulateVectorEnv
    from hme.fetch.social import SocialEpisodes
    from hme.fetch.starts import StartSampler

ActFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``act(obs (K, O), achieved (K, D), goal (K, D)) -> actions (K, 4)``, one batched call per step."""

FALLEN_Z = 0.4
"""A block below this height fell off the table (the authors' ``at_least_one_fallen``,
docs/authors_code.md §1.7)."""

PHASES = ("physics", "inference", "updates", "bookkeeping")
"""Profile phases (seconds per epoch, ``profile/<phase>`` columns)."""


class Profile:
    """Seconds spent per phase; ``with profile("physics"): ...`` adds the block's wall time."""

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(PHASES, 0.0)

    @contextmanager
    def __call__(self, phase: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[phase] += time.perf_counter() - start

    def take(self) -> dict[str, float]:
        """The accumulated seconds as ``profile/<phase>`` metrics, and a reset to zero."""
        out = {f"profile/{phase}": value for phase, value in self.seconds.items()}
        self.seconds = dict.fromkeys(PHASES, 0.0)
        return out


class RolloutBatch(NamedTuple):
    """One rollout of each of K worlds (the plain value that flows to memory, graph and replay)."""

    obs: np.ndarray
    """(K, T+1, O) float32 observations, step 0 before the first action."""
    achieved: np.ndarray
    """(K, T+1, D) int8 achieved configurations."""
    goal: np.ndarray
    """(K, D) int8 goal (sub-goal) of each rollout."""
    action: np.ndarray
    """(K, T, 4) float32 actions."""
    success: np.ndarray
    """(K,) the last achieved configuration equals the goal."""
    stable: np.ndarray
    """(K,) the configuration was unchanged over the last ``stability_window`` entries."""
    first_success_step: np.ndarray
    """(K,) first step t in 1..T whose configuration equals the goal, or -1 (early-stop evaluation)."""
    phase: np.ndarray | None = None
    """(K,) int8 phase of each world's episode during the rollout (names:
    :data:`hme.fetch.social.PHASE_NAMES`); set by :meth:`EpisodeRunner.collect`, None elsewhere."""
    episode: np.ndarray | None = None
    """(K,) int64 number of each world's episode in the run: 1-based, in the order episodes start (worlds in
    index order within a rollout), as the ``episodes`` counter counts them; set by
    :meth:`EpisodeRunner.collect`, None elsewhere."""
    start: np.ndarray | None = None
    """(K,) int8 start type of each world's episode (:data:`hme.fetch.starts.START_NAMES`); set by
    :meth:`EpisodeRunner.collect`, None elsewhere."""

    def codes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Packed codes of start configuration, goal and end configuration, each (K,) int64."""
        return (
            pack_configurations(self.achieved[:, 0], check=False),
            pack_configurations(self.goal, check=False),
            pack_configurations(self.achieved[:, -1], check=False),
        )


def run_rollout(
    env: FetchManipulateVectorEnv,
    obs: dict[str, np.ndarray],
    act: ActFn,
    horizon: int,
    stability_window: int,
    profile: Profile,
    on_step: Callable[[], None] | None = None,
) -> tuple[RolloutBatch, dict[str, np.ndarray]]:
    """Step all K worlds ``horizon`` times from ``obs`` (their goals already set); returns the batch and
    the last observation. ``act`` is called once per step for all worlds; ``on_step`` (e.g. a frame grab)
    after every step."""
    k = env.num_envs
    dim = env.layout.dim
    observations = np.empty((k, horizon + 1, obs["observation"].shape[1]), dtype=np.float32)
    achieved = np.empty((k, horizon + 1, dim), dtype=np.int8)
    actions = np.empty((k, horizon, 4), dtype=np.float32)
    goal = obs["desired_goal"].astype(np.int8)
    observations[:, 0] = obs["observation"]
    achieved[:, 0] = obs["achieved_goal"]
    for t in range(horizon):
        with profile("inference"):
            action = act(obs["observation"], obs["achieved_goal"], obs["desired_goal"])
        with profile("physics"):
            obs, _, _, _, _ = env.step(action)
        actions[:, t] = action
        observations[:, t + 1] = obs["observation"]
        achieved[:, t + 1] = obs["achieved_goal"]
        if on_step is not None:
            on_step()
    matches = (achieved[:, 1:] == goal[:, None]).all(axis=2)
    first = np.where(matches.any(axis=1), matches.argmax(axis=1) + 1, -1)
    batch = RolloutBatch(
        observations,
        achieved,
        goal,
        actions,
        success=matches[:, -1].copy(),
        stable=reached_stably(achieved, stability_window),
        first_success_step=first,
    )
    return batch, obs


def explore_act(act: ActFn, exploring: np.ndarray, rng: np.random.Generator) -> ActFn:
    """``act`` with uniformly random actions in [-1, 1] for the worlds of the (K,) mask ``exploring``
    (Go-Explore's exploration after the stepping stone); the policy is still called for every world."""
    rows = np.flatnonzero(exploring)

    def act_exploring(obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        actions = np.array(act(obs, achieved, goal), dtype=np.float32, copy=True)
        actions[rows] = rng.uniform(-1.0, 1.0, size=(rows.size, actions.shape[1]))
        return actions

    return act_exploring


def fallen(observation: np.ndarray, n_blocks: int) -> np.ndarray:
    """(K,) whether any block's centre is below :data:`FALLEN_Z` (observation layout: z at 12 + 15 i)."""
    z = observation[:, 12 : 12 + 15 * n_blocks : 15]
    return np.asarray((z < FALLEN_Z).any(axis=1))


@dataclass(frozen=True)
class PlannerSettings:
    """How a long-term goal becomes a path of sub-goals."""

    mode: Literal["graph", "direct"]
    """'graph': GANGSTR's planner on the semantic graph; 'direct': pursue the goal itself (authors' HME)."""
    shortest_ratio: float
    shortest_k: int
    max_path_nodes: int


def plan_paths(
    starts: list[Hashable],
    goals: list[Hashable],
    graph: SemanticGraph[Hashable],
    settings: PlannerSettings,
    rng: np.random.Generator | None,
) -> list[list[Hashable]]:
    """Sub-goal lists (path without its start, goal last) for each (start, goal).

    ``rng`` given: training planning (``sample_path``: one of the k shortest or the safest path);
    ``rng`` None: evaluation planning (the safest path, GANGSTR ``evaluation_algorithm``). No path, or
    'direct' mode: one direct attempt at the goal. A goal equal to its start is still pursued for one rollout.
    """
    paths: list[list[Hashable]] = []
    for start, goal in zip(starts, goals, strict=True):
        path = None
        if settings.mode == "graph" and start != goal:
            if rng is None:
                path = graph.safest_path(start, goal)
                path = None if path is None else cap_path(path, settings.max_path_nodes)
            else:
                path = graph.sample_path(
                    start,
                    goal,
                    rng,
                    shortest_ratio=settings.shortest_ratio,
                    k=settings.shortest_k,
                    max_nodes=settings.max_path_nodes,
                )
        paths.append(list(path[1:]) if path is not None and len(path) > 1 else [goal])
    return paths


class CycleCounts(NamedTuple):
    """What one :meth:`EpisodeRunner.collect` call did."""

    episodes: int
    rollouts: int
    env_steps: int


class EpisodeRunner:
    """Training episodes on K worlds; state between cycles: the worlds' physics (when they are not reset)
    and nothing else (every cycle starts new episodes).

    Args:
        env: the vector env (its K worlds).
        horizon: rollout length T.
        stability_window: entries that must be equal at a rollout's end to count as reached stably.
        settings: planner settings.
        reset_between_episodes: 'always' (paper: reset before every new long-term goal) or 'if_fallen'
            (authors' code: reset only when a block fell off the table).
        skip_satisfied_goals: draw an episode's goal among the known goals other than its start
            configuration (a goal already satisfied teaches nothing); a social episode that starts at
            its frontier goal pursues the partner's beyond goal from its first rollout.
        starts: the training start distribution (:mod:`hme.fetch.starts`), applied to every reset
            world; None: every reset is coplanar (the paper). A world that starts an episode without a
            reset keeps the start type of the episode before. A start drawn with a build goal
            (``starts.build_goals``, ``starts.stack_build_goals``) pursues what it builds from it instead of a
            goal from the memory (a social episode pursues the partner's goal still); with
            ``starts.build_goals_known`` only where the memory holds that goal, and with
            ``starts.build_goals_direct`` in one direct rollout instead of along a planned path.
    """

    def __init__(
        self,
        env: FetchManipulateVectorEnv,
        horizon: int,
        stability_window: int,
        settings: PlannerSettings,
        reset_between_episodes: Literal["always", "if_fallen"],
        skip_satisfied_goals: bool = False,
        starts: StartSampler | None = None,
    ) -> None:
        self.env = env
        self.starts = starts
        self.skip_satisfied_goals = skip_satisfied_goals
        self.horizon = horizon
        self.stability_window = stability_window
        self.settings = settings
        self.reset_between_episodes = reset_between_episodes
        self.n_blocks = env.n_blocks
        self.impossible_goal = -np.ones(env.layout.dim, dtype=np.int8)
        self._needs_reset = np.ones(env.num_envs, dtype=bool)  # worlds never reset yet
        self.start_kind = np.zeros(env.num_envs, dtype=np.int8)  # each world's episode start type
        self._build_goal = np.zeros(env.num_envs, dtype=bool)  # just arranged with a build goal
        self._build_key = np.zeros(env.num_envs, dtype=np.int64)  # that goal's key

    def collect(
        self,
        rollouts_per_world: int,
        act: ActFn,
        memory: GoalMemory,
        graph: SemanticGraph[Hashable],
        rng: np.random.Generator,
        on_rollout: Callable[[RolloutBatch], None],
        profile: Profile,
        social: SocialEpisodes | None = None,
        episodes_so_far: int = 0,
    ) -> CycleCounts:
        """Run ``rollouts_per_world`` batched rollouts; ``on_rollout`` receives each batch (it updates the
        goal memory, the graph, the replay and the normaliser) before the next rollout is planned, with
        the ``phase`` and ``episode`` of every world set.

        ``social`` given: each starting episode may be social (Algorithm 2, :mod:`hme.fetch.social`);
        a world that reaches its frontier goal then pursues the partner's beyond goal for one rollout, and
        every ended episode is counted by the class of its final configuration. ``episodes_so_far`` is the
        run's episode count before this cycle."""
        k = self.env.num_envs
        pending: list[list[Hashable]] = [[] for _ in range(k)]
        in_episode = np.zeros(k, dtype=bool)
        phase = np.full(k, INDIVIDUAL, dtype=np.int8)
        number = np.zeros(k, dtype=np.int64)
        episodes = 0
        obs: dict[str, np.ndarray] | None = None
        for rollout in range(rollouts_per_world):
            with profile("bookkeeping"):
                starting = ~in_episode
                number[starting] = episodes_so_far + episodes + np.arange(1, int(starting.sum()) + 1)
                episodes += int(starting.sum())
            obs = self._start_episodes(
                starting, obs, memory, graph, rng, pending, profile, social, phase, episodes_so_far + episodes
            )
            with profile("bookkeeping"):
                subgoals = np.array([pending[w].pop(0) for w in range(k)], dtype=np.int64)
                goals = unpack_configurations(subgoals, self.n_blocks)
            with profile("physics"):
                obs = self.env.set_goals(goals)
            exploring = phase == EXPLORE
            rollout_act = (
                act if social is None or not exploring.any() else explore_act(act, exploring, social.rng)
            )
            batch, obs = run_rollout(self.env, obs, rollout_act, self.horizon, self.stability_window, profile)
            on_rollout(
                batch._replace(phase=phase.copy(), episode=number.copy(), start=self.start_kind.copy())
            )
            with profile("bookkeeping"):
                in_episode = batch.success & np.array([bool(p) for p in pending])
                if social is not None:
                    last = rollout == rollouts_per_world - 1
                    if not last:  # no beyond goal nor exploration that the cycle's end would cut
                        self._social_transitions(batch, in_episode, pending, phase, social)
                    ended = np.ones(k, dtype=bool) if last else ~in_episode
                    social.episodes_ended(
                        batch.achieved[ended, -1], batch.stable[ended], self.start_kind[ended]
                    )
                    phase[ended] = INDIVIDUAL
        return CycleCounts(episodes, rollouts_per_world * k, rollouts_per_world * k * self.horizon)

    def _start_episodes(
        self,
        starting: np.ndarray,
        obs: dict[str, np.ndarray] | None,
        memory: GoalMemory,
        graph: SemanticGraph[Hashable],
        rng: np.random.Generator,
        pending: list[list[Hashable]],
        profile: Profile,
        social: SocialEpisodes | None = None,
        phase: np.ndarray | None = None,
        episodes_so_far: int = 0,
    ) -> dict[str, np.ndarray]:
        """Reset (as configured) the worlds that start an episode, draw their goals (the partner's for
        social episodes) and plan their paths."""
        env = self.env
        with profile("bookkeeping"):
            if obs is None:
                obs = env.set_goals(env.goals)  # the current observation, goals unchanged
            reset = starting & self._needs_reset
            if self.reset_between_episodes == "always":
                reset = starting.copy()
            else:
                reset |= starting & fallen(obs["observation"], self.n_blocks)
            seeds = rng.integers(0, 2**31 - 1, size=env.num_envs)
        if reset.any():
            with profile("physics"):
                obs, _ = env.reset(seed=seeds, options={"reset_mask": reset})
                if self.starts is not None:
                    obs = self._arrange_starts(np.flatnonzero(reset))
            self._needs_reset[reset] = False
        with profile("bookkeeping"):
            rows = np.flatnonzero(starting)
            if rows.size:
                start_keys = pack_configurations(obs["achieved_goal"][rows], check=False).tolist()
                if len(memory) and self.skip_satisfied_goals:
                    goal_keys = memory.sample_other_than(start_keys, rng).keys
                elif len(memory):
                    goal_keys = memory.sample(rows.size, rng).keys
                else:
                    goal_keys = [
                        int(pack_configurations(self.impossible_goal[None], check=False)[0])
                    ] * rows.size
                building = self._build_goal[rows]
                if building.any():
                    assert self.starts is not None  # only its draws set build goals
                    known = memory.contains(self._build_key[rows])
                    building = self.starts.pursued_build_goals(building, known)
                    drawn = np.asarray(goal_keys, dtype=np.int64)
                    goal_keys = np.where(building, self._build_key[rows], drawn).tolist()
                    self._build_goal[rows] = False
                at_frontier: dict[int, Hashable] = {}
                if social is not None and phase is not None:
                    goal_keys = list(goal_keys)
                    start_states = (obs["observation"][rows], obs["achieved_goal"][rows])
                    for i, (kind, key) in enumerate(social.start(rows.size, episodes_so_far, start_states)):
                        phase[rows[i]] = kind
                        if key is not None:
                            goal_keys[i] = key
                        if kind == FRONTIER and key == start_keys[i] and self.skip_satisfied_goals:
                            beyond = social.go_beyond(obs["achieved_goal"][rows[i]])
                            if beyond is not None:
                                at_frontier[i], phase[rows[i]] = beyond
                paths = plan_paths(start_keys, goal_keys, graph, self.settings, rng)
                if self.starts is not None and self.starts.config.build_goals_direct:
                    # build goals a social episode did not replace: one direct rollout each
                    direct = building & (np.asarray(goal_keys, dtype=np.int64) == self._build_key[rows])
                    for i in np.flatnonzero(direct).tolist():
                        paths[i] = [goal_keys[i]]
                for i, (world, path) in enumerate(zip(rows.tolist(), paths, strict=True)):
                    pending[world] = [at_frontier[i]] if i in at_frontier else path
        return obs

    def _arrange_starts(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """Draw the start type of each just-reset world of ``rows`` and arrange its blocks accordingly."""
        assert self.starts is not None
        draw, obs = self.starts.start(self.env, rows)
        self.start_kind[rows] = draw.kinds
        if draw.build_goal.any():
            targets = build_targets(draw, obs["observation"][rows], self.n_blocks, self.env.on_table_z)
            self._build_goal[rows] = draw.build_goal
            self._build_key[rows] = pack_configurations(targets, check=False)
        return obs

    @staticmethod
    def _social_transitions(
        batch: RolloutBatch,
        in_episode: np.ndarray,
        pending: list[list[Hashable]],
        phase: np.ndarray,
        social: SocialEpisodes,
    ) -> None:
        """Worlds that reached their frontier goal get a beyond goal for one more rollout; Go-Explore worlds
        that reached their stepping stone explore for one rollout (goal: the configuration reached)."""
        done = batch.success & ~in_episode
        for world in np.flatnonzero(done & (phase == FRONTIER)).tolist():
            beyond = social.go_beyond(batch.achieved[world, -1])
            if beyond is not None:
                key, phase[world] = beyond
                pending[world] = [key]
                in_episode[world] = True
        stones = np.flatnonzero(done & (phase == STEPPING_STONE))
        if stones.size:
            keys = pack_configurations(batch.achieved[stones, -1], check=False).tolist()
            for world, key in zip(stones.tolist(), keys, strict=True):
                pending[world] = [key]
            phase[stones] = EXPLORE
            in_episode[stones] = True
            social.counts["explore_rollouts"] += int(stones.size)

    def settle(self) -> None:
        """Recompute the worlds' kinematics from their state (``mj_forward``), as a restored checkpoint does.

        After ``mj_step`` the derived quantities (positions, frames) lag the state by one substep, and they
        feed the next action's mocap target; they are not part of MuJoCo's state. The trainer settles the
        worlds at every epoch end, where checkpoints are taken, so that a resumed run continues bit for bit.
        """
        self.env.batch.forward()

    def state_dict(self) -> dict[str, np.ndarray]:
        """The worlds' physics state (they may carry over between cycles) and which were never reset."""
        return {
            "physics": np.array(self.env.batch.state, copy=True),
            "needs_reset": self._needs_reset.copy(),
            "start_kind": self.start_kind.copy(),
        }

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self.env.batch.state[:] = state["physics"]
        self.env.batch.forward()
        self._needs_reset = np.array(state["needs_reset"], dtype=bool)
        if "start_kind" in state:  # checkpoints from before training starts had none (all coplanar)
            self.start_kind = np.array(state["start_kind"], dtype=np.int8)
