"""The one check of "a finite number, or InputError naming it" (scene files, fit options,
batch manifests, MTL files): every message starts with what was checked."""

from __future__ import annotations

import math
import numbers
from typing import Any

from .errors import InputError


def short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut short for a one-line message (a huge int, a long list)."""
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001 — an object whose repr fails (e.g. a huge int)
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[:limit - 3] + "..."


def number(value: Any, what: str, *, parse: bool = False, lo: float | None = None,
           hi: float | None = None, open_lo: bool = False, open_hi: bool = False,
           integer: bool = False, max_magnitude: float | None = None) -> float:
    """``value`` as a finite float (an int with ``integer``) within the bounds given.

    Args:
        value: a Python or NumPy number; with ``parse`` also a string ("0.5").  A bool is
            never a number.
        what: names the value in the message (``"scene.json: lights[0].position[1]"``).
        lo, hi: bounds, closed unless ``open_lo``/``open_hi``.
        integer: a whole number is required (returned as int).
        max_magnitude: |value| at most this.

    Raises:
        InputError: "<what>: expected a number, got …", "… expected a finite number …",
            "… expected a whole number …", "… magnitude must be at most …" or
            "… must be in [lo, hi] …" (or ">= lo", "<= hi" with one bound).
    """
    if isinstance(value, bool):
        raise InputError(f"{what}: expected a number, got {short(value)}")
    if parse and isinstance(value, (str, bytes)):
        try:
            value = float(value)
        except ValueError:
            raise InputError(f"{what}: expected a number, got {short(value)}") from None
    if not isinstance(value, numbers.Real):  # Python and NumPy ints and floats
        raise InputError(f"{what}: expected a number, got {short(value)}")
    try:
        v = float(value)
    except OverflowError:  # an int too large for a float
        v = math.inf
    if not math.isfinite(v):
        raise InputError(f"{what}: expected a finite number, got {short(value)}")
    if max_magnitude is not None and abs(v) > max_magnitude:
        raise InputError(f"{what}: magnitude must be at most {max_magnitude:g}, got "
                         f"{short(value)}")
    if integer and int(v) != v:
        raise InputError(f"{what}: expected a whole number, got {short(value)}")
    below = lo is not None and (v <= lo if open_lo else v < lo)
    above = hi is not None and (v >= hi if open_hi else v > hi)
    if below or above:
        if lo is not None and hi is not None:
            span = (("(" if open_lo else "[") + f"{lo:g}, {hi:g}" + (")" if open_hi else "]"))
            bound = f"in {span}"
        elif lo is not None:
            bound = f"{'>' if open_lo else '>='} {lo:g}"
        else:
            bound = f"{'<' if open_hi else '<='} {hi:g}"
        raise InputError(f"{what}: must be {bound}, got {short(value)}")
    if integer:
        return int(value) if isinstance(value, int) else int(v)  # a Python int stays exact
    return v


__all__ = ["number", "short"]
