"""Helpers for tests that start phongfit processes."""

import contextlib
import signal


@contextlib.contextmanager
def interruptible_children():
    """Start children that a test interrupts with SIGINT inside this block.

    A test run started with SIGINT ignored (a shell's background job, ``nohup``) would pass
    the ignored disposition on, and a Python child keeps it: Ctrl-C then does nothing.  A
    *handled* signal is reset to its default at ``exec``, so while the block runs this
    process handles SIGINT (Python's own KeyboardInterrupt handler) and its children start
    with the default, without a ``preexec_fn`` (unsafe after a fork of a threaded process)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
