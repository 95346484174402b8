r"""Fit presets: named speed/accuracy trade-offs, measured in ``experiments/speed_accuracy.py``.

A :class:`Preset` fixes the solver, the dtype, the tolerance and step budget, and the
share of the covered pixels the fit uses (with the sampling strategy of
:mod:`phongfit._fit.sampling`).  ``fit(view, preset="fast")`` and
``fit_batch(views, preset="fast")`` use one (resolved in
:meth:`~phongfit._fit.settings.FitSettings.make`; giving an option it sets as well is
refused by :func:`check_preset_conflicts`, the one check of the API and the CLI);
:func:`apply_preset` turns views into the sampled views and the keyword arguments of
:func:`phongfit._fit.fit`::

    views, kwargs = apply_preset(View(target, scene), "fast")
    result = fit(views, **kwargs)

Every number in :data:`PRESETS` was measured by ``python experiments/speed_accuracy.py``
(``experiments/results/speed_accuracy/presets.md``): the presets were chosen on the W1
sphere (gold, 256², two lights) and checked on a scene they were not tuned on (the
teapot of the default scene's lights, jade, 256²).  ``promised_error`` is the bound on
the largest relative error of the free, identifiable parameters for noise-free targets
of an exact model (what the test suite checks); with noise the error is the noise's
(the Cramér–Rao bound of the pixels used), quoted in each description as a multiple of
the full image's bound.  Times: the wall time of ``apply_preset`` + ``fit()`` after
compilation (about 5–10 s for each preset's first call), the three presets timed in turn
so that they share the load, medians, on a shared 2-core CPU (±30 %).  A fit of a subset
of the pixels has a fixed cost of ~8–10 ms CPU (measured at 0.3 % of the pixels: masked
views' designs are not cached), so at 256² ``fast`` is only 1.2× (sphere) – 2.2× (teapot)
faster than ``balanced``; the saving grows with the image (2.9–3.8× at 1024²).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from ..errors import InputError
from .objective import View, as_views
from .sampling import check_fraction, check_strategy, sample_mask


@dataclass(frozen=True)
class Preset:
    """One speed/accuracy setting of :func:`phongfit._fit.fit`.

    Attributes:
        name: the preset's name.
        dtype: "float32" or "float64".
        solver: one of :data:`~phongfit._fit.solvers.SOLVERS`.
        tol: the solver's relative tolerance (None: the dtype's default).
        max_steps: the solver's step budget (None: the solver's default).
        pixel_fraction: share of each view's covered pixels that is fitted, in (0, 1].
        sampling: "uniform" or "highlight" (:func:`~phongfit._fit.sampling.sample_mask`).
        promised_error: bound on the largest relative parameter error, noise-free exact
            targets (measured with margin).
        description: what it is for, with the measured time and error.
    """

    name: str
    dtype: str
    solver: str
    tol: float | None
    max_steps: int | None
    pixel_fraction: float
    sampling: str
    promised_error: float
    description: str

    def __post_init__(self) -> None:
        check_fraction(self.pixel_fraction)
        check_strategy(self.sampling)
        if self.dtype not in ("float32", "float64"):
            raise InputError(f"preset {self.name}: dtype must be float32 or float64")

    def fit_kwargs(self) -> dict:
        """The keyword arguments of :func:`~phongfit._fit.fit` (solver, dtype, tol,
        max_steps)."""
        return {"solver": self.solver, "dtype": self.dtype, "tol": self.tol,
                "max_steps": self.max_steps}


PRESETS: dict[str, Preset] = {
    "fast": Preset(
        name="fast", dtype="float32", solver="varpro", tol=None, max_steps=None,
        pixel_fraction=0.1, sampling="highlight", promised_error=1e-4,
        description="10 % of the pixels (highlight cores + uniform), float32, varpro. "
                    "Measured (apply_preset + fit): sphere 256² 19 ms, teapot 256² 21 ms "
                    "(1024²: 108 / 100 ms, 3.8× / 2.9× faster than balanced); noise-free "
                    "error 2.4e-7 / 8.1e-7; at σ = 0.01 efficient on its pixels but "
                    "3.5× / 3.3× the full image's Cramér–Rao bound (shininess 3.0× / 3.6×)."),
    "balanced": Preset(
        name="balanced", dtype="float32", solver="varpro", tol=None, max_steps=None,
        pixel_fraction=1.0, sampling="uniform", promised_error=1e-5,
        description="fit()'s defaults: every pixel, float32, varpro. Measured: sphere 256² "
                    "24 ms, teapot 256² 45 ms (1024²: 409 / 285 ms); noise-free error "
                    "2.8e-7 / 7.3e-7; efficient at σ = 0.01 (RMSE/CRB 1.11 / 1.00)."),
    "accurate": Preset(
        name="accurate", dtype="float64", solver="varpro", tol=None, max_steps=None,
        pixel_fraction=1.0, sampling="uniform", promised_error=1e-12,
        description="every pixel, float64, varpro. Measured: sphere 256² 34 ms, teapot "
                    "256² 76 ms (1024²: 657 / 512 ms); noise-free error 8.3e-16 / 1.4e-15; "
                    "with noise no better than balanced (for near noise-free data)."),
}
"""The presets, fastest first (see the module docstring for how they were measured)."""

DEFAULT_PRESET = "balanced"


def get_preset(name: str | Preset) -> Preset:
    """The preset called ``name`` (a :class:`Preset` is returned as is).

    Raises:
        InputError: an unknown name.
    """
    if isinstance(name, Preset):
        return name
    try:
        return PRESETS[str(name).strip().lower()]
    except KeyError:
        raise InputError(f"unknown preset {name!r} (expected one of "
                         f"{', '.join(PRESETS)})") from None


PRESET_OPTIONS = ("solver", "dtype", "tol", "max_steps")
"""The options a preset sets (they may not be given beside it)."""


def check_preset_conflicts(preset: str | Preset, given: Mapping[str, object], *,
                           where: str | None = None,
                           spell: Callable[[str], str] = str) -> None:
    """Refuse a preset combined with an option it sets: any of :data:`PRESET_OPTIONS`
    in ``given`` that is not None (the one check of the API and the CLI).

    ``where`` and ``spell`` word the message for the caller: by default
    "preset 'fast' sets …; drop solver", the CLI's "fit: --preset sets …; drop --solver".

    Raises:
        InputError: naming the options to drop.
    """
    clash = [spell(k) for k in PRESET_OPTIONS if given.get(k) is not None]
    if clash:
        name = preset.name if isinstance(preset, Preset) else preset
        raise InputError(f"{where or f'preset {name!r}'} sets the solver, dtype, tolerance "
                         f"and step budget; drop {', '.join(clash)}")


def apply_preset(view_or_views: View | Sequence[View], name: str | Preset, *, seed: int = 0,
                 model: str | None = None) -> tuple[list[View], dict]:
    """The views a preset fits and the keyword arguments of :func:`~phongfit._fit.fit`.

    ``view_or_views``: a :class:`View`, a ``(target, scene)`` pair or a list of them.
    Each view's mask becomes the preset's sample of its usable pixels
    (:func:`~phongfit._fit.sampling.sample_mask` with ``within`` = the view's own mask,
    so the result is a subset of — the intersection with — any existing mask, and the
    fraction is of the pixels the view would have fitted); ``pixel_fraction`` = 1
    leaves the views unchanged.  ``seed`` (view *i* uses ``seed + i``) makes the
    sample reproducible; ``model`` (the ``fit`` override, if any) picks N·H or R·V for
    the highlight cores.

    Raises:
        InputError: an unknown preset, or views that are not Views / (target, scene).
    """
    preset = get_preset(name)
    views = as_views(view_or_views, None)
    if preset.pixel_fraction < 1.0:
        out = []
        for i, v in enumerate(views):
            scene = v.scene if model is None else v.scene.replace(model=model)
            mask = sample_mask(scene, preset.pixel_fraction, preset.sampling, seed + i,
                               within=v.mask)
            out.append(dataclasses.replace(v, mask=mask))
        views = out
    return views, preset.fit_kwargs()


__all__ = ["Preset", "PRESETS", "DEFAULT_PRESET", "PRESET_OPTIONS", "get_preset",
           "apply_preset", "check_preset_conflicts"]
