"""Analytic sphere visibility: exact ray casting and exact normals."""

from __future__ import annotations

import numpy as np


def intersect_sphere(
    origins: np.ndarray,
    directions: np.ndarray,
    center,
    radius: float,
    transform: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit of each ray with a (possibly affinely transformed) sphere.

    Solves ``|o + t d - c|^2 = r^2`` for the smallest ``t > 0`` in the sphere's
    object space (rays are mapped through ``transform^-1``; ``t`` is preserved by
    affine maps).  Returns ``(hit, points, normals)``: a bool mask and, for the
    hits only, world points and unit outward normals (inverse-transpose rule).
    """
    c = np.asarray(center, float)
    o, d = origins, directions
    if transform is not None:
        inv = np.linalg.inv(transform)
        o = o @ inv[:3, :3].T + inv[:3, 3]
        d = d @ inv[:3, :3].T
    oc = o - c
    a = np.einsum("ij,ij->i", d, d)
    b = np.einsum("ij,ij->i", oc, d)
    cc = np.einsum("ij,ij->i", oc, oc) - radius * radius
    disc = b * b - a * cc
    hit = disc >= 0.0
    sq = np.sqrt(np.where(hit, disc, 0.0))
    t_near = (-b - sq) / a
    t_far = (-b + sq) / a
    t = np.where(t_near > 1e-9, t_near, t_far)
    hit &= t > 1e-9
    t = t[hit]
    p_obj = o[hit] + t[:, None] * d[hit]
    n_obj = (p_obj - c) / radius
    points = origins[hit] + t[:, None] * directions[hit]
    if transform is not None:
        n_obj = n_obj @ np.linalg.inv(transform[:3, :3])  # (M^-T n) as row vectors
    normals = n_obj / np.linalg.norm(n_obj, axis=1, keepdims=True)
    return hit, points, normals
