"""What the recipes share: configs from JSON files, checks of output paths, JSON results."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Sequence

import torch

from ..errors import OptionError
from ..runs import atomic_write_json

__all__ = ["config_from_json", "check_output_path", "write_json", "resolve_device", "DEVICE_CHOICES"]

DEVICE_CHOICES = "cpu | cuda | cuda:N | auto"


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


def resolve_device(name: str | torch.device | None) -> torch.device:
    """The torch device a recipe runs on: ``"cpu"`` (also ``None``), ``"cuda"`` / ``"cuda:N"`` (a
    CUDA device that must exist here), or ``"auto"`` (the first CUDA device where there is one,
    else the CPU).

    Raises:
        OptionError: an unknown name, or a CUDA device this machine does not have (the message
            says how many it has).
    """
    if name is None:
        return torch.device("cpu")
    text = str(name).strip().lower()
    if text == "auto":
        return torch.device("cuda:0" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(text)
    except (RuntimeError, ValueError):
        raise OptionError(f"--device {name}: not a device; use {DEVICE_CHOICES}") from None
    if dev.type == "cpu":
        return torch.device("cpu")
    if dev.type != "cuda":
        raise OptionError(f"--device {name}: only {DEVICE_CHOICES} are supported")
    n = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if n == 0:
        raise OptionError(f"--device {name}: this machine has no CUDA device (torch {torch.__version__}, "
                          f"CUDA build {torch.version.cuda or 'none'}); use --device cpu")
    index = 0 if dev.index is None else dev.index
    if index >= n:
        raise OptionError(f"--device {name}: this machine has {n} CUDA device{'s' if n > 1 else ''} "
                          f"(cuda:0{f' .. cuda:{n - 1}' if n > 1 else ''})")
    return torch.device("cuda", index)
