"""The continuous point mazes (the paper's proof of concept), read top to bottom: rollouts
(:mod:`~hme.maze.episodes`), the trainer (:mod:`~hme.maze.trainer`), presets, report sections and
videos. The simulator itself is :mod:`hme.envs.maze`."""
