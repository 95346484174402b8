r"""The validated options of a fit (:class:`FitSettings`) and its start.

One place turns the user's options — keywords of :func:`~phongfit._fit.fit` and
:func:`~phongfit._fit.batch.fit_batch`, or the CLI's flags — into a :class:`FitSettings`:
range checks (one-line :class:`~phongfit.errors.InputError` naming the option), the
solver's default tolerances, and a preset (:mod:`~phongfit._fit.presets`), which sets
the solver, dtype, tolerance and step budget and may not be combined with them
(:func:`~phongfit._fit.presets.check_preset_conflicts`).

The start: ``start`` (a Material or a table name); by default the first view's scene
material when the scene names or sets one, else :data:`NEUTRAL_START` (OpenGL's own
defaults have ks = 0 and n = 0, a degenerate start for the shininess).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import Any

import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from ..material import Material, get_material
from ..scene import MODELS
from ..validate import number
from . import params as P
from .objective import MAX_NOISE_SIGMA, MIN_NOISE_SIGMA, View
from .presets import Preset, apply_preset, check_preset_conflicts, get_preset
from .solvers import DEFAULT_SOLVER, Options, check_solver, default_options

NEUTRAL_START = Material(
    ambient=np.array([0.1, 0.1, 0.1, 1.0]), diffuse=np.array([0.5, 0.5, 0.5, 1.0]),
    specular=np.array([0.5, 0.5, 0.5, 1.0]), shininess=np.array(10.0), emission=np.zeros(3))
"""The default start when no material is given: mid-grey diffuse and specular, n = 10."""

MULTISTART_SPREAD = 0.5  # generic solvers: extra starts are start·(1 + 0.5u), u ~ U(−1, 1)
MAX_STEPS = 1_000_000
MAX_STARTS = 10_000


def _checked_number(name: str, value, *, lo: float, hi: float, open_lo: bool = False,
                    open_hi: bool = False) -> float | None:
    """``value`` as a float in [lo, hi] (open ends as flagged); None stays None."""
    return None if value is None else number(value, name, lo=lo, hi=hi, open_lo=open_lo,
                                             open_hi=open_hi)


def _checked_int(name: str, value, lo: int, hi: int) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputError(f"{name}: expected an integer, got {value!r}")
    if not lo <= int(value) <= hi:
        raise InputError(f"{name}: must be between {lo} and {hi}, got {value}")
    return int(value)


def _candidates(free) -> np.ndarray:
    if free is None:
        return np.ones(P.NUM_PARAMS, bool)
    names = [free] if isinstance(free, str) else list(free)
    if not all(isinstance(n, str) for n in names):
        raise InputError("free: expected parameter names (strings)")
    names = [n.strip() for n in names if n.strip()]
    if not names:
        raise InputError("free: no parameter names given")
    return P.mask_of(names)


@dataclasses.dataclass(frozen=True)
class FitSettings:
    """The validated options of a fit, shared by :func:`~phongfit._fit.fit`,
    :func:`~phongfit._fit.batch.fit_batch` and the CLI (build one with :meth:`make`).

    ``max_steps``, ``tol`` and ``polish`` are kept as given (None: the default) so that
    :meth:`at_dtype` can derive another precision's solver options from them."""

    solver: str
    candidates: np.ndarray  # (16,) bool: the parameters that may be fitted
    dtype: str
    noise_sigma: float | None
    count: int  # starts
    seed: int
    options: Options
    model: str | None
    max_steps: int | None = None
    tol: float | None = None
    polish: bool = True
    preset: Preset | None = None
    emission_named: bool = False  # ``free`` names emission: fit it even if not needed

    @classmethod
    def make(cls, *, model: str | None = None, solver: str | None = None,
             free: Sequence[str] | str | None = None, dtype: str | None = None,
             noise_sigma: float | None = None, multistart: int = 0,
             max_steps: int | None = None, tol: float | None = None, seed: int = 0,
             polish: bool = True, preset: str | Preset | None = None) -> FitSettings:
        """Validate the options of a fit.

        Args:
            model: "blinn-phong" or "phong" for every view (default: each scene's).
            solver: one of :data:`~phongfit._fit.solvers.SOLVERS` (default "varpro").
            free: parameter names or groups that may be fitted (default all); the
                unidentifiable ones among them are held anyway (``FitResult.reasons``).
            dtype: "float32" (default) or "float64".
            noise_sigma: the targets' noise σ (linear units) for views without their own
                ``sigma``; by default it is estimated from the residual (or, for
                quantised targets, is the quantisation noise).
            multistart: number of starts (0 or 1: one).  Generic solvers start from
                ``start·(1 + 0.5u)``; varpro refines from that many of its grid's best
                local minima.  All starts run in one vmapped call; the best is returned.
            max_steps, tol: solver budget and relative tolerance (default per dtype).
            seed: of the multi-start perturbations and of a preset's pixel sample.
            polish: generic solvers only: finish with the exact bounded linear solve of
                the colours at the solver's shininess (see :mod:`~phongfit._fit.solvers`);
                False returns the raw solver result (for solver comparisons).
            preset: "fast", "balanced" or "accurate" (:mod:`~phongfit._fit.presets`):
                sets the solver, dtype, tolerance, step budget and the share of pixels
                fitted; giving any of the first four as well is an error.

        Raises:
            InputError: a bad value (the message names the option), or a preset combined
                with an option it sets.
        """
        if preset is not None:
            preset = get_preset(preset)
            check_preset_conflicts(preset, {"solver": solver, "dtype": dtype, "tol": tol,
                                            "max_steps": max_steps})
            solver, dtype, tol, max_steps = (preset.solver, preset.dtype, preset.tol,
                                             preset.max_steps)
        name = check_solver(DEFAULT_SOLVER if solver is None else solver)
        dtype = "float32" if dtype is None else dtype
        if not isinstance(dtype, str) or dtype not in ("float32", "float64"):
            raise InputError(f"dtype: expected 'float32' or 'float64', got {dtype!r}")
        if model is not None and (not isinstance(model, str) or model not in MODELS):
            raise InputError(f"model: expected one of {', '.join(MODELS)}, got {model!r}")
        noise_sigma = _checked_number("noise_sigma", noise_sigma, lo=MIN_NOISE_SIGMA,
                                      hi=MAX_NOISE_SIGMA)
        tol = _checked_number("tol", tol, lo=0.0, hi=1.0, open_lo=True, open_hi=True)
        max_steps = _checked_int("max_steps", max_steps, 1, MAX_STEPS)
        multistart = _checked_int("multistart", multistart, 0, MAX_STARTS)
        seed = _checked_int("seed", seed, 0, 2**63 - 1)
        cand = _candidates(free)
        opts = default_options(jnp.dtype(dtype), max_steps, tol, name, polish)
        named = free is not None and bool(cand[list(P.KE)].any())
        return cls(name, cand, dtype, noise_sigma, max(1, multistart), seed, opts, model,
                   max_steps, tol, bool(polish), preset, named)

    def at_dtype(self, dtype: str) -> FitSettings:
        """The same settings at another precision (its default solver tolerances)."""
        return dataclasses.replace(self, dtype=dtype, options=default_options(
            jnp.dtype(dtype), self.max_steps, self.tol, self.solver, self.polish))

    def views(self, views: list[View]) -> list[View]:
        """The views as fitted: a preset's pixel sample (view *i* with ``seed + i``),
        and the default noise σ given to those without their own."""
        if self.preset is not None:
            views, _ = apply_preset(views, self.preset, seed=self.seed, model=self.model)
        if self.noise_sigma is None:
            return views
        return [v if v.sigma is not None else dataclasses.replace(v, sigma=self.noise_sigma)
                for v in views]

    def starts(self, x0: np.ndarray, free_idx: tuple[int, ...]) -> np.ndarray:
        """``count`` starts: x0 and x0·(1 + 0.5u) perturbations of the free parameters."""
        xs = np.repeat(x0[None], self.count, axis=0)
        if self.count > 1:
            rng = np.random.default_rng(self.seed)
            idx = np.asarray(free_idx, int)
            u = rng.uniform(-1.0, 1.0, (self.count - 1, idx.size))
            base = np.where(x0[idx] > 0, x0[idx], 0.1)
            xs[1:, idx] = base * (1.0 + MULTISTART_SPREAD * u)
        return xs


def settings_of(settings: FitSettings | None, options: dict[str, Any]) -> FitSettings:
    """``settings``, or :meth:`FitSettings.make` of the keyword ``options`` (not both)."""
    if settings is None:
        return FitSettings.make(**options)
    if not isinstance(settings, FitSettings):
        raise TypeError(f"settings: expected a FitSettings, got {type(settings).__name__}")
    if options:
        raise TypeError(f"give settings or the options ({', '.join(sorted(options))}), "
                         "not both")
    return settings


@functools.cache
def _opengl_default() -> np.ndarray:
    """The vector of ``Material()`` (OpenGL's default material)."""
    return P.to_vector(Material())


def check_start(start) -> None:
    """Raise :class:`InputError` unless ``start`` is None, a Material or a table name
    with finite, non-negative values (checked once before a batch)."""
    if start is not None:
        start_vector(start, [])


def start_vector(start, views: list[View]) -> np.ndarray:
    """The start of a fit of ``views`` as a (16,) vector (see the module docstring)."""
    if start is None:
        scene = views[0].scene
        mat = scene.material
        if mat is None or (scene.material_name is None
                           and np.allclose(P.to_vector(mat), _opengl_default())):
            mat = NEUTRAL_START
    elif isinstance(start, str):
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


__all__ = ["FitSettings", "NEUTRAL_START", "settings_of", "start_vector", "check_start"]
