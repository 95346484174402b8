"""Materials: the ADS :class:`Material` (glMaterial) and the built-in table, with provenance.

:class:`Material` is an immutable pytree (``equinox.Module``) whose array leaves are what
shading differentiates.  The table ships as package data (``phongfit/data/materials.csv``;
sources in ``phongfit/data/SOURCES.md``).  Two lists share names, so entries are keyed by
(name, source):

* ``teapots.c`` — the OpenGL Programming Guide's 24 materials of Plate 17
  (alphas 1, shininess already ×128).  Plain names (``gold``, ``jade``,
  ``cyan_rubber``) refer to these.
* ``stenseth`` — Stenseth's list (F. S. Hill, *Computer Graphics Using OpenGL*,
  p. 423) with translucent gem alphas and five extra metals.  Written
  ``stenseth/<name>`` (``stenseth/pearl``); names found only there
  (``pewter``, ``polished_gold``, …) also resolve without the prefix.

This module imports nothing of :mod:`phongfit.scene` (scenes hold a material, not the
other way round).
"""

from __future__ import annotations

import csv
import functools
from dataclasses import dataclass, field
from importlib import resources

import numpy as np
from jax.typing import ArrayLike

from ._pytree import Module
from .errors import InputError
from .validate import short

# --------------------------------------------------------------------------- material

# Array leaves (NumPy or JAX arrays, tracers under jit/grad); the shapes are the contract.
RGBA = ArrayLike  #: a colour with alpha, (..., 4)
RGB = ArrayLike  #: a colour without alpha, (..., 3)
Vec3 = ArrayLike  #: a point or direction in world space, (3,)
Scalar = ArrayLike  #: a number, () (or a batch of them)


class Material(Module):
    """ADS material (glMaterial).  RGBA coefficients, scalar shininess, RGB emission.

    Defaults are OpenGL's: ambient 0.2, diffuse 0.8, specular 0, emission 0,
    shininess 0 (alphas 1).  Fields are arrays (NumPy or JAX) or numbers; a list or tuple
    of numbers becomes a float64 array (a JAX array when it holds JAX values).
    """

    ambient: RGBA = field(default_factory=lambda: np.array([0.2, 0.2, 0.2, 1.0]))
    diffuse: RGBA = field(default_factory=lambda: np.array([0.8, 0.8, 0.8, 1.0]))
    specular: RGBA = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    shininess: Scalar = field(default_factory=lambda: np.array(0.0))
    emission: RGB = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        # A list or tuple of numbers is taken as the array it spells (as a scene file's
        # values are): kept as given it was a pytree node, not a leaf, and render's
        # indexing failed with "list indices must be integers or slices, not tuple".
        for name in _FIELDS:
            value = getattr(self, name)
            if isinstance(value, (list, tuple)):
                object.__setattr__(self, name, _sequence_array(value, name))
        super().__post_init__()

    def __check_init__(self) -> None:
        """RGBA colours (last axis 4), RGB emission (3), real numbers: a Material with 7
        diffuse entries, complex values or a field of None is refused, not rendered."""
        for name in _FIELDS:
            if getattr(self, name) is None:  # render failed: "'NoneType' object is not ..."
                raise TypeError(f"Material.{name}: expected numbers, got None")
        for name, size in (("ambient", 4), ("diffuse", 4), ("specular", 4), ("emission", 3)):
            shape = np.shape(getattr(self, name))
            if len(shape) == 0 or shape[-1] != size:
                raise InputError(f"Material.{name}: expected {size} values "
                                 f"({'RGBA' if size == 4 else 'RGB'}), got shape {shape}")
        for name in _FIELDS:
            dt = getattr(getattr(self, name), "dtype", None)
            if dt is not None and (np.issubdtype(dt, np.complexfloating)
                                   or dt.kind in "OUS"):  # object, str, bytes
                raise TypeError(f"Material.{name}: expected real numbers, got {dt}")

    def to_dict(self) -> dict:
        return {
            "ambient": _floats_list(self.ambient),
            "diffuse": _floats_list(self.diffuse),
            "specular": _floats_list(self.specular),
            "shininess": float(self.shininess),
            "emission": _floats_list(self.emission),
        }

_FIELDS = ("ambient", "diffuse", "specular", "shininess", "emission")


def _sequence_array(value: list | tuple, name: str):
    """A list/tuple of numbers (nested for a batch) as a float64 array; with JAX values
    in it (tracers under jit/grad) a JAX array, so that it stays traceable."""
    import jax

    if any(isinstance(v, jax.Array) for v in jax.tree.leaves(value)):
        import jax.numpy as jnp

        return jnp.asarray(value)
    try:
        a = np.asarray(value)
    except (TypeError, ValueError):  # ragged
        a = None
    if a is None or a.dtype.kind not in "iuf":  # None, bool, str, complex entries
        raise TypeError(f"Material.{name}: expected a sequence of numbers, got {short(value)}")
    return a.astype(np.float64)


def _floats_list(x) -> list[float]:
    return [float(v) for v in np.asarray(x).reshape(-1)]


@dataclass(frozen=True)
class MaterialEntry:
    """One row of the table: ``key`` is the name to use (``gold``, ``stenseth/pearl``)."""

    key: str
    name: str
    list: str
    ambient: tuple[float, float, float, float]
    diffuse: tuple[float, float, float, float]
    specular: tuple[float, float, float, float]
    shininess: float
    source: str

    def material(self) -> Material:
        return Material(
            ambient=np.array(self.ambient), diffuse=np.array(self.diffuse),
            specular=np.array(self.specular), shininess=np.array(self.shininess),
            emission=np.zeros(3))

    def to_dict(self) -> dict:
        return {"key": self.key, "name": self.name, "list": self.list,
                "ambient": list(self.ambient), "diffuse": list(self.diffuse),
                "specular": list(self.specular), "shininess": self.shininess,
                "source": self.source}


@functools.cache
def material_table() -> tuple[MaterialEntry, ...]:
    """All rows, teapots.c first, in file order."""
    text = resources.files("phongfit").joinpath("data/materials.csv").read_text()
    entries = []
    for row in csv.DictReader(text.splitlines()):
        lst = "teapots.c" if row["source"].startswith("teapots.c") else "stenseth"
        name = row["name"]

        def rgba(prefix: str, row=row) -> tuple[float, float, float, float]:
            return tuple(float(row[f"{prefix}_{c}"]) for c in "rgba")

        entries.append(MaterialEntry(
            key=name if lst == "teapots.c" else f"stenseth/{name}", name=name, list=lst,
            ambient=rgba("ka"), diffuse=rgba("kd"), specular=rgba("ks"),
            shininess=float(row["shininess"]), source=row["source"]))
    return tuple(entries)


@functools.cache
def _index() -> dict[str, MaterialEntry]:
    index = {e.key: e for e in material_table()}
    for e in material_table():  # names that exist only in Stenseth's list resolve unprefixed
        index.setdefault(e.name, e)
    return index


def material_names() -> list[str]:
    """Every accepted name (keys first, then unprefixed aliases)."""
    return list(_index())


def get_entry(name: str) -> MaterialEntry:
    if not isinstance(name, str):  # 3.strip(): AttributeError before
        raise TypeError(f"material name: expected a string, got {type(name).__name__}")
    try:
        return _index()[name.strip().lower()]
    except KeyError:
        raise InputError(f"unknown material {name!r} (see 'phongfit materials')") from None


def get_material(name: str) -> Material:
    """The table material called ``name`` (``gold``, ``stenseth/pearl``, ``pewter``)."""
    return get_entry(name).material()
