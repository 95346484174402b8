"""The encoder settings of lossy image files, read from the file and reusable.

A JPEG's quantisation tables and chroma subsampling are stored in the file; with them,
:meth:`JpegCodec.round_trip` encodes and decodes other images exactly as the file's
encoder did (Pillow: the same codes as OpenImageIO's writer for the same settings), which
is what :mod:`phongfit._fit.lossy` needs to estimate a codec's bias.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# The IJG (libjpeg) base tables, Annex K of ITU-T T.81, in natural (row-major) order.
_IJG_LUMA = (16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55,
             14, 13, 16, 24, 40, 57, 69, 56, 14, 17, 22, 29, 51, 87, 80, 62,
             18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92,
             49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99)
_SUBSAMPLING = {0: "4:4:4", 1: "4:2:2", 2: "4:2:0"}


@dataclass(frozen=True)
class JpegCodec:
    """A JPEG file's encoder settings: ``qtables`` (Pillow's ``Image.quantization``, one
    64-tuple per table), ``subsampling`` (Pillow's code: 0 = 4:4:4, 1 = 4:2:2,
    2 = 4:2:0, -1 another layout, Pillow's default then), ``quality`` (the IJG quality
    whose scaled tables these are, None for custom tables)."""

    qtables: tuple[tuple[int, ...], ...]
    subsampling: int
    quality: int | None

    @property
    def name(self) -> str:
        return "jpeg"

    def describe(self) -> str:
        q = f"quality {self.quality}" if self.quality is not None else "custom tables"
        sub = _SUBSAMPLING.get(self.subsampling, "unknown subsampling")
        return f"JPEG ({q}, {sub} chroma, the file's quantisation tables)"

    def round_trip(self, codes: np.ndarray) -> np.ndarray:
        """Encode and decode (H, W, 3) uint8 codes with these settings."""
        from PIL import Image

        buf = io.BytesIO()
        kw = {"qtables": [list(t) for t in self.qtables]}
        if self.subsampling >= 0:
            kw["subsampling"] = self.subsampling
        Image.fromarray(np.ascontiguousarray(codes, np.uint8), "RGB").save(buf, "JPEG", **kw)
        buf.seek(0)
        with Image.open(buf) as im:
            return np.asarray(im.convert("RGB"), np.uint8)



def ijg_quality(luma: Sequence[int]) -> int | None:
    """The IJG quality 1..100 whose scaled luminance table is ``luma`` (natural order),
    None when no quality gives it exactly (an encoder with its own tables).

    libjpeg scales the base table by :math:`s = 5000/Q` (Q < 50) or :math:`200 - 2Q`:
    :math:`\\lfloor (t\\,s + 50)/100 \\rfloor` clipped to 1..255."""
    base = np.asarray(_IJG_LUMA)
    table = np.asarray(luma)
    for q in range(1, 101):
        s = 5000 // q if q < 50 else 200 - 2 * q
        if np.array_equal(np.clip((base * s + 50) // 100, 1, 255), table):
            return q
    return None


def codec_of(path: str | Path, fmt: str) -> JpegCodec | None:
    """The codec of an image file of OpenImageIO format ``fmt``: a :class:`JpegCodec` for a
    JPEG (its tables and subsampling read with Pillow), None for a lossless format."""
    if fmt != "jpeg":
        return None
    from PIL import Image, JpegImagePlugin

    with Image.open(path) as im:
        tables = tuple(tuple(int(v) for v in im.quantization[k])
                       for k in sorted(im.quantization))
        sub = int(JpegImagePlugin.get_sampling(im))
    # Pillow returns the tables in natural order (it converts from zigzag on reading)
    return JpegCodec(tables, sub, ijg_quality(tables[0]) if tables else None)
