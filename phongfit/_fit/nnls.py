r"""Non-negative least squares with a few columns, exactly, by active-set enumeration.

The problem :math:`\min_{\beta \ge 0}\|W(y - M\beta)\|^2` is given by its normal equations
G = MᵀW²M (…, k, k), b = MᵀW²y (…, k), yy = ‖Wy‖² (…), the columns allowed to be non-zero
(``free``, …, k).  The minimiser lies in the relative interior of some face of the
orthant (a set S of non-zero columns), where it is that face's unconstrained minimiser;
so every face is solved and the feasible one of least cost is kept — among faces tied
at rounding (costs within ``TIE_ULPS``·ε·‖Wy‖²) the one of fewest columns, so that a
coefficient whose truth is 0 comes out exactly 0.

Each face is solved by the **sweep operator** (Goodnight 1979) on the Jacobi-scaled,
augmented matrix :math:`\begin{pmatrix}G & b\\ b^T & yy\end{pmatrix}`: sweeping the
pivots of S gives :math:`G_{SS} \to -G_{SS}^{-1}`, :math:`b_S \to G_{SS}^{-1}b_S` and
:math:`yy \to yy - b_S^TG_{SS}^{-1}b_S` — the inverse, the solution and its cost at once.
Each pivot is a Schur complement's diagonal (a squared Cholesky pivot), so Gauss-Jordan
elimination without pivoting is as safe as a Cholesky factorisation on these symmetric
positive definite matrices; a pivot below 16ε of the unit-diagonal scaled matrix marks
its face infeasible (its entries become NaN, which no feasibility test passes).

The caller passes only the columns that can be free at all (variable projection: the free
set of a fit is static), 2^m faces for m columns; the matrices are laid out **batch
last**, (m + 1, m + 1, faces, N), so that each pivot is one elementwise loop over a long
contiguous axis: XLA:CPU compiles such loops several times faster than loops over
trailing 4 × 4 or 5 × 5 matrices.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

TIE_ULPS = 1  # faces whose costs differ by less than this many ε·‖Wy‖² are tied


class NNLS(NamedTuple):
    """Batch last: m columns, N problems."""

    beta: jax.Array  # (m, N) solution
    active: jax.Array  # (m, N) bool, columns free and in the chosen face
    cost: jax.Array  # (N,) Gram-based ‖W(y − Mβ)‖²
    inverse: jax.Array  # (m, m, N) (M_S^T W² M_S)^{-1} on the active columns (0 elsewhere)


def faces(m: int) -> np.ndarray:
    """(2^m, m) bool: face f holds column j where bit j of f is set."""
    return np.array([[(f >> j) & 1 for j in range(m)] for f in range(2 ** m)], bool)


def sweep_faces(aug: jax.Array) -> jax.Array:
    """Every face of the augmented matrices ``aug`` (m + 1, m + 1, N) swept on its
    columns: (m + 1, m + 1, 2^m, N).  A pivot at or below 16ε (bad or not free: a scaled
    column of zeros) makes the face's entries NaN."""
    m = aug.shape[0] - 1
    face = faces(m)
    A = jnp.broadcast_to(aug[:, :, None], (m + 1, m + 1, len(face), aug.shape[-1]))
    thresh = 16.0 * jnp.finfo(aug.dtype).eps
    idx = np.arange(m + 1)
    for j in range(m):
        d = A[j:j + 1, j:j + 1]
        inv = jnp.where(d > thresh, 1.0 / d, jnp.nan)
        # (the masks as NumPy constants: built from jnp arrays they would be kernels)
        line = np.logical_or.outer(idx == j, idx == j)[:, :, None, None]  # row or column j
        diag = np.logical_and.outer(idx == j, idx == j)[:, :, None, None]
        upd = jnp.where(diag, -inv, jnp.where(line, A * inv, A - A[:, j:j + 1] * A[j:j + 1] * inv))
        A = jnp.where(face[:, j][None, None, :, None], upd, A)
    return A


def _faces(G, b, yy, free):
    """Every face swept (m + 1, m + 1, F, N), its cost (F, N) (∞ where infeasible) and
    the Jacobi scales (m, N)."""
    m = G.shape[0]
    dt = G.dtype
    d = jnp.stack([G[j, j] for j in range(m)])
    free = free & (d > jnp.finfo(dt).tiny ** 0.5)
    scale = jnp.where(free, 1.0 / jnp.sqrt(jnp.where(free, d, 1.0)), 0.0)  # Jacobi
    Gs = G * scale[:, None] * scale[None, :]
    bs = b * scale
    aug = jnp.concatenate([jnp.concatenate([Gs, bs[:, None]], axis=1),
                           jnp.concatenate([bs, yy[None]], axis=0)[None]], axis=0)
    A = sweep_faces(aug)
    z = A[:m, m]
    c = A[m, m]
    feasible = (jnp.all(jnp.where(faces(m).T[:, :, None], z >= 0.0, True), axis=0)
                & jnp.isfinite(c))
    return A, jnp.where(feasible, c, jnp.inf), scale


def least_cost(G, b, yy, free) -> jax.Array:
    """The least cost alone (N,), as :func:`nnls` but without choosing among faces tied
    at rounding (so within TIE_ULPS·ε·‖Wy‖² of its cost): fewer kernels, for the grid."""
    if G.shape[0] == 0:  # no column: the cost of β = 0
        return yy
    return jnp.min(_faces(G, b, yy, free)[1], axis=0)


def nnls(G, b, yy, free) -> NNLS:
    """The bounded least-squares solutions (module docstring), batch last: G (m, m, N),
    b (m, N), yy (N,), free (m, N) bool; returns β, active (m, N), cost (N,) and the
    inverse (m, m, N)."""
    m = G.shape[0]
    dt = G.dtype
    if m == 0:  # no column: β = 0
        return NNLS(b, free, yy, G)
    A, c, scale = _faces(G, b, yy, free)
    face = faces(m)
    # the smallest face whose cost is within rounding of the least (a coefficient whose
    # truth is 0 comes out as ±ε: its bound is then active, exactly 0); sizes first, then
    # costs, compared as size·tol + ½(c − c_min) (one argmin, no division)
    c_min = jnp.min(c, axis=0)
    tol = jnp.maximum(TIE_ULPS * jnp.finfo(dt).eps * jnp.abs(yy), jnp.finfo(dt).tiny)
    size = face.sum(axis=1).astype(dt)[:, None]
    key = jnp.where(c <= c_min + tol, size * tol + 0.5 * (c - c_min), jnp.inf)
    best = jnp.argmin(key, axis=0)  # (N,)
    picked = jnp.sum(jnp.where(np.arange(len(face))[:, None] == best, A, 0.0), axis=2)
    active = jnp.stack([(best >> j) & 1 == 1 for j in range(m)])  # (m, N)
    beta = jnp.where(active, picked[:m, m], 0.0) * scale
    inverse = (jnp.where(active[:, None] & active[None, :], -picked[:m, :m], 0.0)
               * scale[:, None] * scale[None, :])
    return NNLS(beta, active, picked[m, m], inverse)
