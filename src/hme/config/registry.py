"""Which trainer kinds exist and the config model of each one's ``trainer`` section.

The run config validates its ``trainer`` section with the model registered for its ``kind``; the
trainer itself (its factory) is registered one layer up, by :func:`hme.train.trainer.register_trainer`,
which also calls :func:`register_config_model`. Built-in kinds are imported lazily, by module name
(:data:`TRAINER_MODULES`), so that ``hme presets`` or ``hme --help`` never import torch or MuJoCo.
"""

from __future__ import annotations

import difflib
from typing import Protocol, runtime_checkable

from pydantic import BaseModel

from hme.config.plugins import import_if_present, load_plugins

#: Built-in trainer kinds and the module that registers each (imported on first use).
TRAINER_MODULES: dict[str, str] = {
    "maze": "hme.maze.trainer",
    "fetch": "hme.fetch.trainer",
}

_CONFIG_MODELS: dict[str, type[BaseModel]] = {}


@runtime_checkable
class AsksPartner(Protocol):
    """A ``trainer`` section whose runs may ask a social partner (only those may have a person answer)."""

    def never_queries(self) -> str | None:
        """Why runs with this section never ask their partner (one line, naming the key), or None."""
        ...


def register_config_model(kind: str, config_model: type[BaseModel]) -> None:
    """Register the ``trainer`` section's model of ``kind``; the same model again is a no-op (reload)."""
    if not isinstance(kind, str) or not kind:
        raise ValueError(f"trainer kind must be a non-empty string, got {kind!r}")
    if not (isinstance(config_model, type) and issubclass(config_model, BaseModel)):
        raise TypeError(
            f"config_model of trainer {kind!r} must be a pydantic BaseModel subclass, got {config_model!r}"
        )
    if config_model.model_config.get("extra") != "forbid":
        raise ValueError(
            f"config_model {config_model.__name__} of trainer {kind!r} must set model_config extra='forbid' "
            "so that unknown keys fail"
        )
    previous = _CONFIG_MODELS.get(kind)
    if previous is not None and (
        previous.__qualname__ != config_model.__qualname__ or previous.__module__ != config_model.__module__
    ):
        raise ValueError(
            f"trainer kind {kind!r} is already registered by {previous.__module__}.{previous.__qualname__}"
        )
    _CONFIG_MODELS[kind] = config_model


def known_trainer_kinds() -> list[str]:
    """Registered kinds plus built-in kinds that have not been imported yet, sorted."""
    return sorted(set(_CONFIG_MODELS) | set(TRAINER_MODULES))


def load_trainer_kind(kind: str) -> None:
    """Make sure ``kind`` is registered, importing plugins and its built-in module; ValueError otherwise."""
    if kind not in _CONFIG_MODELS:
        load_plugins()
    if kind not in _CONFIG_MODELS and kind in TRAINER_MODULES:
        module, reason = import_if_present(TRAINER_MODULES[kind])
        if module is None:
            raise ValueError(f"trainer kind {kind!r} is not available: {reason}")
        if kind not in _CONFIG_MODELS:
            raise ValueError(
                f"module {TRAINER_MODULES[kind]!r} was imported but did not register trainer {kind!r}"
            )
    if kind not in _CONFIG_MODELS:
        known = known_trainer_kinds()
        close = difflib.get_close_matches(kind, known, n=3)
        hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
        raise ValueError(f"unknown trainer kind {kind!r}{hint}; known kinds: {', '.join(known)}")


def trainer_config_model(kind: str) -> type[BaseModel]:
    """The model of the ``trainer`` section of a ``kind`` run, importing the kind on first use."""
    load_trainer_kind(kind)
    return _CONFIG_MODELS[kind]
