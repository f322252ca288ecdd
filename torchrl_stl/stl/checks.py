"""Checks of a signal before it is scored: finite values, shape, enough samples for the formula.

The evaluators (:meth:`Formula.robustness`) check only what they need to run (the shape) and
follow the finite-trace convention for short traces; a NaN or an infinity in a signal, or a trace
shorter than the formula reads, gives a plausible-looking but meaningless number there.
:func:`check_signal` turns each of those into a :class:`SignalError` with a one-line message, for
the command line and the recipes to call before scoring user-supplied traces.

Examples:
    >>> import torch
    >>> from torchrl_stl.stl import check_signal, parse
    >>> phi = parse("G[5,10] (red > 0.9)", signals=("red",))
    >>> check_signal(torch.full((3, 1), 0.1), phi)
    Traceback (most recent call last):
        ...
    torchrl_stl.stl.checks.SignalError: the signal has 3 samples but the formula needs 11 (horizon 10 + 1); ...
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

from .ast import Formula

__all__ = ["SignalError", "check_signal"]


class SignalError(ValueError):
    """A signal that cannot be scored meaningfully.

    Attributes:
        kind: ``"shape"``, ``"dtype"``, ``"nan"``, ``"inf"``, ``"channels"`` or ``"short"``.
        length: samples in the signal (``T``), when known.
        needed: samples the formula needs (``formula.min_samples``), for ``"short"``.
    """

    def __init__(self, message: str, *, kind: str, length: int | None = None, needed: int | None = None):
        super().__init__(message)
        self.kind, self.length, self.needed = kind, length, needed


def _channel_label(i: int, names: Sequence[str] | None) -> str:
    if names is not None and i < len(names):
        return f"channel {i} ({names[i]!r})"
    return f"channel {i}"


def check_signal(
    signal,
    formula: Formula | None = None,
    *,
    allow_short: bool = False,
    signals: Sequence[str] | None = None,
) -> torch.Tensor:
    """Checks a ``[*B, T, k]`` signal before it is scored.

    Args:
        signal: the trace (tensor or array-like): time on dim -2, channels on dim -1.
        formula: if given, ``k`` must match the channel order it is bound to (or ``signals``),
            and ``T`` must be at least ``formula.min_samples`` (``horizon + 1`` for a bounded
            formula; an unbounded window ``[a, inf]`` counts as ``[a, a]``).
        allow_short: accept ``T < formula.min_samples``: the evaluators then clip every window
            to the trace, and an empty window gives -inf for F and U and +inf for G.
        signals: channel names in signal order, for the messages and the channel count.

    Returns:
        The signal as a floating tensor (integer and bool input cast to the default dtype).

    Raises:
        SignalError: (a ``ValueError``) a one-line message naming the problem: wrong shape or
            dtype, NaN or an infinity (with its position), a channel count the formula does not
            expect, or too few samples.
    """
    try:
        z = signal if isinstance(signal, torch.Tensor) else torch.as_tensor(signal)
    except (TypeError, ValueError, RuntimeError) as e:
        raise SignalError(f"the signal is not a numeric array ({e})", kind="dtype") from None
    if z.is_complex():
        raise SignalError(f"the signal must be real-valued, got {z.dtype}", kind="dtype")
    if not z.is_floating_point():
        z = z.to(torch.get_default_dtype())
    if z.ndim < 2:
        raise SignalError(
            f"the signal must be shaped [*B, T, k] (time on dim -2, channels on dim -1), got shape {tuple(z.shape)}",
            kind="shape",
        )
    T, k = z.shape[-2], z.shape[-1]
    if T == 0 or k == 0:
        raise SignalError(f"the signal is empty (shape {tuple(z.shape)}: T = {T}, k = {k})", kind="shape", length=T)
    names = tuple(signals) if signals is not None else (formula.signals if formula is not None else None)
    if names == ():  # a formula without predicates reads no channel
        names = None
    if names is not None and k != len(names):
        raise SignalError(
            f"the signal has {k} channels on its last dim, the formula expects {len(names)} ({', '.join(names)})",
            kind="channels", length=T,
        )
    bad = ~torch.isfinite(z)
    if bool(bad.any()):
        idx = [int(i) for i in bad.nonzero()[0]]
        value = float(z[tuple(idx)])
        what = "NaN" if math.isnan(value) else ("+inf" if value > 0 else "-inf")
        where = f"t = {idx[-2]}, {_channel_label(idx[-1], names)}"
        if len(idx) > 2:
            where = f"batch index {tuple(idx[:-2])}, " + where
        count = int(bad.sum())
        more = f" ({count} non-finite values in all)" if count > 1 else ""
        raise SignalError(f"the signal contains {what} at {where}{more}; only finite values can be scored",
                          kind="nan" if what == "NaN" else "inf", length=T)
    if formula is not None and not allow_short:
        needed = formula.min_samples
        if T < needed:
            h = formula.horizon
            why = (f"horizon {h} + 1" if not math.isinf(h) else
                   f"its windows start as late as t = {needed - 1}; unbounded ones read to the end")
            raise SignalError(
                f"the signal has {T} samples but the formula needs {needed} ({why}); pass allow_short=True to "
                "score it with windows clipped to the trace",
                kind="short", length=T, needed=needed,
            )
    return z
