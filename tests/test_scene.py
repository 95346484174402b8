"""Scene files: JSON / TOML round trips, strict validation with field paths, defaults."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

import phongfit.io
from phongfit.errors import InputError
from phongfit.scene import (
    DirectionalLight,
    PointLight,
    SpotLight,
    TubeLight,
    load_scene,
    save_scene,
    scene_from_dict,
    scene_to_dict,
    to_toml,
)

FULL_SCENE = {
    "image": {"width": 64, "height": 48, "background": [0.1, 0.2, 0.3, 0.5]},
    "camera": {"eye": [1.0, 2.0, 5.0], "target": [0.0, 0.5, 0.0], "up": [0.0, 1.0, 0.0],
               "fov_y_deg": 40.0},
    "geometry": {"type": "sphere", "center": [0.1, 0.2, 0.3], "radius": 1.5,
                 "transform": [[1, 0, 0, 0.5], [0, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
    "model": "phong",
    "local_viewer": False,
    "clamp": True,
    "global_ambient": [0.3, 0.2, 0.1],
    "lights": [
        {"type": "directional", "direction": [0, 0, -1], "ambient": [0.1, 0, 0],
         "diffuse": [1, 0, 0], "specular": [1, 0, 0]},
        {"type": "point", "position": [5, 2, -3], "attenuation": [1, 0.05, 0.01],
         "diffuse": [1, 1, 1], "specular": [1, 1, 1]},
        {"type": "spot", "position": [5, 2, -3], "direction": [0, 0, -1], "cutoff_deg": 20,
         "exponent": 10},
        {"type": "tube", "start": [-1, 3, 1], "end": [1, 3, 1], "samples": 16,
         "diffuse": [1, 1, 1]},
    ],
    "material": {"ambient": [0.11, 0.06, 0.11, 1.0], "diffuse": [0.43, 0.47, 0.54, 0.9],
                 "specular": [0.33, 0.33, 0.52, 1.0], "shininess": 9.85,
                 "emission": [0.01, 0.02, 0.03]},
}


def minimal(**changes) -> dict:
    """The smallest valid scene, with top-level changes."""
    d = {"geometry": {"type": "sphere"}, "lights": [{"type": "point", "position": [0, 0, 5]}]}
    d.update(changes)
    return d


# ----------------------------------------------------------------------------- round trips


def _assert_same_scene(a, b) -> None:
    """Two scenes are equal field by field (arrays compared exactly)."""
    da, db = scene_to_dict(a), scene_to_dict(b)
    assert da == db


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_save_load_round_trip(tmp_path: Path, suffix: str):
    scene = scene_from_dict(FULL_SCENE)
    path = tmp_path / f"scene{suffix}"
    if hasattr(phongfit.io, "atomic_write_text"):
        save_scene(scene, path)
    elif suffix == ".toml":
        path.write_text(to_toml(scene_to_dict(scene)))
    else:
        path.write_text(json.dumps(scene_to_dict(scene)))
    again = load_scene(path)
    _assert_same_scene(scene, again)
    # and a second round trip is a fixed point of the text itself
    if hasattr(phongfit.io, "atomic_write_text"):
        path2 = tmp_path / f"again{suffix}"
        save_scene(again, path2)
        assert path2.read_text() == path.read_text()


def test_round_trip_preserves_values():
    scene = scene_from_dict(FULL_SCENE)
    d = scene_to_dict(scene)
    assert d["model"] == "phong" and d["local_viewer"] is False and d["clamp"] is True
    assert d["geometry"]["transform"][1] == [0, 2, 0, 0]
    assert d["lights"][2]["cutoff_deg"] == 20 and d["lights"][2]["exponent"] == 10
    assert d["lights"][3]["samples"] == 16
    assert d["material"]["shininess"] == pytest.approx(9.85)
    assert d["material"]["diffuse"] == pytest.approx([0.43, 0.47, 0.54, 0.9])
    assert d["image"]["background"] == [0.1, 0.2, 0.3, 0.5]


def test_json_and_toml_files_load_the_same(tmp_path: Path):
    (tmp_path / "a.json").write_text(json.dumps(FULL_SCENE))
    (tmp_path / "a.toml").write_text(to_toml(FULL_SCENE))
    _assert_same_scene(load_scene(tmp_path / "a.json"), load_scene(tmp_path / "a.toml"))


def test_handwritten_toml(tmp_path: Path):
    text = """
model = "blinn-phong"
global_ambient = [0.1, 0.1, 0.1]

[geometry]
type = "sphere"
radius = 2.0

[material]
name = "jade"

[[lights]]
type = "directional"
direction = [0, 0, -1]

[[lights]]
type = "spot"
position = [0, 3, 3]
direction = [0, -1, -1]
cutoff_deg = 30
"""
    (tmp_path / "s.toml").write_text(text)
    scene = load_scene(tmp_path / "s.toml")
    assert scene.geometry.radius == 2.0
    assert isinstance(scene.lights[1], SpotLight) and scene.lights[1].cutoff_deg == 30
    assert scene.material_name == "jade"
    np.testing.assert_allclose(scene.material.diffuse, [0.54, 0.89, 0.63, 1.0])


def test_mesh_path_is_relative_to_the_scene_file(tmp_path: Path):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s.json").write_text(json.dumps(minimal(geometry={"type": "mesh",
                                                                  "path": "tri.obj"})))
    scene = load_scene(tmp_path / "s.json")
    assert Path(scene.geometry.path) == tmp_path / "tri.obj"


# ----------------------------------------------------------------------------- bad input


def _with(path: str, value) -> dict:
    """FULL_SCENE with the field at ``path`` (``a.b[1].c``) set to ``value``."""
    d = copy.deepcopy(FULL_SCENE)
    parts = path.replace("[", ".").replace("]", "").split(".")
    target = d
    for p in parts[:-1]:
        target = target[int(p)] if p.isdigit() else target[p]
    last = parts[-1]
    target[int(last) if last.isdigit() else last] = value
    return d


BAD = [
    # (what, scene, text the message must contain)
    ("unknown top-level field", _with("colour", 1), "colour"),
    ("unknown light field", _with("lights[1].foo", 1), "lights[1].foo"),
    ("unknown camera field", _with("camera.zoom", 2), "camera.zoom"),
    ("unknown material field", _with("material.roughness", 0.5), "material.roughness"),
    ("unknown geometry field", _with("geometry.height", 2), "geometry.height"),
    ("wrong vector length", _with("lights[1].position", [1, 2]), "lights[1].position"),
    ("wrong colour length", _with("material.diffuse", [1, 2]), "material.diffuse"),
    ("wrong attenuation length", _with("lights[2].attenuation", [1, 0]),
     "lights[2].attenuation"),
    ("negative radius", _with("geometry.radius", -1), "geometry.radius"),
    ("zero radius", _with("geometry.radius", 0), "geometry.radius"),
    ("negative shininess", _with("material.shininess", -2), "material.shininess"),
    ("negative colour", _with("lights[0].diffuse", [1, -0.1, 0]), "lights[0].diffuse"),
    ("NaN", _with("lights[0].direction", [0, float("nan"), -1]), "lights[0].direction"),
    ("infinity", _with("camera.eye", [0, 0, float("inf")]), "camera.eye"),
    ("unknown light type", _with("lights[3].type", "area"), "lights[3].type"),
    ("spot cutoff 120", _with("lights[2].cutoff_deg", 120), "lights[2].cutoff_deg"),
    ("spot cutoff negative", _with("lights[2].cutoff_deg", -5), "lights[2].cutoff_deg"),
    ("negative spot exponent", _with("lights[2].exponent", -1), "lights[2].exponent"),
    ("zero tube samples", _with("lights[3].samples", 0), "lights[3].samples"),
    ("fractional tube samples", _with("lights[3].samples", 2.5), "lights[3].samples"),
    ("zero direction", _with("lights[0].direction", [0, 0, 0]), "lights[0].direction"),
    ("all-zero attenuation", _with("lights[1].attenuation", [0, 0, 0]),
     "lights[1].attenuation"),
    ("bool as number", _with("geometry.radius", True), "geometry.radius"),
    ("string as vector", _with("lights[1].position", "0 0 5"), "lights[1].position"),
    ("unknown model", _with("model", "cook-torrance"), "model"),
    ("flag not a bool", _with("clamp", "yes"), "clamp"),
    ("unknown geometry type", _with("geometry.type", "cube"), "geometry.type"),
    ("unknown projection", _with("camera.projection", "fisheye"), "camera.projection"),
    ("fov out of range", _with("camera.fov_y_deg", 180), "camera.fov_y_deg"),
    ("zero image width", _with("image.width", 0), "image.width"),
    ("non-square supersampling", _with("image.samples_per_pixel", 3),
     "image.samples_per_pixel"),
    ("singular transform", _with("geometry.transform", [[0] * 4] * 4), "geometry.transform"),
    ("missing position", _with("lights[1]", {"type": "point"}), "lights[1].position"),
    ("missing geometry", {"lights": []}, "geometry"),
    ("missing lights", {"geometry": {"type": "sphere"}}, "lights"),
    ("missing mesh file", minimal(geometry={"type": "mesh", "path": "/nonexistent/x.obj"}),
     "geometry.path"),
    ("camera up parallel to view", _with("camera.up", [-1.0, -1.5, -5.0]), "camera.up"),
]


@pytest.mark.parametrize(("what", "scene", "needle"), BAD, ids=[b[0] for b in BAD])
def test_bad_input_raises_input_error_with_field_path(what, scene, needle):
    with pytest.raises(InputError) as info:
        scene_from_dict(scene)
    assert needle in str(info.value), (what, str(info.value))
    assert "\n" not in str(info.value)


def test_unknown_material_name_names_the_field():
    with pytest.raises(InputError) as info:
        scene_from_dict(_with("material", {"name": "unobtainium"}))
    assert "material.name" in str(info.value)


def test_unknown_material_name_is_an_input_error():
    with pytest.raises(InputError, match="unobtainium"):
        scene_from_dict(_with("material", {"name": "unobtainium"}))


def test_json_nan_literal_is_rejected(tmp_path: Path):
    """Python's json accepts the non-standard ``NaN`` literal; the loader must not."""
    text = json.dumps(FULL_SCENE).replace('"shininess": 9.85', '"shininess": NaN')
    assert "NaN" in text and json.loads(text)["material"]["shininess"] != 9.85
    (tmp_path / "nan.json").write_text(text)
    with pytest.raises(InputError, match=r"material\.shininess"):
        load_scene(tmp_path / "nan.json")


def test_json_infinity_literal_is_rejected(tmp_path: Path):
    text = json.dumps(FULL_SCENE).replace('"radius": 1.5', '"radius": Infinity')
    (tmp_path / "inf.json").write_text(text)
    with pytest.raises(InputError, match=r"geometry\.radius"):
        load_scene(tmp_path / "inf.json")


@pytest.mark.parametrize("text", ['{"geometry": {"type": "sphere"}, "lights": [', "[1, 2]",
                                  '{"geometry": }'])
def test_malformed_json_raises_input_error(tmp_path: Path, text: str):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        load_scene(path)
    assert str(path) in str(info.value)


def test_malformed_toml_raises_input_error(tmp_path: Path):
    path = tmp_path / "bad.toml"
    path.write_text("[geometry\ntype = sphere\n")
    with pytest.raises(InputError, match="malformed"):
        load_scene(path)


def test_missing_scene_file_raises_input_error(tmp_path: Path):
    with pytest.raises(InputError, match="cannot read"):
        load_scene(tmp_path / "nope.json")


def test_missing_relative_mesh_file(tmp_path: Path):
    (tmp_path / "s.json").write_text(json.dumps(minimal(geometry={"type": "mesh",
                                                                  "path": "gone.obj"})))
    with pytest.raises(InputError, match=r"geometry\.path.*gone\.obj"):
        load_scene(tmp_path / "s.json")


# ----------------------------------------------------------------------------- defaults


def test_material_defaults_are_opengl():
    m = scene_from_dict(minimal()).material
    np.testing.assert_array_equal(m.ambient, [0.2, 0.2, 0.2, 1.0])
    np.testing.assert_array_equal(m.diffuse, [0.8, 0.8, 0.8, 1.0])
    np.testing.assert_array_equal(m.specular, [0.0, 0.0, 0.0, 1.0])
    np.testing.assert_array_equal(m.emission, [0.0, 0.0, 0.0])
    assert float(m.shininess) == 0.0


def test_partial_material_keeps_other_defaults_and_alpha_one():
    m = scene_from_dict(minimal(material={"diffuse": [0.1, 0.2, 0.3],
                                          "shininess": 7})).material
    np.testing.assert_array_equal(m.diffuse, [0.1, 0.2, 0.3, 1.0])
    np.testing.assert_array_equal(m.ambient, [0.2, 0.2, 0.2, 1.0])
    assert float(m.shininess) == 7.0


def test_named_material_with_override():
    m = scene_from_dict(minimal(material={"name": "gold", "shininess": 10})).material
    np.testing.assert_allclose(m.diffuse, [0.75164, 0.60648, 0.22648, 1.0])
    assert float(m.shininess) == 10.0


def test_light_defaults():
    d = minimal(lights=[
        {"type": "directional", "direction": [0, 0, -1]},
        {"type": "point", "position": [0, 0, 5]},
        {"type": "spot", "position": [0, 0, 5], "direction": [0, 0, -1]},
        {"type": "tube", "start": [0, 0, 5], "end": [1, 0, 5]},
    ])
    lights = scene_from_dict(d).lights
    assert [type(x) for x in lights] == [DirectionalLight, PointLight, SpotLight, TubeLight]
    for x in lights:
        np.testing.assert_array_equal(x.ambient, [0, 0, 0])
        np.testing.assert_array_equal(x.diffuse, [1, 1, 1])
        np.testing.assert_array_equal(x.specular, [1, 1, 1])
    for x in lights[1:]:
        np.testing.assert_array_equal(x.attenuation, [1, 0, 0])
    assert lights[2].cutoff_deg == 180.0 and float(lights[2].exponent) == 0.0
    assert lights[3].samples >= 1


def test_top_level_defaults():
    scene = scene_from_dict(minimal())
    assert scene.model == "blinn-phong"
    assert scene.local_viewer is True
    assert scene.clamp is False
    assert scene.global_ambient == (0.2, 0.2, 0.2)
    assert scene.image.background == (0.0, 0.0, 0.0, 0.0)
    assert scene.image.samples_per_pixel == 1
    assert scene.camera.projection == "perspective"


def test_rgba_light_colour_and_rgb_background():
    d = minimal(image={"background": [0.1, 0.2, 0.3]},
                lights=[{"type": "point", "position": [0, 0, 5], "diffuse": [0.5, 0.6, 0.7, 1]}])
    scene = scene_from_dict(d)
    np.testing.assert_array_equal(scene.lights[0].diffuse, [0.5, 0.6, 0.7])
    assert scene.image.background == (0.1, 0.2, 0.3, 1.0)


def test_spot_cutoff_limits_accepted():
    for cutoff in (0, 45, 90, 180):
        d = minimal(lights=[{"type": "spot", "position": [0, 0, 5], "direction": [0, 0, -1],
                             "cutoff_deg": cutoff}])
        assert scene_from_dict(d).lights[0].cutoff_deg == cutoff


def test_a_small_uniform_scale_is_not_singular():
    """Singularity is judged relative to the matrix's size: a uniform scale by 1e-5
    (det 1e-15) was refused as "the 3x3 part is singular" by an absolute 1e-12."""
    d = minimal(geometry={"type": "sphere", "radius": 1e5, "transform": [
        [1e-5, 0, 0, 0], [0, 1e-5, 0, 0], [0, 0, 1e-5, 0], [0, 0, 0, 1]]})
    assert scene_from_dict(d).geometry.transform[0][0] == 1e-5
