"""Categorical cross-entropy method over skill sequences."""

from __future__ import annotations

import torch

from .base import SkillSequencePlanner, top_candidates

__all__ = ["CategoricalCEMPlanner"]


class CategoricalCEMPlanner(SkillSequencePlanner):
    """Per-step categorical distributions over skills, refitted to the elites.

    ``num_candidates`` is the total budget: each of the ``iterations`` draws
    ``num_candidates // iterations`` sequences from ``p[t, skill]`` (uniform at first, or
    concentrated on the shifted previous plan when warm-starting), scores them, and moves ``p``
    toward the elite frequencies: ``p <- (1 - alpha) p + alpha freq(elites)``, floored at
    ``min_prob``. The best sequence ever scored is returned.

    Keyword Args:
        iterations: refits.
        elite_frac: fraction of each iteration's candidates kept as elites.
        alpha: smoothing of the refit.
        min_prob: floor of every probability (keeps exploring).
        warm_prob: probability mass put on the previous plan's skills at warm start.
        (others: see :class:`SkillSequencePlanner`)
    """

    def __init__(self, env, objective, *, iterations: int = 5, elite_frac: float = 0.05, alpha: float = 0.7,
                 min_prob: float = 0.01, warm_prob: float = 0.5, **kwargs):
        super().__init__(env, objective, **kwargs)
        self.iterations, self.elite_frac, self.alpha = int(iterations), float(elite_frac), float(alpha)
        self.min_prob, self.warm_prob = float(min_prob), float(warm_prob)

    def initial_probs(self, B: int, H: int) -> torch.Tensor:
        p = torch.full((B, H, self.k), 1.0 / self.k, device=self.env.device)
        warm = self.warm_candidates(B, H)
        if warm is not None:
            hot = torch.nn.functional.one_hot(warm[:, 0], self.k).float()
            p = (1 - self.warm_prob) * p + self.warm_prob * hot
        return p

    def update(self, probs, seqs, scores):
        """The distribution update rule (CEM: elite frequencies)."""
        m = max(1, int(round(self.elite_frac * seqs.shape[1])))
        elites, _ = top_candidates(scores, seqs, m)
        freq = torch.nn.functional.one_hot(elites, self.k).float().mean(1)
        return (1 - self.alpha) * probs + self.alpha * freq

    def search(self, z0, H, prefix):
        B = z0.shape[0]
        n = max(1, self.num_candidates // self.iterations)
        probs = self.initial_probs(B, H)
        best_s = torch.full((B,), float("-inf"), device=self.env.device)
        best_q = torch.zeros(B, H, dtype=torch.long, device=self.env.device)
        evals = 0
        for it in range(self.iterations):
            flat = probs.reshape(B * H, self.k)
            seqs = torch.multinomial(flat, n, replacement=True, generator=self.generator)
            seqs = seqs.reshape(B, H, n).transpose(1, 2).contiguous()  # [B, n, H]
            if it == 0 and self.sticky > 0 and n > 1:
                seqs[:, n // 2 :] = self.sample_sticky(B, n - n // 2, H)
            if it == 0 and (warm := self.warm_candidates(B, H)) is not None:
                seqs[:, :1] = warm
            seqs[:, -1] = best_q if it > 0 else seqs[:, -1]  # re-score the incumbent (keeps it an elite)
            scores = self.score(z0, seqs, prefix)
            evals += n
            s, i = scores.nan_to_num(float("-inf")).max(1)
            better = s > best_s
            best_s = torch.where(better, s, best_s)
            best_q = torch.where(better[:, None], seqs[torch.arange(B, device=seqs.device), i], best_q)
            probs = self.update(probs, seqs, scores)
            probs = probs.clamp_min(self.min_prob)
            probs = probs / probs.sum(-1, keepdim=True)
        return best_q, best_s, evals
