"""Look-at cameras and the rays through pixel centres.

A camera is ``gluLookAt(eye, target, up)`` followed by either
``gluPerspective(fov_y_deg, width / height, ...)`` or an orthographic view whose
full height is ``ortho_height`` world units.  Row 0 is the top of the image and
the ray of pixel (row, col) passes through its centre ``(col + 0.5, row + 0.5)``.

Everything here is NumPy float64: visibility is computed once, outside the
differentiable shading path.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Camera:
    """A look-at camera.  ``projection`` is ``"perspective"`` or ``"orthographic"``."""

    eye: tuple[float, float, float] = (0.0, 0.0, 5.0)
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov_y_deg: float = 30.0
    projection: str = "perspective"
    ortho_height: float = 2.5
    _basis: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        eye = np.asarray(self.eye, float)
        forward = np.asarray(self.target, float) - eye
        if np.linalg.norm(forward) == 0:
            raise ValueError("camera.target: must differ from camera.eye")
        forward = forward / np.linalg.norm(forward)
        right = np.cross(forward, np.asarray(self.up, float))
        if np.linalg.norm(right) < 1e-12:
            raise ValueError("camera.up: must not be parallel to the view direction")
        right = right / np.linalg.norm(right)
        true_up = np.cross(right, forward)
        object.__setattr__(self, "_basis", (eye, forward, right, true_up))

    @property
    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(eye, forward, right, up): orthonormal camera frame in world space."""
        return self._basis

    @property
    def backward(self) -> np.ndarray:
        """Unit vector from the target towards the eye: the non-local viewer's V."""
        return -self._basis[1]

    def half_extent(self, width: int, height: int) -> tuple[float, float]:
        """Half width and half height of the image plane at unit distance
        (perspective) or in world units (orthographic)."""
        if self.projection == "orthographic":
            half_h = 0.5 * self.ortho_height
        else:
            half_h = float(np.tan(np.radians(self.fov_y_deg) / 2.0))
        return half_h * width / height, half_h

    def rays(self, width: int, height: int, samples_per_pixel: int = 1) -> tuple[
        np.ndarray, np.ndarray, np.ndarray
    ]:
        """Rays for every pixel sample.

        Returns ``(origins, directions, pixel_index)`` with shapes ``(m, 3)``,
        ``(m, 3)`` (unit) and ``(m,)`` where ``m = width * height * spp``;
        ``pixel_index = row * width + col``.  With ``samples_per_pixel = k**2``
        the samples form a regular k×k grid inside each pixel (k must be integral).
        """
        k = int(round(np.sqrt(samples_per_pixel)))
        if k * k != samples_per_pixel or k < 1:
            raise ValueError("image.samples_per_pixel: must be a perfect square (1, 4, 9, ...)")
        offsets = (np.arange(k) + 0.5) / k
        rows, cols = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
        pixel_index = (rows * width + cols).reshape(-1)
        oy, ox = np.meshgrid(offsets, offsets, indexing="ij")
        # (pixels, samples)
        px = cols.reshape(-1, 1) + ox.reshape(1, -1)
        py = rows.reshape(-1, 1) + oy.reshape(1, -1)
        px, py = px.reshape(-1), py.reshape(-1)
        pixel_index = np.repeat(pixel_index, k * k)
        # Normalised device coordinates in [-1, 1], y up.
        ndc_x = 2.0 * px / width - 1.0
        ndc_y = 1.0 - 2.0 * py / height
        eye, forward, right, up = self._basis
        hw, hh = self.half_extent(width, height)
        offset = (ndc_x * hw)[:, None] * right + (ndc_y * hh)[:, None] * up
        if self.projection == "orthographic":
            origins = eye + offset
            directions = np.broadcast_to(forward, origins.shape).copy()
        else:
            directions = forward + offset
            directions /= np.linalg.norm(directions, axis=1, keepdims=True)
            origins = np.broadcast_to(eye, directions.shape).copy()
        return origins, directions, pixel_index

    def project(self, points: np.ndarray, width: int, height: int) -> tuple[
        np.ndarray, np.ndarray, np.ndarray
    ]:
        """Project world points to continuous pixel coordinates.

        Returns ``(x, y, depth)``: ``x`` along columns and ``y`` along rows (both in
        pixels, pixel centres at half-integers) and the depth along the view axis.
        Points with ``depth <= 0`` lie behind a perspective camera.
        """
        eye, forward, right, up = self._basis
        rel = np.asarray(points, float) - eye
        depth = rel @ forward
        sx, sy = rel @ right, rel @ up
        hw, hh = self.half_extent(width, height)
        if self.projection != "orthographic":
            safe = np.where(np.abs(depth) > 1e-12, depth, 1e-12)
            sx, sy = sx / safe, sy / safe
        x = (sx / hw + 1.0) * 0.5 * width
        y = (1.0 - sy / hh) * 0.5 * height
        return x, y, depth
