"""Pixel sampling (phongfit._fit.sampling), presets (phongfit._fit.presets) and the core of
experiments/speed_accuracy.py.

Every fit here uses W1's scene at SIZE² so that the three presets' compiled programs are
shared with the experiment's smoke test (few compilations: the file runs in ~30 s)."""

import dataclasses
import math

import numpy as np
import pytest

from experiments import speed_accuracy as sa
from phongfit._fit import View, fit, to_vector
from phongfit._fit.presets import PRESETS, Preset, apply_preset, get_preset
from phongfit._fit.sampling import max_specular_base, sample_mask
from phongfit.benchmark.workloads import w1_scene, w1_start
from phongfit.errors import InputError
from phongfit.render import compute_gbuffer, render

SIZE = 48
FREE = ("ka", "kd", "ks", "shininess")


@pytest.fixture(scope="module")
def w1():
    scene = w1_scene(SIZE)
    return scene, np.asarray(render(scene, "float64"))


def _count(fraction: float, n: int) -> int:
    return max(1, int(round(fraction * n)))


@pytest.mark.parametrize("strategy", ["uniform", "highlight"])
@pytest.mark.parametrize("fraction", [0.01, 0.05, 0.3, 1.0])
def test_fraction_and_subset_of_coverage(w1, strategy, fraction):
    scene, _ = w1
    covered = compute_gbuffer(scene).mask
    m = sample_mask(scene, fraction, strategy, seed=3)
    assert m.shape == covered.shape and m.dtype == bool
    assert int(m.sum()) == _count(fraction, int(covered.sum()))
    assert not np.any(m & ~covered)
    assert np.array_equal(m, sample_mask(scene, fraction, strategy, seed=3))  # reproducible


def test_uniform_is_spread_and_seeded(w1):
    scene, _ = w1
    covered = compute_gbuffer(scene).mask
    a, b = sample_mask(scene, 0.2, seed=0), sample_mask(scene, 0.2, seed=1)
    assert not np.array_equal(a, b)
    # stratified in raster order: each half of the covered pixels gets half of the sample
    flat = np.flatnonzero(covered.reshape(-1))
    first = np.isin(np.flatnonzero(a.reshape(-1)), flat[: flat.size // 2]).sum()
    assert abs(first - a.sum() / 2) <= 1


def test_within_mask_composes(w1):
    scene, _ = w1
    covered = compute_gbuffer(scene).mask
    left = np.zeros_like(covered)
    left[:, : SIZE // 2] = True
    for strategy in ("uniform", "highlight"):
        m = sample_mask(scene, 0.25, strategy, within=left)
        assert not np.any(m & ~(left & covered))
        assert int(m.sum()) == _count(0.25, int((left & covered).sum()))


def test_max_specular_base_is_blinn_base(w1):
    """Cross-check against N·H of the directional light written out here (the point light's
    base can only be larger, so the directional light's is a lower bound everywhere, equal
    where it dominates)."""
    scene, _ = w1
    gb = compute_gbuffer(scene)
    base = max_specular_base(scene).reshape(-1)
    light = -np.asarray(scene.lights[0].direction, float)
    light /= np.linalg.norm(light)
    h = light + gb.view
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    ndh = np.where(gb.normal @ light > 0, np.sum(gb.normal * h, axis=1), -1.0)
    got = base[gb.pixel_index]
    assert np.all(got >= ndh - 1e-6)  # the bases are computed in float32
    assert np.isclose(got.max(), 1.0, atol=1e-3)  # the highlight centre is resolved
    assert np.all(base[~gb.mask.reshape(-1)] == -1.0)  # not covered


@pytest.mark.parametrize("fraction", [0.02, 0.1])
def test_highlight_keeps_the_pixels_of_maximal_base(w1, fraction):
    scene, _ = w1
    covered = compute_gbuffer(scene).mask
    base = np.where(covered, max_specular_base(scene), -np.inf)
    k = _count(fraction, int(covered.sum()))
    m = sample_mask(scene, fraction, "highlight")
    cores = int(np.sum(base >= 0.99))
    assert cores > 0
    top = np.argsort(-base.reshape(-1), kind="stable")[: min(k // 2, cores)]
    assert base.reshape(-1)[top].min() >= 0.99  # these are highlight cores
    assert m.reshape(-1)[top].all()
    assert m.reshape(-1)[np.argmax(base)]
    # uniform sampling at this fraction catches only a few of them
    u = sample_mask(scene, fraction, "uniform")
    assert u.reshape(-1)[top].sum() < m.reshape(-1)[top].sum()


@pytest.mark.parametrize("bad", [0, 0.0, -0.1, 1.0001, 2, math.nan, math.inf, "half", None])
def test_bad_fraction(w1, bad):
    with pytest.raises(InputError, match="fraction"):
        sample_mask(w1[0], bad)


def test_bad_strategy_and_within(w1):
    with pytest.raises(InputError, match="strategy"):
        sample_mask(w1[0], 0.5, "random")
    with pytest.raises(InputError, match="within"):
        sample_mask(w1[0], 0.5, within=np.ones((3, 3), bool))
    with pytest.raises(InputError, match="no usable pixel"):
        sample_mask(w1[0], 0.5, within=np.zeros((SIZE, SIZE), bool))


def test_unknown_preset(w1):
    with pytest.raises(InputError, match="unknown preset"):
        get_preset("fastest")
    with pytest.raises(InputError, match="unknown preset"):
        apply_preset(View(w1[1], w1[0]), "turbo")
    assert get_preset("  Fast ") is PRESETS["fast"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        PRESETS["fast"].tol = 1.0  # type: ignore[misc]
    with pytest.raises(InputError):
        dataclasses.replace(PRESETS["fast"], pixel_fraction=0.0)


def test_presets_are_ordered_and_documented():
    assert list(PRESETS) == ["fast", "balanced", "accurate"]
    for name, p in PRESETS.items():
        assert isinstance(p, Preset) and p.name == name
        assert "ms" in p.description and "sphere" in p.description and "teapot" in p.description
    assert PRESETS["accurate"].promised_error <= PRESETS["balanced"].promised_error
    assert PRESETS["balanced"].promised_error <= PRESETS["fast"].promised_error


@pytest.mark.parametrize("name", list(PRESETS))
def test_preset_recovers_gold_within_its_promise(w1, name):
    scene, target = w1
    preset = PRESETS[name]
    views, kwargs = apply_preset(View(target, scene), name)
    assert set(kwargs) == {"solver", "dtype", "tol", "max_steps"}
    covered = compute_gbuffer(scene).mask
    if preset.pixel_fraction < 1:
        assert int(views[0].mask.sum()) == _count(preset.pixel_fraction, int(covered.sum()))
    else:
        assert views[0].mask is None
    result = fit(views, start=w1_start(), free=FREE, **kwargs)
    assert set(sa.REQUIRED) <= set(result.correlation["names"])
    err = sa.max_relative_error(result.x, to_vector(scene.material),
                                result.correlation["names"])
    assert err <= preset.promised_error, (name, err)


def test_apply_preset_intersects_existing_masks(w1):
    scene, target = w1
    top = np.zeros((SIZE, SIZE), bool)
    top[: SIZE // 2] = True
    views, _ = apply_preset([View(target, scene, mask=top), (target, scene)], "fast")
    assert len(views) == 2
    assert not np.any(views[0].mask & ~top)
    assert views[1].mask is not None and np.any(views[1].mask & ~top)
    again, _ = apply_preset([View(target, scene, mask=top), (target, scene)], "fast")
    assert np.array_equal(again[0].mask, views[0].mask)  # seeded


def test_pareto_front():
    pts = [(1.0, 1.0), (2.0, 0.5), (2.0, 0.7), (3.0, 0.6), (0.5, 2.0), (4.0, 0.1)]
    assert sa.pareto_front(pts) == [4, 0, 1, 5]


def test_experiment_core_smoke(w1):
    """measure() on the base setting at SIZE² (programs shared with the preset tests)."""
    cfg = dataclasses.replace(sa.quick_config(), repeats=1, seeds=2, base_size=SIZE)
    meas = sa.Measurer(cfg, fresh_compile=False)
    settings = [s for s, _ in sa.settings_of(cfg) if s.problem == "sphere"]
    assert settings[0] == sa.Setting("sphere", size=SIZE)
    row = meas.measure(sa.Setting("sphere", size=SIZE))  # = the balanced preset's programs
    assert set(row) <= set(sa.COLUMNS)
    assert row["pixels"] == int(compute_gbuffer(w1[0]).mask.sum())
    assert row["error"] < 1e-5 and row["complete"]
    assert row["time_s"] > 0 and row["compile_s"] >= 0
    assert 0.2 < row["rmse_crb"] < 5
    assert math.isclose(row["rmse_crb"], row["rmse_crb_base"], rel_tol=1e-3)  # same pixels
    rec = sa.recommend([{**row, "status": "ok", "knobs": "base"}], base_size=SIZE)
    assert rec["fast"] is not None and rec["accurate"] is None
