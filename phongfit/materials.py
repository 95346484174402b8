"""The built-in table of classic ADS materials, with provenance.

Shipped as package data (``phongfit/data/materials.csv``, a copy of
``shared/data/materials.csv``).  Two lists share names, so entries are keyed by
(name, source):

* ``teapots.c`` — the OpenGL Programming Guide's 24 materials of Plate 17
  (alphas 1, shininess already ×128).  Plain names (``gold``, ``jade``,
  ``cyan_rubber``) refer to these.
* ``stenseth`` — Stenseth's list (F. S. Hill, *Computer Graphics Using OpenGL*,
  p. 423) with translucent gem alphas and five extra metals.  Written
  ``stenseth/<name>`` (``stenseth/pearl``); names found only there
  (``pewter``, ``polished_gold``, …) also resolve without the prefix.
"""

from __future__ import annotations

import csv
import functools
from dataclasses import dataclass
from importlib import resources

import numpy as np

from .errors import InputError
from .scene import Material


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
    try:
        return _index()[name.strip().lower()]
    except KeyError:
        raise InputError(f"unknown material {name!r} (see 'phongfit materials')") from None


def get_material(name: str) -> Material:
    """The table material called ``name`` (``gold``, ``stenseth/pearl``, ``pewter``)."""
    return get_entry(name).material()
