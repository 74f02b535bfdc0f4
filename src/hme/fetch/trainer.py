"""The GANGSTR individual autotelic agent on Fetch Manipulate and its trainer (kind ``fetch``).

One learner process (``torch.set_num_threads(1)`` on the CPU). Epoch = ``cycles_per_epoch`` cycles; cycle =

1. collect: every one of the K worlds of the vector env runs ``rollouts_per_world`` rollouts of
   ``rollout_length`` steps, episode after episode, each episode a planner path towards a goal drawn
   uniformly from the known goals (:mod:`hme.fetch.episodes`); after each batched rollout the goal
   memory (configurations reached stably), the semantic graph (edges, EMA success rates), the replay
   (float32 observations, int8 configurations) and the observation normaliser take the new data, and the
   configurations reached stably for the first time go to ``discoveries.csv`` (:mod:`hme.fetch.discoveries`);
2. update: ``updates_per_cycle`` SAC updates on batches of ``sac.batch_size`` transitions relabelled by
   multi-criteria HER.

HME (paper §3.2-3.3, Algorithm 2) is wired in through :class:`hme.fetch.social.SocialEpisodes`:
episodes may be social (sections ``queries``, ``competence``, ``social``), or follow a baseline's goal
source (``goals``: ACL-LP, ACL-VDS, Go-Explore); docs/hme_protocol.md, "Wiring". With the defaults
(beta = inf, known goals) the agent never asks and runs exactly as the individual agent.

Before the first cycle, ``warmup_episodes`` episodes are collected with uniformly random actions (paper
§A.6: 10 000; the authors' code has no random phase, its 6 "free-play" epochs are ordinary individual
episodes, so the ``-authors-code`` preset sets 0). Warm-up cycles update like the others.

Cycle k always collects with the weights left by cycle k-1's updates (one process, sequential), so a run is
deterministic on the CPU: the same seed gives the same metrics, timing columns (``wall_s``,
``profile/*``) aside. Every RNG is a numpy Generator or torch Generator derived from the run seed and
checkpointed. With ``loop: overlapped`` collection runs in a second thread beside the updates on a fixed
schedule, deterministic too (:mod:`hme.fetch.overlap`): cycle k still collects with cycle k-1's weights, but
its updates learn from the data up to cycle k-1.
"""

from __future__ import annotations

import math
import time
from collections.abc import Hashable, Mapping
from functools import partial
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from hme.agent.competence import CompetenceConfig
from hme.agent.learning_progress import ActiveQueryConfig
from hme.config.run import RunConfig
from hme.fetch.cycles import ActFn, CycleLoop, SequentialLoop, StoreFn
from hme.fetch.diagnostics import positives_by_class
from hme.fetch.discoveries import WARMUP, DiscoveryLog
from hme.fetch.episodes import CycleCounts, EpisodeRunner, PlannerSettings, Profile, RolloutBatch
from hme.fetch.evaluation import EVAL_OPTIONS, EvalSettings, Evaluator
from hme.fetch.proposals import ProposalLog
from hme.fetch.social import INDIVIDUAL, PHASE_NAMES, GoalSourceConfig, SocialConfig, SocialEpisodes
from hme.fetch.starts import COPLANAR, START_NAMES, StartSampler, StartsConfig
from hme.partners.registry import PartnerSetup, build_partner
from hme.rl.config import HERConfig, NetworkConfig, NormalizerConfig, ReplayConfig, SACConfig
from hme.rl.critic_watch import CriticWatch
from hme.rl.her import configuration_max_reward, goal_statistics
from hme.seeding import FetchStream, stream_rng
from hme.semantics.layout import ON_TABLE_Z, check_on_table_z
from hme.train.trainer import (
    CycleCallback,
    TrainerContext,
    check_eval_options,
    evaluation_rng,
    register_trainer,
)

if TYPE_CHECKING:
    from hme.agent.competence import CompetenceEstimator
    from hme.agent.value_disagreement import QEnsemble
    from hme.rl.sac import SACAgent


def _uniform_actions(rng: np.random.Generator, count: int) -> np.ndarray:
    """``count`` float32 actions uniform in [-1, 1]^4 (the warm-up's and the random steps')."""
    actions: np.ndarray = rng.uniform(-1.0, 1.0, size=(count, 4)).astype(np.float32)
    return actions


class FetchTrainerConfig(BaseModel):
    """The ``trainer`` section of a ``fetch`` run. Defaults are the paper's (Table 4, A.4-A.6)."""

    model_config = ConfigDict(extra="forbid")

    n_blocks: int = Field(5, ge=2, le=5, description="Blocks on the table (paper: 5).")
    worlds: int = Field(
        24, ge=1, description="K worlds of the vector env stepped together (paper: 24 MPI workers)."
    )
    physics_threads: int | None = Field(
        None,
        ge=1,
        description="Threads of the vector env's physics pool (None: every CPU of the process; results do "
        "not depend on it).",
    )
    learners: int = Field(
        1,
        ge=1,
        le=64,
        description="Processes that share each SAC update, each on its part of the batch, their gradients "
        "summed (hme.rl.data_parallel; docs/running.md). 1: the update in the main process. Other values "
        "give other floating-point sums, so runs are reproducible for a given value only.",
    )
    loop: Literal["sequential", "overlapped"] = Field(
        "sequential",
        description="'sequential': collect, then update; 'overlapped': collection in a second thread beside "
        "the updates, which then learn from the data up to the previous cycle (hme.fetch.overlap; "
        "docs/running.md).",
    )
    rollout_length: int = Field(
        40, ge=10, description="Steps per rollout (paper 40; authors' code 200, one goal per episode)."
    )
    rollouts_per_world: int = Field(
        10, ge=1, description="Rollouts per world per cycle (paper: nb_rollouts_per_mpi = 10; authors: 2)."
    )
    cycles_per_epoch: int = Field(50, ge=1, description="Cycles per epoch (paper: 50).")
    updates_per_cycle: int = Field(
        30,
        ge=0,
        description="SAC updates per cycle: with sac.batch_size, the update-to-data ratio (paper: 30).",
    )
    planner: Literal["graph", "direct"] = Field(
        "graph",
        description="'graph': GANGSTR's path planner (paper); 'direct': pursue the goal (authors' HME).",
    )
    shortest_ratio: float = Field(
        0.5, ge=0.0, le=1.0, description="Probability of one of the k shortest paths vs the safest (0.5)."
    )
    shortest_paths: int = Field(5, ge=1, description="k shortest paths to sample from (Table 4: 5).")
    max_path_nodes: int = Field(10, ge=2, description="Longest planned path, start included (10).")
    edge_prior: float = Field(0.5, ge=0.0, le=1.0, description="SR of a new graph edge (Table 4: 0.5).")
    edge_ema_rate: float = Field(0.01, gt=0.0, le=1.0, description="EMA rate of edge SRs (Table 4: 0.01).")
    stability_window: int = Field(
        10, ge=1, description="Final achieved configurations that must be equal to count as reached (10)."
    )
    reset_between_episodes: Literal["always", "if_fallen"] = Field(
        "always",
        description="'always': reset before every episode (paper); 'if_fallen': only when a block fell "
        "(authors' code).",
    )
    skip_satisfied_goals: bool = Field(
        False,
        description="Draw each episode's goal among the known goals other than its start configuration, and "
        "send a social episode that starts at its frontier goal straight to the beyond goal (departure from "
        "the paper, docs/gangstr.md); False: uniform over all known goals, every frontier pursued (paper).",
    )
    random_eps: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Probability that a training step's action is drawn uniformly from [-1, 1]^4 instead of "
        "by the policy, per world and step (HER's random_eps, 0.3 with DDPG in Andrychowicz et al. 2017; "
        "departure from the paper, docs/gangstr.md). 0 (paper): the policy's own noise only.",
    )
    warmup_episodes: int = Field(
        10_000,
        ge=0,
        description="Episodes with random actions before the first cycle (paper 10 000; authors 0).",
    )
    eval_protocol: Literal["planner", "direct"] = Field(
        "planner",
        description="'planner': safest path, rollout_length per sub-goal (paper); 'direct': the goal for "
        "eval_direct_steps with early stop (authors).",
    )
    eval_goals_per_class: int = Field(20, ge=1, description="Evaluation goals per class (paper: 20).")
    eval_nontrivial_per_class: int = Field(
        40,
        ge=0,
        description="Attempts per class of the skill-measuring evaluation sr_nontrivial/<class>, each from "
        "a start that does not already satisfy the goal (0: off).",
    )
    eval_direct_steps: int = Field(200, ge=1, description="Steps of a direct evaluation (authors: 200).")
    eval_max_worlds: int = Field(256, ge=1, description="Most worlds stepped together in an evaluation.")
    network: NetworkConfig = Field(default_factory=NetworkConfig)
    sac: SACConfig = Field(
        default_factory=SACConfig,
        description="SAC; sac.batch_size is the effective batch (paper: 24 workers x 256 summed = 6144).",
    )
    her: HERConfig = Field(default_factory=HERConfig)
    normalizer: NormalizerConfig = Field(default_factory=NormalizerConfig)
    replay: ReplayConfig = Field(default_factory=ReplayConfig)
    queries: ActiveQueryConfig = Field(
        default_factory=lambda: ActiveQueryConfig(beta=math.inf),
        description="Active queries (P_query, paper eq. 1); beta = inf (default): the individual agent.",
    )
    competence: CompetenceConfig = Field(
        default_factory=CompetenceConfig,
        description="Competence estimator of active queries (trained as a SAC auxiliary when beta is "
        "finite and positive): target 'success' (paper) or 'reward' (authors' code).",
    )
    social: SocialConfig = Field(default_factory=SocialConfig, description="Social partner and protocol.")
    goals: GoalSourceConfig = Field(
        default_factory=GoalSourceConfig,
        description="Goals of non-social episodes: known goals (GANGSTR), ACL-LP or Go-Explore (§4.2).",
    )
    perceived_on_table_z: float | None = Field(
        None,
        description="Highest block centre (m) that is on_table in the configurations the agent perceives "
        "(its inputs, rewards, goals, planner) in training and evaluation; evaluation still judges "
        "success with the authors' 0.426 (departure from the paper, docs/gangstr.md). None: 0.426.",
    )
    starts: StartsConfig = Field(
        default_factory=StartsConfig,
        description="Training start distribution: coplanar (paper), a block held in the gripper, a "
        "pre-built stack (DECSTR; departure from the paper, docs/gangstr.md). Evaluation starts coplanar.",
    )

    @field_validator("queries", mode="before")
    @classmethod
    def _individual_by_default(cls, value: Any) -> Any:
        """A ``queries`` section without ``beta`` keeps the trainer's default beta = inf (ActiveQueryConfig's
        own default is 50), so that setting e.g. only ``window_episodes`` never turns on social episodes."""
        if isinstance(value, Mapping) and "beta" not in value:
            return {**value, "beta": math.inf}
        return value

    @field_validator("perceived_on_table_z")
    @classmethod
    def _on_table_range(cls, value: float | None) -> float | None:
        return None if value is None else check_on_table_z(value)

    @model_validator(mode="after")
    def _check_windows(self) -> FetchTrainerConfig:
        self.starts.check_blocks(self.n_blocks)
        if self.learners > self.sac.batch_size:
            raise ValueError(
                f"trainer.learners={self.learners} cannot share batches of sac.batch_size="
                f"{self.sac.batch_size} transitions: use at most {self.sac.batch_size} learners"
            )
        for name, steps in (
            ("rollout_length", self.rollout_length),
            ("eval_direct_steps", self.eval_direct_steps),
        ):
            if self.stability_window > steps + 1:
                raise ValueError(
                    f"stability_window {self.stability_window} needs rollouts of at least "
                    f"{self.stability_window - 1} steps, but {name} is {steps}"
                )
        return self

    def never_queries(self) -> str | None:
        """Why these runs never ask their partner, or None (:class:`hme.config.registry.AsksPartner`)."""
        if self.queries.mode == "active" and math.isinf(self.queries.beta):
            return "trainer.queries.beta is inf"
        if self.queries.mode == "fixed" and self.queries.fixed_probability == 0:
            return "trainer.queries.fixed_probability is 0"
        if self.queries.mode == "observe":
            return "trainer.queries.mode is 'observe' (learning progress measured, P = 0)"
        return None


def cycle_loop(loop: str, agent: Any, seed: int, ensemble: Any) -> CycleLoop:
    """The schedule of the trainer's cycles (``trainer.loop``): sequential, or overlapped collection."""
    if loop == "overlapped":
        from hme.fetch.overlap import OverlappedLoop

        return OverlappedLoop(agent, seed, ensemble)
    return SequentialLoop()


def build_agent(
    config: RunConfig, device: str
) -> tuple[SACAgent, CompetenceEstimator | None, QEnsemble | None]:
    """The SAC agent of a ``fetch`` run, its competence estimator (or None) and its ``acl-vds`` Q-ensemble
    (or None), all seeded from the run seed."""
    from hme.agent.competence import CompetenceEstimator, competence_auxiliary
    from hme.agent.learning_progress import QueryProbability
    from hme.agent.value_disagreement import build_q_ensemble, vds_auxiliary
    from hme.envs.fetch_core import ACTION_DIM, observation_dim
    from hme.rl.networks import build_actor_critic
    from hme.rl.normalizer import RunningNormalizer
    from hme.rl.sac import SACAgent
    from hme.semantics.layout import layout

    s: FetchTrainerConfig = config.trainer  # type: ignore[assignment]
    dim = layout(s.n_blocks).dim
    obs_dim = observation_dim(s.n_blocks)
    networks = build_actor_critic(
        s.network, obs_dim=obs_dim, goal_dim=dim, action_dim=ACTION_DIM, seed=config.seed
    )
    sac = s.sac.model_copy(update={"device": device})
    normalizer = RunningNormalizer(obs_dim, eps=s.normalizer.eps, clip=s.normalizer.clip)
    competence = None
    auxiliaries = []
    if QueryProbability(s.queries).needs_competence or s.goals.needs_lp:
        competence = CompetenceEstimator(s.n_blocks, s.competence, seed=config.seed + 104729)
        auxiliaries.append(competence_auxiliary(competence))
    ensemble = None
    if s.goals.needs_value_ensemble:  # acl-vds: 3 TD-trained Q-networks (hme.agent.value_disagreement)
        ensemble = build_q_ensemble(
            s.network,
            obs_dim=obs_dim,
            goal_dim=dim,
            action_dim=ACTION_DIM,
            seed=config.seed + 15485863,
            polyak=sac.polyak,
            target_update_interval=sac.target_update_interval,
        )
        auxiliaries.append(vds_auxiliary(ensemble, lr=sac.lr_critic))
    max_reward = configuration_max_reward(s.n_blocks, s.her.reward)
    agent = SACAgent(
        networks, sac, normalizer, auxiliaries=auxiliaries, seed=config.seed + 7919, max_reward=max_reward
    )
    return agent, competence, ensemble


def stratified_rollouts(replay: Any, settings: FetchTrainerConfig) -> Any:
    """The outcome strata of ``trainer.replay.stratified``: the evaluation class of the configuration each
    stored rollout ended in, ``other`` (no class) as one more stratum (hme.rl.stratified)."""
    from hme.goals.evaluation import CLASS_NAMES, classify_codes
    from hme.rl.stratified import StratifiedRollouts
    from hme.semantics.configuration import pack_configurations

    n_blocks = settings.n_blocks

    def final_class(final: np.ndarray) -> np.ndarray:
        ids = classify_codes(pack_configurations(final, check=False), n_blocks).astype(np.int64)
        return np.where(ids < 0, len(CLASS_NAMES), ids)

    return StratifiedRollouts(replay, final_class, len(CLASS_NAMES) + 1, settings.replay.stratum_power)


def build_replica(config: RunConfig) -> Any:
    """The agent alone, on one CPU thread: what a learner process of ``trainer.learners`` builds before it
    loads the main process's state."""
    import torch

    torch.set_num_threads(1)
    return build_agent(config, "cpu")[0]


class FetchTrainer:
    """The individual GANGSTR agent: batched collection, goal memory, semantic graph, SAC + HER."""

    latest_only_state = frozenset({"replay"})

    def __init__(self, config: RunConfig, context: TrainerContext) -> None:
        import torch

        from hme.agent.competence import start_configuration
        from hme.agent.goal_memory import GoalMemory
        from hme.agent.learning_progress import QueryProbability
        from hme.agent.semantic_graph import SemanticGraph
        from hme.agent.value_disagreement import candidate_q_values
        from hme.envs.fetch_core import ACTION_DIM, observation_dim
        from hme.fetch.diagnostics import LiftDiagnostics
        from hme.rl.her import MultiCriteriaRelabeler
        from hme.rl.replay import RolloutReplay
        from hme.semantics.layout import layout

        if context.device == "cpu":
            torch.set_num_threads(1)
        self.settings: FetchTrainerConfig = config.trainer  # type: ignore[assignment]
        self.logger = context.logger
        self.critic_watch = CriticWatch()
        s = self.settings
        if s.learners > 1 and context.device != "cpu":
            raise ValueError(
                f"trainer.learners={s.learners} runs the updates in CPU processes; with device "
                f"{context.device!r} set trainer.learners=1"
            )
        self.seed = config.seed
        dim = layout(s.n_blocks).dim
        obs_dim = observation_dim(s.n_blocks)
        self.collect_rng = stream_rng(config.seed, FetchStream.COLLECT)
        self.her_rng = stream_rng(config.seed, FetchStream.HER)
        self.action_rng = stream_rng(config.seed, FetchStream.RANDOM_ACTIONS)
        self.random_steps_rng = (
            stream_rng(config.seed, FetchStream.RANDOM_STEPS) if s.random_eps > 0.0 else None
        )
        self.queries = QueryProbability(s.queries)
        self.agent, self.competence, ensemble = build_agent(config, context.device)
        self._build_replica = partial(build_replica, config)
        self._parallel: Any = None  # hme.rl.data_parallel.DataParallelUpdates, started by the first update
        self._query_start = start_configuration(s.n_blocks)
        self.replay = RolloutReplay(
            s.replay.capacity_transitions, s.rollout_length, obs_dim, dim, ACTION_DIM, achieved_dtype=np.int8
        )
        self.sampler = MultiCriteriaRelabeler(s.n_blocks, s.her.strategy, s.her.k, s.her.reward)
        self.strata = stratified_rollouts(self.replay, s) if s.replay.stratified else None
        self.sampler.rollouts = self.strata
        self._probe: Any = None  # the fixed probe batch of q/action_gap, drawn once the replay has data
        self.memory = GoalMemory(dim, np.int8)
        self.social = SocialEpisodes(s.n_blocks, s.social, self.queries, self.memory, config.seed, s.goals)
        setup = self._partner_setup(config, context)
        self.social.partner = build_partner("fetch", self.social.partner, setup)
        self.loop = cycle_loop(s.loop, self.agent, config.seed, ensemble)
        if ensemble is not None:
            self.social.ensemble_q = partial(candidate_q_values, *self.loop.acting(self.agent, ensemble))
        self.graph: SemanticGraph[Hashable] = SemanticGraph(prior=s.edge_prior, ema_rate=s.edge_ema_rate)
        self.env = self._make_env(s.worlds)
        self.starts = (
            StartSampler(s.starts, s.n_blocks, stream_rng(config.seed, FetchStream.STARTS))
            if s.starts.enabled
            else None
        )
        self._start_types = tuple(kind for kind, share in s.starts.shares().items() if share > 0.0)
        self.social.start_types = self._start_types if s.starts.enabled else ()
        self.lift = LiftDiagnostics(s.n_blocks)
        self.runner = EpisodeRunner(
            self.env,
            s.rollout_length,
            s.stability_window,
            PlannerSettings(s.planner, s.shortest_ratio, s.shortest_paths, s.max_path_nodes),
            s.reset_between_episodes,
            s.skip_satisfied_goals,
            self.starts,
        )
        self.evaluator = Evaluator(
            s.n_blocks,
            EvalSettings(
                s.eval_protocol,
                s.eval_goals_per_class,
                s.rollout_length,
                s.eval_direct_steps,
                s.max_path_nodes,
                s.stability_window,
                s.eval_max_worlds,
                s.eval_nontrivial_per_class,
                None if s.perceived_on_table_z is None else ON_TABLE_Z,
            ),
            self._make_env,
        )
        self.profile = Profile()
        self.counters = {"episodes": 0, "env_steps": 0, "updates": 0, "rollouts": 0, "warmup_episodes": 0}
        self.discoveries = DiscoveryLog(
            None if context.paths is None else context.paths.discoveries, s.n_blocks
        )
        if s.never_queries() is None:  # a run that can ask logs what its partner proposes
            self.social.proposals = ProposalLog(
                None if context.paths is None else context.paths.proposals, s.n_blocks
            )
        self._warming_up = False
        self._cycle_env_steps = 0  # env steps stored in the running cycle, not yet in counters["env_steps"]
        self.on_cycle: CycleCallback | None = None  # the runner's progress line (Trainer protocol)
        self._losses: dict[str, list[float]] = {}
        self._epoch_rollouts = np.zeros(4, dtype=np.int64)  # rollouts, successful, stable, goal = start

    def _make_env(self, worlds: int) -> Any:
        from hme.envs.vector import FetchManipulateVectorEnv

        s = self.settings
        on_table_z = ON_TABLE_Z if s.perceived_on_table_z is None else s.perceived_on_table_z
        return FetchManipulateVectorEnv(
            worlds, n_blocks=s.n_blocks, num_threads=s.physics_threads, on_table_z=on_table_z
        )

    # ------------------------------------------------------------------------------------ acting
    def act(self, obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Stochastic policy actions for a batch (training)."""
        result: np.ndarray = self.agent.act(obs, achieved, goal, deterministic=False)
        return result

    def act_deterministic(self, obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """tanh(mean) actions for a batch (evaluation)."""
        result: np.ndarray = self.agent.act(obs, achieved, goal, deterministic=True)
        return result

    def _random_act(self, obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return _uniform_actions(self.action_rng, obs.shape[0])

    def _with_random_steps(self, act: ActFn) -> ActFn:
        """``act`` with each world's action replaced, with probability ``random_eps``, by a uniform one
        (``act`` itself when random_eps is 0). Every call draws one uniform and one action per world, so
        the stream's position depends only on the steps taken."""
        rng, eps = self.random_steps_rng, self.settings.random_eps
        if rng is None:
            return act

        def acting(obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
            actions = act(obs, achieved, goal)
            draws: np.ndarray = rng.random((actions.shape[0],))
            chosen = draws < eps
            result: np.ndarray = np.where(chosen[:, None], _uniform_actions(rng, actions.shape[0]), actions)
            return result

        return acting

    # ---------------------------------------------------------------------------------- training
    def store(
        self,
        batch: RolloutBatch,
        staged: list[RolloutBatch] | None = None,
        profile: Profile | None = None,
    ) -> None:
        """Goal memory, semantic graph, replay and normaliser take one batched rollout. With ``staged`` (the
        overlapped loop's collector) the batch is appended there instead of going to the replay and the
        normaliser, which :meth:`merge` feeds at the cycle barrier."""
        with (profile or self.profile)("bookkeeping"):
            starts, goals, ends = batch.codes()
            stable = batch.stable
            self._cycle_env_steps += batch.action.shape[0] * batch.action.shape[1]
            if self.social.proposals is not None:
                self.social.proposals.stamp(self.counters["env_steps"] + self._cycle_env_steps)
            start = np.zeros(len(stable), dtype=np.int8) if batch.start is None else batch.start
            known = stable if self.settings.starts.goals_from == "all" else stable & (start == COPLANAR)
            if known.any():
                self._log_discoveries(batch, ends, known, start)
                self.memory.add_reached(ends[known], batch.achieved[known, -1])
                self.social.observe(batch.achieved[known, -1])
            self.lift.add(batch.obs, batch.achieved, batch.goal, batch.success, start)
            if self.settings.planner == "graph":
                self.graph.update_from_rollouts(starts, goals, ends, batch.success, stable)
            if staged is None:
                self.merge(batch)
            else:
                staged.append(batch)
            self._epoch_rollouts += np.array(
                [len(stable), batch.success.sum(), stable.sum(), (starts == goals).sum()]
            )

    def _log_discoveries(
        self, batch: RolloutBatch, ends: np.ndarray, stable: np.ndarray, start: np.ndarray
    ) -> None:
        """Keep a ``discoveries.csv`` row for each configuration ``batch`` reaches stably for the first time
        among the rollouts of ``stable`` (called before the goal memory takes the batch; reads, never
        draws)."""
        worlds = np.flatnonzero(stable)[self.memory.first_reaches(ends[stable])]
        if not worlds.size:
            return
        phase = np.full(len(stable), INDIVIDUAL) if batch.phase is None else batch.phase
        sources = [WARMUP if self._warming_up else PHASE_NAMES[int(p)] for p in phase[worlds]]
        episode = np.full(len(stable), self.counters["episodes"]) if batch.episode is None else batch.episode
        episodes = episode[worlds]
        env_step = self.counters["env_steps"] + self._cycle_env_steps
        starts = [START_NAMES[int(kind)] for kind in start[worlds]]
        self.discoveries.record(ends[worlds], episodes, env_step, sources, starts)

    def _partner_setup(self, config: RunConfig, context: TrainerContext) -> PartnerSetup:
        """What the registry's partner may see: the run's ``partner`` section, its directory and logger,
        and the agent's known configurations now (:func:`~hme.partners.human.fetch.fetch_knowledge`)."""
        from hme.partners.human.fetch import fetch_knowledge

        social, n_blocks = self.social, self.settings.n_blocks
        return PartnerSetup(
            config.partner,
            None if context.paths is None else context.paths.root,
            context.logger,
            lambda: fetch_knowledge(self.memory, n_blocks, social.counts["episodes"]),
        )

    def merge(self, batch: RolloutBatch) -> None:
        """The replay and the observation normaliser take one batched rollout."""
        self.replay.store(batch.obs, batch.achieved, batch.goal, batch.action)
        if self.strata is not None:
            self.strata.observe_store(batch.obs.shape[0])
        self.agent.obs_normalizer.update(batch.obs.reshape(-1, batch.obs.shape[-1]))

    def _cycle(self, act: ActFn) -> int:
        """One cycle, scheduled by the trainer's cycle loop; returns the episodes started."""
        self.social.partner.begin_cycle(not self.loop.concurrent)  # a person's wait budget is per cycle
        return self.loop.cycle(self, act)

    def collect(self, act: ActFn, store: StoreFn, profile: Profile) -> CycleCounts:
        """The cycle's rollouts in every world (:class:`~hme.fetch.cycles.CycleSteps`)."""
        return self.runner.collect(
            self.settings.rollouts_per_world,
            self._with_random_steps(act),
            self.memory,
            self.graph,
            self.collect_rng,
            store,
            profile,
            self.social,
            self.counters["episodes"],
        )

    def has_data(self) -> bool:
        return self.replay.size > 0

    def count(self, counts: CycleCounts) -> None:
        self.counters["episodes"] += counts.episodes
        self.counters["rollouts"] += counts.rollouts
        self.counters["env_steps"] += counts.env_steps
        self._cycle_env_steps = 0

    def update(self) -> None:
        """The cycle's SAC updates on HER-relabelled batches of the replay."""
        with self.profile("updates"):
            update = self._updater(self.settings.updates_per_cycle)
            n_blocks = self.settings.n_blocks
            for _ in range(self.settings.updates_per_cycle):
                batch = self.sampler.sample(self.replay, self.agent.config.batch_size, self.her_rng)
                stats = goal_statistics(batch)
                stats.update(positives_by_class(batch.achieved, batch.next_achieved, batch.goal, n_blocks))
                for key, value in (*update(batch).items(), *stats.items()):
                    self._losses.setdefault(key, []).append(value)
                self.counters["updates"] += 1

    def _updater(self, updates: int) -> Any:
        """``agent.update``, or with ``learners`` > 1 the data-parallel update, its learner processes
        started by the run's first updates and told how many batches follow."""
        if self.settings.learners == 1 or updates == 0:
            return self.agent.update
        if self._parallel is None:
            from hme.rl.data_parallel import DataParallelUpdates

            self._parallel = DataParallelUpdates(self.agent, self.settings.learners, self._build_replica)
        self._parallel.begin(updates)
        return self._parallel.update

    def update_queries(self) -> None:
        if self.competence is not None:
            with self.profile("bookkeeping"):
                competence = partial(self.competence.competence, start_configuration=self._query_start)
                self.queries.update(self.counters["episodes"], self.memory.goals, competence, self.social.rng)

    def train_epoch(self, epoch: int) -> dict[str, float]:
        """Warm-up (once, before the first cycle), then ``cycles_per_epoch`` cycles; the epoch's discoveries
        are appended to ``discoveries.csv`` (hme.fetch.discoveries)."""
        self.social.allowed = False  # no social episode during warm-up
        self._warming_up = True
        warmup = self.settings.warmup_episodes
        while self.counters["warmup_episodes"] < warmup:
            self.counters["warmup_episodes"] += self._cycle(self._random_act)
            if self.on_cycle is not None:
                self.on_cycle(min(int(self.counters["warmup_episodes"]), warmup), warmup, "warm-up episodes")
        self._warming_up = False
        self.social.allowed = True
        cycles = self.settings.cycles_per_epoch
        for done in range(1, cycles + 1):
            self._cycle(self.act)
            if self.on_cycle is not None:
                self.on_cycle(done, cycles, "cycles")
        self.runner.settle()
        self.discoveries.flush(epoch)
        if self.social.proposals is not None:
            self.social.proposals.flush(epoch, self.counters["env_steps"])
        losses = {key: float(np.mean(values)) for key, values in sorted(self._losses.items())}
        self._losses = {}
        self._check_critic(epoch, losses)
        rollouts, successful, stable, trivial = self._epoch_rollouts.tolist()
        self._epoch_rollouts[:] = 0
        c = self.counters
        metrics: dict[str, float] = {
            **{key: int(value) for key, value in c.items()},
            "update_to_data": c["updates"] * self.agent.config.batch_size / max(c["env_steps"], 1),
            "replay_rollouts": int(self.replay.size),
            "mean_edge_sr": self.graph.mean_edge_sr(),
            "rollout_success": successful / max(rollouts, 1),
            "rollout_stable": stable / max(rollouts, 1),
            "goals/trivial_share": trivial / max(rollouts, 1),
            **losses,
            **self._action_gap(),
            **self.social.metrics(),
            **self.lift.take(self._start_types),
            **({} if self.starts is None else self.starts.metrics()),
        }
        metrics.update(self.profile.take())
        return metrics

    def _check_critic(self, epoch: int, losses: Mapping[str, float]) -> None:
        """Warn when the critic diverges or breaks down (:mod:`hme.rl.critic_watch`): the run's later rows
        then measure that, not learning (docs/learner.md)."""
        agent, max_reward = self.agent, self.sampler.max_reward
        why = (
            f"reward at most {max_reward:g} per step, entropy bonus at most alpha {agent.alpha:.3g} x "
            f"{agent.action_dim} ln 2, gamma {agent.config.gamma:g}"
        )
        for warning in self.critic_watch.check(epoch, losses, agent.largest_return(max_reward), why):
            self.logger.warning(warning)

    PROBE_SIZE = 256
    """Transitions of the fixed probe batch of ``q/action_gap``."""

    def _action_gap(self) -> dict[str, float]:
        """``q/action_gap``, ``q/random_std`` and ``q/probe`` on a probe batch drawn once (its own RNG
        stream) from the replay's first epoch of data and kept for the whole run (checkpointed)."""
        if self._probe is None:
            if self.replay.size == 0:
                return {}
            probe_rng = stream_rng(self.seed, FetchStream.ACTION_GAP_PROBE)
            self._probe = self.sampler.sample(self.replay, self.PROBE_SIZE, probe_rng)
        return self.agent.action_gap(self._probe, seed=self.seed)

    # -------------------------------------------------------------------------------- evaluation
    def evaluate(self, options: Mapping[str, Any] | None = None) -> dict[str, float]:
        """Class evaluation (training, or ``goals=classes``) or the oracle evaluation (``goals=oracle``).

        Starts and goals come from the run seed and ``options["epoch"]`` (``seed``: other ones), so
        ``hme eval`` of an epoch's checkpoint gives that epoch's row."""
        rng, options = evaluation_rng(self.seed, options)
        check_eval_options(options, EVAL_OPTIONS)
        goals = options.get("goals", "classes")
        profile = Profile()
        evaluate = self.evaluator.evaluate_oracle if goals == "oracle" else self.evaluator.evaluate_classes
        started = time.perf_counter()
        metrics = evaluate(self.act_deterministic, self.graph, self.memory, rng, profile)
        metrics["known_goals"] = len(self.memory)
        metrics["graph_nodes"] = self.graph.n_nodes
        metrics["graph_edges"] = self.graph.n_edges
        metrics["profile/evaluation"] = time.perf_counter() - started
        return metrics

    # ------------------------------------------------------------------------------- curriculum
    @staticmethod
    def check_init_source(source: RunConfig, config: RunConfig) -> None:
        """Refuse a source run whose networks cannot drive this run's (``hme train --init-from``)."""
        ours: FetchTrainerConfig = config.trainer  # type: ignore[assignment]
        theirs: FetchTrainerConfig = source.trainer  # type: ignore[assignment]
        if theirs.network != ours.network:
            raise ValueError(
                f"the networks differ: the source has trainer.network {theirs.network.model_dump()}, "
                f"this run {ours.network.model_dump()} (train the source with this run's widths, e.g. --set "
                f"trainer.network.hidden={ours.network.hidden})"
            )
        if theirs.network.kind == "flat" and theirs.n_blocks != ours.n_blocks:
            raise ValueError(
                f"a 'flat' network's inputs depend on the blocks: the source has n_blocks={theirs.n_blocks}, "
                f"this run {ours.n_blocks}"
            )

    def init_from(self, source: Any) -> dict[str, float]:
        """Take the networks (actor, twin critic and its target), the entropy coefficient and the
        observation normaliser of ``source`` (:class:`hme.train.init_from.InitSource`), the normaliser mapped
        per object (:func:`hme.rl.normalizer.map_object_statistics`); returns the counters this run starts
        from (the source's env steps)."""
        import torch

        from hme.envs.fetch_core import BLOCK_DIM, BODY_DIM
        from hme.rl.normalizer import map_object_statistics

        agent_state = source.trainer_state["agent"]
        agent = self.agent
        for name in ("actor", "critic", "critic_target"):
            getattr(agent, name).load_state_dict(agent_state[name])
        with torch.no_grad():
            agent.log_alpha.copy_(agent_state["log_alpha"])
        theirs: FetchTrainerConfig = source.config.trainer
        agent.obs_normalizer.load_state_dict(
            map_object_statistics(
                agent_state["obs_normalizer"], BODY_DIM, BLOCK_DIM, theirs.n_blocks, self.settings.n_blocks
            )
        )
        env_steps = int(source.trainer_state["counters"]["env_steps"])
        self.counters["env_steps"] = env_steps
        return {"env_steps": env_steps}

    # -------------------------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, Any]:
        return {
            "agent": self.agent.state_dict(),
            "replay": self.replay.state_dict(),
            "memory": self.memory.state_dict(),
            "graph": self.graph.state_dict(),
            "worlds": self.runner.state_dict(),
            "rngs": {
                name: getattr(self, name).bit_generator.state
                for name in ("collect_rng", "her_rng", "action_rng", "random_steps_rng")
                if getattr(self, name) is not None
            },
            "counters": dict(self.counters),
            "social": self.social.state_dict(),
            "probe": None if self._probe is None else self._probe._asdict(),
            "critic_watch": self.critic_watch.state_dict(),
            **({} if self.starts is None else {"starts": self.starts.state_dict()}),
            **({"overlap": loop_state} if (loop_state := self.loop.state_dict()) else {}),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.agent.load_state_dict(state["agent"])
        if self._parallel is not None:
            self._parallel.invalidate()  # the learner processes take the loaded state before updating
        if "replay" in state:
            self.replay.load_state_dict(state["replay"])
            if self.strata is not None:
                self.strata.refresh()  # derived from the replay's contents
        self.memory.load_state_dict(state["memory"])
        self.graph.load_state_dict(state["graph"])
        self.runner.load_state_dict(state["worlds"])
        if (self.random_steps_rng is None) == ("random_steps_rng" in state["rngs"]):
            raise ValueError(
                f"the checkpoint was trained with{'' if 'random_steps_rng' in state['rngs'] else 'out'} "
                f"random steps, but trainer.random_eps={self.settings.random_eps}: resume it with the "
                "random_eps it was trained with"
            )
        for name, rng_state in state["rngs"].items():
            if name != "eval_rng":  # older checkpoints kept an evaluation stream, now unused
                getattr(self, name).bit_generator.state = rng_state
        self.counters = {key: int(value) for key, value in state["counters"].items()}
        if state.get("probe") is not None:
            from hme.rl.her import TransitionBatch

            self._probe = TransitionBatch(**state["probe"])
        if "critic_watch" in state:  # older checkpoints start a new history
            self.critic_watch.load_state_dict(state["critic_watch"])
        if "social" in state:  # checkpoints of the individual trainer before HME was wired in have none
            self.social.load_state_dict(state["social"])
        if self.starts is not None:
            if "starts" not in state:
                raise ValueError(
                    "the checkpoint has no training start state, but trainer.starts draws non-coplanar "
                    "starts: resume it with the starts it was trained with"
                )
            self.starts.load_state_dict(state["starts"])
        if "overlap" in state:  # a sequential checkpoint has none
            self.loop.load_state_dict(state["overlap"])

    def close(self) -> None:
        self.social.partner.close()
        self.loop.close()
        if self._parallel is not None:
            self._parallel.close()
            self._parallel = None
        self.evaluator.close()
        self.env.close()


register_trainer("fetch", FetchTrainerConfig, FetchTrainer)
