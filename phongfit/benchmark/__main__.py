"""``python -m phongfit.benchmark``: the benchmark suite (the options of ``phongfit bench``)."""

from .cli import main

raise SystemExit(main())
