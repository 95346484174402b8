"""64-bit JAX types inside phongfit's own calls only, never process-wide.

phongfit casts every array explicitly (float32 by default, float64 on request), and
float64 needs JAX's ``jax_enable_x64``.  Switching that flag globally would turn a
user's own float32 code into float64 (``jnp.arange`` → int64, Python floats → float64),
so the public entry points run inside :func:`jax.enable_x64`, a thread-local context
that is undone on return.  JAX keys its traces on the flag, so the compiled programs
are the same on every call.  (JAX is imported on the first call, not here: modules that
decorate with :func:`scoped` stay cheap to import.)
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TypeVar

F = TypeVar("F", bound=Callable)


def x64():
    """A context in which JAX's 64-bit types are enabled (thread-local, undone on exit)."""
    import jax

    return jax.enable_x64(True)


def scoped(fn: F) -> F:
    """``fn`` run inside :func:`x64`."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with x64():
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
