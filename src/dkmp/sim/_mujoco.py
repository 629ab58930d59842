"""Import MuJoCo with a headless OpenGL backend chosen before the import.

``MUJOCO_GL`` must be set before :mod:`mujoco` is first imported anywhere in the process;
importing :mod:`dkmp.sim` sets the default (EGL, with OSMesa as the fallback when no EGL library
is found) and every module of :mod:`dkmp.sim` imports MuJoCo through :func:`load`. A value the
user set is respected.
"""

from __future__ import annotations

import os
from types import ModuleType

#: Headless backends in order of preference: EGL (GPU or Mesa's EGL), then software OSMesa.
GL_BACKENDS: tuple[str, ...] = ("egl", "osmesa")


def set_gl_default() -> str:
    """Set ``MUJOCO_GL`` to the first available headless backend unless it is set; return it."""
    if "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = _first_available_backend()
    return os.environ["MUJOCO_GL"]


def load() -> ModuleType:
    """Set ``MUJOCO_GL`` (unless set) and return the imported :mod:`mujoco` module.

    Raises
    ------
    ImportError
        MuJoCo is not installed (``pip install dkmp[sim]``).
    """
    set_gl_default()
    import mujoco

    return mujoco


def _first_available_backend() -> str:
    for backend in GL_BACKENDS:
        if _backend_library_present(backend):
            return backend
    return GL_BACKENDS[0]


def _backend_library_present(backend: str) -> bool:
    import ctypes.util

    name = {"egl": "EGL", "osmesa": "OSMesa"}[backend]
    return ctypes.util.find_library(name) is not None
