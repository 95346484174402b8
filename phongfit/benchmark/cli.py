"""``phongfit bench``: the arguments and the entry point, for the main CLI to wire in.

>>> parser = argparse.ArgumentParser(); add_arguments(parser)   # doctest: +SKIP
>>> raise SystemExit(run_from_args(parser.parse_args()))        # doctest: +SKIP

Bad options raise :class:`~phongfit.errors.InputError` (the CLI's exit code 2).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .._x64 import scoped
from ..errors import InputError

#: the workload names (== workloads.WORKLOADS; spelled out so that building the CLI's
#: parser imports no JAX)
WORKLOAD_NAMES = ("W1", "W2", "W3")


def default_out(quick: bool) -> Path:
    """``experiments/results/benchmark`` inside a source checkout (the working directory
    has ``experiments/``), else ``phongfit-benchmark``; quick runs go to a ``quick/``
    subfolder so that they never replace a full run's results."""
    base = Path("experiments/results/benchmark") if Path("experiments").is_dir() \
        else Path("phongfit-benchmark")
    return base / "quick" if quick else base


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``phongfit bench``'s options to ``parser``."""
    parser.add_argument("--quick", action="store_true",
                        help="fewer repeats and a smaller scaling sweep (about 1-2 minutes)")
    parser.add_argument("--workloads", default=",".join(WORKLOAD_NAMES),
                        help="comma-separated subset of W1,W2,W3 (default: all)")
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed calls per forward/gradient/Jacobian measurement "
                             "(default 50, --quick 10)")
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32",
                        help="phongfit's dtype (the NumPy/SciPy baselines are float64)")
    parser.add_argument("--out", type=Path, default=None,
                        help="folder for results.json, table.md, scaling.png (default "
                             "experiments/results/benchmark in a checkout, else "
                             "./phongfit-benchmark; --quick adds /quick)")
    parser.add_argument("--no-scaling", action="store_true",
                        help="skip the pixels / lights / batch scaling sweeps")
    parser.add_argument("--no-torch", action="store_true",
                        help="skip the PyTorch baseline even when torch is importable")
    parser.add_argument("--json", action="store_true",
                        help="print the results as JSON on stdout instead of the table")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    parser.add_argument("--processes", action="store_true",
                        help="instead of the suite: whole-process W1 fits (cold, warm, "
                             "served) against a whole-process NumPy/SciPy script, and the "
                             "import times, interleaved (writes processes.json/.md in --out)")
    parser.add_argument("--rounds", type=int, default=None,
                        help="rounds of --processes (default 5, --quick 3)")


def config_from_args(args: argparse.Namespace):
    """The :class:`~phongfit.benchmark.config.SuiteConfig` of parsed arguments
    (``InputError`` on bad values)."""
    from .config import (  # (imported on use: the CLI starts fast)
        SuiteConfig,
        parse_workloads,
        quick_config,
    )

    workloads = parse_workloads(args.workloads)
    overrides: dict = {"workloads": workloads, "dtype": args.dtype,
                       "scaling": not args.no_scaling, "torch": not args.no_torch}
    if args.repeats is not None:
        if args.repeats < 1:
            raise InputError(f"--repeats: must be >= 1, got {args.repeats}")
        overrides["repeats"] = args.repeats
        overrides["fit_repeats"] = max(1, min(args.repeats, 7 if not args.quick else 3))
    if args.quick:
        return quick_config(**overrides)
    return SuiteConfig(**overrides)


@scoped
def run_from_args(args: argparse.Namespace) -> int:
    """Run the suite for parsed arguments, write the results, print the table (or JSON).

    Returns 0.  Raises ``InputError`` for a bad option or an unwritable ``--out``.
    """
    if getattr(args, "processes", False):
        return _run_processes(args)
    cfg = config_from_args(args)
    out = args.out if args.out is not None else default_out(cfg.quick)
    quiet = bool(getattr(args, "quiet", False))

    def log(msg: str) -> None:
        if not quiet:
            print(msg, file=sys.stderr, flush=True)

    from .report import format_report, public, write_results
    from .suite import run_suite

    result = run_suite(cfg, log)
    written = write_results(result, Path(out), result.get("_png"))
    if args.json:
        print(json.dumps(public(result), indent=2))
    else:
        print(format_report(public(result)))
    log("wrote " + ", ".join(str(p) for p in written))
    return 0


def _run_processes(args: argparse.Namespace) -> int:
    from .processes import measure, table

    rounds = args.rounds if args.rounds is not None else (3 if args.quick else 5)
    if rounds < 1:
        raise InputError(f"--rounds: must be >= 1, got {rounds}")
    out = Path(args.out if args.out is not None else default_out(args.quick))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out {out}: {e.strerror}") from e
    result = measure(rounds, quiet=bool(args.quiet))
    text = table(result)
    from ..io import atomic_write_text

    atomic_write_text(out / "processes.json", json.dumps(result, indent=2) + "\n")
    atomic_write_text(out / "processes.md", text)
    print(json.dumps(result, indent=2) if args.json else text)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m phongfit.benchmark``: the same options as ``phongfit bench``."""
    parser = argparse.ArgumentParser(prog="phongfit bench",
                                     description="Run the W1-W3 benchmark suite.")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_from_args(args)
    except InputError as e:
        print(f"phongfit bench: {e}", file=sys.stderr)
        return 2
