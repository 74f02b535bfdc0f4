"""Offscreen rendering of MuJoCo scenes to RGB frames, PNG files and MP4/GIF videos.

Rendering needs an OpenGL implementation without a display: OSMesa (Debian/Ubuntu package
``libosmesa6``) or EGL (``libegl1`` plus a vendor library such as Mesa's ``libegl-mesa0``, which
``--no-install-recommends`` leaves out). Select one with ``MUJOCO_GL=osmesa`` or ``MUJOCO_GL=egl``;
unset, OSMesa is used when its library is installed (it needs no driver), else EGL.

``mujoco.Renderer`` binds its GL backend when ``mujoco`` is first imported (from ``MUJOCO_GL``,
defaulting to GLFW, which needs a display). :class:`OffscreenRenderer` creates its headless context
explicitly instead (``mujoco.egl`` / ``mujoco.osmesa``), so rendering works however and whenever
``mujoco`` was imported. One process can use only one of the two backends (PyOpenGL binds its
platform once).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from types import TracebackType
from typing import TypedDict

import mujoco
import numpy as np
import numpy.typing as npt

from hme.envs.fetch_scene import VIEWER_CAMERA
from hme.envs.headless_gl import GL_BACKENDS, gl_backend, missing_library_message
from hme.files import atomic_path

__all__ = [
    "GL_BACKENDS",
    "OffscreenRenderer",
    "RenderingUnavailableError",
    "gl_backend",
    "write_png",
    "write_video",
]

RENDER_MODES = (None, "rgb_array")
VIDEO_SUFFIXES = (".mp4", ".gif")


class RenderingUnavailableError(RuntimeError):
    """No headless OpenGL context could be created; the message names the package to install."""


def check_render_mode(render_mode: object) -> str | None:
    if render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}")
    return render_mode


def _gl_context(backend: str, width: int, height: int) -> object:
    if backend not in GL_BACKENDS:
        raise ValueError(f"GL backend must be one of {sorted(GL_BACKENDS)}, got {backend!r}")
    missing = missing_library_message(backend)
    if missing is not None:
        raise RenderingUnavailableError(missing)
    context = None
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        else:
            from mujoco.osmesa import GLContext
        # Built in two steps so that a failing __init__ leaves an object whose __del__ (free) works:
        # otherwise Python prints "Exception ignored in GLContext.__del__" after the real error.
        context = GLContext.__new__(GLContext)
        context._context = None
        context._buffer = None
        context.__init__(width, height)
        context.make_current()
    except Exception as err:
        if context is not None:
            with contextlib.suppress(Exception):
                context.free()
            context._context = None
        other = next(b for b in GL_BACKENDS if b != backend)
        first_line = str(err).splitlines()[0] if str(err) else ""
        raise RenderingUnavailableError(
            f"cannot create a headless OpenGL context with MUJOCO_GL={backend} ({type(err).__name__}: "
            f"{first_line}); install its system package (apt-get install {GL_BACKENDS[backend]}) or use "
            f"MUJOCO_GL={other} (apt-get install {GL_BACKENDS[other]})"
        ) from err
    return context


class CameraPose(TypedDict):
    """The keyword arguments of :func:`viewer_camera`."""

    lookat: tuple[float, float, float]
    distance: float
    azimuth: float
    elevation: float


CLOSEUP_CAMERA: CameraPose = {
    "lookat": (1.3, 0.75, 0.47),
    "distance": 1.2,
    "azimuth": 160.0,
    "elevation": -30.0,
}
"""A closer view of the table than the authors' camera, for videos of the blocks."""


def viewer_camera(
    lookat: np.ndarray | Sequence[float],
    distance: float = VIEWER_CAMERA["distance"],
    azimuth: float = VIEWER_CAMERA["azimuth"],
    elevation: float = VIEWER_CAMERA["elevation"],
) -> mujoco.MjvCamera:
    """A free camera; by default the authors' viewer (distance 2.5, azimuth 132, elevation -14)."""
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = lookat
    camera.distance = distance
    camera.azimuth = azimuth
    camera.elevation = elevation
    return camera


def closeup_camera() -> mujoco.MjvCamera:
    return viewer_camera(**CLOSEUP_CAMERA)


class OffscreenRenderer:
    """Renders ``(height, width, 3)`` uint8 frames of one model from any of its ``MjData``.

    Use it as a context manager or call :meth:`close` (the OSMesa backend otherwise reports a
    harmless error at interpreter exit).
    """

    def __init__(
        self, model: mujoco.MjModel, width: int = 480, height: int = 480, backend: str | None = None
    ):
        limit = (model.vis.global_.offwidth, model.vis.global_.offheight)
        if not (
            isinstance(width, int)
            and isinstance(height, int)
            and 0 < width <= limit[0]
            and 0 < height <= limit[1]
        ):
            raise ValueError(
                f"frame size must be positive ints up to {limit[0]}x{limit[1]}, got {width!r}x{height!r}"
            )
        self.model = model
        self.width, self.height = width, height
        self.backend = backend or gl_backend()
        self._gl = _gl_context(self.backend, width, height)
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        self._option = mujoco.MjvOption()
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._pixels = np.empty((height, width, 3), dtype=np.uint8)

    def render(self, data: mujoco.MjData, camera: mujoco.MjvCamera) -> np.ndarray:
        """One RGB frame of ``data`` as seen from ``camera`` (a new array)."""
        if self._context is None:
            raise RuntimeError("render() called on a closed OffscreenRenderer")
        self._gl.make_current()  # type: ignore[attr-defined]
        mujoco.mjv_updateScene(
            self.model, data, self._option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(self._pixels, None, self._rect, self._context)
        return np.flipud(self._pixels).copy()

    def close(self) -> None:
        if self._context is not None:
            self._gl.make_current()  # type: ignore[attr-defined]
            self._context.free()
            self._context = None
            self._gl.free()  # type: ignore[attr-defined]

    def __enter__(self) -> OffscreenRenderer:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def write_video(path: str | os.PathLike[str], frames: Iterable[np.ndarray], fps: int = 25) -> Path:
    """Write RGB frames to an ``.mp4`` (H.264 through imageio-ffmpeg) or ``.gif``, atomically."""
    import imageio.v2 as imageio

    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"video file must end in one of {VIDEO_SUFFIXES}, got {str(path)!r}")
    images: list[npt.ArrayLike] = [np.asarray(f, dtype=np.uint8) for f in frames]
    if not images:
        raise ValueError("write_video needs at least one frame")
    with atomic_path(path) as temp:
        if path.suffix.lower() == ".mp4":
            # yuv420p plays everywhere; it needs even sides, which macro_block_size 2 ensures.
            writer = imageio.get_writer(
                temp,
                format="FFMPEG",
                mode="I",
                fps=fps,
                codec="libx264",
                macro_block_size=2,
                pixelformat="yuv420p",
            )
            with writer:
                for image in images:
                    writer.append_data(image)
        else:
            imageio.mimsave(temp, images, format="GIF", duration=1000.0 / fps, loop=0)
    return path


def write_png(path: str | os.PathLike[str], frame: np.ndarray) -> Path:
    """Write one RGB frame as a PNG file, atomically."""
    import imageio.v2 as imageio

    path = Path(path)
    with atomic_path(path) as temp:
        imageio.imwrite(temp, np.asarray(frame, dtype=np.uint8), format="PNG")
    return path
