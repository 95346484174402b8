"""The fitter's implementation (private: users call :func:`phongfit.fit`,
:func:`phongfit.fit_batch` and read :class:`phongfit.FitResult`; nothing here, e.g. the
index layout of :mod:`.params`, is API).

>>> import phongfit as pf
>>> result = pf.fit(target_image, scene)          # doctest: +SKIP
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

