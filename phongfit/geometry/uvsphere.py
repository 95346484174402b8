"""A UV sphere mesh (poles on ±y) and a Wavefront OBJ writer that keeps draw order.

The sphere of ``stacks`` rings and ``slices`` segments has vertices
``p(i, j) = r (sin θ_i cos φ_j, cos θ_i, -sin θ_i sin φ_j)`` with ``θ_i = π i / stacks``
(i = 1 … stacks − 1) and ``φ_j = 2π j / slices``, plus one vertex per pole, and exact
per-vertex normals ``p / r``.  The caps are fans of ``slices`` triangles, every other
stack ``2 slices`` triangles; all faces are counter-clockwise seen from outside.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import InputError
from .mesh import TriangleMesh


def uv_sphere(stacks: int = 16, slices: int = 32, radius: float = 1.0) -> TriangleMesh:
    """The UV sphere described in the module docstring (centre at the origin)."""
    if int(stacks) != stacks or int(slices) != slices or stacks < 2 or slices < 3:
        raise InputError(f"mesh sphere: need --stacks >= 2 and --slices >= 3, got "
                         f"{stacks} and {slices}")
    if not (np.isfinite(radius) and radius > 0):
        raise InputError(f"mesh sphere: --radius must be positive, got {radius}")
    stacks, slices = int(stacks), int(slices)
    theta = np.pi * np.arange(1, stacks) / stacks
    phi = 2.0 * np.pi * np.arange(slices) / slices
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack([st * np.cos(phi), np.broadcast_to(ct, (stacks - 1, slices)),
                     -st * np.sin(phi)], axis=-1).reshape(-1, 3)
    unit = np.concatenate([[[0.0, 1.0, 0.0]], ring, [[0.0, -1.0, 0.0]]])
    top, bottom = 0, len(unit) - 1

    def vid(i: int, j: np.ndarray) -> np.ndarray:  # ring i (1 … stacks−1), segment j
        return 1 + (i - 1) * slices + (j % slices)

    j = np.arange(slices)
    faces = [np.stack([np.full(slices, top), vid(1, j), vid(1, j + 1)], axis=1)]
    for i in range(1, stacks - 1):
        a, b, c, d = vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)
        faces.append(np.stack([a, b, c], axis=1))
        faces.append(np.stack([a, c, d], axis=1))
    faces.append(np.stack([vid(stacks - 1, j), np.full(slices, bottom), vid(stacks - 1, j + 1)],
                          axis=1))
    return TriangleMesh(vertices=radius * unit, faces=np.concatenate(faces), normals=unit)


def obj_text(mesh: TriangleMesh, digits: int = 17) -> str:
    """Wavefront OBJ (``v``, ``vn``, ``f a//a b//b c//c``, 1-based) in the mesh's own
    vertex and face order: a face's last vertex stays its last (the provoking vertex).
    ``digits`` significant digits per coordinate (17: exact float64)."""
    fmt = f"{{:.{int(digits)}g}}"

    def row(tag: str, v) -> str:
        return f"{tag} " + " ".join(fmt.format(float(c)) for c in v)

    lines = ["# phongfit mesh: v/vn/f in draw order, 1-based"]
    lines += [row("v", v) for v in mesh.vertices]
    lines += [row("vn", n) for n in mesh.normals]
    lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in mesh.faces + 1]
    return "\n".join(lines) + "\n"


def write_obj(mesh: TriangleMesh, path: str | os.PathLike, digits: int = 17) -> None:
    """Write :func:`obj_text` atomically (temporary file, then rename)."""
    from ..io import atomic_write_text

    atomic_write_text(path, obj_text(mesh, digits))
