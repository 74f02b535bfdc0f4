"""Goal spaces: the graphs of goals a social partner knows, and their on-disk cache.

:class:`GoalSpace` is a graph over hashable node keys with numpy edge arrays and compressed
successor / predecessor tables, so partners and agents can work on whole batches. Three kinds of
node keys are supported:

* Fetch configurations (:class:`~hme.semantics.configuration.Configuration`), stored as sorted
  integer codes; batches of ±1 arrays are looked up without Python loops;
* plain integers (e.g. maze cell ids), stored the same way;
* any other hashable key (e.g. ``(row, col)`` cells), looked up through a dict.

The Fetch spaces (``oracle``, ``oracle-wl``, ``minimal``; see :mod:`hme.goals.generation`) are
generated deterministically and cached as ``.npz`` files under :func:`cache_dir`
(``$HME_CACHE_DIR``, default ``~/.cache/hme``); a missing or unreadable file is regenerated.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from collections.abc import Hashable, Sequence
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hme.files import atomic_path, atomic_write_bytes
from hme.goals.generation import GENERATOR_VERSION, GENERATORS
from hme.semantics.configuration import (
    Configuration,
    as_configuration_array,
    pack_configurations,
    unpack_configurations,
)
from hme.semantics.layout import check_n_blocks, layout

if TYPE_CHECKING:
    import networkx as nx

CACHE_ENV_VAR = "HME_CACHE_DIR"
FILE_FORMAT = "hme-goal-space"
KINDS = ("configuration", "integer", "generic")


def cache_dir() -> Path:
    """Root of hme's cache: ``$HME_CACHE_DIR`` if set, else ``~/.cache/hme``."""
    override = os.environ.get(CACHE_ENV_VAR)
    return Path(override).expanduser() if override else Path.home() / ".cache" / "hme"


def goal_space_names() -> tuple[str, ...]:
    """Names of the generated Fetch goal spaces."""
    return tuple(GENERATORS)


def _csr(sources: np.ndarray, targets: np.ndarray, n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Compressed adjacency: neighbours of node i are ``indices[ptr[i]:ptr[i+1]]`` (sorted)."""
    order = np.lexsort((targets, sources))
    ptr = np.zeros(n_nodes + 1, dtype=np.int64)
    np.cumsum(np.bincount(sources, minlength=n_nodes), out=ptr[1:])
    return ptr, targets[order].astype(np.int64)


def ragged_gather(ptr: np.ndarray, indices: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Concatenation of the CSR rows ``rows`` (vectorised): all neighbours of several nodes."""
    rows = np.asarray(rows, dtype=np.int64)
    starts, lengths = ptr[rows], ptr[rows + 1] - ptr[rows]
    total = int(lengths.sum())
    if total == 0:
        return np.empty(0, dtype=np.int64)
    offsets = np.repeat(starts - np.cumsum(lengths) + lengths, lengths)
    return indices[offsets + np.arange(total)]


def _json_key(key: Hashable) -> Any:
    if isinstance(key, tuple):
        return [_json_key(k) for k in key]
    if isinstance(key, str | int | float | bool) and not isinstance(key, np.generic):
        return key
    raise TypeError(
        f"a goal-space node key to save must be a str, int, float, bool or tuple of them, got {key!r}"
    )


def _from_json_key(value: Any) -> Hashable:
    return tuple(_from_json_key(v) for v in value) if isinstance(value, list) else value


class GoalSpace:
    """A (directed or undirected) graph over goal keys.

    Nodes have indices 0..V-1; for configuration and integer keys they are sorted by key. ``edges`` is
    an (E, 2) int64 array of node indices; an undirected edge appears once, with u < v. In an
    undirected space the successors and predecessors of a node are both its neighbours.
    """

    def __init__(
        self,
        name: str,
        edges: np.ndarray,
        directed: bool,
        *,
        codes: np.ndarray | None = None,
        n_blocks: int | None = None,
        keys: Sequence[Hashable] | None = None,
    ) -> None:
        if not isinstance(name, str) or not name:
            raise ValueError(f"a goal space needs a non-empty name, got {name!r}")
        if (codes is None) == (keys is None):
            raise ValueError("give exactly one of codes (configuration or integer keys) or keys (generic)")
        if codes is not None:
            codes = np.asarray(codes, dtype=np.int64)
            if codes.ndim != 1 or np.any(np.diff(codes) <= 0):
                raise ValueError("codes must be a 1-D array of strictly increasing integers")
            if n_blocks is not None:
                check_n_blocks(n_blocks)
                if codes.size and (codes[0] < 0 or codes[-1] >= 1 << layout(n_blocks).dim):
                    raise ValueError(f"codes out of range for {n_blocks}-block configurations")
            n_nodes = codes.size
            self._keys: tuple[Hashable, ...] | None = None
        else:
            if n_blocks is not None:
                raise ValueError("n_blocks is only meaningful for configuration codes")
            assert keys is not None  # exactly one of codes and keys (checked above)
            self._keys = tuple(keys)
            n_nodes = len(self._keys)
            if len(set(self._keys)) != n_nodes:
                raise ValueError("goal-space node keys must be distinct")
        edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        if edges.size and (edges.min() < 0 or edges.max() >= n_nodes):
            raise ValueError(f"edge endpoints must be node indices in 0..{n_nodes - 1}")
        if not directed:
            edges = np.sort(edges, axis=1)
        edges = np.unique(edges, axis=0).reshape(-1, 2)
        for array in (edges, codes):
            if array is not None:
                array.setflags(write=False)
        self.name = name
        self.directed = bool(directed)
        self.edges = edges
        self.codes = codes
        self.n_blocks = n_blocks

    # construction ------------------------------------------------------------------------------

    @classmethod
    def from_networkx(cls, graph: nx.Graph, name: str) -> GoalSpace:
        """A goal space from a networkx graph whose nodes are the goal keys.

        All-:class:`Configuration` nodes (same N) give a configuration space, all-int nodes an integer
        space (both sorted by key); otherwise nodes keep the graph's order. Edge data is ignored.
        """
        import networkx as nx

        if not isinstance(graph, nx.Graph) or graph.is_multigraph():
            raise TypeError(f"expected a networkx Graph or DiGraph, got {type(graph).__name__}")
        nodes = list(graph.nodes)
        kwargs: dict[str, Any]
        if nodes and all(isinstance(n, Configuration) for n in nodes):
            block_counts = sorted({n.n_blocks for n in nodes})
            if len(block_counts) != 1:
                raise ValueError(f"configurations of different block counts in one space: {block_counts}")
            codes = np.array(sorted(n.code for n in nodes), dtype=np.int64)
            node_index: dict[Hashable, int] = {
                Configuration(block_counts[0], int(c)): i for i, c in enumerate(codes)
            }
            kwargs = {"codes": codes, "n_blocks": block_counts[0]}
        elif nodes and all(isinstance(n, int | np.integer) and not isinstance(n, bool) for n in nodes):
            codes = np.array(sorted(int(n) for n in nodes), dtype=np.int64)
            node_index = {int(c): i for i, c in enumerate(codes)}
            kwargs = {"codes": codes}
        else:
            node_index = {n: i for i, n in enumerate(nodes)}
            kwargs = {"keys": nodes}
        edges = np.array([(node_index[u], node_index[v]) for u, v in graph.edges], dtype=np.int64).reshape(
            -1, 2
        )
        return cls(name, edges, graph.is_directed(), **kwargs)

    @classmethod
    def from_configuration_edges(
        cls,
        name: str,
        configurations: np.ndarray,
        edges: np.ndarray,
        directed: bool,
    ) -> GoalSpace:
        """A configuration space from a (V, D) ±1 array of nodes and (E, 2) edges indexing its rows."""
        array = as_configuration_array(configurations)
        if array.ndim != 2:
            raise ValueError(f"configurations must have shape (V, D), got {array.shape}")
        n_blocks = Configuration.from_array(array[0]).n_blocks if len(array) else None
        if n_blocks is None:
            raise ValueError("a configuration goal space needs at least one node")
        row_codes = pack_configurations(array, check=False)
        codes, inverse = np.unique(row_codes, return_inverse=True)
        if codes.size != row_codes.size:
            raise ValueError("configurations of a goal space must be distinct")
        return cls(name, inverse[np.asarray(edges, dtype=np.int64)], directed, codes=codes, n_blocks=n_blocks)

    # nodes -------------------------------------------------------------------------------------

    @property
    def kind(self) -> str:
        """``"configuration"``, ``"integer"`` or ``"generic"``."""
        if self._keys is not None:
            return "generic"
        return "configuration" if self.n_blocks is not None else "integer"

    @property
    def _node_codes(self) -> np.ndarray:
        """The codes of a configuration or integer space (a generic space has keys instead)."""
        if self.codes is None:
            raise TypeError(f"goal space {self.name!r} holds generic keys, not integer codes")
        return self.codes

    @property
    def _generic_keys(self) -> tuple[Hashable, ...]:
        """The keys of a generic space (a configuration or integer space has codes instead)."""
        if self._keys is None:
            raise TypeError(f"goal space {self.name!r} holds integer codes, not generic keys")
        return self._keys

    @property
    def n_nodes(self) -> int:
        return len(self._keys) if self._keys is not None else int(self._node_codes.size)

    @property
    def n_edges(self) -> int:
        return int(self.edges.shape[0])

    def __len__(self) -> int:
        return self.n_nodes

    def node(self, index: int | np.integer) -> Hashable:
        """The key of node ``index``."""
        if not 0 <= int(index) < self.n_nodes:
            raise IndexError(f"node index {index} out of range 0..{self.n_nodes - 1}")
        if self._keys is not None:
            return self._keys[int(index)]
        code = int(self._node_codes[int(index)])
        return Configuration(self.n_blocks, code) if self.n_blocks is not None else code

    @property
    def nodes(self) -> list[Hashable]:
        """All node keys, in index order."""
        return [self.node(i) for i in range(self.n_nodes)]

    def vectors(self, indices: np.ndarray | None = None) -> np.ndarray:
        """±1 int8 arrays (k, D) of configuration nodes (all nodes by default)."""
        n_blocks = self.n_blocks
        if self.kind != "configuration" or n_blocks is None:
            raise TypeError(f"goal space {self.name!r} holds {self.kind} nodes, not configurations")
        all_codes = self._node_codes
        codes = all_codes if indices is None else all_codes[np.asarray(indices, dtype=np.int64)]
        return unpack_configurations(codes, n_blocks)

    @cached_property
    def _key_index(self) -> dict[Hashable, int]:
        return {key: i for i, key in enumerate(self._generic_keys)}

    def _codes_of(self, items: object) -> np.ndarray:
        """Integer codes of a batch of configuration / integer items (unknown to this space or not)."""
        if isinstance(items, list | tuple) and not items:
            return np.empty(0, dtype=np.int64)
        if self.kind == "configuration":
            if isinstance(items, Configuration):
                items = [items]
            if isinstance(items, list | tuple) and items and all(isinstance(c, Configuration) for c in items):
                if any(c.n_blocks != self.n_blocks for c in items):
                    raise ValueError(
                        f"goal space {self.name!r} holds configurations of {self.n_blocks} blocks"
                    )
                return np.array([c.code for c in items], dtype=np.int64)
            array = as_configuration_array(items, self.n_blocks)
            return pack_configurations(array.reshape(-1, array.shape[-1]), check=False)
        array = np.asarray(items)
        if array.size and not np.issubdtype(array.dtype, np.integer):
            raise TypeError(f"goal space {self.name!r} has integer nodes, got {array.dtype} items")
        return array.astype(np.int64).ravel()

    def indices(self, items: Any) -> np.ndarray:
        """Node indices (int64, -1 where not a node) of a batch of items, vectorised where possible.

        Configuration spaces take a (k, D) ±1 array (or (D,), or Configuration objects); integer spaces
        an int array; generic spaces a sequence of keys.
        """
        if self._keys is not None:
            return np.array([self._key_index.get(key, -1) for key in items], dtype=np.int64)
        codes = self._codes_of(items)
        node_codes = self._node_codes
        if node_codes.size == 0:
            return np.full(codes.shape, -1, dtype=np.int64)
        position = np.clip(np.searchsorted(node_codes, codes), 0, node_codes.size - 1)
        return np.where(node_codes[position] == codes, position, -1)

    def index(self, item: Hashable | np.ndarray) -> int:
        """Node index of one key or ±1 vector; ``KeyError`` if it is not a node."""
        found = int(self.indices([item] if self._keys is not None else item)[0])
        if found < 0:
            shown = item.describe() if isinstance(item, Configuration) else item
            raise KeyError(f"{shown!r} is not a node of goal space {self.name!r}")
        return found

    def contains(self, item: Hashable | np.ndarray) -> bool:
        """Whether one key (or ±1 vector) is a node."""
        try:
            self.index(item)
        except (KeyError, ValueError, TypeError):
            return False
        return True

    def __contains__(self, item: object) -> bool:
        return self.contains(item)

    # adjacency ---------------------------------------------------------------------------------

    @cached_property
    def successor_table(self) -> tuple[np.ndarray, np.ndarray]:
        """CSR (ptr, indices) of successors: out-neighbours, or all neighbours when undirected."""
        u, v = self.edges[:, 0], self.edges[:, 1]
        if not self.directed:
            u, v = np.concatenate([u, v]), np.concatenate([v, u])
        return _csr(u, v, self.n_nodes)

    @cached_property
    def predecessor_table(self) -> tuple[np.ndarray, np.ndarray]:
        """CSR (ptr, indices) of predecessors: in-neighbours, or all neighbours when undirected."""
        if not self.directed:
            return self.successor_table
        return _csr(self.edges[:, 1], self.edges[:, 0], self.n_nodes)

    def successor_indices(self, index: int) -> np.ndarray:
        ptr, indices = self.successor_table
        return indices[ptr[index] : ptr[index + 1]]

    def predecessor_indices(self, index: int) -> np.ndarray:
        ptr, indices = self.predecessor_table
        return indices[ptr[index] : ptr[index + 1]]

    def successors(self, item: Hashable | np.ndarray) -> list[Hashable]:
        """Keys of the successors of one node (given by key or ±1 vector)."""
        return [self.node(i) for i in self.successor_indices(self.index(item))]

    def out_degrees(self) -> np.ndarray:
        ptr, _ = self.successor_table
        return np.diff(ptr)

    # identity and export -----------------------------------------------------------------------

    @cached_property
    def fingerprint(self) -> str:
        """SHA-256 of the node keys and edges: two spaces with the same fingerprint are the same graph."""
        digest = hashlib.sha256()
        digest.update(json.dumps([self.kind, self.n_blocks, self.directed]).encode())
        if self._keys is not None:
            digest.update(json.dumps([_json_key(k) for k in self._keys]).encode())
        else:
            digest.update(self._node_codes.astype("<i8").tobytes())
        digest.update(self.edges.astype("<i8").tobytes())
        return digest.hexdigest()

    def to_networkx(self) -> nx.Graph:
        """A networkx Graph / DiGraph whose nodes are the keys."""
        import networkx as nx

        graph = nx.DiGraph() if self.directed else nx.Graph()
        keys = self.nodes
        graph.add_nodes_from(keys)
        graph.add_edges_from((keys[u], keys[v]) for u, v in self.edges.tolist())
        return graph

    def _node_labels(self) -> list[Any]:
        labels: list[Any]
        if self.kind == "configuration":
            labels = self.vectors().tolist()
        elif self.kind == "integer":
            labels = self._node_codes.tolist()
        else:
            labels = [_json_key(k) for k in self._generic_keys]
        return labels

    def to_json_dict(self) -> dict[str, Any]:
        """Plain data: nodes in index order (±1 lists for configurations), edges as index pairs."""
        return {
            "format": FILE_FORMAT,
            "name": self.name,
            "kind": self.kind,
            "n_blocks": self.n_blocks,
            "directed": self.directed,
            "nodes": self._node_labels(),
            "edges": self.edges.tolist(),
        }

    def write_json(self, path: str | Path) -> None:
        atomic_write_bytes(Path(path), json.dumps(self.to_json_dict()).encode())

    def write_graphml(self, path: str | Path) -> None:
        """GraphML with node ids = indices and a ``configuration`` attribute ("1,-1,...") per node."""
        import networkx as nx

        graph = nx.DiGraph() if self.directed else nx.Graph()
        labels = self._node_labels()
        for i, label in enumerate(labels):
            attributes = {"label": json.dumps(label) if isinstance(label, list) else str(label)}
            if self.kind == "configuration":
                node = self.node(i)
                assert isinstance(node, Configuration)  # a configuration space's nodes
                attributes = {
                    "configuration": ",".join(str(v) for v in label),
                    "description": node.describe(),
                }
            graph.add_node(str(i), **attributes)
        graph.add_edges_from((str(u), str(v)) for u, v in self.edges.tolist())
        graph.graph.update(name=self.name, n_blocks=self.n_blocks or 0, kind=self.kind)
        path = Path(path)
        with atomic_path(path) as tmp:
            nx.write_graphml(graph, tmp)

    # persistence -------------------------------------------------------------------------------

    def save(self, path: str | Path) -> None:
        """Write the space as a deterministic ``.npz`` (same space -> same bytes), atomically."""
        arrays = {
            "format": np.array(FILE_FORMAT),
            "generator_version": np.array(GENERATOR_VERSION),
            "name": np.array(self.name),
            "directed": np.array(self.directed),
            "n_blocks": np.array(self.n_blocks if self.n_blocks is not None else 0),
            "edges": self.edges,
        }
        if self._keys is not None:
            arrays["keys_json"] = np.array(json.dumps([_json_key(k) for k in self._keys]))
        else:
            arrays["codes"] = self._node_codes
        _write_npz(Path(path), arrays)

    @classmethod
    def load(cls, path: str | Path) -> GoalSpace:
        """Read a space written by :meth:`save`; ``ValueError`` if the file is not one."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data["format"]) != FILE_FORMAT:
                    raise ValueError(f"{path} is not an hme goal-space file")
                n_blocks = int(data["n_blocks"]) or None
                common = (str(data["name"]), data["edges"], bool(data["directed"]))
                if "keys_json" in data:
                    keys = [_from_json_key(k) for k in json.loads(str(data["keys_json"]))]
                    return cls(*common, keys=keys)
                return cls(*common, codes=data["codes"], n_blocks=n_blocks)
        except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as error:
            raise ValueError(f"cannot read goal space file {path}: {error}") from error

    def summary(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "n_blocks": self.n_blocks,
            "nodes": self.n_nodes,
            "edges": self.n_edges,
            "directed": self.directed,
        }

    def __repr__(self) -> str:
        blocks = f", n_blocks={self.n_blocks}" if self.n_blocks is not None else ""
        kind = "directed" if self.directed else "undirected"
        return f"GoalSpace({self.name!r}{blocks}, {self.n_nodes} nodes, {self.n_edges} {kind} edges)"


# ----------------------------------------------------------------------------------------------------
# Files
# ----------------------------------------------------------------------------------------------------


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Like ``np.savez`` but with fixed zip timestamps, so equal arrays give equal bytes."""
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED) as archive:
        for key in sorted(arrays):
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            with archive.open(info, "w") as member:
                np.lib.format.write_array(member, np.asarray(arrays[key]), allow_pickle=False)


# ----------------------------------------------------------------------------------------------------
# Generated Fetch spaces
# ----------------------------------------------------------------------------------------------------


def _check_name(name: str) -> str:
    if name not in GENERATORS:
        raise ValueError(f"unknown goal space {name!r}; the goal spaces are {list(GENERATORS)}")
    return name


def generate_goal_space(name: str, n_blocks: int) -> GoalSpace:
    """Generate a Fetch goal space from scratch (no cache)."""
    generated = GENERATORS[_check_name(name)](check_n_blocks(n_blocks))
    return GoalSpace(name, generated.edges, generated.directed, codes=generated.codes, n_blocks=n_blocks)


def goal_space_path(name: str, n_blocks: int, root: str | Path | None = None) -> Path:
    """Cache file of a generated goal space."""
    base = Path(root) if root is not None else cache_dir()
    return (
        base
        / "goal_spaces"
        / f"{_check_name(name)}_{check_n_blocks(n_blocks)}blocks_v{GENERATOR_VERSION}.npz"
    )


def load_goal_space(
    name: str, n_blocks: int, *, root: str | Path | None = None, regenerate: bool = False
) -> GoalSpace:
    """A Fetch goal space from the cache, generating (and caching) it when missing or unreadable.

    ``root`` overrides :func:`cache_dir`; ``regenerate=True`` ignores and rewrites the cached file.
    """
    path = goal_space_path(name, n_blocks, root)
    if not regenerate and path.exists():
        try:
            space = GoalSpace.load(path)
        except ValueError:
            space = None
        if space is not None and space.name == name and space.n_blocks == n_blocks:
            return space
    space = generate_goal_space(name, n_blocks)
    space.save(path)
    return space


__all__ = [
    "CACHE_ENV_VAR",
    "GoalSpace",
    "cache_dir",
    "generate_goal_space",
    "goal_space_names",
    "goal_space_path",
    "load_goal_space",
    "ragged_gather",
]
