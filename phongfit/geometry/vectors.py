"""Row-wise vector helpers for the NumPy geometry code (``(n, 3)`` arrays, float64).

Visibility runs once per geometry and camera, outside the differentiable path, so these
are plain NumPy; written out per component because that is several times faster than
``np.cross`` / ``np.einsum`` on long thin arrays.
"""

from __future__ import annotations

import numpy as np


def normalize_rows(v: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    """Rows of ``v`` scaled to unit length; zero rows take ``fallback`` (or +z)."""
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = norm > 1e-300
    out = np.divide(v, norm, out=np.zeros_like(v), where=ok)
    if not np.all(ok):
        fb = np.array([0.0, 0.0, 1.0]) if fallback is None else fallback
        out = np.where(ok, out, fb)
    return out


def row_cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of ``(n, 3)`` arrays (faster than ``np.cross``)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)


def row_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of ``(n, 3)`` arrays."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]
