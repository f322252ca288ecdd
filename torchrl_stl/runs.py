"""Run folders: atomic writes, the run lock, checkpoints, resume and manifests, in one place.

Every file the library writes for later use (a checkpoint, a manifest, a dataset's commit marker,
an asset's weights) goes through :func:`atomic_write`: the content is written to ``<name>.tmp``
beside the file, flushed to disk, then renamed over it, so a kill at any point leaves the old file
or the new one, never half of either, and a writer that raises leaves the old file and no temp
file. Folders (memory-mapped data) are written the same way (:func:`atomic_folder`), and a folder
that must stay readable while it is replaced is swapped in through ``<name>.old`` (:func:`swap_folder`).

A :class:`RunFolder` is a run's folder while the run writes it: locked (:class:`RunLock`: a second
run on the same folder fails at once, a lock left by a dead run is taken over with a note), with
one checkpoint (``checkpoint.pt``) that is saved atomically and, with ``--resume``, loaded back and
checked against the settings that must match (:func:`resume_mismatch`). The one-line notes a
resume prints are the same for every recipe:

    --resume: no checkpoint in runs/x; starting fresh
    runs/x holds a checkpoint; training from scratch (pass --resume to continue it)

:func:`write_manifest` writes a manifest with what produced the artifacts beside it: the package
version, the git commit (where the package runs from a checkout) and the SHA-256 of every artifact.

The lock (``<folder>/run.lock``) is a small JSON naming the holder (``pid``, ``host``,
``command``, ``started``), held with ``fcntl.flock`` where the file system supports it (the kernel
drops the lock when its holder dies, however it dies). A lock file left behind by a run that is
gone (killed with ``SIGKILL``, a power cut) is stale: it is taken over, and ``note`` says so in one
line. Where ``flock`` is not available the holder's PID decides: a PID that no longer runs on this
host makes the lock stale.

Example:
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d, RunFolder(d, command="demo") as run:
    ...     _ = atomic_write_json(run.path / "result.json", {"ok": True})
    ...     sorted(p.name for p in run.path.iterdir())
    ['result.json', 'run.lock']
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import socket
import subprocess
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

from .errors import OptionError, UserError
from .files import load_torch_file, sha256_of

try:  # POSIX
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text", "atomic_write_json", "atomic_write_csv", "atomic_save",
           "atomic_folder", "swap_folder", "readable_folder", "remove_path", "temp_path", "old_path",
           "TEMP_SUFFIX", "OLD_SUFFIX", "RunLock", "RunLockError", "LOCK_NAME", "pid_alive", "RunFolder",
           "CHECKPOINT", "resume_mismatch", "trim_csv_logs", "write_manifest", "sha256_of", "git_commit", "package_version"]

TEMP_SUFFIX = ".tmp"  # what a write in progress is called: ``<name>.tmp`` beside ``<name>``
OLD_SUFFIX = ".old"  # where a swapped-out folder waits until its replacement is in place
LOCK_NAME = "run.lock"
CHECKPOINT = "checkpoint.pt"


# ----- atomic writes ----------------------------------------------------------------------------
def temp_path(path: str | Path, suffix: str = TEMP_SUFFIX) -> Path:
    """Where a write of ``path`` is staged: ``<name><suffix>`` beside it."""
    path = Path(path)
    return path.with_name(path.name + suffix)


def old_path(path: str | Path) -> Path:
    """Where :func:`swap_folder` keeps the previous ``path`` while the new one moves in."""
    return temp_path(path, OLD_SUFFIX)


def remove_path(path: str | Path) -> None:
    """Removes a file, a link or a folder tree at ``path`` (nothing there: a no-op)."""
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _fsync(path: Path) -> None:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


@contextlib.contextmanager
def atomic_write(path: str | Path) -> Iterator[Path]:
    """Replaces ``path`` atomically by what the block writes to the path it is given.

    The block writes ``<name>.tmp`` (the path yielded); when it returns, the file is flushed to disk
    and renamed over ``path``. When the block raises, the temp file is removed and ``path`` is
    left as it was. A ``path`` that is not a regular file (``/dev/stdout``, a pipe) cannot be
    replaced: the block writes to it directly.

    Args:
        path: the file to write (its folder must exist).

    Yields:
        The temp path to write to.

    Example:
        >>> import tempfile, pathlib
        >>> with tempfile.TemporaryDirectory() as d:
        ...     with atomic_write(pathlib.Path(d) / "a.txt") as tmp:
        ...         _ = tmp.write_text("hello")
        ...     (pathlib.Path(d) / "a.txt").read_text()
        'hello'
    """
    path = Path(path)
    if path.exists() and not path.is_file() and not path.is_dir():
        yield path  # a device or a pipe: nothing to replace
        return
    tmp = temp_path(path)
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Writes ``data`` to ``path`` atomically (:func:`atomic_write`); returns the path."""
    with atomic_write(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Writes ``text`` (UTF-8) to ``path`` atomically (:func:`atomic_write`); returns the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_csv(path: str | Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    """Writes ``rows`` as a CSV table to ``path`` atomically: a column per key of any row (sorted), a
    row missing a key leaves its cell empty (a training history whose later rows add evaluations)."""
    import csv

    with atomic_write(path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=sorted({k for r in rows for k in r}))
        writer.writeheader()
        writer.writerows(rows)
    return Path(path)


def atomic_write_json(path: str | Path, payload: Any, *, indent: int | None = 2, default=None) -> Path:
    """Writes ``payload`` as JSON (``indent``, a final newline) to ``path`` atomically.

    Args:
        path: the file.
        payload: what ``json.dumps`` can write.
        indent: ``json.dumps``'s indent (``None``: one line).
        default: ``json.dumps``'s ``default`` (e.g. ``str`` for paths and dtypes).

    Returns:
        The path.
    """
    return atomic_write_text(path, json.dumps(payload, indent=indent, default=default) + "\n")


def atomic_save(obj: Any, path: str | Path) -> Path:
    """``torch.save(obj, path)``, atomically (:func:`atomic_write`); returns the path."""
    import torch  # only here: the CLI's light commands need no torch

    with atomic_write(path) as tmp:
        torch.save(obj, tmp)
    return Path(path)


@contextlib.contextmanager
def atomic_folder(path: str | Path) -> Iterator[Path]:
    """Replaces the folder ``path`` by what the block writes into the folder path it is given.

    The block writes ``<name>.tmp`` (the path yielded; a leftover of a killed write is removed
    first, and the block may create it); when it returns, what was at ``path`` is removed and the
    new folder renamed into place, so ``path`` never holds half a folder. When the block raises,
    the temp folder is removed.

    Args:
        path: the folder to write.

    Yields:
        The temp folder path to write to.
    """
    path = Path(path)
    tmp = temp_path(path)
    remove_path(tmp)
    try:
        yield tmp
    except BaseException:
        remove_path(tmp)
        raise
    remove_path(path)
    os.replace(tmp, path)


def swap_folder(new: str | Path, path: str | Path, *, complete: Callable[[Path], bool]) -> None:
    """Moves the folder ``new`` to ``path``, keeping a readable folder at ``path`` or beside it
    throughout: a complete previous ``path`` first moves to ``<name>.old`` (:func:`old_path`),
    which is removed once the new one is in place (:func:`readable_folder` finds whichever exists).

    Args:
        new: the finished folder (e.g. ``<name>.tmp``).
        path: where it goes.
        complete: whether a folder is whole (e.g. holds its metadata file).
    """
    new, path = Path(new), Path(path)
    old = old_path(path)
    if complete(path):
        remove_path(old)
        os.replace(path, old)
    else:
        remove_path(path)
    os.replace(new, path)
    remove_path(old)


def readable_folder(path: str | Path, *, complete: Callable[[Path], bool]) -> Path:
    """``path``, or its ``<name>.old`` copy where a killed :func:`swap_folder` left only that."""
    path = Path(path)
    old = old_path(path)
    return old if not complete(path) and complete(old) else path


# ----- the run lock -----------------------------------------------------------------------------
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
    """Exclusive use of a folder by one run, as a context manager (see the module docstring).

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


# ----- checkpoints and resume -------------------------------------------------------------------
def _norm(value):
    """Lists and tuples compare equal (a config read back from JSON has lists)."""
    return tuple(_norm(x) for x in value) if isinstance(value, (list, tuple)) else value


def resume_mismatch(saved: Mapping[str, Any], now: Mapping[str, Any], fields: Iterable[str]) -> list[str]:
    """The ``fields`` a resumed run must share with its checkpoint that differ, one text each.

    Args:
        saved: the checkpoint's config (as a dict).
        now: this run's config (as a dict); fields it lacks are not compared.
        fields: the fields to compare (lists and tuples of the same items are equal).

    Returns:
        One ``"<field>=<now> (checkpoint <saved>)"`` per differing field; empty when everything
        matches.
    """
    return [f"{f}={_norm(now[f])!r} (checkpoint {_norm(saved.get(f))!r})" for f in fields
            if f in now and _norm(saved.get(f)) != _norm(now[f])]


class RunFolder:
    """A run's folder while the run writes it: created, locked, with one resumable checkpoint.

    Use it as a context manager; entering checks the folder and takes its :class:`RunLock`.

    Args:
        path: the run folder (created on entering).
        command: what runs there (for the lock's message to another run, e.g. ``"train-dynamics"``).
        note: receives the one-line notes (a stale lock taken over, starting fresh); default: ignored.
        checkpoint: the checkpoint's file name in the folder.
        error: the exception class for a ``path`` that is a file.

    Raises:
        error: on entering, ``path`` exists and is not a folder.
        RunLockError: on entering, another live run holds the folder.
    """

    def __init__(self, path: str | Path, *, command: str, note: Callable[[str], None] | None = None,
                 checkpoint: str = CHECKPOINT, error: type[Exception] = OptionError):
        self.path = Path(path)
        self.command = command
        self.note = note or (lambda msg: None)
        self.checkpoint_path = self.path / checkpoint
        self.error = error
        self.lock = RunLock(self.path, command=command, note=self.note)

    def check(self) -> None:
        """Raises ``error`` when the folder's path is a file (call before any long work)."""
        if self.path.exists() and not self.path.is_dir():
            raise self.error(f"--out {self.path}: not a folder")

    def __enter__(self) -> "RunFolder":
        self.check()
        self.lock.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.lock.release()

    def has_checkpoint(self) -> bool:
        """Whether the folder holds a checkpoint."""
        return self.checkpoint_path.exists()

    def save_checkpoint(self, payload: Mapping[str, Any]) -> Path:
        """Writes the checkpoint atomically (:func:`atomic_save`); returns its path."""
        return atomic_save(dict(payload), self.checkpoint_path)

    def load_checkpoint(self, error: type[UserError], *, what: str = "checkpoint", keys: Sequence[str] = (),
                        weights_only: bool = True) -> dict:
        """The checkpoint, read with one-line errors (:func:`~torchrl_stl.files.load_torch_file`).

        Raises:
            error: the file is unreadable, not a dict, or lacks one of ``keys``.
        """
        return load_torch_file(self.checkpoint_path, error, what=what, keys=keys, weights_only=weights_only)

    def resume_or_fresh(self, resume: bool, load: Callable[[Path], dict]) -> dict | None:
        """The checkpoint to resume from, or ``None`` to start fresh, with the standard notes.

        Args:
            resume: whether the run was asked to resume.
            load: reads and checks the checkpoint at the path it is given (raising its recipe's
                one-line errors); called only with ``resume`` and a checkpoint there.

        Returns:
            ``load``'s result; ``None`` without ``resume`` (a checkpoint there is noted, and the run
            starts from scratch) or with ``resume`` and no checkpoint (noted).
        """
        exists = self.has_checkpoint()
        if resume and exists:
            return load(self.checkpoint_path)
        if resume:
            self.note(f"--resume: no checkpoint in {self.path}; starting fresh")
        elif exists:
            self.note(f"{self.path} holds a checkpoint; training from scratch (pass --resume to continue it)")
        return None

    def mismatch_error(self, error: type[Exception], saved: Mapping[str, Any], now: Mapping[str, Any],
                       fields: Iterable[str]) -> None:
        """Raises ``error`` naming each of ``fields`` where ``now`` differs from the checkpoint's
        ``saved`` config (:func:`resume_mismatch`); returns when they all match."""
        diff = resume_mismatch(saved, now, fields)
        if diff:
            raise error(f"--resume: {self.checkpoint_path} was trained with other settings: {', '.join(diff)}; "
                        f"resume with its settings or train into another --out")

    def progress(self, **kwargs):
        """A progress bar for the run (:func:`~torchrl_stl.progress.progress_bar`'s arguments)."""
        from .progress import progress_bar

        return progress_bar(**kwargs)


def _step_of(line: str) -> float:
    """The step of a CSV log row ``step,value`` (``-inf`` for anything else, which is kept)."""
    try:
        return float(line.split(",", 1)[0])
    except ValueError:
        return float("-inf")


def trim_csv_logs(folder: str | Path, step: float) -> int:
    """Drops the rows past ``step`` from the CSV logs (``step,value`` rows) in ``folder``.

    A run killed after its checkpoint has logged steps that its resumed run logs again; trimming
    them when it resumes makes the logs read as one run's. Each file is rewritten atomically.

    Args:
        folder: the logs' folder (e.g. a TorchRL CSV logger's ``scalars``); missing: nothing to do.
        step: the checkpoint's step; rows with a larger step go, anything else stays.

    Returns:
        How many rows it dropped.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return 0
    dropped = 0
    for path in sorted(folder.glob("*.csv")):
        lines = path.read_text().splitlines()
        keep = [ln for ln in lines if not _step_of(ln) > step]
        if len(keep) != len(lines):
            dropped += len(lines) - len(keep)
            atomic_write_text(path, "".join(ln + "\n" for ln in keep))
    return dropped


# ----- manifests --------------------------------------------------------------------------------
def git_commit() -> str | None:
    """The current git commit of the package's checkout, if any."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def package_version() -> str:
    """The installed version of torchrl-stl."""
    from . import __version__

    return __version__


def write_manifest(path: str | Path, manifest: Mapping[str, Any], *, artifacts: Iterable[str | Path] = (),
                   default=str) -> dict:
    """Writes a manifest atomically: ``manifest`` plus what produced the artifacts beside it.

    Args:
        path: the manifest file (e.g. ``folder/manifest.json``).
        manifest: its fields (the config, the metrics, ...); a ``git_commit`` given is kept.
        artifacts: the files it describes (paths, or names in the manifest's folder); each one that
            exists gets its SHA-256 under ``"sha256"`` (by file name).
        default: ``json.dumps``'s ``default`` for values JSON lacks (paths, dtypes).

    Returns:
        The manifest as written (with ``package_version``, ``git_commit`` and ``sha256``).
    """
    path = Path(path)
    man = dict(manifest)
    man.setdefault("git_commit", git_commit())
    man["package_version"] = package_version()
    files = [a if isinstance(a, Path) and a.is_absolute() else path.parent / a for a in map(Path, artifacts)]
    man["sha256"] = {f.name: sha256_of(f) for f in files if f.is_file()}
    atomic_write_json(path, man, default=default)
    return man
