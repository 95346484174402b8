"""Images through OpenImageIO, colour encodings through colour-science, Wavefront MTL files.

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
* Every file is written atomically: to a temporary file beside the target (``.name.tmp*.ext``,
  keeping the extension so OpenImageIO picks the format), fsync'ed, then ``os.replace``d onto the
  target (through a symlink to its target). On any failure the temporary file is removed and
  :class:`~phongfit.errors.InputError` is raised; the target is left untouched. Special
  targets — ``-`` (standard output), device nodes (/dev/null, /dev/stdout), FIFOs — are
  written to directly, never renamed over (that would replace the device).
  :func:`atomic_write_texts` writes several files as one operation (all staged, then all
  renamed).
* MTL: ``Ka``/``Kd``/``Ks`` RGB, ``Ns`` the shininess as is (OpenGL's exponent, no rescaling),
  ``d`` the diffuse alpha, optional ``Ke`` emission, ``illum 2``. Reading takes ``d`` (or
  ``1 - Tr``) as the diffuse alpha; ambient and specular alpha read as 1.

colour-science is imported lazily (it takes seconds), only when sRGB is actually needed.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import stat
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import OpenImageIO as oiio

from .errors import InputError

__all__ = [
    "ImageData",
    "atomic_write_text",
    "atomic_write_texts",
    "is_special",
    "read_image",
    "read_metadata",
    "read_mtl",
    "read_mtl_model",
    "srgb_decode",
    "srgb_encode",
    "write_image",
    "write_mtl",
    "mtl_text",
]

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
_ENCODINGS = ("srgb", "linear")


# --------------------------------------------------------------------------- colour encoding

def srgb_encode(x: Any) -> np.ndarray:
    """Linear -> sRGB-encoded (IEC 61966-2-1 inverse EOTF, colour-science), float64."""
    from colour.models import eotf_inverse_sRGB

    return np.asarray(eotf_inverse_sRGB(np.asarray(x, dtype=np.float64)), dtype=np.float64)


def srgb_decode(x: Any) -> np.ndarray:
    """sRGB-encoded -> linear (IEC 61966-2-1 EOTF, colour-science), float64."""
    from colour.models import eotf_sRGB

    return np.asarray(eotf_sRGB(np.asarray(x, dtype=np.float64)), dtype=np.float64)


# --------------------------------------------------------------------------- atomic writes

class _WriteFailed(Exception):
    """A writer callback failed for a reason other than an OSError (e.g. OpenImageIO)."""


_umask: int | None = None


def _new_file_mode() -> int:
    """Mode for a newly created file: 0o666 less the process umask (mkstemp uses 0o600)."""
    global _umask
    if _umask is None:
        try:  # Linux: read it without changing it
            with open("/proc/self/status") as f:
                _umask = next(int(ln.split()[1], 8) for ln in f if ln.startswith("Umask:"))
        except (OSError, StopIteration, ValueError, IndexError):
            _umask = os.umask(0o022)
            os.umask(_umask)
    return 0o666 & ~_umask


def new_folder_mode() -> int:
    """Mode for a newly created folder: 0o777 less the process umask (mkdtemp uses 0o700)."""
    _new_file_mode()  # reads the umask once
    return 0o777 & ~(_umask or 0)


def _unlink_quiet(p: str | Path) -> None:
    try:
        os.unlink(p)
    except OSError:
        pass


def _target(path: str | os.PathLike) -> Path:
    """The file actually replaced: a symlink is written through to its target."""
    p = Path(path)
    return Path(os.path.realpath(p)) if p.is_symlink() else p


STDOUT = "-"


def is_special(path: str | os.PathLike) -> bool:
    """``-`` (standard output) or an existing file that is not a regular file or folder
    (a device node such as /dev/null or /dev/stdout, a FIFO, a socket).  Such targets are
    written to directly: renaming a temporary file over them would replace the device."""
    text = os.fspath(path)
    if text == STDOUT:
        return True
    if os.path.abspath(text).startswith(("/dev/", "/proc/")):
        return True  # /dev/stdout of a shell redirect resolves to a regular file: not ours
    try:
        st = os.stat(path)
    except OSError:
        return False
    return not (stat.S_ISREG(st.st_mode) or stat.S_ISDIR(st.st_mode))


def _write_special(path: str | os.PathLike, write: Callable[[str], None], suffix: str) -> None:
    """Fill a private temporary file with ``write(tmp)`` and copy its bytes to ``path``
    (``-``: standard output), opened for writing without truncation or rename."""
    with tempfile.TemporaryDirectory(prefix=".phongfit-") as folder:
        tmp = os.path.join(folder, "out" + suffix)
        write(tmp)
        with open(tmp, "rb") as src:
            data = src.read()
    if os.fspath(path) == STDOUT:
        import sys

        sys.stdout.flush()
        out = sys.stdout.buffer
        out.write(data)
        out.flush()
        return
    fd = os.open(path, os.O_WRONLY)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
    finally:
        os.close(fd)


def _stage(target: Path, write: Callable[[str], None]) -> str:
    """Create a temp file beside ``target``, fill it with ``write(tmp)``, fsync; return its path.

    The temp name keeps ``target``'s extension last. On failure the temp file is removed and the
    error re-raised.
    """
    directory = target.parent
    if not directory.is_dir():
        raise FileNotFoundError(f"no such directory: {directory}")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.tmp", suffix=target.suffix,
                               dir=directory)
    os.close(fd)
    try:
        write(tmp)
        try:
            mode = os.stat(target).st_mode & 0o7777
        except OSError:
            mode = _new_file_mode()
        os.chmod(tmp, mode)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except BaseException:
        _unlink_quiet(tmp)
        raise
    return tmp


def _commit(staged: list[tuple[str, Path]]) -> None:
    """``os.replace`` each staged temp file onto its target; on failure remove remaining temps."""
    for i, (tmp, target) in enumerate(staged):
        try:
            os.replace(tmp, target)
        except BaseException:
            for t, _ in staged[i:]:
                _unlink_quiet(t)
            raise


def _reason(e: BaseException) -> str:
    """One line saying why; an OSError's strerror without our temp file's name."""
    if isinstance(e, OSError) and e.strerror:
        return e.strerror
    return " ".join(str(e).split()) or type(e).__name__


def _write_files(files: list[tuple[Path, Callable[[str], None]]], what: str,
                 remove: Path | None = None) -> None:
    """Atomically write each (path, writer) — all staged first, then all renamed.

    ``remove``, if given and present, is deleted after the renames (a stale sidecar). Errors
    become ``InputError("<first path>: cannot write <what>: <reason>")``.
    """
    staged: list[tuple[str, Path]] = []
    special = [(p, w) for p, w in files if is_special(p)]
    where = files[0][0]
    try:
        for path, write in files:
            if not is_special(path):
                where = path
                target = _target(path)
                staged.append((_stage(target, write), target))
        for path, write in special:  # after every regular file is staged (validated)
            where = path
            _write_special(path, write, Path(os.fspath(path)).suffix)
        where = files[0][0]
        _commit(staged)
        if remove is not None and _is_own_sidecar(remove):
            _unlink_quiet(remove)
    except (OSError, _WriteFailed) as e:
        for tmp, _ in staged:
            _unlink_quiet(tmp)
        raise InputError(f"{where}: cannot write {what}: {_reason(e)}") from e


def _text_writer(text: str) -> Callable[[str], None]:
    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write(text)

    return write


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically; ``InputError`` if it cannot be written.

    ``-`` writes to standard output; a device node or FIFO is written to directly."""
    atomic_write_texts([(path, text)])


def atomic_write_texts(outputs: list[tuple[str | os.PathLike, str]]) -> None:
    """Write several text files as one operation: every one is staged (written to its
    temporary file) before any is renamed into place, so a failure leaves none of them
    changed."""
    _write_files([(p if os.fspath(p) == STDOUT else Path(p), _text_writer(t))
                  for p, t in outputs], "file")


# --------------------------------------------------------------------------- images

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
        """Per-pixel width (H, W, 4) of one quantisation code in linear units; None for float.

        For sRGB files the RGB width follows the slope of the sRGB curve at each pixel's value
        (alpha is unencoded); a uniform quantisation error has standard deviation width/sqrt(12).
        """
        if self.quantization_step is None:
            return None
        q = self.quantization_step
        width = np.full(self.pixels.shape, q)
        if self.encoding == "srgb":
            e = srgb_encode(self.pixels[..., :3])
            width[..., :3] = (srgb_decode(np.minimum(e + q / 2, 1.0))
                              - srgb_decode(np.maximum(e - q / 2, 0.0)))
        return width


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
    if enc not in _ENCODINGS:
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
    ``metadata`` goes). Atomic; any failure — bad extension/bits/encoding, non-finite pixels,
    missing or unwritable directory, an OpenImageIO error — raises ``InputError`` and leaves
    no file behind.
    """
    p = Path(path)
    fmt = _format_of(p)
    enc = _check_encoding(p, encoding)
    nbits = _DEFAULT_BITS[fmt] if bits is None else bits
    if nbits not in _ALLOWED_BITS[fmt]:
        raise InputError(f"{p}: {p.suffix} supports bits "
                         f"{' or '.join(map(str, _ALLOWED_BITS[fmt]))}, not {bits}")
    is_float = fmt in _ALWAYS_FLOAT or nbits == 32
    if is_float and enc == "srgb":
        raise InputError(f"{p}: float {p.suffix} images are always linear; "
                         "encoding 'srgb' applies to 8/16-bit formats only")
    enc = "linear" if is_float else (enc or "srgb")

    a = np.asarray(rgba, dtype=np.float64)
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
            raise _WriteFailed(oiio.geterror() or f"no OpenImageIO writer for {p.suffix}")
        try:
            if not out.open(tmp, spec) or not out.write_image(data):
                raise _WriteFailed(out.geterror() or oiio.geterror() or "OpenImageIO error")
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
    _write_files(files, "image", remove=remove)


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
    from .limits import require_regular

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
            raise InputError(f"{path}: cannot read metadata {where}: {_reason(e)}") from e
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: malformed metadata in {where}: {e}") from e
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
        from .limits import check_image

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


# --------------------------------------------------------------------------- MTL

_MTL_COLOURS = (("Ka", "ambient"), ("Kd", "diffuse"), ("Ks", "specular"), ("Ke", "emission"))


def _num(v: Any, what: str) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise InputError(f"{what}: expected a number, got {v!r}") from None
    if not math.isfinite(x):
        raise InputError(f"{what}: expected a finite number, got {v!r}")
    return x


#: The comment line naming the shading model of an MTL's ``Ns``/``Ks`` (``phongfit convert``).
MTL_MODEL_COMMENT = "# phongfit model:"


def write_mtl(path: str | os.PathLike, material: Mapping[str, Any],
              name: str | None = "phongfit", *, model: str | None = None,
              statements: Mapping[str, float] | None = None,
              comments: tuple[str, ...] = ()) -> None:
    """Write ``material`` as a one-material Wavefront MTL, atomically.

    ``material`` has :func:`read_mtl`'s keys: ambient/diffuse/specular (RGB or RGBA),
    shininess, optional emission (RGB); missing keys are left out. ``d`` is the diffuse alpha
    (1 when absent). ``name=None`` takes ``material["name"]``, else "phongfit".
    ``model`` adds the line ``# phongfit model: MODEL`` (read by :func:`read_mtl_model`),
    ``statements`` extra numeric statements (e.g. ``{"Pr": 0.3}``), ``comments`` lines
    written as ``# ...``.
    """
    atomic_write_text(path, mtl_text(path, material, name, model=model,
                                     statements=statements, comments=comments))


def mtl_text(path: str | os.PathLike, material: Mapping[str, Any],
             name: str | None = "phongfit", *, model: str | None = None,
             statements: Mapping[str, float] | None = None,
             comments: tuple[str, ...] = ()) -> str:
    """The text :func:`write_mtl` writes (validated; ``path`` only names errors)."""
    if name is None:
        name = str(material.get("name") or "phongfit")
    if not name or any(c.isspace() for c in name):
        raise InputError(f"{path}: MTL material name must be one non-empty word, got {name!r}")
    unknown = set(material) - {"ambient", "diffuse", "specular", "emission", "shininess",
                               "name"}
    if unknown:
        raise InputError(f"{path}: unknown material field(s) {', '.join(sorted(unknown))}")
    lines = ["# Wavefront MTL written by phongfit"]
    lines += [f"# {c}" for c in comments]
    if model is not None:
        lines.append(f"{MTL_MODEL_COMMENT} {model}")
    lines.append(f"newmtl {name}")
    alpha = 1.0
    for key, field in _MTL_COLOURS:
        if field not in material or material[field] is None:
            continue
        v = list(np.ravel(np.asarray(material[field], dtype=object)))
        if np.ndim(material[field]) != 1 or len(v) not in (3, 4):
            raise InputError(f"{path}: material.{field}: expected 3 or 4 numbers, got {len(v)}")
        vals = [_num(x, f"{path}: material.{field}[{i}]") for i, x in enumerate(v)]
        lines.append(f"{key} " + " ".join(repr(x) for x in vals[:3]))
        if field == "diffuse" and len(vals) == 4:
            alpha = vals[3]
    if material.get("shininess") is not None:
        lines.append(f"Ns {_num(material['shininess'], f'{path}: material.shininess')!r}")
    if "diffuse" in material:
        lines.append(f"d {alpha!r}")
    for key, value in (statements or {}).items():
        lines.append(f"{key} {_num(value, f'{path}: {key}')!r}")
    lines.append("illum 2")
    return "\n".join(lines) + "\n"


def read_mtl_model(path: str | os.PathLike) -> str | None:
    """The model named by a ``# phongfit model: MODEL`` line of an MTL file, else None (a
    plain MTL's ``Ns`` is Blinn-Phong's exponent: the Wavefront spec's ``illum 2`` highlight
    is (N·H)^Ns)."""
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise InputError(f"{path}: cannot read MTL: {_reason(e)}") from e
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith(MTL_MODEL_COMMENT):
            return line[len(MTL_MODEL_COMMENT):].strip() or None
    return None


def read_mtl(path: str | os.PathLike, name: str | None = None) -> dict:
    """Read one material (``name``, or the first) from a Wavefront MTL file.

    Returns ``{"name", "ambient", "diffuse", "specular", "emission", "shininess"}`` with only
    the fields the file has; colours are RGBA lists, the diffuse alpha from ``d`` (or
    ``1 - Tr``, else 1), ambient/specular alpha 1; emission is RGB. ``InputError`` for a missing
    file, an unknown material or a malformed line (named by line number).
    """
    from .limits import require_regular

    p = require_regular(path, "MTL")
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise InputError(f"{p}: cannot read MTL: {_reason(e)}") from e

    materials: dict[str, dict] = {}
    current: dict | None = None
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        key, *args = line.split()
        where = f"{p}:{lineno}"
        if key == "newmtl":
            if not args:
                raise InputError(f"{where}: newmtl without a name")
            mname = " ".join(args)
            current = {"name": mname}
            materials.setdefault(mname, current)  # a repeated name: the first definition wins
            continue
        if key not in ("Ka", "Kd", "Ks", "Ke", "Ns", "d", "Tr"):
            continue  # illum, Ni, maps, ... are not ours
        if current is None:
            raise InputError(f"{where}: {key} before any newmtl")
        if key in ("Ka", "Kd", "Ks", "Ke"):
            if args and args[0] in ("spectral", "xyz"):
                raise InputError(f"{where}: {key} {args[0]} colours are not supported")
            if len(args) not in (1, 3):
                raise InputError(f"{where}: {key} expects 3 numbers, got {len(args)}")
            vals = [_num(a, f"{where}: {key}") for a in args]
            current[key] = vals * 3 if len(vals) == 1 else vals
        else:
            nums = [a for a in args if a != "-halo"]  # "d -halo 0.5"
            if len(nums) != 1:
                raise InputError(f"{where}: {key} expects one number")
            current[key] = _num(nums[0], f"{where}: {key}")

    if not materials:
        raise InputError(f"{p}: no materials (no newmtl line)")
    if name is None:
        m = next(iter(materials.values()))
    elif name in materials:
        m = materials[name]
    else:
        raise InputError(f"{p}: no material named {name!r} (have: {', '.join(materials)})")

    alpha = m["d"] if "d" in m else (1.0 - m["Tr"] if "Tr" in m else 1.0)
    out: dict[str, Any] = {"name": m["name"]}
    for key, field in _MTL_COLOURS:
        if key in m:
            if field == "emission":
                out[field] = list(m[key])
            else:
                out[field] = list(m[key]) + [alpha if field == "diffuse" else 1.0]
    if "Ns" in m:
        out["shininess"] = m["Ns"]
    return out
