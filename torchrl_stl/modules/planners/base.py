"""Skill-sequence planners over a VFS model env: the search is separate from the objective.

A planner draws candidate skill sequences, rolls them out in the model env (in chunks, under
``no_grad``, optionally in bfloat16), scores every whole predicted trajectory ``Z_0 .. Z_H`` with
an objective (STL robustness by default) and keeps the best. Random shooting, categorical CEM and
MPPI differ only in how they update their sampling distribution (:meth:`search`).
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.modules.planners import MPCPlannerBase

__all__ = ["SkillSequencePlanner", "Plan", "PlanningError"]


class PlanningError(ValueError):
    """A planning request that cannot be served (formula longer than the plan, wrong shapes...)."""


@dataclass
class Plan:
    """A planned skill sequence.

    Attributes:
        skills: ``[*B, H]`` the planned high-level actions: skill indices, or option indices when
            the model env's actions are options (what :class:`~torchrl_stl.envs.SkillEnv` executes).
        robustness: ``[*B]`` objective value of the predicted trajectory (with the prefix if any).
        trajectory: ``[*B, H + 1, k]`` predicted VFS from the current one.
        evaluations: candidate trajectories scored.
        time_s: wall time of the search.
    """

    skills: torch.Tensor
    robustness: torch.Tensor
    trajectory: torch.Tensor
    evaluations: int
    time_s: float

    def names(self, skill_names, index: int = 0) -> list[str]:
        seq = self.skills.reshape(-1, self.skills.shape[-1])[index]
        return [skill_names[i] for i in seq.tolist()]


class SkillSequencePlanner(MPCPlannerBase):
    """Base class: shared rollout, scoring, chunking, dtype, seeding and warm start.

    Args:
        env: a model env over the VFS (:class:`~torchrl_stl.envs.VFSWorldModelEnv`), not batch-locked.
        objective: ``traj [*, T, k] -> score [*]`` (e.g. :class:`STLObjective`); higher is better.

    Keyword Args:
        choices: the actions the search may pick, as indices into the model env's actions:
            ``[m]`` for every batch row, or ``[B, m]`` per row (e.g. for each goal, the option whose
            avoid set a formula implies); ``None``: every action. The search runs over the ``m``
            choices (``self.k``); plans are returned as action indices.
        horizon: high-level steps planned (the paper: 24).
        num_candidates: sequences scored per plan (split over iterations by CEM / MPPI).
        chunk_size: candidates rolled out at once (bounds memory).
        dtype: ``None`` (float32) or ``torch.bfloat16`` (autocast of the model).
        seed: seed of the planner's generator.
        warm_start: seed the search with the previous plan shifted by one step (same batch shape).
        sticky: with ``> 0``, half of the uniformly drawn candidates are sticky sequences that
            repeat their previous choice with this probability per step (:meth:`sample_sticky`).
        switch_penalty: subtracted from a candidate's score per change of action along it: a
            tie-break for the plateaus of hard robustness (many plans satisfy a formula equally)
            toward plans that make fewer journeys, each of which risks an avoid contact between
            the VFS samples. Keep it small against the robustness margins (e.g. 1e-3); the plan's
            reported robustness is the objective alone.
        vfs_key: the VFS key, read by :meth:`forward` and in the model env's observations.
        action_key: the key :meth:`forward` writes the action to (its ``out_keys``); the rollout
            writes the model env's own action key (``env.action_key``), which the env reads.
    """

    def __init__(self, env, objective, *, horizon: int = 24, num_candidates: int = 10_000, chunk_size: int = 10_000,
                 dtype: torch.dtype | None = None, seed: int = 0, warm_start: bool = True,
                 vfs_key: str = "vfs", action_key: str = "action", choices: torch.Tensor | None = None,
                 switch_penalty: float = 0.0, sticky: float = 0.0):
        super().__init__(env, action_key=action_key)
        # stored here: MPCPlannerBase keeps only out_keys, and a missing attribute would be the env's
        self.action_key = action_key
        if horizon < 1:
            raise PlanningError(f"horizon must be >= 1, got {horizon}")
        self._store_objective(objective)
        self.horizon = int(horizon)
        self.num_candidates, self.chunk_size = int(num_candidates), int(chunk_size)
        self.dtype, self.warm_start, self.vfs_key = dtype, warm_start, vfs_key
        self.switch_penalty, self.sticky = float(switch_penalty), float(sticky)
        if not 0.0 <= self.sticky < 1.0:
            raise PlanningError(f"sticky must be in [0, 1), got {sticky}")
        self.n_actions = env.action_spec.shape[-1]
        self.vfs_dim = env.observation_spec[vfs_key].shape[-1]
        self.set_choices(choices)
        self.generator = torch.Generator(device=env.device)
        self.generator.manual_seed(int(seed))
        self._previous: torch.Tensor | None = None
        self._check_horizon(self.horizon)

    # ----- checks -------------------------------------------------------------------------------
    def _check_horizon(self, steps: int) -> None:
        need = getattr(self.objective, "horizon", 0)
        # unbounded operators are fine: their windows are clipped at the end of the plan; a pending
        # objective (receding horizon) scores what is due within the plan, whatever the formula's length
        if getattr(self.objective, "pending", False):
            return
        if need is not None and not math.isinf(need) and need > steps:
            raise PlanningError(
                f"the objective needs {need} high-level steps ({self.objective}), the plan covers {steps}; "
                f"raise the planning horizon or shorten the formula's intervals")

    def reset(self) -> None:
        """Forgets the previous plan (warm start)."""
        self._previous = None

    def set_objective(self, objective, *, choices: torch.Tensor | None = None) -> None:
        """Plans from now on for ``objective`` over ``choices`` (see the class docstring); forgets
        the previous plan. What the evaluate recipe calls on a ready planner before every batch.

        Args:
            objective: ``traj [*, T, k] -> score [*]``; its ``horizon`` is checked against the planner's.
            choices: ``[m]`` or ``[B, m]`` action indices, or ``None`` (every action).
        """
        self._store_objective(objective)
        self._check_horizon(self.horizon)
        self.set_choices(choices)

    def _store_objective(self, objective) -> None:
        # a plain attribute, not a child module: objectives may be modules (the STL scoring core) or
        # plain callables, and one replaces the other in set_objective
        self._modules.pop("objective", None)
        object.__setattr__(self, "objective", objective)

    def set_choices(self, choices: torch.Tensor | None) -> None:
        """Restricts the search to ``choices`` (see the class docstring); ``None``: every action."""
        if choices is not None:
            choices = torch.as_tensor(choices, dtype=torch.long, device=self.env.device)
            if choices.dim() not in (1, 2) or choices.shape[-1] < 1:
                raise PlanningError(f"choices must be [m] or [B, m] action indices, got shape {tuple(choices.shape)}")
            if bool(((choices < 0) | (choices >= self.n_actions)).any()):
                raise PlanningError(f"choices must be action indices in [0, {self.n_actions})")
        self.choices = choices
        self.k = self.n_actions if choices is None else int(choices.shape[-1])
        self._previous = None

    def to_actions(self, seqs: torch.Tensor) -> torch.Tensor:
        """Choice indices ``[B, N, H]`` (or ``[B, H]``) -> action indices of the model env."""
        if self.choices is None:
            return seqs
        ch = self.choices if self.choices.dim() == 2 else self.choices.expand(seqs.shape[0], -1)
        if ch.shape[0] != seqs.shape[0]:
            raise PlanningError(f"choices are given for {ch.shape[0]} batch rows, the plan has {seqs.shape[0]}")
        flat = seqs.reshape(seqs.shape[0], -1)
        return ch.gather(1, flat).reshape(seqs.shape)

    # ----- rollout and scoring ------------------------------------------------------------------
    @torch.no_grad()
    def rollout(self, z0: torch.Tensor, seqs: torch.Tensor) -> torch.Tensor:
        """Predicted trajectories: ``z0 [B, k]``, ``seqs [B, N, H]`` (choice indices) -> ``[B, N, H + 1, k]``
        (float32)."""
        actions = self.to_actions(seqs)
        return self.rollout_actions(z0, lambda t: torch.nn.functional.one_hot(actions[..., t], self.n_actions),
                                    seqs.shape)

    def rollout_actions(self, z0: torch.Tensor, action_at, shape) -> torch.Tensor:
        """The model env's rollout from ``z0 [B, k]`` for the actions ``action_at(t) [B, N, n]``
        (one-hot, or relaxed: any weights over the ``n`` actions), ``shape = (B, N, H)``:
        ``[B, N, H + 1, k]`` (float32). Differentiable where grad mode is on (the gradient planner)."""
        B, N, H = shape
        td = self.env.reset(TensorDict({self.vfs_key: z0[:, None].expand(B, N, self.vfs_dim).contiguous()}, [B, N]))
        traj = [td[self.vfs_key]]
        ctx = torch.autocast(z0.device.type, dtype=self.dtype) if self.dtype is not None else contextlib.nullcontext()
        with ctx:
            for t in range(H):
                td[self.env.action_key] = action_at(t)
                td = self.env.step(td)["next"]
                traj.append(td[self.vfs_key])
        return torch.stack(traj, -2).float()

    @torch.no_grad()
    def score(self, z0: torch.Tensor, seqs: torch.Tensor, prefix: torch.Tensor | None = None):
        """Objective of every candidate, in chunks: ``[B, N]`` (and the trajectories of the best)."""
        B, N, H = seqs.shape
        scores = torch.empty(B, N, device=self.env.device)
        for i in range(0, N, self.chunk_size):
            traj = self.rollout(z0, seqs[:, i : i + self.chunk_size])
            scores[:, i : i + self.chunk_size] = self.objective(self._with_prefix(traj, prefix))
        if self.switch_penalty:
            scores -= self.switch_penalty * self.switches(seqs)
        return scores

    def switches(self, seqs: torch.Tensor) -> torch.Tensor:
        """``[B, N, H] -> [B, N]``: how often a sequence changes its action (the number of new journeys)."""
        actions = self.to_actions(seqs)
        return (actions[..., 1:] != actions[..., :-1]).sum(-1).to(torch.float32)

    @staticmethod
    def _with_prefix(traj: torch.Tensor, prefix: torch.Tensor | None) -> torch.Tensor:
        # prefix [B, P, k] ends with the current VFS, which is traj[..., 0, :]
        if prefix is None or prefix.shape[-2] <= 1:
            return traj
        B, N, _, k = traj.shape
        pre = prefix[:, None, :-1].expand(B, N, prefix.shape[-2] - 1, k)
        return torch.cat([pre.to(traj.dtype), traj], -2)

    def sample_uniform(self, B: int, N: int, H: int) -> torch.Tensor:
        """``[B, N, H]`` uniform choices; with ``sticky > 0`` the second half of the candidates
        are sticky sequences (:meth:`sample_sticky`)."""
        seqs = torch.randint(self.k, (B, N, H), generator=self.generator, device=self.env.device)
        if self.sticky > 0 and N > 1:
            seqs[:, N // 2 :] = self.sample_sticky(B, N - N // 2, H)
        return seqs

    def sample_sticky(self, B: int, N: int, H: int) -> torch.Tensor:
        """``[B, N, H]`` sequences that keep their previous choice with probability ``sticky`` at
        every step (else draw uniformly): few, long segments, as the plans that make few journeys."""
        fresh = torch.randint(self.k, (B, N, H), generator=self.generator, device=self.env.device)
        keep = torch.rand((B, N, H), generator=self.generator, device=self.env.device) < self.sticky
        keep[..., 0] = False
        # index of the last fresh draw at or before each step
        steps = torch.arange(H, device=self.env.device).expand(B, N, H)
        last = torch.where(keep, torch.zeros_like(steps), steps).cummax(-1).values
        return fresh.gather(-1, last)

    def warm_candidates(self, B: int, H: int) -> torch.Tensor | None:
        """The previous plan shifted by one step (last step repeated), ``[B, 1, H]``, if usable."""
        prev = self._previous
        if not self.warm_start or prev is None or prev.shape[0] != B or prev.shape[1] < 2:
            return None
        shifted = torch.cat([prev[:, 1:], prev[:, -1:]], 1)
        if shifted.shape[1] >= H:
            shifted = shifted[:, :H]
        else:
            shifted = torch.cat([shifted, shifted[:, -1:].expand(B, H - shifted.shape[1])], 1)
        return shifted[:, None]

    # ----- the search (subclasses) --------------------------------------------------------------
    def search(self, z0: torch.Tensor, H: int, prefix: torch.Tensor | None):
        """Returns ``(best_seqs [B, H], best_scores [B], evaluations)``."""
        raise NotImplementedError

    # ----- public API ---------------------------------------------------------------------------
    @torch.no_grad()
    def plan(self, vfs: torch.Tensor | TensorDictBase, *, prefix: torch.Tensor | None = None,
             horizon: int | None = None) -> Plan:
        """Plans from the current VFS.

        Args:
            vfs: ``[*B, k]`` current VFS (or a tensordict holding it under ``vfs_key``).
            prefix: ``[*B, P, k]`` realised VFS so far, ending with the current one (closed loop):
                the objective scores ``prefix + predicted suffix``.
            horizon: steps to plan (default: the planner's; closed loop shrinks it).

        Returns:
            A :class:`Plan`.
        """
        z0 = vfs.get(self.vfs_key) if isinstance(vfs, TensorDictBase) else vfs
        if z0.shape[-1] != self.vfs_dim:
            raise PlanningError(f"vfs has {z0.shape[-1]} entries, the model has k = {self.vfs_dim} skills")
        batch = z0.shape[:-1]
        z0 = z0.reshape(-1, self.vfs_dim).float().to(self.env.device)
        H = self.horizon if horizon is None else int(horizon)
        P = 0
        if prefix is not None:
            prefix = prefix.reshape(-1, prefix.shape[-2], self.vfs_dim).float().to(self.env.device)
            P = prefix.shape[-2] - 1
        self._check_horizon(H + P)
        t0 = time.perf_counter()
        seqs, scores, evals = self.search(z0, H, prefix)
        traj = self.rollout(z0, seqs[:, None])[:, 0]
        if self.switch_penalty:  # report the objective itself, without the tie-break
            scores = self.objective(self._with_prefix(traj[:, None], prefix))[:, 0]
        self._previous = seqs.clone()
        return Plan(skills=self.to_actions(seqs).reshape(*batch, H), robustness=scores.reshape(batch),
                    trajectory=traj.reshape(*batch, H + 1, self.vfs_dim), evaluations=evals,
                    time_s=time.perf_counter() - t0)

    def planning(self, tensordict: TensorDictBase) -> torch.Tensor:
        """MPCPlannerBase hook: the first skill of a full-horizon plan, one-hot ``[*B, k]``."""
        plan = self.plan(tensordict)
        return torch.nn.functional.one_hot(plan.skills[..., 0], self.n_actions)


def top_candidates(scores: torch.Tensor, seqs: torch.Tensor, m: int):
    """The ``m`` best sequences per batch row: ``([B, m, H], [B, m])``."""
    s, idx = scores.nan_to_num(-math.inf).topk(m, dim=1)
    return seqs.gather(1, idx[..., None].expand(-1, -1, seqs.shape[-1])), s
