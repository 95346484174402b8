"""Terminal progress for long work: a single updating line on stderr, only on a TTY."""

from __future__ import annotations

import sys
import time


class Progress:
    """``with Progress("rendering", total=24) as p: ... p.advance()``: a bar, the count,
    the rate (when ``unit`` names what is counted), the elapsed time and the time left.

    Writes nothing when ``quiet`` or when stderr is not a terminal (pipes, CI), so
    machine-readable output on stdout is never mixed with it.
    """

    def __init__(self, label: str, total: int | None = None, quiet: bool = False,
                 unit: str | None = None):
        self.label, self.total, self.done, self.unit = label, total, 0, unit
        self.enabled = not quiet and sys.stderr.isatty()
        self.start = time.perf_counter()

    def __enter__(self) -> Progress:
        self._draw()
        return self

    def advance(self, n: int = 1, note: str = "") -> None:
        self.done += n
        self._draw(note)

    def _draw(self, note: str = "") -> None:
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.start
        if self.total:
            rate = self.done / elapsed if elapsed > 0 else 0.0
            # no estimate before the first step is done (not "eta nan")
            eta = f"{(self.total - self.done) / rate:4.1f}s" if rate > 0 else "--"
            speed = f"{rate:.1f} {self.unit}/s, " if self.unit else ""
            width = 24
            filled = int(width * min(self.done / self.total, 1.0))
            bar = "#" * filled + "-" * (width - filled)
            text = (f"{self.label}: [{bar}] {self.done}/{self.total} [{speed}{elapsed:5.1f}s, "
                    f"eta {eta}] {note}")
        else:
            text = f"{self.label}: {elapsed:5.1f}s {note}"
        sys.stderr.write("\r\033[K" + text)
        sys.stderr.flush()

    def __exit__(self, *exc) -> None:
        if self.enabled:
            sys.stderr.write("\r\033[K")
            sys.stderr.flush()


def note(message: str, quiet: bool = False) -> None:
    """A one-line status message on stderr (silenced by ``--quiet``)."""
    if not quiet:
        print(message, file=sys.stderr)
