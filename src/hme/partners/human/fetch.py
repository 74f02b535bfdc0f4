"""A person in the place of the Fetch partner (:class:`~hme.partners.simulated.SimulatedSocialPartner`).

:class:`HumanFetchPartner` answers the two questions of Algorithm 2 through the page and leaves the rest
(what the partner observes, its counters, its state) to the simulated partner it wraps:

* ``propose_frontier()``: the person picks one of :meth:`SimulatedSocialPartner.frontier_choices` (the
  reached stepping stones, or every reached node with ``frontier="all_reached"``);
* ``propose_beyond(configuration)``: once the agent has reached the frontier, the person picks one of
  :meth:`SimulatedSocialPartner.beyond_choices` from the configuration reached (its unreached successors
  in the partner's goal space, else all its successors: a consolidation goal).

Configurations travel to the page as their code with their relations (``above``, ``close``,
``on_table``), which the page draws as blocks seen from the side. When nothing could be proposed, nobody
is asked; when the person does not answer in time, or has used up the run's cap, the simulated partner
answers.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import TYPE_CHECKING, Any

import numpy as np

from hme.partners.human.broker import AnswerError, WrappedPartnerState
from hme.semantics.configuration import Configuration

if TYPE_CHECKING:
    from hme.partners.human.service import HumanService
    from hme.partners.registry import PartnerSetup
    from hme.partners.simulated import SimulatedSocialPartner

KNOWN_SHOWN = 60
"""Most known configurations the page draws (the most reached ones)."""


def describe_configuration(configuration: Configuration, visits: int | None = None) -> dict[str, Any]:
    """A configuration as the page draws it: code, relations, text (and how often it was reached)."""
    out: dict[str, Any] = {
        "code": int(configuration.code),
        "above": [list(pair) for pair in configuration.above_relations()],
        "close": [list(pair) for pair in configuration.close_relations()],
        "on_table": configuration.on_table(),
        "text": configuration.describe(),
    }
    if visits is not None:
        out["visits"] = int(visits)
    return out


def fetch_knowledge(memory: Any, n_blocks: int, episodes: int) -> dict[str, Any]:
    """The page's view of a Fetch agent: the configurations it reached, most reached first."""
    keys = memory.keys
    reached = np.asarray(memory.reached, dtype=bool)
    visits = np.asarray(memory.visits, dtype=np.int64)
    rows = np.flatnonzero(reached)
    order = rows[np.argsort(-visits[rows], kind="stable")]
    shown = [
        describe_configuration(Configuration(n_blocks, int(keys[i])), int(visits[i]))
        for i in order[:KNOWN_SHOWN]
    ]
    return {
        "episode": int(episodes),
        "n_known": int(rows.size),
        "known": shown,
        "known_codes": sorted(int(keys[i]) for i in rows),
    }


def _configurations(nodes: list[Hashable]) -> list[Configuration]:
    """The partner's nodes as configurations (a Fetch partner's goal space holds configurations)."""
    configurations = [node for node in nodes if isinstance(node, Configuration)]
    if len(configurations) != len(nodes):
        raise TypeError(f"a person proposes configurations, got {nodes!r}")
    return configurations


class HumanFetchPartner(WrappedPartnerState):
    """The Fetch partner with a person answering its queries; see the module docstring.

    Args:
        simulated: the simulated partner (it observes the agent and answers what the person does not).
        service: the run's human-partner service.
        knowledge: returns the page's view of the agent now (:func:`fetch_knowledge`).
    """

    simulated: SimulatedSocialPartner
    service: HumanService

    def __init__(
        self,
        simulated: SimulatedSocialPartner,
        service: HumanService,
        knowledge: Callable[[], dict[str, Any]],
    ) -> None:
        self.simulated = simulated
        self.service = service
        self.knowledge = knowledge
        n_blocks = simulated.goal_space.n_blocks
        if n_blocks is None:
            raise TypeError(f"a person proposes configurations: {simulated.goal_space.name!r} has none")
        self.n_blocks = int(n_blocks)
        service.broker.set_world(
            {"kind": "fetch", "n_blocks": self.n_blocks, "goal_space": simulated.goal_space.name}
        )

    # ------------------------------------------------------------------ the trainer's hooks

    def begin_cycle(self, show: bool = True) -> None:
        """A new cycle: a fresh wait budget; with ``show``, the page shows what the agent knows now."""
        self.service.begin_cycle(self._view() if show else None)

    # ------------------------------------------------------------------ the questions

    def _view(self) -> dict[str, Any]:
        view = self.knowledge()
        return {key: value for key, value in view.items() if key != "known_codes"}

    def _ask(
        self, kind: str, nodes: list[Hashable], at: Configuration | None, extra: dict[str, Any]
    ) -> Configuration | None:
        options = _configurations(nodes)
        codes = [int(node.code) for node in options]
        allowed = dict(zip(codes, options, strict=True))

        def validate(raw: Any) -> int:
            if isinstance(raw, bool) or not isinstance(raw, int):
                raise AnswerError(400, f"a {kind} answer is a configuration code (an integer), got {raw!r}")
            if raw not in allowed:
                raise AnswerError(
                    422, f"configuration {raw} is not one the partner could propose here ({len(codes)} can)"
                )
            return raw

        knowledge = self.knowledge()
        agent = {key: value for key, value in knowledge.items() if key != "known_codes"}
        payload = {
            "options": [describe_configuration(node) for node in options],
            "at_configuration": None if at is None else describe_configuration(at),
            **extra,
        }
        record = {
            "episode": knowledge["episode"],
            "at": None if at is None else int(at.code),
            "known": knowledge["known_codes"],
            "frontier": [int(node.code) for node in _configurations(self.simulated.frontier_choices())],
            "choices": codes,
        }
        code = self.service.broker.ask(kind, payload, validate, record, agent)
        return None if code is None else allowed[code]

    def propose_frontier(self) -> Hashable | None:
        """The person's frontier configuration among the partner's choices, else the simulated partner's."""
        options = self.simulated.frontier_choices()
        if not options:
            return self.simulated.propose_frontier()
        node = self._ask("frontier", options, None, {})
        if node is None:
            return self.simulated.propose_frontier()
        self.simulated.record_proposal("frontier", node)
        return node

    def propose_beyond(self, configuration: Any) -> Hashable | None:
        """The person's beyond configuration from ``configuration``, else the simulated partner's."""
        kind, options = self.simulated.beyond_choices(configuration)
        if not options:
            return self.simulated.propose_beyond(configuration)
        at = (
            configuration
            if isinstance(configuration, Configuration)
            else Configuration.from_array(configuration)
        )
        node = self._ask("beyond", options, at, {"consolidation": kind == "consolidation"})
        if node is None:
            return self.simulated.propose_beyond(configuration)
        self.simulated.record_proposal(kind, node)
        return node


def human_fetch_partner(simulated: SimulatedSocialPartner, setup: PartnerSetup) -> HumanFetchPartner:
    """The partner of a Fetch run whose ``partner.kind`` is ``human`` (registered in
    :data:`hme.partners.registry.PARTNER_FACTORIES`)."""
    from hme.partners.human.service import HumanService

    service = HumanService(setup.config, setup.run_dir, setup.logger)
    return HumanFetchPartner(simulated, service, setup.knowledge)


__all__ = ["HumanFetchPartner", "describe_configuration", "fetch_knowledge", "human_fetch_partner"]
