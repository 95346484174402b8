"""Terminal progress for long work: a single updating line on stderr, only on a TTY."""

from __future__ import annotations

import sys
import time


class Progress:
    """``with Progress("rendering", total=24) as p: ... p.advance()``.

    Writes nothing when ``quiet`` or when stderr is not a terminal (pipes, CI), so
    machine-readable output on stdout is never mixed with it.
    """

    def __init__(self, label: str, total: int | None = None, quiet: bool = False):
        self.label, self.total, self.done = label, total, 0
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
            eta = (self.total - self.done) / rate if rate > 0 else float("nan")
            text = (f"{self.label}: {self.done}/{self.total} [{elapsed:5.1f}s, "
                    f"eta {eta:4.1f}s] {note}")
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
