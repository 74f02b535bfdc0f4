"""Maze presets ``maze-<name>-p<percent>`` (paper A.1, Figures 7-9): one maze, one query probability.

``<name>`` is one of corridor, four-rooms, bottleneck, hard, intermediate; ``<percent>`` one of 0, 1, 10,
100 (the paper's SP 0 %, 1 %, 10 %, 100 %). Scales:

* ``paper``: HMEpp's epoch (8 chains x 50 mini-episodes x 10 cycles = 4 000 mini-episodes of 20 steps,
  30 updates of batch 256 per cycle), run for the epochs of :data:`PAPER_EPOCHS` (coverage and SR
  saturate by then, docs/mazes.md §5.2; the authors ran 200 epochs).
* ``tiny``: the same protocol with fewer and shorter cycles and a smaller network, for tests and demos
  of the plumbing (4 chains x 10 mini-episodes x 3 cycles per epoch).
"""

from __future__ import annotations

from typing import Any

from hme.config.presets import register_preset_family
from hme.config.run import ConfigError
from hme.envs.maze_layouts import MAZE_NAMES

PERCENTS: tuple[int, ...] = (0, 1, 10, 100)
"""Query probabilities of the paper, in percent."""

PAPER_EPOCHS: dict[str, int] = {
    "corridor": 12,
    "four-rooms": 12,
    "bottleneck": 15,
    "intermediate": 15,
    "hard": 25,
}
"""Epochs of 4 000 mini-episodes per maze at the paper scale."""

TINY: dict[str, Any] = {
    "chains": 4,
    "rollouts_per_cycle": 10,
    "cycles_per_epoch": 3,
    "updates_per_cycle": 5,
    "network": {"kind": "flat", "hidden": 64, "flat_layers": 2, "use_achieved": False},
    "sac": {"batch_size": 64},
    "replay": {"capacity_transitions": 20_000},
}


def maze_preset(scale: str, *, maze: str, percent: str) -> dict[str, Any]:
    """The run config values of ``maze-<maze>-p<percent>`` at ``scale``."""
    if maze not in MAZE_NAMES:
        raise ConfigError(
            f"unknown maze {maze!r} in the preset name; expected one of {', '.join(MAZE_NAMES)}"
        )
    if not percent.isdigit() or int(percent) not in PERCENTS or str(int(percent)) != percent:
        raise ConfigError(
            f"unknown query percentage p{percent} in the preset name; expected one of "
            f"{', '.join(f'p{p}' for p in PERCENTS)}"
        )
    if scale == "small":
        raise ConfigError(
            "maze presets have no 'small' scale (it is the 3-block Fetch scale); use --scale tiny or paper"
        )
    trainer: dict[str, Any] = {"maze": maze, "query_probability": int(percent) / 100}
    if scale == "tiny":
        return {"epochs": 3, "checkpoint_every": 0, "trainer": {**trainer, **TINY}}
    return {"epochs": PAPER_EPOCHS[maze], "checkpoint_every": 5, "trainer": trainer}


register_preset_family(
    r"maze-(?P<maze>[a-z]+(?:-[a-z]+)*)-p(?P<percent>\d+)",
    "maze",
    maze_preset,
    "Point maze <maze> (corridor, four-rooms, bottleneck, hard, intermediate), query probability "
    "<percent> % (0, 1, 10, 100).",
    example="maze-four-rooms-p10",
)
