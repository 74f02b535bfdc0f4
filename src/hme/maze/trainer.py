"""The maze trainer (paper A.1, HMEpp): K chains on the numpy point maze, flat SAC + HER, a social partner.

One cycle: every chain draws its mode (social with the fixed query probability p, once per chain and
cycle, as HMEpp's workers; otherwise individual, or internalization when turned on), runs
``rollouts_per_cycle`` mini-episodes of ``rollout_steps`` steps (:mod:`hme.maze.episodes`), then
the semantic graph, goal memory and partner are updated with all the cycle's mini-episodes (docs/mazes.md
§2.2) and the learner does ``updates_per_cycle`` SAC updates of ``sac.batch_size`` HER-relabelled
transitions. An epoch is ``cycles_per_epoch`` cycles (default 8 x 50 x 10 = 4 000 mini-episodes), then an
evaluation of every cell from the start cell along the planner's safest path (docs/mazes.md §3.2).

Thresholds (docs/mazes.md §1.4): 0.9 for the HER reward, *same cell* for the graph, 1.99 from the final cell
centre for evaluation. No clipping of raw observations or goals (HMEpp's ±20 clip is not copied).
Velocity observations are zero on both backends, so a numpy-trained policy transfers to MuJoCo.
The partner stops once every cell is known (HMEpp sets p = 0 for good).

Determinism: every RNG derives from the run seed; the training env is re-seeded at each epoch start
(headings U(±0.1)), so an epoch's result depends only on the checkpointed state.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Mapping
from functools import partial
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from hme.envs.maze_layouts import MAZE_NAMES
from hme.partners.registry import PartnerSetup, build_partner
from hme.rl.config import (
    HERConfig,
    HERStrategy,
    NetworkConfig,
    NetworkKind,
    NormalizerConfig,
    ReplayConfig,
    SACConfig,
)
from hme.train.trainer import (
    CycleCallback,
    TrainerContext,
    check_eval_options,
    evaluation_rng,
    register_trainer,
)

EVAL_OPTIONS = {"backend": ("numpy", "mujoco")}


class MazeTrainerConfig(BaseModel):
    """The ``trainer`` section of a maze run."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    maze: Literal["corridor", "four-rooms", "bottleneck", "hard", "intermediate"] = Field(
        "four-rooms", description=f"maze layout, one of {', '.join(MAZE_NAMES)}"
    )
    query_probability: float = Field(0.0, ge=0.0, le=1.0, description="p: chance a chain-cycle is social")
    chains: int = Field(8, ge=1, description="parallel chains (HMEpp's 8 MPI workers)")
    rollouts_per_cycle: int = Field(50, ge=1, description="mini-episodes per chain per cycle")
    rollout_steps: int = Field(20, ge=2, description="steps per mini-episode")
    cycles_per_epoch: int = Field(10, ge=1, description="cycles per epoch")
    updates_per_cycle: int = Field(30, ge=0, description="SAC updates after each cycle")
    beyond_chain_length: int = Field(10, ge=1, description="most beyond goals per partner chain")
    shortest_ratio: float = Field(0.5, ge=0.0, le=1.0, description="individual paths: P(one of k shortest)")
    shortest_k: int = Field(5, ge=1, description="k of the k shortest paths")
    shortest_cutoff: int = Field(10, ge=2, description="k-shortest search keeps paths of fewer nodes")
    max_path_nodes: int = Field(100, ge=2, description="planned paths are capped at this many nodes")
    internalization: bool = Field(False, description="internalize failed beyond goals (paper: off for mazes)")
    internalization_prob: float = Field(0.5, ge=0.0, le=1.0, description="P(internalization cycle) when on")
    partner_off_when_covered: bool = Field(True, description="stop querying once every cell is known")
    train_success_distance: float = Field(0.9, gt=0.0, description="HER reward threshold")
    eval_success_distance: float = Field(1.99, gt=0.0, description="evaluation threshold from the centre")
    turn_scale: float = Field(1.0, gt=0.0, description="rad per unit of the turn action (HMEpp 1.0)")
    eval_backend: Literal["numpy", "mujoco"] = Field("numpy", description="backend of the evaluation env")
    network: NetworkConfig = Field(
        NetworkConfig(kind=NetworkKind.FLAT, hidden=256, flat_layers=2, use_achieved=False),
        description="flat MLP actor and twin critic over [obs, goal]",
    )
    sac: SACConfig = Field(
        SACConfig(gamma=0.99, lr_actor=1e-3, lr_critic=1e-3, alpha=0.2, polyak=0.95, batch_size=256),
        description="SAC hyper-parameters (docs/mazes.md §3.1)",
    )
    her: HERConfig = Field(HERConfig(strategy=HERStrategy.FUTURE, k=4.0), description="HER: future, k = 4")
    normalizer: NormalizerConfig = Field(
        NormalizerConfig(eps=0.01, clip=20.0), description="running mean/std"
    )
    replay: ReplayConfig = Field(ReplayConfig(capacity_transitions=1_000_000), description="replay size")

    @field_validator("network", "sac", "her", "normalizer", "replay", mode="before")
    @classmethod
    def _merge_with_maze_defaults(cls, value: Any, info: Any) -> Any:
        """A partial section (``--set trainer.network.hidden=64``) keeps the maze defaults of the others."""
        if isinstance(value, Mapping):
            default = cls.model_fields[info.field_name].default
            return {**default.model_dump(), **value}
        return value

    @field_validator("replay")
    @classmethod
    def _no_strata(cls, value: ReplayConfig) -> ReplayConfig:
        if value.stratified:
            raise ValueError("replay.stratified=true stratifies Fetch configurations; mazes have none")
        return value

    def never_queries(self) -> str | None:
        """Why these runs never ask their partner, or None (:class:`hme.config.registry.AsksPartner`)."""
        return "trainer.query_probability is 0" if self.query_probability == 0 else None


class MazeTrainer:
    """The maze learning system; see the module docstring."""

    latest_only_state = frozenset({"replay"})

    def __init__(self, config: Any, context: TrainerContext) -> None:
        import torch

        from hme.agent.goal_memory import GoalMemory
        from hme.agent.semantic_graph import SemanticGraph
        from hme.envs.maze import PointMazeVectorEnv
        from hme.maze.episodes import ChainScheduler, PlannerOptions
        from hme.partners.maze import MazeSocialPartner
        from hme.rl.her import DistanceReward, FutureRelabeler
        from hme.rl.networks import build_actor_critic
        from hme.rl.normalizer import RunningNormalizer
        from hme.rl.replay import RolloutReplay
        from hme.rl.sac import SACAgent
        from hme.seeding import MazeStream, maze_streams

        self.config: MazeTrainerConfig = config.trainer
        self.context = context
        self.on_cycle: CycleCallback | None = None  # the runner's progress line (Trainer protocol)
        c = self.config
        torch.set_num_threads(1)
        self.seed = int(config.seed)
        seeds = maze_streams(self.seed)  # hme.seeding.MazeStream names them
        self.rng = np.random.default_rng(seeds[MazeStream.EPISODES])
        self.her_rng = np.random.default_rng(seeds[MazeStream.HER])
        partner_rng = np.random.default_rng(seeds[MazeStream.PARTNER])
        self.env_rng = np.random.default_rng(seeds[MazeStream.ENV])
        torch_seeds = seeds[MazeStream.NETWORKS].generate_state(2)
        self.env = PointMazeVectorEnv(
            c.chains, c.maze, turn_scale=c.turn_scale, success_distance=c.train_success_distance
        )
        self.layout = self.env.layout
        self.env.reset(seed=int(self.env_rng.integers(2**31)))
        self._eval_envs: dict[str, PointMazeVectorEnv] = {}
        device = "cuda" if context.device == "cuda" else c.sac.device
        sac_config = c.sac.model_copy(update={"device": device})
        networks = build_actor_critic(
            c.network, obs_dim=6, goal_dim=2, action_dim=2, seed=int(torch_seeds[0])
        )
        reward = DistanceReward(c.train_success_distance)
        #: the agent's normaliser of the (x, y) goals (a maze agent always has one)
        self._goal_normalizer = RunningNormalizer(2, eps=c.normalizer.eps, clip=c.normalizer.clip)
        self.agent = SACAgent(
            networks,
            sac_config,
            RunningNormalizer(6, eps=c.normalizer.eps, clip=c.normalizer.clip),
            self._goal_normalizer,
            seed=int(torch_seeds[1]),
            max_reward=max(reward.success, reward.failure),
        )
        self.replay = RolloutReplay(
            c.replay.capacity_transitions,
            c.rollout_steps,
            obs_dim=6,
            achieved_dim=2,
            action_dim=2,
            achieved_dtype=np.float32,
        )
        self.sampler = FutureRelabeler(reward, c.her.strategy, c.her.k)
        self.graph: SemanticGraph[int] = SemanticGraph()
        self.memory = GoalMemory(
            goal_dim=2, dtype=np.float32, initial_capacity=max(64, self.layout.num_cells)
        )
        self.partner = MazeSocialPartner.for_layout(
            self.layout,
            partner_rng,
            chain_length=c.beyond_chain_length,
            stop_when_covered=c.partner_off_when_covered,
        )
        self.partner = build_partner("maze", self.partner, self._partner_setup(config, context))
        self.internalization_queue: deque[tuple[int, int]] | None = (
            deque(maxlen=1000) if c.internalization else None
        )
        planner = PlannerOptions(c.shortest_ratio, c.shortest_k, c.shortest_cutoff, c.max_path_nodes)
        self.scheduler = ChainScheduler(
            c.chains,
            self.layout.start_cell,
            self.graph,
            self.memory,
            self.partner,
            self.rng,
            planner,
            self.internalization_queue,
        )
        self.partner_active = True
        self.totals = {"rollouts": 0, "env_steps": 0, "social_rollouts": 0}
        self._torch = torch
        self._uses_achieved = c.network.use_achieved

    # ------------------------------------------------------------------ policy

    def _policy(
        self, obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray, deterministic: np.ndarray
    ) -> np.ndarray:
        """One batched actor call for all chains: tanh(mean) where ``deterministic``, else a tanh-Gaussian
        sample (the same draw as :func:`hme.rl.sac.tanh_gaussian_sample`, without its log-probability).
        An all-deterministic batch (evaluation) draws no noise, so evaluating never changes training."""
        torch, agent = self._torch, self.agent
        device = agent.device
        goal_norm = self._goal_normalizer.normalize
        with torch.no_grad():
            o = torch.from_numpy(agent.obs_normalizer.normalize(obs)).to(device)
            g = torch.from_numpy(goal_norm(goal)).to(device)
            a = torch.from_numpy(goal_norm(achieved)).to(device) if self._uses_achieved else g
            mean, log_std = agent.actor(o, a, g)
            deterministic = np.asarray(deterministic, dtype=bool)
            if deterministic.all():
                result: np.ndarray = torch.tanh(mean).cpu().numpy()
                return result
            noise = torch.randn(mean.shape, generator=agent.generator, device=device)
            explore = torch.from_numpy(~deterministic[:, None]).to(device)
            action = torch.tanh(torch.where(explore, mean + log_std.exp() * noise, mean))
        sampled: np.ndarray = action.cpu().numpy()
        return sampled

    # ------------------------------------------------------------------ training

    def train_epoch(self, epoch: int) -> dict[str, float]:
        c = self.config
        self.env.reset(seed=int(self.env_rng.integers(2**31)))
        timings = {"collect": 0.0, "graph": 0.0, "update": 0.0}
        losses: list[dict[str, float]] = []
        for done in range(1, c.cycles_per_epoch + 1):
            t0 = time.perf_counter()
            batch, beyond_fail, kinds = self._collect_cycle()
            t1 = time.perf_counter()
            self._update_knowledge(batch, beyond_fail)
            t2 = time.perf_counter()
            self.replay.store(batch.obs, batch.achieved, batch.goals, batch.actions)
            self.agent.obs_normalizer.update(batch.obs)
            self._goal_normalizer.update(batch.achieved)
            for _ in range(c.updates_per_cycle):
                losses.append(
                    self.agent.update(self.sampler.sample(self.replay, c.sac.batch_size, self.her_rng))
                )
            t3 = time.perf_counter()
            timings["collect"] += t1 - t0
            timings["graph"] += t2 - t1
            timings["update"] += t3 - t2
            self.totals["rollouts"] += len(kinds)
            self.totals["social_rollouts"] += int(np.isin(kinds, (1, 2)).sum())
            self.totals["env_steps"] += len(kinds) * c.rollout_steps
            if self.on_cycle is not None:
                self.on_cycle(done, c.cycles_per_epoch, "cycles")
        counts = self.scheduler.counts
        metrics: dict[str, float] = {
            "episodes": counts.episodes,
            "env_steps": self.totals["env_steps"],
            "updates": self.agent.updates,
            "rollouts": self.totals["rollouts"],
            "social_episodes": counts.social_episodes,
            "social_fraction": counts.social_episodes / max(1, counts.episodes),
            "social_rollout_fraction": self.totals["social_rollouts"] / max(1, self.totals["rollouts"]),
            "beyond_failures": counts.beyond_failures,
            "partner_active": int(self.partner_active),
            "graph_edges": self.graph.n_edges,
            "mean_edge_sr": self.graph.mean_edge_sr(),
            **{f"partner/{k}": v for k, v in self.partner.counters().items()},
            **self.partner.human_metrics(),
            **{f"profile/{k}": v for k, v in timings.items()},
        }
        if c.internalization:
            metrics["internalization_episodes"] = counts.internalization_episodes
            metrics["internalized_goals"] = self.memory.n_internalized
        if losses:
            for key in ("loss/critic", "loss/actor", "q/mean"):
                metrics[key] = float(np.mean([loss[key] for loss in losses]))
        return metrics

    def _chain_modes(self) -> np.ndarray:
        """Each chain's mode this cycle: social with probability p (while the partner is active), else
        internalization with ``internalization_prob`` (when on and the queue is not empty), else
        individual."""
        from hme.maze.episodes import FRONTIER, INDIVIDUAL, INTERNALIZE

        c = self.config
        draws = self.rng.random((c.chains, 2))
        p = c.query_probability if self.partner_active else 0.0
        modes = np.full(c.chains, INDIVIDUAL)
        if c.internalization and self.internalization_queue:
            modes[draws[:, 1] < c.internalization_prob] = INTERNALIZE
        modes[draws[:, 0] < p] = FRONTIER
        return modes

    def _partner_setup(self, config: Any, context: TrainerContext) -> PartnerSetup:
        """What the registry's partner may see: the run's ``partner`` section, its directory and logger,
        the maze layout, and the agent's known cells now (:func:`~hme.partners.human.maze.maze_knowledge`)."""
        from hme.partners.human.maze import maze_knowledge

        run_dir = None if context.paths is None else context.paths.root
        knowledge = partial(maze_knowledge, self)
        return PartnerSetup(config.partner, run_dir, context.logger, knowledge, self.layout)

    def _collect_cycle(self) -> tuple[Any, np.ndarray, np.ndarray]:
        """All chains' mini-episodes of one cycle, round by round (one mini-episode per chain per round)."""
        from hme.maze.episodes import MiniEpisodes, run_mini_episodes

        c = self.config
        scheduler, env = self.scheduler, self.env
        self.partner.begin_cycle()  # a person's wait budget is per cycle
        scheduler.begin_cycle(self._chain_modes())
        rounds: list[MiniEpisodes] = []
        fails, kinds_all = [], []
        start = self.layout.start_cell
        for _ in range(c.rollouts_per_cycle):
            goals, deterministic, kinds, reset = scheduler.next_goals(env.cells)
            if reset.any():
                env.reset(options={"reset_mask": reset, "goal_cells": np.full(int(reset.sum()), start)})
            episode = run_mini_episodes(env, self._policy, goals, deterministic, c.rollout_steps)
            fails.append(scheduler.advance(goals, kinds, episode.cells[:, 0], episode.cells[:, -1]))
            rounds.append(episode)
            kinds_all.append(kinds)
        batch = MiniEpisodes(*(np.concatenate(parts) for parts in zip(*rounds, strict=True)))
        return batch, np.concatenate(fails), np.concatenate(kinds_all)

    def _update_knowledge(self, batch: Any, beyond_fail: np.ndarray) -> None:
        """Graph, goal memory and partner from a cycle's mini-episodes (docs/mazes.md §2.2)."""
        from hme.agent.stability import MAZE_STABILITY_WINDOW, reached_stably

        cells = batch.cells
        starts, ends, goals = cells[:, 0], cells[:, -1], batch.goal_cells
        stable = reached_stably(cells, MAZE_STABILITY_WINDOW) & (ends > 0) & (starts > 0)
        self.graph.update_from_rollouts(
            starts, goals, ends, ends == goals, stable=stable, allow_goal_edge=~beyond_fail
        )
        reached = np.concatenate([starts[stable], ends[stable]])
        if reached.size:
            self.memory.add_reached(reached, self.layout.centre_of(reached).astype(np.float32))
        if self.config.internalization and beyond_fail.any():
            failed = goals[beyond_fail]
            self.memory.internalize(failed, self.layout.centre_of(failed).astype(np.float32))
        self.partner.observe_graph(self.graph)
        if self.config.partner_off_when_covered and self.partner.finished:
            self.partner_active = False

    # ------------------------------------------------------------------ evaluation

    def _eval_env(self, backend: str) -> Any:
        from hme.envs.maze import PointMazeVectorEnv

        if backend not in self._eval_envs:
            self._eval_envs[backend] = PointMazeVectorEnv(
                self.layout.num_cells,
                self.config.maze,
                backend=backend,
                turn_scale=self.config.turn_scale,
                success_distance=self.config.train_success_distance,
            )
        return self._eval_envs[backend]

    def evaluate(self, options: Mapping[str, Any] | None = None) -> dict[str, float]:
        """Every cell from the start cell along the safest path, deterministic policy (docs/mazes.md §3.2).

        The evaluation env's reset seed comes from the run seed and ``options["epoch"]`` (``seed``: another
        one), so ``hme eval`` of an epoch's checkpoint gives that epoch's row."""
        from hme.maze.episodes import evaluate_paths

        rng, options = evaluation_rng(self.seed, options)
        check_eval_options(options, EVAL_OPTIONS)
        backend = options.get("backend", self.config.eval_backend)
        t0 = time.perf_counter()
        start = self.layout.start_cell
        paths = self.graph.safest_paths_from(start)
        sub_goals = []
        for cell in self.layout.cell_ids.tolist():
            path = paths.get(cell) or [start, cell]
            sub_goals.append(path[1:] if len(path) > 1 else [cell])
        scores = evaluate_paths(
            self._eval_env(backend),
            self._policy,
            sub_goals,
            self.config.rollout_steps,
            self.config.eval_success_distance,
            seed=int(rng.integers(2**31)),
        )
        n_cells = self.layout.num_cells
        metrics: dict[str, float] = {
            "global_sr": float(scores.mean()),
            "coverage": self.graph.n_nodes / n_cells,
            "known_goals": len(self.memory),
            **{f"sr/cell{k}": float(s) for k, s in zip(self.layout.cell_ids.tolist(), scores, strict=True)},
            "profile/evaluation": time.perf_counter() - t0,
        }
        return metrics

    # ------------------------------------------------------------------ state

    def state_dict(self) -> dict[str, Any]:
        return {
            "agent": self.agent.state_dict(),
            "replay": self.replay.state_dict(),
            "graph": self.graph.state_dict(),
            "memory": self.memory.state_dict(),
            "partner": self.partner.state_dict(),
            "partner_active": self.partner_active,
            "internalization_queue": None
            if self.internalization_queue is None
            else list(self.internalization_queue),
            "counts": {
                k: (list(v) if isinstance(v, list) else v) for k, v in vars(self.scheduler.counts).items()
            },
            "totals": dict(self.totals),
            "rngs": {name: rng.bit_generator.state for name, rng in self._rngs().items()},
        }

    def _rngs(self) -> dict[str, np.random.Generator]:
        # older checkpoints also hold "eval" (a stream evaluations no longer use); loading ignores it
        return {"main": self.rng, "her": self.her_rng, "env": self.env_rng}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.agent.load_state_dict(state["agent"])
        if "replay" in state:
            self.replay.load_state_dict(state["replay"])
        self.graph.load_state_dict(state["graph"])
        self.memory.load_state_dict(state["memory"])
        self.partner.load_state_dict(state["partner"])
        self.partner_active = bool(state["partner_active"])
        if self.internalization_queue is not None:
            self.internalization_queue.clear()
            self.internalization_queue.extend(tuple(pair) for pair in state["internalization_queue"] or [])
        for key, value in state["counts"].items():
            setattr(self.scheduler.counts, key, list(value) if isinstance(value, list) else int(value))
        self.totals = {k: int(v) for k, v in state["totals"].items()}
        for name, rng in self._rngs().items():
            rng.bit_generator.state = state["rngs"][name]

    def close(self) -> None:
        self.partner.close()
        self.env.close()
        for env in self._eval_envs.values():
            env.close()
        self._eval_envs.clear()


register_trainer("maze", MazeTrainerConfig, MazeTrainer)
