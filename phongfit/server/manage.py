"""``phongfit server start|stop|status`` (standard library only)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time

from ..errors import InputError
from . import client
from . import protocol as W

START_TIMEOUT_S = 300.0


def _describe(info: dict) -> str:
    return (f"pid {info['pid']}, socket {info['socket']}, {info['requests']} requests served, "
            f"up {info['uptime_s']:.0f} s, idle timeout {info['idle_timeout_s']:.0f} s")


def start(idle_timeout: float = W.DEFAULT_IDLE_S, quiet: bool = False) -> int:
    """Start the server in the background; return once it accepts requests."""
    if not (math.isfinite(idle_timeout) and 0 < idle_timeout <= 1e9):  # nan: exit 1 before
        raise InputError(f"server start: --idle-timeout must be a positive number of seconds "
                         f"(at most 1e9), got {idle_timeout}")
    info = client.ping()
    if info is not None:
        if not quiet:
            print(f"phongfit server: already running ({_describe(info)})", file=sys.stderr)
        return 0
    path = W.socket_path()
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    if path.exists() or path.is_symlink():
        path.unlink()  # stale: nothing answers on it
        if not quiet:
            print(f"phongfit server: removed a stale socket {path}", file=sys.stderr)
    log = path.parent / "server.log"
    with open(log, "ab") as fh:
        proc = subprocess.Popen(
            [sys.executable, "-m", "phongfit.server.daemon", "--socket", str(path),
             "--idle-timeout", str(idle_timeout)],
            stdin=subprocess.DEVNULL, stdout=fh, stderr=fh, start_new_session=True,
            cwd="/", env={**os.environ, "PYTHONPATH": _pythonpath()})
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        info = client.ping(timeout=1.0)
        if info is not None:
            if not quiet:
                print(f"phongfit server: started ({_describe(info)})", file=sys.stderr)
            return 0
        if proc.poll() is not None:
            tail = log.read_text(errors="replace").strip().splitlines()[-1:] or ["no output"]
            print(f"phongfit server: failed to start (exit {proc.returncode}): {tail[0]} "
                  f"(log: {log})", file=sys.stderr)
            return 1
        time.sleep(0.05)
    proc.terminate()
    print(f"phongfit server: did not answer within {START_TIMEOUT_S:.0f} s (log: {log})",
          file=sys.stderr)
    return 1


def _pythonpath() -> str:
    """The folder holding this phongfit first on the server's path, so that it runs the
    same source as the client (a source checkout that is not installed included)."""
    here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    rest = os.environ.get("PYTHONPATH")
    return here if not rest else f"{here}{os.pathsep}{rest}"


def stop(quiet: bool = False) -> int:
    info = client.ping()
    if info is None or not client.stop():
        if not quiet:
            print("phongfit server: not running", file=sys.stderr)
        return 0
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and W.socket_path().exists():
        time.sleep(0.05)
    if not quiet:
        print(f"phongfit server: stopped (pid {info['pid']})", file=sys.stderr)
    return 0


def status(quiet: bool = False) -> int:
    """Exit 0 and a description when a server runs, else 3 ("not running")."""
    info = client.ping()
    if info is None:
        if W.socket_path().exists():
            print(f"phongfit server: not running (stale socket {W.socket_path()})",
                  file=sys.stderr)
        else:
            print("phongfit server: not running", file=sys.stderr)
        return 3
    print(f"phongfit server: running ({_describe(info)})")
    return 0
