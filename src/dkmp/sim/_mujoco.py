"""Import MuJoCo with a headless OpenGL backend chosen before the import.

``MUJOCO_GL`` must be set before :mod:`mujoco` is first imported; every module of
:mod:`dkmp.sim` imports MuJoCo through :func:`load` so that the default (EGL, with OSMesa as the
fallback) is in place. A value the user set is respected.
"""

from __future__ import annotations

import importlib.util
import os
from types import ModuleType

#: Headless backends in order of preference: EGL (GPU or Mesa's EGL), then software OSMesa.
GL_BACKENDS: tuple[str, ...] = ("egl", "osmesa")


def load() -> ModuleType:
    """Set ``MUJOCO_GL`` (unless set) and return the imported :mod:`mujoco` module.

    Raises
    ------
    ImportError
        MuJoCo is not installed (``pip install dkmp[sim]``).
    """
    if "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = _first_available_backend()
    import mujoco

    return mujoco


def _first_available_backend() -> str:
    spec = importlib.util.find_spec("OpenGL")
    if spec is None:
        return GL_BACKENDS[0]
    for backend in GL_BACKENDS:
        if _backend_library_present(backend):
            return backend
    return GL_BACKENDS[0]


def _backend_library_present(backend: str) -> bool:
    import ctypes.util

    name = {"egl": "EGL", "osmesa": "OSMesa"}[backend]
    return ctypes.util.find_library(name) is not None
