"""The benchmark suite (``phongfit bench``): workloads W1–W3 of
``shared/benchmarks/README.md``, their NumPy / SciPy / PyTorch baselines, scaling sweeps.

* :mod:`.workloads` — the W1/W2/W3 scenes and views;
* :mod:`.numpy_reference` — an independent NumPy float64 renderer (from DESIGN.md);
* :mod:`.baseline` — the NumPy forward, SciPy LM and PyTorch L-BFGS baselines;
* :mod:`.suite` — the timings, the goals of issue 5, the table and the result files;
* :mod:`.cli` — :func:`add_arguments` and :func:`run_from_args` for ``phongfit bench``.

``python -m phongfit.benchmark [--quick] ...`` runs it without the main CLI.
"""

from .cli import add_arguments, main, run_from_args  # (light: no JAX until run)

__all__ = ["add_arguments", "run_from_args", "main"]
