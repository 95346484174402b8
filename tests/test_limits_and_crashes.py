"""Issue 13, defects 11-14: bounded work, every malformed input exit 2, quiet pipes,
Ctrl-C 130, and Python API validation."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
from processes import interruptible_children

import phongfit as pf
from phongfit._fit import View, fit
from phongfit._fit.batch import BatchError, fit_batch
from phongfit.cli import main
from phongfit.errors import InputError
from phongfit.io import write_image
from phongfit.limits import parse_bytes

ROOT = Path(__file__).resolve().parents[1]
SPHERE = {
    "image": {"width": 16, "height": 16},
    "camera": {"eye": [0, 0, 3], "fov_y_deg": 45},
    "geometry": {"type": "sphere", "radius": 1},
    "lights": [{"type": "directional", "direction": [-1, -1, -1]}],
    "material": {"name": "jade"},
}


def scene_with(**changes) -> dict:
    d = json.loads(json.dumps(SPHERE))
    for key, value in changes.items():
        d[key] = value
    return d


def bad(args, capsys, needle: str | None = None) -> str:
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("phongfit: error: "), err
    if needle is not None:
        assert needle in err[0], err[0]
    return err[0]


# --------------------------------------------------------------------------- 11. limits


@pytest.mark.parametrize("scene, needle", [
    (scene_with(image={"width": 30000, "height": 30000}), "beyond the budget"),
    (scene_with(image={"width": 64, "height": 64, "samples_per_pixel": 1000000}),
     "beyond the budget"),
    (scene_with(geometry={"type": "teapot", "tessellation": 100000}), "beyond the budget"),
    (scene_with(lights=[{"type": "tube", "start": [0, 2, 2], "end": [1, 2, 2],
                         "samples": 10_000_000}]), "beyond the budget"),
    (scene_with(image={"width": 256, "height": 256},
                lights=[{"type": "point", "position": [0, 0, 3]}] * 10000), "beyond the budget"),
])
def test_oversized_renders_are_refused_before_allocating(tmp_path, capsys, monkeypatch,
                                                         scene, needle):
    monkeypatch.setenv("PHONGFIT_MAX_MEMORY", "1G")
    path = tmp_path / "s.json"
    path.write_text(json.dumps(scene))
    line = bad(["render", str(path), "-o", str(tmp_path / "r.exr")], capsys, needle)
    assert "--max-memory" in line and "GiB" in line
    assert sorted(os.listdir(tmp_path)) == ["s.json"]


def test_default_budget_refuses_a_30000_square_render(tmp_path, capsys):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(scene_with(image={"width": 30000, "height": 30000})))
    bad(["render", str(path), "-o", str(tmp_path / "r.exr")], capsys, "beyond the budget")


def test_max_memory_flag_sets_the_budget(tmp_path, capsys):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(SPHERE))
    bad(["render", str(path), "-o", str(tmp_path / "r.exr"), "--max-memory", "1K"], capsys,
        "1 KiB")
    from phongfit.limits import set_budget

    set_budget(None)
    assert parse_bytes("2G") == 2 * 2**30 and parse_bytes("512M") == 512 * 2**20
    with pytest.raises(InputError):
        parse_bytes("lots")


def _png_header_only(path: Path, width: int, height: int) -> None:
    """A small PNG file whose header declares width x height (the data is one empty row)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 6, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
                     + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b""))


def test_image_header_size_is_checked_before_decoding(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PHONGFIT_MAX_MEMORY", "1G")
    target = tmp_path / "huge.png"
    _png_header_only(target, 16000, 16000)
    scene = tmp_path / "s.json"
    scene.write_text(json.dumps(SPHERE))
    bad(["fit", str(target), "--scene", str(scene), "-o", str(tmp_path / "f.json")], capsys,
        "16000x16000")
    assert not (tmp_path / "f.json").exists()


def test_huge_multistart_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PHONGFIT_MAX_MEMORY", "1M")
    scene = pf.scene_from_dict(SPHERE)
    with pytest.raises(InputError, match="beyond the budget"):
        fit(View(np.zeros((16, 16, 4)), scene), multistart=5000)


def test_fifo_target_does_not_hang(tmp_path):
    fifo = tmp_path / "target.png"
    os.mkfifo(fifo)
    scene = tmp_path / "s.json"
    scene.write_text(json.dumps(SPHERE))
    run = subprocess.run([sys.executable, "-m", "phongfit", "fit", str(fifo), "--scene",
                          str(scene), "-o", str(tmp_path / "f.json")], capture_output=True,
                         text=True, timeout=120, cwd=ROOT)
    assert run.returncode == 2 and "not a regular file" in run.stderr
    fifo_scene = tmp_path / "scene.json.fifo"
    os.mkfifo(fifo_scene)
    assert main(["render", str(fifo_scene), "-o", str(tmp_path / "r.exr")]) == 2


# --------------------------------------------------------------------------- 12. batch items


def test_every_item_failure_is_its_own_record():
    scene = pf.scene_from_dict(SPHERE)
    good = View(np.asarray(pf.render(scene, dtype="float64")), scene)

    def type_error():
        raise TypeError("unhashable type: 'list'")

    def recursion():
        raise RecursionError("maximum recursion depth exceeded")

    out = fit_batch([type_error, good, recursion], dtype="float64")
    assert isinstance(out[0], BatchError) and "TypeError" in out[0].error
    assert isinstance(out[2], BatchError) and "nested too deeply" in out[2].error
    assert not isinstance(out[1], BatchError) and out[1].converged


def test_fit_batch_records_malformed_inline_scenes(tmp_path, capsys):
    scene = pf.scene_from_dict(SPHERE)
    write_image(tmp_path / "a.exr", np.asarray(pf.render(scene, dtype="float64")))
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100000 + "]" * 100000)
    items = [{"id": "list-type", "image": "a.exr", "scene": scene_with(
                 geometry={"type": ["sphere"]})},
             {"id": "dict-type", "image": "a.exr", "scene": scene_with(
                 lights=[{"type": {"a": 1}}])},
             {"id": "deep", "image": "a.exr", "scene": "deep.json"},
             {"id": "huge-int", "image": "a.exr", "scene": scene_with(
                 geometry={"type": "sphere", "radius": 10 ** 400})}]
    manifest = tmp_path / "m.json"
    manifest.write_text(json.dumps({"items": items}))
    out = tmp_path / "r.jsonl"
    assert main(["fit-batch", str(manifest), "-o", str(out), "--quiet"]) == 3
    recs = {r["id"]: r for r in map(json.loads, out.read_text().splitlines())}
    assert set(recs) == {r["id"] for r in items}
    assert all(r["status"] == "error" for r in recs.values())
    assert "geometry.type" in recs["list-type"]["error"]
    assert "nested too deeply" in recs["deep"]["error"]


# --------------------------------------------------------------------------- 13. exit 2


@pytest.mark.parametrize("content, suffix, needle", [
    (json.dumps(scene_with(geometry={"type": ["sphere"]})), ".json", "geometry.type"),
    (json.dumps(scene_with(geometry={"type": {"sphere": 1}})), ".json", "geometry.type"),
    (json.dumps(scene_with(lights=[{"type": ["point"]}])), ".json", "lights[0].type"),
    (json.dumps(scene_with(model=["phong"])), ".json", "model"),
    ("[" * 100000 + "]" * 100000, ".json", "nested too deeply"),
    ("a = " + "[" * 100000 + "]" * 100000, ".toml", "malformed"),
    (json.dumps(scene_with(geometry={"type": "sphere", "radius": 1e308})), ".json", "radius"),
    ('{"geometry": {"type": "sphere", "radius": 1' + "0" * 400 + '}, "lights": []}', ".json",
     "radius"),
    (b"\xff\xfe{\x00}", ".json", "not UTF-8"),
    (json.dumps(scene_with(geometry={"type": "sphere", "transform": [[1, 2], 3, 4, 5]})),
     ".json", "transform"),
    # a last row other than [0, 0, 0, 1]: the sphere inverted the whole 4x4 (exit 1,
    # LinAlgError, for w = 0; a silently wrong sphere for a projective row) and meshes
    # ignored the row
    (json.dumps(scene_with(geometry={"type": "sphere", "transform": [
        [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 0]]})), ".json", "affine"),
    (json.dumps(scene_with(geometry={"type": "sphere", "transform": [
        [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [1, 1, 1, 0]]})), ".json", "affine"),
    (json.dumps(scene_with(geometry={"type": "teapot", "transform": [
        [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 2]]})), ".json", "affine"),
    (json.dumps(scene_with(image={"width": 8, "height": 8}, geometry={
        "type": "sphere", "transform": [[1, 0, 0, 0], [0, 1, 0, 0], [2, 2, 0, 0], [0, 0, 0, 1]]})),
     ".json", "singular"),
])
def test_malformed_scenes_exit_2(tmp_path, capsys, content, suffix, needle):
    path = tmp_path / f"s{suffix}"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    bad(["render", str(path), "-o", str(tmp_path / "r.exr")], capsys, needle)
    assert sorted(os.listdir(tmp_path)) == [path.name]


@pytest.mark.parametrize("content, needle", [
    (b"\xff\xfe[]", "not UTF-8"),
    (b"[" * 100000 + b"]" * 100000, "nested too deeply"),
    (b'[{"image": "a.exr", "noise_sigma": 1' + b"0" * 5000 + b"}]", "not valid JSON"),
])
def test_malformed_manifests_exit_2(tmp_path, capsys, content, needle):
    manifest = tmp_path / "m.json"
    manifest.write_bytes(content)
    bad(["fit-batch", str(manifest), "-o", str(tmp_path / "r.jsonl")], capsys, needle)
    assert not (tmp_path / "r.jsonl").exists()


def test_broken_pipe_exits_quietly():
    run = subprocess.run(f"{sys.executable} -m phongfit materials | head -1", shell=True,
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert run.stdout.startswith("name") and run.stderr == ""
    run = subprocess.run([sys.executable, "-c", (
        "import subprocess, sys; p = subprocess.Popen([sys.executable, '-m', 'phongfit', "
        "'materials', '--format', 'json'], stdout=subprocess.PIPE, stderr=subprocess.PIPE); "
        "p.stdout.read(10); p.stdout.close(); err = p.stderr.read(); "
        "sys.exit(100 + p.wait() if err else p.wait())")], timeout=120, cwd=ROOT)
    assert run.returncode == 0


@pytest.mark.parametrize("output", ["/dev/stdout", "-"])
def test_broken_pipe_on_a_special_output_exits_quietly(tmp_path, output):
    """`-o /dev/stdout | head -c 10`: a write to the special file once failed with
    "cannot write file: Broken pipe", exit 2 (the 480 KB teapot OBJ fills the pipe, so
    the reader has gone before the write ends)."""
    run = subprocess.run(f"{sys.executable} -m phongfit mesh teapot -o {output} --quiet "
                         "| head -c 10; exit ${PIPESTATUS[0]}", shell=True,
                         executable="/bin/bash", capture_output=True, timeout=120,
                         cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert (run.returncode, len(run.stdout), run.stderr) == (0, 10, b"")


@pytest.mark.parametrize("args", [["materials"], ["schema"], ["schema", "-o", "-"],
                                  ["mesh", "sphere", "-o", "-"],
                                  ["convert", "--material", "gold", "-o", "c.json"]])
def test_closed_stdout_is_exit_2_with_one_line(tmp_path, args):
    """Started with standard output closed (`>&-`): exit 1 with a traceback
    (AttributeError: 'NoneType' object has no attribute 'flush') before; now exit 2,
    one line, nothing written."""
    import shlex

    run = subprocess.run(f"{sys.executable} -m phongfit {shlex.join(args)} >&-", shell=True,
                         capture_output=True, text=True, timeout=120, cwd=tmp_path,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "standard output" in lines[0] and "closed" in lines[0], lines
    assert os.listdir(tmp_path) == []


def test_ctrl_c_in_fit_batch_exits_130(tmp_path):
    scene = pf.scene_from_dict(SPHERE)
    write_image(tmp_path / "a.exr", np.asarray(pf.render(scene, dtype="float64")),
                   metadata={"scene": SPHERE})
    (tmp_path / "m.json").write_text(json.dumps([{"id": f"i{k}", "image": "a.exr"}
                                                 for k in range(200)]))
    results = tmp_path / "r.jsonl"
    with interruptible_children():
        proc = subprocess.Popen([sys.executable, "-m", "phongfit", "fit-batch",
                                 str(tmp_path / "m.json"), "-o", str(results),
                                 "--chunk-size", "1", "--no-server"], cwd=ROOT,
                                stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    # interrupt in the middle of the batch: once the first item is on disk (chunks of one:
    # 199 more to go, far more than the interrupt takes to arrive)
    while not (results.exists() and results.read_text().count("\n") >= 1):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert results.read_text().count("\n") < 200


# --------------------------------------------------------------------------- 14. the API


@pytest.mark.parametrize("target", [
    np.full((16, 16, 4), 200, np.uint8), np.ones((16, 16, 4), bool),
    np.ones((16, 16, 4), np.int64), np.ones((16, 16, 4), complex),
])
def test_integer_bool_complex_targets_are_refused(target):
    scene = pf.scene_from_dict(SPHERE)
    with pytest.raises(InputError, match="target"):
        fit(View(target, scene))


def test_material_with_wrong_entry_counts_is_refused():
    with pytest.raises(InputError, match="Material.diffuse: expected 4"):
        pf.Material(diffuse=np.ones(7))
    with pytest.raises(InputError, match="Material.emission"):
        pf.Material(emission=np.ones(5))
    with pytest.raises(TypeError, match="Material.ambient"):
        pf.Material(ambient=np.ones(4, complex))


def test_material_lists_are_arrays_and_none_fields_are_named():
    """Material(ambient=[0.1] * 4) was kept as a list (a pytree node, not a leaf) and
    render failed with "TypeError: list indices must be integers or slices, not tuple";
    a None field was let through to "'NoneType' object is not subscriptable"."""
    import jax

    scene = pf.scene_from_dict(SPHERE)
    listed = pf.Material(ambient=[0.1] * 4, diffuse=(0.5, 0.4, 0.3, 1), shininess=5,
                         specular=[0.2, 0.2, 0.2, 1.0], emission=[0, 0, 0])
    arrays = pf.Material(ambient=np.full(4, 0.1), diffuse=np.array([0.5, 0.4, 0.3, 1.0]),
                         shininess=5, specular=np.array([0.2, 0.2, 0.2, 1.0]))
    assert isinstance(listed.ambient, np.ndarray) and listed.ambient.dtype == np.float64
    assert len(jax.tree.leaves(listed)) == 5 and listed == arrays
    np.testing.assert_array_equal(pf.render(scene, material=listed, dtype="float64"),
                                  pf.render(scene, material=arrays, dtype="float64"))
    with pytest.raises(InputError, match="Material.ambient: expected 4 values"):
        pf.Material(ambient=[0.1] * 3)
    for bad in (["a"] * 4, [True] * 4, [None] * 4, [1j] * 4, [0.1, [0.2, 0.3]]):
        with pytest.raises(TypeError, match="Material.ambient: expected a sequence of numbers"):
            pf.Material(ambient=bad)
    for name in ("ambient", "shininess", "emission"):
        with pytest.raises(TypeError, match=f"Material.{name}: expected numbers, got None"):
            pf.Material(**{name: None})
    # rebuilt from leaves (jax.tree.map), a Material is not validated: render names it
    holed = jax.tree.map(lambda x: None if np.shape(x) == (4,) else x, pf.Material())
    with pytest.raises(TypeError, match="material.ambient: expected numbers, got None"):
        pf.render(scene, material=holed)
    # a list holding traced values stays traceable
    spec = jax.jit(lambda s: pf.Material(specular=[s, 0.0, 0.0, 1.0]).specular)(0.5)
    np.testing.assert_allclose(spec, [0.5, 0.0, 0.0, 1.0])


def test_render_arguments_are_named_in_errors():
    scene = pf.scene_from_dict(SPHERE)
    with pytest.raises(InputError, match="dtype"):
        pf.render(scene, dtype="float16")
    with pytest.raises(TypeError, match="scene"):
        pf.render(None)
    with pytest.raises(TypeError, match="material"):
        pf.render(scene, material={"diffuse": [1, 1, 1]})
    with pytest.raises(InputError, match="dtype"):
        pf.make_shader(scene, dtype="int8")


def test_render_refuses_negative_or_nan_material_values():
    """shininess -1 rendered a (wrong) image and NaN an image of NaN pixels, silently."""
    scene = pf.scene_from_dict(SPHERE)
    for mat in (pf.Material(shininess=np.array(-1.0)), pf.Material(shininess=np.array(np.nan)),
                pf.Material(diffuse=np.array([0.5, -0.1, 0.5, 1.0])),
                pf.Material(emission=np.array([np.inf, 0.0, 0.0]))):
        with pytest.raises(InputError, match="material.*finite and non-negative"):
            pf.render(scene, material=mat)
    # traced materials (gradients through render) are not checked
    import jax

    g = jax.grad(lambda n: pf.render(scene, material=pf.Material(
        specular=np.ones(4), shininess=n), dtype="float64")[..., 0].sum())(10.0)
    assert np.isfinite(g)


def test_fit_view_without_a_scene_and_non_string_names_are_type_errors():
    """View(image, None) and View(image, {...}) raised AttributeError ('NoneType' object
    has no attribute 'material'); get_material(3) AttributeError ('int' object has no
    attribute 'strip')."""
    scene = pf.scene_from_dict(SPHERE)
    image = np.asarray(pf.render(scene, dtype="float64"))
    for bad in (None, SPHERE):
        with pytest.raises(TypeError, match="View.scene: expected a phongfit Scene"):
            fit(View(image, bad), dtype="float64")
    with pytest.raises(TypeError, match="material name"):
        pf.get_material(3)
