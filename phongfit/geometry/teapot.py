"""The Utah teapot: Newell's 32 bicubic Bézier patches, exact normals, tessellation.

A patch is a 4x4 control net ``P[i, j]`` (row ``i``, column ``j``) and the surface

    S(u, v) = sum_i sum_j B_i(u) B_j(v) P[i, j],   B_i(t) = C(3, i) t^i (1 - t)^(3 - i),

for ``(u, v)`` in ``[0, 1]^2``; ``u`` runs along the rows of the net, ``v`` along its
columns.  The partial derivatives use ``B_i'`` and the normal is
``N = S_u x S_v / |S_u x S_v|``.

Degenerate edges: the lid's and the bottom's first row collapses to one point (the
top of the knob, (0, 0, 3.15), and the centre of the base, (0, 0, 0)), so on that
edge ``S_v = 0`` and the cross product vanishes.  Near the edge ``u = u0``,
``S_v(u, v) = (u - u0) S_uv(u0, v) + O((u - u0)^2)``, so the limit normal is
``sign(u - u0) S_u x S_uv`` (symmetrically ``sign(v - v0) S_uv x S_v`` for a
collapsed column); for the teapot it is exactly ``±z``.  Normals are finite and unit
everywhere.

Orientation: nothing is assumed about the patches' (u, v) orientation (and the
teapot is neither closed nor free of self-intersections: the lid floats above the
rim, handle and spout pierce the body, the spout is open).  :func:`patch_orientation`
decides, per patch, whether ``S_u x S_v`` points outward by ray parity: from sample
points pushed a little along ``±N`` it casts rays in several fixed directions and
counts crossings with the (unoriented) tessellated surface; an odd count means
inside.  The majority over points, directions and both offsets decides the patch's
sign.  This is right for handle and spout as well, where "outward" means away from
the tube's core.  (For the shipped ``teapot.bpt`` the vote finds ``S_u x S_v``
pointing inward on all 32 patches, i.e. with this (u, v) convention the file's
orientation is consistent.)

Placement (freeglut ``glutSolidTeapot(size)``): ``p' = Rx(270°) · (size / 2) ·
(p - (0, 0, 1.5))`` with ``Rx(270°): (x, y, z) -> (x, z, -y)``; y is up, the spout
points to +x.  Normals rotate with ``Rx(270°)``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import InputError
from .mesh import TriangleMesh
from .vectors import normalize_rows, row_cross, row_dot

#: Rx(270°): (x, y, z) -> (x, z, -y), the rotation of glutSolidTeapot.
RX270 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

#: Patch index ranges of the teapot's parts in ``teapot.bpt``.
PARTS = {
    "rim": range(0, 4),
    "body": range(4, 12),
    "handle": range(12, 16),
    "spout": range(16, 20),
    "lid": range(20, 28),
    "bottom": range(28, 32),
}


# ----------------------------------------------------------------------------- data


def load_patches(path: str | os.PathLike | None = None) -> np.ndarray:
    """Read Bézier patches in the plain ``.bpt`` format.

    The first line is the patch count; each patch is a line ``3 3`` (the degrees)
    followed by 16 lines ``x y z``, the 4x4 control net row by row.  Without
    ``path`` the teapot shipped with phongfit (``phongfit/data/teapot.bpt``) is read.

    Returns:
        ``(n, 4, 4, 3)`` float64 control nets (``n = 32`` for the teapot).

    Raises:
        InputError: the file is missing or malformed.
    """
    if path is None:
        text = resources.files("phongfit").joinpath("data/teapot.bpt").read_text()
        name = "phongfit/data/teapot.bpt"
    else:
        name = os.fspath(path)
        try:
            text = Path(name).read_text()
        except OSError as exc:
            raise InputError(f"teapot patches: cannot read '{name}': {exc.strerror}") from None
    tokens = text.split()
    try:
        count = int(tokens[0])
        nets = []
        pos = 1
        for k in range(count):
            if tokens[pos : pos + 2] != ["3", "3"]:
                raise ValueError(f"patch {k}: expected degrees '3 3'")
            values = [float(s) for s in tokens[pos + 2 : pos + 2 + 48]]
            if len(values) != 48:
                raise ValueError(f"patch {k}: expected 16 control points")
            nets.append(values)
            pos += 50
        if pos != len(tokens):
            raise ValueError("trailing data after the last patch")
    except (IndexError, ValueError) as exc:
        raise InputError(f"teapot patches: malformed file '{name}': {exc}") from None
    patches = np.asarray(nets, dtype=np.float64).reshape(count, 4, 4, 3)
    if count == 0 or not np.all(np.isfinite(patches)):
        raise InputError(f"teapot patches: malformed file '{name}': no finite patches")
    return patches


@lru_cache(maxsize=1)
def _default_patches() -> np.ndarray:
    patches = load_patches()
    patches.setflags(write=False)
    return patches


# ------------------------------------------------------------------------ evaluation


def bernstein(t: np.ndarray, derivative: int = 0) -> np.ndarray:
    """Cubic Bernstein basis ``B_i(t)`` (or its 1st/2nd derivative), shape ``t.shape + (4,)``.

    With ``s = 1 - t``: ``B = (s^3, 3 t s^2, 3 t^2 s, t^3)``,
    ``B' = 3 (-s^2, s^2 - 2 t s, 2 t s - t^2, t^2)`` and
    ``B'' = 6 (s, t - 2 s, s - 2 t, t)``.
    """
    t = np.asarray(t, dtype=np.float64)
    s = 1.0 - t
    if derivative == 0:
        return np.stack([s * s * s, 3.0 * t * s * s, 3.0 * t * t * s, t * t * t], axis=-1)
    if derivative == 1:
        ss, ts, tt = s * s, t * s, t * t
        return 3.0 * np.stack([-ss, ss - 2.0 * ts, 2.0 * ts - tt, tt], axis=-1)
    if derivative == 2:
        return 6.0 * np.stack([s, t - 2.0 * s, s - 2.0 * t, t], axis=-1)
    raise ValueError("bernstein: derivative must be 0, 1 or 2")


def _contract(
    patches: np.ndarray, bounds: list[tuple[int, int, int]], wu: np.ndarray, wv: np.ndarray
) -> np.ndarray:
    """``sum_ij wu[n, i] wv[n, j] P[p_n, i, j]`` for samples sorted by patch.

    ``bounds`` lists ``(patch, start, stop)`` of the contiguous runs of one patch.
    Per run, ``G = wv @ P^T`` (the ``j`` sum, one small matrix product over
    ``(i, xyz)``), then the ``i`` sum as four scaled additions.  Runs are cut into
    blocks of at most 4096 samples (small products stay single-threaded in BLAS).
    """
    out = np.empty((len(wu), 3))
    for p, lo, hi in bounds:
        pj = np.ascontiguousarray(patches[p].transpose(1, 0, 2).reshape(4, 12))
        for a in range(lo, hi, 4096):
            b = min(a + 4096, hi)
            g = wv[a:b] @ pj  # (m, 12): g[:, 3i:3i+3] = sum_j wv_j P_ij
            w = wu[a:b]
            out[a:b] = (
                w[:, 0:1] * g[:, 0:3]
                + w[:, 1:2] * g[:, 3:6]
                + w[:, 2:3] * g[:, 6:9]
                + w[:, 3:4] * g[:, 9:12]
            )
    return out


def _sorted_by_patch(patch_id: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """A stable order grouping samples by patch, and the runs ``(patch, start, stop)``."""
    order = np.argsort(patch_id, kind="stable")
    ids = patch_id[order]
    cuts = np.flatnonzero(ids[1:] != ids[:-1]) + 1
    starts = np.concatenate([[0], cuts])
    stops = np.concatenate([cuts, [len(ids)]])
    runs = [(int(ids[a]), int(a), int(b)) for a, b in zip(starts, stops, strict=True) if b > a]
    return order, runs


def evaluate_patches(
    patches: np.ndarray,
    patch_id: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    which: str = "p,u,v,uv",
) -> tuple[np.ndarray, ...]:
    """Points and derivatives of patches ``patch_id`` at ``(u, v)`` (all ``(n,)``).

    ``which`` selects, in order, from ``S = sum B_i(u) B_j(v) P_ij`` (``p``),
    ``S_u = sum B_i'(u) B_j(v) P_ij`` (``u``), ``S_v = sum B_i(u) B_j'(v) P_ij``
    (``v``) and ``S_uv = sum B_i'(u) B_j'(v) P_ij`` (``uv``); each is ``(n, 3)``.
    """
    patches = np.asarray(patches, dtype=np.float64)
    patch_id = np.asarray(patch_id, dtype=np.int64).reshape(-1)
    u = np.asarray(u, dtype=np.float64).reshape(-1)
    v = np.asarray(v, dtype=np.float64).reshape(-1)
    if patch_id.size and (patch_id.min() < 0 or patch_id.max() >= len(patches)):
        raise ValueError("evaluate_patches: patch index out of range")
    order, runs = _sorted_by_patch(patch_id)
    us, vs = u[order], v[order]
    basis = {"u": (bernstein(us), bernstein(us, 1)), "v": (bernstein(vs), bernstein(vs, 1))}
    pick = {"p": (0, 0), "u": (1, 0), "v": (0, 1), "uv": (1, 1)}
    results = []
    for name in which.split(","):
        du, dv = pick[name.strip()]
        sorted_out = _contract(patches, runs, basis["u"][du], basis["v"][dv])
        out = np.empty_like(sorted_out)
        out[order] = sorted_out
        results.append(out)
    return tuple(results)


def patch_normals(
    patches: np.ndarray, patch_id: np.ndarray, u: np.ndarray, v: np.ndarray
) -> np.ndarray:
    """Unit normals ``S_u x S_v / |S_u x S_v|`` in the patches' own orientation.

    Where the cross product vanishes (a collapsed edge) the limit normal is used:
    ``sign(0.5 - u) S_u x S_uv`` when ``S_v = 0`` on an edge ``u in {0, 1}``,
    ``sign(0.5 - v) S_uv x S_v`` when ``S_u = 0`` on an edge ``v in {0, 1}``; if
    that vanishes too, the normal a small step inside the patch.  Never NaN.
    """
    patch_id = np.asarray(patch_id, dtype=np.int64).reshape(-1)
    u = np.asarray(u, dtype=np.float64).reshape(-1)
    v = np.asarray(v, dtype=np.float64).reshape(-1)
    su, sv = evaluate_patches(patches, patch_id, u, v, which="u,v")
    n = row_cross(su, sv)
    scale = row_dot(su, su) + row_dot(sv, sv) + 1e-300
    bad = np.sqrt(row_dot(n, n)) <= 1e-9 * scale
    if np.any(bad):
        ub, vb, sub, svb = u[bad], v[bad], su[bad], sv[bad]
        (suv,) = evaluate_patches(patches, patch_id[bad], ub, vb, which="uv")
        lim = np.where(ub < 0.5, 1.0, -1.0)[:, None] * row_cross(sub, suv)
        lim += np.where(vb < 0.5, 1.0, -1.0)[:, None] * row_cross(suv, svb)
        still = np.sqrt(row_dot(lim, lim)) <= 1e-12 * scale[bad]
        if np.any(still):
            idx = np.flatnonzero(bad)[still]
            step = 1e-4
            ui = u[idx] + step * np.sign(0.5 - u[idx])
            vi = v[idx] + step * np.sign(0.5 - v[idx])
            a, b = evaluate_patches(patches, patch_id[idx], ui, vi, which="u,v")
            lim[still] = row_cross(a, b)
        n[bad] = lim
    return normalize_rows(n)


# ----------------------------------------------------------------------- orientation


def _grid(tessellation: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid parameters ``(u, v)`` (flattened, u-major) and the quad corner indices."""
    t = tessellation
    g = np.linspace(0.0, 1.0, t + 1)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    i, j = np.meshgrid(np.arange(t), np.arange(t), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a = i * (t + 1) + j  # (i, j)
    quads = np.stack([a, a + (t + 1), a + (t + 1) + 1, a + 1], axis=1)  # (i,j) (i+1,j) ...
    return uu.ravel(), vv.ravel(), quads


def _patch_triangles(
    patches: np.ndarray, tessellation: int, signs: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Tessellate every patch on a uniform grid (patch space, no placement).

    Returns ``(points (V,3), patch_id (V,), uv (V,2), faces (F,3), face_patch (F,))``.
    Quads ``(i,j) (i+1,j) (i+1,j+1) (i,j+1)`` are split along their first diagonal;
    that order has geometric normal along ``S_u x S_v`` and is reversed where
    ``signs`` is -1, making faces counter-clockwise from outside.  Triangles with
    coincident vertices (on a collapsed edge) are dropped.
    """
    n = len(patches)
    u, v, quads = _grid(tessellation)
    per = len(u)
    pid = np.repeat(np.arange(n), per)
    uu, vv = np.tile(u, n), np.tile(v, n)
    (pts,) = evaluate_patches(patches, pid, uu, vv, which="p")
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    faces = (tris[None, :, :] + (per * np.arange(n))[:, None, None]).reshape(-1, 3)
    face_patch = np.repeat(np.arange(n), len(tris))
    if signs is not None:
        flip = np.asarray(signs)[face_patch] < 0
        faces[flip] = faces[flip][:, ::-1]
    tri = pts[faces]
    same = (
        np.all(tri[:, 0] == tri[:, 1], axis=1)
        | np.all(tri[:, 1] == tri[:, 2], axis=1)
        | np.all(tri[:, 2] == tri[:, 0], axis=1)
    )
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    keep = ~same & (area > 1e-14)
    return pts, pid, np.stack([uu, vv], axis=1), faces[keep], face_patch[keep]


def _crossing_parity(origins: np.ndarray, direction: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Parity (0/1) of the number of triangles crossed by rays ``origins + t direction``.

    Triangles and origins are projected onto the plane orthogonal to ``direction``
    and binned on a uniform grid (each triangle into the cells its projected
    bounding box touches), so each ray is tested only against the triangles of its
    own cell: Möller–Trumbore, counting hits with ``t > 0``.
    """
    d = direction / np.linalg.norm(direction)
    a = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    basis = np.stack([a, b], axis=1)  # (3, 2)
    t2 = np.einsum("fvk,kc->fvc", tri, basis)
    q2 = np.einsum("mk,kc->mc", origins, basis)
    lo = np.minimum(t2.min(axis=(0, 1)), q2.min(axis=0))
    hi = np.maximum(t2.max(axis=(0, 1)), q2.max(axis=0))
    g = int(np.clip(np.sqrt(len(tri)), 4, 256))
    cell = np.maximum((hi - lo) / g, 1e-300)

    def index(x: np.ndarray) -> np.ndarray:
        return np.clip(((x - lo) / cell).astype(np.int64), 0, g - 1)

    c_lo, c_hi = index(t2.min(axis=1)), index(t2.max(axis=1))  # (F, 2)
    span = c_hi - c_lo + 1
    counts = span[:, 0] * span[:, 1]
    owner = np.repeat(np.arange(len(tri)), counts)
    offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    dy, dx = np.divmod(offset, span[owner, 0])
    cells = (c_lo[owner, 1] + dy) * g + (c_lo[owner, 0] + dx)
    order = np.argsort(cells, kind="stable")
    cells, owner = cells[order], owner[order]
    qc = index(q2)
    qcell = qc[:, 1] * g + qc[:, 0]
    start = np.searchsorted(cells, qcell, side="left")
    n_cand = np.searchsorted(cells, qcell, side="right") - start
    qi = np.repeat(np.arange(len(origins)), n_cand)
    within = np.arange(n_cand.sum()) - np.repeat(np.cumsum(n_cand) - n_cand, n_cand)
    ti = owner[np.repeat(start, n_cand) + within]
    v0 = tri[ti, 0]
    e1 = tri[ti, 1] - v0
    e2 = tri[ti, 2] - v0
    p = row_cross(np.broadcast_to(d, e2.shape), e2)
    det = row_dot(e1, p)
    ok = np.abs(det) > 1e-15
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = origins[qi] - v0
    qv = row_cross(tv, e1)
    b1 = row_dot(tv, p) * inv
    b2 = (qv[:, 0] * d[0] + qv[:, 1] * d[1] + qv[:, 2] * d[2]) * inv
    t = row_dot(e2, qv) * inv
    hit = ok & (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (t > 0)
    return np.bincount(qi[hit], minlength=len(origins)) % 2


def patch_orientation(
    patches: np.ndarray | None = None, *, return_confidence: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Per-patch sign ``s`` (+1/-1) such that ``s · S_u x S_v`` points outward.

    Ray-parity vote: for 9 interior grid points per patch (exact surface points of an
    8x8 tessellation, so the tessellated surface passes through them) the points
    ``q± = S ± eps N`` with ``eps = 1e-3 · diameter`` are classified inside/outside
    by the parity of crossings along 9 fixed, generic directions.  ``N`` points
    outward at a sample when ``q+`` is outside or ``q-`` inside; the majority of the
    ``9 x 9 x 2`` votes decides.  Openings (the lid's gap, the spout's mouth) and
    the buried ends of handle and spout only spoil a minority of the votes.  With
    ``return_confidence`` the fraction of votes agreeing with the decision is
    returned as well (1.0: unanimous).
    """
    if patches is None:
        signs, conf = _default_orientation()  # computed once per process
    else:
        signs, conf = _orientation(np.asarray(patches, dtype=np.float64))
    return (signs.copy(), conf.copy()) if return_confidence else signs.copy()


@lru_cache(maxsize=1)
def _default_orientation() -> tuple[np.ndarray, np.ndarray]:
    return _orientation(_default_patches())


def _orientation(patches: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = len(patches)
    tess = 8
    pts, pid, uv, faces, _ = _patch_triangles(patches, tess, None)
    tri = pts[faces]
    diameter = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    eps = 1e-3 * diameter
    picks = [(i, j) for i in (2, 4, 6) for j in (2, 4, 6)]
    local = np.array([i * (tess + 1) + j for i, j in picks])
    idx = (np.arange(n)[:, None] * (tess + 1) ** 2 + local[None, :]).ravel()
    p = pts[idx]
    nrm = patch_normals(patches, pid[idx], uv[idx, 0], uv[idx, 1])
    directions = np.random.default_rng(20240607).normal(size=(9, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    queries = np.concatenate([p + eps * nrm, p - eps * nrm])
    votes = np.zeros(len(idx))
    for d in directions:
        parity = _crossing_parity(queries, d, tri)
        outside_plus, inside_minus = parity[: len(idx)] == 0, parity[len(idx) :] == 1
        votes += outside_plus.astype(float) + inside_minus.astype(float)
    total = 2.0 * len(directions) * len(picks)
    per_patch = votes.reshape(n, len(picks)).sum(axis=1) / total
    signs = np.where(per_patch >= 0.5, 1, -1).astype(np.int64)
    conf = np.where(signs > 0, per_patch, 1.0 - per_patch)
    return signs, conf


# ------------------------------------------------------------------------- placement


def teapot_placement(size: float = 1.0) -> np.ndarray:
    """The 4x4 matrix of ``glutSolidTeapot(size)``: ``Rx(270°) · (size/2) · (p - (0,0,1.5))``."""
    m = np.eye(4)
    m[:3, :3] = 0.5 * size * RX270
    m[:3, 3] = -0.5 * size * RX270 @ np.array([0.0, 0.0, 1.5])
    return m


def _check_size(size: float, tessellation: int) -> None:
    if not np.isfinite(size) or size <= 0:
        raise InputError(f"geometry.size: must be a positive number, got {size!r}")
    if int(tessellation) != tessellation or tessellation < 1:
        raise InputError(f"geometry.tessellation: must be a positive integer, got {tessellation!r}")


def teapot_normals(
    patch_id: np.ndarray, u: np.ndarray, v: np.ndarray, patches: np.ndarray | None = None
) -> np.ndarray:
    """Exact outward unit normals of the placed teapot (y up) at ``(patch, u, v)``.

    ``N = Rx(270°) · s_patch · normalize(S_u x S_v)`` (the uniform scale does not
    change the direction).
    """
    signs = patch_orientation(patches)
    nets = _default_patches() if patches is None else patches
    n = patch_normals(nets, patch_id, u, v) * signs[np.asarray(patch_id)][:, None]
    return n @ RX270.T


def tessellate_teapot(size: float = 1.0, tessellation: int = 10) -> TriangleMesh:
    """Triangle mesh of ``glutSolidTeapot(size)``: a uniform grid per patch.

    Each of the 32 patches is sampled on ``(tessellation + 1)^2`` parameter points
    (vertices are not shared between patches) and split into ``2 tessellation^2``
    triangles, less those collapsed on the lid's and bottom's degenerate rows (and
    the apex copies no remaining face uses).
    Faces are counter-clockwise seen from outside; vertex normals are the exact
    outward Bézier normals.  The mesh carries ``patch_id``, ``uv`` and
    ``normal_matrix = Rx(270°)`` so that :func:`teapot_normal_fn` can evaluate the
    exact normal at any point of a face.
    """
    _check_size(size, tessellation)
    patches = _default_patches()
    signs = patch_orientation()
    pts, pid, uv, faces, _ = _patch_triangles(patches, int(tessellation), signs)
    used = np.unique(faces)  # drop the apex copies no face references any more
    remap = np.zeros(len(pts), np.int64)
    remap[used] = np.arange(len(used))
    pts, pid, uv, faces = pts[used], pid[used], uv[used], remap[faces]
    normals = teapot_normals(pid, uv[:, 0], uv[:, 1])
    m = teapot_placement(size)
    return TriangleMesh(
        vertices=pts @ m[:3, :3].T + m[:3, 3],
        faces=faces,
        normals=normals,
        patch_id=pid,
        uv=uv,
        normal_matrix=RX270.copy(),
    )


def teapot_normal_fn(mesh: TriangleMesh) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A ``normal_fn`` for :func:`rasterize_mesh` giving exact teapot normals.

    A hit on face ``f`` with barycentrics ``b`` has parameters
    ``(u, v) = sum_i b_i uv[f_i]`` on the face's patch (all three vertices belong to
    one patch); the normal is the patch's oriented normal there, mapped by
    ``mesh.normal_matrix`` (so it follows :meth:`TriangleMesh.transformed`).
    """
    if mesh.patch_id is None or mesh.uv is None:
        raise ValueError("teapot_normal_fn: the mesh has no patch parameters")
    patches = _default_patches()
    signs = patch_orientation()
    # patch space -> mesh space (for tessellate_teapot's mesh: Rx(270°), then any
    # transforms applied with TriangleMesh.transformed)
    matrix = np.eye(3) if mesh.normal_matrix is None else mesh.normal_matrix
    faces, pid_v, uv_v = mesh.faces, mesh.patch_id, mesh.uv

    def normal_fn(face_ids: np.ndarray, bary: np.ndarray) -> np.ndarray:
        corners = faces[face_ids]
        pid = pid_v[corners[:, 0]]
        uv = (
            bary[:, 0:1] * uv_v[corners[:, 0]]
            + bary[:, 1:2] * uv_v[corners[:, 1]]
            + bary[:, 2:3] * uv_v[corners[:, 2]]
        )
        uv = np.clip(uv, 0.0, 1.0)
        n = patch_normals(patches, pid, uv[:, 0], uv[:, 1]) * signs[pid][:, None]
        return normalize_rows(n @ matrix.T)

    return normal_fn


def export_teapot(path: str | os.PathLike, size: float = 1.0, tessellation: int = 10) -> Path:
    """Write the tessellated teapot as a Wavefront OBJ with vertex normals (via trimesh).

    The file is written atomically: to a temporary file in the target folder, then
    renamed over ``path``.  Returns the path.

    Raises:
        InputError: the path cannot be written.
    """
    import trimesh

    mesh = tessellate_teapot(size, tessellation)
    target = Path(os.fspath(path))
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_normals=mesh.normals, process=False)
    text = trimesh.exchange.obj.export_obj(tm, include_normals=True, include_texture=False)
    from ..io import atomic_write_text

    try:
        atomic_write_text(target, text)  # atomic; a device or FIFO is written to directly
    except InputError as exc:
        raise InputError(f"output path: {exc}") from None
    return target
