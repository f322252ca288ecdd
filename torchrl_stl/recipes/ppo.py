"""The PPO update the recipes share: epochs of shuffled minibatches over one collected batch."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from tensordict import TensorDictBase

__all__ = ["ppo_epochs"]


def ppo_epochs(loss_fn, optim: torch.optim.Optimizer, params: Iterable[torch.nn.Parameter], data: TensorDictBase, *,
               epochs: int, minibatch: int, max_grad_norm: float) -> TensorDictBase:
    """Runs ``epochs`` passes of shuffled ``minibatch``-sized steps of ``loss_fn`` (a PPO loss whose
    output has ``loss_objective``, ``loss_critic`` and ``loss_entropy``) over ``data`` (flattened;
    advantages already written); clips the gradient norm of ``params``.

    Returns:
        The mean over steps of the loss outputs (detached).
    """
    params = list(params)
    flat = data.reshape(-1)
    stats = []
    for _ in range(epochs):
        perm = torch.randperm(flat.shape[0])
        for i in range(0, flat.shape[0] - minibatch + 1, minibatch):
            losses = loss_fn(flat[perm[i : i + minibatch]])
            total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
            optim.zero_grad(set_to_none=True)
            total.backward()
            torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
            optim.step()
            stats.append(losses.detach())
    return torch.stack(stats).mean()
