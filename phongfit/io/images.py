"""Images through OpenImageIO, with their colour encoding and phongfit metadata.

Conventions
-----------
* In memory an image is linear, straight (not premultiplied) RGBA, shape (H, W, 4), row 0 at the
  top. Alpha is coverage/opacity and is never colour-encoded.
* Formats, chosen by the file extension (DESIGN.md, CLI contract):

  ==============  ==========================  =======================  ==========================
  extension       pixel type (``bits``)       default encoding         channels written
  ==============  ==========================  =======================  ==========================
  .exr            float32 (32, default),      linear (always)          RGBA
                  half (16)
  .hdr            RGBE float (32)             linear (always)          RGB; negatives stored as 0
  .tif / .tiff    uint8 (8), uint16 (16,      sRGB (ints) /            RGBA
                  default), float32 (32)      linear (float)
  .png            uint8 (8, default),         sRGB                     RGBA
                  uint16 (16)
  .jpg / .jpeg    uint8 (8)                   sRGB                     RGB (lossy, quality 95)
  ==============  ==========================  =======================  ==========================

  Integer formats are sRGB-encoded with colour-science unless ``encoding="linear"``; values are
  clipped to [0, 1] and rounded to the nearest code. Float formats are always linear. Formats
  without alpha (.hdr, .jpg) drop it (RGB is left as is, not composited).
* Reading (:func:`read_image`) accepts anything OpenImageIO reads. Integer images are decoded
  from sRGB unless the file itself declares a linear colour space (OpenImageIO reports
  ``oiio:ColorSpace`` as linear, e.g. a PNG written here with ``encoding="linear"``) or the
  caller passes ``encoding="linear"``; ``encoding="srgb"`` forces decoding. Grey images are
  replicated to RGB; a missing alpha channel reads as 1 (``ImageData.has_alpha`` says which).
  Pixels outside an EXR data window read as 0 (OpenEXR's convention).
* Metadata (e.g. the scene that produced a render, so that a fit can run from the image alone)
  is one JSON-able dict stored in exactly one place:
    - .exr and .png: the header string attribute ``"phongfit:scene"`` holding the JSON text
      (an EXR attribute, a PNG tEXt chunk);
    - every other format (.tif, .hdr, .jpg, whose OpenImageIO writers drop custom attributes):
      a sidecar ``<image path>.json`` (e.g. ``render.jpg.json``), the plain JSON dict, so it can
      be passed as a scene file directly.
  After :func:`write_image`, ``<image path>.json`` exists when metadata was given and the
  format cannot hold it in its header.  Only a sidecar phongfit wrote is ever replaced or
  removed (one whose text is exactly phongfit's serialisation of the JSON object it holds);
  a user's file of that name (a scene file called ``render.tif.json``) is kept, and a write
  that would need to replace it is refused. Header formats (.exr, .png) never touch it.
  :func:`read_metadata` looks in the header first, then for the sidecar.
* Files are written atomically (:mod:`.files`): the image and its sidecar are staged
  together, then renamed.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import OpenImageIO as oiio

from ..errors import InputError
from .encoding import ENCODINGS, quantisation_width, srgb_decode, srgb_encode
from .files import WriteFailed, is_special, reason_of, unlink_quiet, write_files

METADATA_ATTRIBUTE = "phongfit:scene"
SIDECAR_SUFFIX = ".json"

# extension -> OpenImageIO format name
_FORMATS = {
    ".exr": "openexr", ".hdr": "hdr", ".tif": "tiff", ".tiff": "tiff",
    ".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg",
}
_DEFAULT_BITS = {"openexr": 32, "hdr": 32, "tiff": 16, "png": 8, "jpeg": 8}
_ALLOWED_BITS = {"openexr": (16, 32), "hdr": (32,), "tiff": (8, 16, 32), "png": (8, 16),
                 "jpeg": (8,)}
_NO_ALPHA = {"hdr", "jpeg"}
_ALWAYS_FLOAT = {"openexr", "hdr"}
# Formats whose OpenImageIO writer/reader round-trip a custom string attribute (tested).
_HEADER_METADATA = {"openexr", "png"}


@dataclass(frozen=True, eq=False)
class ImageData:
    """An image read by :func:`read_image`.

    pixels: (H, W, 4) float64, linear, straight alpha (read-only array).
    bits: bits per sample of the file (8, 16, 32; half floats are 16 with ``is_float``).
    is_float: the file stores floating-point samples.
    encoding: "srgb" or "linear" — how the file's RGB was decoded.
    quantization_step: one code in encoded units (1/255, 1/65535, ...); None for float files.
    metadata: the phongfit metadata dict (header or sidecar), or None.
    has_alpha: the file has an alpha channel (else alpha is 1).
    channels: the file's channel count.
    format: OpenImageIO's format name ("openexr", "png", ...).
    """

    path: str
    pixels: np.ndarray
    bits: int
    is_float: bool
    encoding: str
    quantization_step: float | None
    metadata: dict | None
    has_alpha: bool
    channels: int
    format: str

    @property
    def height(self) -> int:
        return self.pixels.shape[0]

    @property
    def width(self) -> int:
        return self.pixels.shape[1]

    def quantization_step_linear(self) -> np.ndarray | None:
        """Per-pixel width (H, W, 4) of one quantisation code in linear units
        (:func:`~phongfit.io.encoding.quantisation_width`); None for float files."""
        if self.quantization_step is None:
            return None
        return quantisation_width(self.pixels, self.quantization_step, self.encoding)


def _format_of(path: Path) -> str:
    fmt = _FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise InputError(f"{path}: unsupported image format {path.suffix or '(no extension)'!r}"
                         f" (use {', '.join(_FORMATS)})")
    return fmt


def _check_encoding(path: str | Path, encoding: str | None) -> str | None:
    if encoding is None:
        return None
    enc = str(encoding).lower()
    if enc not in ENCODINGS:
        raise InputError(f"{path}: unknown encoding {encoding!r} (use 'srgb' or 'linear')")
    return enc


def _metadata_text(metadata: Mapping | None) -> str | None:
    if metadata is None:
        return None
    if not isinstance(metadata, Mapping):
        raise TypeError(f"metadata must be a dict, not {type(metadata).__name__}")
    return json.dumps(dict(metadata), allow_nan=False, indent=None, separators=(",", ":"))


def write_image(path: str | os.PathLike, rgba: Any, *, encoding: str | None = None,
                bits: int | None = None, metadata: Mapping | None = None) -> None:
    """Write a linear straight-alpha RGBA image (H, W, 4; RGB (H, W, 3) gets alpha 1).

    The format follows the extension (see the module docstring for bits, encodings and where
    ``metadata`` goes). Pixels are real linear values (float, int, or bool as 0 and 1);
    complex, string and object arrays are refused, not cast, and so are uint8/uint16 arrays
    above 1 (an image's codes, not linear values). Atomic; any failure — bad
    extension/bits/encoding, non-real or non-finite pixels, missing or unwritable directory,
    an OpenImageIO error — raises ``InputError`` and leaves no file behind.
    """
    p = Path(path)
    fmt = _format_of(p)
    enc = _check_encoding(p, encoding)
    nbits = _DEFAULT_BITS[fmt] if bits is None else bits
    if nbits not in _ALLOWED_BITS[fmt]:
        raise InputError(f"{p}: {p.suffix} supports bits "
                         f"{' or '.join(map(str, _ALLOWED_BITS[fmt]))}, not {bits!r}")
    is_float = fmt in _ALWAYS_FLOAT or nbits == 32
    if is_float and enc == "srgb":
        raise InputError(f"{p}: float {p.suffix} images are always linear; "
                         "encoding 'srgb' applies to 8/16-bit formats only")
    enc = "linear" if is_float else (enc or "srgb")

    try:
        a = np.asarray(rgba)
    except (TypeError, ValueError):  # ragged nested lists
        raise InputError(f"{p}: cannot write image: rgba is not an array of numbers") from None
    if a.dtype.kind not in "biuf":  # complex lost its imaginary part; str was parsed
        raise InputError(f"{p}: cannot write image: rgba must hold real numbers, got "
                         f"{a.dtype} pixels")
    if a.dtype in (np.uint8, np.uint16) and a.size and int(a.max()) > 1:
        # an image's codes, not linear values: written as such, every code above 1 was white
        raise InputError(f"{p}: cannot write image: rgba holds {a.dtype} codes up to "
                         f"{int(a.max())}, not linear values in [0, 1]; decode them first "
                         f"(codes / {255 if a.dtype == np.uint8 else 65535}, then "
                         "phongfit.io.srgb_decode for sRGB)")
    a = a.astype(np.float64)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.shape[0] == 0 or a.shape[1] == 0:
        raise InputError(f"{p}: cannot write image: expected (H, W, 4) pixels, got {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{p}: cannot write image: pixels contain NaN or Inf")
    if a.shape[2] == 3:
        a = np.concatenate([a, np.ones(a.shape[:2] + (1,))], axis=2)
    if fmt in _NO_ALPHA:
        a = a[..., :3]
    if fmt == "hdr":
        a = np.maximum(a, 0.0)  # RGBE cannot store negative values

    if is_float and nbits == 16 and np.abs(a).max() > np.finfo(np.float16).max:
        raise InputError(f"{p}: cannot write image: values exceed the half-float range "
                         "(use bits=32)")
    if is_float:
        pix_type = "half" if nbits == 16 else "float"
        data = a.astype(np.float16 if nbits == 16 else np.float32)
    else:
        a = a.copy()
        if enc == "srgb":
            a[..., :3] = srgb_encode(np.clip(a[..., :3], 0.0, 1.0))
        top = (1 << nbits) - 1
        pix_type = "uint8" if nbits == 8 else "uint16"
        data = np.rint(np.clip(a, 0.0, 1.0) * top).astype(np.uint8 if nbits == 8 else np.uint16)
    data = np.ascontiguousarray(data)

    meta_text = _metadata_text(metadata)
    in_header = fmt in _HEADER_METADATA
    h, w, nch = data.shape
    spec = oiio.ImageSpec(w, h, nch, pix_type)
    spec.attribute("DateTime", "")  # no timestamp: the same pixels give the same file
    if nch == 4:
        spec.attribute("oiio:UnassociatedAlpha", 1)  # straight alpha: no (un)premultiplying
    if not is_float:
        spec.attribute("oiio:ColorSpace", "sRGB" if enc == "srgb" else "linear")
    if fmt == "jpeg":
        spec.attribute("Compression", "jpeg:95")
    if meta_text is not None and in_header:
        spec.attribute(METADATA_ATTRIBUTE, meta_text)

    def write_pixels(tmp: str) -> None:
        out = oiio.ImageOutput.create(str(p))  # plugin from the real extension
        if out is None:
            raise WriteFailed(oiio.geterror() or f"no OpenImageIO writer for {p.suffix}")
        try:
            if not out.open(tmp, spec) or not out.write_image(data):
                raise WriteFailed(out.geterror() or oiio.geterror() or "OpenImageIO error")
        finally:
            out.close()

    sidecar = _sidecar_path(p)
    files: list[tuple[Path, Callable[[str], None]]] = [(p, write_pixels)]
    remove = None
    if is_special(p):
        if meta_text is not None and not in_header:
            raise InputError(f"{p}: a {p.suffix} image written to a device or pipe cannot "
                             "carry its scene (it needs a sidecar file); use .exr or .png")
    elif meta_text is not None and not in_header:
        if (sidecar.exists() or sidecar.is_symlink()) and not _is_own_sidecar(sidecar):
            raise InputError(f"{sidecar}: exists and is not a sidecar phongfit wrote; not "
                             "overwriting it (move it, or write .exr/.png, which keep the "
                             "scene in the header)")
        text = _sidecar_text(metadata)
        files.append((sidecar, lambda tmp: Path(tmp).write_text(text, encoding="utf-8")))
    elif not in_header:
        remove = sidecar  # a stale sidecar of an earlier write of this format
    def drop_stale_sidecar() -> None:
        if remove is not None and _is_own_sidecar(remove):
            unlink_quiet(remove)

    write_files(files, "image", after=drop_stale_sidecar)


def _sidecar_path(path: Path) -> Path:
    return path.with_name(path.name + SIDECAR_SUFFIX)


def _sidecar_text(metadata: Mapping) -> str:
    return json.dumps(dict(metadata), indent=2, allow_nan=False) + "\n"


def _is_own_sidecar(path: Path) -> bool:
    """Whether ``path`` is a sidecar phongfit wrote: a regular file (not a link) whose
    text is exactly :func:`write_image`'s serialisation of the JSON object it holds.
    Anything else (a hand-written scene file of that name, a link) is the user's."""
    try:
        if path.is_symlink() or not path.is_file() or path.stat().st_size > 64 * 2**20:
            return False
        text = path.read_text(encoding="utf-8")
        meta = json.loads(text)
        return isinstance(meta, dict) and text == _sidecar_text(meta)
    except (OSError, ValueError, RecursionError):
        return False


def _first_line(msg: str, fallback: str) -> str:
    lines = [ln.strip() for ln in (msg or "").splitlines() if ln.strip()]
    return lines[0] if lines else fallback


@contextlib.contextmanager
def _native_stderr_muted():
    """Mute file descriptor 2 while a file is decoded: libpng and other codecs print their
    own messages there, and the reader's one-line ``InputError`` already says it."""
    try:
        saved = os.dup(2)
    except OSError:  # no stderr at all
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def _open_input(path: str | Path) -> oiio.ImageInput:
    from ..limits import require_regular

    p = require_regular(path, "image")  # a FIFO would block the decoder
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)  # keep straight alpha as stored
    inp = oiio.ImageInput.open(str(p), config)
    if inp is None:
        raise InputError(f"{p}: cannot read image: "
                         f"{_first_line(oiio.geterror(), 'unknown format or corrupt file')}")
    return inp


def _metadata_from(path: Path, spec: oiio.ImageSpec) -> dict | None:
    """Header attribute first, then the sidecar; InputError if either is malformed."""
    text = spec.getattribute(METADATA_ATTRIBUTE)
    where = f"{METADATA_ATTRIBUTE} header"
    if not isinstance(text, str):
        sidecar = _sidecar_path(path)
        if not sidecar.is_file():
            return None
        where = str(sidecar)
        try:
            text = sidecar.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise InputError(f"{path}: cannot read metadata {where}: {reason_of(e)}") from e
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: malformed metadata in {where}: {e}") from e
    except RecursionError:
        raise InputError(f"{path}: malformed metadata in {where}: nested too deeply") from None
    except ValueError as e:  # e.g. an integer beyond the digit limit
        raise InputError(f"{path}: malformed metadata in {where}: "
                         f"{' '.join(str(e).split())}") from None
    if not isinstance(meta, dict):
        raise InputError(f"{path}: malformed metadata in {where}: expected a JSON object")
    return meta


def read_metadata(path: str | os.PathLike) -> dict | None:
    """The metadata dict stored with an image (header ``phongfit:scene`` or sidecar), or None."""
    p = Path(path)
    inp = _open_input(p)
    try:
        return _metadata_from(p, inp.spec())
    finally:
        inp.close()


def _channel_index(names: list[str], wanted: str) -> int | None:
    for i, n in enumerate(names):
        if n.split(".")[-1].upper() == wanted:
            return i
    return None


def read_image(path: str | os.PathLike, *, encoding: str | None = None) -> ImageData:
    """Read an image as linear straight RGBA float64 (see the module docstring).

    ``InputError`` for a missing, unreadable or corrupt file, an unsupported layout (deep or
    volume images) and NaN/Inf pixels.
    """
    p = Path(path)
    enc_req = _check_encoding(p, encoding)
    with _native_stderr_muted():
        return _read_image(p, enc_req)


def _read_image(p: Path, enc_req: str | None) -> ImageData:
    inp = _open_input(p)
    try:
        spec = inp.spec()
        fmt_name = inp.format_name()
        from ..limits import check_image

        check_image(spec.width, spec.height, spec.nchannels, p)  # from the header, pre-decode
        check_image(spec.full_width, spec.full_height, 4, p)
        if spec.deep or spec.depth > 1:
            raise InputError(f"{p}: cannot read image: deep and volume images are not supported")
        base = spec.format.basetype
        is_float = base in (oiio.BASETYPE.HALF, oiio.BASETYPE.FLOAT, oiio.BASETYPE.DOUBLE)
        unsigned = base in (oiio.BASETYPE.UCHAR, oiio.BASETYPE.UINT16, oiio.BASETYPE.UINT)
        # Unsigned ints are read natively and scaled here in float64 (exact codes / (2^n - 1));
        # OpenImageIO's own conversion goes through float32.
        raw = inp.read_image(format=spec.format if unsigned else "double")
        if raw is None:
            raise InputError(f"{p}: cannot read image: "
                             f"{_first_line(inp.geterror(), 'corrupt or truncated file')}")
        metadata = _metadata_from(p, spec)
    finally:
        inp.close()

    raw = np.asarray(raw).reshape(spec.height, spec.width, spec.nchannels)
    if unsigned:
        raw = raw.astype(np.float64) / np.iinfo(raw.dtype).max
    raw = raw.astype(np.float64, copy=False)
    bits = spec.format.size() * 8
    bps = spec.get_int_attribute("oiio:BitsPerSample", 0)
    if not is_float and 0 < bps < bits:
        bits = bps
    if is_float and not np.isfinite(raw).all():
        raise InputError(f"{p}: image contains NaN or Inf pixels")

    # Channels -> RGBA.
    names = list(spec.channelnames)
    nch = spec.nchannels
    ia = spec.alpha_channel if spec.alpha_channel >= 0 else _channel_index(names, "A")
    colour_idx = [i for i in range(nch) if i != ia]
    rgb_idx = [_channel_index(names, c) for c in "RGB"]
    if None in rgb_idx:
        rgb_idx = colour_idx[:3] if len(colour_idx) >= 3 else [colour_idx[0]] * 3
    rgba = np.empty((spec.height, spec.width, 4))
    rgba[..., :3] = raw[..., rgb_idx]
    rgba[..., 3] = raw[..., ia] if ia is not None else 1.0

    # Encoding.
    if is_float:
        if enc_req == "srgb":
            raise InputError(f"{p}: float images are linear; encoding 'srgb' applies to "
                             "8/16-bit images only")
        enc = "linear"
    elif enc_req is not None:
        enc = enc_req
    else:
        cs = str(spec.get_string_attribute("oiio:ColorSpace", "")).lower()
        enc = "linear" if cs.startswith("lin") else "srgb"
    if enc == "srgb":
        rgba[..., :3] = srgb_decode(rgba[..., :3])

    # Place the data window in the display window (EXR); outside reads as 0.
    if (spec.x, spec.y, spec.width, spec.height) != (spec.full_x, spec.full_y,
                                                     spec.full_width, spec.full_height) \
            and spec.full_width > 0 and spec.full_height > 0:
        full = np.zeros((spec.full_height, spec.full_width, 4))
        y0, x0 = spec.y - spec.full_y, spec.x - spec.full_x
        ys = slice(max(y0, 0), min(y0 + spec.height, spec.full_height))
        xs = slice(max(x0, 0), min(x0 + spec.width, spec.full_width))
        if ys.start < ys.stop and xs.start < xs.stop:
            full[ys, xs] = rgba[ys.start - y0:ys.stop - y0, xs.start - x0:xs.stop - x0]
        rgba = full

    rgba.setflags(write=False)
    return ImageData(
        path=str(p), pixels=rgba, bits=bits, is_float=is_float, encoding=enc,
        quantization_step=None if is_float else 1.0 / ((1 << bits) - 1),
        metadata=metadata, has_alpha=ia is not None, channels=nch, format=fmt_name,
    )
