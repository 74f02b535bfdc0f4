"""A person in the place of the maze partner (:class:`~hme.partners.maze.MazeSocialPartner`).

:class:`HumanMazePartner` answers the two questions of the maze protocol through the page, and leaves
everything else (what the partner observes, its counters, its state) to the simulated partner it wraps:

* ``propose_frontier(current)``: the person picks one of :meth:`MazeSocialPartner.frontier_choices` (the
  stepping stones reachable from the agent's cell, else the reachable terminal nodes);
* ``propose_beyond_chain(frontier)``: the person clicks a chain, cell after cell, each an oracle neighbour
  of the one before, not yet in the chain and with no agent edge from the frontier; the chain is as long as
  the partner's (``beyond_chain_length``) unless no cell fits
  (:meth:`MazeSocialPartner.beyond_chain_problem`).

When nothing could be proposed, nobody is asked (the simulated partner says None, as it would). When the
person does not answer in time, or has used up the run's cap, the simulated partner answers.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from hme.agent.goal_memory import integer_key
from hme.partners.human.broker import AnswerError, WrappedPartnerState

if TYPE_CHECKING:
    from hme.envs.maze_layouts import MazeLayout
    from hme.partners.human.service import HumanService
    from hme.partners.maze import MazeSocialPartner
    from hme.partners.registry import PartnerSetup


def maze_world(layout: MazeLayout, chain_length: int) -> dict[str, Any]:
    """What the page draws of a maze: its grid, its cells (id, row, column), their neighbours, the start."""
    rowcol = layout.cell_rowcol
    graph = layout.cell_graph
    return {
        "kind": "maze",
        "name": layout.name,
        "grid": list(layout.grid),
        "cells": [
            [int(k), int(r), int(c)] for k, (r, c) in zip(layout.cell_ids.tolist(), rowcol, strict=True)
        ],
        "neighbours": {str(int(k)): sorted(int(n) for n in graph.neighbors(int(k))) for k in graph.nodes},
        "start": int(layout.start_cell),
        "chain_length": int(chain_length),
    }


def maze_knowledge(trainer: Any) -> dict[str, Any]:
    """The page's view of a maze trainer's agent: cells it knows, how often it reached each, its chains."""
    memory = trainer.memory
    keys = memory.keys
    visits = np.asarray(memory.visits)
    scheduler = getattr(trainer, "scheduler", None)
    return {
        "episode": int(scheduler.counts.episodes) if scheduler is not None else 0,
        "known": sorted(int(k) for k in trainer.graph.nodes),
        "visits": [[int(k), int(v)] for k, v in zip(keys, visits.tolist(), strict=True)],
        "chains": [int(c) for c in trainer.env.cells],
    }


def _cell(raw: Any, what: str) -> int:
    if isinstance(raw, bool) or not isinstance(raw, int):
        raise AnswerError(400, f"{what} is a cell id (an integer), got {raw!r}")
    return raw


class HumanMazePartner(WrappedPartnerState):
    """The maze partner with a person answering its queries; see the module docstring.

    Args:
        simulated: the simulated partner (it observes the agent and answers what the person does not).
        layout: the maze.
        service: the run's human-partner service.
        knowledge: returns the page's view of the agent now (:func:`maze_knowledge`).
    """

    simulated: MazeSocialPartner
    service: HumanService

    def __init__(
        self,
        simulated: MazeSocialPartner,
        layout: MazeLayout,
        service: HumanService,
        knowledge: Callable[[], dict[str, Any]],
    ) -> None:
        self.simulated = simulated
        self.layout = layout
        self.service = service
        self.knowledge = knowledge
        self._cells = set(layout.cell_ids.tolist())
        service.broker.set_world(maze_world(layout, simulated.chain_length))

    # ------------------------------------------------------------------ the trainer's hooks

    def begin_cycle(self, show: bool = True) -> None:
        """A new cycle: a fresh wait budget; with ``show``, the page shows what the agent knows now."""
        self.service.begin_cycle(self.knowledge() if show else None)

    # ------------------------------------------------------------------ the questions

    def _record(self, agent: Mapping[str, Any], at: int) -> dict[str, Any]:
        return {
            "episode": agent["episode"],
            "at": at,
            "known": agent["known"],
            "frontier": self.simulated.stepping_stones(),
        }

    def propose_frontier(self, current: Hashable | None = None) -> int | None:
        """The person's frontier cell among the partner's choices, else the simulated partner's."""
        kind, options = self.simulated.frontier_choices(current)
        if not options:
            return self.simulated.propose_frontier(current)
        at = integer_key(self.layout.start_cell if current is None else current)
        allowed = set(options)

        def validate(raw: Any) -> int:
            cell = _cell(raw, "a frontier answer")
            if cell not in allowed:
                shown = ", ".join(map(str, options))
                raise AnswerError(
                    422, f"cell {cell} is not a frontier cell the partner could propose ({shown})"
                )
            return cell

        agent = self.knowledge()
        payload = {"at": at, "options": options, "frontier_kind": kind}
        record = {**self._record(agent, at), "choices": options}
        answer = self.service.broker.ask("frontier", payload, validate, record, agent)
        if answer is None:
            return self.simulated.propose_frontier(current)
        self.simulated.count_proposals(kind)
        return int(answer)

    def propose_beyond_chain(self, frontier: Hashable, length: int | None = None) -> list[int]:
        """The person's beyond chain from ``frontier`` (as the partner could walk it), else the partner's."""
        length = self.simulated.chain_length if length is None else length
        allowed = self.simulated.beyond_allowed(frontier)
        neighbours = set(self.layout.cell_graph.neighbors(integer_key(frontier)))
        first = [cell for cell in allowed if cell in neighbours]
        if not first:
            return self.simulated.propose_beyond_chain(frontier, length)
        origin = integer_key(frontier)

        def validate(raw: Any) -> list[int]:
            if not isinstance(raw, list):
                raise AnswerError(400, f"a beyond answer is a list of cell ids, got {raw!r}")
            chain = [_cell(cell, "each cell of a beyond chain") for cell in raw]
            strangers = [cell for cell in chain if cell not in self._cells]
            if strangers:
                raise AnswerError(422, f"cell {strangers[0]} is not a cell of the maze {self.layout.name!r}")
            problem = self.simulated.beyond_chain_problem(origin, chain, length)
            if problem is not None:
                raise AnswerError(422, problem)
            return chain

        agent = self.knowledge()
        payload = {"at": origin, "frontier": origin, "allowed": allowed, "options": first, "length": length}
        answer = self.service.broker.ask("beyond", payload, validate, self._record(agent, origin), agent)
        if answer is None:
            return self.simulated.propose_beyond_chain(frontier, length)
        self.simulated.count_proposals("beyond", len(answer))
        return list(answer)


def human_maze_partner(simulated: MazeSocialPartner, setup: PartnerSetup) -> HumanMazePartner:
    """The partner of a maze run whose ``partner.kind`` is ``human`` (registered in
    :data:`hme.partners.registry.PARTNER_FACTORIES`); ``setup.world`` is the run's maze layout."""
    from hme.envs.maze_layouts import MazeLayout
    from hme.partners.human.service import HumanService

    if not isinstance(setup.world, MazeLayout):
        raise TypeError(f"a human maze partner needs the run's MazeLayout as setup.world: {setup.world!r}")
    service = HumanService(setup.config, setup.run_dir, setup.logger)
    return HumanMazePartner(simulated, setup.world, service, setup.knowledge)


__all__ = ["HumanMazePartner", "human_maze_partner", "maze_knowledge", "maze_world"]
