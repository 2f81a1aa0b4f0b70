"""Safe output files: checked paths, one writer at a time, written whole or not at all.

Every file mowerwatch writes (recordings, reports, configs, simulated logs) goes through
this module:

* :func:`check_outputs` refuses, before any work is done, an output path that is one of the
  command's inputs, the same path given for two outputs, a directory, or one that cannot be
  written (:func:`check_writable`: a file is created and removed where it would go).
* :class:`AtomicOutput` writes to a partial file beside the target
  (``.<name>.partial``), holds an exclusive ``flock`` on it so that a second process writing
  the same target is refused at once, and renames it over the target only on
  :meth:`AtomicOutput.commit`. On failure (:meth:`AtomicOutput.abort`, an exception, a full
  disk) the partial file is removed and whatever was at the target before is left as it was.

Why not ``tempfile``: the partial file's name must be the same for every process writing one
target, so that the lock on it is what tells two writers apart.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType

from mowerwatch.errors import OutputError

__all__ = [
    "AtomicOutput",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_outputs",
    "check_writable",
]


def _same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` name the same file (resolved paths, or one inode)."""
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_outputs(inputs: Iterable[Path], outputs: dict[str, Path | None]) -> None:
    """Refuse output paths that would destroy an input, collide with each other or cannot
    be written (:func:`check_writable`).

    ``outputs`` maps an option name (``--save``) to its path (None: not given). Raises
    :class:`OutputError` naming the option and the path.
    """
    given = [(opt, p) for opt, p in outputs.items() if p is not None]
    ins = [Path(p) for p in inputs]
    for opt, path in given:
        if path.is_dir():
            raise OutputError(f"{opt} {path} is a directory; give a file name")
        for src in ins:
            if src.exists() and _same_file(path, src):
                raise OutputError(f"{opt} {path} is the input {src}; refusing to overwrite it")
    for i, (opt_a, a) in enumerate(given):
        for opt_b, b in given[i + 1 :]:
            if _same_file(a, b):
                raise OutputError(f"{opt_a} and {opt_b} name the same file {a}")
    for opt, path in given:
        check_writable(opt, path)


def check_writable(opt: str, path: Path) -> None:
    """Refuse (:class:`OutputError` naming ``opt``) a file or folder ``path`` that could not
    be created: its nearest existing folder must be a folder in which a file can be created
    (tried: a probe file is created and removed at once, which also catches a read-only file
    system or a root-owned mount that permission bits do not show). Nothing is left behind;
    missing folders are not created here."""
    target = Path(path).absolute()
    folder = target if target.is_dir() else target.parent  # an existing folder: write in it
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise OutputError(f"cannot write {opt} {path}: {folder} is not a folder")
    probe = folder / f".{target.name}.{os.getpid()}.probe"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return  # a stale probe of this very process id: the folder is writable
    except OSError as err:
        raise OutputError(f"cannot write {opt} {path}: {_describe(err)}") from None
    os.close(fd)
    with contextlib.suppress(OSError):  # just created; nothing more could be done
        probe.unlink()


def _describe(err: OSError) -> str:
    if err.errno == errno.ENOSPC:
        return "no space left on the device"
    if err.errno == errno.EROFS:
        return "read-only file system"
    if err.errno in (errno.EACCES, errno.EPERM):
        return "permission denied"
    return err.strerror or str(err)


class AtomicOutput:
    """One output file written through a locked partial file and renamed on success.

    Use as a context manager: the body writes to :attr:`partial`; leaving it normally
    commits, leaving it by an exception aborts. Or call :meth:`open`, then :meth:`commit` or
    :meth:`abort` yourself (for writers such as Rerun's file sink that open the path).
    """

    def __init__(self, target: Path) -> None:
        self.target = Path(target)
        self.partial = self.target.with_name(f".{self.target.name}.partial")
        self._lock_fd: int | None = None
        self._done = False

    def open(self) -> Path:
        """Create the target's folder and the partial file, take the lock; return the
        partial file's path. Raises :class:`OutputError` when another process holds it or
        the folder cannot be written."""
        try:
            self.target.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.partial, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise OutputError(f"cannot write {self.target}: {_describe(err)}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise OutputError(
                f"another process is writing {self.target} (lock on {self.partial.name})"
            ) from None
        os.ftruncate(fd, 0)  # a stale partial file of a killed run starts over
        self._lock_fd = fd
        return self.partial

    def commit(self) -> None:
        """Make the partial file durable and rename it over the target."""
        if self._done:
            return
        self._done = True
        try:
            fd = os.open(self.partial, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(self.partial, self.target)
        except OSError as err:
            self._remove_partial()
            raise OutputError(f"cannot write {self.target}: {_describe(err)}") from None
        finally:
            self._unlock()

    def abort(self) -> None:
        """Remove the partial file; the target keeps what it had."""
        if self._done:
            return
        self._done = True
        self._remove_partial()
        self._unlock()

    def _remove_partial(self) -> None:
        try:
            self.partial.unlink()
        except FileNotFoundError:
            pass
        except OSError:  # nothing more can be done; the target is untouched either way
            pass

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing the descriptor releases the flock
            self._lock_fd = None

    def __enter__(self) -> Path:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all (see :class:`AtomicOutput`)."""
    with AtomicOutput(path) as partial:
        try:
            with open(partial, "wb") as fh:
                fh.write(data)
        except OSError as err:
            raise OutputError(f"cannot write {path}: {_describe(err)}") from None


def atomic_write_text(path: Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` whole or not at all."""
    atomic_write_bytes(path, text.encode("utf-8"))
