"""Reached stably: the achieved goal stayed the same over the last steps of a rollout.

A configuration counts as reached (it becomes a known goal, a graph node) only if the rollout ended in it
and it did not change over the rollout's last ``window`` achieved goals. This filters transient
configurations, such as a block passing through "above" while it falls.

Sources:

* authors' ``GoalSampler`` (docs/authors_code.md §1.7): ``ag[-1]`` equals each of the last 10 ``ag`` entries,
  i.e. ``ag[-10:]`` all identical. That is :data:`STABILITY_WINDOW` and the default here.
* The authors' ``AgentGraph`` (the social partner's model of the agent) and GANGSTR's graph test ``ag[1] ==
  ag[0], ..., ag[9] == ag[8]``: the **first** 10 entries, because of a negative-index slip
  (docs/authors_code.md §1.7, §10.2). That is a bug: it records almost every episode end as known, mid-air
  configurations included. hme uses the last entries everywhere.
* Mazes (docs/mazes.md §2.2): a mini-episode is stable if its last two achieved cells are equal: ``window=2``.
"""

from __future__ import annotations

import numpy as np

STABILITY_WINDOW = 10
"""Number of final achieved goals that must be identical (authors' GoalSampler)."""

MAZE_STABILITY_WINDOW = 2
"""Mazes: the last two achieved cells must be equal (docs/mazes.md §2.2)."""


def reached_stably(achieved: np.ndarray, window: int = STABILITY_WINDOW) -> np.ndarray:
    """Which rollouts ended stably: their last ``window`` achieved goals are all equal.

    Args:
        achieved: achieved goals of a batch of rollouts, shape ``(B, T+1, D)`` (configurations, int8 or float;
            compared exactly), or per-step hashable keys already packed into integers, shape ``(B, T+1)``.
        window: number of final entries that must be identical (10 for Fetch, 2 for mazes). It counts
            entries, so ``window=10`` spans the last 9 steps' transitions, as in the authors' GoalSampler.

    Returns:
        Boolean array of shape ``(B,)``.

    Raises:
        ValueError: ``achieved`` is not 2-D or 3-D, or the rollouts are shorter than ``window`` entries.
    """
    achieved = np.asarray(achieved)
    if achieved.ndim not in (2, 3):
        raise ValueError(
            f"achieved must have shape (B, T+1) or (B, T+1, D), got an array of shape {achieved.shape}"
        )
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 1:
        raise ValueError(f"window must be a positive integer, got {window!r}")
    if achieved.shape[1] < window:
        raise ValueError(
            f"rollouts have {achieved.shape[1]} achieved entries, fewer than the stability window {window}"
        )
    tail = achieved[:, -window:]
    same = tail == tail[:, -1:]
    result: np.ndarray = same.reshape(same.shape[0], -1).all(axis=1)
    return result
