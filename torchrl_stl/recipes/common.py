"""What the recipes share: configs from JSON files, checks of output paths, JSON results."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Sequence

from ..devices import DEVICE_CHOICES, resolve_device
from ..errors import OptionError
from ..runs import atomic_write_json

__all__ = ["config_from_json", "check_output_path", "write_json", "resolve_device", "DEVICE_CHOICES", "device_option",
           "device_help", "env_option", "env_help", "shield_option"]



def config_from_json(cls, path: str | None, **overrides):
    """A dataclass config ``cls`` from a JSON file (any subset of fields) plus non-``None`` keyword
    overrides.

    Args:
        cls: the config dataclass.
        path: a JSON object of ``cls`` fields, or ``None``.
        overrides: fields that replace the file's (``None`` values are left out).

    Returns:
        The config; lists become tuples where the field's default is a tuple (e.g. ``hidden``).

    Raises:
        OptionError: unknown fields (the message lists the known ones).
        OSError, json.JSONDecodeError: the file cannot be read as JSON.
    """
    data = json.loads(Path(path).read_text()) if path else {}
    data.update({k: v for k, v in overrides.items() if v is not None})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise OptionError(f"unknown {cls.__name__} options {unknown}; known: {sorted(fields)}")
    for key, val in data.items():
        if isinstance(val, list) and isinstance(fields[key].default, tuple):
            data[key] = tuple(val)
    return cls(**data)


def check_output_path(path: str | None, *, option: str, suffixes: Sequence[str] | None = None) -> None:
    """Checks, before any long work, that ``path`` can be written (``None`` passes).

    Args:
        path: the output file.
        option: the option's name for the message (e.g. ``"--json"``).
        suffixes: the allowed file types (e.g. ``(".png",)``), or ``None``.

    Raises:
        OptionError: ``path`` is a folder, its folder does not exist, or its suffix is not one of
            ``suffixes``.
    """
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise OptionError(f"{option} {path}: is a folder; give a file name")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise OptionError(f"{option} {path}: the folder {parent} does not exist")
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise OptionError(f"{option} {path}: unsupported file type {p.suffix or '(none)'}; use one of "
                          f"{', '.join(suffixes)}")


def write_json(path: str | Path | None, payload: dict) -> None:
    """Writes ``payload`` as indented JSON to ``path`` atomically (its folder created); ``None`` writes
    nothing."""
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, payload)


# ----- checks of config fields (torchrl_stl.configs.option's parse) ------------------------------
def device_option(value) -> str:
    """A config field's check: a device this machine has (:func:`resolve_device`), as its canonical
    name (``"cpu"``, or ``"cuda:N"``)."""
    try:
        return str(resolve_device(value))
    except OptionError as e:
        raise ValueError(str(e).removeprefix("--device ")) from None


def device_help(what: str) -> str:
    """The help of a ``--device`` flag: where ``what`` run."""
    return (f"where {what} run: {DEVICE_CHOICES} (auto: CUDA where there is one; default cpu); ManiSkill on CUDA "
            f"runs its GPU simulator")


def env_option(value):
    """A config field's check: a registered env name or an entry point ``package.module:attribute``
    (an :class:`~torchrl_stl.envs.EnvContract` given in Python passes as it is)."""
    from ..envs.contract import EnvContractError, get_env

    if not isinstance(value, str):
        return value
    try:
        get_env(value)
    except EnvContractError as e:
        raise ValueError(f"must name an env ({e})") from None
    return value


def env_help(text: str):
    """The help of an ``--env`` flag: ``text`` with ``{names}`` replaced by the registered envs
    (listed when the parser is built)."""

    def help_text() -> str:
        from ..envs.contract import env_names

        return text.replace("{names}", " | ".join(env_names()))

    return help_text


def shield_option(value):
    """A config field's check: a value threshold (a number) or ``"off"``."""
    if isinstance(value, str):
        if value.strip().lower() == "off":
            return "off"
        try:
            return float(value)
        except ValueError:
            raise ValueError(f"must be a value threshold in [0, 1] or 'off', got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"must be a value threshold in [0, 1] or 'off', got {value!r}")
    return value
