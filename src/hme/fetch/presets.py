"""Fetch presets: the individual agent (``individual``, ``individual-paper-text``,
``individual-authors-code``) and HME's conditions.

HME (paper §4.2-4.3, Table 2): ``hme-20`` .. ``hme-200`` (active queries with that beta), ``social``
(beta = 0, oracle goal space), ``hme-50-no-internalization``, ``hme-50-beyond-only``, the family
``hme-fixed-<percent>`` (constant query probability) and ``hme-50-authors-code``; the non-social baselines
``acl-lp``, ``acl-vds`` and ``go-explore-{uniform,novelty,lp,social}`` (§4.2).

Each preset is a function of the scale. ``paper``: 5 blocks, the paper's networks and budget; ``small``:
3 blocks, the scale of the 2-core machine's longer studies (an hour or two per run); ``tiny``: 2 blocks,
small networks, a few minutes on 2 cores (tests, demos, quick comparisons). A scale sets sizes and budgets
only (blocks, worlds, network width, batch, updates per cycle, epochs, warm-up, replay size); every change
of the algorithm is a trainer field whose default is the same at every scale. Every difference
between the paper and the authors' code is one named field of the trainer section, listed in
:data:`AUTHORS_CODE_DEVIATIONS` (and in docs/gangstr.md); so is every departure from the paper's text that
learning needs (:data:`LEARNING_DEPARTURES`), on in ``individual`` and every preset built on it.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any

from hme.config.presets import register_preset, register_preset_family
from hme.config.run import Scale, deep_merge

PAPER_EPISODES = 250_000
"""The paper's budget (§5)."""

#: Trainer fields whose value differs between ``individual`` and ``individual-authors-code`` (paper scale):
#: field -> (paper, authors' code, source).
AUTHORS_CODE_DEVIATIONS: dict[str, tuple[Any, Any, str]] = {
    "worlds": (24, 20, "24 MPI workers (A.6) vs 20 CPUs (README, plots)"),
    "rollout_length": (40, 200, "Table 4 vs max_timesteps (docs/authors_code.md §4.1)"),
    "rollouts_per_world": (10, 2, "Table 4 vs 2 goals per worker and cycle (docs/authors_code.md §6)"),
    "planner": ("graph", "direct", "GANGSTR planner (Alg. 1) vs direct pursuit (docs/authors_code.md §3.1)"),
    "reset_between_episodes": ("always", "if_fallen", "per goal or if one fell (docs/authors_code.md §4.1)"),
    "warmup_episodes": (10_000, 0, "random-action warm-up vs free-play epochs with the policy (App. A)"),
    "eval_protocol": ("planner", "direct", "planner vs 200 direct steps (docs/authors_code.md §7)"),
    "network.kind": ("gnn", "relation", "MPGNN of A.4 vs the relation network (docs/authors_code.md §5.2)"),
    "sac.gamma": (0.99, 0.98, "Table 4 vs code (docs/authors_code.md §5.1)"),
    "sac.target_update_interval": (1, 2, "every update vs every 2 (docs/authors_code.md §5.1)"),
    "sac.batch_size": (24 * 256, 20 * 256, "summed gradients of W x 256 (docs/authors_code.md §10.10)"),
    "her.strategy": ("final", "future", "Table 4 vs code (docs/authors_code.md §5.4)"),
    "her.k": (4.0, 1.0, "Table 4 vs replay_k = 1 (docs/authors_code.md §5.4)"),
}

#: Departures from the paper's text that learning needs: field -> (paper, every Fetch preset's value, why).
#: They are the defaults of every scale of ``individual`` and of every preset built on it; the
#: ``-authors-code`` presets keep the authors' code instead, and ``individual-paper-text`` the paper's values.
LEARNING_DEPARTURES: dict[str, tuple[Any, Any, str]] = {
    "skip_satisfied_goals": (
        False,
        True,
        "draw goals among the known ones other than the start (43 % of rollouts pursued their own start); "
        "a social episode that starts at its frontier goal pursues the beyond goal at once",
    ),
    "sac.gamma": (0.99, 0.98, "as the authors' code"),
}


def _fields(values: dict[str, Any]) -> dict[str, Any]:
    """``{"a.b": v}`` as the nested trainer section ``{"a": {"b": v}}``."""
    trainer: dict[str, Any] = {}
    for field, value in values.items():
        section, _, key = field.partition(".")
        if key:
            trainer.setdefault(section, {})[key] = value
        else:
            trainer[section] = value
    return trainer


# Both scales sample 76.8 transitions per collected env step (4x the paper's 19.2): the ratio at which the
# 2-block agent learns C1 in 3 of 3 seeds, where 19.2 stays flat (benchmarks/results/fetch_learning/).
_TINY = {
    "n_blocks": 2,
    "worlds": 4,
    "cycles_per_epoch": 5,
    "updates_per_cycle": 120,
    "network": {"hidden": 64},
    "sac": {"batch_size": 1024},
    "replay": {"capacity_transitions": 200_000},
}


_SMALL = {
    "n_blocks": 3,
    "worlds": 8,
    "cycles_per_epoch": 5,
    "updates_per_cycle": 240,
    "network": {"hidden": 128},
    "sac": {"batch_size": 1024},
    "replay": {"capacity_transitions": 500_000},
}

_SCALE_SIZES: dict[str, dict[str, Any]] = {"tiny": _TINY, "small": _SMALL}
"""Trainer sizes of the scales below the paper's."""

SMALL_SCALE_EPOCHS = 10
"""Default budget of the tiny and small scales (recorded studies set ``--epochs``)."""

WARMUP_EPISODES_BELOW_PAPER = 40
"""Random-action warm-up episodes of the tiny and small scales (paper: 10 000)."""


def _paper_trainer() -> dict[str, Any]:
    return {"n_blocks": 5, "worlds": 24, "sac": {"batch_size": 24 * 256}}


def _authors_trainer() -> dict[str, Any]:
    return _fields({field: value for field, (_, value, _) in AUTHORS_CODE_DEVIATIONS.items()})


def individual_paper_text(scale: Scale) -> dict[str, Any]:
    """The individual GANGSTR agent exactly as the paper's text gives it (Table 4, Algorithm 1)."""
    if scale in _SCALE_SIZES:
        trainer = {**_SCALE_SIZES[scale], "warmup_episodes": WARMUP_EPISODES_BELOW_PAPER}
        return {"epochs": SMALL_SCALE_EPOCHS, "checkpoint_every": 5, "trainer": trainer}
    trainer = _paper_trainer()
    epochs = math.ceil(
        PAPER_EPISODES / (24 * 10 * 50)
    )  # 21 epochs of 12 000 rollouts: 250 000 episodes' worth
    return {"epochs": epochs, "checkpoint_every": 5, "trainer": trainer}


def individual(scale: Scale) -> dict[str, Any]:
    """The individual GANGSTR agent with the departures learning needs (:data:`LEARNING_DEPARTURES`)."""
    base = individual_paper_text(scale)
    departures = _fields({field: value for field, (_, value, _) in LEARNING_DEPARTURES.items()})
    return {**base, "trainer": deep_merge(base["trainer"], departures)}


def individual_authors_code(scale: Scale) -> dict[str, Any]:
    """The individual agent as the authors' released code runs it (bugs fixed)."""
    trainer = _authors_trainer()
    if scale in _SCALE_SIZES:
        sizes = deep_merge(trainer, _SCALE_SIZES[scale])
        return {"epochs": SMALL_SCALE_EPOCHS, "checkpoint_every": 5, "trainer": sizes}
    # 2 000 episodes per epoch at W = 20 (docs/authors_code.md §6): 125 epochs make 250 000 episodes.
    return {"epochs": PAPER_EPISODES // (20 * 2 * 50), "checkpoint_every": 5, "trainer": trainer}


register_preset(
    "individual",
    "fetch",
    individual,
    "The individual GANGSTR agent on Fetch Manipulate (with the departures learning needs, docs/gangstr.md).",
)
register_preset(
    "individual-paper-text",
    "fetch",
    individual_paper_text,
    "The individual GANGSTR agent with the paper's values where the default departs from them.",
)
register_preset(
    "individual-authors-code",
    "fetch",
    individual_authors_code,
    "The individual agent as in the authors' released code (relation network, direct goals, 200 steps).",
)


HME_BETAS = (20, 50, 100, 200)
"""The paper's social sensitivities (Table 2)."""

TINY_WINDOW_EPISODES = 100
"""N_e at the tiny scale: a tiny epoch is about 100 episodes (4 worlds x 10 rollouts x 5 cycles / ~2)."""

SMALL_WINDOW_EPISODES = 200
"""N_e at the small scale, by the same rule (N_e = the episodes of one epoch): 8 worlds x 10 rollouts x 5
cycles / ~2 rollouts per episode."""

PAPER_WINDOW_EPISODES = 6000
"""N_e of the paper (and of the authors' code at W = 20: 150 cycles x 2 W episodes)."""


def _with_social(base: dict[str, Any], scale: Scale, **trainer: Any) -> dict[str, Any]:
    """``base`` (an individual preset) with HME's trainer sections merged in; N_e set for the scale."""
    window = {"tiny": TINY_WINDOW_EPISODES, "small": SMALL_WINDOW_EPISODES}.get(scale, PAPER_WINDOW_EPISODES)
    update = deep_merge({"queries": {"window_episodes": window}}, trainer)
    return {**base, "trainer": deep_merge(base["trainer"], update)}


def hme(scale: Scale, beta: float = 50.0) -> dict[str, Any]:
    """HME with active queries of social sensitivity ``beta`` and the minimal goal space (paper §3.3)."""
    return _with_social(individual(scale), scale, queries={"mode": "active", "beta": beta})


def hme_integer_beta(scale: Scale, beta: str) -> dict[str, Any]:
    """``hme-<beta>`` for a beta other than the paper's: the HME preset with that social sensitivity."""
    return hme(scale, float(int(beta)))


def social(scale: Scale) -> dict[str, Any]:
    """Always asks (beta = 0), on the oracle goal space (paper A.2)."""
    return _with_social(
        individual(scale), scale, queries={"mode": "active", "beta": 0.0}, social={"goal_space": "oracle"}
    )


def hme_no_internalization(scale: Scale) -> dict[str, Any]:
    """HME-50 whose told goals are not added to the known goals."""
    return _with_social(hme(scale, 50.0), scale, social={"internalization": False})


def hme_beyond_only(scale: Scale) -> dict[str, Any]:
    """HME-50 B: from a reset, a beyond goal next to a reached stepping stone, no frontier goal first."""
    return _with_social(hme(scale, 50.0), scale, social={"beyond_only": True})


def hme_fixed(scale: Scale, percent: str) -> dict[str, Any]:
    """HME with a constant query probability of ``percent`` % (authors' ``--fixed-queries``)."""
    value = int(percent)
    if not 0 <= value <= 100:
        raise ValueError(f"hme-fixed-<percent> needs a percent in 0..100, got {percent!r}")
    return _with_social(individual(scale), scale, queries={"mode": "fixed", "fixed_probability": value / 100})


def hme_authors_code(scale: Scale) -> dict[str, Any]:
    """HME-50 as the authors' code runs it: its individual agent, the reward regressor as competence,
    frontier goals among all reached nodes, no social episode in the 6 free-play epochs
    (docs/authors_code.md §2.4, §4)."""
    after = 6 * 20 * 2 * 50 if scale == "paper" else 0
    return _with_social(
        individual_authors_code(scale),
        scale,
        queries={"mode": "active", "beta": 50.0},
        competence={"target": "reward"},
        social={"frontier": "all_reached", "after_episodes": after},
    )


GO_EXPLORE_STONES = ("uniform", "novelty", "lp", "social")
"""Go-Explore's stepping-stone choices (paper §4.2)."""


def acl_lp(scale: Scale) -> dict[str, Any]:
    """ACL-LP: individual episodes towards the highest-|LP| goal of 50 uniform known goals."""
    return _with_social(individual(scale), scale, goals={"kind": "acl-lp"})


def acl_vds(scale: Scale) -> dict[str, Any]:
    """ACL-VDS: individual episodes towards a goal drawn by softmax over the disagreement of 3 Q-networks
    on 1 000 uniform known goals."""
    return _with_social(individual(scale), scale, goals={"kind": "acl-vds"})


def go_explore(scale: Scale, stone: str) -> dict[str, Any]:
    """Go-Explore: with probability 0.8 reach a stepping stone, then one rollout of random actions."""
    return _with_social(individual(scale), scale, goals={"kind": "go-explore", "stepping_stone": stone})


def _register_hme() -> None:
    for beta in HME_BETAS:
        register_preset(
            f"hme-{beta}",
            "fetch",
            partial(hme, beta=float(beta)),
            f"HME: active queries with beta = {beta}, minimal goal space (paper Table 2).",
        )
    register_preset_family(
        r"hme-(?P<beta>\d+)",
        "fetch",
        hme_integer_beta,
        "HME with active queries at any integer beta, e.g. one chosen by `hme choose-beta`.",
        "hme-35",
    )
    register_preset("social", "fetch", social, "Always asks the partner (beta = 0), oracle goal space.")
    register_preset(
        "hme-50-no-internalization",
        "fetch",
        hme_no_internalization,
        "HME-50 without internalization of the partner's goals.",
    )
    register_preset(
        "hme-50-beyond-only",
        "fetch",
        hme_beyond_only,
        "HME-50 B: beyond goals from a reset, no frontier goal first.",
    )
    register_preset_family(
        r"hme-fixed-(?P<percent>\d+)",
        "fetch",
        hme_fixed,
        "HME with a constant query probability (percent).",
        "hme-fixed-10",
    )
    register_preset(
        "hme-50-authors-code",
        "fetch",
        hme_authors_code,
        "HME-50 as in the authors' released code (relation networks, reward regressor, direct goals).",
    )
    register_preset("acl-lp", "fetch", acl_lp, "ACL baseline: goals of highest |learning progress|.")
    register_preset(
        "acl-vds", "fetch", acl_vds, "ACL baseline: goals sampled by the value disagreement of 3 Q-networks."
    )
    for stone in GO_EXPLORE_STONES:
        register_preset(
            f"go-explore-{stone}",
            "fetch",
            partial(go_explore, stone=stone),
            f"Go-Explore: reach a stepping stone ({stone}), then explore with random actions.",
        )


_register_hme()
