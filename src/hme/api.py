"""The Python API for users: load a run, act with its policy, evaluate it, render a video of it.

>>> from hme.api import load_run
>>> with load_run("runs/individual-tiny-seed0-...") as agent:     # doctest: +SKIP
...     actions = agent.act(obs, achieved, goal)                  # batched, deterministic by default
...     metrics = agent.evaluate()                                # the run's evaluation (A.3)
...     coverage = agent.evaluate({"goals": "oracle"})            # the oracle coverage evaluation
...     agent.render("agent.mp4")                                 # one goal per evaluation class

:func:`render_run` is what ``hme render DIR`` calls. Rendering a Fetch run needs a headless OpenGL (EGL
or OSMesa, see :mod:`hme.envs.render`); maze runs are drawn from above with matplotlib
(:mod:`hme.maze.video`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from hme.config.run import RunConfig, build_config, from_json_dict, to_json_dict
from hme.train.run_dir import RunPaths, load_checkpoint, read_config_json
from hme.train.runner import build_trainer, check_device, evaluate_run, seed_global_rngs
from hme.train.trainer import Trainer, TrainerContext

__all__ = ["LoadedRun", "default_maze_goals", "evaluate_run", "load_run", "render_run"]


class LoadedRun:
    """A trained agent restored from a run directory's checkpoint (see :func:`load_run`)."""

    def __init__(self, root: Path, config: RunConfig, trainer: Trainer, epoch: int, checkpoint: str) -> None:
        self.root = root
        self.config = config
        self.trainer = trainer
        self.epoch = epoch
        self.checkpoint = checkpoint

    def act(
        self, obs: np.ndarray, achieved: np.ndarray, goal: np.ndarray, deterministic: bool = True
    ) -> np.ndarray:
        """Actions (B, 4) of the run's policy for raw batched observations, achieved and desired goals."""
        agent = getattr(self.trainer, "agent", None)
        if agent is None:
            raise TypeError(f"the trainer of kind {self.config.kind!r} has no policy to act with")
        result: np.ndarray = agent.act(
            np.atleast_2d(obs), np.atleast_2d(achieved), np.atleast_2d(goal), deterministic
        )
        return result

    def evaluate(self, options: Mapping[str, Any] | None = None) -> dict[str, float]:
        """The trainer's evaluation (``None``: as in training; ``{"goals": "oracle"}``: oracle coverage).

        It draws the starts and goals of the run's evaluation after the checkpoint's epoch (``{"seed": S}``:
        others), so by default it reproduces that epoch's ``metrics.csv`` row."""
        return dict(self.trainer.evaluate({"epoch": self.epoch, **(options or {})}))

    def render(
        self,
        path: str | os.PathLike[str],
        goals: np.ndarray | Sequence[int] | None = None,
        *,
        seed: int = 0,
        width: int = 480,
        height: int = 480,
        fps: int = 25,
    ) -> Path:
        """Write a video (``.mp4`` or ``.gif``) of the agent pursuing ``goals`` one after the other.

        Fetch runs: each goal starts from a fresh coplanar reset and is pursued as in the run's evaluation
        (through the planner, or directly for ``-authors-code`` runs); ``goals`` are (G, D) configurations,
        by default one drawn from every evaluation class; frames come from MuJoCo's offscreen renderer (a
        headless OpenGL). Maze runs: ``goals`` are cell ids (default 4 cells spread over the maze), each
        pursued from the start cell along the agent's safest path as in evaluation; frames are drawn from
        above with matplotlib, so no OpenGL is needed. Returns the video's path.
        """
        if self.config.kind == "maze":
            return self._render_maze(path, goals, seed=seed, width=width, height=height, fps=fps)
        if self.config.kind != "fetch":
            raise TypeError(f"render supports fetch and maze runs, this run is of kind {self.config.kind!r}")
        return self._render_fetch(path, goals, seed=seed, width=width, height=height, fps=fps)

    def _render_fetch(
        self, path: str | os.PathLike[str], goals: Any, *, seed: int, width: int, height: int, fps: int
    ) -> Path:
        from hme.envs.render import write_video
        from hme.envs.vector import FetchManipulateVectorEnv
        from hme.fetch.episodes import Profile
        from hme.fetch.evaluation import Evaluator
        from hme.goals.evaluation import sample_goals
        from hme.semantics.configuration import as_configuration_array

        trainer = self.trainer
        n_blocks = trainer.settings.n_blocks  # type: ignore[attr-defined]
        rng = np.random.default_rng(seed)
        if goals is None:
            goals = np.concatenate(list(sample_goals(n_blocks, 1, rng).values()))
        goals = as_configuration_array(goals, n_blocks).reshape(-1, trainer.env.layout.dim)  # type: ignore[attr-defined]
        frames: list[np.ndarray] = []
        envs: list[FetchManipulateVectorEnv] = []

        def make_env(worlds: int) -> FetchManipulateVectorEnv:
            env = FetchManipulateVectorEnv(
                worlds, n_blocks=n_blocks, render_mode="rgb_array", width=width, height=height, num_threads=1
            )
            envs.append(env)
            return env

        def grab() -> None:
            rendered = envs[0].render()
            assert rendered is not None, "an rgb_array env renders frames"
            frames.append(rendered[0])

        settings = trainer.evaluator.settings  # type: ignore[attr-defined]
        evaluator = Evaluator(
            n_blocks, settings.__class__(**{**settings.__dict__, "max_worlds": 1}), make_env, grab
        )
        try:
            evaluator.pursue(goals, trainer.act_deterministic, trainer.graph, rng, Profile())  # type: ignore[attr-defined]
        finally:
            evaluator.close()
        return write_video(path, frames, fps=fps)

    def _render_maze(
        self, path: str | os.PathLike[str], goals: Any, *, seed: int, width: int, height: int, fps: int
    ) -> Path:
        from hme.envs.maze import PointMazeVectorEnv
        from hme.envs.render import write_video
        from hme.maze.video import draw_episode_frames, record_evaluation_episodes

        trainer: Any = self.trainer
        settings, layout = trainer.config, trainer.layout
        if goals is None:
            goals = default_maze_goals(layout.num_cells)
        cells = [int(c) for c in np.atleast_1d(np.asarray(goals)).ravel()]
        bad = [c for c in cells if not 1 <= c <= layout.num_cells]
        if bad or not cells:
            raise ValueError(
                f"maze goals must be cell ids 1..{layout.num_cells} of {settings.maze!r}, got {cells!r}"
            )
        start = layout.start_cell
        planned = trainer.graph.safest_paths_from(start)
        paths = []
        for cell in cells:
            route = planned.get(cell) or [start, cell]
            paths.append(route[1:] if len(route) > 1 else [cell])
        env = PointMazeVectorEnv(
            1,
            settings.maze,
            backend=settings.eval_backend,
            turn_scale=settings.turn_scale,
            success_distance=settings.train_success_distance,
        )
        try:
            episodes = record_evaluation_episodes(
                env, trainer._policy, paths, settings.rollout_steps, settings.eval_success_distance, seed
            )
        finally:
            env.close()
        known = [int(node) for node in trainer.graph.nodes]
        frames = draw_episode_frames(
            layout, episodes, known, width=width, height=height, title=f"epoch {self.epoch}, "
        )
        return write_video(path, frames, fps=fps)

    def close(self) -> None:
        self.trainer.close()

    def __enter__(self) -> LoadedRun:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def load_run(
    run_dir: str | os.PathLike[str], checkpoint: str = "latest", device: str | None = None
) -> LoadedRun:
    """Rebuild a run's trainer from ``config.json`` and restore ``checkpoints/<checkpoint>.pt``.

    ``checkpoint``: ``latest`` or ``epoch_<k>``; ``device``: override the stored device (cpu or cuda).
    """
    paths = RunPaths(Path(run_dir))
    config = from_json_dict(read_config_json(paths.root))
    if device is not None:
        config = build_config({**to_json_dict(config), "device": device})
    check_device(config.device)
    state = load_checkpoint(paths.checkpoint(checkpoint))
    seed_global_rngs(config.seed, config.device)
    import logging

    trainer = build_trainer(
        config, TrainerContext(paths, logging.getLogger(f"hme.{config.kind}"), config.device)
    )
    try:
        trainer.load_state_dict(state["trainer"])
    except Exception:
        trainer.close()
        raise
    return LoadedRun(paths.root, config, trainer, int(state["epoch"]), checkpoint)


def default_maze_goals(num_cells: int, count: int = 4) -> list[int]:
    """``count`` cell ids spread evenly over a maze's numbering (which runs away from the start), the
    last cell included: the goals ``hme render`` shows by default."""
    return sorted({round(float(c)) for c in np.linspace(1, num_cells, count + 1)[1:]})


def render_run(
    run_dir: str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
    *,
    checkpoint: str = "latest",
    goals: np.ndarray | Sequence[int] | None = None,
    seed: int = 0,
    width: int = 480,
    height: int = 480,
    fps: int = 25,
) -> Path:
    """``hme render DIR``: a video of the run's agent pursuing goals (default ``DIR/videos/<checkpoint>.mp4``;
    ``goals`` as in :meth:`LoadedRun.render`)."""
    root = Path(run_dir)
    target = Path(out) if out is not None else root / "videos" / f"{checkpoint}.mp4"
    with load_run(root, checkpoint) as run:
        return run.render(target, goals, seed=seed, width=width, height=height, fps=fps)
