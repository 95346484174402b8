"""``python -m phongfit`` is the ``phongfit`` command."""

from .cli import run

run()
