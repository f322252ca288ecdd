"""The library's domain errors: what the caller gave is wrong (a file, a formula, an option).

Loaders and recipes raise these with a one-line message that names the input; the command line
(:mod:`torchrl_stl.cli`) prints ``torchrl-stl: error: <message>`` and exits with code 2. Errors
of this kind elsewhere in the library subclass :class:`UserError` too
(:class:`~torchrl_stl.modules.skills.SkillCheckpointError`,
:class:`~torchrl_stl.modules.dynamics.DynamicsCheckpointError`).
"""

from __future__ import annotations

__all__ = ["UserError", "SignalFileError", "OptionError", "one_line"]


class UserError(Exception):
    """An error in the caller's input; its message is one line that names the input."""


class SignalFileError(UserError, ValueError):
    """A signal file (CSV or ``.npy``) that cannot be read as a ``[T, k]`` signal."""


class OptionError(UserError, ValueError):
    """A recipe option out of its range, or options that do not fit together or the assets."""


def one_line(text) -> str:
    """``text`` (e.g. a path) for a one-line message: newlines and carriage returns escaped.

    Examples:
        >>> one_line("a\\nb")
        'a\\\\nb'
    """
    return str(text).replace("\n", "\\n").replace("\r", "\\r")
