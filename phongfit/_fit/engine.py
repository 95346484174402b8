r"""The fit engine: the identify → solve → re-identify rounds and every policy around
them, for B ≥ 1 independent fits at once.

:func:`~phongfit._fit.fit` runs it on one item; :func:`~phongfit._fit.batch.fit_batch`
on chunks of many (it adds the grouping, size buckets and sharding).  An *item*
(:class:`Item`) is one fit: its views (one material), their designs and its start.
How the compiled calls run is the caller's :class:`Calls`: :class:`SingleCalls` (one
jitted call per item) or the batch's vmapped, padded, sharded calls; the engine decides
*what* is computed, identically for both, so a batch item's result is that of ``fit()``
on it alone (to the solver's tolerance: a vmapped sum may round differently).

Rounds (:func:`solve_rounds`), each step on every item still pending:

1. :mod:`~phongfit._fit.identify` at a probe of the start (:func:`probe_point`): which
   of the candidate parameters the images can constrain;
2. the solve, one call per free set (a static argument of the solvers), every start of
   a multi-start vmapped;
3. identification again at the solution: a parameter that lost its influence there (ks
   → 0 makes n irrelevant, a fitted n that hides every highlight makes ks irrelevant) is
   held at its start and the item solved again, until nothing more is lost;
4. a generic (local) solver's solution is checked against variable projection's global
   search (:func:`_lower_minima`): a local minimum is reported as not converged, with
   the identification of the start (its verdicts are not the images');
5. :mod:`~phongfit._fit.uncertainty` (standard errors inflated by the residual's
   correlation area when σ was not given), :mod:`~phongfit._fit.adequacy`, and a reason
   for every non-convergence (:func:`_result`).

Then the policies (:func:`fit_items`):

* quantised targets whose residual is above the quantisation noise are refitted with
  the noise the residual shows (:func:`_residual_noise_views`);
* entries at code 0 or the top code of quantised lossless targets with a known noise,
  and the exact 0s and 1s of clipped float targets, are fitted as censored measurements
  (:func:`_censored_dark_codes`, :mod:`~phongfit._fit.censoring`);
* a float32 fit that stagnated, or lost parameters at its solution, is refined in
  float64 from its solution (so the verdict is not that of a float32 rounding floor);
* a noisy alpha clipped at 1 gets kd.a from its censored likelihood
  (:func:`_censored_alpha`); a noise-free alpha (one value on every fitted pixel) is
  kd.a's value, held by :func:`prepare` and not fitted;
* with ``history``, the recorded iterates of the fits that led to each result, chained.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from .._version import __version__
from . import params as P
from .adequacy import P_VALUE_LIMIT, assess, chi2_sf
from .history import KINDS, solve_with_history
from .identify import Identification, exact_alpha, identify_batch, likely_free
from .jacobian import Information, information
from .objective import (
    Problem,
    View,
    ViewInfo,
    build_problem,
    censor_vertex_clamp,
    with_alpha,
)
from .result import FitResult
from .settings import FitSettings
from .solvers import Options, SolveOutput, compile_ahead, default_options, solve
from .uncertainty import Uncertainty, correlation_areas, gauss_newton_batch

# --------------------------------------------------------------------------- items and calls


@dataclasses.dataclass(frozen=True)
class Item:
    """One fit: its views (sharing one material), their designs (``problem``, ``infos``)
    at the settings' dtype, and its start ``x0`` (16,)."""

    views: tuple[View, ...]
    problem: Problem
    infos: tuple[ViewInfo, ...]
    x0: np.ndarray


class Calls(Protocol):
    """How the engine's compiled calls run on a list of items' problems.  Both return one
    host (NumPy) result per problem, in order."""

    host: bool  # designs are built as host arrays (to be stacked)

    def information(self, problems: Sequence[Problem], xs: np.ndarray,
                    differences: bool = False) -> list[Information]:
        """The information of each problem at its ``xs`` row (16,); with ``differences``
        it carries model − target (``Information.difference``; it may without)."""
        ...

    def solve(self, solver: str, problems: Sequence[Problem], x0s: np.ndarray,
              free_idx: tuple[int, ...], options: Options, history: bool = False
              ) -> tuple[list[SolveOutput], list | None]:
        """Each problem solved from its starts ``x0s[i]`` (S, 16); with ``history`` also
        each one's recorded iterates."""
        ...


def _host(tree):
    return jax.tree.map(np.asarray, tree)


class SingleCalls:
    """One jitted call per item (:func:`~phongfit._fit.fit`: one item, device arrays)."""

    host = False

    def information(self, problems, xs, differences=False):
        # always with the differences: one compiled program (they are small on one item)
        return [_host(information(p, x)) for p, x in zip(problems, xs, strict=True)]

    def compile_ahead(self, solver, problems, x0s, free_idx, options):
        for p, x0 in zip(problems, x0s, strict=True):
            compile_ahead(solver, p, x0, free_idx, options)

    def solve(self, solver, problems, x0s, free_idx, options, history=False):
        outs, rows = [], []
        for p, x0 in zip(problems, x0s, strict=True):
            if history:
                out, h = solve_with_history(solver, p, x0, free_idx, options)
                rows.append(h)
            else:
                out = solve(solver, p, x0, free_idx, options)
            outs.append(_host(out))
        return outs, rows if history else None


def prepare(views: Sequence[View], settings: FitSettings, x0: np.ndarray, *,
            host: bool = False, calls: Calls | None = None) -> Item:
    """An :class:`Item`: the views' designs at ``settings.dtype`` (clamped ``"vertex"``
    views censored at their solution, :func:`settle_vertex_clamp`).  With ``calls`` that
    compile ahead (:class:`SingleCalls`), the solve for the likely free set is traced
    while the shading terms compile and then compiles in the background
    (:func:`_compile_solve_ahead`)."""
    ahead = None
    if calls is not None and hasattr(calls, "compile_ahead"):
        def ahead(problem, infos):
            _compile_solve_ahead(calls, settings, [problem], [infos], [x0])

    problem, infos = build_problem(list(views), settings.model, settings.dtype, host=host,
                                   ahead=ahead)
    if any(i.vertex_clamp is not None for i in infos):
        problem, infos = settle_vertex_clamp(settings, problem, infos, x0)
    x0 = np.array(x0, float)
    alpha = exact_alpha(infos)
    if alpha is not None:  # a noise-free alpha: kd.a is its value
        x0[P.KD_ALPHA] = alpha
    return Item(tuple(views), problem, infos, x0)


def probe_point(x0: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """The start, with what would hide a parameter's influence there made generic: a free
    n is probed at 1 (b¹: every lit pixel shows specular light), ks = 0 at 0.5."""
    x = x0.copy()
    ks = list(P.KS)
    x[ks] = np.where(x[ks] > 0, x[ks], 0.5)
    if cand[P.SHININESS]:
        x[P.SHININESS] = 1.0
    return x


def best_start(out: SolveOutput) -> int:
    """The converged start of lowest cost (the lowest cost when none converged)."""
    cost = np.asarray(out.cost, float)
    conv = np.asarray(out.converged, bool)
    return int(np.argmin(np.where(conv, cost, np.inf))) if conv.any() else int(np.argmin(cost))


def settle_vertex_clamp(settings: FitSettings, problem, infos, x0: np.ndarray,
                        max_rounds: int = 5):
    """Clamped ``"vertex"`` views: OpenGL clamps each vertex colour before interpolating,
    so a pixel next to a vertex at the clip is not the linear model.  Fit, leave those
    entries out at that solution (:func:`~phongfit._fit.objective.censor_vertex_clamp`),
    and repeat until none is added; returns the censored problem and infos."""
    cand = settings.candidates
    for _ in range(max_rounds):
        probe = probe_point(x0, cand)
        ident = _identify([_host(information(problem, probe))], probe[None], [infos], cand)[0]
        out = solve(settings.solver, problem, settings.starts(x0, ident.free_idx),
                    ident.free_idx, settings.options)
        x = np.asarray(out.x, float)[best_start(out)]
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


def _compile_solve_ahead(calls: Calls, settings: FitSettings, problems, view_infos, x0s
                         ) -> None:
    """Start compiling the solve for each problem's likely free set
    (:func:`~phongfit._fit.identify.likely_free`) in the background, where ``calls`` can
    (:meth:`SingleCalls.compile_ahead`): it then compiles while the identification's
    program is traced, compiled and run, or (from :func:`prepare`) while the shading
    terms compile; a different free set compiles its own on use.  Nothing is done for a
    program compiled or started already."""
    ahead = getattr(calls, "compile_ahead", None)
    if ahead is None:
        return
    guess = [likely_free(settings.candidates, infos) for infos in view_infos]
    for free_idx in dict.fromkeys(guess):
        members = [i for i, g in enumerate(guess) if g == free_idx]
        ahead(settings.solver, [problems[i] for i in members],
              np.stack([settings.starts(x0s[i], free_idx) for i in members]), free_idx,
              settings.options)


def _identify(infos: Sequence[Information], xs: np.ndarray, view_infos, candidates
              ) -> list[Identification]:
    """:func:`~phongfit._fit.identify.identify_batch` from per-item information."""
    return identify_batch(np.stack([np.asarray(i.F) for i in infos]), xs, list(view_infos),
                          candidates=candidates,
                          max_specular=[float(np.max(i.max_specular)) for i in infos])


# --------------------------------------------------------------------------- the rounds


class _Solved(NamedTuple):
    """One item after its rounds."""

    out: SolveOutput  # every start's output
    best: int
    x: np.ndarray
    info: Information  # at x, with the differences
    final: Identification
    rounds: int
    reason: str | None  # why it is not converged, when the solver cannot know (local minimum)
    recorded: list  # (round, history) per solve, with history


def solve_rounds(items: Sequence[Item], settings: FitSettings, calls: Calls,
                 history: bool = False) -> tuple[list[FitResult], list[Information]]:
    """The rounds of every item (steps 1–5 of the module docstring), without the
    refit/refinement policies of :func:`fit_items`; time fields 0.  Returns the results
    and the information at each one's solution (with the differences)."""
    cand = settings.candidates
    if not history:
        _compile_solve_ahead(calls, settings, [it.problem for it in items],
                             [it.infos for it in items], [it.x0 for it in items])
    probes = np.stack([probe_point(it.x0, cand) for it in items])
    idents = _identify(calls.information([it.problem for it in items], probes), probes,
                       [it.infos for it in items], cand)
    rounds = [0] * len(items)
    recorded: list[list] = [[] for _ in items]
    done: list[_Solved | None] = [None] * len(items)
    pending = list(range(len(items)))
    while pending:
        by_free: dict[tuple[int, ...], list[int]] = {}
        for i in pending:
            by_free.setdefault(idents[i].free_idx, []).append(i)
        pending = []
        for free_idx, members in by_free.items():
            problems = [items[i].problem for i in members]
            x0s = np.stack([settings.starts(items[i].x0, free_idx) for i in members])
            outs, rows = calls.solve(settings.solver, problems, x0s, free_idx,
                                     settings.options, history)
            best = [best_start(o) for o in outs]
            xs = np.stack([np.asarray(o.x, float)[b] for o, b in zip(outs, best, strict=True)])
            infos = calls.information(problems, xs, differences=True)
            posts = _identify(infos, xs, [items[i].infos for i in members],
                              idents[members[0]].free)
            lost = [bool((idents[i].free & ~post.free).any())
                    for i, post in zip(members, posts, strict=True)]
            reasons: list[str | None] = [None] * len(members)
            if settings.solver != "varpro":
                check = [j for j, o in enumerate(outs)
                         if lost[j] or bool(np.asarray(o.converged)[best[j]])]
                if check:
                    found = _lower_minima(
                        calls, [problems[j] for j in check], xs[check],
                        [float(np.asarray(outs[j].cost)[best[j]]) for j in check], free_idx,
                        settings)
                    for j, why in zip(check, found, strict=True):
                        reasons[j] = why
            for j, i in enumerate(members):
                if rows is not None:
                    recorded[i].append((rounds[i], rows[j]))
                if reasons[j] is None and lost[j] and rounds[i] < P.NUM_PARAMS:
                    rounds[i] += 1  # held what it lost; again (the free set shrinks: ends)
                    idents[i] = merge_identification(idents[i], posts[j])
                    pending.append(i)
                    continue
                # a local minimum's verdicts are not the images': keep the start's
                post = idents[i] if reasons[j] is not None else posts[j]
                done[i] = _Solved(outs[j], best[j], xs[j], infos[j],
                                  merge_identification(idents[i], post), rounds[i], reasons[j],
                                  recorded[i])
    solved: list[_Solved] = [d for d in done if d is not None]
    uncs = _uncertainties(items, solved)
    areas = _correlation_areas(items, solved)
    results = []
    for item, s, unc, area in zip(items, solved, uncs, areas, strict=True):
        r = _result(settings, item, s, unc, area)
        results.append(dataclasses.replace(r, history=history_record(s.recorded))
                       if history else r)
    return results, [s.info for s in solved]


def _lower_minima(calls: Calls, problems: Sequence[Problem], xs: np.ndarray,
                  costs: Sequence[float], free_idx, settings: FitSettings) -> list[str | None]:
    r"""Why each generic (local) solver's solution is not the minimum, or None: variable
    projection (global in n, exact in the colours) on the same free set reaching a cost
    lower beyond rounding (:math:`64\varepsilon^2\sum (w y)^2`)."""
    opts = default_options(jnp.dtype(settings.dtype), None, None, "varpro")
    refs, _ = calls.solve("varpro", problems, xs[:, None], free_idx, opts)
    eps = float(jnp.finfo(jnp.dtype(settings.dtype)).eps)
    idx = np.asarray(free_idx, int)
    out = []
    for problem, x, cost, ref in zip(problems, xs, costs, refs, strict=True):
        ref_cost = float(np.asarray(ref.cost)[0])
        floor = 64.0 * eps * eps * float(sum(np.sum(np.square(np.asarray(d.w) * np.asarray(d.y)))
                                             for d in problem))
        x_ref = np.asarray(ref.x, float)[0]
        apart = np.max(np.abs(x[idx] - x_ref[idx]) / np.maximum(np.abs(x_ref[idx]), 1e-3),
                       initial=0.0)
        # a different solution (not the same one to the local solver's tolerance) of a
        # lower cost (beyond rounding)
        if not np.isfinite(cost) or (apart > 1e-2 and ref_cost < cost * (1.0 - 1e-3) - floor):
            n_ref = float(x_ref[P.SHININESS])
            out.append(f"local minimum: the cost {cost:.3g} is above {ref_cost:.3g}, reached "
                       f"at shininess {n_ref:.4g} by variable projection (use --solver varpro "
                       "or --multistart)")
        else:
            out.append(None)
    return out


def _sigma_given(item: Item) -> bool:
    return any(v.sigma is not None for v in item.views)


def _uncertainties(items: Sequence[Item], solved: Sequence[_Solved]) -> list[Uncertainty]:
    """The Gauss-Newton uncertainty of every item, batched over the items with one free
    set and noise model (:func:`~phongfit._fit.uncertainty.gauss_newton_batch`)."""
    out: list = [None] * len(items)
    groups: dict[tuple, list[int]] = {}
    for i, (item, s) in enumerate(zip(items, solved, strict=True)):
        known = all(v.sigma_known for v in item.infos)
        groups.setdefault((s.final.free_idx, known, known and not _sigma_given(item)),
                          []).append(i)
    for (_, known, at_least), members in groups.items():
        uncs = gauss_newton_batch(
            np.stack([np.asarray(solved[i].info.F, float) for i in members]),
            solved[members[0]].final.free, np.stack([solved[i].x for i in members]),
            rss=[float(solved[i].info.rss) for i in members],
            entries=[int(solved[i].info.entries) for i in members],
            inv_w2=[float(solved[i].info.inv_w2) for i in members],
            sigma_known=known, at_least_known=at_least)
        for i, u in zip(members, uncs, strict=True):
            out[i] = u
    return out


def _correlation_areas(items: Sequence[Item], solved: Sequence[_Solved]) -> list[float]:
    """Each item's residual correlation area
    (:func:`~phongfit._fit.uncertainty.correlation_area`), the largest over its views;
    computed for all views of one image size and channel count at once."""
    # the weighted RGB residual, from the model − target the solution's information carries
    residuals = [[np.asarray(d.w, float)[:3] * np.asarray(diff, float)[:3]
                  for d, diff in zip(it.problem, s.info.difference, strict=True)]
                 for it, s in zip(items, solved, strict=True)]
    groups: dict[tuple, list[tuple[int, int, np.ndarray]]] = {}
    for i, (item, res) in enumerate(zip(items, residuals, strict=True)):
        for k, (d, r, v) in enumerate(zip(item.problem, res, item.views, strict=True)):
            w = np.asarray(d.w, float)[:3]
            used = w > 0
            if item.infos[k].censored is not None:  # at the code-0 edge: not plain noise
                used &= ~item.infos[k].censored
            r = np.where(used, np.asarray(r, float), np.nan)
            groups.setdefault((v.scene.image.width, v.scene.image.height, r.shape),
                              []).append((i, k, r))
    area = [1.0] * len(items)
    for (width, height, _), members in groups.items():
        found = correlation_areas(np.stack([r for _, _, r in members]),
                                  [items[i].infos[k].pixel_index for i, k, _ in members],
                                  width, height)
        for (i, _, _), a in zip(members, found, strict=True):
            area[i] = max(area[i], float(a))
    return area


def _multistart_record(out: SolveOutput, best: int, free_idx, dtype: str) -> dict:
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


def _result(settings: FitSettings, item: Item, s: _Solved, unc: Uncertainty,
            area: float) -> FitResult:
    """The :class:`FitResult` of a solved item: noise source, correlation-area inflation,
    adequacy, and a reason for every non-convergence."""
    infos, info, x, final = item.infos, s.info, s.x, s.final
    row = jax.tree.map(lambda a: np.asarray(a)[s.best], s.out)
    sigma_known = all(i.sigma_known for i in infos)
    given = _sigma_given(item)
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
    reason = s.reason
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
        stderr=unc.stderr, identifiable=final.identifiable, free=final.free,
        reasons=final.reasons_dict(),
        correlation={"names": list(unc.names), "matrix": unc.correlation.tolist()},
        condition_number=unc.condition_number,
        model=settings.model or item.views[0].scene.model, solver=settings.solver,
        converged=converged, iterations=int(row.iterations),
        evaluations=int(row.evaluations),
        residual_rms=rms, noise_sigma=unc.noise_sigma, noise_sigma_source=source,
        time_s=0.0, compile_s=0.0,
        pixels=sum(i.num_pixels for i in infos), saturated=sum(i.saturated for i in infos),
        multistart=(None if settings.count == 1 else
                    _multistart_record(s.out, s.best, final.free_idx, settings.dtype)),
        phongfit_version=__version__,
        extra={"post_fit_rounds": s.rounds, "column_norm": final.column_norm.tolist(),
               "correlation_area": area, "lost_after_solve": s.rounds > 0,
               "weighted_rss": float(info.rss), "dof": int(unc.dof)},
        convergence_reason=None if converged else reason,
        model_adequate=adequacy.adequate, residual_to_noise=adequacy.residual_to_noise,
        adequacy=None if adequacy.adequate is None else {
            "test": "chi-squared", "statistic": adequacy.statistic, "dof": adequacy.dof,
            "p_value": adequacy.p_value, "p_value_limit": P_VALUE_LIMIT},
    )


# --------------------------------------------------------------------------- the policies

FLOAT32_CONDITION_LIMIT = 1e3
"""κ of the scaled Jacobian above which a float32 fit is refined in float64: the normal
equations lose κ²·ε₃₂ ≈ 0.1 of relative accuracy there."""


def fit_items(items: Sequence[Item], settings: FitSettings, calls: Calls, *,
              history: bool = False, censor_dark: bool = True) -> list[FitResult]:
    """Fit every item: :func:`solve_rounds`, then the refit with the residual's noise, the
    censored fit of dark codes and the float64 refinement where they apply (the module
    docstring), each batched over the items it applies to.  ``censor_dark=False`` leaves
    code-0 entries out instead (a JPEG's replicates: its bias correction simulates them).
    Time fields are 0 (the caller times)."""
    items = list(items)
    results, solved = solve_rounds(items, settings, calls, history)
    chains = [[r] for r in results]  # the fits that led to each result (for its history)
    fitted = [list(item.views) for item in items]  # the views each result is a fit of

    refits = []
    for i, r in enumerate(results):
        if r.model_adequate is False and r.noise_sigma_source == "estimated":
            plan = _residual_noise_views(items[i], r, solved[i])
            if plan is not None:
                refits.append((i, *plan))
    if refits:
        seconds, _ = solve_rounds([prepare(noisy, settings, results[i].x, host=calls.host)
                                for i, noisy, _ in refits], settings, calls, history)
        for (i, noisy, tau2), second in zip(refits, seconds, strict=True):
            results[i] = _with_residual_noise(second, results[i], tau2)
            chains[i].append(results[i])
            fitted[i] = noisy

    if censor_dark:
        _censored_dark_codes(items, settings, calls, history, results, chains, fitted,
                             dict(enumerate(solved)))

    if settings.dtype == "float32":
        # float32 stagnated, the solution removed parameters (ks → 0 hides n, …), or the
        # problem is too ill-conditioned for float32 to resolve (κ²·ε₃₂ ≳ 0.1: a flat-shaded
        # cube's few face colours, ka against a nearly constant emission): refine in float64
        # from it, so the verdict is not that of a float32 rounding floor
        redo = [i for i, r in enumerate(results)
                if not r.converged or r.extra.get("lost_after_solve")
                or not r.condition_number <= FLOAT32_CONDITION_LIMIT]
        if redo:
            s64 = settings.at_dtype("float64")
            refined, _ = solve_rounds([prepare(fitted[i], s64, results[i].x, host=calls.host)
                                       for i in redo], s64, calls, history)
            for i, ref in zip(redo, refined, strict=True):
                first = results[i]
                if ref.converged or not first.converged:
                    why = ("did not converge: " + str(first.convergence_reason)
                           if not first.converged else "removed parameters at its solution"
                           if first.extra.get("lost_after_solve") else
                           f"was ill-conditioned: condition number {first.condition_number:.3g}"
                           f" > {FLOAT32_CONDITION_LIMIT:g}")
                    results[i] = _refit_of(dataclasses.replace(ref, extra={
                        **ref.extra, "refined": f"float64 (the float32 fit {why})"}), first)
                    chains[i].append(results[i])
    _drop_unneeded_emission(settings, fitted, results, chains, calls, history)
    if censor_dark:
        for i, item in enumerate(items):
            results[i] = _censored_alpha(item, results[i])
            chains[i][-1] = results[i]
    for i, item in enumerate(items):
        if any(v.lossy is not None for v in item.views):
            # a lossy (JPEG) target: the codec's bias, estimated by re-encoding (fits of
            # lossless replicates, through this engine)
            from .lossy import correct_lossy_bias

            def refit(views, x, _calls=calls):
                return fit_items([prepare(views, settings, x, host=_calls.host)], settings,
                                 _calls, censor_dark=False)[0]

            results[i] = correct_lossy_bias(results[i], list(item.views), refit,
                                            model=settings.model, seed=settings.seed)
            chains[i][-1] = results[i]
    if history:
        results = [dataclasses.replace(r, history=_chained_history(c))
                   for r, c in zip(results, chains, strict=True)]
    return results


def _censored_dark_codes(items: Sequence[Item], settings: FitSettings, calls: Calls,
                         history: bool, results: list[FitResult],
                         chains: list[list[FitResult]], fitted: list[list[View]],
                         first_infos: dict[int, Information]) -> None:
    r"""Entries at code 0 or the top code of quantised lossless targets with a known noise,
    and the exact 0s and 1s of float targets clipped there
    (:func:`~phongfit._fit.censoring.clipped_at_zero`, ``clipped_at_one``) with
    a given σ or a residual noise above
    :data:`~phongfit._fit.censoring.FLOAT_NOISE_FLOOR` (estimated from the first fit's
    residual, ``first_infos`` the information at each first solution), as censored
    measurements (:mod:`phongfit._fit.censoring`), in place: Newton steps on the censored
    likelihood, each a batched least-squares fit of the working responses, until no free
    parameter moves by :data:`~phongfit._fit.censoring.STEP_TOL` standard errors and an
    estimated noise level by :data:`~phongfit._fit.censoring.NOISE_TOL` of itself.  An
    estimated τ is re-estimated at each step, and the correlation area too, over the
    entries whose noise the code-0 edge does not truncate (``View.censored``; the first
    estimate was the fit's that left them out, 6-33 % high on red plastic).  The result
    records ``extra["censored"]``: the entries, the steps, whether they converged (a
    censored fit that does not is the result's non-convergence, with the reason)."""
    from . import censoring as C

    tau: dict[int, float | None] = {}
    base = {}  # each step's views are made from these
    for i, r in enumerate(results):
        if not r.converged or any(v.lossy is not None for v in items[i].views):
            continue
        if C.has_clipped_codes(fitted[i]):
            estimated = "noise_excess_sigma" in r.extra
            if estimated or all(v.sigma is not None for v in items[i].views):
                tau[i] = float(r.extra["noise_excess_sigma"]) if estimated else None
                base[i] = fitted[i]
        elif any(C.clipped_at_zero(v) or C.clipped_at_one(v) for v in fitted[i]) \
                and i in first_infos:
            if all(v.sigma is not None for v in fitted[i]):
                tau[i], base[i] = None, fitted[i]
            elif all(v.sigma is None and v.quantization_step is None for v in fitted[i]):
                # σ not given: the residual's, colours and alpha apart (_excess_noise)
                t2, a2 = _excess_noise(items[i], r, first_infos[i], beyond_weights=False)
                if np.sqrt(t2) > C.FLOAT_NOISE_FLOOR:
                    sd = np.sqrt([t2, t2, t2, max(a2, t2 * 1e-6)])
                    tau[i] = float(np.sqrt(t2))
                    base[i] = [dataclasses.replace(v, sigma=np.broadcast_to(
                        sd, with_alpha(np.asarray(v.target, float)).shape).copy())
                        for v in fitted[i]]
    first = {i: results[i] for i in tau}
    steps = dict.fromkeys(tau, 0)
    todo = list(tau)
    while todo:
        plans = []
        for i in todo:
            views, count = C.working_views(base[i], np.asarray(results[i].x, float), tau[i],
                                           settings.model)
            if count:
                plans.append((i, views, count))
        if not plans:
            break
        staged = [prepare(v, settings, results[i].x, host=calls.host) for i, v, _ in plans]
        news, infos = solve_rounds(staged, settings, calls, history)
        todo = []
        for (i, views, count), item, new, info in zip(plans, staged, news, infos, strict=True):
            steps[i] += 1
            what = ("clipped-code" if any(v.quantization_step is not None for v in views)
                    else "clipped-float")
            record = {"entries": count, "steps": steps[i], "at": what}
            if not new.converged:  # the fit that leaves them out is not the answer either
                results[i] = dataclasses.replace(
                    results[i], converged=False,
                    convergence_reason=f"the censored fit of {count} clipped entries did not "
                    f"converge at step {steps[i]}: {new.convergence_reason}",
                    extra={**results[i].extra, "censored": {**record, "converged": False}})
                continue
            step = C.moved(new.x, results[i].x, new.stderr, new.free)
            still = step > C.STEP_TOL
            if tau[i] is not None:  # the excess beyond σq² + τ² over the uncensored entries
                excess = _excess_noise(item, new, info, floor=False)[0]
                t2 = max(tau[i] ** 2 + excess, 0.0)
                still |= abs(np.sqrt(t2) - tau[i]) > C.NOISE_TOL * tau[i]
                tau[i] = float(np.sqrt(t2))
            record = {**record, "converged": not still, "last_step_stderr": step}
            new = dataclasses.replace(new, extra={**new.extra, "censored": record})
            results[i] = (_with_residual_noise(new, first[i], tau[i] ** 2)
                          if tau[i] is not None else _refit_of(new, first[i]))
            fitted[i] = views
            if still and steps[i] < C.MAX_ITERATIONS:
                todo.append(i)
            elif still:
                results[i] = dataclasses.replace(
                    results[i], converged=False,
                    convergence_reason=f"the censored fit of {count} clipped entries did not "
                    f"settle in {C.MAX_ITERATIONS} Newton steps (the last moved "
                    f"{step:.2g} standard errors)")
            chains[i].append(results[i])


def _censored_alpha(item: Item, result: FitResult) -> FitResult:
    r"""kd.a fitted by the censored likelihood where the target's alpha is noisy and
    clipped at 1 (:func:`~phongfit._fit.censoring.clipped_alpha`: some fitted entries at
    the top code, a float's exact 1, and some below).  Fitted as values, the entries at 1
    say only "at least 1" and the kept ones below are those whose noise was negative: an
    8-bit jade sphere with noise 0.004 got kd.a = 0.9985 ± 0.0001 for a true 1 (z = −15,
    none of 200 intervals covered it).  The model of alpha is the constant kd.a, no
    other parameter enters it, so the censored fit is one of (kd.a, τ_α) alone
    (:func:`~phongfit._fit.censoring.fit_censored_alpha`), τ_α held at the given σ when
    there is one; the standard error is inflated by the correlation area as the colours'
    are.  FIT.json's ``alpha_censored`` records it."""
    from . import censoring as C

    # the views whose alpha is fitted (a noise-free one is not: prepare)
    pairs = [(v, i) for v, i in zip(item.views, item.infos, strict=True)
             if i.has_alpha and i.exact_alpha is None]
    if (not result.free[P.KD_ALPHA] or not pairs
            or any(v.lossy is not None for v in item.views)):
        return result
    steps = {v.quantization_step for v, _ in pairs}
    if len(steps) != 1:
        return result
    step = steps.pop()
    alpha = np.concatenate([np.asarray(v.target, float)[..., 3].reshape(-1)[i.pixel_index]
                            for v, i in pairs])
    if not C.clipped_alpha(alpha, step):
        return result
    given = _sigma_given(item)
    tau = None
    if given:
        tau = float(np.median(np.concatenate([
            C.full_sigma(v, with_alpha(np.asarray(v.target, float)).shape)[..., 3]
            .reshape(-1)[i.pixel_index] for v, i in pairs])))
    found = C.fit_censored_alpha(alpha, step, tau)
    area = 1.0 if given else max(float(result.extra.get("correlation_area") or 1.0), 1.0)
    x = np.array(result.x, float)
    se = np.array(result.stderr, float)
    record = {"entries": int(np.sum(C.alpha_at_top(alpha, step))),
              "of": int(alpha.size), "at": "clipped-float" if step is None else "clipped-code",
              "noise_sigma": found.noise_sigma, "converged": found.converged,
              "uncensored": float(x[P.KD_ALPHA]), "uncensored_stderr": float(se[P.KD_ALPHA])}
    x[P.KD_ALPHA] = found.value
    se[P.KD_ALPHA] = found.stderr * np.sqrt(area)
    out = dataclasses.replace(result, x=x, material=P.to_material(x), stderr=se,
                              extra={**result.extra, "alpha_censored": record})
    if not found.converged and result.converged:
        out = dataclasses.replace(out, converged=False, convergence_reason=(
            "the censored fit of kd.a (an alpha clipped at 1) did not converge"))
    return out


EMISSION_P_VALUE = 0.05
"""Emission is kept only when the fit without it is worse at this significance."""


def _drop_unneeded_emission(settings: FitSettings, fitted: list[list[View]],
                            results: list[FitResult], chains: list[list[FitResult]],
                            calls: Calls, history: bool) -> None:
    r"""Emission only when the image needs it (in place).  ke is confounded with ka when
    the ambient light is constant over the image, and where a light's attenuated ambient
    term varies a little it is identifiable but nearly collinear with ka (|ρ| > 0.999),
    so fitting it costs ka most of its precision.  OpenGL's default (and the material
    table's) emission is 0, so unless ``free`` names it, every fit with ke free is
    repeated with ke held at 0 and compared by the nested-model test:
    :math:`X = (\mathrm{RSS}_0 - \mathrm{RSS}_1)/(s_1^2 A)`, with
    :math:`s_1^2 = \mathrm{RSS}_1/(m - p)` and A the residual's correlation area, is
    :math:`\chi^2_q` (q freed emission channels) when ke = 0.  Below
    :data:`EMISSION_P_VALUE` the emission stays; else the fit without it is returned,
    with the test and the emission-free alternative in ``extra["emission_test"]`` and a
    reason for each held ke."""
    if settings.emission_named:
        return
    ke = P.mask_of(["emission"])
    todo = [i for i, r in enumerate(results) if r.free[ke].any() and r.converged]
    if not todo:
        return

    def dtype_of(r: FitResult) -> str:  # a refined fit's alternative is refined too
        return "float64" if "refined" in r.extra else settings.dtype

    for dtype in sorted({dtype_of(results[i]) for i in todo}):
        group = [i for i in todo if dtype_of(results[i]) == dtype]
        s0 = dataclasses.replace(settings.at_dtype(dtype), candidates=settings.candidates & ~ke)
        starts = []
        for i in group:
            x0 = np.asarray(results[i].x, float).copy()
            x0[list(P.KE)] = 0.0
            starts.append(prepare(fitted[i], s0, x0, host=calls.host))
        for i, alt in zip(group, solve_rounds(starts, s0, calls, history)[0], strict=True):
            full = results[i]
            q = int(full.free[ke].sum())
            rss1, rss0 = full.extra["weighted_rss"], alt.extra["weighted_rss"]
            dof = max(int(full.extra["dof"]), 1)
            area = max(float(full.extra.get("correlation_area") or 1.0), 1.0)
            stat = max(rss0 - rss1, 0.0) / max(rss1 / dof * area, np.finfo(float).tiny)
            p = chi2_sf(stat, q)
            test = {"test": "nested chi-squared (emission held at 0 vs free)",
                    "statistic": stat, "q": q, "p_value": p, "p_value_limit": EMISSION_P_VALUE}
            if not (alt.converged and p >= EMISSION_P_VALUE):
                results[i] = dataclasses.replace(full, extra={**full.extra,
                                                              "emission_test": test})
                continue
            why = (f"held at 0: the image does not need emission (nested test against "
                   f"the fit with it free: chi-squared {stat:.3g} on {q} dof, p = {p:.2g})")
            reasons = {**alt.reasons, **{f"ke.{c}": f"ke.{c} {why}"
                                         for c, f in zip("rgb", full.field("emission", of="free"),
                                                         strict=True) if f}}
            d = full.to_dict()
            alternative = {"emission": d["material"]["emission"],
                           "ambient": d["material"]["ambient"],
                           "stderr": {k: d["stderr"][k] for k in ("ambient", "emission")}}
            alt = _refit_of(alt, full)
            results[i] = dataclasses.replace(
                alt, reasons=reasons,
                identifiable=np.where(ke, full.identifiable, alt.identifiable),
                extra={**alt.extra, "emission_test": {**test, "with_emission": alternative}})
            chains[i].append(results[i])


def _refit_of(new: FitResult, first: FitResult) -> FitResult:
    """``new``, a fit of the views ``first`` was fitted to, keeps the record of how those
    views came about: the noise the residual showed (:func:`_with_residual_noise`: σ
    estimated, the correlation-area inflation, the first fit's adequacy verdict), the
    censored fit's record and the float64 refinement."""
    if "noise_excess_sigma" in first.extra:
        new = _with_residual_noise(new, first, first.extra["noise_excess_sigma"] ** 2)
    for key in ("refined", "censored"):  # (a censored fit's refinement fits its working
        # responses: the record of how they came about stays)
        if key in first.extra and key not in new.extra:
            new = dataclasses.replace(new, extra={**new.extra, key: first.extra[key]})
    return new


def _residual_noise_views(item: Item, first: FitResult,
                          info: Information) -> tuple[list[View], float] | None:
    r"""Quantised targets whose residual is above the quantisation noise: the noise per
    entry is :math:`\sigma_i^2 = \sigma_{q,i}^2 + \tau^2` (quantisation plus a uniform
    excess estimated from the residual, :math:`\tau^2 = \max(0, \sum_i (r_i^2 -
    \sigma_{q,i}^2)/(m - p))`), not the quantisation noise scaled: dark sRGB codes are
    narrow but carry the same sensor noise.  τ is estimated for the colour entries and,
    apart, for the alpha entries (:func:`_excess_noise`): alpha is not colour, and a
    noisy alpha is clipped at 1 where the pixel is opaque, so its residual shows a
    third of the noise's variance (pooled, it made τ 9 % low on a 32² jade sphere and
    the colours' standard errors as much too short).  Returns the views with those σ (to
    fit again, so the estimates are efficient and the standard errors right) and the
    colours' τ², or None when there is no colour excess or a view is not a quantised
    target without a given σ.  ``info`` is the information at ``first``'s solution,
    with the differences."""
    views = list(item.views)
    tau2, alpha_tau2 = _excess_noise(item, first, info)
    if not (tau2 > 0 and all(v.quantization_step is not None and v.sigma is None
                             for v in views)):
        return None
    excess = np.array([tau2, tau2, tau2, alpha_tau2])
    noisy = [dataclasses.replace(v, sigma=np.sqrt(v.quantisation_sigma() ** 2 + excess))
             for v in views]
    return noisy, tau2


def _excess_noise(item: Item, first: FitResult, info: Information, *,
                  floor: bool = True, beyond_weights: bool = True) -> tuple[float, float]:
    """The noise variance beyond the weights' (quantisation's, for a first fit), τ², of
    the colour entries and of the alpha entries of ``item`` at ``first``'s solution
    (:func:`_residual_noise_views`), each over the entries the fit used, less a censored
    fit's working responses (``ViewInfo.censored``), and the degrees of freedom of its
    own parameters (alpha's: the free ``*.a``); floored at 0 unless ``floor`` is
    False.  ``beyond_weights=False``: the residual's whole variance (an unweighted float
    fit, whose weights are 1, not 1/σ)."""
    # over the entries the fit used: a clamped "vertex" view's censored entries (weight 0)
    # are not the linear model, so their residual is model error, not noise (counted,
    # they made τ 6-7× the truth on a clamped Gouraud sphere, tests/test_vertex_clamp_noise.py)
    excess, m = np.zeros(2), np.zeros(2, int)
    for d, diff, vi in zip(item.problem, info.difference, item.infos, strict=True):
        w = np.asarray(d.w, float)
        used = w > 0
        if vi.censored is not None:
            used[:3] &= ~vi.censored
        r = np.asarray(diff, float)  # model − target, (4, P)
        known = 1.0 / np.where(used, w, 1.0) ** 2 if beyond_weights else 0.0
        e = np.where(used, r ** 2 - known, 0.0)
        excess += [e[:3].sum(), e[3].sum()]
        m += [int(used[:3].sum()), int(used[3].sum())]
    free = np.isfinite(first.stderr)
    alpha_p = int(free[[P.KA_ALPHA, P.KD_ALPHA, P.KS_ALPHA]].sum())
    dof = m - np.array([int(free.sum()) - alpha_p, alpha_p])
    tau2 = excess / np.maximum(dof, 1)
    if floor:
        tau2 = np.maximum(tau2, 0.0)
    return float(tau2[0]), float(tau2[1])


def _with_residual_noise(second: FitResult, first: FitResult, tau2: float) -> FitResult:
    """The refit with the residual's noise: its σ came from the residual, so its standard
    errors are inflated by the correlation area; the adequacy verdict stays the first
    fit's, against the noise it assumed."""
    area = float(second.extra.get("correlation_area", 1.0))
    return dataclasses.replace(
        second, noise_sigma_source="estimated", stderr=second.stderr * np.sqrt(max(area, 1.0)),
        model_adequate=first.model_adequate,
        residual_to_noise=first.residual_to_noise, adequacy=first.adequacy,
        extra={**second.extra, "noise_excess_sigma": float(np.sqrt(tau2))})


# --------------------------------------------------------------------------- history


def history_record(recorded) -> dict:
    """FIT.json's ``history``: one entry per recorded iterate of every fitting round (a
    round repeats the fit with fewer free parameters, see the module docstring)."""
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


__all__ = ["Item", "Calls", "SingleCalls", "prepare", "fit_items", "solve_rounds",
           "probe_point", "best_start", "merge_identification", "settle_vertex_clamp",
           "history_record"]
