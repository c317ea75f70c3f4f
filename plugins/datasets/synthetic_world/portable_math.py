"""Elementwise transcendental functions through Python's libm, for bitwise-reproducible worlds.

numpy dispatches sin/cos/exp/arctan2 to CPU-specific SIMD kernels (AVX-512 vs AVX2 vs scalar)
whose last bits can differ, which would make "same seed, same bytes" depend on the machine.
The world calls these only on small arrays (roads, poses, per-primitive yaws), so a Python loop
over ``math`` costs little; per-pixel code uses only +, -, *, / and sqrt (exact in IEEE 754).
"""

from __future__ import annotations

import math

import numpy as np


def cos_sin(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cos, sin) float64 arrays of ``angles`` (radians, any shape)."""
    flat = np.asarray(angles, dtype=np.float64).ravel().tolist()
    shape = np.shape(angles)
    return (np.array([math.cos(a) for a in flat]).reshape(shape),
            np.array([math.sin(a) for a in flat]).reshape(shape))


def arctan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Elementwise atan2 (float64, shape of the inputs)."""
    y, x = np.broadcast_arrays(np.asarray(y, dtype=np.float64), np.asarray(x, dtype=np.float64))
    return np.array([math.atan2(a, b) for a, b in zip(y.ravel().tolist(), x.ravel().tolist(), strict=True)]
                    ).reshape(y.shape)


def exp(values: np.ndarray) -> np.ndarray:
    """Elementwise exp (float64)."""
    values = np.asarray(values, dtype=np.float64)
    return np.array([math.exp(v) for v in values.ravel().tolist()]).reshape(values.shape)


def norm2(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """sqrt(x^2 + y^2) with exactly rounded operations (numpy's hypot goes through libm variants)."""
    return np.sqrt(x * x + y * y)


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` for small matrices (``[..., n, k] @ [..., k, m]``) summed in a fixed order, not by BLAS."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    total = a[..., :, 0:1] * b[..., 0:1, :]
    for k in range(1, a.shape[-1]):
        total = total + a[..., :, k:k + 1] * b[..., k:k + 1, :]
    return total


def fsum(values: np.ndarray) -> float:
    """Exactly rounded sum (math.fsum), independent of numpy's reduction order."""
    return math.fsum(np.asarray(values, dtype=np.float64).ravel().tolist())
