"""The registry that turns a run's ``partner.kind`` into the partner its trainer talks to.

Every trainer first builds its domain's simulated partner, then hands it to :func:`build_partner`
with a :class:`PartnerSetup`; for ``partner.kind: simulated`` that partner comes back unchanged, for
another kind the registered factory wraps it (a person answers through a page, the simulated partner
answering what the person does not). No trainer compares partner kinds itself. A new kind registers a
factory per domain (``"fetch"``, ``"maze"``, or a plugin's own) with :func:`register_partner`.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar, cast

from hme.config.partner import HUMAN, SIMULATED, PartnerConfig, bind_problem
from hme.config.registry import AsksPartner
from hme.config.run import RunConfig
from hme.partners.protocol import SocialPartner


@dataclass(frozen=True)
class PartnerSetup:
    """What a partner factory may use besides the simulated partner it wraps.

    Attributes:
        config: the run's ``partner`` section.
        run_dir: the run directory (a partner's own log goes there); None outside a run (tests).
        logger: the run's logger.
        knowledge: returns the domain's view of what the agent knows now (plain JSON data), e.g. for a
            person's page or a language model's prompt.
        world: the domain's world object when the partner needs more than its simulated partner knows
            (the maze's :class:`~hme.envs.maze_layouts.MazeLayout`; None for Fetch).
    """

    config: PartnerConfig
    run_dir: Path | None
    logger: logging.Logger
    knowledge: Callable[[], dict[str, Any]]
    world: object | None = None


P = TypeVar("P", bound=SocialPartner)

PartnerFactory = Callable[[Any, PartnerSetup], SocialPartner]
"""``factory(simulated, setup)``: the partner of a run, wrapping the domain's simulated partner."""

#: Built-in (partner kind, domain) pairs and the ``module:function`` of each factory (imported on use).
PARTNER_FACTORIES: dict[tuple[str, str], str] = {
    (HUMAN, "fetch"): "hme.partners.human.fetch:human_fetch_partner",
    (HUMAN, "maze"): "hme.partners.human.maze:human_maze_partner",
}

#: Extras each built-in partner kind needs, checked before a run starts.
PARTNER_EXTRAS: dict[str, tuple[str, ...]] = {HUMAN: ("fastapi", "uvicorn")}

_FACTORIES: dict[tuple[str, str], PartnerFactory] = {}


def register_partner(kind: str, domain: str, factory: PartnerFactory) -> None:
    """Register the factory of partner ``kind`` for trainers of ``domain``."""
    if not isinstance(kind, str) or not kind or kind == SIMULATED:
        raise ValueError(f"partner kind must be a non-empty string other than {SIMULATED!r}, got {kind!r}")
    if not callable(factory):
        raise TypeError(f"factory of partner {kind!r} must be callable, got {factory!r}")
    _FACTORIES[(kind, domain)] = factory


def _factory(kind: str, domain: str) -> PartnerFactory:
    key = (kind, domain)
    if key not in _FACTORIES and key in PARTNER_FACTORIES:
        module_name, _, name = PARTNER_FACTORIES[key].partition(":")
        _FACTORIES[key] = getattr(importlib.import_module(module_name), name)
    if key not in _FACTORIES:
        domains = sorted(d for k, d in set(_FACTORIES) | set(PARTNER_FACTORIES) if k == kind)
        raise ValueError(
            f"no {kind!r} partner for {domain!r} runs; it exists for: {', '.join(domains) or 'none'}"
        )
    return _FACTORIES[key]


def build_partner(domain: str, simulated: P, setup: PartnerSetup) -> P:
    """The partner of a ``domain`` run: ``simulated`` itself, or the registered kind wrapping it.

    A wrapper keeps the simulated partner's interface (it forwards what it does not answer itself), so
    the trainer goes on calling its domain's methods (e.g. the maze partner's chains) on the result."""
    kind = setup.config.kind
    if kind == SIMULATED:
        return simulated
    partner = _factory(kind, domain)(simulated, setup)
    if not isinstance(partner, SocialPartner):
        raise TypeError(f"the {kind!r} partner of {domain!r} runs does not implement SocialPartner")
    return cast(P, partner)


def partner_problem(config: RunConfig) -> str | None:
    """A one-line reason why ``config`` cannot have its partner now, or None.

    For a partner other than the simulated one: the preset must ask its partner at all, the partner's
    extras must be installed, and a page's address must be bindable (the server starts with the first
    training cycle)."""
    kind = config.partner.kind
    if kind == SIMULATED:
        return None
    trainer = config.trainer
    if isinstance(trainer, AsksPartner):
        reason = trainer.never_queries()
    else:
        reason = f"trainer kind {config.kind!r} has no {kind} partner"
    if reason is not None:
        return (
            f"--partner {kind} needs a preset that asks its partner; {config.preset!r} never does "
            f"({reason}); pick e.g. maze-four-rooms-p10 or hme-50"
        )
    missing = [name for name in PARTNER_EXTRAS.get(kind, ()) if importlib.util.find_spec(name) is None]
    if missing:
        return f'--partner {kind} needs {" and ".join(missing)}: pip install -e ".[{kind}]"'
    if config.partner.serves_page:
        return bind_problem(config.partner.host, config.partner.port)
    return None


__all__ = [
    "PARTNER_EXTRAS",
    "PARTNER_FACTORIES",
    "PartnerFactory",
    "PartnerSetup",
    "build_partner",
    "partner_problem",
    "register_partner",
]
