"""Files written atomically, so that nothing is ever half-written.

Every file goes to a temporary file beside its target (``.name.tmp*.ext``, keeping the
extension so that OpenImageIO picks the format), is fsync'ed, then ``os.replace``d onto the
target (through a symlink to its target); its mode is the target's, or 0o666 less the
umask for a new file. On any failure the temporary file is removed and
:class:`~phongfit.errors.InputError` is raised; the target is left untouched. Special
targets — ``-`` (standard output), device nodes (/dev/null, /dev/stdout), FIFOs — are
written to directly, never renamed over (that would replace the device).
:func:`atomic_write_texts` writes several files as one operation (all staged, then all
renamed).
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path

from ..errors import InputError


class WriteFailed(Exception):
    """A writer callback failed for a reason other than an OSError (e.g. OpenImageIO)."""


_umask: int | None = None


def _new_file_mode() -> int:
    """Mode for a newly created file: 0o666 less the process umask (mkstemp uses 0o600)."""
    global _umask
    if _umask is None:
        try:  # Linux: read it without changing it
            with open("/proc/self/status") as f:
                _umask = next(int(ln.split()[1], 8) for ln in f if ln.startswith("Umask:"))
        except (OSError, StopIteration, ValueError, IndexError):
            _umask = os.umask(0o022)
            os.umask(_umask)
    return 0o666 & ~_umask


def new_folder_mode() -> int:
    """Mode for a newly created folder: 0o777 less the process umask (mkdtemp uses 0o700)."""
    _new_file_mode()  # reads the umask once
    return 0o777 & ~(_umask or 0)


def unlink_quiet(p: str | Path) -> None:
    try:
        os.unlink(p)
    except OSError:
        pass


def _target(path: str | os.PathLike) -> Path:
    """The file actually replaced: a symlink is written through to its target."""
    p = Path(path)
    return Path(os.path.realpath(p)) if p.is_symlink() else p


STDOUT = "-"


def is_special(path: str | os.PathLike) -> bool:
    """``-`` (standard output) or an existing file that is not a regular file or folder
    (a device node such as /dev/null or /dev/stdout, a FIFO, a socket).  Such targets are
    written to directly: renaming a temporary file over them would replace the device."""
    text = os.fspath(path)
    if text == STDOUT:
        return True
    if os.path.abspath(text).startswith(("/dev/", "/proc/")):
        return True  # /dev/stdout of a shell redirect resolves to a regular file: not ours
    try:
        st = os.stat(path)
    except OSError:
        return False
    return not (stat.S_ISREG(st.st_mode) or stat.S_ISDIR(st.st_mode))


def _write_special(path: str | os.PathLike, write: Callable[[str], None], suffix: str) -> None:
    """Fill a private temporary file with ``write(tmp)`` and copy its bytes to ``path``
    (``-``: standard output), opened for writing without truncation or rename."""
    with tempfile.TemporaryDirectory(prefix=".phongfit-") as folder:
        tmp = os.path.join(folder, "out" + suffix)
        write(tmp)
        with open(tmp, "rb") as src:
            data = src.read()
    if os.fspath(path) == STDOUT:
        import sys

        if sys.stdout is None:  # `phongfit ... -o - >&-`
            raise OSError(errno.EBADF, "standard output is closed")
        try:
            sys.stdout.flush()
            out = sys.stdout.buffer
            out.write(data)
            out.flush()
        except BrokenPipeError:  # `| head -1`: the reader has gone, as for Unix tools
            discard_after_broken_pipe(sys.stdout)
        return
    fd = os.open(path, os.O_WRONLY)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
    except BrokenPipeError:  # /dev/stdout or a FIFO whose reader has gone
        out = _fstat_quiet(1)
        if out is not None and os.path.samestat(os.fstat(fd), out):
            import sys

            discard_after_broken_pipe(sys.stdout)
    finally:
        os.close(fd)


def _fstat_quiet(fd: int) -> os.stat_result | None:
    try:
        return os.fstat(fd)
    except OSError:
        return None


def discard_after_broken_pipe(stream) -> None:
    """After a broken pipe on ``stream`` (``| head -1``: the reader has gone, nothing is
    wrong): point its descriptor at /dev/null, so that later writes and the exit's flush
    stay silent, as Unix tools end.  The one implementation: the CLI's and the server
    client's prints use it too."""
    try:
        flush = getattr(stream, "flush", None)
        if flush is not None:
            flush()
    except (BrokenPipeError, ValueError, OSError):
        pass
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, stream.fileno())
        os.close(fd)
    except (OSError, ValueError):
        pass


def _stage(target: Path, write: Callable[[str], None]) -> str:
    """Create a temp file beside ``target``, fill it with ``write(tmp)``, fsync; return its path.

    The temp name keeps ``target``'s extension last. On failure the temp file is removed and the
    error re-raised.
    """
    directory = target.parent
    if not directory.is_dir():
        raise FileNotFoundError(f"no such directory: {directory}")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.tmp", suffix=target.suffix,
                               dir=directory)
    os.close(fd)
    try:
        write(tmp)
        try:
            mode = os.stat(target).st_mode & 0o7777
        except OSError:
            mode = _new_file_mode()
        os.chmod(tmp, mode)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except BaseException:
        unlink_quiet(tmp)
        raise
    return tmp


def _commit(staged: list[tuple[str, Path]]) -> None:
    """``os.replace`` each staged temp file onto its target; on failure remove remaining temps."""
    for i, (tmp, target) in enumerate(staged):
        try:
            os.replace(tmp, target)
        except BaseException:
            for t, _ in staged[i:]:
                unlink_quiet(t)
            raise


def reason_of(e: BaseException) -> str:
    """One line saying why; an OSError's strerror without our temp file's name."""
    if isinstance(e, OSError) and e.strerror:
        return e.strerror
    return " ".join(str(e).split()) or type(e).__name__


def write_files(files: list[tuple[Path | str, Callable[[str], None]]], what: str,
                after: Callable[[], None] | None = None) -> None:
    """Atomically write each (path, writer) — all staged first, then all renamed.

    ``writer(tmp)`` fills the temporary file ``tmp`` (it may raise :class:`WriteFailed`);
    ``after``, if given, runs after the renames (e.g. removing a stale sidecar). Errors
    become ``InputError("<first path>: cannot write <what>: <reason>")``.
    """
    staged: list[tuple[str, Path]] = []
    special = [(p, w) for p, w in files if is_special(p)]
    where = files[0][0]
    try:
        for path, write in files:
            if not is_special(path):
                where = path
                target = _target(path)
                staged.append((_stage(target, write), target))
        for path, write in special:  # after every regular file is staged (validated)
            where = path
            _write_special(path, write, Path(os.fspath(path)).suffix)
        where = files[0][0]
        _commit(staged)
        if after is not None:
            after()
    except BaseException as e:  # Ctrl-C or any error: no staged temporary file is left
        for tmp, _ in staged:
            unlink_quiet(tmp)
        if isinstance(e, (OSError, WriteFailed)):
            raise InputError(f"{where}: cannot write {what}: {reason_of(e)}") from e
        raise


def _text_writer(text: str) -> Callable[[str], None]:
    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write(text)

    return write


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically; ``InputError`` if it cannot be written.

    ``-`` writes to standard output; a device node or FIFO is written to directly."""
    atomic_write_texts([(path, text)])


def atomic_write_texts(outputs: list[tuple[str | os.PathLike, str]]) -> None:
    """Write several text files as one operation: every one is staged (written to its
    temporary file) before any is renamed into place, so a failure leaves none of them
    changed."""
    write_files([(p if os.fspath(p) == STDOUT else Path(p), _text_writer(t))
                 for p, t in outputs], "file")


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (as :func:`atomic_write_text`)."""
    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            f.write(data)

    write_files([(path if os.fspath(path) == STDOUT else Path(path), write)], "file")
