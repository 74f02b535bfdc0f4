"""Seeds of the worlds of a vector env: one convention for every ``hme`` vector env."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def per_env_seeds(seed: int | Sequence[int] | np.ndarray | None, num_envs: int) -> list[int] | None:
    """Seeds for ``num_envs`` worlds: ``seed + k`` for world k, or one given seed per world.

    ``None`` (keep each world's generator) is passed through; anything else raises ``ValueError``.
    """
    if seed is None:
        return None
    if isinstance(seed, Sequence | np.ndarray):
        if len(seed) != num_envs:
            raise ValueError(f"seed must be an int or {num_envs} ints, got {len(seed)} seeds")
        return [int(s) for s in seed]
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"seed must be an int, a sequence of ints or None, got {seed!r}")
    return [int(seed) + k for k in range(num_envs)]
