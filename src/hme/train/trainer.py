"""The contract between the experiment runner and a trainer, and the registry of trainer kinds.

A *trainer* owns everything of one learning system (environments, learner, goal memory, graphs,
social partner, replay, its RNGs). The runner (:mod:`hme.train.runner`) owns the rest: the run
directory, seeding of the global RNGs, the epoch loop, metrics rows, checkpoints, resume, progress.

A trainer module registers itself when imported::

    class MazeTrainerConfig(BaseModel):           # the ``trainer`` section of the run config
        model_config = ConfigDict(extra="forbid")
        query_probability: float = 0.0
        ...

    class MazeTrainer:                             # satisfies the Trainer protocol
        latest_only_state = frozenset({"replay"})
        def __init__(self, config: RunConfig, context: TrainerContext) -> None: ...
        ...

    register_trainer("maze", MazeTrainerConfig, MazeTrainer)

The config models are kept by :mod:`hme.config.registry` (the run config validates its ``trainer``
section with them), which imports built-in trainer modules lazily, by kind, so that ``hme presets`` or
``hme --help`` never import torch or MuJoCo; the factories are kept here.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel

from hme.config.registry import register_config_model, trainer_config_model
from hme.seeding import FetchStream

if TYPE_CHECKING:
    from torch.utils.tensorboard import SummaryWriter

    from hme.config.run import RunConfig
    from hme.train.run_dir import RunPaths

#: Counters every ``train_epoch`` must return: cumulative totals since the start of the run.
REQUIRED_TRAIN_KEYS: tuple[str, ...] = ("episodes", "env_steps", "updates")

#: Columns the runner writes itself; a trainer must not return them.
RUNNER_KEYS: tuple[str, ...] = ("epoch", "wall_s")

#: Prefix of timing columns (seconds spent in a phase during the epoch); excluded from determinism.
PROFILE_PREFIX = "profile/"

#: Evaluation options every trainer accepts besides its own: the runner passes ``epoch``, ``hme eval``
#: the checkpoint's ``epoch`` and, with ``--seed``, ``seed``. They pick the evaluation's starts and goals.
EVAL_CONTEXT_OPTIONS: tuple[str, ...] = ("epoch", "seed")

#: Stream number of evaluation RNGs in ``SeedSequence([run_seed, EVAL_STREAM, epoch, ...])``.
EVAL_STREAM = int(FetchStream.EVALUATION)


def evaluation_rng(
    run_seed: int, options: Mapping[str, Any] | None
) -> tuple[np.random.Generator, dict[str, Any]]:
    """The RNG of one evaluation, and the trainer's own options (those not in :data:`EVAL_CONTEXT_OPTIONS`).

    The RNG depends only on the run seed and ``options["epoch"]`` (0 when absent), not on earlier draws,
    so the runner's evaluation after epoch k and ``hme eval`` of the epoch-k checkpoint draw the same
    starts and goals and give the same metrics. ``options["seed"]`` (``hme eval --seed S``) draws other
    ones, again reproducibly.
    """
    own = dict(options or {})
    epoch = own.pop("epoch", 0)
    seed = own.pop("seed", None)
    for name, value in (("epoch", epoch), ("seed", 0 if seed is None else seed)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
            raise ValueError(f"evaluation option {name} must be an integer >= 0, got {value!r}")
    entropy = [int(run_seed), EVAL_STREAM, int(epoch)] + ([] if seed is None else [1, int(seed)])
    return np.random.default_rng(np.random.SeedSequence(entropy)), own


def check_eval_options(options: Mapping[str, Any], accepted: Mapping[str, tuple[str, ...]]) -> None:
    """Refuse a trainer's own evaluation option that it does not take, or a value it does not accept,
    with a ValueError naming the option and what is accepted (``accepted``: option -> its values)."""
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise ValueError(
            f"unknown evaluation option(s) {', '.join(unknown)}; expected: {', '.join(accepted) or 'none'}"
        )
    for name, value in options.items():
        if value not in accepted[name]:
            raise ValueError(
                f"evaluation option {name} must be one of {', '.join(accepted[name])}, got {value!r}"
            )


@dataclass(frozen=True)
class TrainerContext:
    """What the runner hands a trainer at construction.

    Attributes:
        paths: the run directory's paths (``None`` when the trainer is built outside a run, e.g. by
            a test); a trainer may write extra files under ``paths.root`` (atomically).
        logger: where to log (goes to the run's ``log.txt`` and the console).
        device: ``"cpu"`` or ``"cuda"`` (already validated; ``"cuda"`` only when available).
        tensorboard: the run's SummaryWriter for extra scalars (per-update losses, ...), or ``None``;
            the runner itself logs every metrics column at ``global_step = epoch``.
    """

    paths: RunPaths | None
    logger: logging.Logger
    device: str
    tensorboard: SummaryWriter | None = None


@runtime_checkable
class Trainer(Protocol):
    """One learning system driven epoch by epoch by the runner.

    Construction: ``factory(config, context)`` where ``config`` is the resolved :class:`RunConfig`
    (``config.trainer`` is an instance of the config model registered for the kind; ``config.seed``
    is the run seed, from which every RNG of the trainer must be derived) and ``context`` a
    :class:`TrainerContext`. Construction must be deterministic given the config.

    Metric values are plain floats or ints (NaN allowed, e.g. an empty class); keys are column names
    such as ``global_sr``, ``sr/<class>``, ``known_goals``, ``profile/<phase>``. The keys of
    :meth:`train_epoch` and :meth:`evaluate` must be disjoint and must not include ``epoch`` or
    ``wall_s`` (the runner's). Keys the progress line shows when present: those of
    :data:`hme.train.runner.PROGRESS_KEYS` (``global_sr``, ``global_sr_nontrivial``, ``known_goals``,
    ``coverage``, ``social_fraction``; ``human_answers``, ``fallback_answers`` with a human partner).

    Optional: a trainer with an ``on_cycle`` attribute (a :data:`CycleCallback` or None, None at
    construction) calls it after each cycle of :meth:`train_epoch`; the runner sets it to advance the
    progress line within an epoch. The callback must change nothing the trainer computes.
    """

    #: Top-level keys of :meth:`state_dict` stored only in ``checkpoints/latest.pt``, not in the
    #: periodic ``epoch_<k>.pt`` (e.g. ``{"replay"}``: large and only needed to resume).
    latest_only_state: frozenset[str]

    def train_epoch(self, epoch: int) -> dict[str, float]:
        """Collect and update for one epoch (``epoch`` = 1, 2, ...: the epoch being trained).

        Returns the epoch's training metrics. It must contain :data:`REQUIRED_TRAIN_KEYS` as
        cumulative totals since the run started (``episodes``, ``env_steps``, ``updates``), and may
        add anything else: cumulative fractions such as ``social_fraction``, counts such as
        ``known_goals``, and ``profile/<phase>`` seconds spent in a phase during this epoch.
        """
        ...

    def evaluate(self, options: Mapping[str, Any] | None = None) -> dict[str, float]:
        """Evaluate the current agent and return the metrics of one evaluation.

        ``options`` always may hold :data:`EVAL_CONTEXT_OPTIONS`: the runner passes ``{"epoch": k}``
        after epoch k, ``hme eval`` the checkpoint's epoch (and ``seed`` with ``--seed``). Draw the
        evaluation's starts and goals from :func:`evaluation_rng` (not from a stream that advances from
        one evaluation to the next), so that ``hme eval DIR`` reproduces the run's metrics row. The rest
        are the user's extra options (e.g. ``{"goals": "oracle"}``), which a trainer validates and rejects
        with a ValueError naming the option and the accepted values. Evaluating must not change training.
        """
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: weights, optimisers, normalisers, replay, goal memory,
        graphs, partner state, counters and RNG states (``Generator.bit_generator.state``,
        ``torch.Generator.get_state()``). Values may be tensors, numpy arrays and plain Python data."""
        ...

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output. ``state`` lacks the :attr:`latest_only_state` keys when it
        comes from a periodic checkpoint (evaluation of an old epoch): keep the freshly built parts."""
        ...

    def close(self) -> None:
        """Release environments, worker processes and files."""
        ...


TrainerFactory = Callable[["RunConfig", TrainerContext], Trainer]

CycleCallback = Callable[[int, int, str], None]
"""``on_cycle(done, total, unit)`` after each cycle of an epoch: ``done`` of ``total`` ``unit``, where
``unit`` is ``"cycles"`` (the epoch's cycles) or, for a warm-up before the first cycle, what it counts
(``"warm-up episodes"``)."""


@dataclass(frozen=True)
class TrainerSpec:
    """A registered trainer kind: its config model (the run config's ``trainer`` section) and factory."""

    kind: str
    config_model: type[BaseModel]
    factory: TrainerFactory


_FACTORIES: dict[str, TrainerFactory] = {}


def register_trainer(kind: str, config_model: type[BaseModel], factory: TrainerFactory) -> None:
    """Register a trainer kind. Re-registering a kind with the same objects is a no-op (module reload)."""
    if not callable(factory):
        raise TypeError(f"factory of trainer {kind!r} must be callable, got {factory!r}")
    register_config_model(kind, config_model)
    _FACTORIES[kind] = factory


def get_trainer(kind: str) -> TrainerSpec:
    """The spec of ``kind``, importing its module on first use; unknown kinds raise ValueError."""
    model = trainer_config_model(kind)
    if kind not in _FACTORIES:
        raise ValueError(f"trainer kind {kind!r} has a config model but no trainer (use register_trainer)")
    return TrainerSpec(kind, model, _FACTORIES[kind])


def check_metrics(metrics: Mapping[str, Any], source: str) -> dict[str, float]:
    """Validate a trainer's metrics dict: string keys, real-number values; returns a plain ``dict``."""
    if not isinstance(metrics, Mapping):
        raise TypeError(f"{source} must return a dict of metrics, got {type(metrics).__name__}")
    clean: dict[str, float] = {}
    for key, value in metrics.items():
        if not isinstance(key, str) or not key:
            raise TypeError(f"{source} returned a metric with a non-string or empty key: {key!r}")
        if key in RUNNER_KEYS:
            raise ValueError(f"{source} returned {key!r}, which the runner writes itself")
        if isinstance(value, bool) or not _is_real(value):
            raise TypeError(f"{source} returned metric {key!r} = {value!r}; expected an int or float")
        clean[key] = value.item() if hasattr(value, "item") else value
    return clean


def _is_real(value: Any) -> bool:
    if isinstance(value, int | float):
        return True
    item = getattr(value, "item", None)
    if item is None or getattr(value, "ndim", 1) != 0:
        return False
    return isinstance(item(), int | float) and not isinstance(item(), bool)
