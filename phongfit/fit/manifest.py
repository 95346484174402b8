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
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import InputError
from .objective import View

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
    try:
        s = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: noise_sigma must be a number, got {value!r}") from None
    if not (s == s and s >= 0 and s != float("inf")):
        raise InputError(f"{where}: noise_sigma must be finite and non-negative, got {value!r}")
    return s if s > 0 else None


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
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{p}: cannot read the manifest ({exc.strerror or exc})") from None
    base = p.parent
    if p.suffix.lower() == ".csv":
        rows = list(csv.DictReader(text.splitlines()))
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


class ResultsFile:
    """The JSONL results of a batch (see the module docstring).

    ``ResultsFile(path)`` reads what is there (``records``: id → the last record) and
    repairs a torn last line; :meth:`append` adds one finished item durably."""

    def __init__(self, path: str | os.PathLike, *, overwrite: bool = False):
        self.path = Path(path)
        self.records: dict[str, dict] = {}
        if self.path.is_dir():
            raise InputError(f"{self.path}: is a folder, not a results file")
        parent = self.path.parent if str(self.path.parent) else Path(".")
        if not parent.is_dir():
            raise InputError(f"{self.path}: the folder {parent} does not exist")
        if overwrite or not self.path.exists():
            flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
        else:
            self._read()
            flags = os.O_WRONLY | os.O_APPEND
        try:
            self._fd = os.open(self.path, flags, 0o644)
        except OSError as exc:
            raise InputError(f"{self.path}: cannot write ({exc.strerror or exc})") from None

    def _read(self) -> None:
        try:
            data = self.path.read_bytes()
        except OSError as exc:
            raise InputError(f"{self.path}: cannot read ({exc.strerror or exc})") from None
        lines = data.split(b"\n")
        complete, tail = lines[:-1], lines[-1]  # tail: after the last newline
        keep = len(data) - len(tail)
        for number, line in enumerate(complete, 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                ident = rec["id"]
            except (ValueError, KeyError, TypeError):
                if number == len(complete) and not tail:  # the last line, torn
                    keep -= len(line) + 1
                    break
                raise InputError(f"{self.path}: line {number} is not a results record; "
                                 "fix or remove the file") from None
            self.records[str(ident)] = rec
        if keep != len(data):  # a line cut short by an interrupted run
            with open(self.path, "r+b") as f:
                f.truncate(keep)

    def done(self, retry_errors: bool = False) -> set[str]:
        """The ids that need no fit (finished; failed ones too unless ``retry_errors``)."""
        return {i for i, r in self.records.items()
                if not (retry_errors and r.get("status") != "ok")}

    def append(self, record: dict) -> None:
        line = (json.dumps(_finite(record), separators=(",", ":"), allow_nan=False)
                + "\n").encode()
        view = memoryview(line)
        while view:  # one write in practice; a short write continues the same line
            view = view[os.write(self._fd, view):]
        self.records[str(record["id"])] = record

    def sync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.fsync(self._fd)
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> ResultsFile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["ManifestItem", "ResultsFile", "load_view", "read_manifest"]
