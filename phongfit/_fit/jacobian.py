r"""The analytic Jacobian of the model in the physical parameters, as an information matrix.

Per view, fitted pixel p and channel c, the weighted model derivatives are

.. math::

    \frac{\partial y_{pc}}{\partial k_{e,c}} = 1,\quad
    \frac{\partial y_{pc}}{\partial k_{a,c}} = A_{pc},\quad
    \frac{\partial y_{pc}}{\partial k_{d,c}} = D_{pc},\quad
    \frac{\partial y_{pc}}{\partial k_{s,c}} = S_{pc}(n),\quad
    \frac{\partial y_{pc}}{\partial n} = k_{s,c}\,\partial_n S_{pc}(n),\quad
    \frac{\partial y_{p\alpha}}{\partial k_{d,\alpha}} = 1

(times the weights w), and zero for ka.a and ks.a: their columns are identically 0.
:func:`information` returns :math:`F = J^T W^2 J` (16 × 16) without forming J: the
channels are independent apart from the shared n, so F is assembled from one 5 × 5 Gram
matrix per channel.  F is accumulated in **float64** whatever the fit dtype (the inputs
are the fit-dtype shading terms; only the sums are wider), so rank tests and standard
errors are not limited by float32 summation over 10⁵ entries.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _aot
from . import params as P
from .objective import Problem


class Information(NamedTuple):
    """F (16, 16) float64 in physical units (∂/∂n for the shininess); ``rss`` the weighted
    residual sum of squares (``rss_unweighted``: of model − target, linear units);
    ``entries`` the number of fitted entries (w > 0);
    ``inv_w2`` Σ 1/w² over them (for the RMS per-entry noise of weighted fits);
    ``max_specular`` the largest specular weight·base^n over all pixels (per view);
    ``difference`` model − target (4, P) per view (fit-dtype) when asked for
    (``differences=True``; the post-processing at a solution reads it: the residual's
    correlation area, the excess noise), else None."""

    F: jax.Array
    rss: jax.Array
    rss_unweighted: jax.Array
    entries: jax.Array
    inv_w2: jax.Array
    max_specular: jax.Array
    difference: tuple | None = None


# _PLACE[c, k, j] = 1 where column k of channel c's Gram matrix (ke, ka, kd, ks, n) is
# parameter j
_PLACE = np.zeros((3, 5, P.NUM_PARAMS))
for _c in range(3):
    for _k, _j in enumerate((P.KE[_c], P.KA[_c], P.KD[_c], P.KS[_c], P.SHININESS)):
        _PLACE[_c, _k, _j] = 1.0


def information_matrix(problem: Problem, x, differences: bool = False) -> Information:
    f64 = jnp.float64
    x = jnp.asarray(x)
    F = jnp.zeros((P.NUM_PARAMS, P.NUM_PARAMS), f64)
    rss = jnp.zeros((), f64)
    rss_u = jnp.zeros((), f64)
    entries = jnp.zeros((), f64)
    inv_w2 = jnp.zeros((), f64)
    max_spec, diffs = [], []
    n = x[P.SHININESS].astype(problem[0].dtype)
    for d in problem:
        w = d.w[:3]
        z = jnp.zeros_like(w)
        s, ds = d.specular_and_dn(n)
        ks = x[8:11].astype(d.dtype)[:, None]
        cols = [jnp.ones_like(w), z if d.ambient is None else d.ambient,
                z if d.diffuse is None else d.diffuse, s, ks * ds]
        cw = [(c * w).astype(f64) for c in cols]  # 5 × (3, P)
        # the 5 × 5 Gram matrix per channel as fused multiply-sums (cache-friendly when
        # vmapped over a batch of fits, unlike a batched contraction), then placed in F
        gram = jnp.stack([jnp.stack([jnp.sum(cw[i] * cw[j], axis=-1) for j in range(5)],
                                    axis=-1) for i in range(5)], axis=-2)  # (3, 5, 5)
        F = F + jnp.einsum("cia,cij,cjb->ab", _PLACE, gram, _PLACE)
        wa = d.w[3].astype(f64)
        F = F.at[P.KD_ALPHA, P.KD_ALPHA].add(jnp.einsum("p,p->", wa, wa))
        r = d.residual(x).astype(f64)
        rss = rss + jnp.einsum("cp,cp->", r, r)
        used = d.w > 0
        diff = d.rgba(x) - d.y
        diffs.append(diff)
        ru = jnp.where(used, diff.astype(f64), 0.0)
        rss_u = rss_u + jnp.einsum("cp,cp->", ru, ru)
        entries = entries + jnp.sum(used)
        inv_w2 = inv_w2 + jnp.sum(jnp.where(used, 1.0 / jnp.where(used, d.w, 1.0) ** 2, 0.0))
        if d.has_specular:
            max_spec.append(d.max_specular(n))
        else:
            max_spec.append(jnp.zeros((), d.dtype))
    return Information(F, rss, rss_u, entries, inv_w2, jnp.stack(max_spec).astype(f64),
                       tuple(diffs) if differences else None)


_information_jit = jax.jit(_aot.inlined(functools.partial(information_matrix,
                                                         differences=True)))


def information(problem: Problem, x) -> Information:
    """:class:`Information` of ``problem`` at the physical vector ``x`` (16,), with the
    per-view differences (one jitted call; compiled once per problem structure; ``x`` is
    converted on the host: an eager conversion would compile a program of its own)."""
    return _aot.call("information", _information_jit, problem,
                     np.asarray(x, problem[0].dtype))


def identification_scale(x) -> np.ndarray:
    """(…, 16) column scales used by the identifiability tests: 1 for the colours, max(n, 1) for
    the shininess (so its column is ∂y/∂log n for n ≥ 1: scale-free)."""
    x = np.asarray(x, float)
    s = np.ones(x.shape)
    s[..., P.SHININESS] = np.maximum(x[..., P.SHININESS], 1.0)
    return s
