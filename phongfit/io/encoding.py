"""Colour encodings: sRGB (IEC 61966-2-1, through colour-science) and linear.

colour-science is imported lazily (it takes seconds), only when sRGB is actually needed.
"""

from __future__ import annotations

from typing import Any

import numpy as np

ENCODINGS = ("srgb", "linear")

def srgb_encode(x: Any) -> np.ndarray:
    """Linear -> sRGB-encoded (IEC 61966-2-1 inverse EOTF, colour-science), float64."""
    from colour.models import eotf_inverse_sRGB

    return np.asarray(eotf_inverse_sRGB(np.asarray(x, dtype=np.float64)), dtype=np.float64)


def srgb_decode(x: Any) -> np.ndarray:
    """sRGB-encoded -> linear (IEC 61966-2-1 EOTF, colour-science), float64."""
    from colour.models import eotf_sRGB

    return np.asarray(eotf_sRGB(np.asarray(x, dtype=np.float64)), dtype=np.float64)
