r"""Non-negative least squares with a few columns, exactly, by active-set enumeration.

The problem :math:`\min_{\beta \ge 0}\|W(y - M\beta)\|^2` is given by the Gram matrix of
[Wy, WM], the **augmented matrix**
:math:`H = \begin{pmatrix}yy & b^T\\ b & G\end{pmatrix}` (m + 1, m + 1, …) with
G = MᵀW²M, b = MᵀW²y, yy = ‖Wy‖² (the right-hand side first: index 0, the columns
1 … m), and the columns allowed to be non-zero (``free``, m, …).  The minimiser lies in
the relative interior of some face of the orthant (a set S of non-zero columns), where it
is that face's unconstrained minimiser; so every face is solved and the feasible one of
least cost is kept — among faces tied at rounding (costs within ``TIE_ULPS``·ε·‖Wy‖²)
the one of fewest columns, so that a coefficient whose truth is 0 comes out exactly 0.

Each face is solved by the **sweep operator** (Goodnight 1979) on the Jacobi-scaled H:
sweeping the pivots of S gives :math:`G_{SS} \to -G_{SS}^{-1}`,
:math:`b_S \to G_{SS}^{-1}b_S` and :math:`yy \to yy - b_S^TG_{SS}^{-1}b_S` — the inverse,
the solution and its cost at once.  On a symmetric matrix the sweep on pivot p (an index
of H) is one symmetric rank-one update: with u its column p except :math:`u_p = -1` and
:math:`d = H_{pp}`, :math:`H \to H\circ[i \ne p \wedge k \ne p] - u u^T/d` (which is
:math:`H_{ik} - H_{ip}H_{pk}/d` off row and column p, :math:`H_{pk}/d` on them and
:math:`-1/d` at the pivot; the Jacobi scaling, by :math:`s_is_k`, keeps H exactly
symmetric).  The faces are built as a binary tree: sweeping the pivot of column j (index
j + 1 of H) on the 2^j faces so far appends the 2^j faces that hold it, so face f holds
column j where bit j of f is set (:func:`faces`), and no face is swept on a pivot it
does not hold.
Each pivot is a Schur complement's diagonal (a squared Cholesky pivot), so Gauss-Jordan
elimination without pivoting is as safe as a Cholesky factorisation on these symmetric
positive definite matrices; a pivot below 16ε of the unit-diagonal scaled matrix marks
its face infeasible (its entries become NaN, which no feasibility test passes).

The caller passes only the columns that can be free at all (variable projection: the free
set of a fit is static), 2^m faces for m columns; the matrices are laid out **batch
last**, (m + 1, m + 1, faces, …), so that each pivot is one elementwise loop over long
contiguous axes: XLA:CPU compiles such loops several times faster than loops over
trailing 4 × 4 or 5 × 5 matrices.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

TIE_ULPS = 1  # faces whose costs differ by less than this many ε·‖Wy‖² are tied


class NNLS(NamedTuple):
    """Batch last: m columns, batch shape (…)."""

    beta: jax.Array  # (m, …) solution
    active: jax.Array  # (m, …) bool, columns free and in the chosen face
    cost: jax.Array  # (…) Gram-based ‖W(y − Mβ)‖²
    inverse: jax.Array  # (m, m, …) (M_S^T W² M_S)^{-1} on the active columns (0 elsewhere)


def faces(m: int) -> np.ndarray:
    """(2^m, m) bool: face f holds column j where bit j of f is set."""
    return np.array([[(f >> j) & 1 for j in range(m)] for f in range(2 ** m)], bool)


def _lead(a: np.ndarray, ndim: int) -> np.ndarray:
    """A NumPy constant with ``ndim`` trailing axes of size 1 (to broadcast over a batch)."""
    return a.reshape(a.shape + (1,) * ndim)


def sweep_faces(H: jax.Array) -> jax.Array:
    """Every face of the symmetric augmented matrices ``H`` (m + 1, m + 1, …) swept on its
    columns: (m + 1, m + 1, 2^m, …), face order as :func:`faces`.  A pivot at or below 16ε
    (bad or not free: a scaled column of zeros) makes the face's entries NaN."""
    m = H.shape[0] - 1
    A = H[:, :, None]
    nb = A.ndim - 2
    thresh = 16.0 * jnp.finfo(H.dtype).eps
    idx = np.arange(m + 1)
    for j in range(1, m + 1):
        u = A[:, j:j + 1]  # (m + 1, 1, F, …): column j
        d = u[j:j + 1]
        inv = jnp.where(d > thresh, 1.0 / d, jnp.nan)
        # (the masks as NumPy constants: built from jnp arrays they would be kernels)
        u = jnp.where(_lead(idx == j, nb + 1), -1.0, u)
        off = _lead(np.logical_and.outer(idx != j, idx != j), nb)
        swept = jnp.where(off, A, 0.0) - u * u.reshape(1, *u.shape[:1], *u.shape[2:]) * inv
        A = jnp.concatenate([A, swept], axis=2)
    return A


def _faces(H, free):
    """Every face swept (m + 1, m + 1, F, …), its cost (F, …) (∞ where infeasible) and
    the Jacobi scales (m, …)."""
    m = H.shape[0] - 1
    dt = H.dtype
    d = jax.lax.slice_in_dim(H.reshape((m + 1) ** 2, *H.shape[2:]), m + 2, (m + 1) ** 2,
                             stride=m + 2)  # the diagonal of G
    free = free & (d > jnp.finfo(dt).tiny ** 0.5)
    scale = jnp.where(free, 1.0 / jnp.sqrt(jnp.where(free, d, 1.0)), 0.0)  # Jacobi
    s = jnp.concatenate([jnp.ones_like(scale[:1]), scale])
    A = sweep_faces(H * (s[:, None] * s[None, :]))  # (s_i s_j: exactly symmetric)
    z = A[1:, 0]
    c = A[0, 0]
    held = _lead(faces(m).T, z.ndim - 2)
    feasible = jnp.all((z >= 0.0) | ~held, axis=0) & jnp.isfinite(c)
    return A, jnp.where(feasible, c, jnp.inf), scale


def least_cost(H, free) -> jax.Array:
    """The least cost alone (…), as :func:`nnls` but without choosing among faces tied
    at rounding (so within TIE_ULPS·ε·‖Wy‖² of its cost): fewer kernels, for the grid."""
    if H.shape[0] == 1:  # no column: the cost of β = 0
        return H[0, 0]
    return jnp.min(_faces(H, free)[1], axis=0)


def nnls(H, free) -> NNLS:
    """The bounded least-squares solutions (module docstring), batch last: H (m + 1, m + 1,
    …) the Gram matrix of [Wy, WM], free (m, …) bool; returns β, active (m, …), cost (…)
    and the inverse (m, m, …)."""
    m = H.shape[0] - 1
    dt = H.dtype
    if m == 0:  # no column: β = 0
        return NNLS(H[1:, 0], free, H[0, 0], H[1:, 1:])
    A, c, scale = _faces(H, free)
    face = faces(m)
    nb = c.ndim - 1
    # the smallest face whose cost is within rounding of the least (a coefficient whose
    # truth is 0 comes out as ±ε: its bound is then active, exactly 0); sizes first, then
    # costs, compared as size·tol + ½(c − c_min) (one argmin, no division)
    c_min = jnp.min(c, axis=0)
    tol = jnp.maximum(TIE_ULPS * jnp.finfo(dt).eps * jnp.abs(H[0, 0]), jnp.finfo(dt).tiny)
    size = _lead(face.sum(axis=1).astype(dt), nb)
    key = jnp.where(c <= c_min + tol, size * tol + 0.5 * (c - c_min), jnp.inf)
    best = jnp.argmin(key, axis=0)  # (…)
    picked = jnp.sum(jnp.where(_lead(np.arange(len(face)), nb) == best, A, 0.0), axis=2)
    active = (best >> _lead(np.arange(m, dtype=best.dtype), nb)) & 1 == 1  # (m, …)
    beta = jnp.where(active, picked[1:, 0], 0.0) * scale
    inverse = (jnp.where(active[:, None] & active[None, :], -picked[1:, 1:], 0.0)
               * (scale[:, None] * scale[None, :]))
    return NNLS(beta, active, picked[0, 0], inverse)
