"""Arithmetic whose bits do not depend on the CPU: what the simulator computes its data with.

numpy hands some operations to code it picks by CPU at run time:

* ``np.dot``, ``@`` and ``np.linalg.norm`` of a 1-D array go to BLAS, and OpenBLAS picks its
  kernels by CPU (``OPENBLAS_CORETYPE``): the SkylakeX (AVX-512) ``ddot`` fuses each multiply
  and add where the Haswell one (AVX2 machines, AMD Zen included) rounds the product first, and
  the gemm/gemv kernels of Haswell, Sandybridge, Nehalem and Prescott round differently again;
* float64 ``np.sin``, ``np.cos``, ``np.exp``, ``np.arctan2``, ``np.power`` ... of arrays go to
  SIMD loops picked by CPU: on AVX-512 machines (numpy's ``X86_V4``) numpy's own AVX-512 and
  SVML implementations, elsewhere the C library's functions.

The simulator's data (positions, forces, landmarks) come out the same, bit for bit, on every
machine only if none of that decides them, so the simulator computes with these helpers:
IEEE operations in a fixed order (Python floats, or numpy's element-wise ``*`` and ``+``) and
the C library's functions through :mod:`math`. Where numpy itself uses the C library (every
x86-64 machine without AVX-512) the functions give numpy's results bit for bit, and
:func:`norm` gives OpenBLAS's Haswell ``ddot`` result for vectors of fewer than 16 elements.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "arctan2",
    "cos",
    "dot_last",
    "exp",
    "matmul",
    "matvec",
    "norm",
    "power",
    "sin",
    "unit",
]


def norm(v: np.ndarray) -> float:
    """Euclidean norm of a vector: the squares summed in order, then ``math.sqrt``."""
    s = 0.0
    for x in np.asarray(v, dtype=float).ravel().tolist():
        s += x * x
    return math.sqrt(s)


def unit(v: np.ndarray) -> np.ndarray:
    """``v / norm(v)``."""
    v = np.asarray(v, dtype=float)
    return v / norm(v)


def dot_last(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``sum(a * b)`` over the last axis (broadcast), the terms added in order."""
    a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    out = a[..., 0] * b[..., 0]
    for k in range(1, a.shape[-1]):
        out = out + a[..., k] * b[..., k]
    return out


def matmul(points: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``points @ m`` for ``points`` (..., K) and a small ``m`` (K, J), terms added in order."""
    points = np.asarray(points, dtype=float)
    m = np.asarray(m, dtype=float)
    out = points[..., 0:1] * m[0]
    for k in range(1, m.shape[0]):
        out = out + points[..., k : k + 1] * m[k]
    return out


def matvec(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``m @ v`` for a small matrix ``m`` (J, K) and a vector ``v`` (K,)."""
    return dot_last(np.asarray(m, dtype=float), np.asarray(v, dtype=float)[None, :])


def _map(f, *arrays: np.ndarray) -> np.ndarray:
    arrays = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in arrays))
    shape = arrays[0].shape
    flat = [a.ravel().tolist() for a in arrays]
    return np.fromiter(map(f, *flat), dtype=float, count=math.prod(shape)).reshape(shape)


def _finite(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return np.where(np.isinf(x), np.nan, x)  # math raises where numpy returns NaN


def sin(x: np.ndarray) -> np.ndarray:
    """``np.sin`` through the C library (same bits on every CPU)."""
    return _map(math.sin, _finite(x))


def cos(x: np.ndarray) -> np.ndarray:
    """``np.cos`` through the C library."""
    return _map(math.cos, _finite(x))


def exp(x: np.ndarray) -> np.ndarray:
    """``np.exp`` through the C library (``inf`` above 709.78, 0 for ``-inf``, as numpy's)."""
    x = np.asarray(x, dtype=float)
    big = x > 709.0
    out = _map(math.exp, np.where(big, 0.0, x))
    if big.any():
        out[big] = np.exp(x[big])  # overflow (or within 1 of it): no data of the simulator
    return out


def arctan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``np.arctan2`` through the C library."""
    return _map(math.atan2, y, x)


def power(x: np.ndarray, p: float) -> np.ndarray:
    """``x ** p`` through the C library; NaN where ``x < 0`` (as numpy's for a non-integer p)."""
    x = np.asarray(x, dtype=float)
    out = _map(math.pow, np.where(x < 0, 0.0, x), p)
    return np.where(x < 0, np.nan, out) if (x < 0).any() else out
