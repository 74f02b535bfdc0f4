"""Lazy imports of the modules that register trainers, presets and report sections.

Registries in hme fill themselves when the module that defines an entry is imported. Built-in
modules are imported on demand by the registries (by a known name); extra modules, for trainers
or presets that live outside this package, are named in the ``HME_PLUGINS`` environment variable
(comma-separated dotted module names) and imported before any registry lookup. Child processes of
a sweep inherit the variable, so a plugin works there too.
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType

PLUGINS_ENV_VAR = "HME_PLUGINS"


def plugin_module_names() -> tuple[str, ...]:
    """The dotted module names listed in ``HME_PLUGINS`` (empty when unset)."""
    raw = os.environ.get(PLUGINS_ENV_VAR, "")
    return tuple(name.strip() for name in raw.split(",") if name.strip())


def load_plugins() -> None:
    """Import every module named in ``HME_PLUGINS``; a module that fails to import raises ImportError."""
    for name in plugin_module_names():
        try:
            importlib.import_module(name)
        except ImportError as exc:
            raise ImportError(
                f"{PLUGINS_ENV_VAR} names module {name!r}, which cannot be imported: {exc}"
            ) from exc


def import_if_present(module_name: str) -> tuple[ModuleType | None, str | None]:
    """Import ``module_name``: ``(module, None)``, or ``(None, reason)`` when the module itself is absent.

    Only a missing module is reported through the reason (so callers can say which module is not
    available yet); an error raised *inside* an existing module propagates unchanged.
    """
    try:
        return importlib.import_module(module_name), None
    except ModuleNotFoundError as exc:
        missing = exc.name or ""
        if module_name == missing or module_name.startswith(missing + "."):
            return None, f"module {module_name!r} is not available ({exc})"
        raise
