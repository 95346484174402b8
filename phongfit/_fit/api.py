r"""``fit()``: recover a material from one or several images of known scenes.

Pipeline (each step its own module):

1. :mod:`~phongfit._fit.settings` — the options validated (a preset resolved) and the
   start;
2. :mod:`~phongfit._fit.objective` — views → per-view designs: fitted pixels, weights
   (noise, saturation), the material-independent shading terms, computed once;
3. :mod:`~phongfit._fit.engine` — the fit itself, the one engine of ``fit`` and
   ``fit_batch``: identification at a probe of the start
   (:mod:`~phongfit._fit.identify`), one compiled solve (all starts vmapped,
   :mod:`~phongfit._fit.solvers`), identification again at the solution (repeated while
   parameters are lost), the local-minimum check of generic solvers, standard errors
   (:mod:`~phongfit._fit.uncertainty`), the model adequacy test, and the refit with the
   residual's noise and the float64 refinement where they apply.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from .._x64 import scoped
from ..limits import check_fit_memory
from ..scene import Material, Scene
from . import _aot
from .engine import SingleCalls, fit_items, prepare
from .history import check_history
from .objective import as_views
from .result import FitResult
from .settings import NEUTRAL_START, FitSettings, settings_of, start_vector


@scoped
def fit(target: Any, scene: Scene | None = None, *, start: Material | str | None = None,
        history: bool = False, settings: FitSettings | None = None,
        **options: Any) -> FitResult:
    """Fit one material to one or several views.

    Args:
        target: a :class:`View`, a list of them, a ``(target, scene)`` pair, or the target
            image itself with ``scene``.
        scene: the scene of a single target image.
        start: the starting material (a Material or a table name); default: the first
            view's scene material when it names or sets one, else :data:`NEUTRAL_START`.
        history: record every iterate the solver takes (:mod:`~phongfit._fit.history`)
            into ``FitResult.history``; one start only, not for the jaxopt solvers.
        settings: the options as a :class:`~phongfit._fit.settings.FitSettings`, or
        **options: the keywords of :meth:`FitSettings.make
            <phongfit._fit.settings.FitSettings.make>`: ``model``, ``solver`` (default
            "varpro"), ``free``, ``dtype`` (default "float32"), ``noise_sigma``,
            ``multistart``, ``max_steps``, ``tol``, ``seed``, ``polish`` and ``preset``
            ("fast", "balanced", "accurate": sets the solver, dtype, tolerance, step
            budget and share of pixels; not with those options).

    Raises:
        InputError: bad image (size, NaN/Inf, no visible pixel), scene without lights,
            unknown solver, model or parameter name, bad dtype or start, a preset
            combined with an option it sets.
        TypeError: an unknown option, or ``settings`` together with options.
    """
    t_begin = time.perf_counter()
    compile_before = _aot.COMPILE_SECONDS[0]
    settings = settings_of(settings, options)
    if history:
        check_history(settings.solver, settings.count)
    views = settings.views(as_views(target, scene))
    x0 = start_vector(start, views)
    check_fit_memory(views, settings.dtype, settings.count)
    calls = SingleCalls()
    item = prepare(views, settings, x0, calls=None if history else calls)
    result = fit_items([item], settings, calls, history=history)[0]
    elapsed = time.perf_counter() - t_begin
    compile_s = _aot.COMPILE_SECONDS[0] - compile_before
    return dataclasses.replace(result, time_s=max(elapsed - compile_s, 0.0), compile_s=compile_s)


__all__ = ["fit", "FitSettings", "NEUTRAL_START"]
