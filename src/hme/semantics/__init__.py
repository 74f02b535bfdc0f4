"""Semantic configurations: layout, predicates, configuration type, evaluation classes."""

from hme.semantics.layout import (
    Layout,
    configuration_dim,
    configurations_from_positions,
    incremental_reward,
    layout,
)

__all__ = ["Layout", "configuration_dim", "configurations_from_positions", "incremental_reward", "layout"]
