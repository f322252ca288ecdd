"""Spec helpers shared by the envs."""

from __future__ import annotations

import torch
from torchrl.data import Categorical, Composite

__all__ = ["done_spec"]


def done_spec(batch, device) -> Composite:
    """``done`` / ``terminated`` / ``truncated``, each bool ``[*batch, 1]``."""
    batch = torch.Size(batch)
    flag = Categorical(2, shape=(*batch, 1), dtype=torch.bool, device=device)
    return Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=batch, device=device)
