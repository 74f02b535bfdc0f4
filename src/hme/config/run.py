"""Typed, validated run configurations and ``--set key.sub=value`` overrides.

A :class:`RunConfig` has the fields every run shares (preset, scale, seed, budget, device,
checkpointing) and a ``trainer`` section whose model is the one registered for the run's ``kind``
(:func:`hme.train.trainer.register_trainer`). Every model forbids unknown keys, so a typo fails
before anything runs, with a message that names the key and the allowed keys at that level.
"""

from __future__ import annotations

import difflib
import enum
import json
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Union

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializeAsAny,
    TypeAdapter,
    ValidationError,
    field_validator,
)

from hme.config.partner import PartnerConfig
from hme.config.registry import trainer_config_model

Scale = Literal["paper", "small", "tiny"]
SCALES: tuple[str, ...] = ("paper", "small", "tiny")
Device = Literal["cpu", "cuda"]

#: Fields that ``--set`` may not change: they are chosen by ``--preset`` / ``--scale``.
FIXED_BY_PRESET: tuple[str, ...] = ("preset", "scale", "kind")

#: Fields that may differ when a run is resumed without ``--force``.
RESUMABLE_CHANGES: tuple[str, ...] = ("epochs", "partner.host", "partner.port", "partner.wait_s")


class ConfigError(ValueError):
    """A configuration that cannot be built: unknown key, bad value, unknown preset, changed config."""


class RunConfig(BaseModel):
    """The resolved configuration of one run (written to the run directory as ``config.json``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    preset: str = Field(description="Name of the condition (see `hme presets`).")
    scale: Scale = Field(
        "paper", description="Size of the experiment: 'paper', 'small' (Fetch only) or 'tiny'."
    )
    kind: str = Field(description="Trainer kind that runs it (e.g. 'maze', 'fetch'); set by the preset.")
    seed: int = Field(0, ge=0, description="Run seed; every RNG of the run derives from it.")
    epochs: int = Field(ge=0, description="Budget in epochs (one evaluation and one metrics row each).")
    device: Device = Field("cpu", description="Where the learner runs.")
    checkpoint_every: int = Field(
        10, ge=0, description="Keep checkpoints/epoch_<k>.pt every this many epochs (0: only latest.pt)."
    )
    eval_at_start: bool = Field(True, description="Evaluate once before training (the epoch-0 row).")
    init_from: str | None = Field(
        None,
        description="Run directory whose latest checkpoint's networks and normaliser start this run "
        "(`hme train --init-from DIR`, a block-count curriculum: hme.train.init_from); its env steps "
        "count in this run's budget.",
    )
    partner: PartnerConfig = Field(
        default_factory=PartnerConfig, description="Who answers the agent's queries: simulated or human."
    )
    trainer: SerializeAsAny[BaseModel] = Field(
        description="The trainer section; its model depends on `kind`."
    )

    @field_validator("trainer", mode="before")
    @classmethod
    def _validate_trainer(cls, value: Any, info: Any) -> BaseModel:
        kind = info.data.get("kind")
        if kind is None:
            raise ValueError("cannot validate the trainer section without a valid `kind`")
        model = trainer_config_model(kind)
        if isinstance(value, model):
            return value
        if isinstance(value, BaseModel):
            value = value.model_dump()
        return model.model_validate(value)


def to_json_dict(config: RunConfig) -> dict[str, Any]:
    """The config as plain JSON data (round-trips through :func:`from_json_dict`)."""
    return config.model_dump(mode="json")


def from_json_dict(data: Mapping[str, Any]) -> RunConfig:
    """Validate a config read back from JSON; raises :class:`ConfigError` with readable messages."""
    return build_config(data)


def build_config(data: Mapping[str, Any]) -> RunConfig:
    """Validate ``data`` into a :class:`RunConfig`, turning pydantic errors into one :class:`ConfigError`."""
    try:
        return RunConfig.model_validate(dict(data))
    except ValidationError as exc:
        kind = data.get("kind") if isinstance(data.get("kind"), str) else None
        raise ConfigError(format_validation_error(exc, kind)) from None
    except ValueError as exc:  # unknown kind raised inside the validator
        raise ConfigError(str(exc)) from None


def format_validation_error(exc: ValidationError, kind: str | None) -> str:
    """One line per problem: ``path: message (got input)``; unknown keys get the allowed keys."""
    lines = ["invalid configuration:"]
    for error in exc.errors():
        path = tuple(str(part) for part in error["loc"])
        dotted = ".".join(path) or "<root>"
        if error["type"] == "extra_forbidden":
            lines.append(f"  {unknown_key_message(path[:-1], path[-1], kind)}")
        else:
            lines.append(f"  {dotted}: {error['msg']} (got {error.get('input')!r})")
    return "\n".join(lines)


def unknown_key_message(parent: Sequence[str], key: str, kind: str | None) -> str:
    """``unknown key 'a.b'`` with close matches and the keys allowed under ``parent``."""
    allowed = allowed_keys(parent, kind)
    dotted = ".".join((*parent, key))
    close = difflib.get_close_matches(key, allowed, n=3, cutoff=0.6)
    hint = f"; did you mean {', '.join(repr('.'.join((*parent, c))) for c in close)}?" if close else ""
    where = f"under '{'.'.join(parent)}'" if parent else "at the top level"
    return f"unknown key {dotted!r}{hint} (allowed {where}: {', '.join(allowed)})"


def allowed_keys(parent: Sequence[str], kind: str | None) -> list[str]:
    """The field names of the model found at ``parent`` (empty when it is not a model)."""
    model = _model_at(tuple(parent), kind)
    return list(model.model_fields) if model is not None else []


def _child_model(model: type[BaseModel], part: str, kind: str | None) -> type[BaseModel] | None:
    """The model of field ``part`` of ``model`` (None when it is a value): the one step of every walk of
    the config tree, where the ``trainer`` section's model is the one registered for ``kind``."""
    if model is RunConfig and part == "trainer":
        return trainer_config_model(kind) if kind is not None else None
    return _model_of_annotation(model.model_fields[part].annotation)


def _model_at(path: tuple[str, ...], kind: str | None) -> type[BaseModel] | None:
    """The pydantic model reached by following ``path`` from :class:`RunConfig` (None for non-models)."""
    model: type[BaseModel] | None = RunConfig
    for part in path:
        if model is None or part not in model.model_fields:
            return None
        model = _child_model(model, part, kind)
    return model


def _model_of_annotation(annotation: Any) -> type[BaseModel] | None:
    """The BaseModel inside ``annotation`` (itself, or one member of an Optional / Union), else None."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if typing.get_origin(annotation) in (Union, types.UnionType):
        models = [arg for arg in typing.get_args(annotation) if _model_of_annotation(arg) is not None]
        if len(models) == 1:
            return _model_of_annotation(models[0])
    return None


def parse_set_option(item: str) -> tuple[tuple[str, ...], str]:
    """Split one ``--set key.sub=value`` into its key path and its raw (string) value."""
    key, sep, value = item.partition("=")
    path = tuple(key.strip().split("."))
    if not sep or not key.strip() or any(not part for part in path):
        raise ConfigError(f"--set expects key.sub=value, got {item!r}")
    return path, value.strip()


def apply_overrides(data: Mapping[str, Any], overrides: Sequence[str], kind: str) -> dict[str, Any]:
    """Return ``data`` with each ``key.sub=value`` applied, its key checked and its value typed.

    Keys are dotted paths from the top of the run config (``epochs=5``, ``trainer.sac.lr=3e-4``). The
    value is validated against the field's type: first as the raw string (numbers, booleans,
    literals: ``5``, ``1e-3``, ``true``, ``inf``), then as JSON (lists, ``null``, objects).
    """
    result = _deep_copy(data)
    for item in overrides:
        path, raw = parse_set_option(item)
        if path[0] in FIXED_BY_PRESET:
            raise ConfigError(f"--set cannot change {path[0]!r}; use --preset / --scale to choose it")
        annotation = _leaf_annotation(path, kind)
        value = _typed_value(item, path, raw, annotation)
        _set_path(result, path, value, kind)
    return result


def _leaf_annotation(path: tuple[str, ...], kind: str) -> Any:
    """The (constrained) annotation of the field at ``path``; unknown keys raise :class:`ConfigError`."""
    model: type[BaseModel] | None = RunConfig
    for depth, part in enumerate(path):
        parent = path[:depth]
        if model is None:
            raise ConfigError(
                f"--set {'.'.join(path)}: '{'.'.join(parent)}' is a value, it has no key {part!r}"
            )
        if part not in model.model_fields:
            raise ConfigError(f"--set: {unknown_key_message(parent, part, kind)}")
        field = model.model_fields[part]
        if depth == len(path) - 1:
            if model is RunConfig and part == "trainer":
                raise ConfigError("--set needs a key inside the trainer section, e.g. trainer.<key>=value")
            return Annotated[(field.annotation, *field.metadata)] if field.metadata else field.annotation
        model = _child_model(model, part, kind)
    raise AssertionError("unreachable: a path always has a last part")


def _typed_value(item: str, path: tuple[str, ...], raw: str, annotation: Any) -> Any:
    adapter = TypeAdapter(annotation)
    if raw == "null":  # None where the field allows it, before a text field could take it as "null"
        try:
            return adapter.validate_python(None)
        except ValidationError:
            pass
    try:
        return adapter.validate_python(raw)
    except ValidationError as raw_error:
        try:
            decoded = json.loads(raw)
        except json.JSONDecodeError:
            decoded = raw
        if decoded is not raw:
            try:
                return adapter.validate_python(decoded)
            except ValidationError:
                pass
        message = "; ".join(error["msg"] for error in raw_error.errors())
        raise ConfigError(f"--set {item!r}: bad value for {'.'.join(path)}: {message}") from None


def _set_path(data: dict[str, Any], path: tuple[str, ...], value: Any, kind: str) -> None:
    """Set ``value`` at ``path``; a section missing on the way starts from that field's default.

    So ``--set trainer.network.hidden=64`` keeps the other keys of the default ``network`` section
    instead of replacing the section by ``{"hidden": 64}``.
    """
    node = data
    model: type[BaseModel] | None = RunConfig
    for part in path[:-1]:
        field = model.model_fields.get(part) if model is not None else None
        child = node.get(part)
        if child is None and field is not None and not field.is_required():
            child = field.get_default(call_default_factory=True)
        if isinstance(child, BaseModel):
            child = child.model_dump()
        if not isinstance(child, dict):
            child = {}
        node[part] = child
        node = child
        model = _child_model(model, part, kind) if model is not None and field is not None else None
    if isinstance(value, BaseModel):
        value = value.model_dump()
    node[path[-1]] = value


def deep_merge(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` updated by ``update``, recursively for nested mappings (BaseModels are dumped first)."""
    merged = _deep_copy(base)
    for key, value in update.items():
        if isinstance(value, BaseModel):
            value = value.model_dump()
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = _deep_copy(value) if isinstance(value, Mapping) else value
    return merged


def _deep_copy(data: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, BaseModel):
            value = value.model_dump()
        out[key] = _deep_copy(value) if isinstance(value, Mapping) else value
    return out


def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings as one level of dotted keys."""
    flat: dict[str, Any] = {}
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(flatten(value, dotted + "."))
        else:
            flat[dotted] = value
    return flat


def config_differences(
    stored: RunConfig, requested: RunConfig, ignore: Sequence[str] = RESUMABLE_CHANGES
) -> list[str]:
    """Human-readable differences ``key: stored -> requested`` between two configs, minus ``ignore``."""
    old, new = flatten(to_json_dict(stored)), flatten(to_json_dict(requested))
    lines = []
    for key in sorted(set(old) | set(new)):
        if key in ignore or json.dumps(old.get(key, "<absent>")) == json.dumps(new.get(key, "<absent>")):
            continue
        lines.append(f"{key}: {old.get(key, '<absent>')!r} -> {new.get(key, '<absent>')!r}")
    return lines


@dataclass(frozen=True)
class ConfigKey:
    """One key ``--set`` accepts: its dotted path, its type (constraints included), default and help."""

    key: str
    type: str
    default: Any
    required: bool
    help: str


def config_keys(kind: str) -> list[ConfigKey]:
    """Every leaf key of a run config of trainer ``kind``, in model order (the trainer section's model
    is the one registered for ``kind``), so that the valid keys can be listed before running."""
    return _keys_of(RunConfig, (), kind)


def _keys_of(model: type[BaseModel], prefix: tuple[str, ...], kind: str) -> list[ConfigKey]:
    keys: list[ConfigKey] = []
    for name, field in model.model_fields.items():
        path = (*prefix, name)
        child = _child_model(model, name, kind)
        if child is not None:
            keys.extend(_keys_of(child, path, kind))
            continue
        required = field.is_required()
        default = None if required else field.get_default(call_default_factory=True)
        keys.append(
            ConfigKey(
                ".".join(path),
                type_text(field.annotation, field.metadata),
                _plain(default),
                required,
                " ".join((field.description or "").split()),
            )
        )
    return keys


def type_text(annotation: Any, metadata: Sequence[Any] = ()) -> str:
    """A field's type as a user writes it: ``float >= 0``, ``'paper' | 'small' | 'tiny'``, ``int | null``."""
    if typing.get_origin(annotation) is Annotated:
        annotation, *extra = typing.get_args(annotation)
        metadata = [*metadata, *extra]
    origin = typing.get_origin(annotation)
    if origin is Literal:
        text = " | ".join(repr(value) for value in typing.get_args(annotation))
    elif origin in (Union, types.UnionType):
        text = " | ".join(type_text(arg) for arg in typing.get_args(annotation))
    elif annotation is type(None):
        text = "null"
    elif isinstance(annotation, type) and issubclass(annotation, enum.Enum):
        text = " | ".join(repr(member.value) for member in annotation)
    elif origin is not None:
        text = str(annotation).replace("typing.", "")
    else:
        text = getattr(annotation, "__name__", str(annotation))
    bounds = [
        f"{symbol} {getattr(item, attribute)}"
        for item in metadata
        for attribute, symbol in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<"))
        if getattr(item, attribute, None) is not None
    ]
    return " ".join([text, *bounds]) if bounds else text


def _plain(value: Any) -> Any:
    """A default as JSON data (tuples as lists, models as objects)."""
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    try:
        return TypeAdapter(type(value)).dump_python(value, mode="json")
    except Exception:  # an unusual default type: show its text
        return str(value)
