"""Exceptions that the CLI maps to exit codes (DESIGN.md: 2 invalid input, 3 not converged)."""


class PhongfitError(Exception):
    """Base class of phongfit's own errors."""


class InputError(PhongfitError, ValueError):
    """Invalid input: a malformed scene, a bad image, an unknown name, an unwritable path.

    The message is one line that names the problem (and the field's path where
    there is one, e.g. ``lights[1].position: expected 3 numbers, got 2``).
    """
