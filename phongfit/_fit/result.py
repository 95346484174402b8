"""The outcome of a fit: :class:`FitResult` and its FIT.json form (DESIGN.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..scene import Material
from . import params as P


def _num(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _finite(obj):
    """``obj`` with every non-finite float replaced by None (JSON has no NaN/Infinity)."""
    if isinstance(obj, (float, np.floating)):
        return _num(obj)
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


@dataclass(frozen=True)
class FitResult:
    """A fitted material with its uncertainty, identifiability and convergence record.

    Per-field dictionaries use FIT.json's layout (``ambient``/``diffuse``/``specular``: 4
    values RGBA, ``shininess``: one, ``emission``: 3 RGB).

    Attributes:
        material: the fitted material; parameters that were not fitted keep their start.
        x: the same as the (16,) vector of :data:`~phongfit._fit.params.NAMES`.
        stderr: per field, the standard error, None where not fitted.
        identifiable: per field, whether the images constrain the parameter.
        free: per field, whether it was fitted.
        reasons: parameter name → why it was not fitted (only those).
        correlation: ``{"names": [...], "matrix": [[...]]}`` over the fitted parameters.
        condition_number: of the weighted Jacobian (shininess per unit of log n).
        model, solver: as used.
        converged, iterations, evaluations: the solver's record (the best start).
        residual_rms: RMS of model − target over the fitted entries (linear units).
        noise_sigma: the per-entry noise σ used for the standard errors (RMS, linear).
        noise_sigma_source: "given", "estimated" or "quantisation".
        time_s: wall time of the fit after compilation; compile_s: compilation time.
        multistart: the multi-start record, or None.
        convergence_reason: None when converged, else why not (every non-convergence
            has one: step budget, local minimum, non-finite values, …).
        model_adequate: whether the residual is consistent with the noise the fit assumed
            (given σ or the quantisation noise; a χ² test with the degrees of freedom,
            :mod:`~phongfit._fit.adequacy`); None when σ was estimated from the residual.
        residual_to_noise: √(χ²/dof) of that test (1: the model fits to the noise).
        adequacy: the test's statistic, dof and p-value (or None).
        pixels, saturated: fitted pixels and RGB entries excluded as saturated (all views).
        phongfit_version: the package version.
        history: with ``fit(..., history=True)``, every iterate the solver took
            (:func:`~phongfit._fit.engine.history_record`); else None.
    """

    material: Material
    x: np.ndarray
    stderr: dict
    identifiable: dict
    free: dict
    reasons: dict
    correlation: dict
    condition_number: float
    model: str
    solver: str
    converged: bool
    iterations: int
    evaluations: int
    residual_rms: float
    noise_sigma: float
    noise_sigma_source: str
    time_s: float
    compile_s: float
    pixels: int
    saturated: int
    multistart: dict | None = None
    phongfit_version: str = ""
    extra: dict = field(default_factory=dict)
    history: dict | None = None  # fit(..., history=True): every iterate (fit/history.py)
    convergence_reason: str | None = None
    model_adequate: bool | None = None
    residual_to_noise: float | None = None
    adequacy: dict | None = None

    def value(self, name: str) -> float:
        """The fitted value of one parameter (``"kd.r"``, ``"shininess"``)."""
        return float(self.x[P.INDEX[P.expand_names(name)[0]]])

    def to_dict(self) -> dict[str, Any]:
        """FIT.json (DESIGN.md's keys, plus ``emission``, ``free``, ``reasons``,
        ``condition_number``, ``evaluations``, ``compile_s``, ``noise_sigma_source``,
        ``pixels``, ``saturated_entries`` and ``multistart``)."""
        mat = {k: v for k, v in P.per_field([_num(v) for v in self.x]).items()}
        return {
            "material": mat,
            "stderr": _finite(self.stderr),
            "identifiable": self.identifiable,
            "correlation": _finite(self.correlation),
            "model": self.model,
            "solver": self.solver,
            "converged": bool(self.converged),
            "iterations": int(self.iterations),
            "residual_rms": _num(self.residual_rms),
            "noise_sigma": _num(self.noise_sigma),
            "time_s": float(self.time_s),
            "phongfit_version": self.phongfit_version,
            "free": self.free,
            "reasons": dict(self.reasons),
            "condition_number": _num(self.condition_number),
            "evaluations": int(self.evaluations),
            "compile_s": float(self.compile_s),
            "noise_sigma_source": self.noise_sigma_source,
            "pixels": int(self.pixels),
            "saturated_entries": int(self.saturated),
            "multistart": _finite(self.multistart),
            "convergence_reason": self.convergence_reason,
            "model_adequate": self.model_adequate,
            "residual_to_noise": None if self.residual_to_noise is None
            else _num(self.residual_to_noise),
            "adequacy": _finite(self.adequacy),
            "refined": self.extra.get("refined"),
            **({"lossy": _finite(self.extra["lossy"])} if "lossy" in self.extra else {}),
            **({"history": _finite(self.history)} if self.history is not None else {}),
        }

    def summary(self) -> str:
        """A few human-readable lines."""
        lines = [f"{self.solver} ({self.model}): converged={self.converged}, "
                 f"{self.iterations} iterations, residual RMS {self.residual_rms:.3g}, "
                 f"{self.time_s * 1e3:.1f} ms (+{self.compile_s:.1f} s compile)"]
        se = [v for v in flat_fields(self.stderr)]
        for name, v, s in zip(P.NAMES, self.x, se, strict=True):
            if s is not None:
                lines.append(f"  {name:10s} {v:12.6g} ± {s:.2g}")
            else:
                lines.append(f"  {name:10s} {v:12.6g}   (held: {self.reasons.get(name, '')})")
        return "\n".join(lines)


def flat_fields(per_field: dict) -> list:
    """Per-field values (ambient, diffuse, specular, shininess, emission) in parameter order."""
    out: list = []
    for key in ("ambient", "diffuse", "specular"):
        out += list(per_field[key])
    out.append(per_field["shininess"])
    out += list(per_field["emission"])
    return out


def per_field_optional(values: np.ndarray, mask: np.ndarray) -> dict:
    """Per-field layout of ``values`` with None where ``mask`` is False or not finite."""
    vals = [(_num(v) if m else None) for v, m in zip(values, mask, strict=True)]
    return P.per_field(vals)


def per_field_bool(mask: np.ndarray) -> dict:
    return P.per_field([bool(v) for v in mask])
