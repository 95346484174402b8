"""Parity with real fixed-function OpenGL: Mesa llvmpipe through OSMesa, no phongfit maths.

For UV spheres (``phongfit mesh sphere``) and table materials this script draws the OBJ
exactly as a fixed-function program would — ``glDrawElements(GL_TRIANGLES)`` of the file's
v/vn/f in draw order, ``glShadeModel(GL_SMOOTH)`` or ``GL_FLAT``, ``GL_LIGHTING`` with the
scene's lights, ``GL_LIGHT_MODEL_LOCAL_VIEWER``, clamped vertex colours, ``gluLookAt`` +
``gluPerspective`` — into a float framebuffer, and compares phongfit's ``"shading":
"vertex"`` / ``"flat"`` renders of the same scene with it:

* interior pixels (covered in both images with their 4 neighbours): share within 1e-3
  (vertex) and 2e-3 (flat) of the largest RGB difference;
* silhouette coverage: covered-pixel counts' relative difference.

It also reads the framebuffer back as 8-bit (``glReadPixels(GL_UNSIGNED_BYTE)``), saves it
as a PNG and fits it (``--encoding linear``, with the right and with the per-pixel model).

``--write-test-data`` stores two small cases in ``tests/data/gl_reference/`` (one OBJ;
three lights: scene, 16-bit linear references, 8-bit screenshot; one light: scene and
8-bit screenshot), which ``tests/test_gl_parity.py`` checks without Mesa.

A light's own ambient term under attenuation makes the ambient image ``A`` nearly
constant, so ``ka`` and the emission ``ke`` are nearly collinear: fitted with every
parameter free, the fit would trade one for the other (ka's standard error ~10 %); the
fit holds ke at 0 when a nested test says the image does not need it (fit.json's
``emission_test``).  Every case is also fitted with ``free`` = ka, kd, ks, n (a program
that sets no emission), which must agree.

Needs ``libosmesa6`` and ``PyOpenGL`` (``PYOPENGL_PLATFORM=osmesa`` is set here)::

    apt-get install -y libosmesa6 && pip install PyOpenGL
    python experiments/gl_reference.py [--write-test-data] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

if __name__ == "__main__":  # as a script: the checkout's `experiments` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments._common import (  # noqa: E402
    ROOT,
    add_output_options,
    bootstrap,
    output_folder,
)

bootstrap(x64=False)

import numpy as np  # noqa: E402

from phongfit.metrics import relative_error  # noqa: E402

STUDY = "gl_parity"
TEST_DATA = ROOT / "tests" / "data" / "gl_reference"

LIGHTS_ONE = [{"type": "point", "position": [2.0, 2.5, 4.0], "diffuse": [1, 1, 1],
               "specular": [1, 1, 1]}]
LIGHTS_RICH = [
    {"type": "point", "position": [2.0, 2.5, 4.0], "attenuation": [1.0, 0.05, 0.01],
     "ambient": [0.05, 0.05, 0.05], "diffuse": [0.9, 0.9, 0.8], "specular": [1, 1, 1]},
    {"type": "directional", "direction": [1.0, 0.3, -0.6], "diffuse": [0.3, 0.3, 0.4],
     "specular": [0.4, 0.4, 0.5]},
    {"type": "spot", "position": [-2.5, 1.0, 3.0], "direction": [2.5, -1.0, -3.0],
     "cutoff_deg": 25.0, "exponent": 8.0, "diffuse": [0.5, 0.4, 0.3],
     "specular": [0.6, 0.5, 0.4]},
]


def scene_dict(obj: str, size: int, material: str, lights, fov: float = 30.0) -> dict:
    return {"image": {"width": size, "height": size},
            "camera": {"eye": [0.4, 0.6, 4.5], "target": [0.0, 0.0, 0.0], "up": [0, 1, 0],
                       "fov_y_deg": fov},
            "geometry": {"type": "mesh", "path": obj}, "model": "blinn-phong",
            "local_viewer": True, "clamp": True, "global_ambient": [0.2, 0.2, 0.2],
            "lights": lights, "material": {"name": material}}


# --------------------------------------------------------------------------- OpenGL


class GLRenderer:
    """One OSMesa context per framebuffer type and size."""

    def __init__(self, width: int, height: int, byte: bool = False):
        from OpenGL import GL, arrays, osmesa

        self.GL, self.w, self.h, self.byte = GL, width, height, byte
        self.ctx = osmesa.OSMesaCreateContextExt(osmesa.OSMESA_RGBA, 24, 0, 0, None)
        if byte:
            self.buf = arrays.GLubyteArray.zeros((height, width, 4))
            kind = GL.GL_UNSIGNED_BYTE
        else:
            self.buf = arrays.GLfloatArray.zeros((height, width, 4))
            kind = GL.GL_FLOAT
        if not osmesa.OSMesaMakeCurrent(self.ctx, self.buf, kind, width, height):
            raise RuntimeError("OSMesaMakeCurrent failed")
        self.osmesa, self.kind = osmesa, kind

    def renderer(self) -> str:
        GL = self.GL
        name = GL.glGetString(GL.GL_RENDERER).decode()
        return f"{name} / {GL.glGetString(GL.GL_VERSION).decode()}"

    def draw(self, scene: dict, vertices, normals, faces, shading: str) -> np.ndarray:
        """(H, W, 4) RGBA, row 0 at the top (glReadPixels' rows flipped)."""
        from OpenGL import GLU

        GL = self.GL
        self.osmesa.OSMesaMakeCurrent(self.ctx, self.buf, self.kind, self.w, self.h)
        cam = scene["camera"]
        GL.glViewport(0, 0, self.w, self.h)
        GL.glClearColor(0.0, 0.0, 0.0, 0.0)
        GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glDisable(GL.GL_CULL_FACE)
        GL.glDisable(GL.GL_DITHER)
        GL.glMatrixMode(GL.GL_PROJECTION)
        GL.glLoadIdentity()
        GLU.gluPerspective(cam["fov_y_deg"], self.w / self.h, 0.5, 50.0)
        GL.glMatrixMode(GL.GL_MODELVIEW)
        GL.glLoadIdentity()
        GLU.gluLookAt(*cam["eye"], *cam["target"], *cam["up"])
        GL.glEnable(GL.GL_LIGHTING)
        GL.glEnable(GL.GL_NORMALIZE)
        GL.glLightModelfv(GL.GL_LIGHT_MODEL_AMBIENT, [*scene["global_ambient"], 1.0])
        GL.glLightModeli(GL.GL_LIGHT_MODEL_LOCAL_VIEWER, GL.GL_TRUE)
        GL.glLightModeli(GL.GL_LIGHT_MODEL_TWO_SIDE, GL.GL_FALSE)
        for i in range(8):
            GL.glDisable(GL.GL_LIGHT0 + i)
        for i, light in enumerate(scene["lights"]):
            n = GL.GL_LIGHT0 + i
            GL.glEnable(n)
            for key, name in (("ambient", GL.GL_AMBIENT), ("diffuse", GL.GL_DIFFUSE),
                              ("specular", GL.GL_SPECULAR)):
                default = [0.0] * 3 if key == "ambient" else [1.0] * 3
                GL.glLightfv(n, name, [*light.get(key, default)[:3], 1.0])
            if light["type"] == "directional":
                d = np.asarray(light["direction"], float)
                GL.glLightfv(n, GL.GL_POSITION, [*(-d), 0.0])
            else:
                GL.glLightfv(n, GL.GL_POSITION, [*light["position"], 1.0])
            kc, kl, kq = light.get("attenuation", [1.0, 0.0, 0.0])
            GL.glLightf(n, GL.GL_CONSTANT_ATTENUATION, kc)
            GL.glLightf(n, GL.GL_LINEAR_ATTENUATION, kl)
            GL.glLightf(n, GL.GL_QUADRATIC_ATTENUATION, kq)
            if light["type"] == "spot":
                GL.glLightfv(n, GL.GL_SPOT_DIRECTION, list(light["direction"]))
                GL.glLightf(n, GL.GL_SPOT_CUTOFF, light.get("cutoff_deg", 180.0))
                GL.glLightf(n, GL.GL_SPOT_EXPONENT, light.get("exponent", 0.0))
            else:
                GL.glLightf(n, GL.GL_SPOT_CUTOFF, 180.0)
        from phongfit.material import get_material

        m = get_material(scene["material"]["name"])
        face = GL.GL_FRONT_AND_BACK
        GL.glMaterialfv(face, GL.GL_AMBIENT, list(map(float, m.ambient)))
        GL.glMaterialfv(face, GL.GL_DIFFUSE, list(map(float, m.diffuse)))
        GL.glMaterialfv(face, GL.GL_SPECULAR, list(map(float, m.specular)))
        GL.glMaterialfv(face, GL.GL_EMISSION, [*map(float, m.emission), 1.0])
        GL.glMaterialf(face, GL.GL_SHININESS, float(m.shininess))
        GL.glShadeModel(GL.GL_SMOOTH if shading == "vertex" else GL.GL_FLAT)
        GL.glEnableClientState(GL.GL_VERTEX_ARRAY)
        GL.glEnableClientState(GL.GL_NORMAL_ARRAY)
        v = np.ascontiguousarray(vertices, np.float64)
        nrm = np.ascontiguousarray(normals, np.float64)
        idx = np.ascontiguousarray(faces, np.uint32).reshape(-1)
        GL.glVertexPointer(3, GL.GL_DOUBLE, 0, v)
        GL.glNormalPointer(GL.GL_DOUBLE, 0, nrm)
        GL.glDrawElements(GL.GL_TRIANGLES, idx.size, GL.GL_UNSIGNED_INT, idx)
        GL.glFinish()
        out = np.array(self.buf, copy=True)[::-1]
        return out.astype(np.float64) / 255.0 if self.byte else out.astype(np.float64)


def read_obj_arrays(path: Path):
    """v, vn and f (0-based) of a ``phongfit mesh sphere`` OBJ, in file order (the arrays GL
    is given; phongfit reads the same file through trimesh)."""
    v, vn, f = [], [], []
    for line in path.read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            v.append([float(x) for x in parts[1:4]])
        elif parts[0] == "vn":
            vn.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            ids = [int(p.split("/")[0]) - 1 for p in parts[1:4]]
            nids = [int(p.split("/")[-1]) - 1 for p in parts[1:4]]
            if ids != nids:
                raise ValueError("expected f a//a (shared v/vn indices)")
            f.append(ids)
    return np.array(v), np.array(vn), np.array(f)


# --------------------------------------------------------------------------- comparison


def parity(gl: np.ndarray, ours: np.ndarray) -> dict:
    """Interior-pixel agreement and silhouette coverage of two RGBA images."""
    cov_gl, cov_pf = gl[..., 3] > 0, ours[..., 3] > 0
    both = cov_gl & cov_pf
    interior = both.copy()
    for axis in (0, 1):
        for shift in (1, -1):
            interior &= np.roll(both, shift, axis=axis)
    interior[0, :] = interior[-1, :] = interior[:, 0] = interior[:, -1] = False
    diff = np.abs(gl[..., :3] - ours[..., :3]).max(axis=2)[interior]
    return {
        "interior_pixels": int(interior.sum()),
        "within_1e-3": float(np.mean(diff <= 1e-3)),
        "within_2e-3": float(np.mean(diff <= 2e-3)),
        "median_abs_diff": float(np.median(diff)),
        "p99_abs_diff": float(np.quantile(diff, 0.99)),
        "max_abs_diff": float(diff.max()),
        "coverage_gl": int(cov_gl.sum()), "coverage_phongfit": int(cov_pf.sum()),
        "coverage_rel_diff": float(abs(int(cov_gl.sum()) - int(cov_pf.sum()))
                                   / max(int(cov_gl.sum()), 1)),
    }


def fit_errors(png: Path, scene_path: Path, shading: str, free=None) -> dict:
    """``phongfit fit PNG --scene S --encoding linear`` (through the API) with ``shading``
    (``free``: the fitted parameters, default all)."""
    import phongfit as pf
    from phongfit._fit import View, fit
    from phongfit.io import read_image

    scene = pf.load_scene(scene_path).replace(shading=shading)
    image = read_image(png, encoding="linear")
    t = time.perf_counter()
    result = fit(View.from_image(image, scene), free=free)
    elapsed = time.perf_counter() - t
    truth = scene.material
    out = {"shading": shading, "free": "all" if free is None else ",".join(free),
           "converged": bool(result.converged),
           "residual_rms": float(result.residual_rms), "time_s": round(elapsed, 2)}
    worst_ok = True
    for key, fitted in (("ambient", result.material.ambient), ("diffuse", result.material.diffuse),
                        ("specular", result.material.specular)):
        a, b = np.asarray(fitted)[:3], np.asarray(getattr(truth, key))[:3]
        rel = relative_error(a, b)  # b >= 0: the absolute error where the truth is 0
        ok = (rel <= 0.02) | (np.abs(a - b) <= 2e-3)
        worst_ok &= bool(ok.all())
        out[f"{key}_max_rel_err"] = float(rel.max())  # absolute where the truth is 0
    n_rel = float(relative_error(float(result.material.shininess), float(truth.shininess)))
    out["shininess_rel_err"] = n_rel
    out["within_2pct"] = bool(worst_ok and n_rel <= 0.02)
    return out


# --------------------------------------------------------------------------- driver


def run_case(name, stacks, slices, size, material, lights, folder: Path, gl_float, gl_byte,
             keep_png: bool, prefix: str = "", keep_refs: bool | None = None) -> dict:
    import phongfit as pf
    from phongfit.geometry.uvsphere import uv_sphere, write_obj
    from phongfit.io import write_image

    folder.mkdir(parents=True, exist_ok=True)
    obj = folder / "sphere.obj"
    write_obj(uv_sphere(stacks, slices), obj, digits=9)
    d = scene_dict("sphere.obj", size, material, lights)
    scene_path = folder / f"{prefix}scene.json"
    scene_path.write_text(json.dumps(d, indent=1) + "\n")
    v, vn, f = read_obj_arrays(obj)
    scene = pf.load_scene(scene_path)
    row = {"case": name, "stacks": stacks, "slices": slices, "size": size, "material": material,
           "lights": len(lights)}
    for shading in ("vertex", "flat"):
        gl = gl_float.draw(d, v, vn, f, shading)
        ours = np.asarray(pf.render(scene.replace(shading=shading), dtype="float64"))
        row[shading] = parity(gl, ours)
        if keep_png if keep_refs is None else keep_refs:
            write_image(folder / f"{prefix}gl_{shading}.png", gl, encoding="linear", bits=16)
    shot = gl_byte.draw(d, v, vn, f, "vertex")
    png = folder / f"{prefix}screenshot_vertex_8bit.png"
    write_image(png, shot, encoding="linear", bits=8)
    row["fit_vertex"] = fit_errors(png, scene_path, "vertex")
    row["fit_pixel"] = fit_errors(png, scene_path, "pixel")
    row["fit_vertex_no_emission"] = fit_errors(png, scene_path, "vertex",
                                               ["ambient", "diffuse", "specular", "shininess"])
    if not keep_png:
        png.unlink()
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_output_options(ap, "two cases at 128² (written to the quick/ scratch folder)")
    ap.add_argument("--write-test-data", action="store_true",
                    help=f"also write the small reference case to {TEST_DATA}")
    args = ap.parse_args(argv)
    cases = [("16x32 gold", 16, 32, 256, "gold", LIGHTS_ONE),
             ("16x32 red_plastic", 16, 32, 256, "red_plastic", LIGHTS_ONE),
             ("12x24 jade rich", 12, 24, 256, "jade", LIGHTS_RICH),
             ("24x48 silver", 24, 48, 256, "silver", LIGHTS_ONE),
             ("64x128 brass rich", 64, 128, 256, "brass", LIGHTS_RICH)]
    if args.quick:
        cases = [(n, s, sl, 128, m, lt) for n, s, sl, _, m, lt in cases[:2]]
    rows = []
    renderers = {}
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix="gl_reference_"))  # per-case OBJ and scene
    for name, stacks, slices, size, material, lights in cases:
        if size not in renderers:
            renderers[size] = (GLRenderer(size, size), GLRenderer(size, size, byte=True))
        gf, gb = renderers[size]
        row = run_case(name, stacks, slices, size, material, lights,
                       tmp / name.replace(" ", "_"), gf, gb, keep_png=False)
        rows.append(row)
        print(json.dumps(row))
    info = {"renderer": renderers[cases[0][3]][0].renderer(), "cases": rows}
    if args.write_test_data:
        gf, gb = GLRenderer(64, 64), GLRenderer(64, 64, byte=True)
        row = run_case("test data 8x16 gold rich", 8, 16, 64, "gold", LIGHTS_RICH, TEST_DATA,
                       gf, gb, keep_png=True)
        info["test_data"] = row
        print(json.dumps(row))
        row = run_case("test data 8x16 gold one light", 8, 16, 64, "gold", LIGHTS_ONE,
                       TEST_DATA, gf, gb, keep_png=True, prefix="one_light_", keep_refs=False)
        info["test_data_one_light"] = row
        print(json.dumps(row))
    from phongfit.io import atomic_write_text

    out = output_folder(args, STUDY)
    atomic_write_text(out / "summary.json", json.dumps(info, indent=1) + "\n")
    lines = [f"# Parity with fixed-function OpenGL ({info['renderer']})", "",
             "`python experiments/gl_reference.py" + (" --quick" if args.quick else "") + "`", "",
             "| case | size | vertex: interior ≤1e-3 | max diff | flat: interior ≤2e-3 | "
             "coverage diff | 8-bit fit (vertex): within 2 % | ka err | ks err | n err | "
             "same, ke held 0: within 2 % | fit as pixel: ks err | n err |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows + [info[k] for k in ("test_data", "test_data_one_light") if k in info]:
        fv, fp = r["fit_vertex"], r["fit_pixel"]
        lines.append(
            f"| {r['case']} | {r['size']}² | {100 * r['vertex']['within_1e-3']:.2f} % | "
            f"{r['vertex']['max_abs_diff']:.1e} | {100 * r['flat']['within_2e-3']:.2f} % | "
            f"{100 * max(r['vertex']['coverage_rel_diff'], r['flat']['coverage_rel_diff']):.2f}"
            " % | "
            f"{fv['within_2pct']} | {100 * fv['ambient_max_rel_err']:.2f} % | "
            f"{100 * fv['specular_max_rel_err']:.2f} % | "
            f"{100 * fv['shininess_rel_err']:.2f} % | "
            f"{r['fit_vertex_no_emission']['within_2pct']} | "
            f"{100 * fp['specular_max_rel_err']:.1f} % | "
            f"{100 * fp['shininess_rel_err']:.1f} % |")
    atomic_write_text(out / "summary.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
