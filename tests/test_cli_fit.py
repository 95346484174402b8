"""``phongfit fit`` from the command line: results, MTL, exit codes 0/2/3, nothing half-written."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scenes import JADE_TWO_LIGHTS

from phongfit.cli import main
from phongfit.io import read_mtl, write_image
from phongfit.material import get_entry
from phongfit.render import render
from phongfit.scene import scene_from_dict

SCENE = JADE_TWO_LIGHTS


@pytest.fixture(scope="module")
def target(tmp_path_factory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("fit")
    scene_path = d / "scene.json"
    scene_path.write_text(json.dumps(SCENE))
    image = np.asarray(render(scene_from_dict(SCENE), dtype="float64"))
    target_path = d / "target.exr"
    write_image(target_path, image, metadata={"scene": SCENE})
    return target_path, scene_path


def outputs(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir()}


def test_fit_from_image_record_writes_json_and_mtl(target, tmp_path, capsys):
    t, _ = target
    out, mtl = tmp_path / "fit.json", tmp_path / "fit.mtl"
    assert main(["fit", str(t), "-o", str(out), "--mtl", str(mtl), "--quiet",
                 "--dtype", "float64"]) == 0
    d = json.loads(out.read_text())
    jade = get_entry("jade")
    assert d["converged"] is True
    np.testing.assert_allclose(d["material"]["diffuse"][:3], jade.diffuse[:3], rtol=1e-5)
    np.testing.assert_allclose(d["material"]["shininess"], jade.shininess, rtol=1e-5)
    assert d["identifiable"]["ambient"][3] is False and d["stderr"]["ambient"][3] is None
    m = read_mtl(mtl)
    np.testing.assert_allclose(m["specular"][:3], jade.specular[:3], rtol=1e-5)


def test_fit_json_on_stdout(target, tmp_path, capsys):
    t, s = target
    assert main(["fit", str(t), "--scene", str(s), "-o", str(tmp_path / "f.json"), "--json",
                 "--quiet"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["model"] == "blinn-phong" and "phongfit_version" in printed


def test_multistart_beyond_the_shininess_grid(target, tmp_path):
    """--multistart 34 (more starts than the 33 points of varpro's shininess grid) exited
    1: "incompatible shapes for broadcasting: (33,), (34,)"; the extra starts repeat the
    best grid minimum."""
    t, s = target
    out = tmp_path / "f.json"
    assert main(["fit", str(t), "--scene", str(s), "-o", str(out), "--multistart", "34",
                 "--quiet", "--dtype", "float64"]) == 0
    d = json.loads(out.read_text())
    assert d["multistart"]["starts"] == 34
    np.testing.assert_allclose(d["material"]["shininess"], get_entry("jade").shininess,
                               rtol=1e-5)


def test_fit_preset(target, tmp_path, capsys):
    """--preset picks a measured setting (accurate: float64) and refuses explicit
    solver/dtype flags beside it."""
    t, _ = target
    out = tmp_path / "p.json"
    assert main(["fit", str(t), "-o", str(out), "--quiet", "--preset", "accurate"]) == 0
    d = json.loads(out.read_text())
    np.testing.assert_allclose(d["material"]["shininess"], get_entry("jade").shininess,
                               rtol=1e-6)  # float32 EXR pixels: exact to their rounding
    assert main(["fit", str(t), "-o", str(tmp_path / "q.json"), "--preset", "fast",
                 "--solver", "lm"]) == 2
    assert "drop --solver" in capsys.readouterr().err
    assert not (tmp_path / "q.json").exists()
    assert main(["fit", str(t), "-o", str(tmp_path / "q.json"), "--preset", "slow"]) == 2


def test_not_converged_exits_3_and_still_writes(target, tmp_path):
    t, s = target
    out = tmp_path / "f.json"
    code = main(["fit", str(t), "--scene", str(s), "-o", str(out), "--solver", "lm",
                 "--max-steps", "1", "--start", "stenseth/pewter", "--quiet"])
    assert code == 3
    assert json.loads(out.read_text())["converged"] is False


def bad(args, capsys) -> str:
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("phongfit: error: "), err
    return err[0]


def test_bad_fit_inputs_exit_2_and_write_nothing(target, tmp_path, capsys):
    t, s = target
    out = ["-o", str(tmp_path / "f.json"), "--mtl", str(tmp_path / "f.mtl")]
    assert "solver" in bad(["fit", str(t), "--scene", str(s), "--solver", "magic", *out], capsys)
    assert "kx" in bad(["fit", str(t), "--scene", str(s), "--free", "kx.r", *out], capsys)

    small = dict(SCENE, image={"width": 20, "height": 20})
    (tmp_path / "small.json").write_text(json.dumps(small))
    line = bad(["fit", str(t), "--scene", str(tmp_path / "small.json"), *out], capsys)
    assert "size" in line or "40" in line

    dark = dict(SCENE, lights=[])
    (tmp_path / "dark.json").write_text(json.dumps(dark))
    assert "light" in bad(["fit", str(t), "--scene", str(tmp_path / "dark.json"), *out], capsys)

    empty = dict(SCENE, camera={"eye": [0, 0, 3], "target": [0, 0, 4], "fov_y_deg": 45})
    (tmp_path / "away.json").write_text(json.dumps(empty))
    assert "visible" in bad(["fit", str(t), "--scene", str(tmp_path / "away.json"), *out],
                            capsys)

    plain = tmp_path / "norecord.exr"
    write_image(plain, np.zeros((40, 40, 4)))
    assert "--scene" in bad(["fit", str(plain), *out], capsys)

    assert "missing.exr" in bad(["fit", str(tmp_path / "missing.exr"), "--scene", str(s), *out],
                                capsys)
    assert outputs(tmp_path) == {"small.json", "dark.json", "away.json", "norecord.exr"}
