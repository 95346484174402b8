"""Glue shared by the experiment scripts: start-up, output folders, the common options,
the writers (CSV, text, figures: each atomic, so a run that dies leaves no half file).

Each script starts with::

    if __name__ == "__main__":  # as a script: the checkout's `experiments` importable
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

    from experiments._common import add_output_options, bootstrap, output_folder

    bootstrap(fast_compile=True)

before it uses JAX, so that ``phongfit`` (the checkout) is importable when the script is
run as ``python experiments/NAME.py``, XLA's flags are set before the backend starts and
(by default) 64-bit JAX is on.  Its ``main`` takes ``--quick`` and ``--out`` from
:func:`add_output_options` and writes into :func:`output_folder`, so a quick run never
replaces the committed results in ``experiments/results/<study>/``.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"

FAST_COMPILE_FLAGS = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
"""XLA flags for experiments: compile time dominates their many small programs."""


def bootstrap(*, fast_compile: bool = False, x64: bool = True) -> None:
    """Prepare the process for an experiment.

    Puts the repository root on ``sys.path``; with ``fast_compile``, appends
    :data:`FAST_COMPILE_FLAGS` to ``XLA_FLAGS`` (only effective before JAX's backend
    starts); with ``x64`` (the default), turns on JAX's 64-bit mode for the whole process:
    the studies call phongfit's internals in float64, and importing phongfit no longer
    switches it on (its public calls scope it, see ``phongfit._x64``).
    """
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    if fast_compile:
        flags = os.environ.get("XLA_FLAGS", "")
        if FAST_COMPILE_FLAGS not in flags:
            os.environ["XLA_FLAGS"] = f"{flags} {FAST_COMPILE_FLAGS}".strip()
    if x64:
        import jax

        jax.config.update("jax_enable_x64", True)


def add_output_options(parser: argparse.ArgumentParser, quick_help: str) -> None:
    """``--quick`` and ``--out DIR``, the options every experiment has."""
    parser.add_argument("--quick", action="store_true", help=quick_help)
    parser.add_argument("--out", type=Path, default=None, help="output folder (default "
                        "experiments/results/<study>, its quick/ subfolder with --quick)")


def output_folder(args: argparse.Namespace, study: str) -> Path:
    """Where a run writes: ``--out``, else ``experiments/results/<study>``, or its
    ``quick/`` subfolder for ``--quick`` runs (ignored by git), so that a smoke run never
    replaces a full run's committed results.  Created if missing."""
    out = args.out or (RESULTS / study / "quick" if args.quick else RESULTS / study)
    out.mkdir(parents=True, exist_ok=True)
    return out


def csv_cell(v) -> str:
    """One CSV cell: booleans as true/false, NaN and None empty, other floats to 6 digits
    (``inf`` spelled out)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return "" if v is None else str(v)


def csv_text(rows: list[dict], columns: Sequence[str]) -> str:
    """``rows`` (dicts; missing keys empty) as CSV text with a header of ``columns``."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([csv_cell(r.get(c)) for c in columns])
    return buf.getvalue()


def markdown_table(header: Sequence[str], rows: Iterable[Sequence]) -> list[str]:
    """A Markdown table's lines: ``header``, the rule, one line per row (cells ``str``-ed)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return lines


def write_csv(path: Path, rows: list[dict], columns: Sequence[str]) -> None:
    """:func:`csv_text` written atomically (nothing half-written if the run dies)."""
    write_text(path, csv_text(rows, columns))


def write_figure(fig, path: Path, dpi: int = 110) -> None:
    """A matplotlib figure as PNG, written atomically (nothing half-written if the run
    dies), then closed (so that a study drawing many figures does not keep them all)."""
    import matplotlib.pyplot as plt

    from phongfit.io import atomic_write_bytes

    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi)
    finally:
        plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def write_text(path: Path, text: str) -> None:
    """``text`` written atomically (:func:`phongfit.io.atomic_write_text`)."""
    from phongfit.io import atomic_write_text

    atomic_write_text(path, text)


def extract_revision(revision: str, work: Path) -> Path:
    """The ``phongfit`` package of git ``revision`` extracted into ``work/base`` (for a
    before/after measurement in one run: put the returned folder first on PYTHONPATH)."""
    import subprocess
    import tarfile

    base = work / "base"
    base.mkdir(parents=True)
    archive = subprocess.run(["git", "archive", revision, "phongfit"], cwd=ROOT, check=True,
                             capture_output=True).stdout
    (work / "base.tar").write_bytes(archive)
    with tarfile.open(work / "base.tar") as tf:
        tf.extractall(base, filter="data")
    return base

