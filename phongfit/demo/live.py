"""The page's live part: ``assets/data.js`` (``window.PHONGFIT_DATA``: the G-buffer, the
target, the fit's history and the widgets' data), ``scene.json``, ``fit.json`` and the
scripts ``shade.js`` / ``app.js`` copied from ``phongfit/web``."""

from __future__ import annotations

import base64
import json
import shutil

import numpy as np

from .compute import Demo, start_material
from .figures import Assets
from .settings import BACKGROUND, FREE, PLAYBACK_MS, REL_FLOOR, SHININESS_RANGE, WEB


def _b64(a: np.ndarray, dtype: str) -> str:
    """Little-endian bytes of ``a`` as ``dtype``, base64 (JavaScript typed arrays)."""
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


def live_data(demo: Demo) -> dict:
    """Everything the page's scripts need (``window.PHONGFIT_DATA``)."""
    from .._fit import NAMES, to_vector
    from ..scene import scene_to_dict

    gb = demo.shader.gbuffer
    rgb = np.asarray(demo.y[:3].T, float)  # (n, 3) target at the samples
    lo, hi = float(rgb.min()), float(rgb.max())
    q = np.rint((rgb - lo) / max(hi - lo, 1e-12) * 65535)
    run = demo.main
    return {
        "scene": scene_to_dict(demo.scene),
        "gbuffer": {"width": gb.width, "height": gb.height,
                    "samples_per_pixel": gb.samples_per_pixel,
                    "pixel_index": _b64(gb.pixel_index, "<u4"),
                    "position": _b64(gb.position, "<f4"), "normal": _b64(gb.normal, "<f4"),
                    "view": _b64(gb.view, "<f4")},
        "target": {"lo": lo, "hi": hi, "rgb": _b64(q, "<u2")},
        "names": list(NAMES), "free": list(FREE), "rel_floor": REL_FLOOR,
        "truth": demo.x_true.tolist(), "start": to_vector(start_material()).tolist(),
        "fitted": np.asarray(run.result.x, float).tolist(),
        "history": {"x": [x.tolist() for x in run.xs], "kind": run.kinds,
                    "loss": [r["loss"] for r in run.result.history["iterations"]]},
        "shininess_range": list(SHININESS_RANGE), "playback_ms": PLAYBACK_MS,
        "display_background": [int(v) for v in np.rint(np.asarray(BACKGROUND) * 255)],
        "lesson": demo.notes["lesson_live"], "phong": demo.notes["phong_table"],
    }


def write_live(demo: Demo, assets: Assets) -> list[str]:
    """The scripts (shade.js, app.js), their data (data.js) and the scene and fit they show
    (scene.json, fit.json); returns the scripts in load order."""
    from ..scene import scene_to_dict

    data = live_data(demo)
    p, data_js = assets.path("data.js")
    p.write_text("window.PHONGFIT_DATA = " + json.dumps(data, separators=(",", ":"))
                 + ";\n", encoding="utf-8")
    p, _ = assets.path("scene.json")
    p.write_text(json.dumps(scene_to_dict(demo.scene), indent=2) + "\n", encoding="utf-8")
    p, _ = assets.path("fit.json")
    p.write_text(json.dumps(demo.main.result.to_dict(), indent=1) + "\n", encoding="utf-8")
    scripts = [data_js]
    for name in ("shade.js", "app.js"):
        p, rel = assets.path(name)
        shutil.copyfile(WEB / name, p)
        scripts.append(rel)
    return scripts


__all__ = ["live_data", "write_live"]
