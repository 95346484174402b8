"""Background compilation (:func:`phongfit._fit._aot.compile_ahead`): a fit compiles its
solve while the identification runs, for the free set the designs' structure predicts
(:func:`phongfit._fit.identify.likely_free`); the results are those of compiling in turn."""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scenes import JADE_TWO_LIGHTS

import phongfit
from phongfit._fit import _aot, _stored, engine, identify
from phongfit._fit.objective import View, build_problem
from phongfit._fit.settings import FitSettings, start_vector
from phongfit.scene import scene_from_dict


def _count_lowered(monkeypatch) -> list:
    """The key of every program :mod:`._stored` traces from now on, in order."""
    keys: list = []
    real = _stored.lowered

    def counting(sig, jitted, args, serial=False):
        keys.append(sig[0])
        return real(sig, jitted, args, serial)

    monkeypatch.setattr(_stored, "lowered", counting)
    return keys


def _solves(keys) -> list:
    return [k for k in keys if isinstance(k, tuple) and k[0] == "solve"]


def test_a_program_compiled_ahead_is_waited_for_once(monkeypatch):
    keys = _count_lowered(monkeypatch)
    jitted = jax.jit(lambda x: jnp.sqrt(x) * 3.0)
    x = jnp.arange(5.0)
    _aot.compile_ahead("ahead-test", jitted, x)
    _aot.compile_ahead("ahead-test", jitted, x)  # already started: nothing more
    assert keys == ["ahead-test"]
    np.testing.assert_allclose(np.asarray(_aot.call("ahead-test", jitted, x)),
                               3.0 * np.sqrt(np.arange(5.0)), rtol=1e-6)
    _aot.call("ahead-test", jitted, x)
    assert keys == ["ahead-test"]  # traced once, compiled once


def test_the_background_compile_runs_in_the_callers_precision():
    """JAX's 64-bit mode is thread-local: the worker compiles under the caller's."""
    jitted = jax.jit(lambda x: x * (1.0 + 2.0 ** -40))
    with jax.enable_x64(True):
        x = jnp.ones(3, jnp.float64)
        _aot.compile_ahead("ahead-x64", jitted, x)
        out = _aot.call("ahead-x64", jitted, x)
    assert out.dtype == jnp.float64 and float(out[0]) - 1.0 == 2.0 ** -40


def test_a_failed_background_compile_raises_at_the_call_and_is_retried(monkeypatch):
    real = _stored.lowered

    def failing(sig, jitted, args, serial=False):
        def finish():
            raise RuntimeError("compiler crashed")
        return finish, None  # (no result shapes)

    monkeypatch.setattr(_stored, "lowered", failing)
    jitted = jax.jit(lambda x: x + 1.0)
    x = jnp.zeros(2)
    _aot.compile_ahead("ahead-fail", jitted, x)
    monkeypatch.setattr(_stored, "lowered", real)
    with pytest.raises(RuntimeError, match="compiler crashed"):
        _aot.call("ahead-fail", jitted, x)
    assert float(_aot.call("ahead-fail", jitted, x)[0]) == 1.0  # compiled afresh
    _aot.wait_ahead()  # nothing pending: returns


def _scene(**changes) -> dict:
    d = copy.deepcopy(JADE_TWO_LIGHTS)
    d["image"] = {"width": 24, "height": 24}
    d.update(changes)
    return d


SCENES = {
    # ambient constant over the image (global ambient only): ke is confounded with ka
    "global ambient": _scene(),
    # a light's ambient under attenuation varies over the sphere: ka and ke both fitted
    "attenuated ambient": _scene(global_ambient=[0, 0, 0], lights=[
        {"type": "point", "position": [-2, 1, 2], "attenuation": [1, 0.5, 0.3],
         "ambient": [0.3, 0.3, 0.3]},
        {"type": "directional", "direction": [-1, -1, -1]}]),
    # no ambient light at all: ka has no influence, ke is kept
    "no ambient": _scene(global_ambient=[0, 0, 0]),
    # a directional light only, no specular: ks and n have no influence
    "no specular": _scene(lights=[{"type": "directional", "direction": [-1, -1, -1],
                                   "specular": [0, 0, 0]}]),
}


@pytest.mark.parametrize("name", list(SCENES))
@pytest.mark.parametrize("alpha", [True, False])
def test_the_guess_is_the_identifications_free_set(name, alpha):
    """The structural guess against the identification from the information matrix."""
    scene = scene_from_dict(SCENES[name])
    image = np.asarray(phongfit.render(scene, dtype="float64"))
    if not alpha:
        image = image[..., :3]
    views = [View(image, scene)]
    settings = FitSettings.make()
    problem, infos = build_problem(views, dtype="float32")
    x0 = start_vector(None, views)
    probe = engine.probe_point(x0, settings.candidates)
    info = engine.SingleCalls().information([problem], probe[None])[0]
    ident = engine._identify([info], probe[None], [infos], settings.candidates)[0]
    assert identify.likely_free(settings.candidates, infos) == ident.free_idx


def test_a_fit_traces_its_solve_once(monkeypatch):
    keys = _count_lowered(monkeypatch)
    scene = scene_from_dict(_scene(material={"name": "gold"}))
    result = phongfit.fit(phongfit.render(scene), scene)
    assert result.converged
    assert len(_solves(keys)) == 1


def test_a_wrong_guess_costs_only_its_compilation(monkeypatch):
    """With a guess the identification does not confirm, the fit compiles the solve it
    needs and returns what it returns without the guess."""
    scene = scene_from_dict(_scene(material={"name": "gold"}))
    target = phongfit.render(scene)
    expected = phongfit.fit(target, scene)
    keys = _count_lowered(monkeypatch)
    monkeypatch.setattr(engine, "likely_free", lambda cand, infos: (0, 1, 2))
    result = phongfit.fit(target, scene)
    # the guess's program (the identification's is the one `expected` compiled)
    assert [k[2] for k in _solves(keys)] == [(0, 1, 2)]
    _aot.wait_ahead()
    assert result.converged
    np.testing.assert_array_equal(result.x, expected.x)


def test_a_compile_beside_a_background_one_is_serial(monkeypatch):
    """While a background compilation runs, a program compiled in the caller gets one
    thread of code generation (the other core is busy); otherwise XLA's default."""
    import threading

    release = threading.Event()
    seen = []
    real = _stored.lowered

    def slow(sig, jitted, args, serial=False):
        finish, shapes = real(sig, jitted, args, serial)

        def held():
            release.wait(60)
            return finish()
        return held, shapes

    def recording(sig, jitted, args, serial=False):
        seen.append(serial)
        return real(sig, jitted, args, serial)

    monkeypatch.setattr(_stored, "lowered", slow)
    big = jax.jit(lambda x: jnp.tanh(x) + 1.0)
    x = jnp.ones(7)
    _aot.compile_ahead("ahead-busy", big, x)
    monkeypatch.setattr(_stored, "lowered", recording)
    _aot.call("beside-busy", jax.jit(lambda x: x * 3.0), x)  # while the other is pending
    release.set()
    _aot.call("ahead-busy", big, x)
    _aot.call("after-busy", jax.jit(lambda x: x * 4.0), x)  # nothing pending
    assert seen == [True, False]
    if jax.default_backend() == "cpu":
        assert _stored.compiler_options(True)["xla_cpu_parallel_codegen_split_count"] == 1
        assert "xla_cpu_parallel_codegen_split_count" not in _stored.compiler_options(False)
