"""The benchmark suite (W1–W3 of ``shared/benchmarks/README.md``) from a source checkout.

Usage::

    python experiments/benchmark.py [--quick] [--workloads W1,W2,W3] [--repeats N]
                                    [--dtype float32|float64] [--out DIR] [--no-scaling]
                                    [--no-torch] [--json] [--quiet]

A thin wrapper of :mod:`phongfit.benchmark` (the same as ``phongfit bench`` and
``python -m phongfit.benchmark``) whose results default to
``experiments/results/benchmark/`` (``.../quick/`` with ``--quick``) wherever it is run.
The measurements, baselines and goals are described in :mod:`phongfit.benchmark.suite`
(the modules it runs are listed there).
"""

from __future__ import annotations

import sys
from pathlib import Path

if __name__ == "__main__":  # as a script: the checkout's `experiments` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments._common import RESULTS as ALL_RESULTS  # noqa: E402
from experiments._common import bootstrap  # noqa: E402

bootstrap(x64=False)  # (phongfit bench scopes float64 itself)

from phongfit.benchmark.cli import main  # noqa: E402

RESULTS = ALL_RESULTS / "benchmark"


def run(argv: list[str] | None = None) -> int:
    """:func:`phongfit.benchmark.cli.main` with ``--out`` defaulting to ``RESULTS``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not any(a == "--out" or a.startswith("--out=") for a in argv):
        argv += ["--out", str(RESULTS / "quick" if "--quick" in argv else RESULTS)]
    return main(argv)


if __name__ == "__main__":
    raise SystemExit(run())
