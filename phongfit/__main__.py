"""``python -m phongfit`` is the ``phongfit`` command."""

import sys

from .cli import main

sys.exit(main())
