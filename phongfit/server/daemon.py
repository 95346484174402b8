"""The resident server: one long-lived process with JAX imported and phongfit's programs
compiled, running forwarded ``phongfit`` commands one at a time (the pattern of mypy's
``dmypy`` and Gradle's daemon).

Each request runs :func:`phongfit.cli.main` in this process's main thread exactly as the
client's own process would: in the client's working directory and environment, with
``sys.stdout``/``sys.stderr`` streamed back to the client (reporting the client's
``isatty``), and the exit code returned.  Requests are serialised (the working directory
and ``os.environ`` are process-wide), and both are restored after each one.  The
client's Ctrl-C (a cancel frame, or the connection closing) interrupts the request with
``KeyboardInterrupt`` — the same path as Ctrl-C in-process (exit 130).  An exception in a
request is that request's exit code 1 (``cli.main``'s own handling) and never ends the
server; the caches that live on between requests (compiled programs, G-buffers) are
keyed by everything they depend on.

Access: a Unix-domain socket (no TCP) in a 0700 folder, the socket itself 0600, and the
peer's user id from ``SO_PEERCRED`` must be the server's own (where the platform has
no ``SO_PEERCRED``, the file modes alone keep other users out).  The server exits after
``idle_s`` seconds without a request (default 30 minutes), on ``phongfit server stop``
or SIGTERM, and removes its socket.
"""

from __future__ import annotations

import _thread
import argparse
import io
import json
import os
import signal
import socket
import struct
import sys
import threading
import time
from pathlib import Path

from . import protocol as W


class _Stream(io.TextIOBase):
    """A text stream that sends what is written to the client as frames of ``kind``."""

    encoding = "utf-8"
    errors = "replace"

    def __init__(self, conn: socket.socket, kind: bytes, tty: bool):
        self._conn, self._kind, self._tty = conn, kind, tty
        self.buffer = _Binary(self)

    def write(self, s: str) -> int:
        if s:
            self.send(s.encode("utf-8", "replace"))
        return len(s)

    def send(self, data: bytes) -> None:
        try:
            W.send(self._conn, self._kind, data)
        except OSError:  # the client went away; the request is being cancelled
            pass

    def isatty(self) -> bool:
        return self._tty

    def writable(self) -> bool:
        return True


class _Binary(io.RawIOBase):
    def __init__(self, text: _Stream):
        self._text = text

    def write(self, b) -> int:
        data = bytes(b)
        if data:
            self._text.send(data)
        return len(data)

    def writable(self) -> bool:
        return True


def peer_uid(conn: socket.socket) -> int | None:
    """The connecting process's user id (Linux ``SO_PEERCRED``), or None where unknown."""
    opt = getattr(socket, "SO_PEERCRED", None)
    if opt is None:
        return None
    creds = conn.getsockopt(socket.SOL_SOCKET, opt, struct.calcsize("3i"))
    return struct.unpack("3i", creds)[1]


class Server:
    """``Server(path).serve()``: accept and run requests until idle, stopped or killed."""

    def __init__(self, path: Path, idle_s: float = W.DEFAULT_IDLE_S,
                 owner_uid: int | None = None):
        self.path = Path(path)
        self.idle_s = float(idle_s)
        self.owner_uid = os.getuid() if owner_uid is None else owner_uid
        self.identity = W.identity()
        self.started = time.time()
        self.requests = 0
        self.running = False
        self._stop = False
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None

    # ------------------------------------------------------------------ socket
    def bind(self) -> None:
        folder = self.path.parent
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        os.chmod(folder, 0o700)
        if self.path.exists() or self.path.is_symlink():
            probe = W.connect(self.path, timeout=1.0)
            if probe is not None:
                probe.close()
                raise RuntimeError(f"a server is already running at {self.path}")
            self.path.unlink()  # stale: its server died without removing it
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)  # the socket is created 0600
        try:
            sock.bind(str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, 0o600)
        sock.listen(16)
        self._sock = sock

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
            try:
                self.path.unlink()
            except OSError:
                pass

    # ------------------------------------------------------------------ loop
    def serve(self) -> None:
        if self._sock is None:
            self.bind()
        last = time.monotonic()
        try:
            while not self._stop:
                left = self.idle_s - (time.monotonic() - last)
                if left <= 0:
                    break
                self._sock.settimeout(min(left, 5.0))
                try:
                    conn, _ = self._sock.accept()
                except TimeoutError:
                    continue
                except KeyboardInterrupt:  # a late cancel of a finished request
                    continue
                try:
                    with conn:
                        self.handle(conn)
                except KeyboardInterrupt:  # a cancel that arrived as its request ended
                    pass
                except OSError:  # the client vanished mid-reply
                    pass
                except Exception:  # noqa: BLE001 — a bad request never ends the server
                    import traceback

                    traceback.print_exc()
                last = time.monotonic()
        finally:
            self.close()

    def handle(self, conn: socket.socket) -> None:
        uid = peer_uid(conn)
        if uid is not None and uid != self.owner_uid:
            W.send_json(conn, W.EXIT, {"refused": f"user {uid} is not the server's owner"})
            return
        conn.settimeout(30.0)
        frame = W.recv(conn)
        conn.settimeout(None)
        if frame is None or frame[0] != W.REQUEST:
            return
        req = json.loads(frame[1])
        op = req.get("op")
        if op == "ping":
            W.send_json(conn, W.EXIT, {"pid": os.getpid(), "uptime_s": time.time() - self.started,
                                       "requests": self.requests, "socket": str(self.path),
                                       "idle_timeout_s": self.idle_s, **self.identity})
        elif op == "stop":
            self._stop = True
            W.send_json(conn, W.EXIT, {"stopped": os.getpid()})
        elif op == "run":
            mismatch = [k for k in self.identity if req.get(k) != self.identity[k]]
            if mismatch:
                why = f"different phongfit ({', '.join(mismatch)})"
                W.send_json(conn, W.EXIT, {"refused": why})
                return
            code = self.run(conn, req)
            self.requests += 1
            W.send_json(conn, W.EXIT, {"code": code})

    # ------------------------------------------------------------------ one request
    def run(self, conn: socket.socket, req: dict) -> int:
        """Run ``phongfit req['argv']`` as the client would have, streaming its output."""
        from .. import cli

        tty = req.get("isatty", {})
        out = _Stream(conn, W.STDOUT, bool(tty.get("stdout")))
        err = _Stream(conn, W.STDERR, bool(tty.get("stderr")))
        saved_env, saved_cwd = dict(os.environ), os.getcwd()
        saved_streams = sys.stdout, sys.stderr, sys.stdin
        done = threading.Event()
        watcher = threading.Thread(target=self._watch, args=(conn, done), daemon=True)
        code = 1
        try:
            os.environ.clear()
            os.environ.update(req.get("env", {}))
            os.chdir(req["cwd"])
            sys.stdout, sys.stderr = out, err
            sys.stdin = open(os.devnull)
            with self._lock:
                self.running = True
            watcher.start()
            try:
                code = cli.main(list(req["argv"]), serve=False)
            except SystemExit as e:  # argparse's --help / --version
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
                if not isinstance(e.code, int | None):
                    print(e.code, file=sys.stderr)
            except KeyboardInterrupt:
                print("phongfit: interrupted", file=sys.stderr)
                code = 130
            except BaseException as e:  # noqa: BLE001 — one request never ends the server
                print(f"phongfit: unexpected failure: {type(e).__name__}: {e}", file=sys.stderr)
                code = 1
        except OSError as e:  # the client's working directory is gone
            print(f"phongfit: error: {e}", file=err)
            code = 2
        finally:
            with self._lock:
                self.running = False
            done.set()
            if sys.stdin is not saved_streams[2]:
                sys.stdin.close()
            sys.stdout, sys.stderr, sys.stdin = saved_streams
            os.environ.clear()
            os.environ.update(saved_env)
            os.chdir(saved_cwd)
        return int(code)

    def _watch(self, conn: socket.socket, done: threading.Event) -> None:
        """Interrupt the running request when its client cancels or disconnects."""
        while not done.is_set():
            try:
                conn.settimeout(0.2)
                frame = W.recv(conn)
            except TimeoutError:
                continue
            except OSError:
                frame = None
            if frame is None or frame[0] == W.CANCEL:
                with self._lock:
                    if self.running:
                        _interrupt_main()
                return


def _interrupt_main() -> None:
    """Ctrl-C for the main thread: a real SIGINT, so that a blocking call (a read of a
    pipe, a sleep) returns with EINTR and Python raises ``KeyboardInterrupt``."""
    main = threading.main_thread().ident
    if threading.current_thread() is threading.main_thread() or main is None:
        _thread.interrupt_main()
    else:
        signal.pthread_kill(main, signal.SIGINT)


def warm_up() -> None:
    """Import what the served commands need, before the first request arrives."""
    from .. import _cache

    _cache.enable_cache()
    from .. import cli, io, render  # noqa: F401
    from .._fit import api, batch, manifest  # noqa: F401


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m phongfit.server.daemon")
    p.add_argument("--socket", type=Path, default=None)
    p.add_argument("--idle-timeout", type=float, default=W.DEFAULT_IDLE_S)
    args = p.parse_args(argv)
    path = args.socket or W.socket_path()
    warm_up()
    server = Server(path, idle_s=args.idle_timeout)
    # Ctrl-C of a client arrives as SIGINT (see _interrupt_main), even if this process was
    # started with SIGINT ignored (a background job)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, lambda *_: setattr(server, "_stop", True)
                  or _thread.interrupt_main())
    server.bind()
    print(f"phongfit server {os.getpid()} listening on {path}", file=sys.stderr, flush=True)
    try:
        server.serve()
    except KeyboardInterrupt:
        server.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
