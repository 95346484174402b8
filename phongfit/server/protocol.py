"""The resident server's socket and wire format (standard library only: the client that
imports this must start in milliseconds).

Socket: ``$XDG_RUNTIME_DIR/phongfit/server.sock``, else ``server.sock`` in the cache
folder (:func:`phongfit._cache.cache_root`, ``~/.cache/phongfit`` when the cache is off);
the folder is mode 0700 and the socket 0600, and the server checks each peer's user id
(``SO_PEERCRED``), so only the same user can connect.  Unix-domain only, never TCP.

Messages are frames: one type byte, a 4-byte big-endian length, the payload.  The
client sends one ``J`` frame (a JSON request) and then, if the user presses Ctrl-C, a
``C`` frame (cancel); the server answers with ``O``/``E`` frames (bytes for the
client's stdout/stderr, as they are written) and ends with one ``X`` frame (JSON: the
exit code, or a refusal).
"""

from __future__ import annotations

import json
import os
import socket
import struct
from pathlib import Path

SOCKET_NAME = "server.sock"
DEFAULT_IDLE_S = 1800.0  # 30 minutes
REQUEST, CANCEL, STDOUT, STDERR, EXIT = b"J", b"C", b"O", b"E", b"X"
_HEADER = struct.Struct(">cI")
MAX_FRAME = 64 * 2 ** 20


def socket_dir() -> Path:
    """The folder of the socket: ``$XDG_RUNTIME_DIR/phongfit``, else the cache folder."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and os.path.isabs(runtime):
        return Path(runtime) / "phongfit"
    from .._cache import cache_root

    root = cache_root()
    if root is None:  # cache off: its default place still holds the socket
        xdg = os.environ.get("XDG_CACHE_HOME")
        root = (Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache") / "phongfit"
    return root


def socket_path() -> Path:
    return socket_dir() / SOCKET_NAME


def identity() -> dict:
    """What a server must share with its client to run the client's command as the client
    would: the phongfit source it runs (its package folder) and version."""
    from .._version import __version__

    return {"package": str(Path(__file__).resolve().parents[1]), "version": __version__}


def send(sock: socket.socket, kind: bytes, payload: bytes = b"") -> None:
    sock.sendall(_HEADER.pack(kind, len(payload)) + payload)


def send_json(sock: socket.socket, kind: bytes, obj) -> None:
    send(sock, kind, json.dumps(obj).encode())


def _recv_exact(sock: socket.socket, n: int) -> bytes | None:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def recv(sock: socket.socket) -> tuple[bytes, bytes] | None:
    """The next frame (kind, payload), or None at the end of the stream."""
    head = _recv_exact(sock, _HEADER.size)
    if head is None:
        return None
    kind, size = _HEADER.unpack(head)
    if size > MAX_FRAME:
        raise ConnectionError(f"frame of {size} bytes")
    payload = _recv_exact(sock, size) if size else b""
    if payload is None:
        return None
    return kind, payload


def connect(path: Path | None = None, timeout: float | None = 2.0) -> socket.socket | None:
    """A connection to the server at ``path``, or None when none listens there."""
    path = socket_path() if path is None else path
    if not path.exists():
        return None
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    try:
        s.connect(str(path))
    except OSError:
        s.close()
        return None
    s.settimeout(None)
    return s
