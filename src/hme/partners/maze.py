"""The maze social partner (paper A.1; HMEpp ``Teacher``, strategy 4 "Frontier and n Beyonds").

The partner knows the maze's cell graph (its oracle :class:`~hme.goals.spaces.GoalSpace`, 4-neighbour
cells, both directions; docs/mazes.md §2.1) and watches the agent's semantic graph. Unlike the Fetch partner
(:class:`~hme.partners.simulated.SimulatedSocialPartner`, whose stepping stones are defined on reached
*goals*),
the maze partner reads the agent's *edges* (docs/mazes.md §2.3):

* **Stepping stone**: an agent node with an oracle neighbour ``n`` and no agent edge ``node -> n``.
* **Terminal node**: an agent node that is no node's predecessor on the safest-path tree from the start.
* ``propose_frontier(current)``: uniform over the stepping stones reachable (along agent edges) from the
  agent's current node; if there are none, uniform over the reachable terminal nodes; else None.
* ``propose_beyond_chain(frontier)``: up to ``chain_length`` cells walking the oracle graph from the
  frontier; each step picks a random oracle neighbour of the current chain cell that is not in the chain
  and has no agent edge **from the frontier** (HMEpp's ``sample_many_from_frontier``; the check against
  the frontier rather than the current cell is the authors' quirk, kept for fidelity).
* ``propose_beyond(cell)``: one oracle neighbour of ``cell`` with no agent edge from ``cell``.

The partner stops (``finished``) once every cell is an agent node. What it sees of the agent is a snapshot
taken by :meth:`MazeSocialPartner.observe_graph` (plain arrays: known cells, agent adjacency, terminals),
so its state is its own and checkpoints exactly.
"""

from __future__ import annotations

import copy
from collections.abc import Hashable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.sparse import csr_array
from scipy.sparse.csgraph import breadth_first_order

from hme.agent.goal_memory import integer_key
from hme.goals.spaces import GoalSpace
from hme.partners.protocol import PartnerHooks

if TYPE_CHECKING:
    from hme.agent.semantic_graph import SemanticGraph
    from hme.envs.maze_layouts import MazeLayout

BEYOND_CHAIN_LENGTH = 10
"""HMEpp ``sample_many_from_frontier(frontier, 10)``."""

STATE_VERSION = 1


def maze_goal_space(layout: MazeLayout) -> GoalSpace:
    """The partner's knowledge of a maze: its cells (integer ids 1..N) and their 4-neighbour edges."""
    return GoalSpace.from_networkx(layout.cell_graph, name=f"maze-{layout.name}")


class MazeSocialPartner(PartnerHooks):
    """The maze partner of HMEpp strategy 4, implementing :class:`~hme.partners.protocol.SocialPartner`.

    Args:
        goal_space: an integer goal space over cell ids (:func:`maze_goal_space`).
        rng: the partner's own generator (seeded from the run's seed).
        start: the start cell, root of the safest-path tree that defines terminal nodes.
        chain_length: most beyond cells per chain.
        stop_when_covered: propose no frontier once every cell is an agent node (HMEpp: p = 0 for good).
    """

    def __init__(
        self,
        goal_space: GoalSpace,
        rng: np.random.Generator,
        *,
        start: int = 1,
        chain_length: int = BEYOND_CHAIN_LENGTH,
        stop_when_covered: bool = True,
    ) -> None:
        if not isinstance(goal_space, GoalSpace) or goal_space.kind != "integer":
            raise TypeError(f"goal_space must be an integer GoalSpace over cell ids, got {goal_space!r}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if isinstance(chain_length, bool) or not isinstance(chain_length, int) or chain_length < 1:
            raise ValueError(f"chain_length must be a positive integer, got {chain_length!r}")
        self.goal_space = goal_space
        self.rng = rng
        self.chain_length = chain_length
        self.stop_when_covered = bool(stop_when_covered)
        self.start = self._index(start, "start")
        n = goal_space.n_nodes
        ptr, successors = goal_space.successor_table
        self._oracle = np.zeros((n, n), dtype=bool)
        self._oracle[np.repeat(np.arange(n), np.diff(ptr)), successors] = True
        self._known = np.zeros(n, dtype=bool)
        self._agent = np.zeros((n, n), dtype=bool)
        self._terminal = np.zeros(n, dtype=bool)
        self._proposals = {"frontier": 0, "terminal": 0, "beyond": 0}
        self._refusals = {"frontier": 0, "beyond": 0}

    @classmethod
    def for_layout(cls, layout: MazeLayout, rng: np.random.Generator, **kwargs: Any) -> MazeSocialPartner:
        """A partner that knows ``layout``'s cell graph."""
        return cls(maze_goal_space(layout), rng, start=layout.start_cell, **kwargs)

    # the agent's model --------------------------------------------------------------------------

    def _index(self, cell: Hashable, what: str) -> int:
        found = self.goal_space.indices(np.asarray([cell]))
        if found[0] < 0:
            raise ValueError(f"{what} {cell!r} is not a cell of {self.goal_space.name!r}")
        return int(found[0])

    def _indices(self, cells: Sequence[Hashable] | np.ndarray) -> np.ndarray:
        found = self.goal_space.indices(
            np.asarray(list(cells) if not isinstance(cells, np.ndarray) else cells)
        )
        return found[found >= 0]

    def observe(self, configurations: Any) -> int:
        """Mark cells (ids) as known agent nodes; return how many were new. Non-cells are ignored."""
        found = self._indices(np.asarray(configurations, dtype=np.int64).ravel())
        new = np.unique(found[~self._known[found]])
        self._known[new] = True
        return int(new.size)

    def observe_graph(self, graph: SemanticGraph[int]) -> int:
        """Take a snapshot of the agent's semantic graph (nodes, edges, terminal nodes); return new nodes."""
        new = self.observe(np.asarray(graph.nodes, dtype=np.int64))
        pairs, _, _ = graph.edges()
        self._agent[:] = False
        if pairs:
            edges = self._indices_pairs(pairs)
            self._agent[edges[:, 0], edges[:, 1]] = True
        self._terminal[:] = False
        start_key = integer_key(self.goal_space.node(self.start))
        predecessors = graph.safest_predecessors(start_key)
        parents = self._indices(np.asarray(list(predecessors.values()), dtype=np.int64))
        self._terminal[self._known] = True
        self._terminal[parents] = False
        return new

    def _indices_pairs(self, pairs: Sequence[tuple[Hashable, Hashable]]) -> np.ndarray:
        flat = self.goal_space.indices(np.asarray(pairs, dtype=np.int64).ravel()).reshape(-1, 2)
        return flat[(flat >= 0).all(axis=1)]

    @property
    def n_known(self) -> int:
        return int(self._known.sum())

    @property
    def finished(self) -> bool:
        """Every cell is an agent node: the partner stops (HMEpp sets p = 0 for good)."""
        return bool(self._known.all())

    def _stepping_stone_mask(self) -> np.ndarray:
        return self._known & (self._oracle & ~self._agent).any(axis=1)

    def _reachable_mask(self, current: Hashable | None) -> np.ndarray:
        index = self.start if current is None else self._index(current, "current cell")
        mask = np.zeros(self.goal_space.n_nodes, dtype=bool)
        if not self._known[index]:
            return mask
        order = breadth_first_order(csr_array(self._agent), index, directed=True, return_predecessors=False)
        mask[order] = True
        return mask

    def _keys(self, mask: np.ndarray) -> list[int]:
        return [integer_key(self.goal_space.node(i)) for i in np.flatnonzero(mask)]

    def stepping_stones(self, current: Hashable | None = None) -> list[int]:
        """Stepping stones (cell ids, increasing), all of them or those reachable from ``current``."""
        mask = self._stepping_stone_mask()
        return self._keys(mask if current is None else mask & self._reachable_mask(current))

    def terminal_nodes(self) -> list[int]:
        """Agent nodes that are leaves of the safest-path tree from the start (at the last snapshot)."""
        return self._keys(self._terminal)

    # proposals ----------------------------------------------------------------------------------

    def _pick(self, mask: np.ndarray) -> int:
        candidates = np.flatnonzero(mask)
        return integer_key(self.goal_space.node(int(candidates[self.rng.integers(candidates.size)])))

    def propose_frontier(self, current: Hashable | None = None) -> int | None:
        """A stepping stone reachable from ``current`` (default: the start cell), else a reachable terminal
        node, uniformly; None when there is neither, or when the partner is finished and stops then."""
        if self.finished and self.stop_when_covered:
            self._refusals["frontier"] += 1
            return None
        reachable = self._reachable_mask(current)
        stones = reachable & self._stepping_stone_mask()
        if stones.any():
            self._proposals["frontier"] += 1
            return self._pick(stones)
        terminals = reachable & self._terminal
        if terminals.any():
            self._proposals["terminal"] += 1
            return self._pick(terminals)
        self._refusals["frontier"] += 1
        return None

    def propose_beyond(self, configuration: Any) -> int | None:
        """One oracle neighbour of the cell ``configuration`` that has no agent edge from it; else None."""
        index = self._index(configuration, "cell")
        candidates = self._oracle[index] & ~self._agent[index]
        if not candidates.any():
            self._refusals["beyond"] += 1
            return None
        self._proposals["beyond"] += 1
        return self._pick(candidates)

    def propose_beyond_chain(self, frontier: Hashable, length: int | None = None) -> list[int]:
        """Up to ``length`` (default ``chain_length``) beyond cells, walking the oracle from ``frontier``.

        Each step: a random oracle neighbour of the last chain cell, not already in the chain (the frontier
        counts as in it), with no agent edge from the *frontier*. The walk stops early when no cell fits.
        """
        length = self.chain_length if length is None else length
        if isinstance(length, bool) or not isinstance(length, int) or length < 1:
            raise ValueError(f"length must be a positive integer, got {length!r}")
        origin = self._index(frontier, "frontier")
        allowed = ~self._agent[origin]
        allowed[origin] = False
        chain: list[int] = []
        current = origin
        for _ in range(length):
            candidates = self._oracle[current] & allowed
            if not candidates.any():
                break
            indices = np.flatnonzero(candidates)
            current = int(indices[self.rng.integers(indices.size)])
            allowed[current] = False
            chain.append(integer_key(self.goal_space.node(current)))
        if chain:
            self._proposals["beyond"] += len(chain)
        else:
            self._refusals["beyond"] += 1
        return chain

    # what the partner may propose (a person answering in its place picks among these) ---------

    def frontier_choices(self, current: Hashable | None = None) -> tuple[str, list[int]]:
        """The cells :meth:`propose_frontier` draws from and their kind: ``("frontier", stepping stones)``,
        ``("terminal", terminal nodes)`` or ``("none", [])``."""
        if self.finished and self.stop_when_covered:
            return "none", []
        reachable = self._reachable_mask(current)
        stones = reachable & self._stepping_stone_mask()
        if stones.any():
            return "frontier", self._keys(stones)
        terminals = reachable & self._terminal
        if terminals.any():
            return "terminal", self._keys(terminals)
        return "none", []

    def beyond_allowed(self, frontier: Hashable) -> list[int]:
        """Cells a beyond chain from ``frontier`` may visit: no agent edge from the frontier, not itself."""
        origin = self._index(frontier, "frontier")
        allowed = ~self._agent[origin]
        allowed[origin] = False
        return self._keys(allowed)

    def beyond_chain_problem(
        self, frontier: Hashable, chain: Sequence[int], length: int | None = None
    ) -> str | None:
        """Why :meth:`propose_beyond_chain` could not return ``chain`` from ``frontier`` (None: it could).

        Each cell must be an oracle neighbour of the one before (the frontier first), allowed
        (:meth:`beyond_allowed`) and new to the chain; a chain shorter than ``length`` must end where no
        cell fits."""
        length = self.chain_length if length is None else length
        if not 1 <= len(chain) <= length:
            return f"a beyond chain has 1 to {length} cells, got {len(chain)}"
        origin = self._index(frontier, "frontier")
        allowed = ~self._agent[origin]
        allowed[origin] = False
        current = origin
        for step, cell in enumerate(chain):
            found = self.goal_space.indices(np.asarray([cell]))
            if found[0] < 0:
                return f"cell {cell!r} is not a cell of {self.goal_space.name!r}"
            index = int(found[0])
            before = self.goal_space.node(current)
            if not self._oracle[current, index]:
                return f"cell {cell} is not next to cell {before} (step {step + 1})"
            if not allowed[index]:
                in_chain = index == origin or cell in chain[:step]
                why = "is in the chain already" if in_chain else f"has an agent edge from frontier {frontier}"
                return f"cell {cell} {why} (step {step + 1})"
            allowed[index] = False
            current = index
        if len(chain) < length:
            more = self._keys(self._oracle[current] & allowed)
            if more:
                return (
                    f"the chain can go on from cell {chain[-1]} (to {', '.join(map(str, more))}); "
                    f"give {length} cells or stop where none fits"
                )
        return None

    def count_proposals(self, kind: str, n: int = 1) -> None:
        """Count ``n`` goals of ``kind`` (frontier, terminal, beyond) proposed in this partner's place."""
        if kind not in self._proposals:
            raise ValueError(f"kind must be one of {', '.join(self._proposals)}, got {kind!r}")
        self._proposals[kind] += int(n)

    # bookkeeping -------------------------------------------------------------------------------

    def counters(self) -> dict[str, int]:
        """``frontier_proposals`` (stepping stones), ``terminal_proposals``, ``beyond_proposals``,
        ``frontier_none``, ``beyond_none``, ``known_cells``, ``stepping_stones``, ``terminal_nodes``."""
        out = {f"{kind}_proposals": n for kind, n in self._proposals.items()}
        out.update({f"{kind}_none": n for kind, n in self._refusals.items()})
        out["known_cells"] = self.n_known
        out["stepping_stones"] = int(self._stepping_stone_mask().sum())
        out["terminal_nodes"] = int(self._terminal.sum())
        return out

    def state_dict(self) -> dict[str, Any]:
        """Snapshot, counters and generator state as numpy / plain values."""
        return {
            "version": STATE_VERSION,
            "goal_space": {"name": self.goal_space.name, "fingerprint": self.goal_space.fingerprint},
            "chain_length": self.chain_length,
            "start": self.start,
            "known": self._known.copy(),
            "agent_edges": np.argwhere(self._agent).astype(np.int64),
            "terminal": self._terminal.copy(),
            "proposals": dict(self._proposals),
            "refusals": dict(self._refusals),
            "rng": copy.deepcopy(self.rng.bit_generator.state),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a :meth:`state_dict` of a partner on the same maze with the same options."""
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"maze partner state version {state.get('version')!r}, expected {STATE_VERSION}")
        if state["goal_space"]["fingerprint"] != self.goal_space.fingerprint:
            raise ValueError(
                f"maze partner state is for {state['goal_space']['name']!r}, not {self.goal_space.name!r}"
            )
        options = (("chain_length", self.chain_length), ("start", self.start))
        for option, mine in options:
            if state[option] != mine:
                raise ValueError(f"maze partner state has {option}={state[option]!r}, this partner {mine!r}")
        n = self.goal_space.n_nodes
        self._known = np.asarray(state["known"], dtype=bool).copy()
        self._terminal = np.asarray(state["terminal"], dtype=bool).copy()
        if self._known.shape != (n,) or self._terminal.shape != (n,):
            raise ValueError(f"maze partner state: known/terminal must have shape ({n},)")
        self._agent = np.zeros((n, n), dtype=bool)
        edges = np.asarray(state["agent_edges"], dtype=np.int64).reshape(-1, 2)
        self._agent[edges[:, 0], edges[:, 1]] = True
        self._proposals = {kind: int(v) for kind, v in state["proposals"].items()}
        self._refusals = {kind: int(v) for kind, v in state["refusals"].items()}
        self.rng.bit_generator.state = copy.deepcopy(state["rng"])

    def __repr__(self) -> str:
        return (
            f"MazeSocialPartner({self.goal_space.name!r}, known={self.n_known}/{self.goal_space.n_nodes}, "
            f"stepping_stones={int(self._stepping_stone_mask().sum())})"
        )


__all__ = ["BEYOND_CHAIN_LENGTH", "MazeSocialPartner", "maze_goal_space"]
