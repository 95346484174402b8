"""phongfit's immutable pytrees (phongfit._pytree): the leaves and the static structure,
validation at construction but not when JAX rebuilds a tree, equality, immutability."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from phongfit.errors import InputError
from phongfit.material import Material
from phongfit.scene import SpotLight, TubeLight


def _spot(cutoff=30.0):
    return SpotLight(position=np.zeros(3), direction=np.array([0.0, 0.0, -1.0]),
                     exponent=np.array(2.0), attenuation=np.array([1.0, 0.0, 0.0]),
                     ambient=np.zeros(3), diffuse=np.ones(3), specular=np.ones(3),
                     cutoff_deg=cutoff)


def test_static_fields_are_structure_not_leaves():
    leaves, tree = jax.tree.flatten(_spot(30.0))
    assert len(leaves) == 7  # every field but cutoff_deg
    assert tree != jax.tree.flatten(_spot(45.0))[1]  # another cutoff is another structure
    assert tree == jax.tree.flatten(_spot(30.0))[1]
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(
        _spot())[0]]
    assert paths[0] == ".position" and ".cutoff_deg" not in paths


def test_a_static_field_selects_code_under_jit():
    traces = []

    @jax.jit
    def samples(light):
        traces.append(light.samples)
        return light.start * light.samples

    def tube(k):
        return TubeLight(start=jnp.ones(3), end=jnp.zeros(3), attenuation=jnp.ones(3),
                         ambient=jnp.zeros(3), diffuse=jnp.ones(3), specular=jnp.ones(3),
                         samples=k)

    np.testing.assert_allclose(samples(tube(4)), 4.0)
    np.testing.assert_allclose(samples(tube(8)), 8.0)
    samples(tube(8))
    assert traces == [4, 8]  # a retrace per sample count, none for the same one


def test_construction_validates_rebuilding_does_not():
    with pytest.raises(InputError, match="Material.diffuse: expected 4 values"):
        Material(diffuse=np.ones(7))
    # JAX rebuilds trees with placeholders (vmap axis specs, None) without validating
    axes = jax.tree.map(lambda _: 0, Material())
    assert axes.diffuse == 0
    batch = jax.tree.map(lambda x: jnp.stack([jnp.asarray(x)] * 2), Material())
    out = jax.vmap(lambda m: m.diffuse[:3].sum() + m.shininess)(batch)
    np.testing.assert_allclose(out, [2.4, 2.4], rtol=1e-6)


def test_replace_equality_and_immutability():
    m = Material()
    gold = dataclasses.replace(m, shininess=np.array(51.2))
    assert float(gold.shininess) == 51.2 and float(m.shininess) == 0.0
    assert gold == dataclasses.replace(Material(), shininess=np.array(51.2))
    assert gold != m
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.shininess = np.array(1.0)
    with pytest.raises(InputError):  # replace() constructs, so it validates
        dataclasses.replace(m, specular=np.ones(2))
