"""Which dtype the planners' model inference runs in: ``float32``, ``bfloat16``, or ``auto``.

bfloat16 autocast makes a plan several times faster on CPUs with native bfloat16 matrix units
(AVX512-BF16, AMX) and several times *slower* on those without (AVX2 only: bfloat16 is emulated).
Both were measured on this project's machines (docs/RESULTS.md, "Planning speed"), so ``auto``, the
default, measures once per process: a few matrix products of the planners' size in each dtype, and
bfloat16 only where it is at least 1.25x faster. The choice is written into results' configs, so a
run can be repeated with the same dtype on another machine.
"""

from __future__ import annotations

import functools
import time

import torch

__all__ = ["DTYPES", "resolve_dtype", "fastest_dtype", "torch_dtype"]

DTYPES = ("auto", "float32", "bfloat16")


def _time_matmul(dtype: torch.dtype | None, device: str, rows: int = 512, width: int = 256, reps: int = 3) -> float:
    gen = torch.Generator(device=device).manual_seed(0)
    x = torch.randn(rows, width, generator=gen, device=device)
    w = torch.randn(width, width, generator=gen, device=device)
    ctx = torch.autocast(device, dtype=dtype) if dtype is not None else torch.autocast(device, enabled=False)
    best = float("inf")
    with torch.no_grad(), ctx:
        for _ in range(reps + 1):  # the first one warms up
            t = time.perf_counter()
            y = torch.nn.functional.linear(torch.tanh(x), w)
            if device == "cuda":
                torch.cuda.synchronize()
            best = min(best, time.perf_counter() - t)
    del y
    return best


@functools.lru_cache(maxsize=None)
def fastest_dtype(device: str = "cpu") -> str:
    """``"bfloat16"`` where its autocast matrix products are at least 1.25x faster than float32's
    on ``device`` (measured once per process, about 20 ms without bfloat16 units), else ``"float32"``."""
    if device == "cuda":
        return "bfloat16" if torch.cuda.is_bf16_supported() else "float32"
    fp32 = _time_matmul(None, device)
    bf16 = _time_matmul(torch.bfloat16, device)
    return "bfloat16" if bf16 * 1.25 <= fp32 else "float32"


def resolve_dtype(name: str, device: str = "cpu") -> str:
    """``"float32"`` / ``"bfloat16"`` as given; ``"auto"``: :func:`fastest_dtype`."""
    if name not in DTYPES:
        raise ValueError(f"dtype must be one of {', '.join(DTYPES)}, got {name!r}")
    return fastest_dtype(device) if name == "auto" else name


def torch_dtype(name: str) -> torch.dtype | None:
    """The planners' ``dtype=`` argument for a resolved name (``None``: float32, no autocast)."""
    return {"float32": None, "bfloat16": torch.bfloat16}[name]
