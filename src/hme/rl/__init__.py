"""Reinforcement-learning parts: networks, SAC, hindsight relabelling, replay, normaliser.

Names are re-exported lazily, so ``import hme.rl`` (or its numpy-only modules) does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "ConfigurationReward": "hme.rl.config",
    "HERConfig": "hme.rl.config",
    "HERStrategy": "hme.rl.config",
    "NetworkConfig": "hme.rl.config",
    "NetworkKind": "hme.rl.config",
    "NormalizerConfig": "hme.rl.config",
    "ReplayConfig": "hme.rl.config",
    "SACConfig": "hme.rl.config",
    "relabel_probability": "hme.rl.config",
    "RunningNormalizer": "hme.rl.normalizer",
    "RolloutArrays": "hme.rl.replay",
    "RolloutReplay": "hme.rl.replay",
    "DistanceReward": "hme.rl.her",
    "FutureRelabeler": "hme.rl.her",
    "HindsightSampler": "hme.rl.her",
    "MultiCriteriaRelabeler": "hme.rl.her",
    "TransitionBatch": "hme.rl.her",
    "configuration_reward": "hme.rl.her",
    "ActorCritic": "hme.rl.networks",
    "build_actor_critic": "hme.rl.networks",
    "AuxiliaryLoss": "hme.rl.sac",
    "SACAgent": "hme.rl.sac",
    "TensorBatch": "hme.rl.sac",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'hme.rl' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return __all__
