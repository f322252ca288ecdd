"""STL robustness as a TorchRL loss."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import dispatch
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from ..stl import Formula, STLRobustnessModule

__all__ = ["STLRobustnessLoss"]


class STLRobustnessLoss(LossModule):
    """Hinge loss on the STL robustness of a signal trajectory.

    ``loss_stl = mean(relu(margin - rho(phi, signal)))`` over the batch, where ``rho`` is the
    smooth (default) or hard robustness at t = 0 of a ``[*B, T, k]`` trajectory read from the
    ``signal`` key (``"vfs"`` by default; change it with :meth:`set_keys`); with ``margin=None``,
    ``loss_stl = mean(-rho)`` (maximise the robustness: what the gradient planner asks).
    Both robustness values come from the scoring core (:class:`~torchrl_stl.stl.STLRobustnessModule`,
    the ``robustness_module`` and ``hard_module`` attributes).

    Args:
        formula: an STL formula, its text (parsed with ``signals``), or a scoring core (e.g. a
            planner's :class:`~torchrl_stl.tasks.RoleSTLObjective`: its channel binding is kept,
            its semantics replaced by ``approx`` / ``temperature``).
        signals: channel names in signal order (needed for text, or for an unbound formula).

    Keyword Args:
        margin: robustness the loss asks for (loss is zero above it); ``None``: no hinge.
        approx: ``"logsumexp"`` (default), ``"softmax"`` or ``"hard"`` (subgradients only).
        temperature: inverse temperature of the smooth approximation.
        reduction: ``"mean"``, ``"sum"`` or ``"none"``.

    Returns (forward):
        A TensorDict with ``loss_stl`` and the detached metrics ``robustness`` (mean smooth
        robustness) and ``robustness_hard`` (mean exact robustness) and ``satisfaction``
        (fraction of trajectories with hard robustness > 0); with ``reduction="none"`` the
        tensordict has the signal's batch dims and every entry is per trajectory.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> loss = STLRobustnessLoss("F[0,3] (red > 0.9)", signals=("red", "blue"), margin=0.05)
        >>> td = TensorDict({"vfs": torch.zeros(8, 5, 2, requires_grad=True)}, batch_size=[8])
        >>> out = loss(td)
        >>> out["loss_stl"].backward()
        >>> sorted(out.keys())
        ['loss_stl', 'robustness', 'robustness_hard', 'satisfaction']
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable keys.

        Attributes:
            signal: the ``[*B, T, k]`` trajectory to score. Defaults to ``"vfs"``.
        """

        signal: NestedKey = "vfs"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        formula: Formula | str | STLRobustnessModule,
        signals: Sequence[str] | None = None,
        *,
        margin: float | None = 0.0,
        approx: Literal["logsumexp", "softmax", "hard"] = "logsumexp",
        temperature: float = 10.0,
        reduction: Literal["mean", "sum", "none"] = "mean",
    ):
        super().__init__()
        if approx not in ("logsumexp", "softmax", "hard"):
            raise ValueError(f"approx must be 'logsumexp', 'softmax' or 'hard', got {approx!r}")
        if reduction not in ("mean", "sum", "none"):
            raise ValueError(f"reduction must be 'mean', 'sum' or 'none', got {reduction!r}")
        if isinstance(formula, STLRobustnessModule):
            if signals is not None:
                raise ValueError("signals are given by the scoring core's formula; pass signals=None")
            core = formula
        else:
            core = STLRobustnessModule(formula, signals)
        self.robustness_module = core.with_approx(approx, temperature)
        self.hard_module = core.with_approx("hard")
        self.formula = core.formula
        self.margin = None if margin is None else float(margin)
        self.approx = approx
        self.temperature = float(temperature)
        self.reduction = reduction

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator

    @property
    def in_keys(self):
        return [self.tensor_keys.signal]

    @property
    def out_keys(self):
        return ["loss_stl", "robustness", "robustness_hard", "satisfaction"]

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        z = tensordict.get(self.tensor_keys.signal, None)
        if z is None:
            raise KeyError(
                f"STLRobustnessLoss reads {self.tensor_keys.signal!r}, which the tensordict lacks; "
                f"use set_keys(signal=...) to point it at the trajectory"
            )
        rho = self.robustness_module(z)
        with torch.no_grad():
            rho_hard = rho.detach() if self.approx == "hard" else self.hard_module(z)
        loss = -rho if self.margin is None else torch.relu(self.margin - rho)
        sat = (rho_hard > 0).to(rho.dtype)
        if self.reduction == "none":
            return TensorDict({"loss_stl": loss, "robustness": rho.detach(), "robustness_hard": rho_hard,
                               "satisfaction": sat}, batch_size=rho.shape)
        return TensorDict(
            {
                "loss_stl": loss.mean() if self.reduction == "mean" else loss.sum(),
                "robustness": rho.detach().mean(),
                "robustness_hard": rho_hard.mean(),
                "satisfaction": sat.mean(),
            },
            batch_size=[],
        )
