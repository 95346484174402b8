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
    """``obj`` for JSON: every non-finite float replaced by None (JSON has no NaN/Infinity),
    and a parameter vector (a (16,) array) in FIT.json's per-field layout."""
    if isinstance(obj, np.ndarray) and obj.shape == (P.NUM_PARAMS,):
        return P.per_field([bool(v) if obj.dtype == bool else _num(v) for v in obj])
    if isinstance(obj, (float, np.floating)):
        return _num(obj)
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def _frozen(values, dtype) -> np.ndarray:
    a = np.array(values, dtype)  # a copy: the result owns it
    if a.shape != (P.NUM_PARAMS,):
        raise ValueError(f"expected a ({P.NUM_PARAMS},) parameter vector, got shape {a.shape}")
    a.flags.writeable = False
    return a


_ARRAYS = ("x", "stderr", "identifiable", "free")


@dataclass(frozen=True)
class FitResult:
    """A fitted material with its uncertainty, identifiability and convergence record.

    The per-parameter attributes are (16,) read-only arrays over
    :data:`~phongfit._fit.params.NAMES` (``ka.r … ka.a``, ``kd.r … kd.a``, ``ks.r … ks.a``,
    ``shininess``, ``ke.r ke.g ke.b``); read one parameter or one field by name with the
    accessors (names as in :func:`~phongfit._fit.params.expand_names`: ``"ks.r"``,
    ``"specular.r"``, ``"n"``; fields ``"specular"``/``"ks"`` …)::

        result.value("shininess")            # float
        result.stderr_of("kd.g")             # float, NaN where held
        result.is_free("ka.a"), result.is_identifiable("ka.a")
        result.field("specular")             # (4,) RGBA of x
        result.field("specular", of="stderr")

    :meth:`to_dict` gives FIT.json (``docs/fit-output.md``), with per-field objects
    (``ambient``/``diffuse``/``specular``: 4 values RGBA, ``shininess``: one,
    ``emission``: 3 RGB) and None where a value is not finite or not fitted.

    Attributes:
        material: the fitted material; parameters that were not fitted keep their start.
        x: (16,) the fitted parameter vector (the material's values).
        stderr: (16,) the standard errors; NaN where not fitted.
        identifiable: (16,) bool, whether the images constrain the parameter.
        free: (16,) bool, whether it was fitted.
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
    stderr: np.ndarray
    identifiable: np.ndarray
    free: np.ndarray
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

    def __post_init__(self):
        free = _frozen(self.free, bool)
        object.__setattr__(self, "free", free)
        object.__setattr__(self, "identifiable", _frozen(self.identifiable, bool))
        object.__setattr__(self, "x", _frozen(self.x, float))
        object.__setattr__(self, "stderr", _frozen(np.where(free, self.stderr, np.nan), float))

    def value(self, name: str) -> float:
        """The fitted value of one parameter (``"kd.r"``, ``"shininess"``)."""
        return float(self.x[P.index_of(name)])

    def stderr_of(self, name: str) -> float:
        """The standard error of one parameter; NaN where it was not fitted."""
        return float(self.stderr[P.index_of(name)])

    def is_free(self, name: str) -> bool:
        """Whether one parameter was fitted."""
        return bool(self.free[P.index_of(name)])

    def is_identifiable(self, name: str) -> bool:
        """Whether the images constrain one parameter."""
        return bool(self.identifiable[P.index_of(name)])

    def field(self, names: str, of: str = "x") -> np.ndarray:
        """The entries of ``of`` (``"x"``, ``"stderr"``, ``"identifiable"`` or ``"free"``)
        for names or groups (``"specular"``: (4,) RGBA, ``"emission"``: (3,),
        ``"kd.r,shininess"``), in their order; read-only (a view for one field)."""
        if of not in _ARRAYS:
            raise ValueError(f"of: expected one of {', '.join(_ARRAYS)}, got {of!r}")
        values = getattr(self, of)
        idx = P.indices(names)
        if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
            return values[idx[0]:idx[0] + idx.size]  # contiguous (a field): a view
        out = values[idx]
        out.flags.writeable = False
        return out

    def to_dict(self) -> dict[str, Any]:
        """FIT.json (DESIGN.md's keys, plus ``emission``, ``free``, ``reasons``,
        ``condition_number``, ``evaluations``, ``compile_s``, ``noise_sigma_source``,
        ``pixels``, ``saturated_entries`` and ``multistart``; ``censored`` when clipped
        entries (code 0 or the top code, a clipped float's 0 or 1) were fitted as
        censored, :mod:`phongfit._fit.censoring`)."""
        return {
            "material": _finite(self.x),
            "stderr": _finite(self.stderr),
            "identifiable": _finite(self.identifiable),
            "correlation": _finite(self.correlation),
            "model": self.model,
            "solver": self.solver,
            "converged": bool(self.converged),
            "iterations": int(self.iterations),
            "residual_rms": _num(self.residual_rms),
            "noise_sigma": _num(self.noise_sigma),
            "time_s": float(self.time_s),
            "phongfit_version": self.phongfit_version,
            "free": _finite(self.free),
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
            **({"censored": _finite(self.extra["censored"])} if "censored" in self.extra
               else {}),
            **({"emission_test": _finite(self.extra["emission_test"])}
               if "emission_test" in self.extra else {}),
            **({"history": _finite(self.history)} if self.history is not None else {}),
        }

    def summary(self) -> str:
        """A few human-readable lines."""
        lines = [f"{self.solver} ({self.model}): converged={self.converged}, "
                 f"{self.iterations} iterations, residual RMS {self.residual_rms:.3g}, "
                 f"{self.time_s * 1e3:.1f} ms (+{self.compile_s:.1f} s compile)"]
        for name, v, s, free in zip(P.NAMES, self.x, self.stderr, self.free, strict=True):
            if free:
                lines.append(f"  {name:10s} {v:12.6g} ± {s:.2g}")
            else:
                lines.append(f"  {name:10s} {v:12.6g}   (held: {self.reasons.get(name, '')})")
        return "\n".join(lines)
