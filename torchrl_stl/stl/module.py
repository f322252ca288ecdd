"""The STL scoring core: one module that turns a ``[*B, T, k]`` signal into its robustness ``[*B]``.

Every robustness that drives a decision goes through :class:`STLRobustnessModule`: the planners'
objective (:class:`~torchrl_stl.modules.planners.STLObjective`), the role-bound objective of the task
templates (:class:`~torchrl_stl.tasks.RoleSTLObjective`) and the loss
(:class:`~torchrl_stl.objectives.STLRobustnessLoss`) are this module, or hold one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from .ast import Formula
from .parser import parse

__all__ = ["STLRobustnessModule"]

Approx = Literal["hard", "logsumexp", "softmax"]
_APPROX = ("hard", "logsumexp", "softmax")


class STLRobustnessModule(TensorDictModuleBase):
    """Robustness at t = 0 of an STL formula on a ``[*B, T, k]`` signal.

    A ``TensorDictModuleBase``: called on a tensordict it reads ``in_keys = [signal_key]`` and
    writes ``out_keys = [robustness_key]`` (``[*B]``, the tensordict's batch dims being ``*B``).
    Called on a tensor it returns the robustness tensor: the ``traj [*, T, k] -> score [*]``
    objective the planners take.

    Args:
        formula: an STL formula, or its text (parsed with ``signals``).
        signals: channel names in signal order (needed for text, or for an unbound formula).

    Keyword Args:
        approx: ``"hard"`` (exact), or the smooth ``"logsumexp"`` / ``"softmax"``
            (see :meth:`~torchrl_stl.stl.Formula.robustness`).
        temperature: inverse temperature of the smooth semantics.
        channels: read the formula's channel ``j`` from signal channel ``channels[..., j]``:
            ``[r]`` for every signal, or ``[B, r]`` per row of a signal whose first dim is ``B``
            (e.g. the roles ``i, j, k`` of a task template bound to other colours in each
            episode). ``None``: the signal's channels are the formula's.
        pending: the receding-horizon reading (:meth:`~torchrl_stl.stl.Formula.robustness`): an
            eventuality whose window starts after the signal's last sample is not yet due (+inf)
            rather than violated, so a plan shorter than the formula is scored on what is due
            within it; equal to the standard robustness on a signal that covers the formula.
        signal_key, robustness_key: the keys read and written.

    Examples:
        >>> from tensordict import TensorDict
        >>> rho = STLRobustnessModule("F[0,2] (red > 0.5)", signals=("red", "blue"))
        >>> z = torch.tensor([[[0.1, 0.0], [0.7, 0.0], [0.2, 0.0]]])
        >>> rho(z)
        tensor([0.2000])
        >>> rho(TensorDict({"vfs": z}, [1]))["robustness"]
        tensor([0.2000])
        >>> swapped = STLRobustnessModule("F[0,2] (red > 0.5)", signals=("red", "blue"), channels=torch.tensor([1, 0]))
        >>> swapped(z)  # "red" read from channel 1
        tensor([-0.5000])
    """

    def __init__(self, formula: Formula | str, signals: Sequence[str] | None = None, *, approx: Approx = "hard",
                 temperature: float = 10.0, channels: torch.Tensor | None = None, signal_key: NestedKey = "vfs",
                 robustness_key: NestedKey = "robustness", pending: bool = False):
        super().__init__()
        if isinstance(formula, str):
            formula = parse(formula, signals=signals)
        elif not isinstance(formula, Formula):
            raise TypeError(f"formula must be a Formula or its text, got {type(formula).__name__}")
        elif signals is not None:
            formula = formula.bind(signals)
        if approx not in _APPROX:
            raise ValueError(f"approx must be one of {_APPROX}, got {approx!r}")
        if approx != "hard" and not float(temperature) > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        self.formula, self.approx, self.temperature = formula, approx, float(temperature)
        self.pending = bool(pending)
        if self.pending:
            formula.nnf()  # a formula without a negation normal form is refused here, not at the first plan
        if channels is not None:
            channels = torch.as_tensor(channels)
            if channels.dtype.is_floating_point or channels.dim() not in (1, 2):
                raise ValueError(f"channels must be [r] or [B, r] channel indices, got {channels.dtype} "
                                 f"of shape {tuple(channels.shape)}")
            if bool((channels < 0).any()):
                raise ValueError("channels must be non-negative channel indices")
            channels = channels.long()
        self._max_channel = -1 if channels is None or channels.numel() == 0 else int(channels.max())
        self.register_buffer("channels", channels, persistent=False)
        self.in_keys, self.out_keys = [signal_key], [robustness_key]

    @property
    def horizon(self):
        """High-level steps the signal must cover (``T - 1``; ``math.inf`` if unbounded)."""
        return self.formula.horizon

    def with_approx(self, approx: Approx, temperature: float | None = None) -> STLRobustnessModule:
        """The same formula, channel binding and keys under other semantics (e.g. the smooth one
        of a gradient-based planner, next to the hard one it is judged by).

        Returns:
            A new :class:`STLRobustnessModule` (sharing the formula and the channel indices).
        """
        return STLRobustnessModule(self.formula, approx=approx,
                                   temperature=self.temperature if temperature is None else temperature,
                                   channels=self.channels, signal_key=self.in_keys[0],
                                   robustness_key=self.out_keys[0], pending=self.pending)

    def bound_signal(self, signal: torch.Tensor) -> torch.Tensor:
        """``signal [*B, T, k]`` with the formula's channels picked (``[*B, T, r]``; itself
        without ``channels``)."""
        ch = self.channels
        if ch is None:
            return signal
        if signal.dim() < 2:
            raise ValueError(f"signal must be shaped [*B, T, k] (time on dim -2), got shape {tuple(signal.shape)}")
        k = signal.shape[-1]
        if self._max_channel >= k:
            raise ValueError(f"channels index up to {self._max_channel}, the signal has {k} channels")
        ch = ch.to(signal.device)
        r = ch.shape[-1]
        if ch.dim() == 1:
            return signal[..., ch]
        B = ch.shape[0]
        if signal.dim() < 3 or signal.shape[0] != B:
            raise ValueError(f"channels are given per row for {B} rows; the signal {tuple(signal.shape)} "
                             f"must be [{B}, ..., T, k]")
        idx = ch.view(B, *([1] * (signal.dim() - 2)), r).expand(*signal.shape[:-1], r)
        return signal.gather(-1, idx)

    def robustness(self, signal: torch.Tensor) -> torch.Tensor:
        """``signal [*B, T, k] -> [*B]``."""
        return self.formula.robustness(self.bound_signal(signal), approx=self.approx, temperature=self.temperature,
                                       pending=self.pending)

    def forward(self, tensordict: TensorDictBase | torch.Tensor):
        """Writes the robustness of ``tensordict[signal_key]``; a tensor: returns its robustness."""
        if isinstance(tensordict, torch.Tensor):
            return self.robustness(tensordict)
        key = self.in_keys[0]
        z = tensordict.get(key, None)
        if z is None:
            raise KeyError(f"{type(self).__name__} reads {key!r}, which the tensordict lacks")
        tensordict.set(self.out_keys[0], self.robustness(z))
        return tensordict

    def __repr__(self) -> str:
        extra = "" if self.approx == "hard" else f", approx={self.approx}, temperature={self.temperature:g}"
        extra += ", pending=True" if self.pending else ""
        return f"{type(self).__name__}({self.formula}{extra})"
