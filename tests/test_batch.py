"""Batch fitting: ``fit_batch`` equals fitting each item alone, sharding over 4 host
devices equals the unsharded run, failing items are recorded, and ``fit-batch`` resumes
after being killed with no duplicate and no missing item."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import phongfit  # noqa: F401
from phongfit._fit import NEUTRAL_START, View, fit, to_vector
from phongfit._fit.batch import BatchError, _bucket, fit_batch
from phongfit._fit.manifest import ResultsFile, read_manifest
from phongfit.cli import main
from phongfit.io import write_image
from phongfit.material import get_material
from phongfit.metrics import relative_error
from phongfit.render import render
from phongfit.scene import material_from_dict, scene_from_dict

ROOT = Path(__file__).resolve().parents[1]
LIGHTS = [
    {"type": "directional", "direction": [-1, -1, -1], "diffuse": [0.8] * 3,
     "specular": [0.8] * 3},
    {"type": "point", "position": [-2, 1, 2], "attenuation": [1, 0, 0.1],
     "diffuse": [0.6] * 3, "specular": [0.6] * 3},
]


def scene_dict(size=24, model="blinn-phong", geometry="sphere", material="gold"):
    return {"image": {"width": size, "height": size},
            "camera": {"eye": [0, 0, 3], "fov_y_deg": 45}, "geometry": {"type": geometry},
            "model": model, "global_ambient": [0.2, 0.2, 0.2], "lights": LIGHTS,
            "material": {"name": material}}


def view_of(material, **kw) -> View:
    scene = scene_from_dict(scene_dict(material=material, **kw))
    target = np.asarray(render(scene, dtype="float64"))
    return View(target, scene.replace(material=NEUTRAL_START), name=f"{material}-{kw}")


def max_rel(a: np.ndarray, b: np.ndarray, floor: float = 1e-3) -> float:
    return float(np.max(relative_error(a, b, floor=floor)))


def test_bucket_sizes():
    assert [_bucket(n, 1) for n in (1, 2, 3, 5, 7, 13, 43, 64, 65)] == [
        1, 2, 3, 6, 8, 16, 48, 64, 96]
    assert [_bucket(n, 4) for n in (1, 4, 5, 43)] == [4, 4, 8, 48]
    for n in range(1, 300):  # enough room, at most a third of padding
        b = _bucket(n, 1)
        assert n <= b and (b - n) <= max(b / 3, 1)


@pytest.mark.slow  # (suite time: a heavy run; `pytest -m slow` runs it)
def test_batch_equals_single_fits():
    """Two structure groups (Blinn-Phong, Phong), a broken item in the middle: every
    result equals fit() on that item alone."""
    views = [view_of(m) for m in ("gold", "jade", "ruby")]
    noisy = view_of("pearl")  # known noise: per-item weights, and comparable stderrs
    rng = np.random.default_rng(3)
    noisy = View(noisy.target + rng.normal(0, 0.01, noisy.target.shape), noisy.scene,
                 sigma=0.01, name="noisy pearl")
    views += [noisy] + [view_of(m, model="phong") for m in ("silver", "black_plastic")]
    bad = View(np.zeros((5, 5, 4)), views[0].scene, name="wrong-size")
    items = views[:2] + [bad] + views[2:]
    seen = []
    out = fit_batch(items, dtype="float64", chunk_size=4,
                    on_result=lambda i, r: seen.append(i))
    assert sorted(seen) == list(range(len(items)))
    assert isinstance(out[2], BatchError) and "wrong-size" in out[2].error
    assert "5x5" in out[2].error
    for view, res in zip(views, out[:2] + out[3:], strict=True):
        single = fit(view, dtype="float64")
        assert res.converged and single.converged
        assert max_rel(res.x, single.x) < 1e-9
        assert res.reasons == single.reasons
        assert np.array_equal(res.free, single.free)
        if view.sigma is not None:
            fitted = np.isfinite(single.stderr)
            assert fitted.sum() >= 10
            assert np.max(np.abs(res.stderr[fitted] / single.stderr[fitted] - 1)) < 1e-9
            np.testing.assert_allclose(res.correlation["matrix"], single.correlation["matrix"],
                                       atol=1e-9)
            assert abs(res.condition_number / single.condition_number - 1) < 1e-9
        assert res.extra["batch"]["items"] == (4 if view.scene.model == "blinn-phong" else 2)
    from phongfit._fit import to_vector

    truth = to_vector(get_material("ruby"))
    fitted = out[3].x
    assert max_rel(fitted[[0, 1, 2, 4, 5, 6, 8, 9, 10, 12]],
                   truth[[0, 1, 2, 4, 5, 6, 8, 9, 10, 12]]) < 1e-6


def test_batch_options_and_errors():
    with pytest.raises(phongfit.InputError, match="unknown solver"):
        fit_batch([view_of("gold")], solver="nope")
    with pytest.raises(phongfit.PhongfitError, match="chunk_size"):
        fit_batch([view_of("gold")], chunk_size=0)
    out = fit_batch([lambda: (_ for _ in ()).throw(OSError("disk gone"))])
    assert isinstance(out[0], BatchError) and out[0].error == "disk gone"


SHARDED = textwrap.dedent("""
    import json, sys
    import jax, numpy as np
    sys.path.insert(0, {tests!r})
    from test_batch import view_of
    from phongfit._fit.batch import fit_batch
    assert len(jax.devices()) == 4, jax.devices()
    views = [view_of(m) for m in ("gold", "jade", "ruby", "pearl", "silver")]
    sharded = fit_batch(views, dtype="float64")
    single = fit_batch(views, dtype="float64", devices=jax.devices()[:1])
    print(json.dumps({{"sharded": [r.x.tolist() for r in sharded],
                      "single": [r.x.tolist() for r in single],
                      "devices": [r.extra["batch"]["devices"] for r in sharded],
                      "buckets": sharded[0].extra["batch"]["buckets"]}}))
""")


@pytest.mark.slow  # (suite time: a heavy run; `pytest -m slow` runs it)
def test_sharded_over_four_host_devices_equals_unsharded():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", SHARDED.format(tests=str(ROOT / "tests"))],
                          capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["devices"] == [4] * 5
    assert res["buckets"] == [8]  # 5 items padded to 4 devices × 2
    a, b = np.array(res["sharded"]), np.array(res["single"])
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)


# --------------------------------------------------------------------------- manifests


def write_manifest(folder: Path, specs) -> Path:
    """Targets written as EXRs with their scenes recorded; a JSON manifest of them."""
    items = []
    for k, (material, size) in enumerate(specs):
        d = scene_dict(size=size, material=material)
        image = folder / f"{k:02d}-{material}-{size}.exr"
        write_image(image, np.asarray(render(scene_from_dict(d), dtype="float64")),
                    metadata={"scene": d})
        items.append({"image": image.name, "id": f"item{k}"})
    path = folder / "manifest.json"
    path.write_text(json.dumps({"items": items}))
    return path


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_fit_batch_cli_manifest_and_resume(tmp_path, capsys):
    manifest = write_manifest(tmp_path, [("gold", 20), ("jade", 20), ("ruby", 20)])
    # a CSV manifest with an unreadable item and an inline scene path
    (tmp_path / "scene.json").write_text(json.dumps(scene_dict(size=20)))
    (tmp_path / "m.csv").write_text("id,image,scene\na,00-gold-20.exr,\n"
                                    "b,missing.exr,scene.json\nc,01-jade-20.exr,scene.json\n")
    out = tmp_path / "r.jsonl"
    assert main(["fit-batch", str(tmp_path / "m.csv"), "-o", str(out), "--quiet",
                 "--dtype", "float64"]) == 3
    recs = {r["id"]: r for r in read_jsonl(out)}
    assert recs["b"]["status"] == "error" and "missing.exr" in recs["b"]["error"]
    assert recs["a"]["status"] == recs["c"]["status"] == "ok"
    gold = recs["a"]["result"]["material"]
    # (EXR pixels are float32: the fit is exact to their rounding)
    assert abs(gold["shininess"] - 51.2) < 1e-4 and abs(gold["diffuse"][0] - 0.75164) < 1e-6
    # the rerun skips a and c and the failed b (no --retry-errors): nothing appended
    size = out.stat().st_size
    assert main(["fit-batch", str(tmp_path / "m.csv"), "-o", str(out), "--quiet"]) == 3
    assert out.stat().st_size == size

    # JSON manifest; a torn last line (a crash mid-write) is repaired on resume
    out2 = tmp_path / "r2.jsonl"
    assert main(["fit-batch", str(manifest), "-o", str(out2), "--quiet"]) == 0
    lines = out2.read_bytes().splitlines(keepends=True)
    out2.write_bytes(b"".join(lines[:2]) + lines[2][:40])
    assert main(["fit-batch", str(manifest), "-o", str(out2), "--quiet"]) == 0
    recs2 = read_jsonl(out2)
    assert sorted(r["id"] for r in recs2) == ["item0", "item1", "item2"]
    assert main(["fit-batch", str(manifest), "-o", str(out2), "--quiet", "--overwrite"]) == 0
    assert len(read_jsonl(out2)) == 3


def test_fit_batch_cli_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["fit-batch", str(bad), "-o", str(tmp_path / "r.jsonl")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not valid JSON" in err
    dup = tmp_path / "dup.json"
    dup.write_text(json.dumps([{"image": "a.exr"}, {"image": "a.exr"}]))
    assert main(["fit-batch", str(dup), "-o", str(tmp_path / "r.jsonl")]) == 2
    assert "duplicate item id" in capsys.readouterr().err
    assert not (tmp_path / "r.jsonl").exists()
    noimg = tmp_path / "noimg.json"
    noimg.write_text(json.dumps({"items": [{"scene": "s.json"}]}))
    assert main(["fit-batch", str(noimg), "-o", str(tmp_path / "r.jsonl")]) == 2
    assert "'image' is missing" in capsys.readouterr().err
    corrupt = tmp_path / "corrupt.jsonl"
    corrupt.write_text('garbage\n{"id": "x", "status": "ok"}\n')
    with pytest.raises(phongfit.InputError, match="line 1"):
        ResultsFile(corrupt)
    assert main(["fit-batch", str(noimg), "-o", str(tmp_path / "nodir" / "r.jsonl")]) == 2


def test_fit_batch_nul_byte_in_a_manifest_path_is_that_items_error(tmp_path, capsys):
    """A NUL byte in an item's image (CSV or JSON) or scene path failed the item with
    "ValueError: embedded null byte" (os.stat's message); it is now an item error that
    says so, and the batch goes on to the next items."""
    write_image(tmp_path / "ok.exr", np.full((4, 4, 4), 0.5))
    (tmp_path / "m.csv").write_text('id,image\na,"x\0y.exr"\nb,missing.exr\n')
    (tmp_path / "m.json").write_text(json.dumps([
        {"id": "a", "image": "x\0y.exr"}, {"id": "s", "image": "ok.exr", "scene": "s\0.json"},
        {"id": "b", "image": "missing.exr"}]))
    for name in ("m.csv", "m.json"):
        out = tmp_path / f"{name}.jsonl"
        assert main(["fit-batch", str(tmp_path / name), "-o", str(out), "--quiet"]) == 3
        recs = {r["id"]: r for r in read_jsonl(out)}
        assert set(recs) == ({"a", "b"} if name == "m.csv" else {"a", "s", "b"})
        assert all(r["status"] == "error" for r in recs.values())
        assert recs["a"]["error"].endswith("cannot read image: the image path contains a NUL "
                                           "byte"), recs["a"]
        assert "x\\0y.exr" in recs["a"]["error"] and "\0" not in recs["a"]["error"]
        assert "no such file" in recs["b"]["error"]
        if "s" in recs:
            assert "scene file path contains a NUL byte" in recs["s"]["error"], recs["s"]
    capsys.readouterr()


@pytest.mark.parametrize("sigma", [1e-320, 1e300, "1e-20"])
def test_manifest_noise_sigma_has_the_bounds_of_the_option(tmp_path, capsys, sigma):
    """An item's noise_sigma is --noise-sigma's: 1e-320 failed the item with
    "LinAlgError: Singular matrix" (1/σ overflows) and 1e300 fitted nothing (every
    weight 0 in float32) and recorded the start as a converged result, exit 0."""
    man = tmp_path / "m.json"
    man.write_text(json.dumps([{"image": "a.exr", "noise_sigma": sigma}]))
    out = tmp_path / "r.jsonl"
    assert main(["fit-batch", str(man), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "noise_sigma: must be in [1e-15, 1e+15]" in err[0], err
    assert not out.exists()


def test_api_view_sigma_has_the_bounds_of_noise_sigma():
    sc = scene_from_dict(scene_dict(size=8))
    image = np.asarray(render(sc, dtype="float64"))
    for sigma in (1e-320, 1e300, np.full((8, 8), 1e-30)):
        with pytest.raises(phongfit.InputError, match="sigma must be in"):
            fit(View(image, sc, sigma=sigma), dtype="float64")


def test_read_data_synthetic_manifest():
    items = read_manifest(ROOT / "data_synthetic" / "manifest.json")
    assert len(items) == 178 and len({i.id for i in items}) == 178
    png = [i for i in items if i.image.suffix == ".png"]
    assert png and all(i.encoding == "srgb" and i.noise_sigma == 0.01 for i in png)
    view = items[0].load()  # the manifest's (true) material is not the start
    assert float(view.scene.material.shininess) == 0.0


def test_killed_run_resumes_without_duplicates(tmp_path):
    """SIGKILL as soon as the first chunk is on disk, then a rerun: every item exactly
    once.  Chunks of one item, 40 of them: the kill lands mid-run."""
    specs = [(("gold", "jade", "ruby", "pearl")[k % 4], 16) for k in range(40)]
    manifest = write_manifest(tmp_path, specs)
    out = tmp_path / "r.jsonl"
    cmd = [sys.executable, "-m", "phongfit", "fit-batch", str(manifest), "-o", str(out),
           "--quiet", "--chunk-size", "1", "--dtype", "float64"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stderr=subprocess.PIPE)
    deadline = time.time() + 600
    while time.time() < deadline and proc.poll() is None:
        if out.exists() and out.stat().st_size > 0:
            proc.send_signal(signal.SIGKILL)
            break
        time.sleep(0.002)
    proc.wait(timeout=60)
    first = read_jsonl(out)
    assert proc.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    assert 1 <= len(first) < len(specs)
    assert subprocess.run(cmd, cwd=tmp_path, timeout=900).returncode == 0
    recs = read_jsonl(out)
    ids = [r["id"] for r in recs]
    assert sorted(ids) == sorted(f"item{k}" for k in range(len(specs)))  # none twice
    assert all(r["status"] == "ok" and r["result"]["converged"] for r in recs)
    assert recs[:len(first)] == first  # what was on disk is kept as it was
    for r, (material, _) in zip(sorted(recs, key=lambda r: int(r["id"][4:])), specs, strict=True):
        assert abs(r["result"]["material"]["shininess"]
                   - float(get_material(material).shininess)) < 1e-4


@pytest.mark.slow
def test_data_synthetic_batch_equals_single_fits(tmp_path):
    """Issue 7's acceptance: the whole data_synthetic/ set by fit-batch gives the same
    materials as fitting each image alone, to 1e-6 relative, in float64.  Values below
    0.01 are compared absolutely: a coefficient whose truth is 0 comes out at 0 or at
    ~1e-9 (the float32 rounding of the EXR pixels), as the order of the sums decides."""
    manifest = ROOT / "data_synthetic" / "manifest.json"
    out = tmp_path / "r.jsonl"
    assert main(["fit-batch", str(manifest), "-o", str(out), "--quiet", "--dtype",
                 "float64"]) == 0
    recs = {r["id"]: r for r in read_jsonl(out)}
    worst = 0.0
    for item in read_manifest(manifest):
        single = fit(item.load(), dtype="float64")
        batch = to_vector(material_from_dict(recs[item.id]["result"]["material"])[0])
        worst = max(worst, max_rel(batch, single.x))
    assert worst < 1e-6, worst


def test_csv_manifest_with_a_byte_order_mark(tmp_path):
    """Excel's "CSV UTF-8" starts with a byte-order mark: the first column is still
    'image' (it was read as '\\ufeffimage', and the manifest refused for lacking one)."""
    (tmp_path / "m.csv").write_bytes("\ufeffimage,id\none.exr,a\n".encode("utf-8"))
    items = read_manifest(tmp_path / "m.csv")
    assert [i.id for i in items] == ["a"] and str(items[0].image).endswith("one.exr")
