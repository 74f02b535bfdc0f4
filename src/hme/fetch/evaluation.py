"""Evaluation of the Fetch agent (paper §4.1, A.3; docs/authors_code.md §7).

Class evaluation: ``goals_per_class`` (20) goals drawn uniformly from every evaluation class, every world
reset to a coplanar start, the deterministic policy (tanh of the mean). Two protocols:

* ``planner`` (paper, GANGSTR): the safest path on the agent's semantic graph from the start configuration
  to the goal (a direct attempt when the graph has no path), one rollout of ``rollout_length`` steps per
  sub-goal, stopping at the first failed sub-goal; success = the configuration at the end equals the goal.
* ``direct`` (authors' code): the goal itself for up to ``direct_steps`` (200) steps, stopping early at an
  exact match, so success = the goal was matched at some step.

``global_sr`` is the mean over the paper's 10 classes (those that exist for N blocks); C3 is logged apart
as ``sr/C3``. Beside the paper's numbers, ``sr_nontrivial/<class>`` and ``global_sr_nontrivial`` measure
skill: ``nontrivial_per_class`` (40) attempts per class, each from a start that does not satisfy its goal
already (such starts are drawn again), so a still arm scores 0 (with 2 blocks about 8 % of coplanar starts
already have the blocks close, which a still arm "reaches" in ``sr/C1``).

The oracle evaluation (``hme eval DIR --goals oracle``) runs every goal of the oracle space
the agent knows once and reports ``oracle/sr`` and ``oracle/coverage`` = known oracle goals / oracle goals
(the authors' ``evaluate_goals.py``).

Success is judged with the authors' ``on_table`` threshold (0.426) even when the agent perceives with
another (``trainer.perceived_on_table_z``): the final configurations are then recomputed from the block
positions (``EvalSettings.judge_on_table_z``), while the policy and the planner see what they saw in
training.

All worlds of one evaluation run batched in one vector env (``20 x classes`` worlds; the oracle goals in
chunks of ``max_worlds``).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from hme.fetch.diagnostics import block_positions
from hme.fetch.episodes import ActFn, PlannerSettings, Profile, plan_paths, run_rollout
from hme.goals.evaluation import count_by_class, global_score_classes, sample_goals
from hme.semantics.configuration import pack_configurations, unpack_configurations
from hme.semantics.layout import configurations_from_positions

if TYPE_CHECKING:
    from hme.agent.goal_memory import GoalMemory
    from hme.agent.semantic_graph import SemanticGraph
    from hme.envs.vector import FetchManipulateVectorEnv

EVAL_OPTIONS = {"goals": ("classes", "oracle")}
"""Options ``hme eval`` accepts (``--goals``) and their values."""


@dataclass(frozen=True)
class EvalSettings:
    """How goals are pursued in evaluation."""

    protocol: Literal["planner", "direct"]
    goals_per_class: int
    rollout_length: int
    direct_steps: int
    max_path_nodes: int
    stability_window: int
    max_worlds: int
    nontrivial_per_class: int = 40
    """Attempts per class of the skill-measuring evaluation (``sr_nontrivial``); 0 turns it off."""
    judge_on_table_z: float | None = None
    """None: success is judged on the configurations the agent perceives (the env's); a threshold:
    on configurations recomputed from the block positions with that ``on_table`` threshold (the authors'
    0.426 when the agent perceives with another, ``trainer.perceived_on_table_z``)."""


MAX_RESAMPLES = 1000
"""Resets per world before giving up on a start that does not satisfy its goal already."""


class Evaluator:
    """Runs evaluations on its own vector env (built lazily, one size per number of goals)."""

    def __init__(
        self,
        n_blocks: int,
        settings: EvalSettings,
        make_env: Callable[[int], FetchManipulateVectorEnv],
        on_step: Callable[[], None] | None = None,
    ) -> None:
        self.n_blocks = n_blocks
        self.settings = settings
        self._make_env = make_env
        self.on_step = on_step
        """Called after every evaluation step (the video renderer grabs its frames there)."""
        self._envs: dict[int, FetchManipulateVectorEnv] = {}

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()

    def env(self, worlds: int) -> FetchManipulateVectorEnv:
        """The evaluation env of ``worlds`` worlds (built on first use)."""
        if worlds not in self._envs:
            self._envs[worlds] = self._make_env(worlds)
        return self._envs[worlds]

    def pursue(
        self,
        goals: np.ndarray,
        act: ActFn,
        graph: SemanticGraph[Hashable],
        rng: np.random.Generator,
        profile: Profile,
        nontrivial: bool = False,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pursue each goal row from a fresh coplanar reset; returns (success (G,), start and final
        configuration codes (G,)). Goals are run in chunks of ``max_worlds`` worlds. ``nontrivial``: a
        world whose start already satisfies its goal is reset again (new seed) until it does not."""
        results = [
            self._pursue_chunk(
                goals[start : start + self.settings.max_worlds], act, graph, rng, profile, nontrivial
            )
            for start in range(0, goals.shape[0], self.settings.max_worlds)
        ]
        if not results:
            return np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        success, starts, finals = (np.concatenate(parts) for parts in zip(*results, strict=True))
        return success, starts, finals

    def _pursue_chunk(
        self,
        goals: np.ndarray,
        act: ActFn,
        graph: SemanticGraph[Hashable],
        rng: np.random.Generator,
        profile: Profile,
        nontrivial: bool = False,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        env = self.env(goals.shape[0])
        s = self.settings
        seeds = rng.integers(0, 2**31 - 1, size=env.num_envs)
        with profile("physics"):
            obs, _ = env.reset(seed=seeds, options={"goals": goals})
        goal_codes = pack_configurations(goals, check=False)
        starts = pack_configurations(obs["achieved_goal"], check=False)
        if nontrivial:
            obs, starts = self._redraw_satisfied(env, obs, starts, goal_codes, rng, profile)
        if s.protocol == "direct":
            batch, _ = run_rollout(env, obs, act, s.direct_steps, s.stability_window, profile, self.on_step)
            judged = self._judged(batch.obs, batch.achieved)
            reached = (judged[:, 1:] == goal_codes[:, None]).any(axis=1)
            final = np.where(reached, goal_codes, judged[:, -1])
            return reached, starts, final
        with profile("bookkeeping"):
            planner = PlannerSettings("graph", 0.0, 1, s.max_path_nodes)
            paths = plan_paths(starts.tolist(), goal_codes.tolist(), graph, planner, rng=None)
        success, final = self._follow(env, obs, paths, act, profile)
        return success, starts, final

    @staticmethod
    def _redraw_satisfied(
        env: FetchManipulateVectorEnv,
        obs: dict[str, np.ndarray],
        starts: np.ndarray,
        goal_codes: np.ndarray,
        rng: np.random.Generator,
        profile: Profile,
    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Reset again (new seeds) the worlds whose start already satisfies their goal, until none does."""
        for attempt in range(MAX_RESAMPLES + 1):
            satisfied = starts == goal_codes
            if not satisfied.any():
                return obs, starts
            if attempt == MAX_RESAMPLES:
                break
            seeds = rng.integers(0, 2**31 - 1, size=env.num_envs)
            with profile("physics"):
                obs, _ = env.reset(seed=seeds, options={"reset_mask": satisfied})
            starts = pack_configurations(obs["achieved_goal"], check=False)
        raise RuntimeError(
            f"no start that leaves the goal unsatisfied in {MAX_RESAMPLES} resets; "
            "is the goal the only coplanar start configuration?"
        )

    def _follow(
        self,
        env: FetchManipulateVectorEnv,
        obs: dict[str, np.ndarray],
        paths: list[list[Hashable]],
        act: ActFn,
        profile: Profile,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Rollouts along each world's path until every world has finished its path or failed a sub-goal;
        a finished world keeps being stepped (batched) but its final configuration is frozen."""
        k = env.num_envs
        position = np.zeros(k, dtype=np.int64)
        lengths = np.array([len(p) for p in paths], dtype=np.int64)
        finished = np.zeros(k, dtype=bool)
        final = pack_configurations(obs["achieved_goal"], check=False)
        while not finished.all():
            subgoals = np.array(
                [paths[w][min(position[w], lengths[w] - 1)] for w in range(k)], dtype=np.int64
            )
            with profile("physics"):
                obs = env.set_goals(unpack_configurations(subgoals, self.n_blocks))
            batch, obs = run_rollout(
                env,
                obs,
                act,
                self.settings.rollout_length,
                self.settings.stability_window,
                profile,
                self.on_step,
            )
            end = self._judged(batch.obs[:, -1], batch.achieved[:, -1])
            final = np.where(finished, final, end)
            position += 1
            finished |= ~batch.success | (position >= lengths)
        targets = np.array([p[-1] for p in paths], dtype=np.int64)
        return final == targets, final

    def _judged(self, observations: np.ndarray, achieved: np.ndarray) -> np.ndarray:
        """Codes (shape ``achieved.shape[:-1]``) of the configurations of ``observations`` as success is
        judged: the perceived ``achieved`` ones, or recomputed with ``judge_on_table_z``."""
        if self.settings.judge_on_table_z is None:
            return pack_configurations(achieved, check=False)
        positions = block_positions(observations, self.n_blocks)
        configurations = configurations_from_positions(positions, self.settings.judge_on_table_z)
        result: np.ndarray = pack_configurations(configurations, check=False)
        return result

    def evaluate_classes(
        self,
        act: ActFn,
        graph: SemanticGraph[Hashable],
        memory: GoalMemory,
        rng: np.random.Generator,
        profile: Profile,
    ) -> dict[str, float]:
        """Per-class success rates, ``global_sr``, their skill-measuring twins ``sr_nontrivial/<class>``
        and ``global_sr_nontrivial``, and what the agent knows per class."""
        scored = global_score_classes(self.n_blocks)
        metrics: dict[str, float] = {}
        runs = [("sr", self.settings.goals_per_class, False)]
        if self.settings.nontrivial_per_class:
            runs.append(("sr_nontrivial", self.settings.nontrivial_per_class, True))
        for prefix, per_class_count, nontrivial in runs:
            per_class = sample_goals(self.n_blocks, per_class_count, rng)
            names = list(per_class)
            goals = np.concatenate([per_class[name] for name in names])
            success, _, _ = self.pursue(goals, act, graph, rng, profile, nontrivial=nontrivial)
            rates = success.reshape(len(names), per_class_count).mean(axis=1)
            metrics.update({f"{prefix}/{name}": float(rate) for name, rate in zip(names, rates, strict=True)})
            metrics[f"global_{prefix}"] = float(np.mean([metrics[f"{prefix}/{name}"] for name in scored]))
        known = count_by_class(memory.goals) if len(memory) else dict.fromkeys(names, 0)
        metrics.update({f"known/{name}": int(known.get(name, 0)) for name in names})
        return metrics

    def evaluate_oracle(
        self,
        act: ActFn,
        graph: SemanticGraph[Hashable],
        memory: GoalMemory,
        rng: np.random.Generator,
        profile: Profile,
    ) -> dict[str, float]:
        """Success over every oracle goal the agent knows, and the coverage of the oracle space."""
        from hme.goals.spaces import load_goal_space

        space = load_goal_space("oracle", self.n_blocks)
        oracle = space.vectors()
        codes = pack_configurations(oracle, check=False)
        known = memory.contains(codes.tolist()) if len(memory) else np.zeros(codes.size, dtype=bool)
        success, _, _ = self.pursue(oracle[known], act, graph, rng, profile)
        return {
            "oracle/size": int(codes.size),
            "oracle/known": int(known.sum()),
            "oracle/coverage": float(known.mean()),
            "oracle/sr": float(success.mean()) if success.size else float("nan"),
            "oracle/sr_all": float(success.sum() / codes.size),
        }
