r"""Which parameters the images can constrain: free vs held, with a reason for each.

Decided from the information matrix :math:`F = J^T W^2 J` (:mod:`phongfit._fit.jacobian`),
before the fit (at a probe of the start) and again at the solution:

1. **Structure.**  ka.a and ks.a never reach the image (the output alpha is kd.a);
   kd.a needs an alpha channel in some target.
2. **No influence.**  A column whose norm is below ``COLUMN_TOL`` times the largest
   (the shininess column taken per unit of max(n, 1), i.e. ∂/∂log n) has no influence:
   ka without ambient light, ks and n when no highlight is visible (specular
   weight·base^n negligible on every pixel), n when ks = 0 in every channel, a channel
   that no light of that kind reaches.
3. **Confounding.**  The remaining columns are normalised and taken in priority order
   (kd, kd.a, ks, n, ka, ke) by Gram–Schmidt on F: a column whose distance from the span
   of the accepted ones (the sine of its angle to that span) is below ``RANK_TOL`` is
   confounded with them.  The typical case is emission and ambient when the ambient light
   is constant over the image: ka·A + ke is then one number per channel, so ka is kept
   and ke is held.  With some position-dependent ambient (a point or spot light with an
   ambient colour) both are identifiable.

A parameter that is not identifiable is held at its start value and reported with
``identifiable = False`` and a reason; ``free=[...]`` restricts the candidates but never
frees an unidentifiable parameter.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from . import params as P
from .jacobian import identification_scale
from .objective import ViewInfo

COLUMN_TOL = 1e-6  # relative column norm below which a parameter has no influence
RANK_TOL = 1e-6  # sine of the angle to the span of the accepted columns: confounded below

PRIORITY: tuple[int, ...] = (*P.KD, P.KD_ALPHA, *P.KS, P.SHININESS, *P.KA, *P.KE,
                             P.KA_ALPHA, P.KS_ALPHA)

ALPHA_REASON = ("{name} never influences the image: the output alpha is kd.a "
                "(OpenGL), the alphas of ka and ks are unused")
_CHANNEL = {0: "red", 1: "green", 2: "blue"}
NOT_FREE_REASON = "{name} is held at its start value (not among the free parameters)"
"""The reason of an identifiable parameter that ``free`` (``--free``) leaves out."""


@dataclass(frozen=True)
class Identification:
    """Per parameter (16, in :data:`~phongfit._fit.params.NAMES` order):

    ``identifiable`` — the images constrain it (given the other free parameters);
    ``free`` — it is fitted (identifiable and a candidate);
    ``reasons`` — why not, for the others (None for fitted parameters);
    ``column_norm`` — its relative sensitivity (column norm / the largest);
    ``sine`` — the sine of its angle to the span of the parameters before it (1: orthogonal).
    """

    identifiable: np.ndarray
    free: np.ndarray
    reasons: tuple[str | None, ...]
    column_norm: np.ndarray
    sine: np.ndarray

    @property
    def free_idx(self) -> tuple[int, ...]:
        return tuple(int(i) for i in np.flatnonzero(self.free))

    def reasons_dict(self) -> dict[str, str]:
        return {name: r for name, r in zip(P.NAMES, self.reasons, strict=True) if r}


def _no_influence_reason(j: int, x: np.ndarray, infos: Sequence[ViewInfo],
                         max_specular: float, rel: float) -> str:
    name = P.NAMES[j]
    group, _, comp = name.partition(".")
    c = "rgb".find(comp) if comp else -1
    if group == "ka":
        if not any(i.plan.has_ambient for i in infos):
            return ("ka has no influence: no ambient light (the global ambient and every "
                    "light's ambient are zero)")
        return f"ka.{comp} has no influence: no ambient light in the {_CHANNEL[c]} channel"
    if group == "kd":
        if not any(i.plan.has_diffuse for i in infos):
            return "kd has no influence: no light has a diffuse colour"
        return (f"kd.{comp} has no influence: no diffuse light reaches a fitted pixel in the "
                f"{_CHANNEL[c]} channel")
    if group in ("ks", "shininess"):
        if not any(i.plan.has_specular for i in infos):
            return f"{name} has no influence: no light has a specular colour"
        if group == "shininess" and np.max(x[list(P.KS)]) <= 1e-9:
            return "shininess has no influence: ks = 0 in every channel"
        if max_specular < 1e-6:
            return (f"{name} has no influence: no highlight is visible (specular "
                    f"weight·base^n ≤ {max_specular:.1e} on every fitted pixel at "
                    f"n = {x[P.SHININESS]:g})")
        if group == "ks":
            return (f"ks.{comp} has no influence: no specular light in the {_CHANNEL[c]} "
                    "channel reaches a fitted pixel")
    return f"{name} has no influence on the fitted pixels (relative sensitivity {rel:.1e})"


def _confounded_reason(j: int, partners: list[int], infos: Sequence[ViewInfo]) -> str:
    name = P.NAMES[j]
    others = ", ".join(P.NAMES[k] for k in partners)
    groups = {P.NAMES[k].split(".")[0] for k in partners} | {name.split(".")[0]}
    if groups == {"ka", "ke"}:
        return (f"{name} is confounded with {others}: the ambient light is constant over the "
                "image, so ka·A + ke is one number per channel (ka is kept, ke held)")
    return f"{name} is confounded with {others}: the images depend only on a combination"


def identify(F: np.ndarray, x: np.ndarray, infos: Sequence[ViewInfo], *,
             candidates: np.ndarray | None = None, max_specular: float = 1.0,
             column_tol: float = COLUMN_TOL, rank_tol: float = RANK_TOL) -> Identification:
    """Identifiability of every parameter from the information matrix F (16 × 16) at x.

    ``candidates``: the parameters allowed to be free (default: all); the others are
    held (``free`` False) and their ``identifiable`` tells whether they could be fitted
    alongside the free ones.  ``max_specular``: the largest specular weight·base^n over
    the fitted pixels (for the "no highlight" reason).
    """
    return identify_batch(np.asarray(F, float)[None], np.asarray(x, float)[None], [infos],
                          candidates=candidates, max_specular=[max_specular],
                          column_tol=column_tol, rank_tol=rank_tol)[0]


def likely_free(candidates: np.ndarray, infos: Sequence[ViewInfo]) -> tuple[int, ...]:
    """The free set :func:`identify_batch` is expected to reach, from the views' shading
    plans alone: the candidates less ka.a and ks.a (never visible), kd.a without a target
    alpha channel, the colours of a term no view has (no ambient, diffuse or specular
    light: no influence), and ke where every view's only ambient light is the global
    ambient (the ambient term is then one constant per channel and ka·A + ke one number:
    ka is kept).  A guess made before any image data is on the device — the engine
    compiles the solve for it ahead (:func:`~phongfit._fit._aot.compile_ahead`); the
    identification decides, and a wrong guess costs only that compilation."""
    free = np.asarray(candidates, bool).copy()
    free[[P.KA_ALPHA, P.KS_ALPHA]] = False
    plans = [i.plan for i in infos]
    if not any(i.has_alpha and i.exact_alpha is None for i in infos):
        free[P.KD_ALPHA] = False
    if not any(p.has_ambient for p in plans):
        free[list(P.KA)] = False
    if not any(p.has_diffuse for p in plans):
        free[list(P.KD)] = False
    if not any(p.has_specular for p in plans):
        free[list(P.KS) + [P.SHININESS]] = False
    if free[list(P.KA)].any() and all(p.global_ambient and not any(a for a, _, _ in p.lights)
                                      for p in plans):
        free[list(P.KE)] = False
    return tuple(int(i) for i in np.flatnonzero(free))


def exact_alpha(infos: Sequence[ViewInfo]) -> float | None:
    """The alpha of views whose alpha channels are all one and the same value on every
    fitted pixel (a noise-free alpha: kd.a is that value, held there by
    :func:`~phongfit._fit.engine.prepare`), else None."""
    values = {i.exact_alpha for i in infos if i.has_alpha}
    return values.pop() if len(values) == 1 and None not in values else None


def _no_alpha_reason(infos: Sequence[ViewInfo]) -> str:
    """Why kd.a is not fitted: no target has an alpha channel, or each one's is a single
    value on every fitted pixel (noise-free: kd.a is held at it, :func:`~phongfit._fit.
    engine.prepare`)."""
    if not any(i.has_alpha for i in infos):
        return "kd.a has no influence: no target has an alpha channel"
    value = exact_alpha(infos)
    if value is None:
        exact = sorted({i.exact_alpha for i in infos if i.exact_alpha is not None})
        return ("kd.a not fitted: the targets' alpha channels are each exactly one value "
                f"({', '.join(f'{v:g}' for v in exact)}), and they differ")
    return (f"kd.a = {value:g} exactly: the target's alpha is {value:g} on every fitted "
            "pixel (a noise-free alpha is the value, not an estimate)")


def identify_batch(F: np.ndarray, x: np.ndarray, infos: Sequence[Sequence[ViewInfo]], *,
                   candidates: np.ndarray | None = None,
                   max_specular: Sequence[float] | np.ndarray = (1.0,),
                   column_tol: float = COLUMN_TOL, rank_tol: float = RANK_TOL
                   ) -> list[Identification]:
    """:func:`identify` for a batch: F (B, 16, 16), x (B, 16), one ``infos`` and
    ``max_specular`` per item, one candidate set for all.  The tests run vectorised over
    the batch (a batch of fits identifies its items in one pass); only the reasons are
    written per item."""
    F = np.asarray(F, float)
    x = np.asarray(x, float)
    B = F.shape[0]
    cand = np.ones(P.NUM_PARAMS, bool) if candidates is None else np.asarray(candidates, bool)
    scale = identification_scale(x)
    Fs = F * scale[:, :, None] * scale[:, None, :]
    norms = np.sqrt(np.maximum(np.diagonal(Fs, axis1=1, axis2=2), 0.0))
    rel = norms / np.maximum(norms.max(axis=1, keepdims=True), 1e-300)
    ident = np.ones((B, P.NUM_PARAMS), bool)
    ident[:, [P.KA_ALPHA, P.KS_ALPHA]] = False
    no_alpha = F[:, P.KD_ALPHA, P.KD_ALPHA] <= 0
    ident[no_alpha, P.KD_ALPHA] = False
    no_influence = ident & (rel < column_tol)
    ident &= ~no_influence

    # ordered Gram–Schmidt on the normalised information matrix, candidates first: the
    # sine of each column's angle to the span of the accepted ones (a masked solve per
    # column, batched over the items)
    with np.errstate(invalid="ignore", divide="ignore"):
        C = np.nan_to_num(Fs / (norms[:, :, None] * norms[:, None, :]))
    eye = np.eye(P.NUM_PARAMS)
    accepted = np.zeros((B, P.NUM_PARAMS), bool)
    sine = np.ones((B, P.NUM_PARAMS))
    partners: dict[tuple[int, int], np.ndarray] = {}
    order = [j for j in PRIORITY if cand[j]] + [j for j in PRIORITY if not cand[j]]
    for j in order:
        active = ident[:, j]
        if not active.any():
            continue
        both = accepted[:, :, None] & accepted[:, None, :]
        css = np.where(both, C, eye)
        csj = np.where(accepted, C[:, :, j], 0.0)
        coef = np.linalg.solve(css, csj[..., None])[..., 0]
        resid = np.maximum(C[:, j, j] - np.sum(csj * coef, axis=1), 0.0)
        s_j = np.where(accepted.any(axis=1), np.sqrt(resid), 1.0)
        sine[active, j] = s_j[active]
        confounded = active & (s_j < rank_tol)
        for b in np.flatnonzero(confounded):
            partners[b, j] = coef[b]
        ident[confounded, j] = False
        if cand[j]:
            accepted[:, j] |= active & ~confounded

    rank = {j: k for k, j in enumerate(order)}
    out = []
    for b in range(B):
        reasons: list[str | None] = [None] * P.NUM_PARAMS
        for j in (P.KA_ALPHA, P.KS_ALPHA):
            reasons[j] = ALPHA_REASON.format(name=P.NAMES[j])
        if no_alpha[b]:
            reasons[P.KD_ALPHA] = _no_alpha_reason(infos[b])
        for j in np.flatnonzero(no_influence[b]):
            reasons[j] = _no_influence_reason(j, x[b], infos[b], float(max_specular[b]),
                                              rel[b, j])
        for (bb, j), coef in partners.items():
            if bb == b:
                big = np.flatnonzero(np.abs(coef) >= 0.1 * np.abs(coef).max())
                reasons[j] = _confounded_reason(j, sorted(big, key=rank.get), infos[b])
        free = ident[b] & cand
        for j in np.flatnonzero(ident[b] & ~cand):
            reasons[j] = NOT_FREE_REASON.format(name=P.NAMES[j])
        known = ident[b].copy()
        if no_alpha[b] and exact_alpha(infos[b]) is not None:
            known[P.KD_ALPHA] = True  # the image gives it exactly: identified, not fitted
        out.append(Identification(identifiable=known, free=free,
                                  reasons=tuple(reasons), column_norm=rel[b].copy(),
                                  sine=sine[b].copy()))
    return out
