"""The preset registry: named conditions of the paper, and families of them, resolved into run configs.

A **preset** names a condition (``individual``, ``hme-50``, ``maze-four-rooms-p10``); a **scale**
names a size (``paper`` or ``tiny``), orthogonal to presets (docs/design.md). A preset's *builder* takes
the scale and returns the values the preset fixes: a partial run config, i.e. the ``trainer``
section plus any run-level field (``epochs`` is required; ``checkpoint_every``, ...)::

    def individual(scale: Scale) -> dict[str, Any]:
        tiny = scale == "tiny"
        return {"epochs": 50 if tiny else 1000, "trainer": {"n_blocks": 2 if tiny else 5}}

    register_preset("individual", "fetch", individual, "The paper's individual GANGSTR agent.")
    register_preset_family(r"maze-(?P<maze>[a-z-]+)-p(?P<percent>\\d+)", "maze", maze_preset,
                           "Point maze, query probability <percent> %.", example="maze-four-rooms-p10")

A family's builder receives the pattern's named groups as strings:
``maze_preset(scale, maze=..., percent=...)``.
Presets are defined by the modules of :data:`PRESET_MODULES` (imported on first lookup) and by
modules named in ``HME_PLUGINS``.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel

from hme.config.plugins import import_if_present, load_plugins
from hme.config.run import (
    FIXED_BY_PRESET,
    SCALES,
    ConfigError,
    RunConfig,
    apply_overrides,
    build_config,
    deep_merge,
)

#: Modules that define the built-in presets (each calls :func:`register_preset` when imported).
PRESET_MODULES: tuple[str, ...] = (
    "hme.maze.presets",
    "hme.fetch.presets",
)

PresetBuilder = Callable[..., Mapping[str, Any]]

_NAME_RE = re.compile(r"[a-z0-9]+(?:[-.][a-z0-9]+)*")


@dataclass(frozen=True)
class Preset:
    """One named condition."""

    name: str
    kind: str
    builder: PresetBuilder
    description: str


@dataclass(frozen=True)
class PresetFamily:
    """Conditions named by a pattern; the builder receives the named groups as keyword strings."""

    pattern: re.Pattern[str]
    kind: str
    builder: PresetBuilder
    description: str
    example: str

    @property
    def display(self) -> str:
        """The pattern with each named group shown as ``<name>`` (``maze-<maze>-p<percent>``)."""
        return re.sub(r"\(\?P<(\w+)>(?:[^()\\]|\\.|\([^()]*\))*\)", r"<\1>", self.pattern.pattern)


_PRESETS: dict[str, Preset] = {}
_FAMILIES: dict[str, PresetFamily] = {}
_UNAVAILABLE: dict[str, str] = {}
_modules_loaded = False


def register_preset(name: str, kind: str, builder: PresetBuilder, description: str) -> None:
    """Register one preset; names are lowercase words joined by '-' (re-registering replaces it)."""
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise ValueError(f"preset name must be lowercase words joined by '-', got {name!r}")
    _check_common(name, kind, builder, description)
    _PRESETS[name] = Preset(name, kind, builder, description)


def register_preset_family(
    pattern: str, kind: str, builder: PresetBuilder, description: str, example: str
) -> None:
    """Register a family of presets named by the regular expression ``pattern`` (matched in full)."""
    compiled = re.compile(pattern)
    if not compiled.groupindex:
        raise ValueError(f"preset family pattern {pattern!r} has no named group; use register_preset instead")
    if not compiled.fullmatch(example):
        raise ValueError(f"example {example!r} does not match the preset family pattern {pattern!r}")
    _check_common(pattern, kind, builder, description)
    _FAMILIES[pattern] = PresetFamily(compiled, kind, builder, description, example)


def _check_common(name: str, kind: str, builder: PresetBuilder, description: str) -> None:
    if not isinstance(kind, str) or not kind:
        raise ValueError(f"preset {name!r}: kind must be a non-empty string, got {kind!r}")
    if not callable(builder):
        raise TypeError(f"preset {name!r}: builder must be callable, got {builder!r}")
    if not isinstance(description, str) or not description.strip():
        raise ValueError(f"preset {name!r}: give a one-line description")


def load_preset_modules() -> dict[str, str]:
    """Import the preset modules once; returns ``{module: reason}`` for modules that are not available."""
    global _modules_loaded
    if not _modules_loaded:
        load_plugins()
        for module_name in PRESET_MODULES:
            module, reason = import_if_present(module_name)
            if module is None and reason is not None:
                _UNAVAILABLE[module_name] = reason
        _modules_loaded = True
    return dict(_UNAVAILABLE)


def list_presets() -> tuple[list[Preset], list[PresetFamily]]:
    """All presets (sorted by name) and families (sorted by pattern), after loading the preset modules."""
    load_preset_modules()
    return sorted(_PRESETS.values(), key=lambda p: p.name), sorted(
        _FAMILIES.values(), key=lambda f: f.display
    )


def find_preset(name: str) -> tuple[str, Callable[[str], Mapping[str, Any]], str]:
    """``(kind, builder(scale), description)`` for ``name``; unknown names raise :class:`ConfigError`."""
    found = _lookup(name)
    if found is None:
        load_preset_modules()
        found = _lookup(name)
    if found is None:
        raise ConfigError(_unknown_preset_message(name))
    return found


def _lookup(name: str) -> tuple[str, Callable[[str], Mapping[str, Any]], str] | None:
    if name in _PRESETS:
        preset = _PRESETS[name]
        return preset.kind, preset.builder, preset.description
    matches = [(family, m) for family in _FAMILIES.values() if (m := family.pattern.fullmatch(name))]
    if len(matches) > 1:
        patterns = ", ".join(family.display for family, _ in matches)
        raise ConfigError(f"preset {name!r} matches several preset families: {patterns}")
    if not matches:
        return None
    family, match = matches[0]
    groups = match.groupdict()

    def build(scale: str) -> Mapping[str, Any]:
        return family.builder(scale, **groups)

    return family.kind, build, family.description


def _unknown_preset_message(name: str) -> str:
    names = sorted(_PRESETS)
    close = difflib.get_close_matches(name, names + [f.example for f in _FAMILIES.values()], n=3)
    ordered = [n for n in close if n in names] + [n for n in names if n not in close]
    lines = [f"unknown preset {name!r}" + (f"; did you mean {', '.join(map(repr, close))}?" if close else "")]
    lines.append(f"  known presets: {', '.join(ordered) if ordered else '(none)'}")
    for family in sorted(_FAMILIES.values(), key=lambda f: f.display):
        lines.append(f"  family {family.display} (e.g. {family.example})")
    for _module_name, reason in sorted(_UNAVAILABLE.items()):
        lines.append(f"  note: {reason}; its presets are not listed")
    return "\n".join(lines)


def resolve(
    preset: str,
    scale: str = "paper",
    overrides: Sequence[str] = (),
    *,
    seed: int | None = None,
    epochs: int | None = None,
    device: str | None = None,
) -> RunConfig:
    """Build the validated :class:`RunConfig` of ``preset`` at ``scale``.

    Precedence, lowest first: model defaults < the preset's values < ``seed`` / ``epochs`` /
    ``device`` (when given) < ``overrides`` (``key.sub=value`` strings, as ``--set``).
    Fails with :class:`ConfigError` before anything runs.
    """
    if scale not in SCALES:
        raise ConfigError(f"unknown scale {scale!r}; expected one of: {', '.join(SCALES)}")
    kind, builder, _ = find_preset(preset)
    values = builder(scale)
    if isinstance(values, BaseModel):
        raise TypeError(
            f"preset {preset!r}: the builder must return a mapping like {{'epochs': ..., 'trainer': ...}}, "
            f"got a {type(values).__name__}"
        )
    if not isinstance(values, Mapping):
        raise TypeError(f"preset {preset!r}: the builder must return a mapping, got {type(values).__name__}")
    fixed = [key for key in FIXED_BY_PRESET if key in values]
    if fixed:
        raise ValueError(
            f"preset {preset!r}: the builder must not set {', '.join(fixed)} (the registry does)"
        )
    data = deep_merge({"preset": preset, "scale": scale, "kind": kind, "trainer": {}}, values)
    explicit = {"seed": seed, "epochs": epochs, "device": device}
    data.update({key: value for key, value in explicit.items() if value is not None})
    data = apply_overrides(data, overrides, kind)
    return build_config(data)
