"""The autotelic agent: goal memory, semantic graph and planner, goal selection, competence.

Names are imported on first use, so ``import hme.agent`` stays light (the graph pulls in networkx and scipy).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_EXPORTS = {
    "GoalBatch": "hme.agent.goal_memory",
    "GoalMemory": "hme.agent.goal_memory",
    "GraphUpdate": "hme.agent.semantic_graph",
    "SemanticGraph": "hme.agent.semantic_graph",
    "cap_path": "hme.agent.semantic_graph",
    "edge_weight": "hme.agent.semantic_graph",
    "MAZE_STABILITY_WINDOW": "hme.agent.stability",
    "STABILITY_WINDOW": "hme.agent.stability",
    "reached_stably": "hme.agent.stability",
}

__all__ = [
    "MAZE_STABILITY_WINDOW",
    "STABILITY_WINDOW",
    "GoalBatch",
    "GoalMemory",
    "GraphUpdate",
    "SemanticGraph",
    "cap_path",
    "edge_weight",
    "reached_stably",
]

if TYPE_CHECKING:
    from hme.agent.goal_memory import GoalBatch, GoalMemory
    from hme.agent.semantic_graph import GraphUpdate, SemanticGraph, cap_path, edge_weight
    from hme.agent.stability import MAZE_STABILITY_WINDOW, STABILITY_WINDOW, reached_stably


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'hme.agent' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
