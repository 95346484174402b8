r"""The generic solvers: adapters to optimistix, jaxopt and optax.

``"lm"``, ``"gauss-newton"``, ``"dogleg"``, ``"bfgs"`` (optimistix), ``"jaxopt-lm"``,
``"jaxopt-lbfgs"`` (jaxopt) and ``"adam"`` (optax, the baseline) work on :math:`\theta`
with colours :math:`\theta^2` and :math:`n = e^\theta`
(see :mod:`phongfit._fit.params`), on the residual vector (least-squares solvers) or
½ mean(r²) (minimisers; ½‖r‖² for optimistix BFGS), from ``x0``, local methods: they
find the minimum of the basin they start in (LM from OpenGL's default material,
ks = 0 and n = 0, ends in a wrong basin on Phong jade, varpro does not).  The least
squares ones solve their linear systems by normal equations + Cholesky (``lx.Normal``).
Then (``Options.polish``, on by default) the colours are re-solved exactly at the
solver's n by variable projection's bounded linear least squares
(:func:`~phongfit._fit.varpro.polish_colours`), and convergence is the
first-order test of the bounded problem, the Newton step |φ'/φ''| in log n within the
solver's step tolerance — the θ² tail towards true zeros is slow (see
:mod:`~phongfit._fit.params`).
Work-arounds: optimistix 0.1.0 starts its trust-region radius and dogleg norms in
float64 under ``jax_enable_x64`` and then fails on float32 problems; the subclasses
here start them in y's dtype.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable

import jax
import jax.numpy as jnp

from . import params as P
from .objective import Problem, cost, residual_vector
from .solver_api import Options
from .varpro import polish_colours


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
        import equinox as eqx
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


GENERIC: dict[str, Callable] = {
    "lm": _optimistix("lm"),
    "gauss-newton": _optimistix("gauss-newton"),
    "dogleg": _optimistix("dogleg"),
    "bfgs": _optimistix("bfgs"),
    "jaxopt-lm": _jaxopt_lm,
    "jaxopt-lbfgs": _jaxopt_lbfgs,
    "adam": _adam,
}


def generic_solve_one(name: str, problem: Problem, x0, free_idx, opts: Options, **loop):
    """One start of a generic solver (``loop``: the recording hook of :func:`varpro_solve`'s
    ``while_loop`` or optimistix's ``adjoint``, from :mod:`~phongfit._fit.history`)."""
    x0 = x0.astype(problem[0].dtype)
    theta, ok, steps, evals = GENERIC[name](problem, x0, free_idx, opts, **loop)
    x = P.x_from_theta(theta, x0, free_idx)
    if opts.polish:  # the first-order test of the bounded problem decides convergence
        x, ok = polish_colours(problem, x, x0, free_idx, opts)
    return x, ok, jnp.asarray(steps, jnp.int32), cost(problem, x), jnp.asarray(evals, jnp.int32)
