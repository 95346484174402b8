"""Generate the synthetic dataset: every table material on a sphere and a teapot, both models.

    python data_synthetic/generate.py            # writes data_synthetic/{exr,png}/ + manifest.json

* ``exr/<geometry>-<model>-<material>.exr``: linear float32 RGBA, 128×128, noise-free,
  unclamped, with the scene in the EXR header (``phongfit:scene``).
* ``png/…``: a few 8-bit sRGB PNGs with Gaussian noise σ = 0.01 (linear units, before
  encoding), seeded, so regenerating gives identical files.
* ``manifest.json``: one item per image: path, scene (a scene-file object), ground truth
  material, table key, geometry, model, encoding and noise σ.  ``phongfit fit-batch``
  reads this format.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT.parent))

from phongfit.io import atomic_write_text, write_image  # noqa: E402
from phongfit.material import material_table  # noqa: E402
from phongfit.progress import Progress  # noqa: E402
from phongfit.render import render  # noqa: E402
from phongfit.scene import scene_from_dict  # noqa: E402

SIZE = 128
LIGHTS = [  # W1's lights (shared/benchmarks/standard_sphere.json)
    {"type": "directional", "direction": [-1, -1, -1], "diffuse": [0.8, 0.8, 0.8],
     "specular": [0.8, 0.8, 0.8]},
    {"type": "point", "position": [-2, 1, 2], "attenuation": [1, 0, 0.1],
     "diffuse": [0.6, 0.6, 0.6], "specular": [0.6, 0.6, 0.6]},
]
GEOMETRIES = {
    "sphere": ({"type": "sphere", "center": [0, 0, 0], "radius": 1},
               {"eye": [0, 0, 3], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 45}),
    "teapot": ({"type": "teapot", "size": 1.0, "tessellation": 10},
               {"eye": [0, 1.5, 4], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 35}),
}
MODELS = ("blinn-phong", "phong")
NOISY = ("gold", "jade", "pearl", "silver", "stenseth/pewter", "cyan_rubber")
NOISE_SIGMA = 0.01


def scene_dict(geometry: str, model: str, material: dict) -> dict:
    geom, cam = GEOMETRIES[geometry]
    return {"image": {"width": SIZE, "height": SIZE}, "camera": cam, "geometry": geom,
            "model": model, "global_ambient": [0.2, 0.2, 0.2], "lights": LIGHTS,
            "material": material}


def truth(entry) -> dict:
    return {"ambient": list(entry.ambient), "diffuse": list(entry.diffuse),
            "specular": list(entry.specular), "shininess": entry.shininess}


def file_stem(geometry: str, model: str, key: str) -> str:
    return f"{geometry}-{model}-{key.replace('/', '_')}"


def generate(out: Path, quiet: bool = False) -> list[dict]:
    (out / "exr").mkdir(parents=True, exist_ok=True)
    (out / "png").mkdir(parents=True, exist_ok=True)
    items = []
    jobs = [(g, m, e) for g in GEOMETRIES for m in MODELS for e in material_table()]
    with Progress("data_synthetic", total=len(jobs), quiet=quiet) as progress:
        for geometry, model, entry in jobs:
            d = scene_dict(geometry, model, truth(entry))
            image = np.asarray(render(scene_from_dict(d), dtype="float64"))
            rel = f"exr/{file_stem(geometry, model, entry.key)}.exr"
            write_image(out / rel, image, metadata=d)
            items.append({"image": rel, "scene": d, "truth": truth(entry), "material": entry.key,
                          "geometry": geometry, "model": model, "encoding": "linear",
                          "noise_sigma": 0.0})
            if geometry == "sphere" and model == "blinn-phong" and entry.key in NOISY:
                rng = np.random.default_rng(len(items))  # seeded: identical on regeneration
                noisy = image.copy()
                noisy[..., :3] += rng.normal(0.0, NOISE_SIGMA, noisy[..., :3].shape)
                noisy[..., :3] *= image[..., 3:4] > 0  # background stays black
                rel = f"png/{file_stem(geometry, model, entry.key)}-noisy.png"
                write_image(out / rel, noisy, metadata=d)
                items.append({"image": rel, "scene": d, "truth": truth(entry),
                              "material": entry.key, "geometry": geometry, "model": model,
                              "encoding": "srgb8", "noise_sigma": NOISE_SIGMA})
            progress.advance(note=entry.key)
    manifest = {"description": "phongfit synthetic dataset (data_synthetic/generate.py)",
                "items": items}
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=1) + "\n")
    return items


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", type=Path, default=ROOT)
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    items = generate(args.output, args.quiet)
    print(f"wrote {len(items)} images and manifest.json to {args.output}")


if __name__ == "__main__":
    main()
