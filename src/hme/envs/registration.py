"""Gymnasium registration of the package's environments (the only side effect of ``import hme``)."""

from __future__ import annotations

import gymnasium

FETCH_MANIPULATE_ID = "hme/FetchManipulate-v0"
POINT_MAZE_ID = "hme/PointMaze-v0"


def register_envs() -> None:
    """Register every ``hme/`` environment id once (idempotent)."""
    if FETCH_MANIPULATE_ID not in gymnasium.registry:
        gymnasium.register(
            id=FETCH_MANIPULATE_ID,
            entry_point="hme.envs.fetch_manipulate:FetchManipulateEnv",
            vector_entry_point="hme.envs.vector:FetchManipulateVectorEnv",
            max_episode_steps=200,
        )
    if POINT_MAZE_ID not in gymnasium.registry:
        gymnasium.register(
            id=POINT_MAZE_ID,
            entry_point="hme.envs.maze:PointMazeEnv",
            vector_entry_point="hme.envs.maze:PointMazeVectorEnv",
        )
