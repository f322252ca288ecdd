"""Small network pieces that the skills, the losses and the envs' observation layouts share (below
all of them, so that none imports another's package for them)."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["ACTIVATIONS", "with_goal_block"]

# activation name -> module class, for the skill networks and their learners
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU}


def with_goal_block(observation: torch.Tensor, goal_index: torch.Tensor, value: torch.Tensor, *, offset: int,
                    size: int) -> torch.Tensor:
    """``observation [B, D]`` with the block of each row's goal colour (``goal_index [B]``) set to
    ``value [B, w]`` (its first ``w <= size`` columns; the blocks of :class:`GoalConditioned`'s
    ``select = (offset, groups, size)``); a new tensor.

    Examples:
        >>> with_goal_block(torch.zeros(1, 5), torch.tensor([1]), torch.tensor([[7.0, 8.0]]), offset=1, size=2)
        tensor([[0., 0., 0., 7., 8.]])
    """
    cols = offset + goal_index[:, None] * size + torch.arange(value.shape[-1], device=observation.device)
    return observation.scatter(-1, cols, value)
