"""Random shooting (the paper's Algorithm 1): uniform skill sequences, keep the best."""

from __future__ import annotations

import torch

from .base import SkillSequencePlanner

__all__ = ["RandomShootingPlanner"]


class RandomShootingPlanner(SkillSequencePlanner):
    """``num_candidates`` uniformly random skill sequences (plus the shifted previous plan when
    warm-starting), scored by the objective; the best one is the plan.

    Examples:
        >>> from torchrl_stl.envs import VFSWorldModelEnv
        >>> from torchrl_stl.modules import VFSDynamics
        >>> from torchrl_stl.modules.planners import RandomShootingPlanner, STLObjective
        >>> env = VFSWorldModelEnv(VFSDynamics(4, hidden=(32,)))
        >>> obj = STLObjective("F[0,3] (red > 0.9)", signals=("black", "red", "white", "yellow"))
        >>> planner = RandomShootingPlanner(env, obj, horizon=4, num_candidates=256)
        >>> plan = planner.plan(torch.full((4,), 0.3))
        >>> plan.skills.shape, plan.trajectory.shape
        (torch.Size([4]), torch.Size([5, 4]))
    """

    def search(self, z0, H, prefix):
        B = z0.shape[0]
        seqs = self.sample_uniform(B, self.num_candidates, H)
        warm = self.warm_candidates(B, H)
        if warm is not None:
            seqs[:, :1] = warm
        scores = self.score(z0, seqs, prefix)
        best = scores.nan_to_num(float("-inf")).argmax(1)
        rows = torch.arange(B, device=seqs.device)
        return seqs[rows, best], scores[rows, best], seqs.shape[1]
