"""Which headless OpenGL backend MuJoCo rendering uses, checked before ``mujoco`` is imported.

``import mujoco`` itself fails on an unknown ``MUJOCO_GL`` value (``RuntimeError: invalid value for
environment variable MUJOCO_GL``), so commands that render call :func:`check_mujoco_gl` first and turn
a bad value into a one-line error. This module imports nothing heavy.
"""

from __future__ import annotations

import ctypes.util
import os

GL_BACKENDS = {"egl": "libegl1 libegl-mesa0", "osmesa": "libosmesa6"}
"""Headless OpenGL backends and the Debian/Ubuntu system package each needs."""

GL_LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa"}
"""The shared library (``ctypes.util.find_library`` name) each backend loads."""

MUJOCO_GL_VALUES = frozenset(
    {"", "egl", "osmesa", "glfw", "glx", "enable", "enabled", "on", "true", "1"}
    | {"disable", "disabled", "off", "false", "0"}
)
"""Values of ``MUJOCO_GL`` that ``import mujoco`` accepts on Linux (case and spaces ignored)."""


class GLSettingError(ValueError):
    """``MUJOCO_GL`` holds a value MuJoCo does not know; the message says what to set instead."""


def check_mujoco_gl() -> None:
    """Raise :class:`GLSettingError` when ``MUJOCO_GL`` would make ``import mujoco`` fail."""
    raw = os.environ.get("MUJOCO_GL")
    if raw is not None and raw.strip().lower() not in MUJOCO_GL_VALUES:
        raise GLSettingError(
            f"MUJOCO_GL={raw!r} is not an OpenGL backend MuJoCo knows; set MUJOCO_GL=egl or MUJOCO_GL=osmesa "
            "for headless rendering, or unset it"
        )


def gl_backend() -> str:
    """The headless backend: ``MUJOCO_GL`` or ``PYOPENGL_PLATFORM`` if egl/osmesa, else osmesa if
    its library is installed, else egl."""
    for variable in ("MUJOCO_GL", "PYOPENGL_PLATFORM"):
        value = os.environ.get(variable, "").strip().lower()
        if value in GL_BACKENDS:
            return value
    return "osmesa" if ctypes.util.find_library(GL_LIBRARIES["osmesa"]) else "egl"


def missing_library_message(backend: str) -> str | None:
    """Why ``backend`` cannot work here (its shared library is not installed), or None when it is found."""
    if ctypes.util.find_library(GL_LIBRARIES[backend]):
        return None
    other = next(b for b in GL_BACKENDS if b != backend)
    return (
        f"MUJOCO_GL={backend} needs lib{GL_LIBRARIES[backend]}, which is not installed: install it "
        f"(apt-get install {GL_BACKENDS[backend]}) or use MUJOCO_GL={other} "
        f"(apt-get install {GL_BACKENDS[other]})"
    )
