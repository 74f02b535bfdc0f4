"""``hme render [DIR]``: a video of the scripted expert building a structure in Fetch Manipulate, or,
given a run directory, of that run's trained agent pursuing goals (Fetch: MuJoCo's offscreen renderer;
maze: a top-down matplotlib drawing).

Every expected failure (a bad ``MUJOCO_GL``, no headless OpenGL, a corrupt checkpoint, a bad option)
ends in one ``error:`` line naming the cause and the fix, with exit status 2 (bad input) or 1.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, TypeVar

import typer

from hme.cli.app import app, fail

if TYPE_CHECKING:
    import numpy as np

    from hme.envs.scripted import ScriptedEpisode

CAMERAS = ("closeup", "authors")
SCRIPTED_VIDEO_DIR = Path("runs") / "videos"
"""Where ``hme render`` (no DIR) writes its video unless ``--out`` says otherwise."""

T = TypeVar("T")


def _render_guarded(action: Callable[[], T]) -> T:
    """Check ``MUJOCO_GL`` (before MuJoCo is imported), run ``action``, and turn the expected errors into
    one line and an exit status: 2 for bad input, 1 for a missing library or an unreadable checkpoint."""
    from hme.config.run import ConfigError
    from hme.envs.headless_gl import GLSettingError, check_mujoco_gl
    from hme.train.run_dir import CheckpointError, RunDirError

    try:
        check_mujoco_gl()
    except GLSettingError as exc:
        raise fail(str(exc), 2) from None
    from hme.envs.render import RenderingUnavailableError

    try:
        return action()
    except (ConfigError, RunDirError, ValueError, TypeError) as exc:
        raise fail(str(exc), 2) from None
    except (CheckpointError, RenderingUnavailableError, FileNotFoundError) as exc:
        raise fail(str(exc), 1) from None


def record_scripted_video(
    out: Path | None = None,
    *,
    task: str = "stack3",
    n_blocks: int = 5,
    seed: int = 0,
    size: int = 480,
    fps: int = 25,
    camera: str = "closeup",
    max_steps: int = 600,
    frames_dir: Path | None = None,
) -> tuple[Path, ScriptedEpisode]:
    """Run the scripted expert on ``task`` in a rendered env and write the video; returns (path, episode).

    ``out`` ends in .mp4 or .gif (default ``runs/videos/fetch_<task>_seed<seed>.mp4``); ``frames_dir`` also
    keeps every frame as a PNG.
    """
    from hme.envs.fetch_manipulate import FetchManipulateEnv
    from hme.envs.render import closeup_camera, write_png, write_video
    from hme.envs.scripted import run_scripted_episode, task_moves

    if camera not in CAMERAS:
        raise ValueError(f"camera must be one of {CAMERAS}, got {camera!r}")
    moves = task_moves(task, n_blocks)
    out = Path(out) if out is not None else SCRIPTED_VIDEO_DIR / f"fetch_{task}_seed{seed}.mp4"
    frames: list[np.ndarray] = []
    env = FetchManipulateEnv(n_blocks=n_blocks, render_mode="rgb_array", width=size, height=size)

    def grab(e: FetchManipulateEnv) -> None:
        frame = e.render()
        assert frame is not None, "an rgb_array env renders frames"
        frames.append(frame)

    try:
        if camera == "closeup":
            env.camera = closeup_camera()
        episode = run_scripted_episode(env, moves, seed=seed, max_steps=max_steps, on_step=grab)
    finally:
        env.close()
    path = write_video(out, frames, fps=fps)
    if frames_dir is not None:
        for index, frame in enumerate(frames):
            write_png(Path(frames_dir) / f"frame_{index:04d}.png", frame)
    return path, episode


@app.command("render")
def render(
    run_dir: Annotated[
        Path | None,
        typer.Argument(
            help="A run directory (Fetch or maze): render its trained agent instead of the scripted expert"
        ),
    ] = None,
    checkpoint: Annotated[str, typer.Option(help="With DIR: 'latest' or 'epoch_<k>'")] = "latest",
    out: Annotated[
        Path | None,
        typer.Option(
            help="Video file (.mp4 or .gif). Default: DIR/videos/<checkpoint>.mp4 with DIR, "
            "else runs/videos/fetch_<task>_seed<seed>.mp4"
        ),
    ] = None,
    n_blocks: Annotated[int, typer.Option(help="Blocks in the scene (2..5)")] = 5,
    seed: Annotated[
        int, typer.Option(help="Reset seed: the blocks' start positions (with DIR: the goals and starts)")
    ] = 0,
    task: Annotated[str, typer.Option(help="stack2..stack5, pyramid3 or pyramid3_stack2")] = "stack3",
    size: Annotated[int, typer.Option(help="Frame width and height in pixels")] = 480,
    fps: Annotated[int, typer.Option(help="Frames per second of the video")] = 25,
    camera: Annotated[
        str, typer.Option(help="closeup (the table) or authors (the authors' viewer)")
    ] = "closeup",
    frames_dir: Annotated[Path | None, typer.Option(help="Also write every frame as a PNG here")] = None,
) -> None:
    """Render the scripted expert building a stack (or pyramid) in Fetch Manipulate to a video; with DIR,
    render that run's trained agent pursuing evaluation goals (a maze run: seen from above, no OpenGL)."""
    if run_dir is not None:

        def agent_video() -> Path:
            from hme.api import render_run

            return render_run(
                run_dir, out, checkpoint=checkpoint, seed=seed, width=size, height=size, fps=fps
            )

        path = _render_guarded(agent_video)
        typer.echo(f"wrote {path} (agent of {run_dir}, checkpoint {checkpoint}, seed {seed})")
        return
    path, episode = _render_guarded(
        lambda: record_scripted_video(
            out,
            task=task,
            n_blocks=n_blocks,
            seed=seed,
            size=size,
            fps=fps,
            camera=camera,
            frames_dir=frames_dir,
        )
    )
    verdict = "built" if episode.built and episode.stable else "NOT built"
    typer.echo(f"wrote {path} ({task}, {n_blocks} blocks, seed {seed}: {verdict} in {episode.steps} steps)")
