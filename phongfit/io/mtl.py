"""Wavefront MTL files: one material per file.

``Ka``/``Kd``/``Ks`` RGB, ``Ns`` the shininess as is (OpenGL's exponent, no rescaling),
``d`` the diffuse alpha, optional ``Ke`` emission, ``illum 2``. Reading takes ``d`` (or
``1 - Tr``) as the diffuse alpha; ambient and specular alpha read as 1. A comment line
``# phongfit model: <model>`` names the shading model of ``Ns``/``Ks``. Files are written
atomically (:mod:`.files`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..validate import number
from .files import atomic_write_text, reason_of

_MTL_COLOURS = (("Ka", "ambient"), ("Kd", "diffuse"), ("Ks", "specular"), ("Ke", "emission"))


def _num(v: Any, what: str) -> float:
    return number(v, what, parse=True)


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
        raise InputError(f"{path}: cannot read MTL: {reason_of(e)}") from e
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
    from ..limits import require_regular

    p = require_regular(path, "MTL")
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise InputError(f"{p}: cannot read MTL: {reason_of(e)}") from e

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
