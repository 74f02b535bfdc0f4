"""The Python API for users: load a run, act with its policy, evaluate it, render a video of it.

>>> from hme.api import load_run
>>> with load_run("runs/individual-tiny-seed0-...") as agent:     # doctest: +SKIP
...     actions = agent.act(obs, achieved, goal)                  # batched, deterministic by default
...     metrics = agent.evaluate()                                # the run's evaluation (A.3)
...     coverage = agent.evaluate({"goals": "oracle"})            # the oracle coverage evaluation
...     agent.render("agent.mp4")                                 # one goal per evaluation class

:func:`render_run` is what ``hme render DIR`` calls. Rendering needs a headless OpenGL (EGL or OSMesa,
see :mod:`hme.envs.render`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from hme.experiments.config import RunConfig, build_config, from_json_dict, to_json_dict
from hme.train.run_dir import RunPaths, load_checkpoint, read_config_json
from hme.train.runner import build_trainer, check_device, evaluate_run, seed_global_rngs
from hme.train.trainer import Trainer, TrainerContext

__all__ = ["LoadedRun", "evaluate_run", "load_run", "render_run"]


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
        return agent.act(np.atleast_2d(obs), np.atleast_2d(achieved), np.atleast_2d(goal), deterministic)

    def evaluate(self, options: Mapping[str, Any] | None = None) -> dict[str, float]:
        """The trainer's evaluation (``None``: as in training; ``{"goals": "oracle"}``: oracle coverage).

        It draws the starts and goals of the run's evaluation after the checkpoint's epoch (``{"seed": S}``:
        others), so by default it reproduces that epoch's ``metrics.csv`` row."""
        return dict(self.trainer.evaluate({"epoch": self.epoch, **(options or {})}))

    def render(
        self,
        path: str | os.PathLike[str],
        goals: np.ndarray | None = None,
        *,
        seed: int = 0,
        width: int = 480,
        height: int = 480,
        fps: int = 25,
    ) -> Path:
        """Write a video (``.mp4`` or ``.gif``) of the agent pursuing ``goals`` one after the other.

        Each goal starts from a fresh coplanar reset and is pursued as in the run's evaluation (through the
        planner, or directly for ``-authors-code`` runs). ``goals``: (G, D) configurations; default one goal
        drawn from every evaluation class. Returns the video's path.
        """
        from hme.envs.render import write_video
        from hme.envs.vector import FetchManipulateVectorEnv
        from hme.goals.evaluation import sample_goals
        from hme.semantics.configuration import as_configuration_array
        from hme.train.fetch_episodes import Profile
        from hme.train.fetch_eval import Evaluator

        trainer = self.trainer
        if self.config.kind != "fetch":
            raise TypeError(f"render supports fetch runs, this run is of kind {self.config.kind!r}")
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
            frames.append(envs[0].render()[0])

        settings = trainer.evaluator.settings  # type: ignore[attr-defined]
        evaluator = Evaluator(
            n_blocks, settings.__class__(**{**settings.__dict__, "max_worlds": 1}), make_env, grab
        )
        try:
            evaluator.pursue(goals, trainer.act_deterministic, trainer.graph, rng, Profile())  # type: ignore[attr-defined]
        finally:
            evaluator.close()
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


def render_run(
    run_dir: str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
    *,
    checkpoint: str = "latest",
    goals: np.ndarray | None = None,
    seed: int = 0,
    width: int = 480,
    height: int = 480,
    fps: int = 25,
) -> Path:
    """``hme render DIR``: a video of the run's agent pursuing goals
    (default ``DIR/videos/<checkpoint>.mp4``)."""
    root = Path(run_dir)
    target = Path(out) if out is not None else root / "videos" / f"{checkpoint}.mp4"
    with load_run(root, checkpoint) as run:
        return run.render(target, goals, seed=seed, width=width, height=height, fps=fps)
