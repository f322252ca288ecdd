"""A discrete MPPI: exponentially weighted refits of per-step categorical distributions."""

from __future__ import annotations

import torch

from .cem import CategoricalCEMPlanner

__all__ = ["CategoricalMPPIPlanner"]


class CategoricalMPPIPlanner(CategoricalCEMPlanner):
    """Like :class:`CategoricalCEMPlanner`, but the refit weights *every* candidate by
    ``softmax(temperature * (score - max) / spread)``, where ``spread`` is the robust scale (the
    interquartile range) of the iteration's scores, so the temperature is unit-free. (Not
    ``torchrl.modules.MPPIPlanner``, the continuous-action MPPI.)

    Keyword Args:
        temperature: inverse temperature of the weighting (higher: greedier).
        (others: see :class:`CategoricalCEMPlanner`)
    """

    def __init__(self, env, objective, *, temperature: float = 10.0, **kwargs):
        super().__init__(env, objective, **kwargs)
        self.temperature = float(temperature)

    def update(self, probs, seqs, scores):
        # nan and -inf stay -inf (nan_to_num would make -inf the lowest finite float, which the
        # interquartile spread then turns into a flat weighting of every feasible candidate)
        s = scores.nan_to_num(nan=float("-inf"), neginf=float("-inf"))
        finite = torch.isfinite(s)
        fill = torch.where(finite, s, torch.full_like(s, float("inf"))).amin(1, keepdim=True)
        s = torch.where(finite, s, fill - 1.0)  # -inf candidates weigh (almost) nothing
        q = torch.quantile(s, torch.tensor([0.25, 0.75], device=s.device), dim=1)
        spread = (q[1] - q[0]).clamp_min(1e-6)[:, None]
        w = torch.softmax(self.temperature * (s - s.amax(1, keepdim=True)) / spread, dim=1)  # [B, N]
        freq = torch.einsum("bn,bnhk->bhk", w, torch.nn.functional.one_hot(seqs, self.k).float())
        return (1 - self.alpha) * probs + self.alpha * freq
