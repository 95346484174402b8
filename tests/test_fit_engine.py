"""One fit engine (issue 15 item 2): a ``fit_batch`` item's result is ``fit()``'s on that
item alone — including the policies that used to exist only in ``fit()``: the float64
refinement of a float32 fit that lost parameters, the residual's correlation area in
the standard errors, and the local-minimum check of a generic solver — and preset
conflicts are refused by one check, in the API and in the CLI (``fit`` and ``fit-batch``).

The truths are independent of the code under test: the materials rendered, a ks = 0
material (whose shininess cannot be identified), and a start at n = 10⁶ from which
Levenberg-Marquardt cannot reach the highlight of n = 51.2 (variable projection's global
search finds it)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from phongfit._fit import View, fit, fit_batch
from phongfit._fit.batch import BatchError
from phongfit._fit.settings import FitSettings
from phongfit.cli import main
from phongfit.errors import InputError
from phongfit.io import write_image
from phongfit.material import Material, get_material
from phongfit.metrics import relative_error
from phongfit.render import render
from phongfit.scene import scene_from_dict

LIGHTS = [
    {"type": "directional", "direction": [-1, -1, -1], "diffuse": [0.8] * 3,
     "specular": [0.8] * 3},
    {"type": "point", "position": [-2, 1, 2], "attenuation": [1, 0, 0.1],
     "diffuse": [0.6] * 3, "specular": [0.6] * 3},
]
SIZE = 20
NEUTRAL = Material(ambient=np.array([0.1, 0.1, 0.1, 1.0]), diffuse=np.array([0.5] * 3 + [1.0]),
                   specular=np.array([0.5] * 3 + [1.0]), shininess=np.array(10.0),
                   emission=np.zeros(3))
MATTE = Material(ambient=np.array([0.2, 0.2, 0.2, 1.0]), diffuse=np.array([0.5, 0.4, 0.3, 1.0]),
                 specular=np.array([0.0, 0.0, 0.0, 1.0]), shininess=np.array(20.0),
                 emission=np.zeros(3))


def scene_dict(size: int = SIZE) -> dict:
    return {"image": {"width": size, "height": size},
            "camera": {"eye": [0, 0, 3], "fov_y_deg": 45}, "geometry": {"type": "sphere"},
            "model": "blinn-phong", "global_ambient": [0.2, 0.2, 0.2], "lights": LIGHTS}


def view_of(material: Material | str, noise: float = 0.0, seed: int = 0,
            smooth: bool = False) -> View:
    """A render of ``material`` (plus Gaussian noise of σ ``noise``, σ not given to the
    fit; ``smooth``: averaged over 3 × 3 pixels, correlated), its scene carrying the
    neutral start."""
    from numpy.lib.stride_tricks import sliding_window_view

    scene = scene_from_dict(scene_dict())
    mat = get_material(material) if isinstance(material, str) else material
    target = np.asarray(render(scene, dtype="float64", material=mat))
    if noise:
        rng = np.random.default_rng(seed)
        e = rng.normal(0, noise * (3 if smooth else 1), target.shape)
        if smooth:
            e = sliding_window_view(np.pad(e, ((1, 1), (1, 1), (0, 0))), (3, 3),
                                    axis=(0, 1)).mean(axis=(-1, -2))
        target = target + np.where(target[..., 3:] > 0, e, 0)
    return View(target, scene.replace(material=NEUTRAL), name=f"{material}")


def rel(a, b, floor: float = 1e-3) -> float:
    return float(np.max(relative_error(a, b, floor=floor)))


def assert_same_fit(batch, single, *, x_tol: float, se_tol: float | None) -> None:
    """The batch item's result is the single fit's (to the solvers' tolerance); the
    standard errors too unless ``se_tol`` is None (a noise-free float32 fit's come from
    its rounding residual, which depends on the order of the sums)."""
    assert not isinstance(batch, BatchError), batch
    assert batch.converged == single.converged
    assert batch.convergence_reason == single.convergence_reason or (
        batch.convergence_reason.split(":")[0] == single.convergence_reason.split(":")[0])
    assert np.array_equal(batch.free, single.free) and batch.reasons == single.reasons
    refined = [r.extra.get("refined") for r in (batch, single)]  # (may quote a cost)
    assert refined[0] == refined[1] or refined[0].split(":")[0] == refined[1].split(":")[0]
    assert batch.noise_sigma_source == single.noise_sigma_source
    assert rel(batch.x, single.x) < x_tol
    fitted = np.isfinite(single.stderr)
    assert np.array_equal(np.isfinite(batch.stderr), fitted)
    if se_tol is None:
        return
    a, b = batch.stderr[fitted], single.stderr[fitted]
    assert np.all(np.abs(a - b) <= se_tol * np.abs(b))
    if single.noise_sigma_source != "given":  # (with σ given the area is not used)
        assert batch.extra["correlation_area"] == pytest.approx(
            single.extra["correlation_area"], rel=se_tol)


def test_batch_items_equal_fit_alone_with_refinement_and_correlation_area():
    """float32 varpro: gold with white noise, jade with noise averaged over 3 × 3 pixels
    (area 9; about 3.6 in this small image's residual), σ estimated from the residual and
    the errors inflated by √area; and a noise-free ks = 0 material (σ given) whose float32
    fit loses the shininess at its solution, so it is refined in float64 — in the batch
    as in fit()."""
    matte = view_of(MATTE)
    matte = View(matte.target, matte.scene, sigma=0.01, name="matte")
    views = [view_of("gold", 0.01, 1), matte, view_of("jade", 0.01, 3, smooth=True)]
    batch = fit_batch(views)
    for view, b in zip(views, batch, strict=True):
        single = fit(view)
        assert_same_fit(b, single, x_tol=1e-4, se_tol=1e-3)
        assert single.converged
    assert [b.noise_sigma_source for b in batch] == ["estimated", "given", "estimated"]
    matte = batch[1]
    assert matte.extra["refined"] == "float64 (the float32 fit removed parameters at its solution)"
    assert matte.reasons["shininess"].startswith("shininess has no influence")
    assert "refined" not in batch[0].extra and "refined" not in batch[2].extra
    assert batch[0].extra["correlation_area"] < 1.5 < 2.5 < batch[2].extra["correlation_area"]
    truth = np.asarray(get_material("gold").diffuse[:3], float)
    kd = batch[0].x[4:7]
    se = batch[0].field("diffuse", of="stderr")[:3]
    assert np.all(np.abs(kd - truth) < 5 * se)


def test_local_minimum_is_found_in_a_batch():
    """lm (float64) from n = 10⁶ stays at n ≈ 10⁶ (every highlight hidden: no gradient towards
    51.2).  The local-minimum check (variable projection on the same free set reaches a
    far lower cost) runs in the batch too: not converged, the same reason as fit()."""
    start = Material(ambient=np.array([0.2, 0.2, 0.2, 1.0]),
                     diffuse=np.array([0.5, 0.4, 0.3, 1.0]),
                     specular=np.array([0.5, 0.5, 0.5, 1.0]), shininess=np.array(1e6),
                     emission=np.zeros(3))
    options = {"solver": "lm", "free": ("ka", "kd", "ks", "shininess"), "start": start,
               "dtype": "float64"}
    views = [view_of("gold"), view_of("jade")]
    batch = fit_batch(views, **options)
    for view, b in zip(views, batch, strict=True):
        single = fit(view, **options)
        assert not single.converged and single.convergence_reason.startswith("local minimum")
        assert b.convergence_reason.startswith("local minimum: the cost")
        assert_same_fit(b, single, x_tol=1e-6, se_tol=1e-3)
    # the start's verdicts stand (not "ks = 0 in every channel" from the stuck solve)
    assert all(b.is_free("shininess") for b in batch)


def test_batch_with_a_preset_equals_fit_with_it():
    """fit_batch(preset=...) samples each item's pixels as fit(preset=...) does."""
    views = [view_of("gold"), view_of("ruby")]
    batch = fit_batch(views, preset="fast")
    for view, b in zip(views, batch, strict=True):
        single = fit(view, preset="fast")
        assert b.pixels == single.pixels < 0.2 * fit(view).pixels
        assert_same_fit(b, single, x_tol=1e-4, se_tol=None)
    assert batch[0].value("shininess") == pytest.approx(51.2, rel=1e-4)


@pytest.mark.parametrize("option", [{"dtype": "float32"}, {"solver": "varpro"},
                                    {"tol": 1e-6}, {"max_steps": 10}])
def test_preset_conflicts_are_refused_even_at_the_defaults(option):
    """fit(preset="accurate", dtype="float32") used to run float64 silently."""
    view = view_of("gold")
    name = next(iter(option))
    with pytest.raises(InputError, match=f"preset 'accurate' sets .*; drop {name}$"):
        fit(view, preset="accurate", **option)
    with pytest.raises(InputError, match=f"drop {name}$"):
        fit_batch([view], preset="accurate", **option)
    with pytest.raises(InputError, match="drop"):
        FitSettings.make(preset="fast", **option)
    s = FitSettings.make(preset="accurate")
    assert (s.dtype, s.solver) == ("float64", "varpro")


def test_settings_object_or_options_not_both():
    s = FitSettings.make(dtype="float64", noise_sigma=0.01)
    with pytest.raises(TypeError, match="not both"):
        fit(view_of("gold"), settings=s, dtype="float64")
    with pytest.raises(TypeError, match="FitSettings"):
        fit_batch([view_of("gold")], settings={"dtype": "float64"})
    with pytest.raises(TypeError):
        fit(view_of("gold"), solvr="lm")


def test_cli_fit_batch_preset_conflict_exits_2_and_writes_nothing(tmp_path, capsys):
    d = dict(scene_dict(), material={"name": "gold"})
    image = tmp_path / "gold.exr"
    write_image(image, np.asarray(render(scene_from_dict(d), dtype="float64")),
                metadata={"scene": d})
    manifest = tmp_path / "m.json"
    manifest.write_text(json.dumps({"items": [{"image": image.name}]}))
    out = tmp_path / "r.jsonl"
    assert main(["fit-batch", str(manifest), "-o", str(out), "--preset", "accurate",
                 "--dtype", "float64"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].endswith(
        "fit-batch: --preset sets the solver, dtype, tolerance and step budget; drop --dtype")
    assert not out.exists()
    assert main(["fit", str(image), "-o", str(tmp_path / "f.json"), "--preset", "fast",
                 "--max-steps", "5", "--tol", "1e-3"]) == 2
    assert capsys.readouterr().err.strip().endswith("drop --tol, --max-steps")
    assert not (tmp_path / "f.json").exists()
    assert main(["fit-batch", str(manifest), "-o", str(out), "--preset", "accurate",
                 "--quiet"]) == 0
    rec = json.loads(out.read_text().splitlines()[0])
    assert rec["status"] == "ok" and rec["result"]["material"]["shininess"] == pytest.approx(
        51.2, rel=1e-6)


def _direct_area(residual, pixels, width, height, lag=4) -> float:
    """The correlation area by its definition, one lag at a time: the mean product of the
    standardised residual over the pairs of fitted pixels at each lag, summed (≥ 1)."""
    r = np.asarray(residual, float)
    grid = np.full((r.shape[0], height, width), np.nan)
    grid.reshape(r.shape[0], -1)[:, pixels] = r
    grid -= np.nanmean(grid, axis=(1, 2), keepdims=True)
    var = np.nanmean(grid ** 2, axis=(1, 2))
    g = grid[var > 0] / np.sqrt(var[var > 0])[:, None, None]
    total = 0.0
    for dy in range(-lag, lag + 1):
        for dx in range(-lag, lag + 1):
            a = g[:, max(dy, 0):height + min(dy, 0), max(dx, 0):width + min(dx, 0)]
            b = g[:, max(-dy, 0):height + min(-dy, 0), max(-dx, 0):width + min(-dx, 0)]
            if np.isfinite(a * b).any():
                total += float(np.nanmean(a * b))
    return max(1.0, total)


def test_correlation_area_by_fft_equals_the_sum_over_lags():
    """White noise has area 1; noise averaged over 3 × 3 pixels has
    Σ_δ ρ(δ) = (Σ_{|d|≤2} (3 − |d|)/3)² = 9.  The FFT computation (batched) equals the
    direct sum over lags, with holes (NaN entries, unfitted pixels) and odd sizes."""
    from numpy.lib.stride_tricks import sliding_window_view

    from phongfit._fit.uncertainty import correlation_area, correlation_areas

    rng = np.random.default_rng(5)
    h, w = 96, 131
    pixels = np.flatnonzero(rng.random(h * w) < 0.7)
    white = rng.normal(size=(3, h, w))
    box = sliding_window_view(np.pad(white, ((0, 0), (1, 1), (1, 1))), (3, 3),
                              axis=(1, 2)).mean(axis=(-1, -2))
    residuals = []
    for field in (white, box):
        r = field.reshape(3, -1)[:, pixels].copy()
        r[1, ::5] = np.nan  # entries left out (weight 0)
        residuals.append(r)
    areas = correlation_areas(np.stack(residuals), [pixels, pixels], w, h)
    for r, a in zip(residuals, areas, strict=True):
        assert a == pytest.approx(_direct_area(r, pixels, w, h), rel=1e-12)
        assert correlation_area(r, pixels, w, h) == pytest.approx(a, rel=1e-12)
    assert areas[0] == pytest.approx(1.0, abs=0.15)
    assert areas[1] == pytest.approx(9.0, rel=0.1)
    assert correlation_area(np.zeros((3, pixels.size)), pixels, w, h) == 1.0
