"""Immutable dataclasses that are JAX pytrees: the materials, lights, shading terms and fit
designs.

A subclass of :class:`Module` is a frozen dataclass whose fields are the pytree's children,
except fields declared with :func:`static_field`, which are part of its structure (hashed
into a trace, never traced): equinox's ``Module`` without equinox, whose import alone takes
a quarter of a second (an eighth of a whole ``phongfit fit`` process on a warm cache;
issue 11).

Semantics kept from equinox: construction runs ``__check_init__`` (validation of what a
user passes), rebuilding from leaves does not (JAX rebuilds a pytree with tracers, ``None``
placeholders or vmap axis specs as leaves), and ``==`` compares structure and leaves
(``True`` only when every leaf is equal).  :func:`dataclasses.replace` gives a changed copy.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np

__all__ = ["Module", "static_field"]


def static_field(**kwargs: Any) -> Any:
    """A dataclass field that is part of the pytree's structure (e.g. a sample count or a
    hard threshold that selects code), not a traced leaf."""
    return dataclasses.field(metadata={"static": True}, **kwargs)


class Module:
    """Base of phongfit's immutable pytrees (see the module docstring)."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        dataclasses.dataclass(frozen=True, eq=False)(cls)
        fields = dataclasses.fields(cls)
        children = tuple(f.name for f in fields if not f.metadata.get("static"))
        static = tuple(f.name for f in fields if f.metadata.get("static"))
        keys = tuple(jax.tree_util.GetAttrKey(name) for name in children)

        def flatten_with_keys(obj):
            return ([(k, getattr(obj, n)) for k, n in zip(keys, children, strict=True)],
                    tuple(getattr(obj, n) for n in static))

        def flatten(obj):
            return [getattr(obj, n) for n in children], tuple(getattr(obj, n) for n in static)

        def unflatten(aux, leaves):
            obj = object.__new__(cls)  # no __init__: leaves may be tracers or placeholders
            for name, value in zip(children, leaves, strict=True):
                object.__setattr__(obj, name, value)
            for name, value in zip(static, aux, strict=True):
                object.__setattr__(obj, name, value)
            return obj

        jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)

    def __post_init__(self) -> None:
        check = getattr(self, "__check_init__", None)
        if check is not None:
            check()

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        a, tree_a = jax.tree.flatten(self)
        b, tree_b = jax.tree.flatten(other)
        return tree_a == tree_b and all(
            x is y or (np.shape(x) == np.shape(y) and bool(np.all(np.asarray(x) == np.asarray(y))))
            for x, y in zip(a, b, strict=True))

    __hash__ = None  # mutable-looking leaves (arrays) are not hashable
