"""The configuration type and its batch helpers: conversions, relabelling, canonical forms, validity."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hme.semantics.configuration import (
    Configuration,
    as_configuration_array,
    block_permutations,
    canonical_codes,
    constraint_violations,
    pack_configurations,
    relabel_configurations,
    resting_on_table,
    unpack_configurations,
    valid_configurations,
)
from hme.semantics.layout import configurations_from_positions, layout


def random_configurations(n_blocks: int, count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.choice(np.array([-1, 1], dtype=np.int8), size=(count, layout(n_blocks).dim))


@pytest.mark.parametrize("n_blocks", [2, 3, 4, 5])
def test_array_round_trip_and_code_order(n_blocks: int) -> None:
    rows = random_configurations(n_blocks, 200, seed=n_blocks)
    configs = [Configuration.from_array(row) for row in rows]
    for config, row in zip(configs, rows, strict=True):
        assert config.n_blocks == n_blocks
        np.testing.assert_array_equal(config.to_array(), row)
        assert config.to_array().dtype == np.int8
    codes = pack_configurations(rows)
    np.testing.assert_array_equal(unpack_configurations(codes, n_blocks), rows)
    assert [c.code for c in configs] == codes.tolist()
    # integer order of the codes is the lexicographic order of the ±1 rows
    lexicographic = np.lexsort(rows.T[::-1])
    np.testing.assert_array_equal(np.sort(codes), codes[lexicographic])
    assert sorted(configs) == [configs[i] for i in lexicographic]


def test_hashable_and_compact() -> None:
    a = Configuration.from_relations(5, above=[(1, 0)])
    b = Configuration.from_array(a.to_array().astype(np.float64))
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    assert isinstance(a.code, int)
    with pytest.raises(AttributeError):
        a.code = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    ("values", "error", "message"),
    [
        ([1, -1, 1], ValueError, "length"),
        (np.ones(36), ValueError, "length"),
        (np.r_[np.ones(34), 0.0], ValueError, "-1 or \\+1"),
        (np.r_[np.ones(34), 2], ValueError, "-1 or \\+1"),
        (np.r_[np.ones(34), np.nan], ValueError, "-1 or \\+1"),
        (np.ones(35, dtype=bool), TypeError, "dtype"),
        (["a"] * 35, TypeError, "dtype"),
        (1, ValueError, "scalar"),
    ],
)
def test_invalid_input_raises(values: object, error: type[Exception], message: str) -> None:
    with pytest.raises(error, match=message):
        Configuration.from_array(values)


def test_wrong_block_count_raises() -> None:
    with pytest.raises(ValueError, match=r"2\.\.5"):
        Configuration(6, 0)
    with pytest.raises(ValueError, match=r"2\.\.5"):
        Configuration.coplanar(1)
    with pytest.raises(ValueError, match="length 12"):
        Configuration.from_array(-np.ones(35), n_blocks=3)
    with pytest.raises(ValueError, match="code"):
        Configuration(2, 1 << 5)
    with pytest.raises(ValueError, match="block ids"):
        Configuration.from_relations(3, above=[(0, 3)])
    with pytest.raises(ValueError, match="different blocks"):
        Configuration.from_relations(3, close=[(1, 1)])
    with pytest.raises(ValueError, match="vector"):
        Configuration.from_array(-np.ones((2, 35)))


def test_describe() -> None:
    config = Configuration.from_relations(5, above=[(1, 0), (2, 1)], close=[(3, 4)])
    assert config.describe() == "1 on 0, 2 on 1; 3 close 4"
    assert str(config) == config.describe()
    assert Configuration.coplanar(4).describe() == "coplanar"
    assert Configuration.from_relations(3, close=[(0, 2)], held=[1]).describe() == "0 close 2; 1 in the air"
    pyramid = Configuration.from_relations(3, above=[(2, 0), (2, 1)], close=[(0, 1)])
    assert pyramid.describe() == "2 on 0, 2 on 1; 0 close 1"


def test_from_relations_layout() -> None:
    lay = layout(5)
    config = Configuration.from_relations(5, above=[(1, 0)], close=[(3, 4)]).to_array()
    true = set(np.flatnonzero(config > 0).tolist())
    on_table = {lay.on_table_index(i) for i in (0, 2, 3, 4)}
    assert true == {lay.above_index(1, 0), lay.close_index(0, 1), lay.close_index(3, 4), *on_table}
    assert Configuration.coplanar(5).code == 0b11111


def test_relabel_semantics_and_composition() -> None:
    config = Configuration.from_relations(5, above=[(1, 0), (2, 1)], close=[(3, 4)])
    perm = (4, 3, 2, 1, 0)  # block k is renamed perm[k]
    expected = Configuration.from_relations(5, above=[(3, 4), (2, 3)], close=[(1, 0)])
    assert config.relabel(perm) == expected
    assert config.relabel(range(5)) == config
    rng = np.random.default_rng(1)
    for _ in range(20):
        p, q = rng.permutation(5), rng.permutation(5)
        composed = q[p]  # k -> p[k] -> q[p[k]]
        assert config.relabel(p).relabel(q) == config.relabel(composed)
    with pytest.raises(ValueError, match="permutation"):
        config.relabel([0, 0, 1, 2, 3])
    with pytest.raises(ValueError, match="permutation"):
        config.relabel([0, 1, 2])


def test_batch_relabelling_matches_scalar() -> None:
    rows = random_configurations(4, 30, seed=3)
    perms = block_permutations(4)
    batch = relabel_configurations(rows, perms)
    assert batch.shape == (30, 24, rows.shape[1]) and batch.dtype == np.int8
    for i, j in itertools.product(range(0, 30, 7), range(0, 24, 5)):
        expected = Configuration.from_array(rows[i]).relabel(perms[j]).to_array()
        np.testing.assert_array_equal(batch[i, j], expected)
    single = relabel_configurations(rows, perms[5])
    np.testing.assert_array_equal(single, batch[:, 5])


def test_canonical_codes_are_lexicographic_minimum() -> None:
    rows = random_configurations(5, 40, seed=4)
    canonical = canonical_codes(rows)
    for row, code in zip(rows, canonical, strict=True):
        config = Configuration.from_array(row)
        brute = min(config.relabel(p).code for p in itertools.permutations(range(5)))
        assert code == brute
        assert config.canonical().code == brute
    relabelled = relabel_configurations(rows, np.random.default_rng(5).permutation(5))
    np.testing.assert_array_equal(canonical_codes(relabelled), canonical)
    stack_of_4 = Configuration.from_relations(5, above=[(1, 0), (2, 1), (3, 2)])
    two_stacks = Configuration.from_relations(5, above=[(1, 0), (3, 2)])
    assert stack_of_4.canonical() != two_stacks.canonical()


def test_validity_constraints() -> None:
    lay = layout(3)
    ok = Configuration.from_relations(3, above=[(1, 0)], close=[(1, 2)])
    assert ok.is_valid() and ok.validate() is ok

    mutual = ok.to_array().copy()
    mutual[lay.above_index(0, 1)] = 1
    mutual[lay.on_table_index(0)] = -1
    assert "mutual_above" in Configuration.from_array(mutual).violations()

    no_close = ok.to_array().copy()
    no_close[lay.close_index(0, 1)] = -1
    assert Configuration.from_array(no_close).violations() == ["above_without_close"]

    on_table_above = ok.to_array().copy()
    on_table_above[lay.on_table_index(1)] = 1
    assert Configuration.from_array(on_table_above).violations() == ["on_table_while_above"]
    assert not Configuration.from_array(on_table_above).is_valid(resting=False)

    held = Configuration.from_relations(3, held=[2])
    assert held.violations() == ["off_table_unsupported"]
    assert held.is_valid(resting=False)
    with pytest.raises(ValueError, match="off_table_unsupported"):
        held.validate()


def test_batch_validity_matches_scalar_and_resting_rebuild() -> None:
    rows = random_configurations(3, 500, seed=6)
    for resting in (True, False):
        batch = valid_configurations(rows, resting=resting)
        scalar = [Configuration.from_array(r).is_valid(resting=resting) for r in rows]
        assert batch.tolist() == scalar
    assert set(constraint_violations(rows)) == {
        "mutual_above",
        "above_without_close",
        "on_table_while_above",
        "off_table_unsupported",
    }
    rebuilt = resting_on_table(rows)
    lay = layout(3)
    np.testing.assert_array_equal(
        rebuilt[:, : lay.n_close + lay.n_above], rows[:, : lay.n_close + lay.n_above]
    )
    sane = ~constraint_violations(rows)["mutual_above"] & ~constraint_violations(rows)["above_without_close"]
    assert valid_configurations(rebuilt[sane]).all()


def test_physical_stack_gives_a_valid_configuration() -> None:
    positions = np.array(
        [
            [1.30, 0.70, 0.425],
            [1.30, 0.70, 0.475],
            [1.20, 0.60, 0.425],
            [1.40, 0.85, 0.425],
            [1.10, 0.90, 0.425],
        ]
    )
    config = Configuration.from_array(configurations_from_positions(positions))
    assert config.is_valid()
    assert config.describe() == "1 on 0"


def test_as_configuration_array_accepts_floats() -> None:
    values = np.where(random_configurations(2, 3) > 0, 1.0, -1.0)
    out = as_configuration_array(values)
    assert out.dtype == np.int8 and out.shape == (3, 5)
