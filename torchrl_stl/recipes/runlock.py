"""A lock file that keeps two runs from writing the same folder at once.

Usage (any recipe that writes a run or data folder)::

    from .runlock import RunLock, RunLockError

    with RunLock(out, command="collect", note=log.warning):
        ...  # the only process writing ``out``

The lock is ``<folder>/run.lock``: a small JSON naming the holder (``pid``, ``host``,
``command``, ``started``), held with ``fcntl.flock`` where the file system supports it (the kernel
drops the lock when its holder dies, however it dies). A second run on the same folder fails at
once with :class:`RunLockError`, whose message names the folder and the holder's PID. A lock file
left behind by a run that is gone (killed with ``SIGKILL``, a power cut) is stale: it is taken
over, and ``note`` says so in one line. Where ``flock`` is not available the holder's PID decides:
a PID that no longer runs on this host makes the lock stale.
"""

from __future__ import annotations

import errno
import json
import os
import socket
import time
from pathlib import Path
from typing import Callable

try:  # POSIX
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

__all__ = ["RunLock", "RunLockError", "LOCK_NAME", "pid_alive"]

LOCK_NAME = "run.lock"


class RunLockError(RuntimeError):
    """Another live run holds the folder's lock (the message names the folder and its PID)."""


def pid_alive(pid: int) -> bool:
    """Whether a process with this PID runs on this host.

    Args:
        pid: a process id.

    Returns:
        ``True`` if it exists (also when it belongs to another user), else ``False``.
    """
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def _read_holder(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def _describe(holder: dict) -> str:
    pid = holder.get("pid", "?")
    parts = [f"PID {pid}"]
    if holder.get("host") and holder.get("host") != socket.gethostname():
        parts.append(f"on {holder['host']}")
    if holder.get("command"):
        parts.append(f"`{holder['command']}`")
    if holder.get("started"):
        parts.append(f"since {holder['started']}")
    return ", ".join(parts)


class RunLock:
    """Exclusive use of a folder by one run, as a context manager.

    Args:
        folder: the folder to lock (created if missing).
        command: what holds it, for the other run's message (e.g. ``"collect"``).
        note: called with a one-line message when a stale lock is taken over (default: ignored).
        name: the lock file's name inside ``folder``.

    Raises:
        RunLockError: on entering, if another live run holds the lock.

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as d, RunLock(d, command="demo"):
        ...     pass
    """

    def __init__(self, folder: str | Path, *, command: str = "", note: Callable[[str], None] | None = None,
                 name: str = LOCK_NAME):
        self.folder = Path(folder)
        self.path = self.folder / name
        self.command = command
        self.note = note or (lambda msg: None)
        self._fd: int | None = None

    # ----- acquiring ---------------------------------------------------------------------------
    def acquire(self) -> "RunLock":
        """Takes the lock (see the class).

        Returns:
            ``self``.

        Raises:
            RunLockError: another live run holds it.
        """
        if self._fd is not None:
            raise RuntimeError(f"{self.path} is already held by this RunLock")
        self.folder.mkdir(parents=True, exist_ok=True)
        for _ in range(100):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                flocked = self._flock(fd)
                if not flocked:
                    if not self._claim_without_flock(fd):
                        continue
                # the file may have been unlinked (released) between open and flock: retry on the new one
                try:
                    same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
                except FileNotFoundError:
                    same = False
                if not same:
                    os.close(fd)
                    continue
                previous = _read_holder(self.path)
                self._write(fd)
                self._fd = fd
                if previous.get("pid") and previous.get("pid") != os.getpid():
                    self.note(f"took over a stale lock in {self.folder} (its holder, {_describe(previous)}, "
                              "is gone)")
                return self
            except BaseException:
                if self._fd is None:
                    os.close(fd)
                raise
        raise RunLockError(f"{self.folder}: could not take the lock {self.path}")  # pragma: no cover

    def _flock(self, fd: int) -> bool:
        """``True`` once flock-ed; ``False`` where flock is unsupported; raises if held."""
        if fcntl is None:  # pragma: no cover
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except OSError as e:
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                holder = _read_holder(self.path)
                raise RunLockError(
                    f"{self.folder} is in use by another run ({_describe(holder)}); wait for it to finish, "
                    f"or use another folder") from None
            return False  # e.g. ENOLCK on a network file system: fall back to the PID

    def _claim_without_flock(self, fd: int) -> bool:  # pragma: no cover - file systems without flock
        holder = _read_holder(self.path)
        pid = holder.get("pid")
        local = holder.get("host") in (None, socket.gethostname())
        if pid and pid != os.getpid() and (not local or pid_alive(int(pid))):
            raise RunLockError(f"{self.folder} is in use by another run ({_describe(holder)}); wait for it "
                               f"to finish, or remove {self.path} if that process is not running")
        return True

    def _write(self, fd: int) -> None:
        info = {"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
                "started": time.strftime("%Y-%m-%d %H:%M:%S")}
        data = (json.dumps(info) + "\n").encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, data, 0)
        os.fsync(fd)

    # ----- releasing ---------------------------------------------------------------------------
    def release(self) -> None:
        """Removes the lock file and drops the lock (a no-op if not held)."""
        if self._fd is None:
            return
        try:
            if _read_holder(self.path).get("pid") == os.getpid():
                self.path.unlink(missing_ok=True)
        finally:
            os.close(self._fd)  # closing drops the flock
            self._fd = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
