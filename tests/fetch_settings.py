"""Overrides that shrink a Fetch preset to a few seconds, and the row comparison, shared by the Fetch
trainer tests."""

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

SMALL_FETCH = [
    "trainer.worlds=2",
    "trainer.rollout_length=12",
    "trainer.stability_window=5",
    "trainer.rollouts_per_world=3",
    "trainer.cycles_per_epoch=2",
    "trainer.updates_per_cycle=3",
    "trainer.warmup_episodes=4",
    "trainer.eval_goals_per_class=2",
    "trainer.eval_nontrivial_per_class=2",
    "trainer.eval_direct_steps=12",
    "trainer.max_path_nodes=3",
    "trainer.network.hidden=16",
    "trainer.sac.batch_size=32",
    "trainer.replay.capacity_transitions=2400",
]
"""Every Fetch preset accepts these (trainer, network, SAC and replay sizes)."""

SMALL_HME = [
    *SMALL_FETCH,
    "trainer.queries.window_episodes=6",
    "trainer.competence.hidden=16",
]
"""SMALL_FETCH plus the active-query settings of the HME presets."""


def comparable_rows(rows: list[dict[str, float]]) -> list[dict[str, float]]:
    """Metrics rows without the timing columns (``wall_s``, ``profile/*``), NaN replaced by a marker so
    that rows compare with ==."""
    return [
        {
            key: ("nan" if isinstance(value, float) and math.isnan(value) else value)
            for key, value in row.items()
            if key != "wall_s" and not key.startswith("profile/")
        }
        for row in rows
    ]


def run_whole_and_split(config: Callable[[int], Any], root: Path) -> tuple[Any, Path]:
    """A run of ``config(2)`` in one go and one of ``config(1)`` resumed to 2 epochs: the finished whole
    run's result and the resumed run's directory (the resume tests compare their rows)."""
    from hme.train.runner import resume_config, run

    whole = run(config(2), root / "whole", progress=False)
    split = root / "split"
    run(config(1), split, progress=False)
    run(resume_config(split, epochs=2), split, resume=True, progress=False)
    return whole, split
