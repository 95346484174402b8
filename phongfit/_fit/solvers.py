r"""Solvers, selectable by name (:data:`SOLVERS`); each whole solve is one jitted call.

Every solver takes a :data:`~phongfit._fit.objective.Problem` (the views' designs), a
batch of starting vectors ``x0`` (B, 16) (B > 1 for multi-start, run under one
``jax.vmap``; jaxopt-lbfgs, whose line search batches badly, under ``lax.map``) and the
static indices of the free parameters, and returns a :class:`SolveOutput`.  Parameters
that are not free keep their ``x0`` values.  Unknown names raise
:class:`~phongfit.errors.InputError`.

``"varpro"`` — variable projection (the default)
-------------------------------------------------
For a fixed shininess the model is linear in the colours, channel by channel:
:math:`y_c \approx M_c(n)\,\beta_c` with :math:`M_c = [1, A_c, D_c, S_c(n)]` and
:math:`\beta_c = (k_{e,c}, k_{a,c}, k_{d,c}, k_{s,c}) \ge 0`, and :math:`k_{d,\alpha}` is
the weighted mean of the target alpha.  So

.. math:: \phi(t) = \min_{\beta \ge 0} \textstyle\sum_c \|W_c(y_c - M_c(e^t)\beta_c)\|^2

is a function of :math:`t = \log n` alone (the variable-projection functional).

1. *Bounded linear least squares.*  With at most four columns per channel the
   non-negative least-squares problem is solved exactly by enumerating the
   :math:`2^4 = 16` active sets: the unconstrained minimiser on each face (normal
   equations, Jacobi-scaled, augmented by the right-hand side and swept on the face —
   Gauss-Jordan elimination, which gives the inverse, the solution and its cost at once
   in a few small elementwise kernels), keeping the feasible one of lowest cost — the
   optimum lies in the relative interior of some face, where it is that face's
   unconstrained minimiser; among faces tied at rounding, the smallest.  Exact zeros are
   the active bounds.  One step of iterative refinement with
   the directly computed residual (not the Gram-based one) removes the
   :math:`\kappa(M)^2\epsilon` error of the normal equations, so float32 reaches ~3·10⁻⁷
   on W1.
2. *Global bracket.*  :math:`\phi` (Gram-based) at n = 0 and on a log grid of
   ``GRID_SIZE`` = 32 points for n in [0.1, 10⁴], all at once, on at most
   ``GRID_PIXELS`` pixels (an even stride plus the highlight cores).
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

``"lm"``, ``"gauss-newton"``, ``"dogleg"``, ``"bfgs"`` (optimistix), ``"jaxopt-lm"``,
``"jaxopt-lbfgs"`` (jaxopt), ``"adam"`` (optax, the baseline)
-------------------------------------------------------------------------------------
These work on :math:`\theta` with colours :math:`\theta^2` and :math:`n = e^\theta`
(see :mod:`phongfit._fit.params`), on the residual vector (least-squares solvers) or
½ mean(r²) (minimisers; ½‖r‖² for optimistix BFGS), from ``x0``, local methods: they
find the minimum of the basin they start in (LM from OpenGL's default material,
ks = 0 and n = 0, ends in a wrong basin on Phong jade, varpro does not).  The least
squares ones solve their linear systems by normal equations + Cholesky (``lx.Normal``).
Then (``Options.polish``, on by default) the colours are re-solved exactly at the
solver's n by the bounded linear least squares above, and convergence is the
first-order test of the bounded problem, the Newton step |φ'/φ''| in log n within the
solver's step tolerance — the θ² tail towards true zeros is slow (see
:mod:`~phongfit._fit.params`).
Work-arounds: optimistix 0.1.0 starts its trust-region radius and dogleg norms in
float64 under ``jax_enable_x64`` and then fails on float32 problems; the subclasses
here start them in y's dtype.

Measured on W1 (``benchmarks/README.md``: 256², gold, the published start), this
2-core CPU, JAX 0.10.2, ``python -m phongfit.benchmark.solvers``: wall time of the whole
``fit()`` after compilation (median and minimum of 7), the process CPU time (the
machine is shared with other jobs: CPU time is the steadier figure), compile = the
first call.  float32, with the final projection; the first six at load ≈ 1.3, the last
two at load 3–5 (their wall times are inflated ~2×):

==============  ================  =======  =======  ==============  =====  =====
solver          wall (min)        CPU      compile  max rel. error  steps  evals
==============  ================  =======  =======  ==============  =====  =====
varpro          32 ms (23 ms)     25 ms    8 s      3.4e-7          3      36
gauss-newton    69 ms (43 ms)     45 ms    6 s      4.0e-7          5      6
lm              66 ms (48 ms)     51 ms    6 s      4.0e-7          5      6
jaxopt-lm       64 ms (49 ms)     46 ms    7 s      2.7e-7          4      5
dogleg          120 ms (99 ms)    84 ms    8 s      4.0e-7          5      6
bfgs            177 ms (163 ms)   121 ms   6 s      1.7e-6          151    152
jaxopt-lbfgs    1.1 s (1.0 s)     0.48 s   18 s     2.4e-7          82     176
adam            4.0 s (3.4 s)     1.5 s    10 s     2.8e-7          273    273
==============  ================  =======  =======  ==============  =====  =====

Without the projection (``polish=False``) the errors are: gauss-newton and dogleg
1.7e-7, jaxopt-lm 1.8e-7, lm 2.6e-7, adam 1.8e-6, jaxopt-lbfgs 2.0e-5, bfgs 6.3e-5.
float64 (load 3–4): varpro 8e-16 in 80 ms wall / 45 ms CPU, gauss-newton 5e-16 in
270–400 ms, lm 1e-13 in 440–470 ms.  CPU breakdown of the varpro float32 fit: the
designs (shading terms) 4 ms, the information matrix twice (before and after) 2 × 4 ms,
the solve 13 ms (grid 5, three Newton steps 1.5 each), identification and uncertainty
1 ms.  The default is ``"varpro"``: the fastest, global in n (no start needed, so no
wrong basin), exact zeros, and one compiled program whatever the start.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from . import _aot
from . import params as P
from .nnls import nnls
from .objective import Design, Problem, cost, residual_vector

GRID_SIZE = 32
GRID_PIXELS = 8192  # the coarse grid uses at most this many pixels per view
GRID_TOP = 2048  # … of which up to this many in the highlight cores:
GRID_TOP_BASE = 0.99  # … pixels where some specular base (N·H or R·V) is at least this
BRACKET_STEPS = 2  # the refinement bracket: the best grid point ± this many grid steps
GRID_MIN, GRID_MAX = 0.1, 1e4  # shininess range of the coarse grid
HARD_MIN, HARD_MAX = 1e-3, 1e6  # how far the refinement may go beyond the grid's ends


class Options(NamedTuple):
    """Static solver options (hashable: part of the compilation key)."""

    max_steps: int = 100
    rtol: float = 1e-6
    atol: float = 1e-8
    grid_size: int = GRID_SIZE
    polish: bool = True  # generic solvers: finish with the exact bounded linear solve


def default_options(dtype, max_steps: int | None = None, tol: float | None = None,
                    solver: str = "varpro", polish: bool = True) -> Options:
    """Tolerances that reach the attainable accuracy of ``dtype``.

    ``rtol`` is relative (varpro: on t = log n, its only tolerance; generic solvers: on θ
    and the cost).
    The generic solvers' ``atol`` is an absolute tolerance on θ (colours are θ²): a
    coefficient whose truth is 0 approaches it as θ → 0 only linearly, so their loop
    stops once |Δθ| < atol (x ≲ atol²) and the final bounded linear solve
    (``polish``) puts such colours exactly at their bounded least-squares values.
    """
    f64 = jnp.dtype(dtype) == jnp.float64
    rtol = tol if tol is not None else (1e-10 if f64 else 1e-6)
    if solver == "varpro":
        atol = (1e-12 if f64 else 1e-8) if tol is None else tol * 1e-2
    else:
        atol = (1e-6 if f64 else 1e-4) if tol is None else float(np.sqrt(tol)) * 1e-1
    if max_steps is None:
        max_steps = {"adam": 3000, "jaxopt-lbfgs": 1000, "bfgs": 1000}.get(solver, 200)
    return Options(max_steps=int(max_steps), rtol=float(rtol), atol=float(atol),
                   polish=bool(polish))


class SolveOutput(NamedTuple):
    """Batched results: x (B, 16), converged (B,), iterations (B,), cost (B,) = ½‖r‖²,
    evaluations (B,) residual evaluations (Jacobians counted as one)."""

    x: jax.Array
    converged: jax.Array
    iterations: jax.Array
    cost: jax.Array
    evaluations: jax.Array


# =========================================================================== varpro

def mv4(A, v):
    """Batched small matrix–vector product (..., i, j) @ (..., j), unrolled over j
    (batched 4×4 ``dot``s run orders of magnitude slower than fused elementwise loops on
    XLA:CPU)."""
    out = A[..., :, 0] * v[..., 0:1]
    for j in range(1, A.shape[-1]):
        out = out + A[..., :, j] * v[..., j:j + 1]
    return out


class _View(NamedTuple):
    """One view inside variable projection: its design, ``cols`` = W·[1, A, D] (3, 3, P),
    ``yw`` = W·y' (3, P) with y' the target minus the fixed ke, ka, kd contributions, and
    ``w`` (3, P).  (Separate arrays, not slices of one: a slice feeding a product is a
    kernel of its own on XLA:CPU, inside the loop too.)"""

    design: Design
    cols: jax.Array
    yw: jax.Array
    w: jax.Array


class _Const(NamedTuple):
    """The n-independent block of the normal equations, summed over views."""

    G0: jax.Array  # (3, 3, 3)
    b0: jax.Array  # (3, 3)
    yy0: jax.Array  # (3,)


def _prepare(problem: Problem, x_lin, free_lin) -> tuple[list[_View], _Const]:
    fixed = jnp.where(free_lin, 0.0, x_lin)  # (3, 4)
    views, G0, b0, yy0 = [], 0.0, 0.0, 0.0
    for d in problem:
        w = d.w[:3]
        z = jnp.zeros_like(w)
        cols = [jnp.ones_like(w), z if d.ambient is None else d.ambient,
                z if d.diffuse is None else d.diffuse]
        y = d.y[:3] - fixed[:, 0:1] * cols[0] - fixed[:, 1:2] * cols[1] - fixed[:, 2:3] * cols[2]
        cw = w[:, None, :] * jnp.stack(cols, axis=1)  # (3, 3, P)
        yw = w * y
        G0 = G0 + jnp.einsum("cip,cjp->cij", cw, cw)
        b0 = b0 + jnp.einsum("cip,cp->ci", cw, yw)
        yy0 = yy0 + jnp.einsum("cp,cp->c", yw, yw)
        views.append(_View(d, cw, yw, w))
    return views, _Const(G0, b0, yy0)


def _stats(views: list[_View], const: _Const, sws, ks_fixed):
    """Normal equations G (3, B, 4, 4), b (3, B, 4), yy (3, B) given W·S(n) (3, B, P) per
    view, with the fixed ks (3,) moved to the right-hand side."""
    bs = sy = ss = 0.0
    for v, sw in zip(views, sws, strict=True):
        bs = bs + jnp.einsum("cbp,cjp->cbj", sw, v.cols)  # (3, B, 3): S·[1, A, D]
        sy = sy + jnp.einsum("cbp,cp->cb", sw, v.yw)
        ss = ss + jnp.einsum("cbp,cbp->cb", sw, sw)
    B = ss.shape[1]
    kf = ks_fixed[:, None]
    G0 = jnp.broadcast_to(const.G0[:, None], (3, B, 3, 3))
    G = jnp.concatenate([jnp.concatenate([G0, bs[..., :, None]], axis=-1),
                         jnp.concatenate([bs, ss[..., None]], axis=-1)[..., None, :]], axis=-2)
    b = jnp.concatenate([const.b0[:, None] - kf[..., None] * bs, (sy - kf * ss)[..., None]],
                        axis=-1)
    yy = const.yy0[:, None] - 2.0 * kf * sy + kf ** 2 * ss
    return G, b, yy


class _Linear(NamedTuple):
    beta: jax.Array  # (3, B, 4) the linear coefficients (fixed ones included)
    dbeta: jax.Array  # (3, B, 4) dβ/dt (0 on the inactive and fixed columns)
    phi: jax.Array  # (B,) direct-residual RGB cost ‖W r‖²
    dphi: jax.Array  # (B,) φ'(t), t = log n
    d2phi: jax.Array  # (B,) Kaufman's φ''(t)


def _solve_linear(views: list[_View], const: _Const, n, x_lin, free_lin) -> _Linear:
    r"""β(n) for a batch n (B,) by NNLS + one refinement step; φ, φ', φ'' and dβ/dt from
    direct residuals (see the module docstring), with
    :math:`d\beta/dt = (M^TW^2M)^{-1}(\partial_t M^T W^2 r - M^T W^2\,\partial_t M\,\beta)`
    on the active columns.

    Layout: channel first, (3, B, ...), so that the pixel contractions are batched
    matrix products."""
    ks_fixed = jnp.where(free_lin[:, 3], 0.0, x_lin[:, 3])
    free = free_lin[:, None, :]
    specs = [v.design.specular_and_dlog(n) for v in views]  # (3, B, P) each
    sws = [v.w[:, None] * s for v, (s, _) in zip(views, specs, strict=True)]
    G, b, yy = _stats(views, const, sws, ks_fixed)
    sol = nnls(G, b, yy, free)  # free columns only (fixed ones are 0)
    inv = sol.inverse

    def residuals(beta):
        ks = beta[..., 3:4] + ks_fixed[:, None, None]
        out = []
        for v, sw in zip(views, sws, strict=True):
            r = v.yw[:, None] - ks * sw
            for j in range(3):
                r = r - beta[..., j:j + 1] * v.cols[:, None, j]
            out.append(r)
        return out

    def project(rs):  # [M^T W r] (3, B, 4)
        return sum(jnp.concatenate([jnp.einsum("cbp,cjp->cbj", r, v.cols),
                                    jnp.einsum("cbp,cbp->cb", r, sw)[..., None]], axis=-1)
                   for v, sw, r in zip(views, sws, rs, strict=True))

    # one step of iterative refinement with the direct residual, on the active columns
    beta = sol.beta + mv4(inv, project(residuals(sol.beta)))
    beta = jnp.where(sol.active, jnp.maximum(beta, 0.0), 0.0)
    rs = residuals(beta)
    phi = sum(jnp.einsum("cbp,cbp->b", r, r) for r in rs)
    ks = beta[..., 3] + ks_fixed[:, None]  # (3, B)
    dsws = [v.w[:, None] * ds for v, (_, ds) in zip(views, specs, strict=True)]
    vs = [dsw * ks[..., None] for dsw in dsws]  # W ∂(model)/∂t
    rdsw = sum(jnp.einsum("cbp,cbp->cb", r, dsw) for r, dsw in zip(rs, dsws, strict=True))
    dphi = -2.0 * jnp.einsum("cb,cb->b", rdsw, ks)
    vv = sum(jnp.einsum("cbp,cbp->b", v, v) for v in vs)
    vm = project(vs)
    d2phi = 2.0 * (vv - jnp.sum(vm * mv4(inv, vm), axis=(0, 2)))
    e_s = jnp.asarray([0.0, 0.0, 0.0, 1.0], beta.dtype)
    dbeta = mv4(inv, rdsw[..., None] * e_s - vm)
    return _Linear(jnp.where(free, beta, x_lin[:, None, :]), jnp.where(free, dbeta, 0.0),
                   phi, dphi, d2phi)


def weighted_alpha(problem: Problem):
    """Weighted mean of the target alpha (kd.a), clipped at 0."""
    num = sum(jnp.einsum("p,p->", d.w[3] ** 2, d.y[3]) for d in problem)
    den = sum(jnp.einsum("p,p->", d.w[3], d.w[3]) for d in problem)
    return jnp.maximum(num / jnp.where(den > 0, den, 1.0), 0.0)


def assemble_vectors(x0, beta, n, kd_alpha, free_mask):
    """Batched (B, 16) vectors from β (3, B, 4) and n (B,)."""
    B = n.shape[0]
    x = jnp.broadcast_to(x0, (B, P.NUM_PARAMS))
    beta = jnp.swapaxes(beta, 0, 1).reshape(B, 12)
    x = x.at[:, jnp.asarray(P.LINEAR_INDEX.reshape(-1))].set(beta)
    if free_mask[P.SHININESS]:
        x = x.at[:, P.SHININESS].set(n)
    if free_mask[P.KD_ALPHA]:
        x = x.at[:, P.KD_ALPHA].set(kd_alpha)
    return x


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
    samples = (idx[:, None] * d.spp + jnp.arange(d.spp)).reshape(-1)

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
    free_lin = free_mask[P.LINEAR_INDEX]  # (static: NumPy)
    x_lin = x0[jnp.asarray(P.LINEAR_INDEX)]
    kd_alpha = weighted_alpha(problem)
    views, const = _prepare(problem, x_lin, free_lin)
    ks_fixed = jnp.where(free_lin[:, 3], 0.0, x_lin[:, 3])

    alpha_cost = 0.5 * sum(jnp.einsum("p,p->", d.w[3], d.w[3] * (d.y[3] - kd_alpha) ** 2)
                           for d in problem)

    def finish(beta, n, phi, converged, it, evals):
        x = assemble_vectors(x0, beta, n, kd_alpha, free_mask)
        return SolveOutput(x, converged, it, 0.5 * phi + alpha_cost, evals)

    if not (free_mask[P.SHININESS] and any(d.has_specular for d in problem)):
        n = jnp.broadcast_to(x0[P.SHININESS], (1,))
        lin = _solve_linear(views, const, n, x_lin, free_lin)  # (β is exact here)
        one = jnp.ones((starts,), jnp.int32)
        return finish(jnp.broadcast_to(lin.beta, (3, starts, 4)), jnp.broadcast_to(n, (starts,)),
                      jnp.broadcast_to(lin.phi, (starts,)), one.astype(bool), 0 * one, one)

    # 1. coarse grid: n = 0 and a log grid in t = log n; Gram-based costs on (at most
    #    GRID_PIXELS) pixels
    grid = jnp.linspace(np.log(GRID_MIN), np.log(GRID_MAX), opts.grid_size, dtype=dtype)
    grid_n = jnp.concatenate([jnp.zeros((1,), dtype), jnp.exp(grid)])
    sub = [_grid_subset(d) for d in problem]
    sub_views, sub_const = _prepare(tuple(sub), x_lin, free_lin)
    sws = [v.w[:, None] * v.design.specular(grid_n) for v in sub_views]
    G, b, yy = _stats(sub_views, sub_const, sws, ks_fixed)
    costs = jnp.sum(nnls(G, b, yy, free_lin[:, None, :]).cost, axis=0)
    costs = jnp.where(jnp.isfinite(costs), costs, jnp.inf)
    inf = jnp.full((1,), jnp.inf, dtype)
    is_min = ((costs <= jnp.concatenate([inf, costs[:-1]]))
              & (costs <= jnp.concatenate([costs[1:], inf])))
    order = jnp.argsort(jnp.where(is_min, costs, jnp.inf))[:starts]
    k = jnp.where(is_min[order], order, order[0])  # fewer minima than starts: repeat the best

    # 2. safeguarded Newton on φ'(t) = 0 in the brackets, batched over the starts; a start
    #    at the n = 0 grid point stays there (evaluated exactly, once)
    frozen = k == 0
    kk = jnp.maximum(k - 1, 0)  # index into `grid`
    step = (grid[1] - grid[0]) * BRACKET_STEPS
    t0 = grid[kk]
    lo = jnp.where(kk == 0, jnp.asarray(np.log(HARD_MIN), dtype), t0 - step)
    hi = jnp.where(kk == opts.grid_size - 1, jnp.asarray(np.log(HARD_MAX), dtype), t0 + step)
    tol = opts.rtol * jnp.maximum(1.0, jnp.abs(t0))
    # Precision-aware stop: φ is a sum of squares of residuals r = W(y − Mβ) whose terms
    # carry rounding errors ~ε|Wy|, so φ itself is uncertain by about
    # 2ε√(φ·Σ(Wy)²) + ε²Σ(Wy)² (Cauchy-Schwarz); once Newton's predicted decrease
    # φ'²/(2φ'') is below that, no step can reduce the objective at working precision.
    eps = 8.0 * jnp.finfo(dtype).eps  # (a margin for the summation order)
    yy_total = jnp.sum(const.yy0)

    def body(state):
        t, lo, hi, done, it, _, _ = state
        n = jnp.where(frozen, 0.0, jnp.exp(t))
        lin = _solve_linear(views, const, n, x_lin, free_lin)
        predicted = 0.5 * lin.dphi ** 2 / jnp.where(lin.d2phi > 0, lin.d2phi, jnp.inf)
        floor = 2.0 * eps * jnp.sqrt(jnp.maximum(lin.phi, 0.0) * yy_total) + eps ** 2 * yy_total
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
        beta = lin.beta + lin.dbeta * (t_new - t)[:, None]
        beta = jnp.where(free_lin[:, None, :], jnp.maximum(beta, 0.0), beta)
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


def _theta_residual(free_idx):
    def fn(theta, args):
        problem, x0 = args
        return residual_vector(problem, P.x_from_theta(theta, x0, free_idx))

    return fn


def _num_entries(problem: Problem) -> int:
    return sum(4 * d.num_pixels for d in problem)


def _theta_cost(free_idx, mean: bool = True):
    """The minimisers' objective: ½ mean(r²) (the mean, so that gradient tolerances do not
    depend on the image size), or ½‖r‖² (optimistix BFGS, whose Cauchy test on f uses
    ``atol``)."""
    def fn(theta, args):
        problem, x0 = args
        c = cost(problem, P.x_from_theta(theta, x0, free_idx))
        return c / _num_entries(problem) if mean else c

    return fn


def _gtol(opts: Options) -> float:
    """Gradient tolerance of the jaxopt/optax minimisers on ½ mean(r²) in θ: 10⁻²·rtol
    (its rounding floor is ~ε|y|/√m, below)."""
    return 1e-2 * opts.rtol


@functools.cache
def _trust_region_cls():
    """optimistix's ClassicalTrustRegion with its step size in the dtype of y.

    Work-around: optimistix 0.1.0 starts the trust-region radius as ``jnp.array(1.0)``,
    which is float64 under ``jax_enable_x64`` (that phongfit turns on), and the damped
    Newton operator of LM/dogleg then mixes float64 into a float32 solve (lineax rejects
    the structures).  This subclass starts it in y's dtype.
    """
    import optimistix as optx
    from optimistix._solver.trust_region import _TrustRegionState

    class TrustRegion(optx.ClassicalTrustRegion):
        def init(self, y, f_info_struct):
            dtype = jax.tree.leaves(y)[0].dtype
            return _TrustRegionState(step_size=jnp.array(1.0, dtype))

    return TrustRegion


@functools.cache
def _dogleg_descent_cls():
    """optimistix's DoglegDescent with its initial norms in the dtype of y (the same
    float64-under-x64 problem as :func:`_trust_region_cls`, in ``DoglegDescent.init``)."""
    import optimistix as optx
    from optimistix._solver.dogleg import _DoglegDescentState

    class DoglegDescent(optx.DoglegDescent):
        def init(self, y, f_info_struct):
            del f_info_struct
            zero = jnp.zeros((), jax.tree.leaves(y)[0].dtype)
            return _DoglegDescentState(newton=y, cauchy=y, newton_norm=zero,
                                       cauchy_norm=zero, result=optx.RESULTS.successful)

    return DoglegDescent


def _optimistix(kind: str):
    def run(problem, x0, free_idx, opts: Options, adjoint=None):
        """``adjoint``: optimistix's (default: its own); :mod:`~phongfit._fit.history`
        passes one whose loop records every iterate."""
        import lineax as lx
        import optimistix as optx

        theta0 = P.theta_from_x(x0, free_idx)
        args = (problem, x0)
        kw = {} if adjoint is None else {"adjoint": adjoint}
        if kind == "bfgs":
            solver = optx.BFGS(rtol=opts.rtol, atol=opts.atol)
            sol = optx.minimise(_theta_cost(free_idx, mean=False), solver, theta0, args,
                                max_steps=opts.max_steps, throw=False, **kw)
        else:
            # normal equations + Cholesky: the Jacobian is tall (m ≫ p) and well posed
            # once unidentifiable parameters are held (identify.py)
            linear_solver = lx.Normal(lx.Cholesky())
            if kind == "gauss-newton":
                solver = optx.GaussNewton(opts.rtol, opts.atol, linear_solver=linear_solver)
            else:
                cls = optx.LevenbergMarquardt if kind == "lm" else optx.Dogleg
                solver = cls(opts.rtol, opts.atol, linear_solver=linear_solver)
                solver = eqx.tree_at(lambda s: s.search, solver, _trust_region_cls()())
                if kind == "dogleg":
                    solver = eqx.tree_at(lambda s: s.descent, solver, _dogleg_descent_cls()(
                        linear_solver=linear_solver))
            sol = optx.least_squares(_theta_residual(free_idx), solver, theta0, args,
                                     max_steps=opts.max_steps, throw=False, **kw)
        if adjoint is not None:  # a recording adjoint returns its rows as the aux output
            adjoint.receive(sol.aux)
        steps = sol.stats["num_steps"]
        return sol.value, sol.result == optx.RESULTS.successful, steps, steps + 1

    return run


def _import_jaxopt():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "JAXopt is no longer maintained",
                                DeprecationWarning)
        import jaxopt
    return jaxopt


def _jaxopt_lm(problem, x0, free_idx, opts: Options):
    jaxopt = _import_jaxopt()
    res = _theta_residual(free_idx)
    solver = jaxopt.LevenbergMarquardt(
        residual_fun=lambda th, problem, x0: res(th, (problem, x0)), maxiter=opts.max_steps,
        stop_criterion="madsen-nielsen", xtol=opts.rtol,
        gtol=_gtol(opts) * _num_entries(problem), solver="cholesky", materialize_jac=True,
        implicit_diff=False)
    with warnings.catch_warnings():  # jaxopt's own float64 damping under x64
        warnings.filterwarnings("ignore", "scatter inputs have incompatible types",
                                FutureWarning)
        theta, state = solver.run(P.theta_from_x(x0, free_idx), problem, x0)
    it = state.iter_num
    return theta, it < opts.max_steps, it, it + 1


def _jaxopt_lbfgs(problem, x0, free_idx, opts: Options):
    jaxopt = _import_jaxopt()

    f = _theta_cost(free_idx)
    solver = jaxopt.LBFGS(fun=lambda th, problem, x0: f(th, (problem, x0)),
                          maxiter=opts.max_steps, tol=_gtol(opts), implicit_diff=False)
    theta, state = solver.run(P.theta_from_x(x0, free_idx), problem, x0)
    it = state.iter_num
    return theta, it < opts.max_steps, it, state.num_fun_eval


def _adam(problem, x0, free_idx, opts: Options, while_loop=jax.lax.while_loop):
    """Adam (the first-order baseline) on ½ mean(r²), learning rate 0.05 decaying to
    5·10⁻⁵ over ``max_steps``; stops early when max|∇| ≤ :func:`_gtol`.  (``while_loop``:
    as in :func:`varpro_solve`.)"""
    import optax

    f = _theta_cost(free_idx)
    schedule = optax.exponential_decay(0.05, transition_steps=opts.max_steps,
                                       decay_rate=1e-3)
    opt = optax.adam(schedule)
    theta0 = P.theta_from_x(x0, free_idx)
    grad = jax.grad(lambda th: f(th, (problem, x0)))
    gtol = _gtol(opts)

    def body(state):
        th, s, i, _ = state
        g = grad(th)
        upd, s = opt.update(g, s, th)
        return optax.apply_updates(th, upd), s, i + 1, jnp.max(jnp.abs(g))

    def cond(state):
        return (state[2] < opts.max_steps) & (state[3] > gtol)

    init = (theta0, opt.init(theta0), jnp.asarray(0, jnp.int32),
            jnp.asarray(jnp.inf, theta0.dtype))
    theta, _, steps, gmax = while_loop(cond, body, init)
    return theta, gmax <= gtol, steps, steps


_GENERIC: dict[str, Callable] = {
    "lm": _optimistix("lm"),
    "gauss-newton": _optimistix("gauss-newton"),
    "dogleg": _optimistix("dogleg"),
    "bfgs": _optimistix("bfgs"),
    "jaxopt-lm": _jaxopt_lm,
    "jaxopt-lbfgs": _jaxopt_lbfgs,
    "adam": _adam,
}


def polish_colours(problem: Problem, x, x0, free_idx, opts: Options):
    """The exact projection of a generic solver's result: the free colours re-solved by
    bounded least squares at its shininess (:func:`_solve_linear`), kd.a as the weighted
    alpha mean.  Returns (x, converged) where converged is the first-order test of the
    bounded problem: the colours satisfy its KKT conditions by construction, and the
    Newton step in t = log n, |φ'/φ''|, must be within the solver's own step tolerance,
    atol + 10·rtol·max(1, |t|)."""
    free_mask = np.zeros(P.NUM_PARAMS, bool)
    free_mask[list(free_idx)] = True
    free_lin = free_mask[P.LINEAR_INDEX]  # (static: NumPy)
    x_lin = x0[jnp.asarray(P.LINEAR_INDEX)]
    views, const = _prepare(problem, x_lin, free_lin)
    n = x[P.SHININESS][None]
    lin = _solve_linear(views, const, n, x_lin, free_lin)
    out = assemble_vectors(x, lin.beta, n, weighted_alpha(problem), free_mask)[0]
    if free_mask[P.SHININESS] and any(d.has_specular for d in problem):
        step = jnp.abs(lin.dphi[0] / jnp.where(lin.d2phi[0] > 0, lin.d2phi[0], jnp.inf))
        t = jnp.log(jnp.maximum(n[0], jnp.finfo(n.dtype).tiny))
        ok = step <= opts.atol + 10.0 * opts.rtol * jnp.maximum(1.0, jnp.abs(t))
    else:
        ok = jnp.asarray(True)
    return out, ok


def generic_solve_one(name: str, problem: Problem, x0, free_idx, opts: Options, **loop):
    """One start of a generic solver (``loop``: the recording hook of :func:`varpro_solve`'s
    ``while_loop`` or optimistix's ``adjoint``, from :mod:`~phongfit._fit.history`)."""
    x0 = x0.astype(problem[0].dtype)
    theta, ok, steps, evals = _GENERIC[name](problem, x0, free_idx, opts, **loop)
    x = P.x_from_theta(theta, x0, free_idx)
    if opts.polish:  # the first-order test of the bounded problem decides convergence
        x, ok = polish_colours(problem, x, x0, free_idx, opts)
    return x, ok, jnp.asarray(steps, jnp.int32), cost(problem, x), jnp.asarray(evals, jnp.int32)


# =========================================================================== registry

# vmapped, jaxopt's zoom line search runs orders of magnitude slower (its nested loops and
# conditionals batch badly): its starts run one after the other instead
_SEQUENTIAL = frozenset({"jaxopt-lbfgs"})

SOLVERS: tuple[str, ...] = ("varpro", "lm", "gauss-newton", "dogleg", "bfgs", "jaxopt-lm",
                            "jaxopt-lbfgs", "adam")
DEFAULT_SOLVER = "varpro"


def check_solver(name: str) -> str:
    key = str(name).strip().lower()
    if key not in SOLVERS:
        raise InputError(f"unknown solver {name!r} (expected one of {', '.join(SOLVERS)})")
    return key


@functools.lru_cache(maxsize=128)
def compiled_solver(name: str, free_idx: tuple[int, ...], opts: Options):
    """A jitted ``(problem, x0s (B, 16)) → SolveOutput`` for solver ``name``."""
    name = check_solver(name)
    if name == "varpro":
        def run(problem, x0s):
            return varpro_solve(problem, x0s[0], free_idx, opts, x0s.shape[0])
    else:
        def run(problem, x0s):
            def one(x0):
                return generic_solve_one(name, problem, x0, free_idx, opts)

            if x0s.shape[0] == 1:
                out = jax.tree.map(lambda a: a[None], one(x0s[0]))
            elif name in _SEQUENTIAL:
                out = jax.lax.map(one, x0s)
            else:
                out = jax.vmap(one)(x0s)
            return SolveOutput(*out)
    return jax.jit(run)


def solve(name: str, problem: Problem, x0s, free_idx, opts: Options) -> SolveOutput:
    """Run solver ``name`` on ``problem`` from the starts ``x0s`` (B, 16) (compiled ahead
    of time once per solver, free set, options and problem shapes)."""
    key = (check_solver(name), tuple(int(i) for i in free_idx), opts)
    fn = compiled_solver(*key)
    # (x0s converted on the host: an eager conversion compiles a program of its own)
    return _aot.call(("solve", *key), fn, problem, np.asarray(x0s, problem[0].dtype))
