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


def quantisation_width(values: Any, step: float, encoding: str) -> np.ndarray:
    r"""The width in linear units of one code value at each entry of ``values`` (..., 4)
    linear RGBA, for codes :math:`q` = ``step`` apart in encoded units (1/255 for 8 bits).

    Linear: :math:`q`.  sRGB: the code bin centred on the entry's encoded value,
    :math:`\mathrm{dec}(e + q/2) - \mathrm{dec}(e - q/2)` with
    :math:`e = \mathrm{enc}(\mathrm{clip}(v, 0, 1))` and the ends clipped to [0, 1] (for a
    value decoded from code k: :math:`\mathrm{dec}((k + ½)q) - \mathrm{dec}((k - ½)q)`; a
    value above 1, a render's highlight, is in the top code's bin, not a negative width),
    so the width follows the slope of the curve.  Alpha is never encoded: :math:`q`.  A value
    rounded to its code has a uniform error over that width, of standard deviation
    width/√12.
    """
    values = np.asarray(values, dtype=np.float64)
    width = np.full(values.shape, float(step))
    if encoding == "srgb":
        e = srgb_encode(np.clip(values[..., :3], 0.0, 1.0))  # above white: code N's bin
        width[..., :3] = (srgb_decode(np.minimum(e + step / 2, 1.0))
                          - srgb_decode(np.maximum(e - step / 2, 0.0)))
    return width
