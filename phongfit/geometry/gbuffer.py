"""The G-buffer: what the camera sees, computed once per geometry and camera.

Shading never changes geometry, so visibility is resolved once (NumPy, float64)
and stored compactly: only the ray samples that hit the surface are kept, with
the flat index of the pixel each belongs to.  Shading then runs on ``(n, 3)``
arrays, and :meth:`GBuffer.composite` scatters the shaded samples into an image.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class VertexData:
    r"""The mesh vertices behind a G-buffer's samples, for per-vertex shading.

    Attributes:
        position, normal, view: ``(V, 3)`` of the vertices of the visible faces (V the
            vector from the vertex to the eye, or the constant backward axis).
        corners: ``(n, 3)`` index (into these V) of each sample's face's vertices, in the
            face's order (the last is OpenGL's provoking vertex).
        bary: ``(n, 3)`` the sample's barycentrics on that face: those of the world-space
            hit point, which are OpenGL's perspective-correct barycentrics.
    """

    position: np.ndarray
    normal: np.ndarray
    view: np.ndarray
    corners: np.ndarray
    bary: np.ndarray

    @property
    def num_vertices(self) -> int:
        return int(self.position.shape[0])

    def interpolation(self, mode: str) -> tuple[np.ndarray, np.ndarray]:
        r"""``(index, weight)`` of shape (n, m): sample *s* takes
        :math:`\sum_i w_{si}\, c[\mathrm{index}_{si}]` of the vertex colours *c*.

        ``"vertex"`` (``GL_SMOOTH``): m = 3, the perspective-correct barycentrics;
        ``"flat"`` (``GL_FLAT``): m = 1, weight 1 on the face's last vertex.
        """
        if mode == "vertex":
            return self.corners, self.bary
        if mode == "flat":
            return self.corners[:, 2:3], np.ones((self.corners.shape[0], 1))
        raise ValueError(f"interpolation: expected 'vertex' or 'flat', got {mode!r}")


@dataclass(frozen=True, eq=False)
class GBuffer:
    """Visible surface samples of one view.

    Attributes:
        width, height: image size in pixels.
        pixel_index: ``(n,)`` flat pixel index ``row * width + col`` of each sample.
        position: ``(n, 3)`` world-space surface points P.
        normal: ``(n, 3)`` unit outward normals N.
        view: ``(n, 3)`` unit vectors V towards the viewer (``normalize(eye - P)``
            for a local viewer, the camera's constant backward axis otherwise).
        samples_per_pixel: ray samples per pixel; each sample weighs ``1 / spp``.
        vertex_source: for meshes, a function returning the mesh vertices and each
            sample's face and barycentrics (:class:`VertexData`), for per-vertex and
            flat shading; evaluated on first use of :attr:`vertices` (per-pixel shading
            never pays for it).  None for the analytic sphere.
    """

    width: int
    height: int
    pixel_index: np.ndarray
    position: np.ndarray
    normal: np.ndarray
    view: np.ndarray
    samples_per_pixel: int = 1
    vertex_source: Callable[[], VertexData] | None = None

    def __post_init__(self) -> None:
        n = self.pixel_index.shape[0]
        for name in ("position", "normal", "view"):
            arr = getattr(self, name)
            if arr.shape != (n, 3):
                raise ValueError(f"GBuffer.{name}: expected shape ({n}, 3), got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"GBuffer.{name}: contains non-finite values")

    @property
    def vertices(self) -> VertexData | None:
        """The :class:`VertexData` of a mesh's G-buffer (computed once), else None."""
        if self.vertex_source is None:
            return None
        vd = self.__dict__.get("_vertices")
        if vd is None:
            vd = self.vertex_source()
            n = self.num_samples
            if vd.corners.shape != (n, 3) or vd.bary.shape != (n, 3):
                raise ValueError(f"GBuffer.vertices: corners and bary must be ({n}, 3)")
            object.__setattr__(self, "_vertices", vd)
        return vd

    @property
    def num_samples(self) -> int:
        return int(self.pixel_index.shape[0])

    @property
    def coverage(self) -> np.ndarray:
        """``(height, width)`` fraction of each pixel's samples that hit the surface."""
        counts = np.bincount(self.pixel_index, minlength=self.width * self.height)
        return (counts / self.samples_per_pixel).reshape(self.height, self.width)

    @property
    def mask(self) -> np.ndarray:
        """``(height, width)`` bool: pixels entirely covered by the surface (fit mask)."""
        return self.coverage >= 1.0 - 1e-9

    def composite(self, values, background=(0.0, 0.0, 0.0, 0.0)):
        """Scatter per-sample RGBA ``values`` ``(n, 4)`` into a ``(height, width, 4)`` image.

        Each pixel is the mean of its samples, uncovered samples taking
        ``background``.  Works on NumPy and JAX arrays (differentiable in ``values``).
        """
        import jax.numpy as jnp

        values = jnp.asarray(values)
        bg = jnp.asarray(background, dtype=values.dtype)
        npix = self.width * self.height
        if self.samples_per_pixel == 1:
            image = jnp.broadcast_to(bg, (npix, 4)).at[self.pixel_index].set(values)
        else:
            w = 1.0 / self.samples_per_pixel
            summed = jnp.zeros((npix, 4), values.dtype).at[self.pixel_index].add(values * w)
            uncovered = jnp.asarray(1.0 - self.coverage.reshape(-1), values.dtype)
            image = summed + uncovered[:, None] * bg
        return image.reshape(self.height, self.width, 4)

    def select(self, image: np.ndarray) -> np.ndarray:
        """Pixels of ``image`` ``(height, width, c)`` in sample order (spp = 1 only)."""
        flat = np.asarray(image).reshape(self.width * self.height, -1)
        return flat[self.pixel_index]


def view_vectors(position: np.ndarray, camera, local_viewer: bool) -> np.ndarray:
    """V for every surface point: towards the eye, or the constant backward axis."""
    if local_viewer:
        v = np.asarray(camera.eye, float) - position
        norm = np.linalg.norm(v, axis=1, keepdims=True)
        return v / np.maximum(norm, 1e-12)
    return np.broadcast_to(camera.backward, position.shape).copy()


def vertex_data(vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray, face: np.ndarray,
                bary: np.ndarray, camera, local_viewer: bool) -> VertexData:
    """:class:`VertexData` of the samples' faces ``faces[face]``, restricted to the
    vertices those faces use (re-indexed)."""
    corner = faces[face]
    used, inverse = np.unique(corner, return_inverse=True)
    position = np.asarray(vertices, float)[used]
    return VertexData(position=position, normal=np.asarray(normals, float)[used],
                      view=view_vectors(position, camera, local_viewer),
                      corners=inverse.reshape(corner.shape).astype(np.int64),
                      bary=np.asarray(bary, float))
