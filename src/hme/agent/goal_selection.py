"""Goal sources of the non-social baselines: the ACL curricula and Go-Explore's stepping stones (paper §4.2).

All selections are vectorised over the goals drawn and take the caller's ``numpy.random.Generator``;
they return insertion indices into the agent's :class:`~hme.agent.goal_memory.GoalMemory` (or, for the
``social`` stepping stone, the partner's node keys).

* ``acl-lp`` (paper, after Colas et al. 2019): for each goal to pick, sample ``n_candidates`` = 50 known
  goals uniformly and take the one with the highest absolute learning progress (ties uniformly). The
  authors' code instead drew uniformly among the 50 *lowest-competence* goals and computed no LP
  (docs/authors_code.md §8): a different mechanism, not reproduced here.
* ``acl-vds`` (paper, after Zhang et al. 2020): sample ``n_candidates`` = 1000 known goals uniformly,
  score each by the disagreement (std) of an ensemble of 3 Q-networks, and sample goals from the
  softmax of the scores at a temperature. (The authors sampled proportionally to the variance of
  never-updated target heads, docs/authors_code.md §8.)
* Go-Explore stepping stones (§4.2): ``uniform`` among known goals; ``novelty``: uniform among the
  ``novelty_pool`` least visited goals (1 = strictly the least visited; the authors used 50);
  ``lp``: the ``acl-lp`` choice; ``social``: the social partner's frontier goal.
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import TYPE_CHECKING, Literal, Protocol

import numpy as np

if TYPE_CHECKING:
    from hme.agent.goal_memory import GoalMemory


class FrontierSource(Protocol):
    """What Go-Explore's ``social`` stepping stone needs of a social partner (any
    :class:`hme.partners.protocol.SocialPartner` has it)."""

    def propose_frontier(self) -> Hashable | None:
        """A goal the agent already reached, to start from; None if there is none."""
        ...


GO_EXPLORE_MODES: tuple[str, ...] = ("uniform", "novelty", "lp", "social")
"""How a Go-Explore episode picks its stepping stone."""

LP_CANDIDATES = 50
"""Known goals sampled per ``acl-lp`` choice (paper §4.2)."""
VDS_CANDIDATES = 1000
"""Known goals scored per ``acl-vds`` draw (paper §4.2)."""
VDS_ENSEMBLE = 3
"""Q-networks whose disagreement ``acl-vds`` measures (paper §4.2)."""


def _check_count(value: int, name: str, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_rng(rng: object) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return rng


def uniform_candidates(n_known: int, shape: int | tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """int64 indices in 0..n_known-1, uniform with replacement, of the given shape."""
    n_known = _check_count(n_known, "n_known", 1)
    return _check_rng(rng).integers(0, n_known, size=shape, dtype=np.int64)


def argmax_random_ties(scores: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Row-wise argmax of a (B, C) array, ties broken uniformly at random; NaN never wins over a number."""
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim != 2 or scores.shape[1] == 0:
        raise ValueError(f"scores must be a (B, C) array with C >= 1, got shape {scores.shape}")
    filled = np.where(np.isnan(scores), -np.inf, scores)
    best = filled.max(axis=1, keepdims=True)
    keys = _check_rng(rng).random(scores.shape)
    result: np.ndarray = np.argmax(np.where(filled == best, keys, -1.0), axis=1)
    return result


def select_lp_goals(
    goal_lp: np.ndarray, n_goals: int, rng: np.random.Generator, n_candidates: int = LP_CANDIDATES
) -> np.ndarray:
    """``acl-lp``: for each of ``n_goals`` picks, the highest-|LP| goal among ``n_candidates`` uniform ones.

    Args:
        goal_lp: (n_known,) learning progress of every known goal (NaN where none is estimated yet,
            e.g. ``QueryProbability.goal_lp(np.arange(n_known))``; such goals lose to any estimate).
        n_goals: how many goals to pick.
        rng: draws the candidates and breaks ties.
        n_candidates: known goals sampled per pick (paper: 50).

    Returns:
        int64 (n_goals,) memory indices.
    """
    goal_lp = np.asarray(goal_lp, dtype=np.float64)
    if goal_lp.ndim != 1:
        raise ValueError(f"goal_lp must be a 1-D array over the known goals, got shape {goal_lp.shape}")
    n_goals = _check_count(n_goals, "n_goals")
    n_candidates = _check_count(n_candidates, "n_candidates", 1)
    candidates = uniform_candidates(goal_lp.size, (n_goals, n_candidates), rng)
    if n_goals == 0:
        return candidates[:, 0]
    picks = argmax_random_ties(np.abs(goal_lp[candidates]), rng)
    result: np.ndarray = candidates[np.arange(n_goals), picks]
    return result


def value_disagreement(q_values: np.ndarray) -> np.ndarray:
    """Disagreement of an ensemble: the std (ddof 0) over axis 0 of (E, ...) Q-values."""
    q_values = np.asarray(q_values, dtype=np.float64)
    if q_values.ndim < 2 or q_values.shape[0] < 2:
        raise ValueError(f"q_values must be (E, ...) with an ensemble of E >= 2, got shape {q_values.shape}")
    result: np.ndarray = q_values.std(axis=0)
    return result


def softmax_sample(scores: np.ndarray, n: int, temperature: float, rng: np.random.Generator) -> np.ndarray:
    """n int64 positions drawn with replacement from softmax(scores / temperature) over a 1-D array."""
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim != 1 or scores.size == 0 or not np.isfinite(scores).all():
        raise ValueError(f"scores must be a non-empty 1-D array of finite values, got shape {scores.shape}")
    if not temperature > 0 or not np.isfinite(temperature):
        raise ValueError(f"temperature must be a positive finite number, got {temperature!r}")
    logits = scores / temperature
    weights = np.exp(logits - logits.max())
    return _check_rng(rng).choice(scores.size, size=_check_count(n, "n"), p=weights / weights.sum())


def select_vds_goals(
    candidates: np.ndarray,
    q_values: np.ndarray,
    n_goals: int,
    rng: np.random.Generator,
    temperature: float = 1.0,
) -> np.ndarray:
    """``acl-vds``: ``n_goals`` memory indices drawn from softmax(std of the ensemble / temperature).

    Args:
        candidates: (C,) memory indices, e.g. ``uniform_candidates(len(memory), VDS_CANDIDATES, rng)``.
        q_values: (E, C) Q-value of each candidate goal under each of the E ensemble members (at the
            state the episode starts from).
        n_goals: how many goals to draw (with replacement).
        rng: draws the goals.
        temperature: softmax temperature over the disagreement scores.
    """
    candidates = np.asarray(candidates, dtype=np.int64)
    q_values = np.asarray(q_values)
    if candidates.ndim != 1 or q_values.ndim != 2 or q_values.shape[1] != candidates.size:
        raise ValueError(
            f"q_values must have shape (E, {candidates.size}) for {candidates.size} candidates, "
            f"got {q_values.shape}"
        )
    result: np.ndarray = candidates[softmax_sample(value_disagreement(q_values), n_goals, temperature, rng)]
    return result


def least_visited_draws(visits: np.ndarray, n: int, pool: int, rng: np.random.Generator) -> np.ndarray:
    """n indices, each uniform among the ``pool`` least visited goals, ties broken afresh for every draw.

    Adding a uniform [0, 1) key to integer visit counts orders goals by visits and randomly within equal
    counts, so each draw is one argpartition (the same ranking as ``GoalMemory.least_visited(pool, rng)``).
    """
    visits = np.asarray(visits, dtype=np.float64)
    if visits.ndim != 1 or visits.size == 0:
        raise ValueError(f"visits must be a non-empty 1-D array, got shape {visits.shape}")
    pool = min(_check_count(pool, "pool", 1), visits.size)
    noisy = visits[None, :] + rng.random((_check_count(n, "n"), visits.size))
    ranked = np.argpartition(noisy, pool - 1, axis=1)[:, :pool]
    result: np.ndarray = ranked[np.arange(ranked.shape[0]), rng.integers(0, pool, size=ranked.shape[0])]
    return result


def select_stepping_stones(
    mode: Literal["uniform", "novelty", "lp", "social"],
    memory: GoalMemory,
    n: int,
    rng: np.random.Generator,
    *,
    goal_lp: np.ndarray | None = None,
    partner: FrontierSource | None = None,
    novelty_pool: int = 1,
    lp_candidates: int = LP_CANDIDATES,
) -> list[Hashable | None]:
    """Go-Explore: the keys of ``n`` stepping stones to reach before exploring at random.

    ``uniform``, ``novelty`` and ``lp`` choose among the known goals of ``memory`` (``lp`` needs
    ``goal_lp``, one value per known goal); ``social`` asks ``partner.propose_frontier()`` n times (its
    own RNG), giving configuration codes for Fetch (``Configuration.code``) or the partner's node keys,
    and None where the partner has no frontier goal. An empty memory gives n None (except ``social``).
    """
    if mode not in GO_EXPLORE_MODES:
        raise ValueError(f"stepping-stone mode must be one of {GO_EXPLORE_MODES}, got {mode!r}")
    n = _check_count(n, "n")
    _check_rng(rng)
    if mode == "social":
        if partner is None:
            raise ValueError("the 'social' stepping stone needs the social partner")
        return [_node_key(partner.propose_frontier()) for _ in range(n)]
    if len(memory) == 0:
        return [None] * n
    if mode == "uniform":
        indices = uniform_candidates(len(memory), n, rng)
    elif mode == "novelty":
        indices = least_visited_draws(memory.visits, n, _check_count(novelty_pool, "novelty_pool", 1), rng)
    else:
        if goal_lp is None or np.shape(goal_lp) != (len(memory),):
            raise ValueError(
                f"the 'lp' stepping stone needs goal_lp of shape ({len(memory)},), "
                f"got {None if goal_lp is None else np.shape(goal_lp)}"
            )
        indices = select_lp_goals(goal_lp, n, rng, lp_candidates)
    return list(memory.batch(indices).keys)


def _node_key(node: object) -> Hashable | None:
    """A partner node as a goal-memory key: a Configuration's integer code, other keys unchanged."""
    code = getattr(node, "code", None)
    return int(code) if isinstance(code, int | np.integer) else node


__all__ = [
    "GO_EXPLORE_MODES",
    "LP_CANDIDATES",
    "VDS_CANDIDATES",
    "VDS_ENSEMBLE",
    "argmax_random_ties",
    "least_visited_draws",
    "select_lp_goals",
    "select_stepping_stones",
    "select_vds_goals",
    "softmax_sample",
    "uniform_candidates",
    "value_disagreement",
]
