"""MuJoCo's offscreen rendering backend, chosen before mujoco is imported.

mujoco reads MUJOCO_GL once, when it is first imported, so the choice is made here first: the
user's MUJOCO_GL if set; else "egl" when libEGL can be loaded; else "osmesa"
(DEPENDENCY_NOTES.md: Debian's libegl1/libegl-mesa0, or libosmesa6). If mujoco was imported
before this module with MUJOCO_GL unset (it then picks GLFW, which needs a display), its
offscreen context class is switched to the chosen backend.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys


def _loads(library: str) -> bool:
    path = ctypes.util.find_library(library)
    if path is None:
        return False
    try:
        ctypes.CDLL(path)
    except OSError:
        return False
    return True


def configure_gl() -> str:
    """Set MUJOCO_GL if unset; return the backend in use."""
    chosen_here = not os.environ.get("MUJOCO_GL")
    if chosen_here:
        os.environ["MUJOCO_GL"] = "egl" if _loads("EGL") else "osmesa"
    backend = os.environ["MUJOCO_GL"].lower()
    if chosen_here and "mujoco" in sys.modules:
        _switch_loaded_mujoco(backend)
    return backend


def _switch_loaded_mujoco(backend: str) -> None:
    import importlib

    gl_context = sys.modules.get("mujoco.rendering.classic.gl_context")
    if gl_context is None:
        return
    module = importlib.import_module(f"mujoco.{backend}")
    gl_context.GLContext = module.GLContext
