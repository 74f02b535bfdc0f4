"""Fetch presets of the individual agent: ``individual`` (the paper) and ``individual-authors-code``.

Each preset is a function of the scale. ``paper``: 5 blocks, the paper's networks and budget; ``tiny``:
2 blocks, small networks, a few minutes on 2 cores (tests, demos, quick comparisons). Every difference
between the paper and the authors' code is one named field of the trainer section, listed in
:data:`AUTHORS_CODE_DEVIATIONS` (and in docs/gangstr.md).
"""

from __future__ import annotations

import math
from typing import Any

from hme.experiments.config import Scale
from hme.experiments.presets import register_preset

PAPER_EPISODES = 250_000
"""The paper's budget (§5)."""

#: Trainer fields whose value differs between ``individual`` and ``individual-authors-code`` (paper scale):
#: field -> (paper, authors' code, source).
AUTHORS_CODE_DEVIATIONS: dict[str, tuple[Any, Any, str]] = {
    "worlds": (24, 20, "24 MPI workers (A.6) vs 20 CPUs (README, plots)"),
    "rollout_length": (40, 200, "Table 4 vs max_timesteps (notes §4.1)"),
    "rollouts_per_world": (10, 2, "Table 4 vs 2 goals per worker and cycle (notes §6)"),
    "planner": ("graph", "direct", "GANGSTR path planner (Alg. 1) vs goals pursued directly (notes §3.1)"),
    "reset_between_episodes": ("always", "if_fallen", "reset per goal vs reset only if a block fell (§4.1)"),
    "warmup_episodes": (10_000, 0, "random-action warm-up vs free-play epochs with the policy (App. A)"),
    "eval_protocol": ("planner", "direct", "planner evaluation vs 200 direct steps with early stop (§7)"),
    "network.kind": ("gnn", "relation", "MPGNN of A.4 vs the relation network (notes §5.2)"),
    "sac.gamma": (0.99, 0.98, "Table 4 vs code (notes §5.1)"),
    "sac.target_update_interval": (1, 2, "every update vs freq_target_update = 2 (notes §5.1)"),
    "sac.batch_size": (24 * 256, 20 * 256, "summed gradients of W workers x 256 (notes §10.10)"),
    "her.strategy": ("final", "future", "Table 4 vs code (notes §5.4)"),
    "her.k": (4.0, 1.0, "Table 4 vs replay_k = 1 (notes §5.4)"),
}

_TINY = {
    "n_blocks": 2,
    "worlds": 4,
    "cycles_per_epoch": 5,
    "updates_per_cycle": 20,
    "network": {"hidden": 64},
    "sac": {"batch_size": 256},
    "replay": {"capacity_transitions": 200_000},
}


def _paper_trainer() -> dict[str, Any]:
    return {"n_blocks": 5, "worlds": 24, "sac": {"batch_size": 24 * 256}}


def _authors_trainer() -> dict[str, Any]:
    trainer: dict[str, Any] = {}
    for field, (_, value, _) in AUTHORS_CODE_DEVIATIONS.items():
        section, _, key = field.partition(".")
        if key:
            trainer.setdefault(section, {})[key] = value
        else:
            trainer[section] = value
    return trainer


def _merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        out[key] = (
            _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
        )
    return out


def individual(scale: Scale) -> dict[str, Any]:
    """The paper's individual GANGSTR agent (Table 4, Algorithm 1)."""
    if scale == "tiny":
        return {"epochs": 10, "checkpoint_every": 5, "trainer": {**_TINY, "warmup_episodes": 40}}
    trainer = _paper_trainer()
    epochs = math.ceil(
        PAPER_EPISODES / (24 * 10 * 50)
    )  # 21 epochs of 12 000 rollouts: 250 000 episodes' worth
    return {"epochs": epochs, "checkpoint_every": 5, "trainer": trainer}


def individual_authors_code(scale: Scale) -> dict[str, Any]:
    """The individual agent as the authors' released code runs it (bugs fixed)."""
    trainer = _authors_trainer()
    if scale == "tiny":
        return {"epochs": 10, "checkpoint_every": 5, "trainer": _merge(trainer, _TINY)}
    # 2 000 episodes per epoch at W = 20 (notes §6): 125 epochs make the paper's 250 000 episodes.
    return {"epochs": PAPER_EPISODES // (20 * 2 * 50), "checkpoint_every": 5, "trainer": trainer}


register_preset(
    "individual", "fetch", individual, "The paper's individual GANGSTR agent on Fetch Manipulate."
)
register_preset(
    "individual-authors-code",
    "fetch",
    individual_authors_code,
    "The individual agent as in the authors' released code (relation network, direct goals, 200 steps).",
)
