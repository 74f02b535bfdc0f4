"""The agent's semantic graph and path planner (GANGSTR; paper §3.3, Algorithm 1, Table 4).

Nodes are configurations (Fetch) or cells (mazes) the agent reached stably, identified by a hashable key. A
directed edge u -> v carries the agent's estimated success rate (SR) of going from u to v in one rollout,
an exponential moving average of rollout outcomes. The planner turns a long-term goal into a path of
sub-goals, either the safest path (maximal product of SRs) or one of the k paths with fewest hops.

Edge rules (docs/authors_code.md §3.2, GANGSTR ``AgentNetwork.update``; the same in the maze code,
docs/mazes.md §2.2), applied by :meth:`SemanticGraph.update_from_rollouts` to every rollout that ended stably,
with start = first achieved configuration, end = last achieved configuration, goal = the rollout's goal:

1. Create the nodes start and end (in that order, rollout by rollout).
2. If the goal is a node (after rule 1, so a goal reached for the first time counts), goal != start, and the
   rollout may make a goal edge (mazes: not a failed beyond rollout): create start -> goal with SR = prior
   (0.5) if missing, then update it: SR <- SR + rate * (success - SR), rate 0.01.
3. If end != goal, start != end and there is no edge start -> end: create it with SR = prior, without
   update (an "unintended" outcome). An existing start -> end edge is left unchanged.

A batch is applied as a whole: rule 1 for every rollout, then rule 2, then rule 3. The resulting SRs equal
those of the authors' rollout-by-rollout loop (rule 3 only ever creates edges at the prior, which rule 2
would create too); the one difference is that a goal counts as known when any rollout of the batch reached
it, not only an earlier one, which makes the result independent of the order of rollouts within a batch.

Not implemented (GANGSTR code options the paper does not describe): ``one_object_edge`` (edges only between
configurations whose changed predicates share an object) and ``unordered_edge`` (one SR shared by all
permutation-equivalent edges). The authors' HME code builds no edges at all (docs/authors_code.md §0.3,
§3.1): the ``-authors-code`` presets pursue goals directly and do not use this planner.

Edge weight = -log(clamp(SR, eps, 1 - eps)) with eps the float64 machine epsilon, as GANGSTR.

Implementation: nodes, edges and SRs live in arrays (edges in creation order), mirrored in a networkx
``DiGraph`` used for the hop-count searches (``shortest_simple_paths``) and graph queries. The safest path
uses scipy's compiled Dijkstra on a CSR matrix built from the edge arrays (much faster than networkx's on
graphs of thousands of nodes; docs/agent.md has the numbers); one single-source run per start is cached
until an SR or the graph changes, so evaluating every goal from one start costs one Dijkstra.
"""

from __future__ import annotations

import itertools
from collections.abc import Hashable, Sequence
from typing import Any, Generic, NamedTuple

import networkx as nx
import numpy as np
from scipy.sparse import csr_array
from scipy.sparse.csgraph import dijkstra

from hme.agent.goal_memory import KeyT, as_key_list

EDGE_PRIOR = 0.5
"""SR of a new edge (Table 4, ``edge_prior``)."""
EDGE_EMA_RATE = 0.01
"""EMA coefficient of the edge SR (Table 4, alpha_EMA)."""
SHORTEST_PATHS_K = 5
"""Number of shortest paths to sample from (Table 4)."""
SHORTEST_RATIO = 0.5
"""Probability of planning with one of the k shortest paths rather than the safest (Table 4; GANGSTR
``rollout_distance_ratio``)."""
MAX_PATH_NODES = 10
"""Longest planned path, start included (paper; GANGSTR ``max_path_len``); mazes use 100 (docs/mazes.md
§2.4)."""
SHORTEST_CUTOFF = 10
"""The k-shortest search keeps only paths of fewer than this many nodes (GANGSTR ``k_shortest_path``)."""
SR_EPS = float(np.finfo(np.float64).eps)
"""SRs are clamped to [eps, 1 - eps] before the log (GANGSTR)."""

STATE_VERSION = 1
_SAFEST_CACHE_SIZE = 256
_SHORTEST_CACHE_SIZE = 4096

Path = list[Hashable]


class GraphUpdate(NamedTuple):
    """What one :meth:`SemanticGraph.update_from_rollouts` call changed."""

    new_nodes: int
    new_edges: int
    updated_edges: int


def edge_weight(sr: np.ndarray | float, eps: float = SR_EPS) -> np.ndarray:
    """Dijkstra weight -log(clamp(SR, eps, 1 - eps)) of edges with success rate ``sr``."""
    return -np.log(np.clip(np.asarray(sr, dtype=np.float64), eps, 1.0 - eps))


def cap_path(path: list[KeyT], max_nodes: int) -> list[KeyT]:
    """Cap a path at ``max_nodes`` nodes: keep the start and the last ``max_nodes - 1`` nodes (GANGSTR).

    The goal is always kept; the dropped nodes are the first sub-goals after the start.
    """
    if max_nodes < 2:
        raise ValueError(f"max_nodes must be at least 2 (start and goal), got {max_nodes}")
    if len(path) <= max_nodes:
        return list(path)
    return [path[0], *path[len(path) - (max_nodes - 1) :]]


class SemanticGraph(Generic[KeyT]):
    """Directed graph of known configurations with EMA edge success rates, and the GANGSTR path planner.

    Args:
        prior: SR of a new edge.
        ema_rate: EMA coefficient of the edge SR.
        sr_eps: SRs are clamped to [sr_eps, 1 - sr_eps] before taking -log.

    Paths are lists of node keys from the start to the goal, both included; the sub-goals to pursue are
    ``path[1:]``. A path from a node to itself is ``[node]``. Planning methods return ``None`` when the
    start or the goal is not a node or no path exists; the caller then makes one direct attempt at the
    goal, as GANGSTR.
    """

    def __init__(
        self, prior: float = EDGE_PRIOR, ema_rate: float = EDGE_EMA_RATE, sr_eps: float = SR_EPS
    ) -> None:
        self._reset(prior, ema_rate, sr_eps)

    def _reset(self, prior: float, ema_rate: float, sr_eps: float) -> None:
        """Check and set the hyper-parameters, and empty the graph."""
        if not 0.0 <= prior <= 1.0:
            raise ValueError(f"prior must be in [0, 1], got {prior!r}")
        if not 0.0 < ema_rate <= 1.0:
            raise ValueError(f"ema_rate must be in (0, 1], got {ema_rate!r}")
        if not 0.0 < sr_eps < 0.5:
            raise ValueError(f"sr_eps must be in (0, 0.5), got {sr_eps!r}")
        self.prior = float(prior)
        self.ema_rate = float(ema_rate)
        self.sr_eps = float(sr_eps)
        self._graph = nx.DiGraph()
        self._nodes: list[KeyT] = []
        self._node_index: dict[KeyT, int] = {}
        self._edge_index: dict[tuple[KeyT, KeyT], int] = {}
        self._edge_src = np.zeros(0, dtype=np.int64)  # node index of each edge's start, creation order
        self._edge_dst = np.zeros(0, dtype=np.int64)
        self._sr = np.zeros(0, dtype=np.float64)
        self._n_updates = np.zeros(0, dtype=np.int64)
        self._csr: csr_array | None = None
        self._safest_cache: dict[int, np.ndarray] = {}
        self._shortest_cache: dict[tuple[KeyT, KeyT, int, int | None], list[list[KeyT]]] = {}

    # ------------------------------------------------------------------ queries

    @property
    def n_nodes(self) -> int:
        return len(self._nodes)

    @property
    def n_edges(self) -> int:
        return self._sr.size

    def __len__(self) -> int:
        return len(self._nodes)

    def __contains__(self, key: object) -> bool:
        return key in self._node_index

    @property
    def nodes(self) -> list[KeyT]:
        """Node keys in insertion order (a copy)."""
        return list(self._nodes)

    @property
    def nx_graph(self) -> nx.DiGraph:
        """The underlying networkx graph (edge attribute ``weight`` = -log SR). Read it, do not modify it."""
        return self._graph

    def has_node(self, key: KeyT) -> bool:
        return key in self._node_index

    def has_edge(self, start: KeyT, end: KeyT) -> bool:
        return (start, end) in self._edge_index

    def contains(self, keys: Sequence[KeyT] | np.ndarray) -> np.ndarray:
        """Boolean membership of each key, shape ``(len(keys),)``."""
        index = self._node_index
        return np.array([k in index for k in as_key_list(keys)], dtype=bool)

    def edge_sr(self, start: KeyT, end: KeyT) -> float:
        """Success rate of the edge start -> end. Raises ``KeyError`` if there is no such edge."""
        try:
            return float(self._sr[self._edge_index[(start, end)]])
        except KeyError:
            raise KeyError(f"no edge {start!r} -> {end!r} in the semantic graph") from None

    def edges(self) -> tuple[list[tuple[KeyT, KeyT]], np.ndarray, np.ndarray]:
        """All edges in creation order: (list of (start, end), SR array, number of updates array)."""
        pairs = [
            (self._nodes[s], self._nodes[d])
            for s, d in zip(self._edge_src.tolist(), self._edge_dst.tolist(), strict=True)
        ]
        return pairs, self._sr.copy(), self._n_updates.copy()

    def successors(self, key: KeyT) -> list[KeyT]:
        """Nodes with an edge from ``key`` (creation order); empty if ``key`` is not a node."""
        if key not in self._node_index:
            return []
        return list(self._graph.successors(key))

    def reachable_from(self, start: KeyT) -> set[KeyT]:
        """Nodes reachable from ``start`` along edges, ``start`` included; empty if it is not a node."""
        if start not in self._node_index:
            return set()
        return {start, *nx.descendants(self._graph, start)}

    def sample_nodes(self, n: int, rng: np.random.Generator) -> list[KeyT]:
        """Draw ``n`` nodes uniformly with replacement (Algorithm 1, ``G_s.sample_node``)."""
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        if not self._nodes:
            raise ValueError("cannot sample from an empty semantic graph: no node is known yet")
        return [self._nodes[i] for i in rng.integers(len(self._nodes), size=n).tolist()]

    def mean_edge_sr(self) -> float:
        """Mean SR over edges (nan when there are none), for metrics."""
        return float(self._sr.mean()) if self._sr.size else float("nan")

    # ------------------------------------------------------------------ updates

    def add_nodes(self, keys: Sequence[KeyT] | np.ndarray) -> int:
        """Add the keys that are not nodes yet, in order; returns how many were new."""
        index = self._node_index
        added = 0
        for key in as_key_list(keys):
            if key not in index:
                index[key] = len(self._nodes)
                self._nodes.append(key)
                self._graph.add_node(key)
                added += 1
        if added:
            self._invalidate(topology=False)
        return added

    def add_edges(self, starts: Sequence[KeyT] | np.ndarray, ends: Sequence[KeyT] | np.ndarray) -> int:
        """Create the missing edges start -> end with SR = prior, without updating existing ones.

        Self-loops are skipped. Both ends must be nodes. Returns the number of edges created.
        """
        start_list, end_list = self._pairs(starts, ends, "add_edges")
        return self._edge_ids(start_list, end_list)[2]

    def update_edges(
        self,
        starts: Sequence[KeyT] | np.ndarray,
        goals: Sequence[KeyT] | np.ndarray,
        successes: Sequence[bool] | np.ndarray,
    ) -> int:
        """Create missing edges start -> goal at the prior, then apply the EMA with each rollout's success.

        Pairs are applied in order; repeated edges get repeated updates, computed in closed form:
        after m updates with outcomes s_1..s_m, SR = (1-a)^m SR_0 + sum_i a (1-a)^(m-i) s_i.
        Self-loops (start == goal) are skipped. Returns the number of edges created.
        """
        start_list, goal_list = self._pairs(starts, goals, "update_edges")
        success = np.asarray(successes, dtype=np.float64).reshape(-1)
        if success.shape[0] != len(start_list):
            raise ValueError(
                f"update_edges: successes has {success.shape[0]} entries, "
                f"expected {len(start_list)} (one per pair)"
            )
        if not np.all((success == 0.0) | (success == 1.0)):
            raise ValueError("update_edges: successes must be booleans or 0/1 values")
        eids, keep, created = self._edge_ids(start_list, goal_list)
        if eids.size:
            self._ema(eids, success[keep])
        return created

    def update_from_rollouts(
        self,
        starts: Sequence[KeyT] | np.ndarray,
        goals: Sequence[KeyT] | np.ndarray,
        ends: Sequence[KeyT] | np.ndarray,
        successes: Sequence[bool] | np.ndarray,
        stable: Sequence[bool] | np.ndarray | None = None,
        allow_goal_edge: Sequence[bool] | np.ndarray | None = None,
    ) -> GraphUpdate:
        """Apply the edge rules (module docstring) to a batch of rollouts (Algorithm 1, ``G_s.update``).

        Args:
            starts, goals, ends: keys of each rollout's first achieved configuration, goal and last achieved
                configuration, shape ``(B,)``.
            successes: whether each rollout reached its goal (Fetch: end configuration == goal; mazes: same
                cell at the last step).
            stable: rollouts that ended stably (:func:`hme.agent.stability.reached_stably`); the others are
                ignored. Default: all.
            allow_goal_edge: False where rule 2 must not apply (mazes: failed beyond rollouts).
                Default: all True.
        """
        start_list = as_key_list(starts, "starts")
        goal_list = as_key_list(goals, "goals")
        end_list = as_key_list(ends, "ends")
        n = len(start_list)
        success = np.asarray(successes, dtype=bool).reshape(-1)
        stable_mask = self._mask(stable, n, "stable")
        goal_edge_mask = self._mask(allow_goal_edge, n, "allow_goal_edge")
        if len(goal_list) != n or len(end_list) != n or success.shape[0] != n:
            raise ValueError(
                "update_from_rollouts: starts, goals, ends and successes must have one entry per rollout; "
                f"got {n}, {len(goal_list)}, {len(end_list)}, {success.shape[0]}"
            )
        kept = np.flatnonzero(stable_mask).tolist()
        nodes_before, edges_before = self.n_nodes, self.n_edges
        # Rule 1: start and end nodes, rollout by rollout.
        self.add_nodes([key for i in kept for key in (start_list[i], end_list[i])])
        # Rule 2: goal edges with an EMA update.
        index = self._node_index
        goal_rows = [
            i for i in kept if goal_edge_mask[i] and goal_list[i] in index and goal_list[i] != start_list[i]
        ]
        goal_starts, goal_ends = [start_list[i] for i in goal_rows], [goal_list[i] for i in goal_rows]
        self.update_edges(goal_starts, goal_ends, success[goal_rows])
        # Rule 3: unintended outcomes, created at the prior if missing.
        unintended = [i for i in kept if end_list[i] != goal_list[i] and end_list[i] != start_list[i]]
        self.add_edges([start_list[i] for i in unintended], [end_list[i] for i in unintended])
        return GraphUpdate(
            self.n_nodes - nodes_before,
            self.n_edges - edges_before,
            len(set(zip(goal_starts, goal_ends, strict=True))),
        )

    # ------------------------------------------------------------------ planning

    def safest_path(self, start: KeyT, goal: KeyT) -> list[KeyT] | None:
        """The path of maximal SR product (Dijkstra on -log SR), or None if there is none."""
        if start not in self._node_index or goal not in self._node_index:
            return None
        predecessors = self._safest_predecessors(self._node_index[start])
        return self._trace(predecessors, self._node_index[start], self._node_index[goal])

    def safest_paths_from(self, start: KeyT) -> dict[KeyT, list[KeyT]]:
        """Safest paths from ``start`` to every node reachable from it (``start`` maps to ``[start]``)."""
        if start not in self._node_index:
            return {}
        source = self._node_index[start]
        predecessors = self._safest_predecessors(source)
        reachable = np.flatnonzero(predecessors >= 0).tolist()
        paths = {start: [start]}
        for target in reachable:
            paths[self._nodes[target]] = self._path_to(predecessors, source, target)
        return paths

    def safest_predecessors(self, start: KeyT) -> dict[KeyT, KeyT]:
        """The safest-path tree from ``start``: node -> predecessor, for each node reachable from ``start``.

        ``start`` itself is not a key. Nodes that are no node's predecessor are the leaves of the tree (the
        maze partner's "terminal" nodes).
        """
        if start not in self._node_index:
            return {}
        predecessors = self._safest_predecessors(self._node_index[start])
        reachable = np.flatnonzero(predecessors >= 0)
        nodes = self._nodes
        return {
            nodes[t]: nodes[p]
            for t, p in zip(reachable.tolist(), predecessors[reachable].tolist(), strict=True)
        }

    def shortest_paths(
        self, start: KeyT, goal: KeyT, k: int = SHORTEST_PATHS_K, cutoff: int | None = SHORTEST_CUTOFF
    ) -> list[list[KeyT]]:
        """Up to ``k`` simple paths with the fewest hops, shortest first (networkx ``shortest_simple_paths``).

        Args:
            cutoff: keep only paths of fewer than ``cutoff`` nodes (GANGSTR's beam search ``cutoff=10``); None
                keeps all.

        Returns an empty list when no path (within the cutoff) exists. GANGSTR found these paths with a beam
        search on hop count; ``shortest_simple_paths`` (Yen's algorithm) returns the exact k shortest.
        """
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ValueError(f"k must be a positive integer, got {k!r}")
        if cutoff is not None and cutoff < 2:
            raise ValueError(f"cutoff must be None or at least 2, got {cutoff!r}")
        if start not in self._node_index or goal not in self._node_index:
            return []
        if start == goal:
            return [[start]]
        cache_key = (start, goal, k, cutoff)
        cached = self._shortest_cache.get(cache_key)
        if cached is None:
            cached = []
            try:
                for path in itertools.islice(nx.shortest_simple_paths(self._graph, start, goal), k):
                    if cutoff is not None and len(path) >= cutoff:
                        break
                    cached.append(path)
            except nx.NetworkXNoPath:
                pass
            if len(self._shortest_cache) >= _SHORTEST_CACHE_SIZE:
                self._shortest_cache.clear()
            self._shortest_cache[cache_key] = cached
        return [list(path) for path in cached]

    def sample_path(
        self,
        start: KeyT,
        goal: KeyT,
        rng: np.random.Generator,
        shortest_ratio: float = SHORTEST_RATIO,
        k: int = SHORTEST_PATHS_K,
        max_nodes: int = MAX_PATH_NODES,
        cutoff: int | None = SHORTEST_CUTOFF,
    ) -> list[KeyT] | None:
        """Plan a training path (Algorithm 1, ``PE.sample_path``; GANGSTR ``sr_and_k_distance``).

        With probability ``shortest_ratio``: one of the (up to) ``k`` shortest paths, uniformly; otherwise the
        safest path. The path is then capped at ``max_nodes`` (:func:`cap_path`). Returns None when the chosen
        branch finds no path (GANGSTR then makes one direct attempt at the goal; so does the caller). One
        uniform draw decides the branch and, in the shortest branch, one integer draw picks the path.
        """
        if not 0.0 <= shortest_ratio <= 1.0:
            raise ValueError(f"shortest_ratio must be in [0, 1], got {shortest_ratio!r}")
        if rng.random() < shortest_ratio:
            paths = self.shortest_paths(start, goal, k=k, cutoff=cutoff)
            path = paths[int(rng.integers(len(paths)))] if paths else None
        else:
            path = self.safest_path(start, goal)
        return None if path is None else cap_path(path, max_nodes)

    def plan_sub_goals(
        self,
        start: KeyT,
        goal: KeyT,
        rng: np.random.Generator | None = None,
        *,
        safest_only: bool = False,
        shortest_ratio: float = SHORTEST_RATIO,
        k: int = SHORTEST_PATHS_K,
        max_nodes: int = MAX_PATH_NODES,
        cutoff: int | None = SHORTEST_CUTOFF,
    ) -> list[KeyT]:
        """The sub-goals to pursue, one rollout each, to get from ``start`` to ``goal``: never empty.

        Training (default): :meth:`sample_path`. Evaluation (``safest_only=True``, GANGSTR's
        ``evaluation_algorithm='dijkstra'``): the safest path, capped at ``max_nodes``. The start is dropped;
        when there is no path, or ``start == goal``, the result is ``[goal]``: one direct attempt, as
        GANGSTR's fallback path ``[current, goal]``.
        """
        if safest_only:
            path = self.safest_path(start, goal)
            path = None if path is None else cap_path(path, max_nodes)
        else:
            if rng is None:
                raise ValueError("plan_sub_goals needs an rng unless safest_only=True")
            path = self.sample_path(
                start, goal, rng, shortest_ratio=shortest_ratio, k=k, max_nodes=max_nodes, cutoff=cutoff
            )
        if path is None or len(path) < 2:
            return [goal]
        return path[1:]

    # ------------------------------------------------------------------ state

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to restore this graph exactly, insertion orders included (keys must be
        picklable)."""
        return {
            "version": STATE_VERSION,
            "prior": self.prior,
            "ema_rate": self.ema_rate,
            "sr_eps": self.sr_eps,
            "nodes": list(self._nodes),
            "edge_src": self._edge_src.copy(),
            "edge_dst": self._edge_dst.copy(),
            "sr": self._sr.copy(),
            "n_updates": self._n_updates.copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` (hyper-parameters included), rebuilding the networkx graph in the
        same order."""
        if state.get("version") != STATE_VERSION:
            raise ValueError(
                f"semantic graph state version {state.get('version')!r}, expected {STATE_VERSION}"
            )
        nodes = list(state["nodes"])
        src = np.asarray(state["edge_src"], dtype=np.int64)
        dst = np.asarray(state["edge_dst"], dtype=np.int64)
        sr = np.asarray(state["sr"], dtype=np.float64)
        n_updates = np.asarray(state["n_updates"], dtype=np.int64)
        if not (src.shape == dst.shape == sr.shape == n_updates.shape) or src.ndim != 1:
            raise ValueError(
                f"semantic graph state: edge arrays must be 1-D of one length, got {src.shape}, {dst.shape}, "
                f"{sr.shape}, {n_updates.shape}"
            )
        if src.size and (min(src.min(), dst.min()) < 0 or max(src.max(), dst.max()) >= len(nodes)):
            raise ValueError("semantic graph state: an edge refers to a node index out of range")
        if len(set(nodes)) != len(nodes):
            raise ValueError("semantic graph state holds duplicate nodes")
        self._reset(state["prior"], state["ema_rate"], state["sr_eps"])
        self.add_nodes(nodes)
        src_list, dst_list = src.tolist(), dst.tolist()
        self._edge_ids([nodes[i] for i in src_list], [nodes[i] for i in dst_list])
        if self.n_edges != src.size:
            raise ValueError("semantic graph state holds duplicate edges or self-loops")
        self._sr = sr.copy()
        self._n_updates = n_updates.copy()
        self._set_weights(np.arange(src.size))

    # ------------------------------------------------------------------ internals

    def _pairs(
        self, starts: Sequence[KeyT] | np.ndarray, ends: Sequence[KeyT] | np.ndarray, caller: str
    ) -> tuple[list[KeyT], list[KeyT]]:
        start_list = as_key_list(starts, "starts")
        end_list = as_key_list(ends, "ends")
        if len(start_list) != len(end_list):
            raise ValueError(f"{caller}: {len(start_list)} starts but {len(end_list)} ends")
        index = self._node_index
        for key in itertools.chain(start_list, end_list):
            if key not in index:
                raise ValueError(f"{caller}: {key!r} is not a node of the semantic graph; add it first")
        return start_list, end_list

    def _edge_ids(self, starts: list[KeyT], ends: list[KeyT]) -> tuple[np.ndarray, np.ndarray, int]:
        """Edge ids of the non-self-loop pairs, creating missing edges at the prior.

        Returns (edge ids, mask of the pairs that are not self-loops, number of edges created).
        """
        keep = np.array([s != e for s, e in zip(starts, ends, strict=True)], dtype=bool)
        eids = np.empty(int(keep.sum()), dtype=np.int64)
        edge_index, node_index = self._edge_index, self._node_index
        new_edges: list[tuple[KeyT, KeyT]] = []
        position, n_edges = 0, self.n_edges
        for start, end, keep_pair in zip(starts, ends, keep.tolist(), strict=True):
            if not keep_pair:
                continue
            eid = edge_index.get((start, end))
            if eid is None:
                eid = edge_index[(start, end)] = n_edges + len(new_edges)
                new_edges.append((start, end))
            eids[position] = eid
            position += 1
        if new_edges:
            n_new = len(new_edges)
            new_src = np.array([node_index[a] for a, _ in new_edges], dtype=np.int64)
            new_dst = np.array([node_index[b] for _, b in new_edges], dtype=np.int64)
            self._edge_src = np.concatenate([self._edge_src, new_src])
            self._edge_dst = np.concatenate([self._edge_dst, new_dst])
            self._sr = np.concatenate([self._sr, np.full(n_new, self.prior)])
            self._n_updates = np.concatenate([self._n_updates, np.zeros(n_new, dtype=np.int64)])
            weight = float(edge_weight(self.prior, self.sr_eps))
            self._graph.add_edges_from(new_edges, weight=weight)
            self._invalidate(topology=True)
        return eids, keep, len(new_edges)

    def _ema(self, eids: np.ndarray, success: np.ndarray) -> None:
        """Apply the EMA updates of ``eids`` (in order) with outcomes ``success``, vectorised over edges."""
        order = np.argsort(eids, kind="stable")
        sorted_ids = eids[order]
        unique, first, counts = np.unique(sorted_ids, return_index=True, return_counts=True)
        rank = np.arange(sorted_ids.size) - np.repeat(first, counts)
        remaining = np.repeat(counts, counts) - 1 - rank
        decay = 1.0 - self.ema_rate
        contribution = self.ema_rate * decay**remaining * success[order]
        total = np.zeros(unique.size, dtype=np.float64)
        np.add.at(total, np.repeat(np.arange(unique.size), counts), contribution)
        self._sr[unique] = decay**counts * self._sr[unique] + total
        self._n_updates[unique] += counts
        self._set_weights(unique)

    def _set_weights(self, eids: np.ndarray) -> None:
        weights = edge_weight(self._sr[eids], self.sr_eps).tolist()
        adjacency, nodes = self._graph.adj, self._nodes
        src, dst = self._edge_src[eids].tolist(), self._edge_dst[eids].tolist()
        for start, end, weight in zip(src, dst, weights, strict=True):
            adjacency[nodes[start]][nodes[end]]["weight"] = weight
        if eids.size:
            self._invalidate(topology=False)

    def _safest_predecessors(self, source: int) -> np.ndarray:
        """Predecessor of every node on its safest path from node index ``source`` (-9999 if none), cached."""
        cached = self._safest_cache.get(source)
        if cached is None:
            if self._csr is None:
                n = self.n_nodes
                weights = edge_weight(self._sr, self.sr_eps)  # > 0: scipy would read a 0 as a missing edge
                self._csr = csr_array((weights, (self._edge_src, self._edge_dst)), shape=(n, n))
            _, predecessors = dijkstra(self._csr, directed=True, indices=source, return_predecessors=True)
            cached = predecessors.astype(np.int64)
            if len(self._safest_cache) >= _SAFEST_CACHE_SIZE:
                self._safest_cache.pop(next(iter(self._safest_cache)))
            self._safest_cache[source] = cached
        return cached

    def _trace(self, predecessors: np.ndarray, source: int, target: int) -> list[KeyT] | None:
        if target != source and predecessors[target] < 0:
            return None
        return self._path_to(predecessors, source, target)

    def _path_to(self, predecessors: np.ndarray, source: int, target: int) -> list[KeyT]:
        """The path to ``target``, which is ``source`` or has a predecessor."""
        indices = [target]
        while indices[-1] != source:
            indices.append(int(predecessors[indices[-1]]))
        return [self._nodes[i] for i in reversed(indices)]

    def _invalidate(self, topology: bool) -> None:
        self._csr = None
        self._safest_cache.clear()
        if topology:
            self._shortest_cache.clear()

    @staticmethod
    def _mask(values: Sequence[bool] | np.ndarray | None, n: int, name: str) -> np.ndarray:
        if values is None:
            return np.ones(n, dtype=bool)
        mask = np.asarray(values, dtype=bool).reshape(-1)
        if mask.shape[0] != n:
            raise ValueError(f"{name} has {mask.shape[0]} entries, expected {n} (one per rollout)")
        return mask
