"""A gradient planner: relaxed skill sequences, optimised through the differentiable VFS dynamics."""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDict

from ...objectives import STLRobustnessLoss
from ...stl import STLRobustnessModule
from .base import PlanningError, SkillSequencePlanner

__all__ = ["GradientPlanner"]


class GradientPlanner(SkillSequencePlanner):
    """Optimises relaxed skill sequences by gradient ascent on the smooth STL robustness.

    Every batch row keeps ``restarts`` relaxed plans: logits ``[H, m]`` over the ``m`` choices at
    each step, whose softmax (optionally with Gumbel noise, optionally straight-through) weighs the
    one-hot actions. The weights are rolled out through the model env (the differentiable
    :class:`~torchrl_stl.modules.VFSDynamics`: it reads an action as ``action @ features``, so a
    mixture of actions is a mixture of their features), scored by :class:`~torchrl_stl.objectives.STLRobustnessLoss`
    with ``margin=None`` (the smooth robustness of the objective's formula and channel binding), and
    the logits take ``steps`` Adam steps. Every ``eval_every`` steps (and before the first) each
    restart is discretised (the argmax skill per step) and re-scored by the planner's own objective
    (hard robustness, minus the switch penalty); the best discrete sequence ever scored is the plan.

    The objective must be an STL scoring core (:class:`~torchrl_stl.stl.STLRobustnessModule`:
    :class:`~torchrl_stl.modules.planners.STLObjective`, :class:`~torchrl_stl.tasks.RoleSTLObjective`):
    the smooth semantics come from its formula. ``num_candidates`` is the budget in candidates of
    the sampling planners: a relaxed rollout (a forward and a backward pass through the model)
    counts as ``rollout_cost`` of them, so ``restarts = num_candidates // (steps * rollout_cost)``
    unless ``restarts`` is given. With ``straight_through`` every step's rollout is of the one-hot
    sequences, so they are re-scored from it at every step at no extra cost.

    Keyword Args:
        steps: Adam steps.
        restarts: relaxed plans per batch row (``None``: from ``num_candidates``, at least 1).
        rollout_cost: candidates a relaxed rollout counts for against ``num_candidates``.
        lr: Adam's learning rate on the logits.
        temperature: inverse temperature of the smooth robustness.
        approx: the smooth semantics, ``"logsumexp"`` or ``"softmax"``.
        relax_temperature: softmax temperature of the logits (lower: closer to one-hot).
        gumbel: add fresh Gumbel noise to the logits at every step (the Gumbel-softmax relaxation).
        straight_through: roll out the one-hot argmax of the relaxed weights, with the gradient of
            the weights (the model only ever sees the one-hot actions it was trained on).
        init_std: standard deviation of the random initial logits.
        init_scale: logit given to the skills of the sequences some restarts start from: the
            shifted previous plan (warm start) and, with ``sticky > 0``, sticky sequences for half
            of the restarts (:meth:`~SkillSequencePlanner.sample_sticky`).
        eval_every: discretise and re-score every this many steps.
        switch_penalty: as in :class:`SkillSequencePlanner` (the re-score), and times the expected
            number of switches of the relaxed plan in the loss.
        (others: see :class:`SkillSequencePlanner`)

    Examples:
        >>> from torchrl_stl.envs import VFSWorldModelEnv
        >>> from torchrl_stl.modules import VFSDynamics
        >>> from torchrl_stl.modules.planners import GradientPlanner, STLObjective
        >>> env = VFSWorldModelEnv(VFSDynamics(4, hidden=(32,)))
        >>> obj = STLObjective("F[0,3] (red > 0.9)", signals=("black", "red", "white", "yellow"))
        >>> plan = GradientPlanner(env, obj, horizon=4, steps=5, restarts=8).plan(torch.full((4,), 0.3))
        >>> plan.skills.shape, plan.evaluations
        (torch.Size([4]), 48)
    """

    def __init__(self, env, objective, *, steps: int = 10, restarts: int | None = None, rollout_cost: float = 4.0,
                 lr: float = 0.3, temperature: float = 20.0, approx: Literal["logsumexp", "softmax"] = "logsumexp",
                 relax_temperature: float = 1.0, gumbel: bool = False, straight_through: bool = True,
                 init_std: float = 1.0, init_scale: float = 3.0, eval_every: int = 1, **kwargs):
        super().__init__(env, objective, **kwargs)
        if int(steps) < 1:
            raise PlanningError(f"steps must be >= 1, got {steps}")
        if restarts is not None and int(restarts) < 1:
            raise PlanningError(f"restarts must be >= 1, got {restarts}")
        if int(eval_every) < 1:
            raise PlanningError(f"eval_every must be >= 1, got {eval_every}")
        for name, val in (("lr", lr), ("temperature", temperature), ("relax_temperature", relax_temperature),
                          ("rollout_cost", rollout_cost)):
            if not float(val) > 0:
                raise PlanningError(f"{name} must be > 0, got {val}")
        if not float(init_std) >= 0:
            raise PlanningError(f"init_std must be >= 0, got {init_std}")
        if approx not in ("logsumexp", "softmax"):
            raise PlanningError(f"approx must be 'logsumexp' or 'softmax' (a smooth robustness), got {approx!r}")
        self.steps, self.lr, self.temperature, self.approx = int(steps), float(lr), float(temperature), approx
        self.rollout_cost = float(rollout_cost)
        self.restarts = (max(1, int(self.num_candidates // (self.steps * self.rollout_cost))) if restarts is None
                         else int(restarts))
        self.relax_temperature, self.gumbel = float(relax_temperature), bool(gumbel)
        self.straight_through = bool(straight_through)
        self.init_std, self.init_scale, self.eval_every = float(init_std), float(init_scale), int(eval_every)
        self._build_loss()

    def set_objective(self, objective, *, choices: torch.Tensor | None = None) -> None:
        super().set_objective(objective, choices=choices)
        self._build_loss()

    def _build_loss(self) -> None:
        if not isinstance(self.objective, STLRobustnessModule):
            raise PlanningError(
                f"the gradient planner needs an STL objective (an STLRobustnessModule such as STLObjective or "
                f"RoleSTLObjective) for its smooth robustness, got {type(self.objective).__name__}")
        self.loss_module = STLRobustnessLoss(self.objective, margin=None, approx=self.approx,
                                             temperature=self.temperature, reduction="none")
        self.loss_module.set_keys(signal=self.vfs_key)

    # ----- the relaxation -----------------------------------------------------------------------
    def choice_actions(self, B: int) -> torch.Tensor:
        """``[B, 1, m, n]``: the one-hot model-env action of each choice (relaxed weights
        ``[B, R, H, m] @`` this are actions ``[B, R, H, n]``)."""
        idx = torch.arange(self.k, device=self.env.device).expand(B, self.k)
        return torch.nn.functional.one_hot(self.to_actions(idx), self.n_actions).float()[:, None]

    def initial_logits(self, B: int, R: int, H: int) -> torch.Tensor:
        """``[B, R, H, m]``: random logits; the warm start (restart 0) and, with ``sticky``, the
        second half of the restarts start from a sequence (logit ``init_scale`` on its skills)."""
        dev = self.env.device
        logits = self.init_std * torch.randn((B, R, H, self.k), generator=self.generator, device=dev)
        if self.sticky > 0 and R > 1:
            seqs = self.sample_sticky(B, R - R // 2, H)
            logits[:, R // 2 :] += self.init_scale * torch.nn.functional.one_hot(seqs, self.k)
        warm = self.warm_candidates(B, H)
        if warm is not None:
            logits[:, :1] = self.init_scale * torch.nn.functional.one_hot(warm, self.k)
        return logits

    def relax(self, logits: torch.Tensor) -> torch.Tensor:
        """Logits ``[B, R, H, m]`` -> weights over the choices (each step's sum to 1)."""
        if self.gumbel:
            u = torch.rand(logits.shape, generator=self.generator, device=logits.device).clamp_(1e-10, 1 - 1e-7)
            logits = logits - torch.log(-torch.log(u))
        w = torch.softmax(logits / self.relax_temperature, -1)
        if self.straight_through:
            hot = torch.nn.functional.one_hot(w.argmax(-1), self.k).to(w.dtype)
            w = hot - w.detach() + w
        return w

    @staticmethod
    def expected_switches(w: torch.Tensor) -> torch.Tensor:
        """``[B, R, H, m] -> [B, R]``: expected changes of choice along independent steps."""
        return (1 - (w[..., 1:, :] * w[..., :-1, :]).sum(-1)).sum(-1)

    # ----- the search ---------------------------------------------------------------------------
    def search(self, z0, H, prefix):
        B, R = z0.shape[0], self.restarts
        rows = torch.arange(B, device=z0.device)
        hot = self.choice_actions(B)
        logits = self.initial_logits(B, R, H).requires_grad_(True)
        opt = torch.optim.Adam([logits], lr=self.lr)
        best_s = torch.full((B,), float("-inf"), device=z0.device)
        best_q = torch.zeros(B, H, dtype=torch.long, device=z0.device)
        evals = 0

        def keep_best(seqs, scores):
            nonlocal best_s, best_q
            s, i = scores.nan_to_num(float("-inf")).max(1)
            better = s > best_s
            best_s = torch.where(better, s, best_s)
            best_q = torch.where(better[:, None], seqs[rows, i], best_q)

        key = self.loss_module.tensor_keys.signal
        for step in range(self.steps + 1):
            if not self.straight_through and step % self.eval_every == 0 or step == self.steps:
                seqs = logits.detach().argmax(-1)  # [B, R, H]: discretised
                keep_best(seqs, self.score(z0, seqs, prefix))
                evals += R
            if step == self.steps:
                break
            with torch.enable_grad():
                w = self.relax(logits)
                act = w @ hot  # [B, R, H, n]
                traj = self._with_prefix(self.rollout_actions(z0, lambda t, a=act: a[:, :, t], (B, R, H)), prefix)
                loss = self.loss_module(TensorDict({key: traj}, [B, R]))["loss_stl"]
                if self.switch_penalty:
                    loss = loss + self.switch_penalty * self.expected_switches(w)
                opt.zero_grad(set_to_none=True)
                loss.nan_to_num(0.0, 0.0, 0.0).sum().backward()
            opt.step()
            evals += R
            if self.straight_through:  # the rollout was of the one-hot argmax sequences: score them as they are
                seqs = w.detach().argmax(-1)
                scores = self.objective(traj.detach())
                if self.switch_penalty:
                    scores = scores - self.switch_penalty * self.switches(seqs)
                keep_best(seqs, scores)
        # the plan's score: the hard objective on its own rollout
        return best_q, self.score(z0, best_q[:, None], prefix)[:, 0], evals
