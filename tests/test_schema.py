"""The scene file's JSON Schema and docs/scene-format.md against the loader.

The schema (``phongfit schema``) and :func:`phongfit.scene.scene_from_dict` are two
descriptions of one format: every scene in the repository (the docs' examples, the
synthetic dataset, the benchmark workloads, the default scene) must pass both, and both
must refuse the same malformed scenes.
"""

from __future__ import annotations

import copy
import json
import re
import tomllib
from pathlib import Path

import jsonschema
import pytest

from phongfit.cli import main
from phongfit.errors import InputError
from phongfit.scene import default_scene, load_scene, scene_from_dict, scene_to_dict
from phongfit.schema import scene_schema

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "scene-format.md"
VALIDATOR = jsonschema.Draft202012Validator(scene_schema())


def _doc_blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", DOC.read_text(), flags=re.S)


def _repo_scenes() -> list[tuple[str, dict]]:
    from phongfit.benchmark.workloads import w1_scene_dict, w2_scene_dict, w3_scene_dicts

    scenes = [(f"docs json {i}", json.loads(b)) for i, b in enumerate(_doc_blocks("json"))]
    scenes += [(f"docs toml {i}", tomllib.loads(b)) for i, b in enumerate(_doc_blocks("toml"))]
    manifest = json.loads((ROOT / "data_synthetic" / "manifest.json").read_text())
    scenes += [(f"data_synthetic {item['image']}", item["scene"]) for item in manifest["items"]]
    scenes += [("W1", w1_scene_dict(64)[0]), ("W2", w2_scene_dict(64))]
    scenes += [(f"W3 {i}", d) for i, d in enumerate(w3_scene_dicts(16, limit=3))]
    scenes += [("default scene", scene_to_dict(default_scene()))]
    return scenes


def test_schema_is_a_valid_draft_2020_12_schema():
    jsonschema.Draft202012Validator.check_schema(scene_schema())


def test_docs_have_examples_to_check():
    assert len(_doc_blocks("json")) >= 4 and len(_doc_blocks("toml")) == 1


@pytest.mark.parametrize("name,scene", _repo_scenes(), ids=lambda x: x if isinstance(x, str)
                         else "")
def test_every_repository_scene_passes_schema_and_loader(name, scene):
    errors = [e.message for e in VALIDATOR.iter_errors(scene)]
    assert not errors, f"{name}: {errors}"
    scene_from_dict(scene)  # raises on anything the loader refuses


def test_the_toml_example_is_the_json_example():
    toml_scene = scene_from_dict(tomllib.loads(_doc_blocks("toml")[0]))
    assert toml_scene.geometry.radius == 1 and len(toml_scene.lights) == 2
    assert toml_scene.camera.fov_y_deg == 45 and toml_scene.material_name == "gold"


_BASE = {"geometry": {"type": "sphere"},
         "lights": [{"type": "point", "position": [1, 2, 3]}],
         "material": {"ambient": [0.1, 0.1, 0.1], "shininess": 8}}


def _with(path: tuple, value) -> dict:
    d = copy.deepcopy(_BASE)
    target = d
    for key in path[:-1]:
        target = target[key]
    if value is _DELETE:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return d


_DELETE = object()

INVALID = {
    "unknown top-level field": _with(("colour",), 1),
    "missing lights": _with(("lights",), _DELETE),
    "missing geometry": _with(("geometry",), _DELETE),
    "unknown geometry": _with(("geometry", "type"), "cube"),
    "negative radius": _with(("geometry", "radius"), -1),
    "unknown light type": _with(("lights", 0, "type"), "laser"),
    "list-valued light type": _with(("lights", 0, "type"), ["point"]),
    "short position": _with(("lights", 0, "position"), [1, 2]),
    "unknown light field": _with(("lights", 0, "colour"), [1, 1, 1]),
    "negative colour": _with(("lights", 0, "diffuse"), [1, -1, 1]),
    "spot cutoff 120": {**_BASE, "lights": [{"type": "spot", "position": [0, 0, 2],
                                             "direction": [0, 0, -1], "cutoff_deg": 120}]},
    "fractional tube samples": {**_BASE, "lights": [{"type": "tube", "start": [0, 0, 2],
                                                     "end": [1, 0, 2], "samples": 2.5}]},
    "unknown model": _with(("model",), "cook-torrance"),
    "clamp as a string": _with(("clamp",), "yes"),
    "zero width": {**_BASE, "image": {"width": 0}},
    "fov 180": {**_BASE, "camera": {"fov_y_deg": 180}},
    "negative shininess": _with(("material", "shininess"), -2),
    "five-number specular": _with(("material", "specular"), [1, 1, 1, 1, 1]),
    "mesh without a path": {**_BASE, "geometry": {"type": "mesh"}},
    "unknown shading": _with(("shading",), "gouraud"),
    "crease 200": {**_BASE, "geometry": {"type": "mesh", "path": "x.obj", "crease_deg": 200}},
}


@pytest.mark.parametrize("case", sorted(INVALID))
def test_schema_and_loader_refuse_the_same_malformed_scenes(case):
    scene = INVALID[case]
    assert list(VALIDATOR.iter_errors(scene)), f"schema accepted: {case}"
    with pytest.raises(InputError):
        scene_from_dict(scene)


def test_base_of_the_invalid_cases_is_valid():
    assert not list(VALIDATOR.iter_errors(_BASE))
    scene_from_dict(_BASE)


def test_schema_command_prints_the_schema(capsys, tmp_path):
    assert main(["schema"]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads(json.dumps(scene_schema()))
    out = tmp_path / "scene.schema.json"
    assert main(["schema", "-o", str(out)]) == 0
    assert json.loads(out.read_text())["title"] == "phongfit scene"


def test_a_render_record_is_usable_as_a_scene_file(tmp_path):
    scene_file = tmp_path / "s.json"
    scene_file.write_text(json.dumps({**_BASE, "image": {"width": 12, "height": 10}}))
    out = tmp_path / "r.jpg"  # JPEG: the record goes to the sidecar r.jpg.json
    assert main(["render", str(scene_file), "-o", str(out), "--quiet"]) == 0
    sidecar = Path(str(out) + ".json")
    record = json.loads(sidecar.read_text())
    assert "phongfit_version" in record and "scene" in record
    again = load_scene(sidecar)
    assert (again.image.width, again.image.height) == (12, 10)
    assert again.lights[0].position.tolist() == [1, 2, 3]
    # …but a record with a stray key is still validated as a scene, and refused
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**record, "extra": 1}))
    with pytest.raises(InputError, match="unknown field"):
        load_scene(bad)
