"""Choosing MuJoCo's OpenGL back-end before dm_control is imported.

Left unset, dm_control and MuJoCo pick GLFW, which warns on every import on a
headless machine. Without a display we choose EGL when its library is present
and otherwise disable rendering; an explicit ``MUJOCO_GL`` always wins.
"""

from __future__ import annotations

import ctypes.util
import os


def choose_gl_backend() -> str:
    """Set ``MUJOCO_GL`` if unset (and return the value in force)."""
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl" if ctypes.util.find_library("EGL") else "disable"
    return os.environ.get("MUJOCO_GL", "")
