"""The package's layers, as docs/design.md declares them: every import of ``src/hme`` (module-level,
function-local and type-only ones alike) goes to a lower layer or stays in its own package, and no two
modules import each other."""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
DESIGN = ROOT / "docs" / "design.md"


def declared_layers() -> dict[str, int]:
    """Package -> layer number, from the ``<!-- layers -->`` block of docs/design.md."""
    text = DESIGN.read_text(encoding="utf-8")
    block = re.search(r"<!-- layers -->\s*```text\n(.*?)```\s*<!-- /layers -->", text, re.S)
    assert block is not None, "docs/design.md has no <!-- layers --> block"
    layers: dict[str, int] = {}
    for line in block.group(1).splitlines():
        match = re.match(r"(\d+)\s+((?:[a-z_]+ )*[a-z_]+)\s{2,}", line)
        assert match is not None, f"cannot read the layer line {line!r}"
        for package in match.group(2).split():
            layers[package] = int(match.group(1))
    return layers


def modules() -> dict[str, Path]:
    """Every module of ``src/hme`` by dotted name (a package by its ``__init__``)."""
    found = {}
    for path in sorted((SRC / "hme").rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        found[".".join(parts)] = path
    return found


def imported(name: str, path: Path, known: dict[str, Path]) -> Iterator[str]:
    """The ``hme`` modules ``path`` imports anywhere in its body (``from a import b`` counts a.b when that
    is a module)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            targets = [target] + [f"{target}.{alias.name}" for alias in node.names]
        else:
            continue
        yield from (target for target in targets if target in known)


def package_of(module: str) -> str:
    """``hme.fetch.trainer`` -> ``fetch``; a top-level module (``hme.files``) is its own package."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "hme"


def import_graph() -> dict[str, set[str]]:
    known = modules()
    return {name: set(imported(name, path, known)) - {name} for name, path in known.items()}


def test_design_declares_every_package() -> None:
    layers = declared_layers()
    packages = {package_of(name) for name in modules()} - {"hme"}
    assert sorted(packages - set(layers)) == [], "packages missing from docs/design.md's layers"
    assert sorted(set(layers) - packages) == [], "docs/design.md declares packages that do not exist"
    layout = DESIGN.read_text(encoding="utf-8")
    for package in packages:
        directory = SRC / "hme" / package
        entry = f"{package}/" if directory.is_dir() else f"{package}.py"
        assert entry in layout, f"docs/design.md's layout does not show {entry}"


def test_imports_go_down_the_layers() -> None:
    layers = declared_layers()
    wrong = []
    for module, targets in import_graph().items():
        source = package_of(module)
        if source == "hme":  # the package's __init__ registers the environments
            continue
        for target in targets:
            goal = package_of(target)
            if goal in (source, "hme"):
                continue
            if layers[goal] >= layers[source]:
                wrong.append(f"{module} (layer {layers[source]}) imports {target} (layer {layers[goal]})")
    assert wrong == []


def test_no_module_imports_another_that_imports_it_back() -> None:
    graph = import_graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(node: str) -> None:  # Tarjan's strongly connected components
        index[node] = low[node] = len(index)
        stack.append(node)
        for target in graph[node]:
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    assert cycles == []


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("from hme.train.runner import run\n", "hme.train.runner"),
        ("def f():\n    from hme.fetch import trainer\n", "hme.fetch.trainer"),
        ("if TYPE_CHECKING:\n    import hme.maze.trainer\n", "hme.maze.trainer"),
    ],
)
def test_the_reader_sees_every_kind_of_import(tmp_path: Path, source: str, expected: str) -> None:
    path = tmp_path / "probe.py"
    path.write_text(source, encoding="utf-8")
    assert expected in set(imported("hme.probe", path, modules()))
