"""The run lock, where it was first exported: :class:`~torchrl_stl.runs.RunLock` lives in
:mod:`torchrl_stl.runs` with the rest of the run-folder machinery; the names stay importable here."""

from __future__ import annotations

from ..runs import LOCK_NAME, RunLock, RunLockError, pid_alive

__all__ = ["RunLock", "RunLockError", "LOCK_NAME", "pid_alive"]
