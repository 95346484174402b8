r"""Variable projection: the default solver (``"varpro"``).

For a fixed shininess the model is linear in the colours, channel by channel:
:math:`y_c \approx M_c(n)\,\beta_c` with :math:`M_c = [1, A_c, D_c, S_c(n)]` and
:math:`\beta_c = (k_{e,c}, k_{a,c}, k_{d,c}, k_{s,c}) \ge 0`, and :math:`k_{d,\alpha}` is
the weighted mean of the target alpha.  So

.. math:: \phi(t) = \min_{\beta \ge 0} \textstyle\sum_c \|W_c(y_c - M_c(e^t)\beta_c)\|^2

is a function of :math:`t = \log n` alone (the variable-projection functional).

1. *Bounded linear least squares* (:mod:`~phongfit._fit.nnls`).  With at most four
   columns per channel the non-negative least-squares problem is solved exactly by
   enumerating the active sets of the m columns that are free in some channel (static:
   :class:`Columns`; held colours are moved to the right-hand side, so W1's fit with ke
   held has 2³ = 8 faces, not 16): the unconstrained minimiser on each face (normal
   equations, Jacobi-scaled, augmented by the right-hand side and swept on the face —
   Gauss-Jordan elimination, which gives the inverse, the solution and its cost at
   once), keeping the feasible one of lowest cost; among faces tied at rounding, the
   smallest.  Exact zeros are the active bounds.  The augmented matrix is the Gram
   matrix of [Wy'', W·cols, WS] per channel and n (right-hand side first; y'' is the
   target less the held colours' terms, cols those of 1, A, D solved for; WS only with a
   free ks), assembled from the n-independent Gram matrix of [Wy', W·cols] and the pixel
   sums with WS (:func:`_augmented`).  One step of iterative refinement with the directly
   computed residual (not the Gram-based one) removes the :math:`\kappa(M)^2\epsilon`
   error of the normal equations, so float32 reaches ~3–6·10⁻⁷ on W1.  The small
   quantities are laid out batch last, (columns, 3, B), and their matrix–vector products
   are sums over an axis (:func:`mv`).
2. *Global bracket.*  :math:`\phi` (Gram-based; the least feasible face cost, without
   the tie-break among faces of equal cost, which only the solution needs) at n = 0 and
   on a log grid of ``GRID_SIZE`` = 32 points for n in [0.1, 10⁴], all at once, on at
   most ``GRID_PIXELS`` pixels (an even stride plus the highlight cores).
3. *Refinement.*  Safeguarded Newton on :math:`\phi'(t) = 0` in the bracket of the
   best grid point ± ``BRACKET_STEPS`` grid steps (to n ∈ [10⁻³, 10⁶] at the grid's
   ends), on every pixel.  By the envelope theorem
   :math:`\phi'(t) = -2\sum r \cdot k_s\,\partial S/\partial t` at the optimal β, and
   :math:`\phi''` is Kaufman's Gauss-Newton approximation
   :math:`2\|P^\perp_{M} W k_s \partial S/\partial t\|^2` (exact at zero residual, so
   convergence is quadratic on exact data: 3 steps on W1).  A step leaving the bracket
   is replaced by bisection; at the last step β is moved to the new n to first order
   (:math:`d\beta/dt`), an O(tol²) error.  The n = 0 grid point, when best, is kept
   exactly.
4. Multi-start refines from the best ``B`` local minima of the grid (batched).

No start is needed for the colours or n: the result does not depend on ``x0`` except
for the held parameters.
"""

from __future__ import annotations

import functools
import operator
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import params as P
from .nnls import least_cost, nnls
from .objective import Design, Problem
from .solver_api import Options, SolveOutput

GRID_PIXELS = 8192  # the coarse grid uses at most this many pixels per view
GRID_TOP = 2048  # … of which up to this many in the highlight cores:
GRID_TOP_BASE = 0.99  # … pixels where some specular base (N·H or R·V) is at least this
BRACKET_STEPS = 2  # the refinement bracket: the best grid point ± this many grid steps
GRID_MIN, GRID_MAX = 0.1, 1e4  # shininess range of the coarse grid
HARD_MIN, HARD_MAX = 1e-3, 1e6  # how far the refinement may go beyond the grid's ends


class Columns(NamedTuple):
    """Which linear coefficients are solved for (static: part of the trace).

    ``free`` (3, 4): per channel, whether ke, ka, kd, ks are free; ``design`` those of ke,
    ka, kd free in some channel (the others are moved to the right-hand side), ``spec``
    whether ks is free in some channel.  The NNLS columns are ``design`` then ks."""

    free: np.ndarray
    design: tuple[int, ...]
    spec: bool

    @classmethod
    def of(cls, free_mask: np.ndarray) -> Columns:
        free = free_mask[P.LINEAR_INDEX]
        return cls(free, tuple(j for j in range(3) if free[:, j].any()), bool(free[:, 3].any()))

    @property
    def solved(self) -> tuple[int, ...]:
        """The NNLS columns as indices into (ke, ka, kd, ks)."""
        return self.design + ((3,) if self.spec else ())


def _total(terms):
    """The sum of the terms (one per view) without a leading 0 (an operation of its own)."""
    return functools.reduce(operator.add, terms)


class _View(NamedTuple):
    """One view inside variable projection: its design; ``cols`` = W·(the design columns
    among 1, A, D), separate (3, P) arrays (a slice feeding a product is a kernel of its
    own on XLA:CPU); ``yw`` = W·y' (3, P) with y' the target minus the fixed ke, ka, kd
    contributions; ``left`` = [yw, cols] (3, q + 1, P) for the contractions; ``w``."""

    design: Design
    cols: tuple
    yw: jax.Array
    left: jax.Array
    w: jax.Array


def _prepare(problem: Problem, x_lin, columns: Columns):
    """The views and the n-independent Gram matrix of [yw, cols] (q + 1, q + 1, 3)."""
    fixed = jnp.where(columns.free, 0.0, x_lin)  # (3, 4)
    views, grams = [], []
    for d in problem:
        w = d.w[:3]
        base = [None, d.ambient, d.diffuse]  # (column 0 is the constant 1)
        y = d.y[:3] - fixed[:, 0:1]
        for j in (1, 2):
            if base[j] is not None:
                y = y - fixed[:, j:j + 1] * base[j]
        cols = tuple(w if j == 0 else (jnp.zeros_like(w) if base[j] is None else w * base[j])
                     for j in columns.design)
        yw = w * y
        left = jnp.stack([yw, *cols], axis=1)
        grams.append(jnp.einsum("cip,cjp->ijc", left, left))
        views.append(_View(d, cols, yw, left, w))
    return views, _total(grams)


class _Stats(NamedTuple):
    """Pixel sums at a batch n (B,), per channel, batch last: ``cross`` [yw, cols]·WS
    (q + 1, 3, B), ``ss`` WS·WS (3, B); with the derivative, ``dcross`` [yw, cols]·W∂S/∂t,
    ``sds`` WS·W∂S/∂t and ``dds`` W∂S/∂t·W∂S/∂t."""

    cross: jax.Array
    ss: jax.Array
    dcross: jax.Array | None = None
    sds: jax.Array | None = None
    dds: jax.Array | None = None


def _pixel_sums(views, sws, dsws=None) -> _Stats:
    def total(fn, *per_view):
        return _total(fn(*a) for a in zip(views, *per_view, strict=True))

    def cross(v, s):
        return jnp.einsum("cip,cbp->icb", v.left, s)

    def dot(a, b):
        return jnp.einsum("cbp,cbp->cb", a, b)

    st = _Stats(total(cross, sws), total(lambda v, s: dot(s, s), sws))
    if dsws is None:
        return st
    return st._replace(dcross=total(cross, dsws), sds=total(lambda v, s, t: dot(s, t), sws, dsws),
                       dds=total(lambda v, t: dot(t, t), dsws))


def _augmented(gram, st: _Stats, ks_fixed, columns: Columns):
    """The NNLS matrix (:mod:`~phongfit._fit.nnls`) of every channel and n: the Gram matrix
    of [W y'', cols, WS] (m + 1, m + 1, 3, B) with y'' = y' − k_s,fixed S (the fixed ks
    (3,) moved to the right-hand side); without a free ks, of [W y'', cols]."""
    B = st.ss.shape[-1]
    g = jnp.broadcast_to(gram[..., None], (*gram.shape, B))
    H = jnp.concatenate([jnp.concatenate([g, st.cross[:, None]], axis=1),
                         jnp.concatenate([st.cross, st.ss[None]])[None]])
    if not columns.free[:, 3].all():  # W y'' = W y' − k_s,fixed WS: row 0, then column 0
        kf = ks_fixed[:, None]
        H = jnp.concatenate([H[:1] - kf * H[-1:], H[1:]])
        H = jnp.concatenate([H[:, :1] - kf * H[:, -1:], H[:, 1:]], axis=1)
    return H if columns.spec else H[:-1, :-1]


def _solve_nnls(gram, st: _Stats, ks_fixed, columns: Columns, cost_only: bool = False):
    """NNLS of every channel and n; results (m, 3, B) (``cost_only``: the least costs
    (3, B) alone, :func:`~phongfit._fit.nnls.least_cost`)."""
    H = _augmented(gram, st, ks_fixed, columns)
    free = columns.free[:, list(columns.solved)].T[:, :, None]  # (m, 3, 1)
    return (least_cost if cost_only else nnls)(H, free)


def mv(A, v):
    """Small matrix–vector products, batch last: A (i, j, ...) @ v (j, ...) as a sum over
    j of the broadcast product."""
    return jnp.sum(A * v[None], axis=1)


class _Linear(NamedTuple):
    beta: jax.Array  # (m, 3, B) the NNLS columns' coefficients (0 where not free)
    dbeta: jax.Array  # (m, 3, B) dβ/dt (0 on the inactive columns)
    phi: jax.Array  # (B,) direct-residual RGB cost ‖W r‖²
    dphi: jax.Array  # (B,) φ'(t), t = log n
    d2phi: jax.Array  # (B,) Kaufman's φ''(t)


def _full(columns: Columns, x_lin, solved):
    """(3, B, 4) coefficients from the NNLS columns' (m, 3, B), the fixed ones from x_lin
    (3, 4) (placed by a static stack)."""
    B = solved.shape[-1]
    fixed = jnp.broadcast_to(x_lin[:, None, :], (3, B, 4))
    if not columns.solved:
        return fixed
    zero = jnp.zeros_like(solved[0])
    placed = jnp.stack([solved[columns.solved.index(j)] if j in columns.solved else zero
                        for j in range(4)], axis=-1)
    return jnp.where(columns.free[:, None, :], placed, fixed)


def _solve_linear(views: list[_View], gram, n, x_lin, columns: Columns) -> _Linear:
    r"""β(n) for a batch n (B,) by NNLS + one refinement step; φ, φ', φ'' and dβ/dt from
    direct residuals (see the module docstring), with
    :math:`d\beta/dt = (M^TW^2M)^{-1}(\partial_t M^T W^2 r - M^T W^2\,\partial_t M\,\beta)`
    on the active columns.

    Layout: the pixel contractions are batched matrix products over channels; the small
    quantities are batch last, (columns, 3, B)."""
    ks_fixed = jnp.where(columns.free[:, 3], 0.0, x_lin[:, 3])
    specs = [v.design.specular_and_dlog(n) for v in views]  # (3, B, P) each
    sws = [v.w[:, None] * s for v, (s, _) in zip(views, specs, strict=True)]
    dsws = [v.w[:, None] * ds for v, (_, ds) in zip(views, specs, strict=True)]
    st = _pixel_sums(views, sws, dsws)
    sol = _solve_nnls(gram, st, ks_fixed, columns)
    inv = sol.inverse
    q = len(columns.design)

    def ks_of(beta):  # (3, B): the total ks
        if columns.free[:, 3].all():  # (no fixed ks)
            return beta[q]
        return (beta[q] if columns.spec else 0.0) + ks_fixed[:, None]

    def residuals(beta, ks):
        out = []
        for v, sw in zip(views, sws, strict=True):
            r = v.yw[:, None] - ks[..., None] * sw
            for i in range(q):
                r = r - beta[i][..., None] * v.cols[i][:, None]
            out.append(r)
        return out

    def project(rs, design=None, spec=None):  # M^T W r (m, 3, B)
        if design is None:
            design = _total(jnp.einsum("cip,cbp->icb", v.left, r)
                         for v, r in zip(views, rs, strict=True))
        if columns.spec:
            if spec is None:
                spec = _total(jnp.einsum("cbp,cbp->cb", r, sw)
                              for r, sw in zip(rs, sws, strict=True))
            return jnp.concatenate([design[1:], spec[None]])
        return design[1:]

    # one step of iterative refinement with the direct residual, on the active columns
    beta = sol.beta + mv(inv, project(residuals(sol.beta, ks_of(sol.beta))))
    beta = jnp.where(sol.active, jnp.maximum(beta, 0.0), 0.0)
    ks = ks_of(beta)  # (3, B)
    rs = residuals(beta, ks)
    phi = _total(jnp.einsum("cbp,cbp->b", r, r) for r in rs)
    rdsw = _total(jnp.einsum("cbp,cbp->cb", r, dsw) for r, dsw in zip(rs, dsws, strict=True))
    # W ∂(model)/∂t = ks·W∂S/∂t: its projections from the pixel sums
    vm = ks * project(None, st.dcross, st.sds)
    ivm = mv(inv, vm)
    # φ' by the envelope theorem, -2 r·v at the optimal β.  β is optimal only to
    # rounding, and r·v then carries δβ·Mᵀv, which dominates when v lies nearly in the
    # span of M (a highlight that the colours almost absorb); subtracting
    # (Mᵀr)ᵀ(MᵀM)⁻¹(Mᵀv) = -δβ·Mᵀv removes that first-order error
    dphi = -2.0 * (jnp.sum(rdsw * ks, axis=0) - jnp.sum(project(rs) * ivm, axis=(0, 1)))
    vv = jnp.sum(ks ** 2 * st.dds, axis=0)
    d2phi = 2.0 * (vv - jnp.sum(vm * ivm, axis=(0, 1)))
    # dβ/dt = (MᵀM)⁻¹(e_s rdsw − Mᵀv): the last column of the inverse times rdsw
    dbeta = inv[:, -1] * rdsw - ivm if columns.spec else -ivm
    return _Linear(beta, dbeta, phi, dphi, d2phi)


def weighted_alpha(problem: Problem):
    """Weighted mean of the target alpha (kd.a), clipped at 0."""
    num = _total(jnp.einsum("p,p->", d.w[3] ** 2, d.y[3]) for d in problem)
    den = _total(jnp.einsum("p,p->", d.w[3], d.w[3]) for d in problem)
    return jnp.maximum(num / jnp.where(den > 0, den, 1.0), 0.0)


def assemble_vectors(x0, beta, n, kd_alpha, free_mask):
    """Batched (B, 16) vectors from β (3, B, 4) and n (B,): the vector's layout
    (:mod:`~phongfit._fit.params`) is ka, kd, ks each with its alpha, then n and ke, so it is
    placed by a transpose and two concatenations (not a scatter: a scatter is several
    kernels; nor one slice per entry: each would be a kernel)."""
    layout = np.concatenate([np.concatenate([P.LINEAR_INDEX.T[1:], [[P.KA_ALPHA], [P.KD_ALPHA],
                                                                   [P.KS_ALPHA]]], axis=1).ravel(),
                             [P.SHININESS], P.LINEAR_INDEX[:, 0]])
    assert np.array_equal(layout, np.arange(P.NUM_PARAMS))  # (static)
    B = n.shape[0]

    def scalar(i, value=None):  # (B,) entry i: ``value`` when given and free, else x0's
        return jnp.broadcast_to(value if value is not None and free_mask[i] else x0[i], (B,))

    alphas = jnp.stack([scalar(P.KA_ALPHA), scalar(P.KD_ALPHA, kd_alpha), scalar(P.KS_ALPHA)],
                       axis=-1)[..., None]  # (B, 3, 1)
    b = jnp.transpose(beta, (1, 2, 0))  # (B, 4, 3): (ke, ka, kd, ks) × channel
    rows = jnp.concatenate([b[:, 1:], alphas.astype(b.dtype)], axis=-1).reshape(B, 12)
    return jnp.concatenate([rows, scalar(P.SHININESS, n)[:, None].astype(b.dtype), b[:, 0]],
                           axis=-1)


def _grid_subset(d: Design) -> Design:
    """The pixels the coarse grid uses: all of them up to ``GRID_PIXELS``; else an even
    stride through them plus up to ``GRID_TOP`` pixels where some specular base exceeds
    ``GRID_TOP_BASE`` (the highlight cores, which decide large n; found by a
    fixed-size top-k, unused slots get weight 0).  Only the bracket comes from the
    grid; the refinement uses every pixel."""
    if d.num_pixels <= GRID_PIXELS or not d.has_specular:
        return d
    rest = GRID_PIXELS - GRID_TOP
    lit = (d.spec_weight > 0) & (d.spec_logb >= np.log(GRID_TOP_BASE))
    core = jnp.any(lit.reshape(lit.shape[0], d.num_pixels, d.spp), axis=(0, 2))
    # the first GRID_TOP core pixels: the largest keys P − p (one top-k kernel; a
    # ``nonzero`` compiles to a cumulative sum and a scatter, some twenty kernels)
    key = jnp.where(core, d.num_pixels - jnp.arange(d.num_pixels), 0).astype(jnp.float32)
    vals, top = jax.lax.top_k(key, GRID_TOP)
    valid = vals > 0
    idx = jnp.concatenate([top, jnp.asarray(np.linspace(0, d.num_pixels - 1, rest).astype(int))])
    keep = jnp.concatenate([valid, jnp.ones((rest,), bool)])
    samples = idx if d.spp == 1 else (idx[:, None] * d.spp + jnp.arange(d.spp)).reshape(-1)

    # (one gather per array: a gather of the arrays concatenated runs the solve ~3 %
    # slower on W1)
    def take(a, cols):
        return None if a is None else a[:, cols]

    return Design(y=take(d.y, idx), w=take(d.w, idx) * keep, ambient=take(d.ambient, idx),
                  diffuse=take(d.diffuse, idx), spec_weight=take(d.spec_weight, samples),
                  spec_logb=take(d.spec_logb, samples), spec_colour=d.spec_colour,
                  num_pixels=GRID_PIXELS, spp=d.spp)


def varpro_solve(problem: Problem, x0, free_idx: tuple[int, ...], opts: Options, starts: int,
            while_loop=jax.lax.while_loop):
    """``while_loop`` runs the Newton refinement (:mod:`~phongfit._fit.history` passes one
    that also records every iterate)."""
    dtype = problem[0].dtype
    x0 = x0.astype(dtype)
    free_mask = np.zeros(P.NUM_PARAMS, bool)
    free_mask[list(free_idx)] = True
    columns = Columns.of(free_mask)
    x_lin = x0[jnp.asarray(P.LINEAR_INDEX)]
    kd_alpha = weighted_alpha(problem)
    views, gram = _prepare(problem, x_lin, columns)
    ks_fixed = jnp.where(columns.free[:, 3], 0.0, x_lin[:, 3])

    alpha_cost = 0.5 * _total(jnp.einsum("p,p->", d.w[3], d.w[3] * (d.y[3] - kd_alpha) ** 2)
                           for d in problem)

    def finish(beta, n, phi, converged, it, evals):
        x = assemble_vectors(x0, beta, n, kd_alpha, free_mask)
        return SolveOutput(x, converged, it, 0.5 * phi + alpha_cost, evals)

    if not (free_mask[P.SHININESS] and any(d.has_specular for d in problem)):
        n = jnp.broadcast_to(x0[P.SHININESS], (1,))
        lin = _solve_linear(views, gram, n, x_lin, columns)  # (β is exact here)
        one = jnp.ones((starts,), jnp.int32)
        return finish(jnp.broadcast_to(_full(columns, x_lin, lin.beta), (3, starts, 4)),
                      jnp.broadcast_to(n, (starts,)), jnp.broadcast_to(lin.phi, (starts,)),
                      one.astype(bool), 0 * one, one)

    # 1. coarse grid: n = 0 and a log grid in t = log n; Gram-based costs on (at most
    #    GRID_PIXELS) pixels
    #    (static: NumPy constants)
    grid64 = np.linspace(np.log(GRID_MIN), np.log(GRID_MAX), opts.grid_size)
    grid = jnp.asarray(grid64.astype(dtype))
    grid_n = jnp.asarray(np.concatenate([[0.0], np.exp(grid64)]).astype(dtype))
    sub = [_grid_subset(d) for d in problem]
    sub_views, sub_gram = _prepare(tuple(sub), x_lin, columns)
    sws = [v.w[:, None] * v.design.specular(grid_n) for v in sub_views]
    costs = jnp.sum(_solve_nnls(sub_gram, _pixel_sums(sub_views, sws), ks_fixed, columns,
                                cost_only=True), axis=0)
    costs = jnp.where(jnp.isfinite(costs), costs, jnp.inf)
    inf = jnp.full((1,), jnp.inf, dtype)
    is_min = ((costs <= jnp.concatenate([inf, costs[:-1]]))
              & (costs <= jnp.concatenate([costs[1:], inf])))
    ranked = jnp.argsort(jnp.where(is_min, costs, jnp.inf))
    if starts > ranked.shape[0]:  # more starts than grid points (--multistart 34 > 33)
        ranked = jnp.concatenate([ranked, jnp.broadcast_to(ranked[0], (starts - ranked.shape[0],))])
    order = ranked[:starts]
    k = jnp.where(is_min[order], order, order[0])  # fewer minima than starts: repeat the best

    # 2. safeguarded Newton on φ'(t) = 0 in the brackets, batched over the starts; a start
    #    at the n = 0 grid point stays there (evaluated exactly, once)
    frozen = k == 0
    kk = jnp.maximum(k - 1, 0)  # index into `grid`
    step = np.asarray((grid64[1] - grid64[0]) * BRACKET_STEPS, dtype)
    t0 = grid[kk]
    lo = jnp.where(kk == 0, jnp.asarray(np.log(HARD_MIN), dtype), t0 - step)
    hi = jnp.where(kk == opts.grid_size - 1, jnp.asarray(np.log(HARD_MAX), dtype), t0 + step)
    tol = opts.rtol * jnp.maximum(1.0, jnp.abs(t0))
    # Precision-aware stop: φ is a sum of squares of residuals r = W(y − Mβ) whose terms
    # carry rounding errors ~ε|Wy|, so φ itself is uncertain by about
    # 2ε√(φ·Σ(Wy)²) + ε²Σ(Wy)² (Cauchy-Schwarz); once Newton's predicted decrease
    # φ'²/(2φ'') is below that, no step can reduce the objective at working precision.
    eps = 8.0 * jnp.finfo(dtype).eps  # (a margin for the summation order)
    yy_total = jnp.sum(gram[0, 0])
    # the test is made on φ, φ', φ'' over Σ(Wy)², which it is invariant to: φ'² and
    # φ·Σ(Wy)² themselves underflow (σ ≫ the signal) or overflow (σ ≪ it) in float32
    scale = jnp.where(yy_total > 0, yy_total, 1.0)

    def body(state):
        t, lo, hi, done, it, _, _ = state
        n = jnp.where(frozen, 0.0, jnp.exp(t))
        lin = _solve_linear(views, gram, n, x_lin, columns)
        dphi, d2phi = lin.dphi / scale, lin.d2phi / scale
        predicted = 0.5 * dphi ** 2 / jnp.where(d2phi > 0, d2phi, jnp.inf)
        floor = 2.0 * eps * jnp.sqrt(jnp.maximum(lin.phi, 0.0) / scale) + eps ** 2
        resolved = (lin.d2phi > 0) & (predicted <= floor)
        lo = jnp.where(lin.dphi < 0, t, lo)
        hi = jnp.where(lin.dphi > 0, t, hi)
        newton = t - lin.dphi / jnp.where(lin.d2phi > 0, lin.d2phi, 1.0)
        # a Newton step inside the bracket, or one within the tolerance (which the
        # bracket, updated to t itself, may exclude by rounding) is taken; else bisection
        ok = (lin.d2phi > 0) & (((newton >= lo) & (newton <= hi))
                                | (jnp.abs(newton - t) <= tol))
        t_new = jnp.where(ok, newton, 0.5 * (lo + hi))
        t_new = jnp.where((lin.dphi == 0) | done | frozen, t, t_new)
        it = it + (~done).astype(jnp.int32)
        # β at t_new to first order: the step is ≤ tol when a member stops, so the error
        # is O(tol²)
        beta = _full(columns, x_lin, jnp.maximum(lin.beta + lin.dbeta * (t_new - t), 0.0))
        done = done | frozen | (jnp.abs(t_new - t) <= tol) | resolved
        return t_new, lo, hi, done, it, beta, lin.phi

    def cond(state):
        return ~jnp.all(state[3]) & (jnp.max(state[4]) < opts.max_steps)

    init = (t0, lo, hi, jnp.zeros((starts,), bool), jnp.zeros((starts,), jnp.int32),
            jnp.zeros((3, starts, 4), dtype), jnp.zeros((starts,), dtype))
    t, _, _, done, it, beta, phi = while_loop(cond, body, init)
    n = jnp.where(frozen, 0.0, jnp.exp(t))
    return finish(beta, n, phi, done, it, it + opts.grid_size + 1)


# =========================================================================== generic solvers




def polish_colours(problem: Problem, x, x0, free_idx, opts: Options):
    """The exact projection of a generic solver's result: the free colours re-solved by
    bounded least squares at its shininess (:func:`_solve_linear`), kd.a as the weighted
    alpha mean.  Returns (x, converged) where converged is the first-order test of the
    bounded problem: the colours satisfy its KKT conditions by construction, and the
    Newton step in t = log n, |φ'/φ''|, must be within the solver's own step tolerance,
    atol + 10·rtol·max(1, |t|)."""
    free_mask = np.zeros(P.NUM_PARAMS, bool)
    free_mask[list(free_idx)] = True
    columns = Columns.of(free_mask)
    x_lin = x0[jnp.asarray(P.LINEAR_INDEX)]
    views, gram = _prepare(problem, x_lin, columns)
    n = x[P.SHININESS][None]
    lin = _solve_linear(views, gram, n, x_lin, columns)
    beta = _full(columns, x_lin, lin.beta)
    out = assemble_vectors(x, beta, n, weighted_alpha(problem), free_mask)[0]
    if free_mask[P.SHININESS] and any(d.has_specular for d in problem):
        step = jnp.abs(lin.dphi[0] / jnp.where(lin.d2phi[0] > 0, lin.d2phi[0], jnp.inf))
        t = jnp.log(jnp.maximum(n[0], jnp.finfo(n.dtype).tiny))
        ok = step <= opts.atol + 10.0 * opts.rtol * jnp.maximum(1.0, jnp.abs(t))
    else:
        ok = jnp.asarray(True)
    return out, ok


