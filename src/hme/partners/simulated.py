"""The simulated, graph-based social partner (the contract is :mod:`hme.partners.protocol`).

A social partner (paper §3.2, A.2, Algorithm 2) watches which goals the agent reaches and, when asked,
proposes a *frontier* goal (a goal the agent already reached, from which it can go further) and then a
*beyond* goal (a goal adjacent to where the agent is, that it has not reached yet).

:class:`SimulatedSocialPartner` does this on any :class:`~hme.goals.spaces.GoalSpace`: the Fetch
``oracle`` / ``minimal`` configuration graphs or a maze's cell graph.

* **Reached**: goal-space nodes the agent was observed to reach (stably, as decided by the caller).
* **Stepping stone**: a reached node with at least one successor that is not reached.
* ``propose_frontier()``: uniform over reached stepping stones (the paper, ``frontier="stepping_stones"``)
  or over all reached nodes (the authors' code, ``frontier="all_reached"``); None when there is none.
* ``propose_beyond(c)``: uniform over the unreached successors of ``c``; if every successor is reached,
  uniform over them (a *consolidation* goal); None if ``c`` is not a node or has no successor.
"""

from __future__ import annotations

import copy
from collections.abc import Hashable, Mapping
from typing import Any

import numpy as np

from hme.goals.evaluation import CLASS_NAMES, classify_codes
from hme.goals.spaces import GoalSpace, ragged_gather
from hme.partners.protocol import PartnerHooks

FRONTIER_MODES = ("stepping_stones", "all_reached")
"""``stepping_stones``: the paper's frontier. ``all_reached``: the authors' code (any known node)."""

PROPOSAL_KINDS = ("frontier", "beyond", "consolidation")
OTHER_CLASS = "other"
"""Counter label of proposed goals outside every evaluation class."""

STATE_VERSION = 1


class SimulatedSocialPartner(PartnerHooks):
    """The hand-coded partner of the paper, on any goal space.

    Args:
        goal_space: the goals the partner knows and how they connect.
        rng: the partner's own random generator (seeded from the run's seed).
        frontier: one of :data:`FRONTIER_MODES`.
        count_classes: count proposals per evaluation class; defaults to True for configuration
            spaces and must be False for other spaces (mazes).
    """

    def __init__(
        self,
        goal_space: GoalSpace,
        rng: np.random.Generator,
        *,
        frontier: str = "stepping_stones",
        count_classes: bool | None = None,
    ) -> None:
        if not isinstance(goal_space, GoalSpace):
            raise TypeError(f"goal_space must be a GoalSpace, got {type(goal_space).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if frontier not in FRONTIER_MODES:
            raise ValueError(f"frontier must be one of {FRONTIER_MODES}, got {frontier!r}")
        is_configuration = goal_space.kind == "configuration"
        if count_classes is None:
            count_classes = is_configuration
        if count_classes and not is_configuration:
            raise ValueError(
                f"count_classes needs a configuration goal space; "
                f"{goal_space.name!r} holds {goal_space.kind} nodes"
            )
        self.goal_space = goal_space
        self.rng = rng
        self.frontier_mode = frontier
        self.count_classes = bool(count_classes)
        n_nodes = goal_space.n_nodes
        self._out_degree = goal_space.out_degrees()
        self._reached = np.zeros(n_nodes, dtype=bool)
        self._unreached_successors = self._out_degree.copy()
        # class id per node; the last counter slot holds goals outside every class
        codes, n_blocks = goal_space.codes, goal_space.n_blocks
        if self.count_classes and codes is not None and n_blocks is not None:  # a configuration space
            ids = classify_codes(codes, n_blocks).astype(np.int64)
            self._node_class = np.where(ids < 0, len(CLASS_NAMES), ids)
        else:
            self._node_class = np.zeros(n_nodes, dtype=np.int64)
        self._proposals = {kind: np.zeros(len(CLASS_NAMES) + 1, dtype=np.int64) for kind in PROPOSAL_KINDS}
        self._refusals = {"frontier": 0, "beyond": 0}

    # the agent's model --------------------------------------------------------------------------

    def observe(self, configurations: Any) -> int:
        """Mark the goal-space nodes among ``configurations`` as reached; return how many are new.

        For a configuration space: a (k, D) or (D,) ±1 array, or Configuration objects; otherwise a
        sequence of node keys. Items that are not nodes of the goal space are ignored.
        """
        indices = self.goal_space.indices(configurations)
        indices = indices[indices >= 0]
        new = np.unique(indices[~self._reached[indices]])
        if new.size == 0:
            return 0
        self._reached[new] = True
        ptr, pred = self.goal_space.predecessor_table
        affected = ragged_gather(ptr, pred, new)
        self._unreached_successors -= np.bincount(affected, minlength=self.goal_space.n_nodes)
        return int(new.size)

    @property
    def n_reached(self) -> int:
        return int(self._reached.sum())

    def _stepping_stone_mask(self) -> np.ndarray:
        return self._reached & (self._unreached_successors > 0)

    @property
    def n_stepping_stones(self) -> int:
        return int(self._stepping_stone_mask().sum())

    def reached_nodes(self) -> list[Hashable]:
        return [self.goal_space.node(i) for i in np.flatnonzero(self._reached)]

    def stepping_stones(self) -> list[Hashable]:
        """Reached nodes with at least one unreached successor, in node order."""
        return [self.goal_space.node(i) for i in np.flatnonzero(self._stepping_stone_mask())]

    def is_reached(self, item: Any) -> bool:
        index = self.goal_space.indices([item] if self.goal_space.kind == "generic" else item)
        return bool(index[0] >= 0 and self._reached[index[0]])

    # proposals ----------------------------------------------------------------------------------

    def _pick(self, candidates: np.ndarray, kind: str) -> Hashable:
        index = int(candidates[self.rng.integers(candidates.size)])
        self._proposals[kind][self._node_class[index]] += 1
        return self.goal_space.node(index)

    def propose_frontier(self) -> Hashable | None:
        """A reached stepping stone (or any reached node with ``frontier="all_reached"``), uniformly."""
        mask = self._reached if self.frontier_mode == "all_reached" else self._stepping_stone_mask()
        candidates = np.flatnonzero(mask)
        if candidates.size == 0:
            self._refusals["frontier"] += 1
            return None
        return self._pick(candidates, "frontier")

    def propose_beyond(self, configuration: Any) -> Hashable | None:
        """An unreached successor of ``configuration``, else a reached one (consolidation), else None."""
        space = self.goal_space
        found = space.indices([configuration] if space.kind == "generic" else configuration)
        if found.size != 1:
            raise ValueError(f"propose_beyond takes one configuration, got {found.size}")
        if found[0] < 0:
            self._refusals["beyond"] += 1
            return None
        successors = space.successor_indices(int(found[0]))
        unreached = successors[~self._reached[successors]]
        if unreached.size:
            return self._pick(unreached, "beyond")
        if successors.size:
            return self._pick(successors, "consolidation")
        self._refusals["beyond"] += 1
        return None

    # what the partner may propose (a person answering in its place picks among these) ---------

    def frontier_choices(self) -> list[Hashable]:
        """The nodes :meth:`propose_frontier` draws from (node order); empty when it would return None."""
        mask = self._reached if self.frontier_mode == "all_reached" else self._stepping_stone_mask()
        return [self.goal_space.node(i) for i in np.flatnonzero(mask)]

    def beyond_choices(self, configuration: Any) -> tuple[str, list[Hashable]]:
        """What :meth:`propose_beyond` draws from: ``("beyond", unreached successors)``,
        ``("consolidation", successors)`` or ``("none", [])``."""
        space = self.goal_space
        found = space.indices([configuration] if space.kind == "generic" else configuration)
        if found.size != 1:
            raise ValueError(f"beyond_choices takes one configuration, got {found.size}")
        if found[0] < 0:
            return "none", []
        successors = space.successor_indices(int(found[0]))
        unreached = successors[~self._reached[successors]]
        if unreached.size:
            return "beyond", [space.node(int(i)) for i in np.sort(unreached)]
        if successors.size:
            return "consolidation", [space.node(int(i)) for i in np.sort(successors)]
        return "none", []

    def record_proposal(self, kind: str, node: Hashable) -> None:
        """Count ``node`` as a goal of ``kind`` (a ``PROPOSAL_KINDS``) proposed in this partner's place."""
        if kind not in self._proposals:
            raise ValueError(f"kind must be one of {', '.join(PROPOSAL_KINDS)}, got {kind!r}")
        index = self.goal_space.index(node)
        self._proposals[kind][self._node_class[index]] += 1

    # bookkeeping -------------------------------------------------------------------------------

    def counters(self) -> dict[str, int]:
        """Totals (``frontier_proposals``, ``beyond_proposals``, ``consolidation_proposals``,
        ``frontier_none``, ``beyond_none``, ``reached_nodes``, ``stepping_stones``) and, when counting
        classes, per-class counts such as ``beyond_S3`` (``*_other``: goals outside every class).
        """
        out = {f"{kind}_proposals": int(self._proposals[kind].sum()) for kind in PROPOSAL_KINDS}
        out.update({f"{kind}_none": count for kind, count in self._refusals.items()})
        out["reached_nodes"] = self.n_reached
        out["stepping_stones"] = self.n_stepping_stones
        if self.count_classes:
            labels = (*CLASS_NAMES, OTHER_CLASS)
            for kind in PROPOSAL_KINDS:
                out.update(
                    {
                        f"{kind}_{label}": int(n)
                        for label, n in zip(labels, self._proposals[kind], strict=True)
                    }
                )
        return out

    def state_dict(self) -> dict[str, Any]:
        return {
            "version": STATE_VERSION,
            "goal_space": {"name": self.goal_space.name, "fingerprint": self.goal_space.fingerprint},
            "frontier": self.frontier_mode,
            "count_classes": self.count_classes,
            "reached": np.flatnonzero(self._reached).astype(np.int64),
            "proposals": {kind: counts.copy() for kind, counts in self._proposals.items()},
            "refusals": dict(self._refusals),
            "rng": copy.deepcopy(self.rng.bit_generator.state),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a state of a partner on the same goal space with the same options."""
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"partner state version {state.get('version')!r}, expected {STATE_VERSION}")
        space = state["goal_space"]
        if space["fingerprint"] != self.goal_space.fingerprint:
            raise ValueError(
                f"partner state is for goal space {space['name']!r} ({space['fingerprint'][:12]}), "
                f"not {self.goal_space.name!r} ({self.goal_space.fingerprint[:12]})"
            )
        for option, mine in (("frontier", self.frontier_mode), ("count_classes", self.count_classes)):
            if state[option] != mine:
                raise ValueError(f"partner state has {option}={state[option]!r}, this partner {mine!r}")
        rng_state = state["rng"]
        if rng_state["bit_generator"] != self.rng.bit_generator.state["bit_generator"]:
            raise ValueError(
                f"partner state uses a {rng_state['bit_generator']} generator, "
                f"this partner a {self.rng.bit_generator.state['bit_generator']}"
            )
        reached = np.zeros(self.goal_space.n_nodes, dtype=bool)
        reached[np.asarray(state["reached"], dtype=np.int64)] = True
        self._reached = reached
        ptr, successors = self.goal_space.successor_table
        owner = np.repeat(np.arange(self.goal_space.n_nodes), np.diff(ptr))
        self._unreached_successors = np.bincount(
            owner, weights=~reached[successors], minlength=self.goal_space.n_nodes
        ).astype(np.int64)
        self._proposals = {
            kind: np.array(state["proposals"][kind], dtype=np.int64) for kind in PROPOSAL_KINDS
        }
        self._refusals = {kind: int(n) for kind, n in state["refusals"].items()}
        self.rng.bit_generator.state = copy.deepcopy(rng_state)

    def __repr__(self) -> str:
        return (
            f"SimulatedSocialPartner({self.goal_space!r}, frontier={self.frontier_mode!r}, "
            f"reached={self.n_reached}, stepping_stones={self.n_stepping_stones})"
        )


__all__ = ["FRONTIER_MODES", "OTHER_CLASS", "SimulatedSocialPartner"]
