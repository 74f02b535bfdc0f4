"""``hme eval-goals`` and ``hme goal-space info|export`` through the real Typer app."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
from typer.testing import CliRunner

from hme.cli import COMMAND_MODULES, app
from hme.goals import evaluation_classes, load_goal_space

for module in COMMAND_MODULES:
    importlib.import_module(module)


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cli_cache")


def run(cache: Path, *args: str):
    return CliRunner().invoke(app, list(args), env={"HME_CACHE_DIR": str(cache)})


def test_goal_commands_are_registered() -> None:
    assert "hme.cli.goal_commands" in COMMAND_MODULES


@pytest.mark.parametrize("n_blocks", [2, 5])
def test_eval_goals_json(cache: Path, n_blocks: int) -> None:
    result = run(cache, "eval-goals", "--n-blocks", str(n_blocks), "--json")
    assert result.exit_code == 0, result.output
    expected = {name: rows.shape[0] for name, rows in evaluation_classes(n_blocks).items()}
    assert json.loads(result.output) == expected


def test_eval_goals_table(cache: Path) -> None:
    result = run(cache, "eval-goals")
    assert result.exit_code == 0
    lines = result.output.splitlines()
    assert lines[0].split() == ["C1", "10"] and lines[-1].split() == ["total", "765"]


def test_goal_space_info_json(cache: Path) -> None:
    result = run(cache, "goal-space", "info", "minimal", "--n-blocks", "5", "--json")
    assert result.exit_code == 0, result.output
    info = json.loads(result.output)
    assert list(info) == ["name", "n_blocks", "nodes", "edges", "directed", "class_counts"]
    assert (info["name"], info["n_blocks"], info["nodes"], info["edges"], info["directed"]) == (
        "minimal",
        5,
        321,
        320,
        True,
    )
    assert {k: v for k, v in info["class_counts"].items() if v} == {"S2": 20, "S3": 60, "S4": 120, "S5": 120}
    oracle = json.loads(run(cache, "goal-space", "info", "oracle", "--n-blocks", "3", "--json").output)
    assert (oracle["nodes"], oracle["edges"], oracle["directed"]) == (35, 39, False)
    assert sum(oracle["class_counts"].values()) == 22
    assert (cache / "goal_spaces").is_dir()


def test_goal_space_info_table(cache: Path) -> None:
    result = run(cache, "goal-space", "info", "oracle-wl", "--n-blocks", "4")
    assert result.exit_code == 0
    assert "nodes     512" in result.output and "edges     666" in result.output


@pytest.mark.parametrize("file_format", ["graphml", "json"])
def test_goal_space_export(cache: Path, tmp_path: Path, file_format: str) -> None:
    out = tmp_path / f"minimal3.{file_format}"
    result = run(
        cache,
        "goal-space",
        "export",
        "minimal",
        "--n-blocks",
        "3",
        "--format",
        file_format,
        "--out",
        str(out),
    )
    assert result.exit_code == 0, result.output
    space = load_goal_space("minimal", 3, root=cache)
    if file_format == "json":
        data = json.loads(out.read_text())
        np.testing.assert_array_equal(np.array(data["nodes"]), space.vectors())
        assert data["edges"] == space.edges.tolist() and data["directed"] is True
    else:
        graph = nx.read_graphml(out)
        assert graph.is_directed() and graph.number_of_nodes() == 13 and graph.number_of_edges() == 12
        labels = {tuple(int(v) for v in d["configuration"].split(",")) for _, d in graph.nodes(data=True)}
        assert labels == {tuple(row) for row in space.vectors().tolist()}


@pytest.mark.parametrize(
    "args",
    [
        ("goal-space", "info", "full", "--n-blocks", "5"),
        ("goal-space", "info", "oracle", "--n-blocks", "6"),
        ("eval-goals", "--n-blocks", "1"),
        ("goal-space", "export", "oracle", "--format", "csv", "--out", "x.csv"),
    ],
)
def test_bad_values_exit_with_status_2(cache: Path, args: tuple[str, ...]) -> None:
    result = run(cache, *args)
    assert result.exit_code == 2
