"""The demo's output folder: checked before any work, built in a staging folder beside
it and moved into place at the end, so a failure never leaves a half-written page."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from ..errors import InputError
from .settings import ASSETS


def prepare_output(out_dir) -> tuple[Path, Path]:
    """Check the output folder (exit 2 before any work) and create the staging folder."""
    from ..io import new_folder_mode

    out = Path(out_dir)
    parent = out.absolute().parent
    if out.exists() and not out.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder")
    if not parent.is_dir():
        raise InputError(f"{out_dir}: output folder's parent {parent} does not exist")
    if out.exists() and not os.access(out, os.W_OK | os.X_OK):
        raise InputError(f"{out_dir}: cannot write the demo: permission denied")
    try:
        staging = Path(tempfile.mkdtemp(prefix=f".{out.absolute().name}.tmp", dir=parent))
        os.chmod(staging, new_folder_mode())  # mkdtemp's 0700 would outlive the rename
        (staging / ASSETS).mkdir()
    except OSError as e:
        raise InputError(f"{out_dir}: cannot write the demo: {e.strerror or e}") from None
    return out, staging


def publish(staging: Path, out: Path) -> None:
    """Move the built page into place: a new folder is one rename; an existing one gets
    its ``index.html`` and ``assets/`` swapped (new assets renamed in, then the page)."""
    if not out.exists():
        os.rename(staging, out)
        return
    token = staging.name
    new_assets = out / f".{ASSETS}.new{token}"
    old_assets = out / f".{ASSETS}.old{token}"
    os.rename(staging / ASSETS, new_assets)
    had_old = (out / ASSETS).exists()
    if had_old:
        os.rename(out / ASSETS, old_assets)
    try:
        os.rename(new_assets, out / ASSETS)
    except OSError:
        if had_old:
            os.rename(old_assets, out / ASSETS)
        raise
    os.replace(staging / "index.html", out / "index.html")
    if had_old:
        shutil.rmtree(old_assets, ignore_errors=True)
    shutil.rmtree(staging, ignore_errors=True)


__all__ = ["prepare_output", "publish"]
