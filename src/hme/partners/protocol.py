"""The contract every social partner implements: what the training loop asks of it, and its hooks.

A partner (paper §3.2, A.2) watches which goals the agent reaches and, when asked, proposes a
*frontier* goal (one the agent already reached) and a *beyond* goal (one just past where the agent is).
The trainers call every method below on whatever partner the registry built
(:func:`hme.partners.registry.build_partner`), so a new partner (a person, a language model) only has
to implement this protocol; :class:`PartnerHooks` gives the lifecycle hooks as no-ops.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping
from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class SocialPartner(Protocol):
    """What the training loop needs from a social partner (simulated, human, language model, maze)."""

    def observe(self, configurations: Any) -> int:
        """Record goals the agent reached stably; return how many were new to the partner."""
        ...

    def propose_frontier(self) -> Hashable | None:
        """A goal the agent already reached, to start from; None if the partner has none to give."""
        ...

    def propose_beyond(self, configuration: Any) -> Hashable | None:
        """A goal just beyond ``configuration`` (where the agent now is); None if there is none."""
        ...

    def counters(self) -> dict[str, int]:
        """Flat integer counters for logging."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume exactly, as plain python / numpy values."""
        ...

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a state produced by :meth:`state_dict`."""
        ...

    def begin_cycle(self, show: bool = True) -> None:
        """A training cycle starts (a person's wait budget is per cycle); with ``show``, the partner may
        look at what the agent knows now (the overlapped loop passes False: the agent is mid-update)."""
        ...

    def close(self) -> None:
        """The run ends: release what the partner holds (a web server, a connection)."""
        ...

    def human_metrics(self) -> dict[str, int]:
        """Metrics columns of answers given from outside the program (``human_answers``,
        ``fallback_answers`` for a person); empty for a partner that answers everything itself."""
        ...


class PartnerHooks:
    """The lifecycle hooks of :class:`SocialPartner` as no-ops, for partners that need none."""

    def begin_cycle(self, show: bool = True) -> None:
        """Nothing to do at the start of a cycle."""

    def close(self) -> None:
        """Nothing to release."""

    def human_metrics(self) -> dict[str, int]:
        """No answers from outside: no columns."""
        return {}


__all__ = ["PartnerHooks", "SocialPartner"]
