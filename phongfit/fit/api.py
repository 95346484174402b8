r"""``fit()``: recover a material from one or several images of known scenes.

Pipeline (each step its own module):

1. :mod:`~phongfit.fit.objective` — views → per-view designs: fitted pixels, weights
   (noise, saturation), the material-independent shading terms, computed once;
2. :mod:`~phongfit.fit.identify` — at a probe of the start, which parameters the images
   can constrain (the candidates are ``free`` or all);
3. :mod:`~phongfit.fit.solvers` — one compiled solve (all starts vmapped);
4. identification again at the solution (a parameter that lost its influence there —
   ks → 0 makes n irrelevant, a fitted n that hides every highlight makes ks irrelevant —
   is held at its start and the fit repeated until nothing more is lost);
5. :mod:`~phongfit.fit.uncertainty` — standard errors, correlations, condition number.

Start: ``start`` (a Material or a table name); by default the first view's scene
material when the scene names or sets one, else :data:`NEUTRAL_START` (OpenGL's own
defaults have ks = 0 and n = 0, a degenerate start for the shininess).
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._version import __version__
from .._x64 import scoped
from ..errors import InputError
from ..scene import Material, Scene
from . import _aot
from . import params as P
from .adequacy import P_VALUE_LIMIT, assess
from .identify import Identification, identify
from .jacobian import Information, information
from .objective import View, as_views, build_problem, censor_vertex_clamp
from .result import FitResult, per_field_bool, per_field_optional
from .solvers import Options, SolveOutput, check_solver, default_options, solve
from .uncertainty import Uncertainty, gauss_newton

NEUTRAL_START = Material(
    ambient=np.array([0.1, 0.1, 0.1, 1.0]), diffuse=np.array([0.5, 0.5, 0.5, 1.0]),
    specular=np.array([0.5, 0.5, 0.5, 1.0]), shininess=np.array(10.0), emission=np.zeros(3))
"""The default start when no material is given: mid-grey diffuse and specular, n = 10."""

FLOAT32_CONDITION_LIMIT = 1e3
"""κ of the scaled Jacobian above which a float32 fit is refined in float64: the normal
equations lose κ²·ε₃₂ ≈ 0.1 of relative accuracy there."""

MULTISTART_SPREAD = 0.5  # generic solvers: extra starts are start·(1 + 0.5u), u ~ U(−1, 1)


@functools.cache
def _opengl_default() -> np.ndarray:
    """The vector of ``Material()`` (OpenGL's default material)."""
    return P.to_vector(Material())


def start_vector(start, views: list[View]) -> np.ndarray:
    if start is None:
        scene = views[0].scene
        mat = scene.material
        if scene.material_name is None and np.allclose(P.to_vector(mat), _opengl_default()):
            mat = NEUTRAL_START
    elif isinstance(start, str):
        from ..material import get_material

        mat = get_material(start)
    elif isinstance(start, Material):
        mat = start
    else:
        raise InputError(f"start: expected a Material or a material name, got "
                         f"{type(start).__name__}")
    x0 = P.to_vector(mat)
    if not np.all(np.isfinite(x0)) or np.any(x0 < 0):
        raise InputError("start: material values must be finite and non-negative")
    return x0


def probe_point(x0: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """The start, with what would hide a parameter's influence there made generic: a free
    n is probed at 1 (b¹: every lit pixel shows specular light), ks = 0 at 0.5."""
    x = x0.copy()
    ks = list(P.KS)
    x[ks] = np.where(x[ks] > 0, x[ks], 0.5)
    if cand[P.SHININESS]:
        x[P.SHININESS] = 1.0
    return x


def _starts(x0: np.ndarray, free_idx: tuple[int, ...], count: int, seed: int) -> np.ndarray:
    """count starts: x0 and x0·(1 + 0.5u) perturbations of the free parameters."""
    xs = np.repeat(x0[None], count, axis=0)
    if count > 1:
        rng = np.random.default_rng(seed)
        idx = np.asarray(free_idx, int)
        u = rng.uniform(-1.0, 1.0, (count - 1, idx.size))
        base = np.where(x0[idx] > 0, x0[idx], 0.1)
        xs[1:, idx] = base * (1.0 + MULTISTART_SPREAD * u)
    return xs


def _multistart_record(out, best: int, free_idx, dtype) -> dict:
    x = np.asarray(out.x, float)
    conv = np.asarray(out.converged, bool)
    idx = np.asarray(free_idx, int)
    ref = x[best, idx]
    tol = 1e-4 if dtype == "float32" else 1e-6
    diff = np.abs(x[:, idx] - ref) / np.maximum(np.abs(ref), 1e-6)
    same = np.all(diff <= tol, axis=1)
    return {
        "starts": int(x.shape[0]),
        "converged": [bool(c) for c in conv],
        "cost": [float(c) for c in np.asarray(out.cost)],
        "same_solution": [bool(s) for s in same],
        "agree": bool(np.all(same[conv])) if conv.any() else False,
        "max_relative_spread": float(diff[conv].max()) if conv.any() else float("nan"),
    }


@scoped
def fit(target, scene: Scene | None = None, *, model: str | None = None,
        solver: str = "varpro", free: Sequence[str] | str | None = None,
        dtype: str = "float32", start: Material | str | None = None,
        noise_sigma: float | None = None, multistart: int = 0,
        max_steps: int | None = None, tol: float | None = None, seed: int = 0,
        polish: bool = True, preset: str | None = None, history: bool = False) -> FitResult:
    """Fit one material to one or several views.

    Args:
        target: a :class:`View`, a list of them, a ``(target, scene)`` pair, or the target
            image itself with ``scene``.
        scene: the scene of a single target image.
        model: "blinn-phong" or "phong" for every view (default: each scene's).
        solver: one of :data:`~phongfit.fit.solvers.SOLVERS` (default "varpro").
        free: parameter names or groups that may be fitted (default all); the
            unidentifiable ones among them are held anyway (see ``FitResult.reasons``).
        dtype: "float32" (default) or "float64".
        start: the starting material (a Material or a table name).
        noise_sigma: the targets' noise σ (linear units) for views without their own
            ``sigma``; by default it is estimated from the residual (or, for quantised
            targets, is the quantisation noise).
        multistart: number of starts (0 or 1: one).  Generic solvers start from
            ``start·(1 + 0.5u)``; varpro refines from that many of its grid's best local
            minima.  All starts run in one vmapped call; the best is returned.
        max_steps, tol: solver budget and relative tolerance (default per dtype).
        seed: of the multi-start perturbations.
        polish: generic solvers only: finish with the exact bounded linear solve of the
            colours at the solver's shininess (see :mod:`~phongfit.fit.solvers`); False
            returns the raw solver result (for solver comparisons).
        preset: "fast", "balanced" or "accurate" (:mod:`~phongfit.fit.presets`, measured
            in ``experiments/speed_accuracy.py``): sets the solver, dtype, tolerance, step
            budget and the share of pixels fitted; do not combine with those arguments.
        history: record every iterate the solver takes (:mod:`~phongfit.fit.history`)
            into ``FitResult.history``; one start only, not for the jaxopt solvers.

    Raises:
        InputError: bad image (size, NaN/Inf, no visible pixel), scene without lights,
            unknown solver, model or parameter name, bad dtype or start.
    """
    t_begin = time.perf_counter()
    compile_before = _aot.COMPILE_SECONDS[0]
    if preset is not None:
        from .presets import apply_preset

        given = [name for name, value, default in (
            ("solver", solver, "varpro"), ("dtype", dtype, "float32"), ("tol", tol, None),
            ("max_steps", max_steps, None)) if value != default]
        if given:
            raise InputError(f"preset {preset!r} sets the solver, dtype, tol and max_steps; "
                             f"do not also give {', '.join(given)}")
        target, kw = apply_preset(as_views(target, scene), preset, seed=seed, model=model)
        scene = None
        solver, dtype, tol, max_steps = kw["solver"], kw["dtype"], kw["tol"], kw["max_steps"]
    settings = FitSettings.make(solver, free, dtype, noise_sigma, multistart, max_steps, tol,
                                seed, polish, model)
    if history:
        from .history import check_history

        check_history(settings.solver, settings.count)
    views = settings.with_sigma(as_views(target, scene))
    x0 = start_vector(start, views)
    from ..limits import check_fit_memory

    check_fit_memory(views, settings.dtype, settings.count)
    budget = (max_steps, tol, polish)
    result, chain = _fit_pipeline(settings, views, x0, model, budget, history)
    if any(getattr(v, "lossy", None) is not None for v in views):
        from .lossy import correct_lossy_bias  # the codec's bias (a lossy target)

        result = correct_lossy_bias(
            result, views, lambda vs, x: _fit_pipeline(settings, vs, x, model, budget)[0],
            model=model, seed=settings.seed)
        chain[-1] = result
    if history:
        result = dataclasses.replace(result, history=_chained_history(chain))
    elapsed = time.perf_counter() - t_begin
    compile_s = _aot.COMPILE_SECONDS[0] - compile_before
    return dataclasses.replace(result, time_s=max(elapsed - compile_s, 0.0), compile_s=compile_s)


def _fit_pipeline(settings: FitSettings, views: list[View], x0: np.ndarray, model,
                  budget: tuple, history: bool = False) -> tuple[FitResult, list[FitResult]]:
    """The fit of ``views`` from x0 (its refit with residual noise, its float64
    refinement) and the chain of fits that led to it; ``budget`` = (max_steps, tol,
    polish) as given to :func:`fit` (for the float64 refinement's options)."""
    max_steps, tol, polish = budget
    result = fit_once(settings, views, x0, model, history)
    chain = [result]  # the fits that led to the returned result (for its history)
    if result.model_adequate is False and result.noise_sigma_source == "estimated":
        result = _refit_with_residual_noise(settings, views, result, model, history)
        if result is not chain[-1]:
            chain.append(result)
    ill_conditioned = not result.condition_number <= FLOAT32_CONDITION_LIMIT
    if settings.dtype == "float32" and (not result.converged or ill_conditioned
                                        or result.extra.get("lost_after_solve")):
        # float32 stagnated, the solution removed parameters (ks → 0 hides n, …), or the
        # problem is too ill-conditioned for float32 to resolve (κ² ε₃₂ ≳ 0.1: a flat-shaded
        # cube's few face colours): refine in float64 from it, so the verdict is not that of
        # a float32 rounding floor
        refined = fit_once(dataclasses.replace(settings, dtype="float64", options=(
            default_options(jnp.float64, max_steps, tol, settings.solver, polish))),
            views, np.asarray(result.x, float), model, history)
        if refined.converged or not result.converged:
            result = dataclasses.replace(refined, extra={
                **refined.extra, "refined": "float64 (the float32 fit "
                + ("did not converge: " + str(result.convergence_reason) if not result.converged
                   else "removed parameters at its solution"
                   if result.extra.get("lost_after_solve") else
                   f"was ill-conditioned: condition number {result.condition_number:.3g} > "
                   f"{FLOAT32_CONDITION_LIMIT:g}") + ")"})
            chain.append(result)
    return result, chain


def _refit_with_residual_noise(settings: FitSettings, views: list[View], first: FitResult,
                               model, history: bool = False) -> FitResult:
    r"""Quantised targets whose residual is above the quantisation noise: the noise per
    entry is :math:`\sigma_i^2 = \sigma_{q,i}^2 + \tau^2` (quantisation plus a uniform
    excess estimated from the residual, :math:`\tau^2 = \max(0, \sum_i (r_i^2 -
    \sigma_{q,i}^2)/(m - p))`), not the quantisation noise scaled: dark sRGB codes are
    narrow but carry the same sensor noise.  The fit is repeated with those weights (so
    the estimates are efficient and the standard errors right); the adequacy verdict
    stays the first fit's, against the noise it assumed."""
    from .objective import quantisation_width

    problem, infos = build_problem(views, model, settings.dtype)
    x = np.asarray(first.x, float)
    excess, m = 0.0, 0
    for d in problem:
        w = np.asarray(d.w, float)
        used = w > 0
        r = np.asarray(d.rgba(x) - d.y, float)
        excess += float(np.sum(np.where(used, r ** 2 - 1.0 / np.where(used, w, 1.0) ** 2, 0.0)))
        m += int(used.sum())
    dof = m - sum(v is not None for v in _flat_stderr(first))
    tau2 = max(excess / max(dof, 1), 0.0)
    if not (tau2 > 0 and all(v.quantization_step is not None and v.sigma is None
                             for v in views)):
        return first
    noisy = []
    for v in views:
        target = np.asarray(v.target, float)
        if target.shape[2] == 3:
            target = np.concatenate([target, np.ones(target.shape[:2] + (1,))], axis=2)
        sq = quantisation_width(target, float(v.quantization_step), v.encoding) / np.sqrt(12)
        noisy.append(dataclasses.replace(v, sigma=np.sqrt(sq ** 2 + tau2)))
    second = fit_once(settings, noisy, x, model, history)
    area = float(second.extra.get("correlation_area", 1.0))  # σ came from the residual
    scale = np.sqrt(max(area, 1.0))
    stderr = {k: (None if v is None else v * scale) if not isinstance(v, list)
              else [None if e is None else e * scale for e in v]
              for k, v in second.stderr.items()}
    return dataclasses.replace(
        second, noise_sigma_source="estimated", stderr=stderr, model_adequate=first.model_adequate,
        residual_to_noise=first.residual_to_noise, adequacy=first.adequacy,
        extra={**second.extra, "noise_excess_sigma": float(np.sqrt(tau2))})


def _flat_stderr(r: FitResult) -> list:
    from .result import flat_fields

    return flat_fields(r.stderr)


def fit_once(settings: FitSettings, views: list[View], x0: np.ndarray, model,
              history: bool = False) -> FitResult:
    """One fit at ``settings.dtype``: identify, solve, re-identify at the solution (see the
    module docstring); a generic solver's solution is checked against variable
    projection's global search before its parameters are held."""
    problem, infos = build_problem(views, model, settings.dtype)
    cand = settings.candidates
    if any(i.vertex_clamp is not None for i in infos):
        problem, infos = settle_vertex_clamp(settings, problem, infos, x0, cand)

    # identification before the fit, at a probe of the start
    probe = probe_point(x0, cand)
    ident = identify_at(information(problem, probe), probe, infos, cand)
    rounds = 0
    reason = None
    lost_any = False
    recorded = []  # (round, history) when history is asked for
    while True:
        args = (settings.solver, problem, settings.starts(x0, ident.free_idx), ident.free_idx,
                settings.options)
        if history:
            from .history import solve_with_history

            out, rows = solve_with_history(*args)
            recorded.append((rounds, rows))
        else:
            out = solve(*args)
        best = best_start(out)
        x = np.asarray(out.x[best], float)
        info = information(problem, x)
        post = identify_at(info, x, infos, ident.free)
        lost = bool((ident.free & ~post.free).any())
        if settings.solver != "varpro" and (lost or bool(np.asarray(out.converged)[best])):
            reason = _lower_minimum(problem, x, float(np.asarray(out.cost)[best]),
                                    ident.free_idx, settings)
            if reason is not None:  # a local minimum: its verdicts are not the images'
                post = ident
                break
        if not lost or rounds >= P.NUM_PARAMS:
            break  # nothing lost (the free set shrinks every round, so this ends)
        lost_any = True
        rounds += 1
        ident = merge_identification(ident, post)
    jax.block_until_ready(out)
    result = make_result(settings, views, infos,
                         jax.tree.map(lambda a: np.asarray(a)[best], out),
                         out if settings.count > 1 else None, best, x, info,
                         merge_identification(ident, post), rounds, time_s=0.0, compile_s=0.0,
                         reason=reason, extra={"lost_after_solve": lost_any},
                         area=_correlation_area(problem, infos, views, x))
    return dataclasses.replace(result, history=history_record(recorded)) if history else result


def history_record(recorded) -> dict:
    """FIT.json's ``history``: one entry per recorded iterate of every fitting round (a
    round repeats the fit with fewer free parameters, see the module docstring)."""
    from .history import KINDS

    rows = []
    for rnd, h in recorded:
        for k, (kind, loss, x) in enumerate(zip(h["kind"], h["loss"], h["x"], strict=True)):
            rows.append({"round": rnd, "step": k, "kind": kind,
                         "loss": loss if np.isfinite(loss) else None,
                         "x": [float(v) for v in x]})
    return {"parameters": list(P.NAMES), "kinds": list(KINDS),
            "loss": "½‖W(model − target)‖² over the fitted entries (the solver's objective)",
            "iterations": rows}


def _chained_history(results: list[FitResult]) -> dict | None:
    """The histories of the fits that led to the returned result (a first fit, then its
    refit with residual noise and/or its float64 refinement), one after the other with
    their rounds numbered on."""
    parts = [r.history for r in results if r.history is not None]
    if not parts:
        return None
    rows, offset = [], 0
    for h in parts:
        rows += [{**row, "round": row["round"] + offset} for row in h["iterations"]]
        offset = 1 + max((row["round"] for row in rows), default=-1)
    return {**parts[-1], "iterations": rows}


def _correlation_area(problem, infos, views: list[View], x: np.ndarray) -> float:
    """The residual's correlation area (:func:`~phongfit.fit.uncertainty.correlation_area`),
    the largest over the views."""
    from .uncertainty import correlation_area

    area = 1.0
    for d, info, v in zip(problem, infos, views, strict=True):
        w = np.asarray(d.w[:3], float)
        r = np.where(w > 0, np.asarray(d.residual(x)[:3], float), np.nan)
        area = max(area, correlation_area(r, info.pixel_index, v.scene.image.width,
                                          v.scene.image.height))
    return area


def _lower_minimum(problem, x: np.ndarray, cost: float, free_idx, settings) -> str | None:
    """Why a generic (local) solver's solution is not the minimum, or None: variable
    projection (global in n, exact in the colours) on the same free set reaching a cost
    lower beyond rounding."""
    opts = default_options(jnp.dtype(settings.dtype), None, None, "varpro")
    ref = solve("varpro", problem, x[None], free_idx, opts)
    ref_cost = float(np.asarray(ref.cost)[0])
    eps = float(jnp.finfo(jnp.dtype(settings.dtype)).eps)
    floor = 64.0 * eps * eps * float(sum(np.sum(np.square(np.asarray(d.w) * np.asarray(d.y)))
                                         for d in problem))
    x_ref = np.asarray(ref.x, float)[0]
    idx = np.asarray(free_idx, int)
    apart = np.max(np.abs(x[idx] - x_ref[idx]) / np.maximum(np.abs(x_ref[idx]), 1e-3),
                   initial=0.0)
    # a different solution (not the same one to the local solver's tolerance) of a lower
    # cost (beyond rounding)
    if not np.isfinite(cost) or (apart > 1e-2 and ref_cost < cost * (1.0 - 1e-3) - floor):
        n_ref = float(x_ref[P.SHININESS])
        return (f"local minimum: the cost {cost:.3g} is above {ref_cost:.3g}, reached at "
                f"shininess {n_ref:.4g} by variable projection (use --solver varpro or "
                "--multistart)")
    return None


MIN_NOISE_SIGMA, MAX_NOISE_SIGMA = 1e-15, 1e15  # beyond: no image's noise (1/σ² overflows)
MAX_STEPS = 1_000_000
MAX_STARTS = 10_000


def _checked_number(name: str, value, *, lo: float, hi: float, open_lo: bool = False,
                    open_hi: bool = False) -> float | None:
    """``value`` as a float in [lo, hi] (open ends as flagged); None stays None."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(f"{name}: expected a number, got {type(value).__name__}")
    try:
        v = float(value)
    except OverflowError:
        v = float("inf")
    ok = np.isfinite(v) and (v > lo if open_lo else v >= lo) and (v < hi if open_hi else v <= hi)
    if not ok:
        lo_s, hi_s = ("(" if open_lo else "[") + f"{lo:g}", f"{hi:g}" + (")" if open_hi else "]")
        raise InputError(f"{name}: must be a finite number in {lo_s}, {hi_s}, got {value!r}")
    return v


def _checked_int(name: str, value, lo: int, hi: int) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputError(f"{name}: expected an integer, got {value!r}")
    if not lo <= int(value) <= hi:
        raise InputError(f"{name}: must be between {lo} and {hi}, got {value}")
    return int(value)


@dataclasses.dataclass(frozen=True)
class FitSettings:
    """The validated options of a fit (shared by :func:`fit` and
    :func:`~phongfit.fit.batch.fit_batch`)."""

    solver: str
    candidates: np.ndarray  # (16,) bool: the parameters that may be fitted
    dtype: str
    noise_sigma: float | None
    count: int  # starts
    seed: int
    options: Options
    model: str | None

    @classmethod
    def make(cls, solver, free, dtype, noise_sigma, multistart, max_steps, tol, seed, polish,
             model) -> FitSettings:
        name = check_solver(solver)
        if not isinstance(dtype, str) or dtype not in ("float32", "float64"):
            raise InputError(f"dtype: expected 'float32' or 'float64', got {dtype!r}")
        if model is not None:
            from ..scene import MODELS

            if not isinstance(model, str) or model not in MODELS:
                raise InputError(f"model: expected one of {', '.join(MODELS)}, got {model!r}")
        noise_sigma = _checked_number("noise_sigma", noise_sigma, lo=MIN_NOISE_SIGMA,
                                      hi=MAX_NOISE_SIGMA)
        tol = _checked_number("tol", tol, lo=0.0, hi=1.0, open_lo=True, open_hi=True)
        max_steps = _checked_int("max_steps", max_steps, 1, MAX_STEPS)
        multistart = _checked_int("multistart", multistart, 0, MAX_STARTS)
        seed = _checked_int("seed", seed, 0, 2**63 - 1)
        if free is None:
            cand = np.ones(P.NUM_PARAMS, bool)
        else:
            names = [free] if isinstance(free, str) else list(free)
            if not all(isinstance(n, str) for n in names):
                raise InputError("free: expected parameter names (strings)")
            names = [n.strip() for n in names if n.strip()]
            if not names:
                raise InputError("free: no parameter names given")
            cand = P.mask_of(names)
        opts = default_options(jnp.dtype(dtype), max_steps, tol, name, polish)
        return cls(name, cand, dtype, noise_sigma, max(1, multistart), seed, opts, model)

    def with_sigma(self, views: list[View]) -> list[View]:
        """``views`` with the default noise σ given to those without their own."""
        if self.noise_sigma is None:
            return views
        return [v if v.sigma is not None else dataclasses.replace(v, sigma=self.noise_sigma)
                for v in views]

    def starts(self, x0: np.ndarray, free_idx: tuple[int, ...]) -> np.ndarray:
        return _starts(x0, free_idx, self.count, self.seed)


def identify_at(info: Information, x: np.ndarray, infos, candidates) -> Identification:
    """:func:`identify` from an :class:`Information` (one item's, NumPy or device)."""
    return identify(np.asarray(info.F), x, infos, candidates=candidates,
                    max_specular=float(np.max(np.asarray(info.max_specular))))


def best_start(out: SolveOutput) -> int:
    """The converged start of lowest cost (the lowest cost when none converged)."""
    cost = np.asarray(out.cost, float)
    conv = np.asarray(out.converged, bool)
    return int(np.argmin(np.where(conv, cost, np.inf))) if conv.any() else int(np.argmin(cost))


def make_result(settings: FitSettings, views: list[View], infos, row: SolveOutput,
                starts: SolveOutput | None, best: int, x: np.ndarray, info: Information,
                final: Identification, rounds: int, *, time_s: float, compile_s: float,
                extra: dict | None = None, unc: Uncertainty | None = None,
                reason: str | None = None, area: float = 1.0) -> FitResult:
    """The :class:`FitResult` of a solved fit: ``row`` is the best start's output,
    ``starts`` every start's (multi-start only), ``info`` the information at ``x``,
    ``unc`` its uncertainty when already computed (a batch computes them together),
    ``reason`` why it is not converged when the caller knows better than the solver."""
    sigma_known = all(i.sigma_known for i in infos)
    given = any(v.sigma is not None for v in views)
    if unc is None:
        unc = gauss_newton(np.asarray(info.F), final.free, x, rss=float(info.rss),
                           entries=int(info.entries), inv_w2=float(info.inv_w2),
                           sigma_known=sigma_known, at_least_known=sigma_known and not given)
    source = ("estimated" if not sigma_known else "given" if given else "quantisation")
    if area > 1.0 and not given:
        # σ not given: the residual is the noise model, and its spatial correlation
        # inflates the variance of the estimates by the correlation area
        unc = dataclasses.replace(unc, stderr=unc.stderr * np.sqrt(area),
                                  covariance=unc.covariance * area)
    if sigma_known and not given and unc.noise_sigma > np.sqrt(float(info.inv_w2)
                                                              / max(int(info.entries), 1)):
        source = "estimated"  # the residual is above the quantisation noise
    rms = float(np.sqrt(float(info.rss_unweighted) / max(int(info.entries), 1)))
    adequacy = assess(float(info.rss), int(unc.dof), sigma_known)
    converged = bool(row.converged) and reason is None
    finite = bool(np.all(np.isfinite(x)) and np.isfinite(float(info.rss)) and np.isfinite(rms))
    if not finite:
        converged = False
        reason = ("non-finite result: the fit produced NaN or Inf (values beyond the "
                  f"{settings.dtype} range?)")
    elif not converged and reason is None:
        if int(row.iterations) >= settings.options.max_steps:
            reason = (f"step budget exhausted: {int(row.iterations)} iterations "
                      f"(max_steps = {settings.options.max_steps}) without meeting the "
                      "tolerance")
        else:
            reason = f"{settings.solver} stopped without meeting its tolerance"
    return FitResult(
        material=P.to_material(x), x=x,
        stderr=per_field_optional(unc.stderr, final.free),
        identifiable=per_field_bool(final.identifiable),
        free=per_field_bool(final.free),
        reasons=final.reasons_dict(),
        correlation={"names": list(unc.names), "matrix": unc.correlation.tolist()},
        condition_number=unc.condition_number,
        model=settings.model or views[0].scene.model, solver=settings.solver,
        converged=converged, iterations=int(row.iterations),
        evaluations=int(row.evaluations),
        residual_rms=rms, noise_sigma=unc.noise_sigma, noise_sigma_source=source,
        time_s=time_s, compile_s=compile_s,
        pixels=sum(i.num_pixels for i in infos), saturated=sum(i.saturated for i in infos),
        multistart=(None if starts is None else
                    _multistart_record(starts, best, final.free_idx, settings.dtype)),
        phongfit_version=__version__,
        extra={"post_fit_rounds": rounds, "column_norm": final.column_norm.tolist(),
               "correlation_area": area, **(extra or {})},
        convergence_reason=None if converged else reason,
        model_adequate=adequacy.adequate, residual_to_noise=adequacy.residual_to_noise,
        adequacy=None if adequacy.adequate is None else {
            "test": "chi-squared", "statistic": adequacy.statistic, "dof": adequacy.dof,
            "p_value": adequacy.p_value, "p_value_limit": P_VALUE_LIMIT},
    )


def settle_vertex_clamp(settings: FitSettings, problem, infos, x0: np.ndarray,
                        cand: np.ndarray, max_rounds: int = 5):
    """Clamped ``"vertex"`` views: OpenGL clamps each vertex colour before interpolating,
    so a pixel next to a vertex at the clip is not the linear model.  Fit, leave those
    entries out at that solution (:func:`~phongfit.fit.objective.censor_vertex_clamp`),
    and repeat until none is added; returns the censored problem and infos."""
    for _ in range(max_rounds):
        probe = probe_point(x0, cand)
        ident = identify_at(information(problem, probe), probe, infos, cand)
        out = solve(settings.solver, problem, settings.starts(x0, ident.free_idx),
                    ident.free_idx, settings.options)
        x = np.asarray(out.x[best_start(out)], float)
        problem, infos, added = censor_vertex_clamp(problem, infos, x)
        if not added:
            break
    return problem, infos


def merge_identification(pre: Identification, post: Identification) -> Identification:
    """Pre-fit decisions, updated with what the solution showed (held stays held)."""
    ident = pre.identifiable & post.identifiable
    free = pre.free & post.free
    reasons = tuple(a if a is not None else b for a, b in zip(pre.reasons, post.reasons,
                                                              strict=True))
    reasons = tuple(None if f else r for f, r in zip(free, reasons, strict=True))
    return Identification(identifiable=ident, free=free, reasons=reasons,
                          column_norm=post.column_norm, sine=post.sine)
