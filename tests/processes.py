"""Helpers for tests that start phongfit processes."""

import signal


def default_sigint() -> None:
    """``preexec_fn`` for a child that a test interrupts with SIGINT: the default
    disposition, so that Python installs its KeyboardInterrupt handler even when the test
    run itself was started with SIGINT ignored (a shell's background job, ``nohup``),
    which a child would otherwise inherit and keep (Ctrl-C then does nothing)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
