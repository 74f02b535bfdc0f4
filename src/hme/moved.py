"""Old module paths of the package, still importable for one release with a DeprecationWarning.

Modules moved when the package was laid out by layer and domain (docs/design.md). Importing an old
path (``hme.experiments.presets``, ``hme.train.fetch_trainer``, ...) warns and gives the module at its
new path, so plugins and notebooks keep working while they update their imports. The finder is added
to ``sys.meta_path`` by ``import hme``; it resolves names only, never imports a module itself before it
is asked for.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from collections.abc import Sequence
from types import ModuleType

#: Old dotted path -> new dotted path (removed in the release after next).
MOVED: dict[str, str] = {
    "hme.experiments.config": "hme.config.run",
    "hme.experiments.plugins": "hme.config.plugins",
    "hme.experiments.presets": "hme.config.presets",
    "hme.experiments.presets_fetch": "hme.fetch.presets",
    "hme.experiments.presets_maze": "hme.maze.presets",
    "hme.experiments.report_fetch": "hme.fetch.report",
    "hme.experiments.report_maze": "hme.maze.report",
    "hme.goals.partner": "hme.partners.simulated",
    "hme.goals.maze_partner": "hme.partners.maze",
    "hme.human": "hme.partners.human",
    "hme.human.config": "hme.config.partner",
    "hme.human.broker": "hme.partners.human.broker",
    "hme.human.server": "hme.partners.human.server",
    "hme.human.service": "hme.partners.human.service",
    "hme.human.fetch": "hme.partners.human.fetch",
    "hme.human.maze": "hme.partners.human.maze",
    "hme.train.fetch_trainer": "hme.fetch.trainer",
    "hme.train.fetch_episodes": "hme.fetch.episodes",
    "hme.train.fetch_eval": "hme.fetch.evaluation",
    "hme.train.fetch_social": "hme.fetch.social",
    "hme.train.fetch_starts": "hme.fetch.starts",
    "hme.train.fetch_diagnostics": "hme.fetch.diagnostics",
    "hme.train.discoveries": "hme.fetch.discoveries",
    "hme.train.overlap": "hme.fetch.overlap",
    "hme.train.maze_trainer": "hme.maze.trainer",
    "hme.train.maze_episodes": "hme.maze.episodes",
    "hme.envs.maze_video": "hme.maze.video",
}


class _Alias(importlib.abc.Loader):
    """Loads an old path as the module at its new path."""

    def __init__(self, old: str, new: str) -> None:
        self.old, self.new = old, new
        self._spec: importlib.machinery.ModuleSpec | None = None

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        warnings.warn(
            f"{self.old} moved to {self.new}; import it from there (the old path goes in the next release)",
            DeprecationWarning,
            stacklevel=2,
        )
        module = importlib.import_module(self.new)
        self._spec = module.__spec__
        return module

    def exec_module(self, module: ModuleType) -> None:
        """Nothing to run (the module ran under its new name); its own spec back, which the import
        system replaced by the alias's (``importlib.resources`` reads the package's spec)."""
        module.__spec__ = self._spec


class MovedModuleFinder(importlib.abc.MetaPathFinder):
    """Finds the old paths of :data:`MOVED` (and only those)."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        new = MOVED.get(fullname)
        if new is None:
            return None
        return importlib.util.spec_from_loader(fullname, _Alias(fullname, new))


def install() -> None:
    """Put the finder first on ``sys.meta_path``, once. First, because a moved package's old name shares
    its directory with the new one (``hme.human`` is ``hme.partners.human``): the path finder would load
    ``hme.human.fetch`` from that directory as a second copy of the module."""
    if not any(isinstance(finder, MovedModuleFinder) for finder in sys.meta_path):
        sys.meta_path.insert(0, MovedModuleFinder())


__all__ = ["MOVED", "MovedModuleFinder", "install"]
