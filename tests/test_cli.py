"""The ``phongfit`` command: outputs, exit codes, bad input (exit 2, one line, nothing written)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from phongfit.cli import main
from phongfit.io import read_image, read_metadata
from phongfit.material import get_entry, material_table

SPHERE = {
    "image": {"width": 48, "height": 40},
    "camera": {"eye": [0, 0, 4], "fov_y_deg": 40},
    "geometry": {"type": "sphere", "radius": 1},
    "lights": [{"type": "directional", "direction": [-1, -1, -1]}],
    "material": {"name": "gold"},
}


def write_scene(tmp_path: Path, scene: dict | str, name: str = "scene.json") -> Path:
    p = tmp_path / name
    p.write_text(scene if isinstance(scene, str) else json.dumps(scene))
    return p


def run_bad(args, capsys) -> str:
    """Run the CLI expecting exit 2 with exactly one line on stderr; return that line."""
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("phongfit: error: ")
    return err[0]


def test_render_exr_records_scene(tmp_path, capsys):
    scene = write_scene(tmp_path, SPHERE)
    out = tmp_path / "out.exr"
    assert main(["render", str(scene), "-o", str(out), "--quiet"]) == 0
    img = read_image(out)
    assert img.pixels.shape == (40, 48, 4)
    meta = read_metadata(out)
    assert meta["scene"]["geometry"]["type"] == "sphere"
    assert meta["material_name"] == "gold"
    # The recorded material is the table's gold, so the image can be refitted from itself.
    assert meta["scene"]["material"]["shininess"] == pytest.approx(get_entry("gold").shininess)


def test_render_overrides(tmp_path):
    scene = write_scene(tmp_path, SPHERE)
    out = tmp_path / "small.png"
    args = ["render", str(scene), "-o", str(out), "--width", "20", "--height", "10",
            "--material", "cyan_rubber", "--model", "phong", "--quiet"]
    assert main(args) == 0
    assert read_image(out).pixels.shape == (10, 20, 4)
    meta = read_metadata(out)
    assert meta["scene"]["model"] == "phong" and meta["material_name"] == "cyan_rubber"


@pytest.mark.parametrize("mutate, needle", [
    (lambda d: d.update(bogus=1), "bogus: unknown field"),
    (lambda d: d["lights"][0].update(direction=[1, 2]), "lights[0].direction: expected 3"),
    (lambda d: d["geometry"].update(radius=-1), "geometry.radius: must be positive"),
    (lambda d: d.update(material={"shininess": -3}), "material.shininess"),
    (lambda d: d.update(material={"name": "unobtainium"}), "unknown material 'unobtainium'"),
    (lambda d: d.update(geometry={"type": "mesh", "path": "missing.obj"}), "mesh file not found"),
    (lambda d: d.update(geometry={"type": "mesh", "path": "a\0b.obj"}),
     "geometry.path: the mesh path contains a NUL byte: a\\0b.obj"),
    (lambda d: d["lights"][0].update(type="laser"), "lights[0].type"),
])
def test_render_bad_scene_exits_2_and_writes_nothing(tmp_path, capsys, mutate, needle):
    d = json.loads(json.dumps(SPHERE))
    mutate(d)
    scene = write_scene(tmp_path, d)
    out = tmp_path / "never.exr"
    line = run_bad(["render", str(scene), "-o", str(out)], capsys)
    assert needle in line
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.json"]


def test_nan_in_scene_file(tmp_path, capsys):
    text = json.dumps(SPHERE).replace('"radius": 1', '"radius": NaN')
    line = run_bad(["render", str(write_scene(tmp_path, text)), "-o", str(tmp_path / "x.exr")],
                   capsys)
    assert "geometry.radius" in line and "finite" in line


def test_malformed_json_and_unwritable_output(tmp_path, capsys):
    line = run_bad(["render", str(write_scene(tmp_path, "{not json"))], capsys)
    assert "malformed scene file" in line
    scene = write_scene(tmp_path, SPHERE, "ok.json")
    line = run_bad(["render", str(scene), "-o", str(tmp_path / "no" / "such" / "x.exr")], capsys)
    assert "does not exist" in line
    line = run_bad(["render", str(scene), "-o", str(tmp_path / "x.bmp2")], capsys)
    assert "x.bmp2" in line


def test_usage_errors_are_one_line(capsys):
    line = run_bad(["render", "--width", "abc"], capsys)
    assert "--width" in line
    run_bad(["no-such-command"], capsys)


def test_materials_formats(capsys):
    assert main(["materials", "--format", "json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == len(material_table()) == 43
    keys = {r["key"] for r in rows}
    assert {"gold", "stenseth/pearl", "stenseth/pewter", "yellow_rubber"} <= keys
    assert main(["materials", "--format", "csv"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 44 and lines[0].startswith("key,ka_r")
    assert main(["materials"]) == 0
    assert "stenseth/pearl" in capsys.readouterr().out


def test_material_table_values():
    """Spot checks against the published tables (seed lecture; Red Book teapots.c)."""
    gold = get_entry("gold")
    assert gold.ambient == pytest.approx((0.24725, 0.1995, 0.0745, 1.0))
    assert gold.shininess == pytest.approx(0.4 * 128)
    assert get_entry("emerald").shininess == pytest.approx(0.6 * 128)  # not the 38.4 typo
    pearl = get_entry("stenseth/pearl")
    assert pearl.diffuse == pytest.approx((1.0, 0.829, 0.829, 0.922))
    assert get_entry("pewter").key == "stenseth/pewter"  # only in Stenseth's list
    assert get_entry("pearl").diffuse[3] == 1.0  # teapots.c sets alphas to 1


def test_mesh_export(tmp_path):
    import trimesh

    out = tmp_path / "teapot.obj"
    assert main(["mesh", "teapot", "-o", str(out), "--tessellation", "4", "--quiet"]) == 0
    mesh = trimesh.load(out, force="mesh")
    assert len(mesh.faces) > 32 * 4 * 4
    assert np.all(np.isfinite(mesh.vertex_normals))


def test_python_dash_m_entry_point(tmp_path):
    r = subprocess.run([sys.executable, "-m", "phongfit", "render", "--width", "-1"],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "phongfit: error:" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_convert_command(tmp_path, capsys):
    from phongfit.convert import phong_to_blinn_exponent

    out = tmp_path / "gold.mtl"
    # gold's 51.2 is OpenGL's Blinn-Phong exponent: treated as Phong only when told so
    assert main(["convert", "--material", "gold", "--from", "phong", "--theta-d", "22.5",
                 "-o", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    expected = float(phong_to_blinn_exponent(51.2, 22.5))
    assert printed["shininess_out"] == pytest.approx(expected)
    # the derived mapping: β = 4α·cos θd + 2 cos² θd
    c = np.cos(np.radians(22.5))
    assert expected == pytest.approx(4 * 51.2 * c + 2 * c * c, rel=1e-9)
    from phongfit.io import read_mtl

    assert read_mtl(out)["shininess"] == pytest.approx(expected)
    assert main(["convert", "--material", "gold", "--from", "phong", "--to", "phong"]) == 2
