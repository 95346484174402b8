"""What the benchmark suite runs and how often: :class:`SuiteConfig`, the ``--quick``
preset and the ``--workloads`` parser."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import InputError
from .workloads import WORKLOADS


@dataclass(frozen=True)
class SuiteConfig:
    """What to run and how often.  :func:`quick_config` is the ``--quick`` preset."""

    workloads: tuple[str, ...] = WORKLOADS
    dtype: str = "float32"
    repeats: int = 50          # timed calls of forward / gradient / Jacobian
    fit_repeats: int = 7       # timed whole fits (W3: timed passes over the table)
    baseline_repeats: int = 5  # timed calls / fits of the NumPy, SciPy, PyTorch baselines
    visibility_repeats: int = 3
    quick: bool = False
    scaling: bool = True
    w1_size: int = 256
    w2_size: int = 512
    w3_size: int = 64
    w3_limit: int | None = None
    scaling_pixels: tuple[int, ...] = (64, 128, 256, 512, 1024)
    scaling_lights: tuple[int, ...] = (1, 2, 4, 8, 16)
    scaling_batch: tuple[int, ...] = (1, 4, 16, 64, 256)
    scaling_repeats: int = 20
    torch: bool = True         # run the PyTorch baseline when torch is importable
    scipy: bool = True
    w2_fit: bool = True        # False: W2 without its fit (saves a compilation, for tests)
    w2_vertex: bool = True     # also W2 with "shading": "vertex" (Gouraud), same run
    w3_batched: bool = True    # False: W3 without fit_batch (saves a compilation, for tests)


def quick_config(**overrides: Any) -> SuiteConfig:
    """The ``--quick`` preset: fewer repeats and a smaller scaling sweep (~1–2 min on 2
    cores, most of it XLA compiling)."""
    base = dict(repeats=10, fit_repeats=3, baseline_repeats=2, visibility_repeats=1,
                quick=True, scaling_pixels=(64, 128, 256), scaling_lights=(1, 4, 16),
                scaling_batch=(1, 8, 64), scaling_repeats=5)
    base.update(overrides)
    return SuiteConfig(**base)


def parse_workloads(text: str | Sequence[str]) -> tuple[str, ...]:
    """``"W1,W3"`` → ``("W1", "W3")`` (case-insensitive, in W1–W3 order); ``InputError``
    naming the bad entry otherwise."""
    items = text.split(",") if isinstance(text, str) else list(text)
    names = [s.strip().upper() for s in items if s.strip()]
    bad = [s for s in names if s not in WORKLOADS]
    if bad or not names:
        what = ", ".join(repr(s) for s in bad) if bad else "nothing"
        raise InputError(f"--workloads: unknown workload {what} (expected a comma-separated "
                         f"subset of {','.join(WORKLOADS)})")
    return tuple(w for w in WORKLOADS if w in names)


__all__ = ["SuiteConfig", "quick_config", "parse_workloads"]
