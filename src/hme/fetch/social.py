"""HME's social episodes on Fetch (paper §3.2-3.3, Algorithm 2): when to ask, what the partner says, and
what the agent keeps.

:class:`SocialEpisodes` is the one object the batched :class:`~hme.fetch.episodes.EpisodeRunner`
talks to. At every episode start it decides, per starting world, individual vs social by sampling P_query
(:meth:`hme.agent.learning_progress.QueryProbability.decide`; never during warm-up or while the partner has
no stepping stone). A social episode asks the partner for a frontier goal (a reached stepping stone) that
the agent's planner goes to; when the agent gets there, the partner proposes a beyond goal from the
configuration reached, pursued for one rollout. With ``beyond_only`` (the "HME-50 B" ablation) the partner
instead proposes, from the reset, a beyond goal adjacent to a stepping stone the agent reached, with no
frontier goal first. Told goals are internalized into the goal memory (``internalize``), reached or not.
The partner observes every configuration the agent reached stably (individual episodes included), and the
object counts the episodes' final configurations per evaluation class.

Every draw comes from the object's own generator (``query``) or the partner's, both seeded from the run
seed and checkpointed; the trainer's collection generator is never touched, so an agent that never asks
runs exactly as the individual agent.
"""

from __future__ import annotations

import copy
from collections.abc import Hashable, Mapping
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hme.fetch.starts import START_NAMES
from hme.goals.evaluation import CLASS_NAMES, class_names, classify_codes
from hme.partners.simulated import OTHER_CLASS, SimulatedSocialPartner
from hme.seeding import FetchStream, stream_rng
from hme.semantics.configuration import pack_configurations

if TYPE_CHECKING:
    from collections.abc import Callable

    from hme.agent.goal_memory import GoalMemory
    from hme.agent.learning_progress import QueryProbability
    from hme.fetch.proposals import ProposalKind, ProposalLog

    EnsembleQ = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
    """``(obs (R, O), achieved (R, D), goals (R, C, D)) -> (E, R, C)`` member Q-values."""

STATE_VERSION = 1

INDIVIDUAL, FRONTIER, BEYOND, STEPPING_STONE, EXPLORE, CONSOLIDATION = 0, 1, 2, 3, 4, 5
"""A world's episode phase: individual; social on the way to the frontier, or pursuing a beyond goal (a
consolidation goal when the partner fell back to a successor the agent already reached, pursued the same
way); Go-Explore on the way to its stepping stone, or exploring with random actions."""

PHASE_NAMES: dict[int, str] = {
    INDIVIDUAL: "individual",
    FRONTIER: "frontier",
    BEYOND: "beyond",
    CONSOLIDATION: "consolidation",
    STEPPING_STONE: "stepping_stone",
    EXPLORE: "explore",
}
"""The name of each phase (the ``source`` column of ``discoveries.csv``)."""


class GoalSourceConfig(BaseModel):
    """Where non-social episodes get their goals (``trainer.goals``): the paper's baselines (§4.2)."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["known", "acl-lp", "acl-vds", "go-explore"] = Field(
        "known",
        description="'known': uniform over known goals (GANGSTR); 'acl-lp': highest |LP| of lp_candidates "
        "uniform known goals; 'acl-vds': softmax over the Q-ensemble's disagreement on vds_candidates "
        "uniform known goals; 'go-explore': reach a stepping stone, then one rollout of random actions.",
    )
    stepping_stone: Literal["uniform", "novelty", "lp", "social"] = Field(
        "uniform",
        description="Go-Explore's stepping stone (hme.agent.goal_selection.select_stepping_stones).",
    )
    go_explore_probability: float = Field(
        0.8, ge=0.0, le=1.0, description="Share of Go-Explore episodes, the others individual (authors: 0.8)."
    )
    novelty_pool: int = Field(1, ge=1, description="'novelty': uniform among this many least visited goals.")
    lp_candidates: int = Field(50, ge=1, description="Known goals drawn per LP choice (paper: 50).")
    vds_candidates: int = Field(1000, ge=1, description="Known goals scored per VDS choice (paper: 1 000).")
    vds_temperature: float = Field(
        1.0, gt=0.0, allow_inf_nan=False, description="Softmax temperature over the VDS disagreement (std)."
    )

    @property
    def needs_lp(self) -> bool:
        """Whether the source reads learning progress (then the competence estimator is trained)."""
        return self.kind == "acl-lp" or (self.kind == "go-explore" and self.stepping_stone == "lp")

    @property
    def needs_value_ensemble(self) -> bool:
        """Whether the source reads the Q-ensemble's disagreement (then the ensemble is trained)."""
        return self.kind == "acl-vds"


class SocialConfig(BaseModel):
    """The social partner of a Fetch run and what the agent does with its goals (``trainer.social``)."""

    model_config = ConfigDict(extra="forbid")

    goal_space: Literal["minimal", "oracle"] = Field(
        "minimal", description="The partner's goal space (paper: minimal for HME, oracle for 'social', A.2)."
    )
    frontier: Literal["stepping_stones", "all_reached"] = Field(
        "stepping_stones",
        description="Frontier goals: reached stepping stones (paper) or any reached node (authors' code).",
    )
    internalization: bool = Field(
        True, description="Told frontier and beyond goals enter the known goals, reached or not (§3.3)."
    )
    beyond_only: bool = Field(
        False,
        description="'HME-50 B' ablation: from a reset, a beyond goal next to a reached stepping stone, "
        "no frontier goal first.",
    )
    after_episodes: int = Field(
        0,
        ge=0,
        description="No social episode before this many episodes, warm-up included (authors: 6 free-play "
        "epochs, about 12 000 episodes).",
    )


class SocialEpisodes:
    """Decisions, proposals, internalization and social metrics of a Fetch run.

    Args:
        n_blocks: blocks of the configurations.
        config: the ``trainer.social`` section.
        queries: the P_query tracker (updated by the trainer every N_e episodes).
        memory: the agent's goal memory (told goals are internalized into it).
        seed: the run seed (the decision and partner generators derive from it).
    """

    def __init__(
        self,
        n_blocks: int,
        config: SocialConfig,
        queries: QueryProbability,
        memory: GoalMemory,
        seed: int,
        goals: GoalSourceConfig | None = None,
    ) -> None:
        from hme.goals.spaces import load_goal_space

        self.n_blocks = n_blocks
        self.config = config
        self.goals = goals or GoalSourceConfig()
        self.queries = queries
        self.memory = memory
        self.rng = stream_rng(seed, FetchStream.SOCIAL)
        self.partner = SimulatedSocialPartner(
            load_goal_space(config.goal_space, n_blocks),
            stream_rng(seed, FetchStream.PARTNER),
            frontier=config.frontier,
        )
        self.allowed = False
        """Set by the trainer: False during the random warm-up."""
        self.ensemble_q: EnsembleQ | None = None
        """Set by the trainer for ``acl-vds``: the Q-ensemble's values of candidate goals at start states."""
        self.classes = class_names(n_blocks)
        self.counts = {
            "episodes": 0,
            "social_episodes": 0,
            "beyond_attempts": 0,
            "go_explore_episodes": 0,
            "explore_rollouts": 0,
        }
        self.ended = np.zeros(len(CLASS_NAMES) + 1, dtype=np.int64)
        self.start_types: tuple[int, ...] = ()
        """Set by the trainer when training starts are not all coplanar: the start types whose ended
        episodes are also counted apart (``ended/<start>/<class>``)."""
        self.ended_by_start = np.zeros((len(START_NAMES), len(CLASS_NAMES) + 1), dtype=np.int64)
        self.proposals: ProposalLog | None = None
        """Set by the trainer of a run that can ask: the first proposal of each configuration
        (``proposals.csv``, :mod:`hme.fetch.proposals`)."""

    # ------------------------------------------------------------------------------ the runner's hooks
    def observe(self, final_configurations: np.ndarray) -> None:
        """The partner sees configurations the agent reached stably ((k, D) int8)."""
        if final_configurations.shape[0]:
            self.partner.observe(final_configurations)

    def start(
        self, n: int, episodes_so_far: int, start_states: tuple[np.ndarray, np.ndarray] | None = None
    ) -> list[tuple[int, Hashable | None]]:
        """Phase and (social) goal key of each of ``n`` starting episodes; (INDIVIDUAL, None) keeps the
        individual goal. The n uniforms are drawn whether social episodes are allowed or not.
        ``start_states``: the (n, O) observations and (n, D) configurations the episodes start from
        (``acl-vds`` scores its candidate goals there)."""
        self.counts["episodes"] += n
        allowed = (
            self.allowed
            and episodes_so_far >= self.config.after_episodes
            and self.partner.n_stepping_stones > 0
        )
        social = self.queries.decide(n, self.rng, allowed=allowed)
        out: list[tuple[int, Hashable | None]] = []
        for is_social in social.tolist():
            goal = self._first_goal() if is_social else None
            if goal is None:
                out.append((INDIVIDUAL, None))
                continue
            self.counts["social_episodes"] += 1
            out.append((BEYOND if self.config.beyond_only else FRONTIER, goal))
        return self._baseline_goals(out, start_states)

    def _baseline_goals(
        self,
        chosen: list[tuple[int, Hashable | None]],
        start_states: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> list[tuple[int, Hashable | None]]:
        """The ACL-LP or ACL-VDS goal, or Go-Explore's stepping stone, of the individual episodes among
        ``chosen``."""
        from hme.agent.goal_selection import select_lp_goals, select_stepping_stones

        source = self.goals
        rows = [i for i, (phase, _) in enumerate(chosen) if phase == INDIVIDUAL]
        if source.kind == "known" or not rows or not self.allowed or len(self.memory) == 0:
            return chosen
        n_known = len(self.memory)
        goal_lp = self.queries.goal_lp(np.arange(n_known)) if source.needs_lp else None
        if source.kind == "acl-lp":
            assert goal_lp is not None
            indices = select_lp_goals(goal_lp, len(rows), self.rng, source.lp_candidates)
            for row, key in zip(rows, self.memory.batch(indices).keys, strict=True):
                chosen[row] = (INDIVIDUAL, key)
            return chosen
        if source.kind == "acl-vds":
            for row, key in zip(rows, self._vds_goals(rows, start_states), strict=True):
                chosen[row] = (INDIVIDUAL, key)
            return chosen
        rows = [
            row
            for row, u in zip(rows, self.rng.random(len(rows)), strict=True)
            if u < source.go_explore_probability
        ]
        stones = select_stepping_stones(
            source.stepping_stone,
            self.memory,
            len(rows),
            self.rng,
            goal_lp=goal_lp,
            partner=self.partner,
            novelty_pool=source.novelty_pool,
            lp_candidates=source.lp_candidates,
        )
        for row, key in zip(rows, stones, strict=True):
            if key is not None:
                chosen[row] = (STEPPING_STONE, key)
                self.counts["go_explore_episodes"] += 1
        return chosen

    def _vds_goals(
        self, rows: list[int], start_states: tuple[np.ndarray, np.ndarray] | None
    ) -> list[Hashable]:
        """One VDS goal key per row: ``vds_candidates`` uniform known goals scored by the ensemble at the
        row's start state (one batched call for all rows), drawn by :func:`select_vds_goals`."""
        from hme.agent.goal_selection import select_vds_goals, uniform_candidates

        if self.ensemble_q is None or start_states is None:
            raise ValueError("acl-vds goals need the Q-ensemble (ensemble_q) and the episodes' start states")
        obs, achieved = (np.asarray(x)[rows] for x in start_states)
        candidates = uniform_candidates(len(self.memory), (len(rows), self.goals.vds_candidates), self.rng)
        q_values = np.asarray(self.ensemble_q(obs, achieved, self.memory.goals[candidates]))
        if q_values.shape[1:] != candidates.shape:
            raise ValueError(f"ensemble_q must return (E, {len(rows)}, C) values, got {q_values.shape}")
        picks = np.array(
            [
                select_vds_goals(world_candidates, q_values[:, i], 1, self.rng, self.goals.vds_temperature)[0]
                for i, world_candidates in enumerate(candidates)
            ],
            dtype=np.int64,
        )
        return list(self.memory.batch(picks).keys)

    def _first_goal(self) -> Hashable | None:
        if not self.config.beyond_only:
            return self._tell(self.partner.propose_frontier(), "frontier")
        stones = self.partner.stepping_stones()
        if not stones:
            return None
        stone = stones[int(self.rng.integers(len(stones)))]
        return self._tell(self.partner.propose_beyond(stone), "beyond")

    def beyond(self, configuration: np.ndarray) -> Hashable | None:
        """The beyond goal key from the (D,) configuration the agent reached at the frontier, or None."""
        self.counts["beyond_attempts"] += 1
        return self._tell(self.partner.propose_beyond(configuration), "beyond")

    def go_beyond(self, configuration: np.ndarray) -> tuple[Hashable, int] | None:
        """The beyond goal key from the (D,) configuration the agent is at and the phase of the rollout that
        pursues it (:meth:`beyond_phase`), or None when the partner has no beyond goal there."""
        key = self.beyond(configuration)
        return None if key is None else (key, self.beyond_phase(key))

    def beyond_phase(self, key: Hashable) -> int:
        """BEYOND, or CONSOLIDATION when the agent has already reached the proposed goal ``key`` stably: the
        partner, which observes the same stable configurations as the goal memory, proposes a reached
        successor only when every successor is reached. No draw; the phase only labels the rollout."""
        index = int(self.memory.indices_of([key])[0])
        return CONSOLIDATION if index >= 0 and bool(self.memory.reached[index]) else BEYOND

    def _tell(self, node: Any, kind: ProposalKind) -> Hashable | None:
        """Internalize a proposed goal-space node (if enabled) and log its first proposal (if logged); its
        packed code is the goal key."""
        if node is None:
            return None
        vector = node.to_array()[None].astype(np.int8)
        key = int(pack_configurations(vector, check=False)[0])
        if self.config.internalization:
            self.memory.internalize([key], vector)
        if self.proposals is not None:
            self.proposals.propose(key, kind, self.counts["episodes"])
        return key

    def episodes_ended(
        self, final_configurations: np.ndarray, stable: np.ndarray, start: np.ndarray | None = None
    ) -> None:
        """Count the episodes that just ended by the class of their final (stable) configuration, and by
        their start type (``start``, aligned; None: all coplanar)."""
        rows = final_configurations[stable]
        if rows.shape[0]:
            ids = classify_codes(pack_configurations(rows, check=False), self.n_blocks).astype(np.int64)
            ids = np.where(ids < 0, len(CLASS_NAMES), ids)
            self.ended += np.bincount(ids, minlength=self.ended.size)
            kinds = np.zeros(rows.shape[0], dtype=np.int64) if start is None else start[stable]
            np.add.at(self.ended_by_start, (kinds, ids), 1)

    # --------------------------------------------------------------------------------------- metrics
    def metrics(self) -> dict[str, float]:
        """The social and discovery columns of docs/metrics.md (``known_goals`` comes with the evaluation)."""
        partner = self.partner.counters()
        out: dict[str, float] = {
            "social_fraction": self.counts["social_episodes"] / max(self.counts["episodes"], 1),
            "social_episodes": self.counts["social_episodes"],
            "go_explore_episodes": self.counts["go_explore_episodes"],
            "explore_rollouts": self.counts["explore_rollouts"],
            **self.queries.metrics(),
            "frontier_proposals": partner["frontier_proposals"],
            "beyond_proposals": partner["beyond_proposals"],
            "consolidation_proposals": partner["consolidation_proposals"],
            "stepping_stones": partner["stepping_stones"],
            "internalized_goals": self.memory.n_internalized,
            **self.partner.human_metrics(),
        }
        keys = self.memory.keys
        reached = np.asarray(self.memory.reached, dtype=bool)
        codes = np.asarray(keys, dtype=np.int64)[reached] if len(keys) else np.zeros(0, dtype=np.int64)
        ids = classify_codes(codes, self.n_blocks).astype(np.int64)
        discovered = np.bincount(ids[ids >= 0], minlength=len(CLASS_NAMES))
        for name in self.classes:
            index = CLASS_NAMES.index(name)
            out[f"discovered/{name}"] = int(discovered[index])
            out[f"ended/{name}"] = int(self.ended[index])
            out[f"proposed/{name}"] = sum(
                partner[f"{kind}_{name}"] for kind in ("frontier", "beyond", "consolidation")
            )
        out[f"ended/{OTHER_CLASS}"] = int(self.ended[-1])
        for kind in self.start_types:
            for name in (*self.classes, OTHER_CLASS):
                index = CLASS_NAMES.index(name) if name != OTHER_CLASS else len(CLASS_NAMES)
                out[f"ended/{START_NAMES[kind]}/{name}"] = int(self.ended_by_start[kind, index])
        return out

    # ----------------------------------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        return {
            "version": STATE_VERSION,
            "rng": copy.deepcopy(self.rng.bit_generator.state),
            "partner": self.partner.state_dict(),
            "queries": self.queries.state_dict(),
            "counts": dict(self.counts),
            "ended": self.ended.copy(),
            "ended_by_start": self.ended_by_start.copy(),
            **({} if self.proposals is None else {"proposals": self.proposals.state_dict()}),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"social state version {state.get('version')!r}, expected {STATE_VERSION}")
        self.rng.bit_generator.state = copy.deepcopy(state["rng"])
        self.partner.load_state_dict(state["partner"])
        self.queries.load_state_dict(state["queries"])
        self.counts = {key: int(value) for key, value in state["counts"].items()}
        self.ended = np.array(state["ended"], dtype=np.int64)
        if "ended_by_start" in state:  # older checkpoints had all starts coplanar, then three start types
            ended = np.array(state["ended_by_start"], dtype=np.int64)
            self.ended_by_start = np.zeros_like(self.ended_by_start)
            self.ended_by_start[: ended.shape[0]] = ended
        if self.proposals is not None and "proposals" in state:  # older checkpoints log afresh
            self.proposals.load_state_dict(state["proposals"])


__all__ = [
    "BEYOND",
    "CONSOLIDATION",
    "EXPLORE",
    "FRONTIER",
    "INDIVIDUAL",
    "PHASE_NAMES",
    "STEPPING_STONE",
    "GoalSourceConfig",
    "SocialConfig",
    "SocialEpisodes",
]
