"""Triangle meshes: loading through trimesh and a fast NumPy z-buffer rasterizer.

The rasterizer resolves visibility once per mesh and camera (it is not part of the
differentiable path).  It works in two stages:

1. **Coverage** (screen space).  Vertices are projected with :meth:`Camera.project`
   to continuous pixel coordinates ``(x, y)`` and view depth ``z`` (each vertex once,
   so triangles sharing an edge see bit-identical coordinates).  Every triangle is
   scan-converted: for each row of sample centres ``py = row + 0.5`` it meets, the
   crossings ``x(py) = xa + (py - ya)(xb - xa)/(yb - ya)`` of its edges bound a
   closed span ``[xl, xr]``, and the sample centres ``px = col + 0.5`` inside it are
   covered (vectorised over all triangles and rows at once, in chunks).  Edges are
   evaluated in a canonical endpoint order, so a centre on a shared edge is covered
   by both neighbours and shared edges leave no cracks; spans are widened by
   ``1e-9`` pixel against rounding.  The test is winding-independent: no back-face
   culling.  Depth is interpolated exactly: ``1/z`` is affine in screen space for a
   perspective camera, ``z`` for an orthographic one, and a z-buffer keeps the
   nearest triangle per sample.  Triangles that cross the near plane are clipped
   there (a perspective camera sees nothing behind it; an orthographic camera's
   rays start on its eye plane), triangles wholly behind it are dropped, and
   triangles with no screen area (edge-on) are skipped.

2. **Exact hit** (world space).  For each sample's winning triangle the sample's own
   ray (:meth:`Camera.rays`) is intersected with it (Möller–Trumbore):
   ``o + t d = (1 - b1 - b2) v0 + b1 v1 + b2 v2``, giving the point ``o + t d`` and the
   barycentrics ``(b0, b1, b2)``; the normal is the barycentric blend of the vertex
   normals, renormalised, or ``normal_fn(face_ids, bary)`` (e.g. the teapot's exact
   Bézier normals).  Normals keep the mesh's outward orientation; they are never
   flipped towards the viewer.

Supersampling with ``k x k`` samples per pixel rasterizes a ``k``-times larger grid:
sample ``(a, b)`` of pixel ``(row, col)`` sits at ``(col + (a + .5)/k, row + (b + .5)/k)``,
which is the centre of super-pixel ``(row k + b, col k + a)``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..errors import InputError
from .vectors import normalize_rows, row_cross, row_dot

NormalFn = Callable[[np.ndarray, np.ndarray], np.ndarray]

_COVER_TOL = 1e-9  # spans are widened by this many pixels (closed, crack-free coverage)
_CHUNK = 1 << 21  # candidate (sample, triangle) pairs processed at once
DEFAULT_CREASE_DEG = 30.0  # vertex normals of files without normals: sharp edges beyond this


@dataclass(frozen=True, eq=False)
class TriangleMesh:
    """An indexed triangle mesh with unit vertex normals.

    Attributes:
        vertices: ``(V, 3)`` float64 positions.
        faces: ``(F, 3)`` int64 vertex indices, counter-clockwise seen from outside
            where the mesh has an outside.
        normals: ``(V, 3)`` unit outward vertex normals.
        patch_id: optional ``(V,)`` int: the parametric patch each vertex was sampled
            from (all three vertices of a face share it).
        uv: optional ``(V, 2)`` parameters of each vertex on its patch.
        normal_matrix: optional ``(3, 3)``: maps a normal of the parametric source
            surface (patch space) to this mesh's space (the inverse transpose of the
            accumulated linear placement); identity when omitted.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    patch_id: np.ndarray | None = None
    uv: np.ndarray | None = None
    normal_matrix: np.ndarray | None = None

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        f = np.ascontiguousarray(self.faces, dtype=np.int64)
        n = np.ascontiguousarray(self.normals, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"TriangleMesh.vertices: expected shape (V, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"TriangleMesh.faces: expected shape (F, 3), got {f.shape}")
        if n.shape != v.shape:
            raise ValueError(f"TriangleMesh.normals: expected shape {v.shape}, got {n.shape}")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError("TriangleMesh.faces: vertex index out of range")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "normals", n)
        if self.patch_id is not None:
            object.__setattr__(self, "patch_id", np.asarray(self.patch_id, dtype=np.int64))
        if self.uv is not None:
            object.__setattr__(self, "uv", np.asarray(self.uv, dtype=np.float64))
        if self.normal_matrix is not None:
            object.__setattr__(self, "normal_matrix", np.asarray(self.normal_matrix, float))

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def face_normals(self) -> np.ndarray:
        """``(F, 3)`` unit geometric normals ``(v1 - v0) x (v2 - v0)`` (zero if degenerate)."""
        tri = self.vertices[self.faces]
        n = row_cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)

    def transformed(self, transform: np.ndarray) -> TriangleMesh:
        """The mesh under the affine 4x4 ``transform`` (row-major, column vectors).

        Points map as ``p' = M p + t``, normals by the inverse transpose
        ``n' ∝ M^-T n`` (which keeps them outward); a mirroring ``M`` (``det < 0``)
        also reverses the face winding so that it stays counter-clockwise outside.
        """
        m = _check_transform(transform)
        lin, shift = m[:3, :3], m[:3, 3]
        inv_t = np.linalg.inv(lin).T
        normals = normalize_rows(self.normals @ inv_t.T)
        faces = reverse_winding(self.faces) if np.linalg.det(lin) < 0 else self.faces
        nm = inv_t if self.normal_matrix is None else inv_t @ self.normal_matrix
        return TriangleMesh(
            vertices=self.vertices @ lin.T + shift,
            faces=faces,
            normals=normals,
            patch_id=self.patch_id,
            uv=self.uv,
            normal_matrix=nm,
        )


def reverse_winding(faces: np.ndarray) -> np.ndarray:
    """Faces with the opposite winding and the same **last** vertex (``(v1, v0, v2)``):
    the last vertex is OpenGL's provoking vertex, which flat shading keeps."""
    return faces[:, [1, 0, 2]]


def _check_transform(transform) -> np.ndarray:
    m = np.asarray(transform, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise InputError("geometry.transform: expected a finite 4x4 matrix")
    if abs(np.linalg.det(m[:3, :3])) < 1e-300:
        raise InputError("geometry.transform: the 3x3 part is singular")
    return m


# --------------------------------------------------------------------------- loading


def load_mesh(path: str | os.PathLike, transform: np.ndarray | None = None,
              crease_deg: float = DEFAULT_CREASE_DEG) -> TriangleMesh:
    """Load a triangle mesh with trimesh (OBJ, PLY, GLB/GLTF, STL, ...).

    Scenes are flattened: every geometry node is placed by its node transform
    (normals by the inverse transpose) and the parts are concatenated.  A part
    whose file carries vertex normals keeps them (and its vertices as the file
    splits them); any other part has coincident vertices merged and gets smooth
    normals, trimesh's angle-weighted average of the face normals, after a closed
    part wound inside-out (negative signed volume) has been inverted so that its
    normals point outward.  ``transform`` (4x4) is then applied
    (:meth:`TriangleMesh.transformed`).

    Raises:
        InputError: ``geometry.path: cannot read mesh '<path>': <reason>``.
    """
    import trimesh

    name = os.fspath(path)

    def fail(reason: str) -> InputError:
        return InputError(f"geometry.path: cannot read mesh '{name}': {reason}")

    if not os.path.isfile(name):
        raise fail("no such file" if not os.path.exists(name) else "not a regular file")
    try:
        loaded = trimesh.load(name, process=False)
    except Exception as exc:  # trimesh raises many kinds of errors
        raise fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
    if isinstance(loaded, trimesh.Scene):
        placed = []
        for node in loaded.graph.nodes_geometry:
            matrix, geometry_name = loaded.graph[node]
            geometry = loaded.geometry.get(geometry_name)
            if isinstance(geometry, trimesh.Trimesh):
                placed.append((geometry, np.asarray(matrix, float)))
    elif isinstance(loaded, trimesh.Trimesh):
        placed = [(loaded, np.eye(4))]
    else:
        placed = []
    parts = [_mesh_part(trimesh, geometry, matrix, crease_deg) for geometry, matrix in placed]
    parts = [part for part in parts if len(part[1])]
    if not parts:
        raise fail("the file holds no triangles")
    offsets = np.cumsum([0] + [len(v) for v, _, _ in parts[:-1]])
    vertices = np.concatenate([v for v, _, _ in parts])
    if not np.all(np.isfinite(vertices)):
        raise fail("non-finite vertex coordinates")
    mesh = TriangleMesh(
        vertices=vertices,
        faces=np.concatenate([f + o for (_, f, _), o in zip(parts, offsets, strict=True)]),
        normals=np.concatenate([n for _, _, n in parts]),
    )
    return mesh if transform is None else mesh.transformed(transform)


def _mesh_part(trimesh, geometry, matrix: np.ndarray, crease_deg: float = DEFAULT_CREASE_DEG
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One placed scene part as ``(vertices, faces, unit normals)`` (see :func:`load_mesh`)."""
    vertices = np.asarray(geometry.vertices, float) @ matrix[:3, :3].T + matrix[:3, 3]
    faces = np.asarray(geometry.faces, np.int64).reshape(-1, 3)
    cache = getattr(getattr(geometry, "_cache", None), "cache", {})  # normals read from file
    normals = cache.get("vertex_normals") if isinstance(cache, dict) else None
    if np.linalg.det(matrix[:3, :3]) < 0:
        faces = reverse_winding(faces)
    if normals is not None and np.shape(normals) == vertices.shape:
        normals = np.asarray(normals, float) @ np.linalg.inv(matrix[:3, :3])
        bad = ~np.all(np.isfinite(normals), axis=1) | (np.linalg.norm(normals, axis=1) < 1e-12)
        if np.any(bad):  # unusable file normals: computed ones there
            computed = trimesh.Trimesh(vertices, faces, process=False).vertex_normals
            normals[bad] = np.asarray(computed)[bad]
        return vertices, faces, normalize_rows(normals)
    return crease_normals(vertices, faces, crease_deg, trimesh)


def crease_normals(vertices: np.ndarray, faces: np.ndarray, crease_deg: float = DEFAULT_CREASE_DEG,
                   trimesh=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Vertex normals for a mesh without any: smooth across soft edges, split at creases.

    Coincident vertices are merged first (positions equal to 1e-9 of the mesh's size);
    a closed part wound inside-out (negative signed volume) is turned outward.  The
    normal of face *f* at its corner on vertex *v* is

    .. math::  n_{f,v} = \mathrm{normalize}\Bigl(\sum_{g \ni v,\;
        \hat n_g\cdot\hat n_f \ge \cos\theta_c} \phi_{g,v}\, \hat n_g\Bigr)

    (angle-weighted face normals :math:`\hat n_g` of the faces around *v* within the
    crease angle :math:`\theta_c` of *f*'s own, :math:`\phi_{g,v}` the corner angle).  A
    vertex is split into one copy per distinct corner normal, so a cube (90° edges)
    keeps flat faces and sharp edges while a finely tessellated sphere is smooth.
    ``crease_deg`` >= 180 smooths everything.  Face order and each face's corner order are
    kept (a winding flip keeps the last, provoking, vertex: :func:`reverse_winding`).

    Returns ``(vertices, faces, unit normals)``.
    """
    vertices = np.asarray(vertices, float)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    scale = max(float(np.ptp(vertices, axis=0).max()) if len(vertices) else 1.0, 1e-300)
    key = np.round(vertices / (1e-9 * scale)).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    vertices, faces = vertices[first], inverse[faces]
    if trimesh is not None and len(faces):
        probe = trimesh.Trimesh(vertices, faces, process=False)
        if probe.is_watertight and probe.is_winding_consistent and probe.volume < 0:
            faces = reverse_winding(faces)
    tri = vertices[faces]
    fn = normalize_rows(row_cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), np.zeros(3))
    angle = np.empty(faces.shape)
    for i in range(3):  # corner angle at vertex i
        a = normalize_rows(tri[:, (i + 1) % 3] - tri[:, i], np.zeros(3))
        b = normalize_rows(tri[:, (i + 2) % 3] - tri[:, i], np.zeros(3))
        angle[:, i] = np.arccos(np.clip(row_dot(a, b), -1.0, 1.0))
    corner_v = faces.reshape(-1)
    corner_f = np.repeat(np.arange(len(faces)), 3)
    corner_w = angle.reshape(-1)
    order = np.argsort(corner_v, kind="stable")
    degree = np.bincount(corner_v, minlength=len(vertices))
    start = np.cumsum(degree) - degree
    # every (corner, corner of another face on the same vertex) pair
    owner, offset = _ranges(degree[corner_v])
    partner = order[start[corner_v[owner]] + offset]
    cos_c = -1.0 - 1e-12 if crease_deg >= 180.0 else np.cos(np.radians(crease_deg))
    same = row_dot(fn[corner_f[owner]], fn[corner_f[partner]]) >= cos_c - 1e-12
    contrib = fn[corner_f[partner]] * (corner_w[partner] * same)[:, None]
    blend = np.zeros((len(corner_v), 3))
    np.add.at(blend, owner, contrib)
    normals = normalize_rows(blend, None)
    # one vertex per distinct (position, normal)
    nkey = np.concatenate([corner_v[:, None], np.round(normals * 1e9).astype(np.int64)], axis=1)
    _, first_c, new_index = np.unique(nkey, axis=0, return_index=True, return_inverse=True)
    return vertices[corner_v[first_c]], new_index.reshape(-1, 3), normals[first_c]


# ----------------------------------------------------------------------- rasterizing


def _clip_near(tri: np.ndarray, depth: np.ndarray, near: float) -> tuple[np.ndarray, np.ndarray]:
    """Clip triangles ``(T, 3, 3)`` that straddle the plane ``depth = near``.

    ``depth`` ``(T, 3)`` are the vertex depths; every triangle must have one or two
    vertices in front (``depth >= near``).  Returns the clipped triangles and, for
    each, the index of its source row: one vertex in front leaves one triangle, two
    leave a quad split in two; the cut points are
    ``a + (near - z_a) / (z_b - z_a) (b - a)``.
    """
    front = depth >= near
    nfront = front.sum(axis=1)
    out_tri, out_src = [], []
    for count in (1, 2):
        idx = np.flatnonzero(nfront == count)
        if idx.size == 0:
            continue
        # Rotate vertex order so that the odd one out (front if count == 1, behind if
        # count == 2) comes first; rotation keeps the winding.
        odd = front[idx] if count == 1 else ~front[idx]
        first = np.argmax(odd, axis=1)
        order = (first[:, None] + np.arange(3)) % 3
        t = np.take_along_axis(tri[idx], order[:, :, None], axis=1)
        z = np.take_along_axis(depth[idx], order, axis=1)
        a, b, c = t[:, 0], t[:, 1], t[:, 2]
        pab = a + ((near - z[:, 0]) / (z[:, 1] - z[:, 0]))[:, None] * (b - a)
        pac = a + ((near - z[:, 0]) / (z[:, 2] - z[:, 0]))[:, None] * (c - a)
        if count == 1:
            out_tri.append(np.stack([a, pab, pac], axis=1))
            out_src.append(idx)
        else:
            out_tri.append(np.stack([pab, b, c], axis=1))
            out_tri.append(np.stack([pab, c, pac], axis=1))
            out_src.extend([idx, idx])
    if not out_tri:
        return np.zeros((0, 3, 3)), np.zeros(0, np.int64)
    return np.concatenate(out_tri), np.concatenate(out_src)


def _ranges(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(owner, offset)`` enumerating ``range(counts[i])`` for every ``i``."""
    owner = np.repeat(np.arange(len(counts)), counts)
    offset = np.arange(owner.size) - np.repeat(np.cumsum(counts) - counts, counts)
    return owner, offset


def _triangle_setup(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, perspective: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Drop degenerate triangles; return ``(keep, key0, key_x, key_y)``.

    The depth key ``k = -1/z`` (perspective, where ``1/z`` is affine in screen
    space) or ``k = z`` (orthographic) is affine over a triangle's screen image:
    ``k(px, py) = key0 + key_x (px - x0) + key_y (py - y0)``; smaller is nearer.
    With ``A = (x1 - x0)(y2 - y0) - (x2 - x0)(y1 - y0)`` (twice the signed area),
    ``key_x = ((k1 - k0)(y2 - y0) - (k2 - k0)(y1 - y0)) / A`` and
    ``key_y = ((k2 - k0)(x1 - x0) - (k1 - k0)(x2 - x0)) / A``.
    """
    ex1, ey1 = x[:, 1] - x[:, 0], y[:, 1] - y[:, 0]
    ex2, ey2 = x[:, 2] - x[:, 0], y[:, 2] - y[:, 0]
    area = ex1 * ey2 - ex2 * ey1
    with np.errstate(all="ignore"):
        k = -1.0 / z if perspective else z
        finite = np.isfinite(area) & np.all(np.isfinite(k), axis=1)
    keep = np.flatnonzero(finite & (np.abs(area) > 1e-12))
    ex1, ey1, ex2, ey2, area, k = ex1[keep], ey1[keep], ex2[keep], ey2[keep], area[keep], k[keep]
    dk1, dk2 = k[:, 1] - k[:, 0], k[:, 2] - k[:, 0]
    key_x = (dk1 * ey2 - dk2 * ey1) / area
    key_y = (dk2 * ex1 - dk1 * ex2) / area
    return keep, k[:, 0], key_x, key_y


def _spans(
    x: np.ndarray, y: np.ndarray, height: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scanline spans of triangles: for each triangle and each pixel-centre row
    ``py = row + 0.5`` it meets, the covered interval ``[xl, xr]``.

    Each edge is put in a canonical order (lower endpoint first, ties by x) so
    that two triangles sharing an edge compute bit-identical crossings
    ``x(py) = xa + (py - ya)(xb - xa)/(yb - ya)``; spans are closed intervals, so a
    sample centre on a shared edge is covered by both triangles (no cracks).
    Returns ``(tri, row, xl, xr)`` per span.
    """
    ymin, ymax = y.min(axis=1), y.max(axis=1)
    r0 = np.ceil(np.clip(ymin, -1.0, height + 1.0) - 0.5)
    r1 = np.floor(np.clip(ymax, -1.0, height + 1.0) - 0.5)
    r0 = np.maximum(r0, 0).astype(np.int64)
    r1 = np.minimum(r1, height - 1).astype(np.int64)
    tri, off = _ranges(np.maximum(r1 - r0 + 1, 0))
    row = r0[tri] + off
    py = row + 0.5
    xl = np.full(py.shape, np.inf)
    xr = np.full(py.shape, -np.inf)
    for a, b in ((0, 1), (1, 2), (2, 0)):
        xa, ya, xb, yb = x[:, a], y[:, a], x[:, b], y[:, b]
        swap = (ya > yb) | ((ya == yb) & (xa > xb))
        xlo, xhi = np.where(swap, xb, xa), np.where(swap, xa, xb)
        ylo, yhi = np.where(swap, yb, ya), np.where(swap, ya, yb)
        flat = yhi <= ylo
        with np.errstate(all="ignore"):
            slope = np.where(flat, 0.0, (xhi - xlo) / np.where(flat, 1.0, yhi - ylo))
        e_ylo, e_yhi = ylo[tri], yhi[tri]
        e_xlo, e_xhi = xlo[tri], xhi[tri]
        cross = (py >= e_ylo) & (py <= e_yhi)
        xe = np.clip(
            e_xlo + (py - e_ylo) * slope[tri], np.minimum(e_xlo, e_xhi), np.maximum(e_xlo, e_xhi)
        )
        fl = flat[tri]
        lo_e = np.where(fl, np.minimum(e_xlo, e_xhi), xe)
        hi_e = np.where(fl, np.maximum(e_xlo, e_xhi), xe)
        xl = np.where(cross, np.minimum(xl, lo_e), xl)
        xr = np.where(cross, np.maximum(xr, hi_e), xr)
    return tri, row, xl, xr


def _zbuffer(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, perspective: bool, width: int, height: int
) -> np.ndarray:
    """Index of the nearest covering triangle for every pixel centre (-1: none).

    ``x, y, z`` are ``(T, 3)`` screen coordinates and depths of the triangles.
    Sample centres ``(col + 0.5, row + 0.5)`` inside a triangle's closed scanline
    span (widened by ``1e-9`` pixel) are covered; the z-buffer keeps the smallest
    depth key.  Returns ``(height * width,)`` int64 in row-major pixel order.
    """
    npix = width * height
    zbuf = np.full(npix, np.inf)
    winner = np.full(npix, -1, dtype=np.int64)
    keep, key0, key_x, key_y = _triangle_setup(x, y, z, perspective)
    if keep.size == 0:
        return winner
    x, y = x[keep], y[keep]
    tri, row, xl, xr = _spans(x, y, height)
    c0 = np.ceil(np.clip(xl, -1.0, width + 1.0) - 0.5 - _COVER_TOL).astype(np.int64)
    c1 = np.floor(np.clip(xr, -1.0, width + 1.0) - 0.5 + _COVER_TOL).astype(np.int64)
    c0, c1 = np.maximum(c0, 0), np.minimum(c1, width - 1)
    ncols = np.maximum(c1 - c0 + 1, 0)
    live = np.flatnonzero(ncols)
    tri, row, c0, ncols = tri[live], row[live], c0[live], ncols[live]
    # depth key at the span's first sample and its step per column
    kx = key_x[tri]
    base = key0[tri] + kx * (c0 + 0.5 - x[tri, 0]) + key_y[tri] * (row + 0.5 - y[tri, 0])
    start = row * width + c0
    ends = np.cumsum(ncols)
    if ends.size == 0:
        return winner
    cuts = np.searchsorted(ends, np.arange(_CHUNK, ends[-1], _CHUNK), side="left") + 1
    bounds = np.unique(np.concatenate([[0], cuts, [len(ncols)]]))
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        span, dc = _ranges(ncols[lo:hi])
        span += lo
        pix = start[span] + dc
        key = base[span] + kx[span] * dc
        np.minimum.at(zbuf, pix, key)
        best = np.flatnonzero(key <= zbuf[pix])
        winner[pix[best]] = keep[tri[span[best]]]
    return winner


def _ray_triangle(
    origins: np.ndarray, directions: np.ndarray, tri: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Möller–Trumbore: ray ``o + t d`` against triangle ``(v0, v1, v2)`` row by row.

    Solves ``o + t d = v0 + b1 (v1 - v0) + b2 (v2 - v0)`` by Cramer's rule with
    ``p = d x e2``, ``det = e1 . p``, ``q = (o - v0) x e1``:
    ``b1 = (o - v0) . p / det``, ``b2 = d . q / det``, ``t = e2 . q / det``.
    Returns ``(t, bary (n, 3), ok)``; ``ok`` is false where the ray is parallel to
    the plane (``det`` ~ 0).
    """
    v0 = tri[:, 0]
    e1 = tri[:, 1] - v0
    e2 = tri[:, 2] - v0
    p = row_cross(directions, e2)
    det = row_dot(e1, p)
    scale = np.sqrt(row_dot(e1, e1) * row_dot(e2, e2))
    ok = np.abs(det) > 1e-14 * scale
    inv = 1.0 / np.where(ok, det, 1.0)
    tv = origins - v0
    q = row_cross(tv, e1)
    b1 = row_dot(tv, p) * inv
    b2 = row_dot(directions, q) * inv
    t = row_dot(e2, q) * inv
    bary = np.stack([1.0 - b1 - b2, b1, b2], axis=1)
    return t, bary, ok


def interpolate_normals(mesh: TriangleMesh, face_ids: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Smooth shading normals ``normalize(sum_i b_i n_i)`` at barycentrics ``bary``.

    Where the blend vanishes (opposing vertex normals) the geometric face normal,
    turned to agree with the vertex normals, is used; the result is always unit.
    """
    corner = mesh.faces[face_ids]
    n0, n1, n2 = (mesh.normals[corner[:, i]] for i in range(3))
    blend = bary[:, 0:1] * n0 + bary[:, 1:2] * n1 + bary[:, 2:3] * n2
    bad = row_dot(blend, blend) < 1e-16
    if np.any(bad):
        tri = mesh.vertices[corner[bad]]
        fn = row_cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        sign = np.sign(row_dot(fn, n0[bad] + n1[bad] + n2[bad]))
        fn = fn * np.where(sign == 0, 1.0, sign)[:, None]
        blend[bad] = np.where(row_dot(fn, fn)[:, None] > 0, fn, n0[bad])
    return normalize_rows(blend)


class MeshHits(NamedTuple):
    """The visible samples of a mesh: ``pixel_index`` (n,), world ``points`` and unit
    ``normals`` (n, 3), and the hit ``face`` (n,) with the sample's ``bary``-centrics
    (n, 3) on it (those of the world-space hit point, i.e. perspective-correct)."""

    pixel_index: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    face: np.ndarray
    bary: np.ndarray


def rasterize_mesh(
    mesh: TriangleMesh,
    camera,
    width: int,
    height: int,
    samples_per_pixel: int = 1,
    normal_fn: NormalFn | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(pixel_index, points, normals)`` of :func:`rasterize_mesh_hits`."""
    hits = rasterize_mesh_hits(mesh, camera, width, height, samples_per_pixel, normal_fn)
    return hits.pixel_index, hits.points, hits.normals


def rasterize_mesh_hits(
    mesh: TriangleMesh,
    camera,
    width: int,
    height: int,
    samples_per_pixel: int = 1,
    normal_fn: NormalFn | None = None,
) -> MeshHits:
    """The G-buffer samples of a triangle mesh seen by ``camera``.

    For every ray of ``camera.rays(width, height, samples_per_pixel)`` the nearest
    triangle hit (any winding) is found by z-buffer rasterization at the sample
    positions and then intersected exactly with that ray.

    Args:
        mesh: the triangles, in world space.
        camera: a :class:`phongfit.camera.Camera` (perspective or orthographic).
        width, height: image size in pixels.
        samples_per_pixel: ``k**2`` samples on a regular ``k x k`` grid per pixel.
        normal_fn: optional ``normal_fn(face_ids (n,), bary (n, 3)) -> (n, 3)`` unit
            normals at the hits; default :func:`interpolate_normals`.

    Returns:
        :class:`MeshHits` for the samples that hit, in ray order: ``(n,)`` flat pixel
        index ``row * width + col``, ``(n, 3)`` world points on the rays, ``(n, 3)``
        unit outward normals, the face hit and the barycentrics there.
    """
    k = int(round(np.sqrt(samples_per_pixel)))
    if k < 1 or k * k != samples_per_pixel:
        raise ValueError("image.samples_per_pixel: must be a perfect square (1, 4, 9, ...)")
    origins, directions, pixel_index = camera.rays(width, height, samples_per_pixel)
    empty = MeshHits(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)),
                     np.zeros(0, np.int64), np.zeros((0, 3)))
    if mesh.num_faces == 0:
        return empty

    perspective = camera.projection != "orthographic"
    # Project each vertex once, so that triangles sharing an edge see identical
    # screen coordinates.
    xv, yv, zv = camera.project(mesh.vertices, width, height)
    depth = zv[mesh.faces]
    scale = max(float(np.abs(zv).max()), 1e-300)
    near = max(1e-6 * scale, 1e-12) if perspective else 1e-9 * max(scale, 1.0)
    nfront = (depth >= near).sum(axis=1)
    whole = np.flatnonzero(nfront == 3)
    x, y, z = xv[mesh.faces[whole]], yv[mesh.faces[whole]], zv[mesh.faces[whole]]
    src = whole
    part = np.flatnonzero((nfront > 0) & (nfront < 3))
    if part.size:
        ctri, csrc = _clip_near(mesh.vertices[mesh.faces[part]], depth[part], near)
        cx, cy, cz = (a.reshape(-1, 3) for a in camera.project(ctri.reshape(-1, 3), width, height))
        x, y, z = np.concatenate([x, cx]), np.concatenate([y, cy]), np.concatenate([z, cz])
        src = np.concatenate([whole, part[csrc]])
    if src.size == 0:
        return empty
    winner = _zbuffer(x * k, y * k, z, perspective, width * k, height * k)

    # super-pixel (R, C) = (row k + b, col k + a)  ->  ray (row W + col) k^2 + b k + a
    hit_sp = np.flatnonzero(winner >= 0)
    if k == 1:
        ray = hit_sp
    else:
        R, C = np.divmod(hit_sp, width * k)
        row, b = np.divmod(R, k)
        col, a = np.divmod(C, k)
        ray = (row * width + col) * (k * k) + b * k + a
        order = np.argsort(ray)
        ray, hit_sp = ray[order], hit_sp[order]
    face = src[winner[hit_sp]]

    o, d = origins[ray], directions[ray]
    t, bary, ok = _ray_triangle(o, d, mesh.vertices[mesh.faces[face]])
    ok &= np.isfinite(t) & (t > 0)
    if not np.all(ok):
        ray, face, o, d, t, bary = (arr[ok] for arr in (ray, face, o, d, t, bary))
    points = o + t[:, None] * d
    # the coverage test is inclusive by 1e-9: project barycentrics onto the triangle
    bary = np.clip(bary, 0.0, None)
    bary /= bary.sum(axis=1, keepdims=True)
    if normal_fn is None:
        normals = interpolate_normals(mesh, face, bary)
    else:
        normals = normalize_rows(np.asarray(normal_fn(face, bary), float))
    return MeshHits(pixel_index[ray], points, normals, face, bary)
