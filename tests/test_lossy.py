"""Lossy targets (phongfit._fit.lossy): the JPEG codec read from the file, and its bias."""

from __future__ import annotations

import numpy as np
import pytest

from phongfit._fit import View
from phongfit.io import read_image, srgb_encode, write_image
from phongfit.io.codecs import _IJG_LUMA, JpegCodec, codec_of, ijg_quality


def test_ijg_quality_inverts_the_libjpeg_scaling_by_hand():
    base = np.array(_IJG_LUMA)
    assert ijg_quality(base) == 50  # scale 100: the Annex K table itself
    q75 = (base * 50 + 50) // 100  # 200 - 2·75 = 50
    assert ijg_quality(q75) == 75
    assert ijg_quality(np.ones(64, int)) == 100  # scale 0 → every entry clipped to 1
    custom = base.copy()
    custom[0] += 1
    assert ijg_quality(custom) is None


def test_codec_of_a_file_written_at_quality_95(tmp_path):
    path = tmp_path / "t.jpg"
    write_image(path, np.random.default_rng(0).random((16, 16, 4)))
    codec = codec_of(path, "jpeg")
    assert isinstance(codec, JpegCodec)
    assert codec.quality == 95  # io.write_image writes JPEG at quality 95
    assert codec.subsampling == 2 and "4:2:0" in codec.describe()
    assert codec_of(path, "png") is None


def test_round_trip_reproduces_the_files_encoder(tmp_path):
    """Pillow with the file's tables and subsampling gives the same codes that OpenImageIO's
    writer produced for the same input (an independent encoder)."""
    rng = np.random.default_rng(1)
    rgba = np.clip(np.linspace(0, 1, 24 * 24 * 4).reshape(24, 24, 4)
                   + rng.normal(0, 0.05, (24, 24, 4)), 0, 1)
    path = tmp_path / "t.jpg"
    write_image(path, rgba)
    codes = np.rint(srgb_encode(rgba[..., :3]) * 255).astype(np.uint8)
    from_file = np.rint(read_image(path, encoding="linear").pixels[..., :3] * 255)
    assert np.array_equal(codec_of(path, "jpeg").round_trip(codes), from_file)
    assert not np.array_equal(codes, from_file)  # the codec changed something


def test_view_from_image_carries_the_codec(tmp_path):
    import phongfit as pf

    scene = pf.scene_from_dict({"image": {"width": 8, "height": 8},
                                "camera": {"eye": [0, 0, 3]},
                                "geometry": {"type": "sphere", "radius": 1},
                                "lights": [{"type": "directional", "direction": [0, 0, -1]}]})
    write_image(tmp_path / "a.jpg", np.full((8, 8, 4), 0.5))
    write_image(tmp_path / "a.png", np.full((8, 8, 4), 0.5))
    assert isinstance(View.from_image(read_image(tmp_path / "a.jpg"), scene).lossy, JpegCodec)
    assert View.from_image(read_image(tmp_path / "a.png"), scene).lossy is None


@pytest.mark.slow
def test_cli_fit_of_a_jpeg_removes_most_of_the_codec_bias(tmp_path):
    """``phongfit fit SPHERE.jpg``: the corrected diffuse is closer to the truth (the table's
    jade) than the fit of the decoded pixels, and fit.json records what was done."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from experiments.error_bar_coverage import SCENE
    from phongfit.cli import main
    from phongfit.render import render
    from phongfit.scene import scene_from_dict

    scene = scene_from_dict(SCENE)
    (tmp_path / "s.json").write_text(json.dumps(SCENE))
    write_image(tmp_path / "t.jpg", np.asarray(render(scene, dtype="float64"), float))
    out = tmp_path / "fit.json"
    assert main(["fit", str(tmp_path / "t.jpg"), "--scene", str(tmp_path / "s.json"),
                 "-o", str(out), "--quiet"]) == 0
    result = json.loads(out.read_text())
    rec = result["lossy"]
    assert "quality 95" in rec["method"] and rec["replicates"] >= 24
    truth = np.asarray(scene.material.diffuse[:3])
    before = np.abs(np.asarray(rec["uncorrected"]["diffuse"][:3]) - truth)
    after = np.abs(np.asarray(result["material"]["diffuse"][:3]) - truth)
    assert after.max() < 0.5 * before.max()


def test_cli_says_what_it_did_about_a_lossy_target(capsys):
    """One stderr line: the correction (replicates, the shininess it moved), or a warning
    when the bias could not be removed; nothing for a lossless target."""
    from phongfit.cli import _lossy_note

    d = {"material": {"shininess": 12.9},
         "lossy": {"codec": "JPEG quality 95, 4:2:0", "replicates": 58,
                   "uncorrected": {"shininess": 13.2}}}
    _lossy_note(d, quiet=False)
    line = capsys.readouterr().err.strip()
    assert "JPEG quality 95" in line and "58 re-encoded replicates" in line
    assert "13.2 -> 12.9" in line and "\n" not in line
    _lossy_note({**d, "lossy": {"codec": "JPEG", "not_corrected": "the fit did not converge"}},
                quiet=False)
    line = capsys.readouterr().err.strip()
    assert line.startswith("phongfit: warning") or "warning" in line
    assert "not removed" in line and "did not converge" in line
    _lossy_note({"material": {"shininess": 1.0}}, quiet=False)
    _lossy_note(d, quiet=True)
    assert capsys.readouterr().err == ""


def test_slopes_of_the_bias_map_are_resolved_when_nearby_fits_are_unpaired():
    r"""The secant slope of the mean-fit map m(u) = u* + s(u - u*) + b* (s = 0.6, the
    bias b* one replicate spread σ) from 8 replicates per point whose noise is fresh at
    every point (the codec's rounding: a nearby material re-rounds its DCT coefficients,
    so paired fits differ about as much as unpaired ones).  A secant from û to the
    one-step correction u1 spans only (1 - s)·b*·s ≈ 0.24 σ: its slope's standard error
    √2 σ / (√8 · 0.24 σ) ≈ 2 leaves it unresolved (the fallback 1, an error bar 1/0.6
    too short).  The probe point at ≥ 4 spreads gives ≈ √2 / (√8 · 4) = 0.125."""
    from phongfit._fit import params as P
    from phongfit._fit.lossy import _probe, _slopes

    idx = [P.index_of("kd.r"), P.SHININESS]
    free = np.zeros(P.NUM_PARAMS, bool)
    free[idx] = True
    truth = np.zeros(P.NUM_PARAMS)
    truth[idx] = [0.5, np.log(12.8)]
    s, sigma, k = 0.6, 0.01, 8

    def fits(u, rng):  # k replicate fits at u: m(u) + fresh noise
        return (truth + s * (u - truth) + sigma)[None, :] + rng.normal(0, sigma, (k, u.size))

    old, new = [], []
    for trial in range(20):
        rng = np.random.default_rng([7, trial])
        u_hat = np.where(free, truth + sigma + rng.normal(0, sigma, truth.size), 0.0)
        first = fits(u_hat, rng)
        u1 = np.where(free, u_hat - (first.mean(axis=0) - u_hat), 0.0)
        at_hat = fits(u_hat, rng)
        old.append(_slopes(u_hat, u1, at_hat, fits(u1, rng), np.ones(P.NUM_PARAMS))[idx])
        probe = _probe(u_hat, u1, first.std(axis=0, ddof=1), free)
        assert np.all(np.abs(probe - u_hat)[idx] >= 4.0 * first.std(axis=0, ddof=1)[idx]
                      - 1e-15)
        new.append(_slopes(u_hat, probe, at_hat, fits(probe, rng), np.ones(P.NUM_PARAMS))[idx])
    old, new = np.array(old), np.array(new)
    assert np.mean(old == 1.0) >= 0.75  # the short secant: unresolved, the fallback
    assert np.median(np.abs(new - s)) < 0.12
    assert np.mean(np.abs(new - s) < 0.3) >= 0.8 and not np.any(new == 1.0)


def test_replicate_seed_depends_on_the_target():
    """Two noise realisations get independent replicates (else every fit of an experiment
    shares the error of the same K replicate means); the same file, the same result."""
    from phongfit._fit.lossy import _seed_of

    class V:  # the one attribute _seed_of reads
        def __init__(self, target):
            self.target = target

    t = np.random.default_rng(0).random((4, 4, 4))
    t2 = t.copy()
    t2[0, 0, 0] += 1.0 / 255.0
    assert _seed_of([V(t)], 0) == _seed_of([V(t.copy())], 0)
    assert _seed_of([V(t)], 0) != _seed_of([V(t2)], 0)
    assert _seed_of([V(t)], 0) != _seed_of([V(t)], 1)
