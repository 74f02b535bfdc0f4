"""Typed hyper-parameters of the learner (networks, SAC, HER, normaliser, replay).

Every model forbids unknown keys, so a typo in a run config fails before anything runs. Defaults follow the
paper (Table 4, A.4, A.6); the authors' code values are given in the field descriptions, for the
``-authors-code`` presets to set.
"""

from __future__ import annotations

from enum import StrEnum
from typing import TypeVar

from pydantic import BaseModel, ConfigDict, Field, model_validator

_E = TypeVar("_E", bound=StrEnum)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class NetworkKind(StrEnum):
    """Which actor/critic family to build (see ``hme.rl.networks``)."""

    GNN = "gnn"
    """The paper's message-passing GNN (A.4): edge MLP, max aggregation, node MLP, sum readout."""
    RELATION = "relation"
    """The authors' relation network: two edge MLPs, self-attention over edges, sum
    (docs/authors_code.md §5.2)."""
    FLAT = "flat"
    """A flat MLP over the concatenated inputs (the maze learner)."""


class HERStrategy(StrEnum):
    """Which later achieved goal a relabelled sample takes."""

    FUTURE = "future"
    """A uniformly drawn later time t_f in [t+1, T] of the same rollout."""
    FINAL = "final"
    """The rollout's last achieved goal (t_f = T)."""


class ConfigurationReward(StrEnum):
    """Reward of a configuration goal after relabelling."""

    INCREMENTAL = "incremental"
    """Number of blocks whose predicates all match the goal (0..N), the authors' reward."""
    SPARSE = "sparse"
    """1 when the whole configuration matches, else 0."""


class NetworkConfig(_Strict):
    """Shape of the actor and critic networks."""

    kind: NetworkKind = Field(NetworkKind.GNN, description="network family")
    hidden: int = Field(256, ge=1, description="hidden width of every MLP (paper A.6: 256)")
    output_factor: int = Field(
        3, ge=1, description="edge/node MLP output width = factor x input width (paper A.6: 3)"
    )
    flat_layers: int = Field(2, ge=1, description="hidden layers of the flat MLP (mazes: 2 x 256)")
    log_std_min: float = Field(-20.0, description="lower clamp of the actor's log standard deviation")
    log_std_max: float = Field(2.0, description="upper clamp of the actor's log standard deviation")
    use_achieved: bool = Field(
        True,
        description="flat networks only: also feed the achieved goal (Fetch); mazes feed [obs, goal] only",
    )

    @model_validator(mode="after")
    def _check_log_std(self) -> NetworkConfig:
        if not self.log_std_min < self.log_std_max:
            raise ValueError(
                f"log_std_min must be below log_std_max, got {self.log_std_min} >= {self.log_std_max}"
            )
        return self


class SACConfig(_Strict):
    """Soft actor-critic hyper-parameters (paper Table 4; authors' code in docs/authors_code.md §5.1)."""

    gamma: float = Field(0.99, gt=0.0, le=1.0, description="discount (paper 0.99; authors' code 0.98)")
    lr_actor: float = Field(1e-3, gt=0.0, description="Adam learning rate of the actor")
    lr_critic: float = Field(1e-3, gt=0.0, description="Adam learning rate of the twin critics")
    lr_alpha: float = Field(1e-3, gt=0.0, description="Adam learning rate of log(alpha) when auto-tuned")
    alpha: float = Field(0.2, ge=0.0, description="entropy coefficient (initial value when auto-tuned)")
    auto_alpha: bool = Field(False, description="tune alpha towards target_entropy (authors: disabled)")
    target_entropy: float | None = Field(None, description="target entropy; None means -action_dim")
    polyak: float = Field(
        0.95, ge=0.0, lt=1.0, description="weight of the old target in the soft update (paper 0.95)"
    )
    target_update_interval: int = Field(
        1, ge=1, description="soft-update the target critics every this many updates (authors' code: 2)"
    )
    batch_size: int = Field(256, ge=1, description="transitions per update (per learner)")
    clip_target: bool = Field(
        False,
        description="clip the critic target at the largest return any reward sequence allows "
        "(hme.rl.sac.largest_return; departure from the paper and the authors' code, which do not clip)",
    )
    device: str = Field("cpu", pattern=r"^(cpu|cuda(:\d+)?)$", description="torch device: cpu or cuda[:k]")


class HERConfig(_Strict):
    """Hindsight relabelling (paper: final, k = 4; authors' Fetch code: future, k = 1; mazes: future, 4)."""

    strategy: HERStrategy = Field(HERStrategy.FINAL, description="which later achieved goal to use")
    k: float = Field(4.0, ge=0.0, description="relabel ratio: probability 1 - 1/(1+k)")
    reward: ConfigurationReward = Field(
        ConfigurationReward.INCREMENTAL, description="configuration goals only: reward after relabelling"
    )

    @property
    def relabel_probability(self) -> float:
        return relabel_probability(self.k)


class NormalizerConfig(_Strict):
    """Running mean/std normaliser of observations (docs/authors_code.md §5.3)."""

    eps: float = Field(0.01, gt=0.0, description="lower bound of the standard deviation")
    clip: float | None = Field(5.0, gt=0.0, description="clip normalised values to +-clip; None: no clip")


class ReplayConfig(_Strict):
    """Replay memory size, and how batches choose their rollouts."""

    capacity_transitions: int = Field(
        1_000_000, ge=1, description="transitions held (rounded down to whole rollouts)"
    )
    stratified: bool = Field(
        False,
        description="Fetch: draw each sample's rollout by the class of the configuration it ended in (a "
        "class, then a rollout of it; DECSTR's scheme, departure from the paper: hme.rl.stratified); False: "
        "uniformly over stored rollouts (paper)",
    )
    stratum_power: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="stratified replay: a class's weight is (its stored rollouts) ** power; 0: uniform over "
        "the classes present (DECSTR), 1: uniform over rollouts",
    )


def relabel_probability(k: float) -> float:
    """HER's relabel probability for ratio ``k``: p = 1 - 1/(1+k) (k = 4 gives 0.8, k = 1 gives 0.5)."""
    if k < 0:
        raise ValueError(f"the HER ratio k must be >= 0, got {k}")
    return 1.0 - 1.0 / (1.0 + k)


def parse_choice(enum: type[_E], value: _E | str, name: str) -> _E:
    """``enum(value)``, or a ``ValueError`` naming the field, the bad value and the allowed values."""
    try:
        return enum(value)
    except ValueError:
        allowed = ", ".join(repr(e.value) for e in enum)
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}") from None
