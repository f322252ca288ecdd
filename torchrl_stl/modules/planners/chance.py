"""The most likely plan: every sequence scored by its chance of satisfying the formula.

A planner on a mean model maximises the robustness of the *mean* predicted trajectory. Where an
option's outcome is two-valued (a push lands or misses), the mean plan is not the likeliest one: a
sure option that ends at 0.88 beats, on the mean, one that reaches 1 four times out of five and
0 otherwise, under a reach threshold of 0.9 it never meets. The :class:`ChancePlanner` scores
every sequence (as :class:`~torchrl_stl.modules.planners.ExhaustivePlanner` does) by its chance
under the dynamics' held-out errors (:class:`~torchrl_stl.modules.DynamicsErrors`), in two rounds
so that noise does not pick the winner: all sequences with ``screen_samples`` sampled trajectories
each (grown as a tree, sequences with a common beginning sharing its draws), then the
``finalists`` best again with ``samples``; among the finalists within one standard error of the
best chance the one whose mean trajectory is most robust wins (the plan reports that
robustness, as every planner does; :attr:`ChancePlanner.last_chance` holds the chance). It is
the default planner (``"auto"``, :func:`~torchrl_stl.modules.planners.choose_planner`) wherever
the dynamics carry held-out errors and every sequence can be scored.
"""

from __future__ import annotations

import torch

from ...seeding import derive_seed
from .base import PlanningError
from .exhaustive import ExhaustivePlanner, all_sequences

__all__ = ["ChancePlanner", "check_chance_setup"]


CHANCE_MAX_SEQUENCES = 20_000  # the most sequences the chance planner scores unless told more
_NEEDS_ERRORS = ("needs dynamics with held-out errors (errors.pt beside the model: train-dynamics saves them, "
                 "evaluate-dynamics --save-errors adds them)")


def check_chance_setup(dynamics, n_choices: int, horizon: int) -> None:
    """Raises ``PlanningError`` (one line) where :class:`ChancePlanner` cannot plan a setup: the
    dynamics carry no held-out errors, or ``n_choices ** horizon`` is above
    :data:`CHANCE_MAX_SEQUENCES`; checked while a setup resolves, before any env is built."""
    if getattr(dynamics, "errors", None) is None:
        raise PlanningError(f"--planner chance {_NEEDS_ERRORS}")
    n = int(n_choices) ** int(horizon)
    if n > CHANCE_MAX_SEQUENCES:
        raise PlanningError(f"--planner chance scores every sequence: {n_choices} options over {horizon} steps are "
                            f"{n:,}, more than {CHANCE_MAX_SEQUENCES:,}; use cem (or a shorter --horizon)")


class ChancePlanner(ExhaustivePlanner):
    """Exhaustive search for the sequence most likely to satisfy the objective.

    Two rounds: every sequence's chance from ``screen_samples`` sampled trajectories (grown as a
    tree, :meth:`screen`), then the ``finalists`` best (ties going to fewer switches, then to the
    mean prediction's robustness) again from ``samples`` each. The plan is the finalist with the
    highest chance; finalists within one standard error and one sample of it are ties, which go
    to the fewest switches (new journeys, whose risk the one-step errors understate), then to the
    robustness.

    Keyword Args:
        screen_samples: sampled trajectories per sequence in the first round.
        finalists: sequences scored again in the second round.
        samples: sampled trajectories per finalist.
        seed: the sampled trajectories' seed (the screen's tree and each chunk of the finalists'
            trajectories draw from their own child of it, :func:`~torchrl_stl.seeding.derive_seed`);
            any integer in ``[0, 2**64 - 1]``.
        max_sequences, and the rest: as :class:`~torchrl_stl.modules.planners.ExhaustivePlanner`.

    Raises:
        PlanningError: the model env's dynamics have no held-out errors.
    """

    def __init__(self, env, objective, *, horizon: int = 6, screen_samples: int = 32, finalists: int = 32,
                 samples: int = 1024, max_sequences: int = CHANCE_MAX_SEQUENCES, seed: int = 0, **kwargs):
        super().__init__(env, objective, horizon=horizon, max_sequences=max_sequences, seed=seed, **kwargs)
        self.dynamics = env.dynamics
        if getattr(self.dynamics, "errors", None) is None:
            raise PlanningError(f"the chance planner {_NEEDS_ERRORS}")
        self.screen_samples, self.finalists, self.samples = int(screen_samples), int(finalists), int(samples)
        self.seed = int(seed)
        self._calls = 0

    def chance(self, z0: torch.Tensor, seqs: torch.Tensor, prefix: torch.Tensor | None, samples: int) -> torch.Tensor:
        """``[B, N]``: the share of ``samples`` sampled trajectories of each sequence ``seqs [B, N, H]``
        (choice indices) from ``z0 [B, k]`` that satisfy the objective (after the prefix, if any)."""
        B, N, H = seqs.shape
        k = z0.shape[-1]
        actions = self.to_actions(seqs)  # [B, N, H]
        out = torch.empty(B, N, device=z0.device)
        per = max(1, self.chunk_size // max(1, samples * B))  # sequences per chunk, for every row at once
        for i in range(0, N, per):
            n = min(per, N - i)
            self._calls += 1
            start = z0[:, None].expand(B, n, k).reshape(B * n, k)
            traj = self.dynamics.errors.rollouts(self.dynamics, start, actions[:, i : i + n].reshape(B * n, H),
                                                 samples=samples, seed=derive_seed(self.seed, "chance", self._calls))
            traj = traj.to(z0.device).reshape(B, n * samples, H + 1, k)  # row b's candidates stay in row b
            score = self.objective(self._with_prefix(traj, prefix))  # [B, n * samples]
            out[:, i : i + n] = (score > 0).float().reshape(B, n, samples).mean(-1)
        return out

    def screen(self, z0: torch.Tensor, H: int, prefix: torch.Tensor | None, samples: int) -> torch.Tensor:
        """``[B, k ** H]``: :meth:`chance` of every sequence (in the order of
        :func:`~torchrl_stl.modules.planners.all_sequences`), the sampled trajectories grown as a
        tree (:meth:`~torchrl_stl.modules.DynamicsErrors.tree_rollouts`: sequences with a common
        beginning share its draws)."""
        B, k = z0.shape
        options = self.to_actions(torch.arange(self.k, device=z0.device).expand(B, 1, -1))[:, 0]  # [B, m]
        self._calls += 1
        errors = self.dynamics.errors
        levels = errors.tree_levels(self.dynamics, z0, options, H, samples=samples,
                                    seed=derive_seed(self.seed, "screen", self._calls))
        N = levels[-1].shape[1]
        out = torch.empty(B, N, device=z0.device)
        per = max(1, self.chunk_size // max(1, samples * B))  # sequences scored at once, for every row
        for i in range(0, N, per):
            n = min(per, N - i)
            traj = errors.tree_trajectories(levels, i, i + n).to(z0.device)  # [B, n, samples, H + 1, k]
            score = self.objective(self._with_prefix(traj.reshape(B, n * samples, H + 1, k), prefix))
            out[:, i : i + n] = (score > 0).float().reshape(B, n, samples).mean(-1)
        return out

    def search(self, z0, H, prefix):
        B = z0.shape[0]
        seqs = all_sequences(self.k, H, device=z0.device).expand(B, -1, -1)
        robust = self.score(z0, seqs, prefix)
        chance = self.screen(z0, H, prefix, self.screen_samples)
        switches = self.switches(seqs)  # [B, N]: new journeys within the sequence
        m = min(self.finalists, seqs.shape[1])
        # the screen's ties (its chances are multiples of 1 / screen_samples) go to the fewer journeys,
        # then to the mean's robustness, so that the plain plans reach the second round
        key = chance - 1e-3 * switches / max(1, H) + 1e-4 * torch.sigmoid(robust)
        top = key.topk(m, dim=1).indices  # [B, m]
        final_seqs = seqs.gather(1, top[..., None].expand(-1, -1, H))
        final = self.chance(z0, final_seqs, prefix, self.samples)
        # statistical ties (within a standard error of the best chance, and one sample) go to the fewest
        # journeys, then to the mean's robustness: each journey is a push or drive whose risk the
        # one-step errors understate (they are drawn independently of the steps before)
        lead = final.max(1, keepdim=True).values
        tol = (lead * (1 - lead) / self.samples).sqrt() + 1.0 / self.samples
        tied = final >= lead - tol
        final_robust = robust.gather(1, top)
        plain = final_robust - 1e3 * switches.gather(1, top)  # fewest switches first, robustness among them
        best = plain.masked_fill(~tied, float("-inf")).argmax(1)
        rows = torch.arange(B, device=z0.device)
        self.last_chance = final[rows, best]
        evaluations = seqs.shape[1] * (1 + self.screen_samples) + m * self.samples
        return final_seqs[rows, best], final_robust[rows, best], evaluations
