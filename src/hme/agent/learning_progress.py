"""Active queries: the learning-progress tracker and the probability of asking the social partner.

Every ``window_episodes`` episodes (the paper's N_e) the tracker takes a competence snapshot of a goal
set G_LP: all known goals (the authors, default) or a uniform subset of ``subset_size`` of them (the
paper). The next snapshot re-evaluates the previous set with the current estimator, so the learning
progress of goal g is exactly ``LP_g = C_g^t - C_g^(t - N_e)`` on the same goals, however the known set
grew in between. Then

    P_query = clip(exp(-beta * agg(LP)), 0, 1)

with ``agg`` the mean absolute change over G_LP (default) or the paper's literal signed sum (eq. 1).
The mean is the default because it is the only reading under which the paper's beta in 20..200 spans
"always asks" to "never asks": a sum over thousands of goals makes exp(-beta * sum) vanish for any
beta >= 20 and any progress at all, and a signed sum exceeds 1 (hence the clip) whenever competence
drops.

Special cases: before the first LP estimate P = 0 (the authors); beta = 0 gives P = 1 from the start,
so the agent asks as soon as the trainer allows social episodes (after warm-up, with a stepping stone);
beta = inf (the individual agent) never asks; ``mode = "fixed"`` keeps P at ``fixed_probability``;
``mode = "observe"`` takes the snapshots and estimates LP as ``active`` does but keeps P at 0, so a run
measures the learning progress the query mechanism would see without ever asking (the rule that fixes
beta before a study, :func:`beta_for_share`). The tracker is numpy only: competence comes from a
callable (e.g. a bound :meth:`hme.agent.competence.CompetenceEstimator.competence`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import StrEnum
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

STATE_VERSION = 1

CompetenceFunction = Callable[[np.ndarray], np.ndarray]
"""``competence(goals (G, D)) -> (G,)`` values in [0, 1]."""


class LPAggregate(StrEnum):
    """How per-goal learning progress becomes the one number in the exponent."""

    MEAN_ABS = "mean_abs"
    """mean_g |LP_g| (the authors' code; the only reading that fits beta in 20..200)."""
    SIGNED_SUM = "signed_sum"
    """sum_g LP_g (the paper's eq. 1, literally)."""


class ActiveQueryConfig(BaseModel):
    """When the agent asks the social partner (paper §3.3, eq. 1; docs/authors_code.md §4.4). ``beta = inf``
    is allowed and written to JSON as ``Infinity``."""

    model_config = ConfigDict(extra="forbid", frozen=True, ser_json_inf_nan="constants")

    mode: Literal["active", "fixed", "observe"] = Field(
        "active",
        description="'active': P from learning progress; 'fixed': P = fixed_probability; 'observe': LP "
        "estimated as in 'active', P = 0 (measures the LP a run would see, to choose beta)",
    )
    beta: float = Field(
        50.0, ge=0.0, description="social sensitivity: 0 always asks, inf never asks (paper: 20..200)"
    )
    aggregate: LPAggregate = Field(LPAggregate.MEAN_ABS, description="'mean_abs' (default) or 'signed_sum'")
    window_episodes: int = Field(
        6000, ge=1, description="N_e: episodes between competence snapshots (paper: 6000)"
    )
    subset_size: int | None = Field(
        None, ge=1, description="|G_LP|: None = all known goals (authors); k = uniform subset (paper)"
    )
    fixed_probability: float = Field(0.1, ge=0.0, le=1.0, description="P in 'fixed' mode (authors: 0.1)")


def query_probability(lp: np.ndarray, beta: float, aggregate: LPAggregate | str) -> float:
    """``clip(exp(-beta * agg(lp)), 0, 1)``; beta = 0 gives 1 and beta = inf gives 0 for any LP."""
    if beta < 0 or math.isnan(beta):
        raise ValueError(f"beta must be >= 0 (inf allowed), got {beta}")
    if beta == 0:
        return 1.0
    if math.isinf(beta):
        return 0.0
    lp = np.asarray(lp, dtype=np.float64)
    if LPAggregate(aggregate) is LPAggregate.MEAN_ABS:
        progress = float(np.abs(lp).mean()) if lp.size else 0.0
    else:
        progress = float(lp.sum())
    return float(np.clip(np.exp(-beta * progress), 0.0, 1.0))


class QueryProbability:
    """Competence snapshots of G_LP, per-goal learning progress and the query probability.

    Goals are referred to by their insertion index in the :class:`~hme.agent.goal_memory.GoalMemory`
    (append-only, so an index keeps naming the same goal).

    Args:
        config: the active-query settings.
    """

    def __init__(self, config: ActiveQueryConfig | None = None) -> None:
        self.config = config or ActiveQueryConfig()
        self.probability = self.config.fixed_probability if self.config.mode == "fixed" else 0.0
        if self.config.mode == "active" and self.config.beta == 0:
            self.probability = 1.0
        self.snapshot_indices = np.zeros(0, dtype=np.int64)
        self.snapshot_values = np.zeros(0, dtype=np.float64)
        self.snapshot_episode = -1
        self.lp_indices = np.zeros(0, dtype=np.int64)
        self.lp_values = np.zeros(0, dtype=np.float64)
        self.n_snapshots = 0
        self.n_estimates = 0

    @property
    def needs_competence(self) -> bool:
        """Whether snapshots matter: active mode with 0 < beta < inf (the trainer may skip the estimator
        otherwise, except for the LP baselines, which read :meth:`goal_lp`)."""
        if self.config.mode == "observe":
            return True
        return self.config.mode == "active" and 0 < self.config.beta < math.inf

    def due(self, episodes: int) -> bool:
        """Whether a snapshot is due at this episode count (the first one as soon as goals are known)."""
        return self.snapshot_episode < 0 or episodes - self.snapshot_episode >= self.config.window_episodes

    def update(
        self,
        episodes: int,
        known_goals: np.ndarray,
        competence: CompetenceFunction,
        rng: np.random.Generator,
    ) -> bool:
        """Take a snapshot if one is due; returns whether one was taken (and P possibly changed).

        Args:
            episodes: episodes run so far (the clock of N_e).
            known_goals: (n, D) known goals in insertion order (``GoalMemory.goals``).
            competence: evaluates (G, D) goals, e.g. ``partial(estimator.competence,
                start_configuration=start)``.
            rng: draws the uniform subset G_LP (unused when G_LP is every known goal).
        """
        known_goals = np.asarray(known_goals)
        if known_goals.ndim != 2:
            raise ValueError(f"known_goals must be a (n, D) array, got shape {known_goals.shape}")
        n_known = known_goals.shape[0]
        if n_known == 0 or not self.due(episodes):
            return False
        if self.snapshot_indices.size and self.snapshot_indices.max() >= n_known:
            raise ValueError(
                f"the previous snapshot refers to goal {self.snapshot_indices.max()}, but only {n_known} "
                "goals are known: the goal memory must be append-only"
            )
        subset = self.config.subset_size
        if subset is None or subset >= n_known:
            chosen = np.arange(n_known, dtype=np.int64)
        else:
            chosen = np.sort(rng.choice(n_known, size=subset, replace=False)).astype(np.int64)
        previous = self.snapshot_indices
        # one batched query over the union of the old and new sets (with G_LP = all known goals the old
        # set is a prefix of the new one, so no goal is evaluated twice)
        union, inverse = np.unique(np.concatenate([previous, chosen]), return_inverse=True)
        union_values = np.asarray(competence(known_goals[union]), dtype=np.float64)
        if union_values.shape != (union.size,):
            raise ValueError(f"competence returned shape {union_values.shape}, expected ({union.size},)")
        values = union_values[inverse]
        if previous.size:
            self.lp_indices = previous.copy()
            self.lp_values = values[: previous.size] - self.snapshot_values
            self.n_estimates += 1
            if self.config.mode == "active":
                self.probability = query_probability(self.lp_values, self.config.beta, self.config.aggregate)
        self.snapshot_indices = chosen
        self.snapshot_values = values[previous.size :].copy()
        self.snapshot_episode = int(episodes)
        self.n_snapshots += 1
        return True

    def decide(self, n: int, rng: np.random.Generator, allowed: bool = True) -> np.ndarray:
        """Boolean (n,): which of the next n episodes are social (Bernoulli(P)); all False if not ``allowed``
        (warm-up, no stepping stone). The n uniforms are drawn either way, so the RNG stream does not
        depend on ``allowed``."""
        draws = rng.random(n)
        if not allowed:
            return np.zeros(n, dtype=bool)
        return draws < self.probability

    def goal_lp(self, indices: np.ndarray) -> np.ndarray:
        """Latest LP of goals by memory index (float64); NaN for goals outside the last estimate."""
        indices = np.asarray(indices, dtype=np.int64)
        out = np.full(indices.shape, np.nan)
        if self.lp_indices.size == 0:
            return out
        order = np.argsort(self.lp_indices, kind="stable")
        sorted_indices = self.lp_indices[order]
        position = np.clip(np.searchsorted(sorted_indices, indices), 0, sorted_indices.size - 1)
        hit = sorted_indices[position] == indices
        out[hit] = self.lp_values[order[position[hit]]]
        return out

    def metrics(self) -> dict[str, float]:
        """``query_proba``, ``lp/mean_abs``, ``lp/sum``, ``lp/goals`` (NaN before the first estimate); in
        ``observe`` mode also ``lp/estimates``, the estimates so far (tells a new estimate from a repeat)."""
        has = self.lp_values.size > 0
        out = {
            "query_proba": float(self.probability),
            "lp/mean_abs": float(np.abs(self.lp_values).mean()) if has else math.nan,
            "lp/sum": float(self.lp_values.sum()) if has else math.nan,
            "lp/goals": float(self.lp_values.size),
        }
        if self.config.mode == "observe":
            out["lp/estimates"] = float(self.n_estimates)
        return out

    # ---------------------------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume exactly (arrays copied)."""
        return {
            "version": STATE_VERSION,
            "config": self.config.model_dump(mode="json"),
            "probability": float(self.probability),
            "snapshot_indices": self.snapshot_indices.copy(),
            "snapshot_values": self.snapshot_values.copy(),
            "snapshot_episode": int(self.snapshot_episode),
            "lp_indices": self.lp_indices.copy(),
            "lp_values": self.lp_values.copy(),
            "n_snapshots": int(self.n_snapshots),
            "n_estimates": int(self.n_estimates),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` taken with the same config."""
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"query state version {state.get('version')!r}, expected {STATE_VERSION}")
        mine = self.config.model_dump(mode="json")
        if state["config"] != mine:
            raise ValueError(f"query state was taken with config {state['config']}, this tracker has {mine}")
        pairs = (("snapshot_indices", "snapshot_values"), ("lp_indices", "lp_values"))
        for index_name, value_name in pairs:
            if np.shape(state[index_name]) != np.shape(state[value_name]):
                raise ValueError(f"query state: {index_name} and {value_name} differ in shape")
        self.probability = float(state["probability"])
        self.snapshot_indices = np.array(state["snapshot_indices"], dtype=np.int64)
        self.snapshot_values = np.array(state["snapshot_values"], dtype=np.float64)
        self.snapshot_episode = int(state["snapshot_episode"])
        self.lp_indices = np.array(state["lp_indices"], dtype=np.int64)
        self.lp_values = np.array(state["lp_values"], dtype=np.float64)
        self.n_snapshots = int(state["n_snapshots"])
        self.n_estimates = int(state["n_estimates"])


def expected_share(progress: np.ndarray, beta: float) -> float:
    """The share of social episodes beta gives over windows of equal length whose aggregated LP estimates
    (``agg(LP)``, e.g. the ``lp/mean_abs`` column) are ``progress``: the mean of their query
    probabilities."""
    values = _estimates(progress)
    return float(np.mean(np.clip(np.exp(-beta * values), 0.0, 1.0)))


def beta_for_share(progress: np.ndarray, share: float, tol: float = 1e-9) -> float:
    """The beta whose :func:`expected_share` over the measured estimates ``progress`` is ``share``: the rule
    that fixes a study's beta from a run in ``observe`` mode (the paper: about 7 % social episodes at
    beta = 50). Raises ValueError when no beta gets there: a share outside (0, 1), no estimate, or so many
    windows without progress (P = 1 there at any beta) that every beta asks more often."""
    if not 0.0 < share < 1.0:
        raise ValueError(f"share must be in (0, 1), got {share}")
    values = _estimates(progress)
    if values.size == 0:
        raise ValueError("no learning-progress estimate to choose beta from")
    floor = float(np.mean(values <= 0.0))
    if floor >= share:
        raise ValueError(
            f"{floor:.0%} of the {values.size} LP estimates show no progress (P = 1 there at any beta), so "
            f"no beta gives a social share of {share:.0%}"
        )
    low, high = 0.0, 1.0
    while expected_share(values, high) > share:
        low, high = high, 2.0 * high
    while high - low > tol * high:
        middle = 0.5 * (low + high)
        low, high = (middle, high) if expected_share(values, middle) > share else (low, middle)
    return 0.5 * (low + high)


def _estimates(progress: np.ndarray) -> np.ndarray:
    values = np.asarray(progress, dtype=np.float64)
    if values.ndim != 1 or not np.all(np.isfinite(values)):
        raise ValueError(f"progress must be a 1-D array of finite LP estimates, got {values!r}")
    return values


__all__ = [
    "ActiveQueryConfig",
    "LPAggregate",
    "QueryProbability",
    "beta_for_share",
    "expected_share",
    "query_probability",
]
