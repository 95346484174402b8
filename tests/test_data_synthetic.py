"""The committed synthetic dataset: manifest, files, and pixels equal to a fresh render."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from phongfit.io import read_image, read_metadata
from phongfit.material import get_entry
from phongfit.render import render
from phongfit.scene import scene_from_dict

ROOT = Path(__file__).resolve().parents[1] / "data_synthetic"
MANIFEST = json.loads((ROOT / "manifest.json").read_text())["items"]


def test_manifest_covers_the_table_and_files_exist():
    exr = [i for i in MANIFEST if i["encoding"] == "linear"]
    assert len(exr) == 43 * 2 * 2
    assert {(i["geometry"], i["model"]) for i in exr} == {
        (g, m) for g in ("sphere", "teapot") for m in ("blinn-phong", "phong")}
    for item in MANIFEST:
        assert (ROOT / item["image"]).is_file(), item["image"]
        entry = get_entry(item["material"])
        assert item["truth"]["shininess"] == entry.shininess
    total = sum(p.stat().st_size for p in ROOT.rglob("*") if p.is_file())
    assert total < 30e6


@pytest.mark.parametrize("index", [0, 57, 130])
def test_images_equal_a_fresh_render_of_their_recorded_scene(index):
    item = [i for i in MANIFEST if i["encoding"] == "linear"][index]
    img = read_image(ROOT / item["image"])
    assert read_metadata(ROOT / item["image"]) == item["scene"]
    fresh = np.asarray(render(scene_from_dict(item["scene"]), dtype="float64"))
    np.testing.assert_allclose(img.pixels, fresh.astype(np.float32), atol=2e-6)


def test_noisy_pngs_are_8bit_srgb():
    noisy = [i for i in MANIFEST if i["encoding"] == "srgb8"]
    assert len(noisy) == 6
    img = read_image(ROOT / noisy[0]["image"])
    assert img.bits == 8 and img.encoding == "srgb"
