r"""Batch inputs and outputs: manifests of (image, scene) items and the resumable JSONL
results file of ``phongfit fit-batch``.

Manifest
--------
JSON — ``{"items": [...]}`` or a bare list — or CSV with a header row.  Each item:

* ``image`` (required): the target image, relative to the manifest's folder;
* ``scene``: a scene file (relative path) or, in JSON, the scene itself; without it the
  scene the image recorded (``phongfit render`` writes it into the file);
* ``id``: a unique name (default: the ``image`` string);
* ``noise_sigma`` (linear units; 0 or empty: unknown) and ``encoding``
  ("srgb"/"linear", a bit depth suffix such as "srgb8" allowed; default: from the
  file), as for ``phongfit fit``.

The material a manifest's scene names is **ignored**: manifests (like
``data_synthetic/manifest.json``) record the true material, which must not be the
start.  Every item starts from ``--start`` (default: the neutral start of ``fit``).

Results (JSON Lines)
--------------------
One line per finished item, appended and flushed (``fsync``) as each chunk of the batch
completes::

    {"id": ..., "image": ..., "status": "ok", "result": {FIT.json}}
    {"id": ..., "image": ..., "status": "error", "error": "one line"}

A rerun reads the file first and skips every item already in it (``retry_errors``: not
the failed ones), so an interrupted run (Ctrl-C, kill, power loss) loses at most the
chunk in flight.  Each line is written by a single ``write``; a last line cut short by a
crash (no newline, or not JSON) is removed before appending.  A damaged line elsewhere
is an error: the file is not ours to rewrite.
"""

from __future__ import annotations

import csv
import errno
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import InputError
from ..validate import number
from .objective import MAX_NOISE_SIGMA, MIN_NOISE_SIGMA, View

_KEYS = {"id", "image", "scene", "noise_sigma", "encoding"}


@dataclass(frozen=True)
class ManifestItem:
    """One (image, scene) item of a manifest; :meth:`load` (or calling it) reads it as a
    fit view."""

    id: str
    image: Path
    scene: Path | dict | None
    noise_sigma: float | None
    encoding: str | None

    def load(self) -> View:
        return load_view(self.image, self.scene, sigma=self.noise_sigma,
                         encoding=self.encoding, keep_material=False, name=self.id)

    __call__ = load  # an item is its own loader for fit_batch

    @property
    def label(self) -> str:
        return self.id


def load_view(image: str | os.PathLike, scene: str | os.PathLike | dict | None = None, *,
              sigma: float | None = None, encoding: str | None = None,
              keep_material: bool = True, name: str | None = None) -> View:
    """A fit view from an image file and its scene: a scene file, a scene dict, or (None)
    the scene recorded in the image.  A recorded scene's material is the answer, not a
    start, so it is always replaced by OpenGL's default (the fit then starts neutral);
    ``keep_material=False`` does the same for a given scene."""
    from ..io import read_image
    from ..scene import Material, load_scene, scene_from_dict

    data = read_image(image, encoding=encoding)
    if scene is None:
        meta = data.metadata or {}
        recorded = meta.get("scene", meta if "geometry" in meta else None)
        if recorded is None:
            raise InputError(f"{image}: no scene recorded in the image; pass --scene SCENE "
                             "(or give the item a 'scene' in a manifest)")
        sc = scene_from_dict(recorded)
        keep_material = False
    elif isinstance(scene, dict):
        sc = scene_from_dict(scene)
    else:
        sc = load_scene(scene)
    if not keep_material:
        sc = sc.replace(material=Material(), material_name=None)
    kw = {"name": name} if name else {}
    return View.from_image(data, sc, sigma=sigma, **kw)


def _sigma(value, where: str) -> float | None:
    if value in (None, ""):
        return None
    s = number(value, f"{where}: noise_sigma", parse=True, lo=0.0)
    if s == 0:
        return None
    return number(s, f"{where}: noise_sigma", lo=MIN_NOISE_SIGMA, hi=MAX_NOISE_SIGMA)


def _item(raw: Any, base: Path, where: str) -> ManifestItem:
    if not isinstance(raw, dict):
        raise InputError(f"{where}: expected an object with an 'image', got "
                         f"{type(raw).__name__}")
    image = raw.get("image")
    if not isinstance(image, str) or not image.strip():
        raise InputError(f"{where}: 'image' is missing or not a path")
    scene = raw.get("scene")
    if isinstance(scene, str):
        scene = base / scene if scene.strip() else None
    elif scene is not None and not isinstance(scene, dict):
        raise InputError(f"{where}: 'scene' must be a path or a scene object")
    encoding = raw.get("encoding") or None
    if encoding is not None:  # "srgb8", "linear16", …: the bit depth is the file's
        kind = next((k for k in ("srgb", "linear") if str(encoding).lower().startswith(k)),
                    None)
        if kind is None:
            raise InputError(f"{where}: encoding must be 'srgb' or 'linear', got {encoding!r}")
        encoding = kind
    ident = raw.get("id")
    ident = image if ident in (None, "") else str(ident)
    return ManifestItem(id=ident, image=base / image, scene=scene,
                        noise_sigma=_sigma(raw.get("noise_sigma"), where), encoding=encoding)


def read_manifest(path: str | os.PathLike) -> list[ManifestItem]:
    """The items of a JSON or CSV manifest (see the module docstring); ``InputError``
    for a missing or malformed file, an item without an image or duplicate ids."""
    from ..limits import read_regular_text

    p = Path(path)
    text = read_regular_text(p, "manifest")
    base = p.parent
    if p.suffix.lower() == ".csv":
        try:
            # a byte-order mark (Excel's "CSV UTF-8") is not part of the first column's name
            rows = list(csv.DictReader(text.removeprefix("\ufeff").splitlines()))
        except csv.Error as exc:
            raise InputError(f"{p}: malformed CSV ({exc})") from None
        if not rows:
            raise InputError(f"{p}: the CSV manifest has no items")
        if "image" not in rows[0]:
            raise InputError(f"{p}: the CSV manifest needs an 'image' column")
        raws = [{k: v for k, v in r.items() if k in _KEYS} for r in rows]
        where = [f"{p} row {i + 2}" for i in range(len(raws))]
    else:
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{p}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
        except RecursionError:
            raise InputError(f"{p}: not valid JSON (nested too deeply)") from None
        except ValueError as exc:  # an integer beyond the digit limit
            raise InputError(f"{p}: not valid JSON ({' '.join(str(exc).split())})") from None
        raws = doc.get("items") if isinstance(doc, dict) else doc
        if not isinstance(raws, list):
            raise InputError(f"{p}: expected a list of items or {{\"items\": [...]}}")
        where = [f"{p} items[{i}]" for i in range(len(raws))]
    items = [_item(r, base, w) for r, w in zip(raws, where, strict=True)]
    if not items:
        raise InputError(f"{p}: the manifest has no items")
    seen: set[str] = set()
    for it in items:
        if it.id in seen:
            raise InputError(f"{p}: duplicate item id {it.id!r}")
        seen.add(it.id)
    return items


def _finite(obj):
    """``obj`` with every non-finite float replaced by None (JSON has no NaN)."""
    if isinstance(obj, float):
        return obj if obj == obj and abs(obj) != float("inf") else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


_RECORD_START = b'{"id":'  # every record line starts so (append writes "id" first)


def _is_record(rec: Any) -> bool:
    return (isinstance(rec, dict) and "id" in rec
            and rec.get("status") in ("ok", "error"))


def _is_json(line: bytes) -> bool:
    try:
        json.loads(line)
    except (ValueError, RecursionError):
        return False
    return True


def _lock_holder(fd: int) -> str:
    """The PID holding a lock on the file open at ``fd`` (from /proc/locks), or "?"."""
    try:
        ino = os.fstat(fd).st_ino
        with open("/proc/locks") as f:
            for line in f:
                parts = line.split()
                if "->" in parts:  # a waiter, not the holder
                    continue
                if len(parts) >= 6 and parts[5].rsplit(":", 1)[-1] == str(ino):
                    return parts[4]
    except (OSError, ValueError):
        pass
    return "?"


class ResultsFile:
    """The JSONL results of a batch (see the module docstring).

    ``ResultsFile(path)`` takes an exclusive lock on the file (``fcntl.flock``: a second
    run on the same file is refused, "in use by PID …"), reads what is there
    (``records``: id → the last record) and removes a torn last record; :meth:`append`
    adds one finished item durably (``O_APPEND``: every write lands at the end).

    Only a file of our own format is touched: every complete line must be a record
    (``{"id": …, "status": "ok"|"error", …}``) and a tail without newline is removed
    only when it is the start of one; anything else (a manifest, another program's file)
    is refused, ``overwrite`` included.  ``-`` writes the records to standard output,
    and a device node or FIFO is written to directly (nothing read, nothing resumed)."""

    def __init__(self, path: str | os.PathLike, *, overwrite: bool = False):
        from ..io import STDOUT, is_special

        self.path = Path(path)
        self.records: dict[str, dict] = {}
        self._fd = -1
        if os.fspath(path) == STDOUT:
            self._fd = os.dup(1)
            return
        if self.path.is_dir():
            raise InputError(f"{self.path}: is a folder, not a results file")
        parent = self.path.parent if str(self.path.parent) else Path(".")
        if not parent.is_dir():
            raise InputError(f"{self.path}: the folder {parent} does not exist")
        if is_special(self.path):  # /dev/null, a FIFO: write, never read or truncate
            self._fd = self._open(os.O_WRONLY | os.O_APPEND)
            return
        # created by this run or not, decided by the open itself (O_EXCL): with a test
        # before it, two runs starting at once on a new path could both take the file as
        # theirs, and the one refused the lock removed the other's file
        try:
            self._fd = self._open(os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_APPEND)
            created = True
        except FileExistsError:
            self._fd = self._open(os.O_RDWR | os.O_APPEND)
            created = False
        try:
            self._lock()
            keep = self._read(repair=not overwrite)
            if overwrite:
                os.ftruncate(self._fd, 0)
                self.records = {}
            elif keep is not None:
                os.ftruncate(self._fd, keep)
        except BaseException:
            os.close(self._fd)
            self._fd = -1
            if created:
                try:
                    os.unlink(self.path)
                except OSError:
                    pass
            raise

    def _open(self, flags: int) -> int:
        try:
            return os.open(self.path, flags | getattr(os, "O_CLOEXEC", 0), 0o644)
        except FileExistsError:
            raise
        except OSError as exc:
            raise InputError(f"{self.path}: cannot write ({exc.strerror or exc})") from None

    def _lock(self) -> None:
        import fcntl

        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError(f"{self.path}: in use by PID {_lock_holder(self._fd)} (another "
                             "fit-batch is writing this results file)") from None
        except OSError:
            pass  # a file system without locks: go on unlocked

    def _read(self, repair: bool) -> int | None:
        """Parse the file; returns the length to truncate to when its last line is a torn
        record (None: nothing to cut)."""
        chunks = []
        offset = 0
        try:
            while True:
                block = os.pread(self._fd, 1 << 20, offset)
                if not block:
                    break
                chunks.append(block)
                offset += len(block)
        except OSError as exc:
            raise InputError(f"{self.path}: cannot read ({exc.strerror or exc})") from None
        data = b"".join(chunks)
        lines = data.split(b"\n")
        complete, tail = lines[:-1], lines[-1]  # tail: after the last newline
        foreign = InputError(f"{self.path}: is not a phongfit results file (line "
                             "{}); not touching it — choose another -o")
        for line_number, line in enumerate(complete, 1):
            if not line.strip():
                continue
            rec = self._parse(line)
            if rec is None:
                raise InputError(str(foreign).format(line_number)) from None
            self.records[str(rec["id"])] = rec
        if not tail.strip():
            return None
        rec = self._parse(tail)
        if rec is not None:  # a whole record whose newline was lost: keep it, end the line
            self.records[str(rec["id"])] = rec
            if repair:
                os.write(self._fd, b"\n")
            return None
        if not tail.lstrip().startswith(_RECORD_START) or _is_json(tail):
            # a whole JSON value that is not a record ({"id": 7, "note": ...} without a
            # newline) is someone else's: only a record cut short is ours to cut
            raise InputError(str(foreign).format(len(complete) + 1))
        return len(data) - len(tail)  # a record cut short by an interrupted run

    @staticmethod
    def _parse(line: bytes) -> dict | None:
        try:
            rec = json.loads(line)
        except (ValueError, RecursionError):
            return None
        return rec if _is_record(rec) else None

    def done(self, retry_errors: bool = False) -> set[str]:
        """The ids that need no fit (finished; failed ones too unless ``retry_errors``)."""
        return {i for i, r in self.records.items()
                if not (retry_errors and r.get("status") != "ok")}

    def append(self, record: dict) -> None:
        line = (json.dumps(_finite(record), separators=(",", ":"), allow_nan=False)
                + "\n").encode()
        view = memoryview(line)
        try:
            while view:  # one write in practice; a short write continues the same line
                view = view[os.write(self._fd, view):]
        except OSError as exc:
            raise InputError(f"{self.path}: cannot write the results "
                             f"({(exc.strerror or str(exc)).lower()})") from None
        self.records[str(record["id"])] = record

    def sync(self) -> None:
        try:
            os.fsync(self._fd)
        except OSError as exc:
            if exc.errno not in (errno.EINVAL, errno.EROFS, errno.ENOTSUP):
                raise InputError(f"{self.path}: cannot write the results "
                                 f"({(exc.strerror or str(exc)).lower()})") from None

    def close(self) -> None:
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            try:
                self._fsync_quiet(fd)
            finally:
                os.close(fd)

    @staticmethod
    def _fsync_quiet(fd: int) -> None:
        try:
            os.fsync(fd)
        except OSError:
            pass

    def __enter__(self) -> ResultsFile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["ManifestItem", "ResultsFile", "load_view", "read_manifest"]
