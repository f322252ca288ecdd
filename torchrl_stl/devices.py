"""Which torch device a run uses: a name (``cpu``, ``cuda``, ``cuda:N``, ``auto``) checked against this machine."""

from __future__ import annotations

import torch

from .errors import OptionError

__all__ = ["resolve_device", "DEVICE_CHOICES"]

DEVICE_CHOICES = "cpu | cuda | cuda:N | auto"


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
