r"""The demo page in a real browser: frame rate, layout widths and parity with ``phongfit render``.

``python -m experiments.demo_page DIR`` opens ``DIR/index.html`` (written by ``phongfit demo
-o DIR``) in headless Debian Chromium through Playwright and prints, per window width
(1280, 800, 390 px):

* the page's width (``scrollWidth``: nothing wider than the window) and console errors;
* ``window.phongfit.benchmark(100)`` five times: the median time of one live-view update
  with the shininess changed (every specular power recomputed, the colours combined, the
  sRGB codes, ``putImageData``), so frames/s = 1000 / median;
* 120 frames of a slider driven by ``requestAnimationFrame`` (an ``input`` event per frame,
  the browser's own frame pacing, at most the display rate of 60);

then, for ``--materials`` random materials (seed 7) under both models, the share of the
covered pixels where the live canvas (set through the URL fragment) is within 0 and 1
code values of ``phongfit render DIR/assets/scene.json -o x.png`` with that material.
It prints only (``python experiments/demo_page.py DIR`` works too); it writes no files.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

if __name__ == "__main__":  # as a script: the checkout's `experiments` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments._common import bootstrap  # noqa: E402

bootstrap(x64=False)  # (the renders it compares against run through phongfit's CLI)

import numpy as np  # noqa: E402

CHROMIUM = "/usr/bin/chromium"

_RAF = """() => new Promise(res => { const s = document.getElementById('n-slider');
  let k = 0; const t0 = performance.now();
  function f() { s.value = (k * 37) % 1000; s.dispatchEvent(new Event('input')); k++;
    if (k < 120) requestAnimationFrame(f); else res(120 * 1000 / (performance.now() - t0)); }
  requestAnimationFrame(f); })"""

_CANVAS = """() => { const c = document.getElementById('live');
  return [c.width, c.height, Array.from(c.getContext('2d').getImageData(0, 0, c.width,
  c.height).data)]; }"""


def _open(browser, page_dir: Path, width: int):
    pg = browser.new_page(viewport={"width": width, "height": 900})
    errors: list[str] = []
    pg.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto((page_dir / "index.html").resolve().as_uri())
    pg.wait_for_function("window.phongfit && window.phongfit.ready")
    return pg, errors


def frame_rate(browser, page_dir: Path) -> None:
    for width in (1280, 800, 390):
        pg, errors = _open(browser, page_dir, width)
        runs = [pg.evaluate("window.phongfit.benchmark(100)") for _ in range(5)]
        raf = pg.evaluate(_RAF)
        print(f"{width} px: scrollWidth {pg.evaluate('document.documentElement.scrollWidth')}, "
              f"errors {errors}; update median ms {[round(r['median_ms'], 2) for r in runs]} "
              f"(≈ {statistics.median(r['fps'] for r in runs):.0f} frames/s of compute); "
              f"slider through requestAnimationFrame {raf:.1f} frames/s")
        pg.close()


def parity(browser, page_dir: Path, count: int) -> None:
    from PIL import Image

    from phongfit.cli import main

    rng = np.random.default_rng(7)
    mats = [(rng.uniform(0, 0.4, 3), rng.uniform(0, 1, 3), rng.uniform(0, 1, 3),
             float(f"{np.exp(rng.uniform(0, 7)):.6g}")) for _ in range(count)]
    pg, errors = _open(browser, page_dir, 1280)
    scene = json.loads((page_dir / "assets" / "scene.json").read_text())
    with tempfile.TemporaryDirectory() as tmp:
        for model in ("blinn-phong", "phong"):
            for ka, kd, ks, n in mats:
                c = lambda v: ",".join(f"{x:.6g}" for x in v)  # noqa: E731
                frag = f"#ka={c(ka)}&kd={c(kd)}&ks={c(ks)}&n={n:g}&model={model}"
                pg.evaluate("(f) => { location.hash = f; }", frag)
                pg.wait_for_function("(f) => window.phongfit.applied === f", arg=frag)
                w, h, data = pg.evaluate(_CANVAS)
                live = np.asarray(data).reshape(h, w, 4)
                scene["material"] = {"ambient": [float(f"{x:.6g}") for x in ka],
                                     "diffuse": [float(f"{x:.6g}") for x in kd],
                                     "specular": [float(f"{x:.6g}") for x in ks],
                                     "shininess": n}
                scene["model"] = model
                path, png = Path(tmp) / "scene.json", Path(tmp) / "x.png"
                path.write_text(json.dumps(scene))
                assert main(["render", str(path), "-o", str(png), "--quiet"]) == 0
                with Image.open(png) as im:
                    ref = np.asarray(im.convert("RGBA")).astype(int)
                cov = ref[..., 3] > 0
                diff = np.abs(live[cov][:, :3] - ref[cov][:, :3]).max(axis=1)
                print(f"{model:11s} n = {n:8.4g}: {cov.sum()} covered pixels, exact "
                      f"{np.mean(diff == 0):.4%}, within 1 {np.mean(diff <= 1):.4%}, "
                      f"max {diff.max()}")
    print(f"console errors: {errors}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("page_dir", type=Path, help="a folder written by phongfit demo -o DIR")
    ap.add_argument("--materials", type=int, default=4)
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        frame_rate(browser, args.page_dir)
        parity(browser, args.page_dir, args.materials)
        browser.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
