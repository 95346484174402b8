"""phongfit's version, from the installed distribution's metadata (no heavy imports)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("phongfit")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0.1.0"
