"""The thin client: send a ``phongfit`` command to the resident server and relay its
output and exit code (standard library only, no JAX: this runs in every forwarded
``phongfit fit``, so it must cost milliseconds).  Ctrl-C sends a cancel and waits
briefly for the server's ``interrupted`` answer (exit 130); a second Ctrl-C leaves at once.
"""

from __future__ import annotations

import json
import os
import sys

from . import protocol as W


def _request(argv: list[str]) -> dict:
    return {"op": "run", "argv": argv, "cwd": os.getcwd(), "env": dict(os.environ),
            "isatty": {"stdout": sys.stdout.isatty(), "stderr": sys.stderr.isatty()},
            **W.identity()}


def _names_own_descriptors(argv: list[str]) -> bool:
    """Whether an argument is a path under /dev or /proc (``-o /dev/stdout``,
    ``/dev/fd/3``, ``/proc/self/fd/1``): in the server those would be the server's own
    streams and descriptors, not this process's, so such a command runs here."""
    cwd = os.getcwd()
    for tok in argv:
        for part in (tok, tok.partition("=")[2]):
            if part and os.path.abspath(os.path.join(cwd, part)).startswith(
                    ("/dev/", "/proc/")):
                return True
    return False


def forward(argv: list[str]) -> int | None:
    """Run ``phongfit argv`` on the server; its exit code, or None when no (compatible)
    server is there (the caller then runs the command in-process), or when the command
    must run here: a standard stream closed at the start (``>&-``), or a path naming
    this process's own streams (:func:`_names_own_descriptors`)."""
    if sys.stdout is None or sys.stderr is None or _names_own_descriptors(argv):
        return None
    sock = W.connect()
    if sock is None:
        return None
    with sock:
        try:
            W.send_json(sock, W.REQUEST, _request(argv))
        except OSError:
            return None
        cancelled = False
        while True:
            try:
                frame = W.recv(sock)
            except KeyboardInterrupt:
                if cancelled:  # second Ctrl-C: do not wait for the server
                    print("phongfit: interrupted", file=sys.stderr)
                    return 130
                cancelled = True
                try:
                    W.send(sock, W.CANCEL)
                    sock.settimeout(10.0)
                except OSError:
                    return 130
                continue
            except (OSError, ConnectionError):
                frame = None
            if frame is None:
                if cancelled:
                    return 130
                print("phongfit: error: the server closed the connection", file=sys.stderr)
                return 1
            kind, payload = frame
            if kind == W.STDOUT:
                _write(sys.stdout, payload)
            elif kind == W.STDERR:
                _write(sys.stderr, payload)
            elif kind == W.EXIT:
                reply = json.loads(payload)
                if "refused" in reply:  # another phongfit, or not ours: run in-process
                    return None
                return int(reply["code"])


def _write(stream, data: bytes) -> None:
    try:
        buf = getattr(stream, "buffer", None)
        if buf is not None:
            stream.flush()
            buf.write(data)
            buf.flush()
        else:
            stream.write(data.decode(errors="replace"))
            stream.flush()
    except BrokenPipeError:  # `| head -1`: the reader has gone; drop the rest quietly
        from ..io.files import discard_after_broken_pipe

        discard_after_broken_pipe(stream)


def _control(op: str, timeout: float) -> dict | None:
    """Send the control request ``op`` ("ping", "stop"); the server's reply, or None when
    none answers (or it refuses this user)."""
    sock = W.connect(timeout=timeout)
    if sock is None:
        return None
    with sock:
        sock.settimeout(timeout)
        try:
            W.send_json(sock, W.REQUEST, {"op": op})
            frame = W.recv(sock)
        except OSError:
            return None
    if frame is None or frame[0] != W.EXIT:
        return None
    reply = json.loads(frame[1])
    return None if "refused" in reply else reply


def ping(timeout: float = 2.0) -> dict | None:
    """The server's status (pid, uptime, requests, identity), or None when none answers."""
    return _control("ping", timeout)


def stop(timeout: float = 10.0) -> bool:
    """Ask the server to exit; True when one answered."""
    return _control("stop", timeout) is not None
