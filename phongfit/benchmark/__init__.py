"""The benchmark suite (``phongfit bench``): workloads W1–W3 of
``shared/benchmarks/README.md``, their NumPy / SciPy / PyTorch baselines, scaling sweeps.

* :mod:`.workloads` — the W1/W2/W3 scenes and views;
* :mod:`.numpy_reference` — an independent NumPy float64 renderer (from DESIGN.md);
* :mod:`.baseline` — the NumPy forward, SciPy LM and PyTorch L-BFGS baselines;
* :mod:`.config` — :class:`~.config.SuiteConfig` (what to run, how often) and ``--quick``;
* :mod:`.timing`, :mod:`.memory`, :mod:`.machine` — the clocks, peak memory, the machine;
* :mod:`.measurements` — phongfit's timed calls (visibility, shading, a whole fit);
* :mod:`.w1`, :mod:`.w2`, :mod:`.w3` — the workloads' runners, rows of :mod:`.rows`;
* :mod:`.scaling` — the pixels / lights / batch sweeps and their exponents;
* :mod:`.goals` — the goals of issue 5, met or not, with their ratios;
* :mod:`.report` — the table, ``results.json`` and ``scaling.png``;
* :mod:`.suite` — :func:`~.suite.run_suite`, running all of it;
* :mod:`.solvers`, :mod:`.processes` — W1 per solver; whole-process timings;
* :mod:`.cli` — :func:`add_arguments` and :func:`run_from_args` for ``phongfit bench``.

``python -m phongfit.benchmark [--quick] ...`` runs it without the main CLI.
"""

from .cli import add_arguments, main, run_from_args  # (light: no JAX until run)

__all__ = ["add_arguments", "run_from_args", "main"]
