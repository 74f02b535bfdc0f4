"""Hindsight experience replay: transition batches sampled from a :class:`RolloutReplay`, goals relabelled.

Two samplers share one interface, ``sample(replay, batch_size, rng) -> TransitionBatch``:

* :class:`FutureRelabeler` for vector goals (maze positions): with probability p = 1 - 1/(1+k) the goal is
  replaced by the achieved goal at a later time of the same rollout ('future': uniform in [t+1, T];
  'final': T). The reward comes from a caller-supplied function, e.g. :class:`DistanceReward`.
* :class:`MultiCriteriaRelabeler` for configuration goals (Lanier et al. 2019; docs/authors_code.md §5.4):
  each object is selected independently with probability p, and the predicates that concern a selected
  object take their value from the achieved configuration at **one** later time per sample; a pair
  predicate is relabelled when either of its objects is. (The authors drew an independent time per object
  and let the last object overwrite the shared pair predicates, which mixes states of different times: a
  bug we fix.)

Transitions: ``obs = o_t``, ``achieved = ag_t``, ``action = a_t``, ``next_obs = o_{t+1}``,
``next_achieved = ag_{t+1}`` and the reward is computed from ``(ag_{t+1}, goal)`` with t uniform in [0, T).
Every random draw comes from the caller's ``numpy.random.Generator``, in a fixed order.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple, Protocol

import numpy as np

from hme.rl.config import ConfigurationReward, HERStrategy, parse_choice, relabel_probability
from hme.rl.replay import RolloutReplay
from hme.semantics.layout import incremental_reward, layout

if TYPE_CHECKING:
    from hme.rl.stratified import StratifiedRollouts

RewardFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``reward(next_achieved, goal) -> float32 (B,)``, vectorised over the batch."""


class TransitionBatch(NamedTuple):
    """A batch of B relabelled transitions; all arrays float32 with leading dimension B."""

    obs: np.ndarray
    """(B, obs_dim) observation o_t."""
    achieved: np.ndarray
    """(B, goal_dim) achieved goal ag_t."""
    goal: np.ndarray
    """(B, goal_dim) goal after relabelling."""
    action: np.ndarray
    """(B, action_dim) action a_t."""
    reward: np.ndarray
    """(B,) reward of (ag_{t+1}, goal)."""
    next_obs: np.ndarray
    """(B, obs_dim) o_{t+1}."""
    next_achieved: np.ndarray
    """(B, goal_dim) ag_{t+1}."""
    original_goal: np.ndarray
    """(B, goal_dim) the rollout's goal before relabelling (for the competence estimator)."""
    final_achieved: np.ndarray
    """(B, goal_dim) the rollout's last achieved goal ag_T (for the competence estimator)."""


def goal_statistics(batch: TransitionBatch) -> dict[str, float]:
    """What a sampled batch can teach: ``her/trivial_share``, the share of transitions whose goal is
    satisfied before and after the step (nothing to learn but "stay"), and ``her/positives_per_batch``,
    the transitions that reach their goal at this step (satisfied after, not before)."""
    before = (batch.achieved == batch.goal).all(axis=1)
    after = (batch.next_achieved == batch.goal).all(axis=1)
    return {
        "her/trivial_share": float((before & after).mean()),
        "her/positives_per_batch": float((after & ~before).sum()),
    }


class HindsightSampler(Protocol):
    """What a trainer needs from a sampler."""

    def sample(self, replay: RolloutReplay, batch_size: int, rng: np.random.Generator) -> TransitionBatch: ...


@dataclass(frozen=True)
class DistanceReward:
    """``success`` if the distance to the goal is <= threshold, else ``failure`` (mazes.md §1.4: 0.9, 1/0)."""

    threshold: float = 0.9
    success: float = 1.0
    failure: float = 0.0

    def __call__(self, next_achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        distance = np.linalg.norm(np.asarray(next_achieved) - np.asarray(goal), axis=-1)
        return np.where(distance <= self.threshold, self.success, self.failure).astype(np.float32)


def configuration_reward(kind: ConfigurationReward | str) -> RewardFn:
    """The reward of configuration goals: incremental (blocks fully matched, 0..N) or sparse (exact match)."""
    kind = parse_choice(ConfigurationReward, kind, "reward")
    if kind is ConfigurationReward.INCREMENTAL:
        return incremental_reward
    return _sparse_configuration_reward


def configuration_max_reward(n_blocks: int, kind: ConfigurationReward | str) -> float:
    """The highest reward of one transition: N blocks matched (incremental) or 1 (sparse)."""
    kind = parse_choice(ConfigurationReward, kind, "reward")
    return float(n_blocks if kind is ConfigurationReward.INCREMENTAL else 1)


def _sparse_configuration_reward(next_achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
    result: np.ndarray = (np.asarray(next_achieved) == np.asarray(goal)).all(axis=-1).astype(np.float32)
    return result


class _Draw(NamedTuple):
    rollout: np.ndarray  # (B,) slot
    t: np.ndarray  # (B,) time in [0, T)
    future_t: np.ndarray  # (B,) relabel time in [t+1, T]
    relabel_u: np.ndarray  # (B, n_units) uniforms deciding relabelling


def _draw(
    replay: RolloutReplay,
    batch_size: int,
    strategy: HERStrategy,
    n_units: int,
    rng: np.random.Generator,
    rollouts: StratifiedRollouts | None = None,
) -> _Draw:
    if replay.size == 0:
        raise ValueError("cannot sample from an empty replay buffer; store rollouts first")
    if isinstance(batch_size, bool) or not isinstance(batch_size, int | np.integer) or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    T = replay.horizon
    if rollouts is None:
        rollout = rng.integers(0, replay.size, size=batch_size)
    else:
        rollout = rollouts.draw(batch_size, rng)
    t = rng.integers(0, T, size=batch_size)
    offset_u = rng.random(batch_size)
    relabel_u = rng.random((batch_size, n_units))
    if strategy is HERStrategy.FUTURE:
        future_t = t + 1 + np.floor(offset_u * (T - t)).astype(np.int64)
        np.minimum(future_t, T, out=future_t)
    else:
        future_t = np.full(batch_size, T, dtype=np.int64)
    return _Draw(rollout, t, future_t, relabel_u)


def _gather(replay: RolloutReplay, draw: _Draw, goal: np.ndarray, reward: np.ndarray) -> TransitionBatch:
    arrays = replay.arrays()
    r, t = draw.rollout, draw.t
    return TransitionBatch(
        obs=arrays.obs[r, t],
        achieved=arrays.achieved[r, t].astype(np.float32),
        goal=goal.astype(np.float32, copy=False),
        action=arrays.action[r, t],
        reward=reward.astype(np.float32, copy=False),
        next_obs=arrays.obs[r, t + 1],
        next_achieved=arrays.achieved[r, t + 1].astype(np.float32),
        original_goal=arrays.goal[r].astype(np.float32),
        final_achieved=arrays.achieved[r, replay.horizon].astype(np.float32),
    )


class FutureRelabeler:
    """HER for vector goals: relabel the whole goal with probability 1 - 1/(1+k).

    Args:
        reward_fn: ``reward(next_achieved, goal)``; e.g. ``DistanceReward(0.9)`` for mazes.
        strategy: 'future' (a uniform later time in [t+1, T]) or 'final' (T).
        k: relabel ratio (k = 0 never relabels).
    """

    def __init__(
        self, reward_fn: RewardFn, strategy: HERStrategy | str = HERStrategy.FUTURE, k: float = 4.0
    ) -> None:
        if not callable(reward_fn):
            raise TypeError(f"reward_fn must be callable, got {type(reward_fn).__name__}")
        self.reward_fn = reward_fn
        self.strategy = parse_choice(HERStrategy, strategy, "strategy")
        self.relabel_probability = relabel_probability(k)

    def sample(self, replay: RolloutReplay, batch_size: int, rng: np.random.Generator) -> TransitionBatch:
        """B transitions drawn uniformly over stored transitions, goals relabelled."""
        draw = _draw(replay, batch_size, self.strategy, 1, rng)
        arrays = replay.arrays()
        relabel = draw.relabel_u[:, 0] < self.relabel_probability
        goal = arrays.goal[draw.rollout].astype(np.float32)
        future = arrays.achieved[draw.rollout, draw.future_t].astype(np.float32)
        goal = np.where(relabel[:, None], future, goal)
        next_achieved = arrays.achieved[draw.rollout, draw.t + 1]
        reward = np.asarray(self.reward_fn(next_achieved.astype(np.float32), goal), dtype=np.float32)
        if reward.shape != (batch_size,):
            raise ValueError(f"reward_fn must return shape ({batch_size},), got {reward.shape}")
        return _gather(replay, draw, goal, reward)


class MultiCriteriaRelabeler:
    """Multi-criteria HER for configuration goals of ``n_blocks`` blocks (one future time per sample).

    Args:
        n_blocks: number of blocks N (fixes the configuration layout).
        strategy: 'future' or 'final'.
        k: per-object relabel ratio: each object is selected with probability 1 - 1/(1+k).
        reward: 'incremental' (0..N blocks matched) or 'sparse' (1 on an exact match).
    """

    def __init__(
        self,
        n_blocks: int,
        strategy: HERStrategy | str = HERStrategy.FINAL,
        k: float = 4.0,
        reward: ConfigurationReward | str = ConfigurationReward.INCREMENTAL,
    ) -> None:
        self.layout = layout(n_blocks)
        self.strategy = parse_choice(HERStrategy, strategy, "strategy")
        self.relabel_probability = relabel_probability(k)
        self.reward_kind = parse_choice(ConfigurationReward, reward, "reward")
        self.reward_fn = configuration_reward(self.reward_kind)
        self.rollouts: StratifiedRollouts | None = None
        """Set to draw rollouts by outcome stratum (:mod:`hme.rl.stratified`); None: uniformly."""

    @property
    def max_reward(self) -> float:
        """The highest reward of one transition: N blocks matched (incremental) or 1 (sparse)."""
        return configuration_max_reward(self.layout.n_blocks, self.reward_kind)

    def predicate_mask(self, selected_objects: np.ndarray) -> np.ndarray:
        """(B, D) predicates to relabel for (B, N) boolean selected objects: those concerning any of them."""
        selected = np.asarray(selected_objects, dtype=bool)
        result: np.ndarray = (selected[:, :, None] & self.layout.object_masks[None]).any(axis=1)
        return result

    def sample(self, replay: RolloutReplay, batch_size: int, rng: np.random.Generator) -> TransitionBatch:
        """B transitions drawn uniformly over stored transitions (or their rollouts by outcome stratum, when
        :attr:`rollouts` is set), goals relabelled per object."""
        if replay.goal_dim != self.layout.dim or replay.achieved_dim != self.layout.dim:
            raise ValueError(
                f"replay holds goals of width {replay.goal_dim}; "
                f"{self.layout.n_blocks} blocks need {self.layout.dim}"
            )
        draw = _draw(replay, batch_size, self.strategy, self.layout.n_blocks, rng, self.rollouts)
        arrays = replay.arrays()
        relabel = self.predicate_mask(draw.relabel_u < self.relabel_probability)
        original = arrays.goal[draw.rollout]
        future = arrays.achieved[draw.rollout, draw.future_t]
        goal = np.where(relabel, future, original)
        reward = self.reward_fn(arrays.achieved[draw.rollout, draw.t + 1], goal)
        return _gather(replay, draw, goal, np.asarray(reward, dtype=np.float32))
