r"""Resource limits: how much memory a request needs, estimated before anything is
allocated, against a budget; and input files that must be regular files.

The budget is ``PHONGFIT_MAX_MEMORY`` (bytes, or with a K/M/G/T suffix) or
:func:`set_budget` (the CLI's ``--max-memory``); by default half of the memory the
system has available (``MemAvailable``).  A request beyond it raises
:class:`~phongfit.errors.InputError` naming what is too large and by how much, so the
CLI exits 2 instead of running the machine out of memory.

The estimates are upper-bound models of the arrays phongfit allocates (measured
orders, not exact counts):

* G-buffer: per shading sample (pixels × samples per pixel) about 200 bytes (rays,
  hits, normals, view vectors and positions in float64, the mask and indices);
* shading: per sample and light node (a tube light is ``samples`` nodes) about 80
  bytes of float64 terms, plus 100 bytes per sample for the pixel layer;
* tessellated teapot: 32 patches × 2t² triangles at about 400 bytes each (vertices,
  normals and the rasterizer's per-triangle arrays);
* image decode: width × height × channels × 8 bytes, three times (raw, RGBA, encoded);
* fits: the design (about 100 bytes per pixel and light node) and, per start, the
  variable-projection residuals (about 100 bytes per pixel).
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path

from .errors import InputError

DEFAULT_FRACTION = 0.5
_budget_override: int | None = None

GBUFFER_BYTES_PER_SAMPLE = 200
SHADING_BYTES_PER_SAMPLE_NODE = 80
PIXEL_BYTES = 100
TRIANGLE_BYTES = 400
FIT_BYTES_PER_PIXEL_NODE = 100
FIT_BYTES_PER_PIXEL_START = 100


def parse_bytes(text: str | int | float) -> int:
    """``"2G"``, ``"512M"``, ``"1.5e9"`` → bytes (powers of 1024 for the suffixes)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([kKmMgGtT]?)i?[bB]?\s*",
                     str(text))
    if m is None:
        raise InputError(f"memory budget: expected bytes such as 4G or 512M, got {text!r}")
    value = float(m.group(1)) * 1024 ** " kmgt".index(m.group(2).lower() or " ")
    if not 1 <= value < 2**63:
        raise InputError(f"memory budget: must be at least 1 byte, got {text!r}")
    return int(value)


def set_budget(value: str | int | None) -> None:
    """Set (or with None, clear) the budget for this process (the CLI's --max-memory)."""
    global _budget_override
    _budget_override = None if value is None else parse_bytes(value)


def _available() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return 8 * 2**30


def budget() -> int:
    """The memory budget in bytes (see the module docstring)."""
    if _budget_override is not None:
        return _budget_override
    env = os.environ.get("PHONGFIT_MAX_MEMORY")
    if env:
        return parse_bytes(env)
    return int(DEFAULT_FRACTION * _available())


def _fmt(n: float) -> str:
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} bytes"


def check(nbytes: float, what: str) -> None:
    """InputError when ``nbytes`` is beyond the budget."""
    limit = budget()
    if nbytes > limit:
        raise InputError(f"{what} needs about {_fmt(nbytes)} of memory, beyond the budget of "
                         f"{_fmt(limit)} (make it smaller, or raise the budget with "
                         "--max-memory / PHONGFIT_MAX_MEMORY)")


def light_nodes(lights) -> int:
    """Shading evaluations per sample: one per light, ``samples`` per tube light."""
    return sum(int(getattr(light, "samples", 1)) for light in lights) + 1


def scene_bytes(scene) -> float:
    """Estimated peak bytes of rendering ``scene`` (see the module docstring)."""
    im = scene.image
    samples = float(im.width) * float(im.height) * float(im.samples_per_pixel)
    total = samples * (GBUFFER_BYTES_PER_SAMPLE + PIXEL_BYTES
                       + SHADING_BYTES_PER_SAMPLE_NODE * light_nodes(scene.lights))
    tess = getattr(scene.geometry, "tessellation", None)
    if tess is not None:
        total += 32.0 * 2.0 * float(tess) ** 2 * TRIANGLE_BYTES
    return total


def check_scene(scene, what: str = "rendering the scene") -> None:
    im = scene.image
    check(scene_bytes(scene), f"{what} ({im.width}x{im.height}, {im.samples_per_pixel} "
          f"samples per pixel, {light_nodes(scene.lights) - 1} light nodes)")


def check_fit_memory(views, dtype: str, starts: int) -> None:
    """A fit of ``views`` with ``starts`` starts: the scenes' G-buffers and designs and
    the per-start work, summed over views."""
    total = 0.0
    for v in views:
        sc = v.scene
        im = sc.image
        pixels = float(im.width) * float(im.height)
        samples = pixels * float(im.samples_per_pixel)
        total += scene_bytes(sc) + samples * FIT_BYTES_PER_PIXEL_NODE * light_nodes(sc.lights)
        total += pixels * FIT_BYTES_PER_PIXEL_START * max(int(starts), 1)
    check(total, f"the fit ({len(views)} view(s), {int(starts)} start(s))")


def check_image(width: int, height: int, channels: int, path) -> None:
    """Decoding an image of this header size (before any pixel is read)."""
    check(3.0 * 8.0 * float(width) * float(height) * float(max(channels, 4)),
          f"{path}: decoding the {width}x{height} image")


def require_regular(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a Path when it is an existing regular file; InputError otherwise (a
    FIFO or device would block or never end, a folder is not a file, and a path with a
    NUL byte, e.g. from a manifest, names no file: ``os.stat`` said "ValueError: embedded
    null byte")."""
    p = Path(path)
    if "\0" in str(p):
        shown = str(p).replace("\0", "\\0")  # no raw NUL in a one-line message
        raise InputError(f"{shown}: cannot read {what}: the {what} path contains a NUL byte")
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise InputError(f"{p}: cannot read {what}: no such file") from None
    except OSError as e:
        raise InputError(f"{p}: cannot read {what}: {e.strerror or e}") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{p}: is a directory, not a {what}")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{p}: is not a regular file (a pipe or device); give a regular "
                         f"{what} file")
    return p


MAX_TEXT_BYTES = 256 * 2**20


def read_regular_text(path: str | os.PathLike, what: str) -> str:
    """The UTF-8 text of a regular file (InputError: not a regular file, too large, not
    UTF-8, unreadable)."""
    p = require_regular(path, what)
    try:
        if p.stat().st_size > MAX_TEXT_BYTES:
            raise InputError(f"{p}: {what} is larger than {MAX_TEXT_BYTES // 2**20} MiB")
        return p.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"{p}: {what} is not UTF-8 text (byte {e.start})") from None
    except OSError as e:
        raise InputError(f"{p}: cannot read {what}: {e.strerror or e}") from None
