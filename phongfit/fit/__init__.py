"""Fitting: recover a material (and its uncertainty) from images of known scenes.

>>> import phongfit as pf                        # pf.fit(...) calls fit()
>>> from phongfit.fit import fit, View
>>> result = fit(target_image, scene)            # doctest: +SKIP
>>> result.material, result.stderr, result.to_dict()  # doctest: +SKIP

Modules: :mod:`.params` (the parameter vector and transforms), :mod:`.objective` (views,
residuals, saturation and noise weights), :mod:`.jacobian` (the information matrix),
:mod:`.identify` (free vs held), :mod:`.solvers` (variable projection and the generic
solvers), :mod:`.uncertainty` (standard errors, Cramér–Rao), :mod:`.result`,
:mod:`.settings` (the validated options and the start), :mod:`.engine` (the fit's rounds
and policies, for one item or many), :mod:`.api` (``fit``); :mod:`.batch` (many fits
per compiled call, sharded) and :mod:`.manifest` (batch inputs and the resumable
results file).
"""

import sys
import types

from .api import NEUTRAL_START, fit
from .batch import BatchError, fit_batch
from .objective import Design, View, build_design, build_problem
from .params import NAMES, expand_names, to_material, to_vector
from .result import FitResult
from .solvers import DEFAULT_SOLVER, SOLVERS
from .uncertainty import cramer_rao

__all__ = ["fit", "fit_batch", "BatchError", "FitResult", "View", "SOLVERS", "DEFAULT_SOLVER",
           "NAMES", "NEUTRAL_START", "cramer_rao", "expand_names", "to_material", "to_vector",
           "Design", "build_design", "build_problem"]


class _CallableSubpackage(types.ModuleType):
    """``phongfit.fit(...)`` calls :func:`fit` while ``phongfit.fit.View``,
    ``import phongfit.fit as F`` and ``from phongfit.fit import X`` keep working: the
    subpackage and the function share the name ``fit``, so the subpackage forwards calls.
    A bridge until the fitter's modules become private (a ``_fit`` package)."""

    def __call__(self, *args, **kwargs):
        return fit(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableSubpackage
