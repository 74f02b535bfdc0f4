"""Goal spaces: generated counts, contents, structure, determinism, cache, generic nodes and export."""

from __future__ import annotations

import json
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from hme.goals import GoalSpace, cache_dir, evaluation_classes, generate_goal_space, load_goal_space
from hme.goals.generation import class_tree, wl_hash
from hme.goals.spaces import goal_space_path, ragged_gather
from hme.semantics.configuration import (
    Configuration,
    canonical_codes,
    pack_configurations,
    relabel_configurations,
    valid_configurations,
)
from hme.semantics.layout import layout

EXPECTED = {  # (name, n_blocks): (classes in the search tree, nodes, edges)
    ("oracle", 2): (3, 4, 3),
    ("oracle", 3): (9, 35, 39),
    ("oracle", 4): (37, 512, 666),
    ("oracle", 5): (171, 13086, 16000),
    ("oracle-wl", 2): (3, 4, 3),
    ("oracle-wl", 3): (9, 35, 39),
    ("oracle-wl", 4): (37, 512, 666),
    ("oracle-wl", 5): (167, 12666, 15520),
    ("minimal", 2): (None, 3, 2),
    ("minimal", 3): (None, 13, 12),
    ("minimal", 4): (None, 61, 60),
    ("minimal", 5): (None, 321, 320),
}


@pytest.fixture(scope="module")
def cache_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("hme_cache")


@pytest.fixture(scope="module")
def spaces(cache_root: Path) -> dict[tuple[str, int], GoalSpace]:
    """Every space, generated once for this module into a temporary cache."""
    return {key: load_goal_space(*key, root=cache_root) for key in EXPECTED}


def code_set(rows: np.ndarray) -> set[int]:
    return set(pack_configurations(rows).tolist())


@pytest.mark.parametrize("key", list(EXPECTED))
def test_counts(spaces: dict[tuple[str, int], GoalSpace], key: tuple[str, int]) -> None:
    space = spaces[key]
    _, nodes, edges = EXPECTED[key]
    assert (space.n_nodes, space.n_edges) == (nodes, edges)
    assert space.directed == (key[0] == "minimal")
    assert space.kind == "configuration" and space.n_blocks == key[1]


@pytest.mark.parametrize("key", [k for k, v in EXPECTED.items() if v[0] is not None])
def test_class_tree_sizes(key: tuple[str, int]) -> None:
    name, n_blocks = key
    codes, edges = class_tree(n_blocks, "exact" if name == "oracle" else "wl")
    assert codes.size == EXPECTED[key][0] and edges.shape == (codes.size - 1, 2)
    assert codes[0] == Configuration.coplanar(n_blocks).code


@pytest.mark.parametrize("n_blocks", [2, 3, 4, 5])
def test_oracle_contains_every_evaluation_configuration(
    spaces: dict[tuple[str, int], GoalSpace], n_blocks: int
) -> None:
    for name in ("oracle", "oracle-wl"):
        nodes = code_set(spaces[name, n_blocks].vectors())
        for class_name, rows in evaluation_classes(n_blocks).items():
            assert code_set(rows) <= nodes, f"{name} misses {class_name} configurations"


@pytest.mark.parametrize("n_blocks", [2, 3, 4, 5])
def test_minimal_is_coplanar_plus_stacks(spaces: dict[tuple[str, int], GoalSpace], n_blocks: int) -> None:
    space = spaces["minimal", n_blocks]
    classes = evaluation_classes(n_blocks)
    stacks = set().union(*(code_set(classes[f"S{k}"]) for k in range(2, n_blocks + 1)))
    assert set(space.codes.tolist()) == stacks | {Configuration.coplanar(n_blocks).code}
    # every edge puts one more block on top of a stack: the child has exactly one more above relation
    for u, v in space.edges.tolist():
        parent, child = space.node(u), space.node(v)
        added = set(child.above_relations()) - set(parent.above_relations())
        assert len(added) == 1 and set(parent.above_relations()) <= set(child.above_relations())
    assert space.out_degrees()[space.index(Configuration.coplanar(n_blocks))] == n_blocks * (n_blocks - 1)


def test_oracle_structure(spaces: dict[tuple[str, int], GoalSpace]) -> None:
    space = spaces["oracle", 5]
    vectors = space.vectors()
    assert valid_configurations(vectors, resting=True).all()
    assert nx.is_connected(space.to_networkx())
    # one move: every predicate that changes along an edge involves one common block (the moved one)
    changed = vectors[space.edges[:, 0]] != vectors[space.edges[:, 1]]
    masks = layout(5).object_masks
    within_one_block = (~changed[:, None, :] | masks[None]).all(axis=-1).any(axis=1)
    assert changed.any(axis=1).all() and within_one_block.all()
    # closed under relabelling
    for perm in [(3, 0, 4, 1, 2), (1, 0, 2, 3, 4)]:
        relabelled = pack_configurations(relabel_configurations(vectors, np.array(perm)))
        np.testing.assert_array_equal(np.sort(relabelled), space.codes)


def test_wl_variant_merges_four_classes(spaces: dict[tuple[str, int], GoalSpace]) -> None:
    exact, wl = spaces["oracle", 5], spaces["oracle-wl", 5]
    assert set(wl.codes.tolist()) < set(exact.codes.tolist())
    missing_rows = exact.vectors(np.flatnonzero(~np.isin(exact.codes, wl.codes)))
    assert missing_rows.shape[0] == 420
    _, first, sizes = np.unique(canonical_codes(missing_rows), return_index=True, return_counts=True)
    assert sorted(sizes.tolist()) == [60, 120, 120, 120]
    lay = layout(5)
    close_counts = sorted(int((missing_rows[i, lay.close_slice] > 0).sum()) for i in first)
    assert close_counts == [6, 8, 8, 8]
    # each missing class has the WL hash of a non-isomorphic class that oracle-wl holds
    present = wl.vectors()
    _, present_first = np.unique(canonical_codes(present), return_index=True)
    present_hashes = {wl_hash(present[i]) for i in present_first}
    assert len(present_hashes) == len(present_first) == 167
    assert all(wl_hash(missing_rows[i]) in present_hashes for i in first)


def test_wl_hash_is_relabelling_invariant() -> None:
    config = Configuration.from_relations(5, above=[(1, 0), (2, 1)], close=[(3, 4)])
    for perm in [(4, 3, 2, 1, 0), (1, 2, 3, 4, 0)]:
        assert wl_hash(config.relabel(perm).to_array()) == wl_hash(config.to_array())
    assert wl_hash(config.to_array()) != wl_hash(Configuration.coplanar(5).to_array())


def test_generation_and_files_are_deterministic(
    tmp_path: Path, spaces: dict[tuple[str, int], GoalSpace]
) -> None:
    assert generate_goal_space("oracle", 5).fingerprint == spaces["oracle", 5].fingerprint
    first = generate_goal_space("oracle", 4)
    second = generate_goal_space("oracle", 4)
    assert first.codes.tobytes() == second.codes.tobytes() and first.edges.tobytes() == second.edges.tobytes()
    first.save(tmp_path / "a.npz")
    second.save(tmp_path / "b.npz")
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    loaded = GoalSpace.load(tmp_path / "a.npz")
    assert loaded.fingerprint == first.fingerprint and loaded.directed is False


def test_cache_is_used_regenerated_and_repaired(
    tmp_path: Path, spaces: dict[tuple[str, int], GoalSpace], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("HME_CACHE_DIR", str(tmp_path / "cache"))
    assert cache_dir() == tmp_path / "cache"
    path = goal_space_path("minimal", 5)
    assert path.parent == tmp_path / "cache" / "goal_spaces" and not path.exists()
    space = load_goal_space("minimal", 5)
    assert path.exists() and space.fingerprint == spaces["minimal", 5].fingerprint
    written = path.read_bytes()
    assert load_goal_space("minimal", 5).fingerprint == space.fingerprint
    path.write_bytes(b"not a zip file")
    assert load_goal_space("minimal", 5).fingerprint == space.fingerprint  # regenerated
    assert path.read_bytes() == written
    assert load_goal_space("minimal", 5, regenerate=True).fingerprint == space.fingerprint
    monkeypatch.delenv("HME_CACHE_DIR")
    assert cache_dir() == Path.home() / ".cache" / "hme"


def test_lookup_and_successors(spaces: dict[tuple[str, int], GoalSpace]) -> None:
    space = spaces["minimal", 3]
    coplanar = Configuration.coplanar(3)
    assert coplanar in space and space.contains(coplanar.to_array())
    assert Configuration.from_relations(3, close=[(0, 1)]) not in space
    assert Configuration.coplanar(4) not in space
    successors = space.successors(coplanar)
    assert {c.describe() for c in successors} == {f"{a} on {b}" for a in range(3) for b in range(3) if a != b}
    batch = np.stack([coplanar.to_array(), Configuration.from_relations(3, close=[(0, 1)]).to_array()])
    assert space.indices(batch).tolist() == [space.index(coplanar), -1]
    with pytest.raises(KeyError, match="not a node"):
        space.index(Configuration.from_relations(3, close=[(0, 1)]))
    with pytest.raises(ValueError, match="length"):
        space.indices(np.ones((2, 35)))


def test_generic_and_integer_spaces(tmp_path: Path) -> None:
    cells = nx.grid_2d_graph(3, 4)  # a maze-like cell graph with (row, col) nodes
    space = GoalSpace.from_networkx(cells, name="maze")
    assert space.kind == "generic" and (space.n_nodes, space.n_edges) == (12, 17) and not space.directed
    assert set(space.successors((1, 1))) == {(0, 1), (2, 1), (1, 0), (1, 2)}
    assert (2, 3) in space and (3, 3) not in space
    assert space.indices([(0, 0), (9, 9)]).tolist() == [space.index((0, 0)), -1]
    space.save(tmp_path / "maze.npz")
    again = GoalSpace.load(tmp_path / "maze.npz")
    assert again.nodes == space.nodes and again.fingerprint == space.fingerprint

    chain = nx.DiGraph([(3, 1), (1, 2), (2, 7)])
    integer = GoalSpace.from_networkx(chain, name="chain")
    assert integer.kind == "integer" and integer.nodes == [1, 2, 3, 7] and integer.directed
    assert integer.successors(3) == [1] and integer.successors(7) == []
    assert integer.indices(np.array([7, 5, 1])).tolist() == [3, -1, 0]
    assert list(integer.predecessor_indices(integer.index(1))) == [integer.index(3)]
    assert nx.utils.graphs_equal(integer.to_networkx(), chain)


def test_configuration_space_from_networkx_round_trip(spaces: dict[tuple[str, int], GoalSpace]) -> None:
    space = spaces["minimal", 4]
    graph = space.to_networkx()
    assert all(isinstance(n, Configuration) for n in graph)
    rebuilt = GoalSpace.from_networkx(graph, name="minimal")
    assert rebuilt.fingerprint == space.fingerprint
    from_rows = GoalSpace.from_configuration_edges("minimal", space.vectors(), space.edges, directed=True)
    assert from_rows.fingerprint == space.fingerprint


def test_bad_spaces_raise() -> None:
    with pytest.raises(ValueError, match="unknown goal space"):
        generate_goal_space("full", 5)
    with pytest.raises(ValueError, match=r"2\.\.5"):
        generate_goal_space("oracle", 6)
    with pytest.raises(ValueError, match="edge endpoints"):
        GoalSpace("x", np.array([[0, 5]]), False, codes=np.array([1, 2]))
    with pytest.raises(ValueError, match="distinct"):
        GoalSpace("x", np.zeros((0, 2)), False, keys=["a", "a"])
    with pytest.raises(ValueError, match="strictly increasing"):
        GoalSpace("x", np.zeros((0, 2)), False, codes=np.array([2, 1]))
    with pytest.raises(TypeError, match="networkx"):
        GoalSpace.from_networkx(nx.MultiGraph([(0, 1)]), name="multi")


def test_exports(tmp_path: Path, spaces: dict[tuple[str, int], GoalSpace]) -> None:
    space = spaces["oracle", 3]
    space.write_json(tmp_path / "o.json")
    data = json.loads((tmp_path / "o.json").read_text())
    assert (data["name"], data["n_blocks"], data["directed"]) == ("oracle", 3, False)
    np.testing.assert_array_equal(np.array(data["nodes"]), space.vectors())
    np.testing.assert_array_equal(np.array(data["edges"]), space.edges)
    space.write_graphml(tmp_path / "o.graphml")
    graph = nx.read_graphml(tmp_path / "o.graphml")
    assert graph.number_of_nodes() == 35 and graph.number_of_edges() == 39 and not graph.is_directed()
    node = graph.nodes["0"]
    assert [int(v) for v in node["configuration"].split(",")] == space.vectors()[0].tolist()
    assert node["description"] == space.node(0).describe()


def test_ragged_gather() -> None:
    ptr = np.array([0, 2, 2, 5])
    values = np.array([10, 11, 20, 21, 22])
    assert ragged_gather(ptr, values, np.array([2, 0, 1])).tolist() == [20, 21, 22, 10, 11]
    assert ragged_gather(ptr, values, np.array([1])).tolist() == []


def edge_code_pairs(space: GoalSpace) -> set[tuple[int, int]]:
    return set(map(tuple, np.sort(space.codes[space.edges], axis=1).tolist()))


def test_facts_of_the_authors_graphs(spaces: dict[tuple[str, int], GoalSpace]) -> None:
    """Shipped oracle: root degree 30, BFS depth 6; minimal is a sub-graph of the oracle
    (docs/authors_code.md §2.1)."""
    oracle, wl, minimal = spaces["oracle", 5], spaces["oracle-wl", 5], spaces["minimal", 5]
    coplanar = Configuration.coplanar(5)
    for space in (oracle, wl):
        depth = nx.single_source_shortest_path_length(space.to_networkx(), coplanar)
        assert max(depth.values()) == 6 and len(space.successors(coplanar)) == 30
    assert edge_code_pairs(wl) <= edge_code_pairs(oracle)
    assert set(minimal.codes.tolist()) <= set(oracle.codes.tolist())
    assert edge_code_pairs(minimal) <= edge_code_pairs(oracle)
