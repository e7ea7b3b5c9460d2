"""The state directory's file primitives: where it is, atomic writes, durable appends, and the
lock one process holds on it (`StateLock`)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterable
from pathlib import Path

from roverd.app.state.state_files import LOCK_FILE
from roverd.errors import StateError


def default_state_dir(environ: dict[str, str] | None = None) -> Path:
    """$STATE_DIRECTORY (set by systemd's StateDirectory=) or ~/.local/state/roverd."""
    env = dict(os.environ) if environ is None else environ
    given = env.get("STATE_DIRECTORY", "").split(":")[0]
    if given:
        return Path(given)
    base = env.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "roverd"


def fsync_dir(directory: Path) -> None:
    """Make a rename in `directory` durable."""
    fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


STATE_FILE_MODE = 0o600
"""The mode of every state file written (only the daemon's user reads them)."""


def atomic_write(
    path: Path, data: bytes | Iterable[bytes], before_rename: Callable[[Path], None] | None = None
) -> None:
    """Write `data` (bytes, or its pieces in order) to `path` atomically (temp file, fsync,
    rename, fsync of the directory).

    A write that fails (a full disk, say) removes its temp file, so a partial file never
    holds the space that the next try, or the rest of the daemon, needs.
    """
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        # 0600 whatever the umask: `roverd run` started by hand has the shell's (often 022),
        # not the unit's UMask, and the state holds the teaching data and the camera's views
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, STATE_FILE_MODE)
        with open(fd, "wb") as handle:
            os.fchmod(fd, STATE_FILE_MODE)  # a temp file left by a crash keeps its old mode
            for piece in (data,) if isinstance(data, bytes) else data:
                handle.write(piece)
            handle.flush()
            os.fsync(handle.fileno())
        if before_rename is not None:
            before_rename(tmp)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def append_durably(path: Path, data: bytes) -> None:
    """Add `data` at the end of the existing file `path` and fsync it (a missing file is an
    OSError: an append never starts a file without its first line)."""
    fd = os.open(path, os.O_WRONLY | os.O_APPEND)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view) :]
        os.fsync(fd)
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- the store


class StateLock:
    """One process at a time changes a state directory: the daemon holds this lock (an
    exclusive flock on `roverd.lock`, which names its pid) from start to exit; the `roverd
    cases`/`road`/`lineage` commands take it for their change. The kernel lets go of it when
    the process ends, however it ends, so a killed daemon never leaves the directory locked."""

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self.path = self.directory / LOCK_FILE
        self._fd: int | None = None

    def acquire(self, fix: str) -> None:
        """Take the lock (making the directory if needed); StateError naming the process that
        holds it and `fix` (what to do instead) when another one does."""
        import fcntl

        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        except OSError as error:
            raise StateError(f"{self.path}: cannot open the state directory's lock ({error.strerror}); "
                             "pass a writable --state-dir") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
            os.close(fd)
            raise StateError(
                f"{self.directory}: roverd (pid {holder}) is running with this state directory "
                f"and holds {LOCK_FILE}; {fix}"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd

    def holder(self) -> int | None:
        """The pid of the process holding the lock (a running daemon), or None when none does;
        takes nothing (a shared probe let go at once) and makes nothing."""
        import fcntl

        try:
            fd = os.open(self.path, os.O_RDONLY)
        except OSError:
            return None  # no lock file: no daemon ever ran here
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except OSError:
                text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
                return int(text) if text.isdigit() else 0
            fcntl.flock(fd, fcntl.LOCK_UN)
            return None
        finally:
            os.close(fd)

    def release(self) -> None:
        """Let go of the lock (the file stays: removing it would race the next holder)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> StateLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
