"""Exhaustive search: every skill sequence, the exact optimum of the objective on the model."""

from __future__ import annotations

import torch

from .base import PlanningError, SkillSequencePlanner

__all__ = ["ExhaustivePlanner", "all_sequences"]


def all_sequences(k: int, H: int, device=None) -> torch.Tensor:
    """The ``k ** H`` sequences of ``H`` skills out of ``k``, ``[k ** H, H]``, in lexicographic order."""
    idx = torch.arange(k**H, device=device)
    powers = k ** torch.arange(H - 1, -1, -1, device=device)
    return (idx[:, None] // powers) % k


class ExhaustivePlanner(SkillSequencePlanner):
    """Scores all ``k ** H`` sequences (``num_candidates`` is ignored): where that is affordable
    (ManiSkill: 4 skills, 6 steps = 4,096 sequences) sampling can only do worse. With closed-loop
    planning the horizon shrinks, and so does the search.

    Keyword Args:
        max_sequences: refuse (``PlanningError``) a ``k ** H`` above this.

    Examples:
        >>> from torchrl_stl.envs import VFSWorldModelEnv
        >>> from torchrl_stl.modules import VFSDynamics
        >>> from torchrl_stl.modules.planners import ExhaustivePlanner, STLObjective
        >>> env = VFSWorldModelEnv(VFSDynamics(4, hidden=(32,)))
        >>> obj = STLObjective("F[0,3] (red > 0.9)", signals=("black", "red", "white", "yellow"))
        >>> ExhaustivePlanner(env, obj, horizon=3).plan(torch.full((4,), 0.3)).evaluations
        64
    """

    def __init__(self, env, objective, *, horizon: int = 6, max_sequences: int = 1_000_000, **kwargs):
        kwargs.pop("num_candidates", None)
        super().__init__(env, objective, horizon=horizon, num_candidates=1, **kwargs)
        self.max_sequences = int(max_sequences)
        if self.k ** self.horizon > self.max_sequences:
            raise PlanningError(f"{self.k} skills over {self.horizon} steps are {self.k ** self.horizon:,} sequences, "
                                f"more than max_sequences={self.max_sequences:,}; use rs / cem / mppi")

    def search(self, z0, H, prefix):
        B = z0.shape[0]
        seqs = all_sequences(self.k, H, device=z0.device).expand(B, -1, -1)
        scores = self.score(z0, seqs, prefix)
        best = scores.nan_to_num(float("-inf")).argmax(1)
        rows = torch.arange(B, device=seqs.device)
        return seqs[rows, best], scores[rows, best], seqs.shape[1]
