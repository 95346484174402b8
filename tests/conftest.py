"""Test configuration: put the repository root on ``sys.path`` (the package is not installed),
so ``import phongfit`` and ``import experiments...`` work."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
