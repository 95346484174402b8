r"""Which parameters the images can constrain: free vs held, with a reason for each.

Decided from the information matrix :math:`F = J^T W^2 J` (:mod:`phongfit.fit.jacobian`),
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


@dataclass(frozen=True)
class Identification:
    """Per parameter (16, in :data:`~phongfit.fit.params.NAMES` order):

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
    F = np.asarray(F, float)
    x = np.asarray(x, float)
    cand = np.ones(P.NUM_PARAMS, bool) if candidates is None else np.asarray(candidates, bool)
    scale = identification_scale(x)
    Fs = F * scale[:, None] * scale[None, :]
    norms = np.sqrt(np.maximum(np.diag(Fs), 0.0))
    rel = norms / max(norms.max(), 1e-300)
    ident = np.ones(P.NUM_PARAMS, bool)
    reasons: list[str | None] = [None] * P.NUM_PARAMS
    sine = np.ones(P.NUM_PARAMS)

    for j in (P.KA_ALPHA, P.KS_ALPHA):
        ident[j] = False
        reasons[j] = ALPHA_REASON.format(name=P.NAMES[j])
    if F[P.KD_ALPHA, P.KD_ALPHA] <= 0:
        ident[P.KD_ALPHA] = False
        reasons[P.KD_ALPHA] = "kd.a has no influence: no target has an alpha channel"
    for j in range(P.NUM_PARAMS):
        if ident[j] and rel[j] < column_tol:
            ident[j] = False
            reasons[j] = _no_influence_reason(j, x, infos, max_specular, rel[j])

    # ordered Gram–Schmidt on the normalised information matrix: candidates first
    with np.errstate(invalid="ignore", divide="ignore"):
        C = Fs / np.outer(norms, norms)
    accepted: list[int] = []
    order = [j for j in PRIORITY if cand[j]] + [j for j in PRIORITY if not cand[j]]
    for j in order:
        if not ident[j]:
            continue
        if accepted:
            S = np.array(accepted)
            css = C[np.ix_(S, S)]
            csj = C[S, j]
            coef = np.linalg.solve(css, csj)
            resid = max(C[j, j] - csj @ coef, 0.0)
        else:
            coef, resid = np.zeros(0), 1.0
        sine[j] = np.sqrt(resid)
        if sine[j] < rank_tol:
            ident[j] = False
            big = np.abs(coef) >= 0.1 * np.abs(coef).max()
            reasons[j] = _confounded_reason(j, [accepted[k] for k in np.flatnonzero(big)],
                                            infos)
        elif cand[j]:
            accepted.append(j)
    free = ident & cand
    for j in np.flatnonzero(ident & ~cand):
        reasons[j] = f"{P.NAMES[j]} is held at its start value (not among the free parameters)"
    return Identification(identifiable=ident, free=free, reasons=tuple(reasons),
                          column_norm=rel, sine=sine)
