"""Running plans in the real (low-level) environment: open loop (the paper) and closed loop."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields, replace

import torch

from .modules.planners import check_planner

__all__ = ["EpisodeBatch", "run_episodes"]


@dataclass
class EpisodeBatch:
    """What happened in a batch of executed episodes.

    Attributes:
        skills: ``[B, H]`` executed option indices.
        vfs: ``[B, H + 1, k]`` realised VFS at the high-level steps.
        predicted_vfs: ``[B, H + 1, k]`` the first plan's predicted VFS trajectory.
        predicted_robustness: ``[B]`` objective of the first plan.
        regions: ``[B, H * tau + 1, k]`` the env contract's region signal at every low-level step
            (start included; sample index = low-level step), in the skills' order, positive where
            the region of that skill's goal holds: the physical trace of
            :func:`torchrl_stl.metrics.task_success`.
        position: ``[B, H * tau + 1, 2]`` the contract's 2-D position at the same steps, or ``None``
            where it has none (pictures only).
        layout: the contract's ``layout`` at the start (a dict of ``[B, ...]`` tensors, for
            pictures), or ``None``.
        plan_time_s: ``[n_plans]`` wall time of every planning call (each covers the whole batch).
        evaluations: candidate trajectories scored per episode.
        planned_skills: ``[B, H]`` the first plan's actions (open loop: the executed ones), the
            plan ``predicted_vfs`` and ``predicted_robustness`` are of.
        verdict_step: the high-level step the verdict plan was made at: 0 (the first plan), or
            under a receding horizon the first step whose plan reaches the episode's end; then
            ``predicted_vfs`` / ``planned_skills`` are the realised / executed prefix up to it
            followed by that plan, and ``predicted_robustness`` is that plan's score on the
            whole formula.
    """

    skills: torch.Tensor
    vfs: torch.Tensor
    predicted_vfs: torch.Tensor
    predicted_robustness: torch.Tensor
    regions: torch.Tensor
    position: torch.Tensor | None = None
    layout: dict | None = None
    plan_time_s: list = field(default_factory=list)
    evaluations: int = 0
    planned_skills: torch.Tensor | None = None
    verdict_step: int = 0

    def to(self, device) -> "EpisodeBatch":
        """The same batch with every tensor on ``device`` (itself where they are there already)."""
        moved = {f.name: getattr(self, f.name).to(device) for f in fields(self)
                 if isinstance(getattr(self, f.name), torch.Tensor)}
        if self.layout is not None:
            moved["layout"] = {key: v.to(device) for key, v in self.layout.items()}
        return replace(self, **moved)

    @property
    def tau(self) -> int:
        """Low-level steps per high-level step."""
        return (self.regions.shape[1] - 1) // self.skills.shape[1]

    @property
    def inside(self) -> torch.Tensor:
        """``[B, H * tau, k]`` bool: which regions hold after every low-level step (start excluded)."""
        return self.regions[:, 1:] > 0


@torch.no_grad()
def run_episodes(skill_env, planner, *, horizon: int, closed_loop: bool = False, plan_horizon: int | None = None,
                 tensordict=None, progress=None) -> EpisodeBatch:
    """Plans and executes one episode per env of ``skill_env``'s batch.

    Open loop: one plan from ``Z(s_0)``, each skill run for ``tau`` low-level steps. Closed loop:
    after every high-level step re-plan from the real VFS, scoring the realised prefix followed
    by the predicted suffix over the remaining (shrinking) horizon; execute the first skill.
    Receding horizon (``plan_horizon < horizon``, closed loop): every plan covers at most
    ``plan_horizon`` steps ahead, scored with the realised prefix by a pending objective
    (:class:`~torchrl_stl.stl.STLRobustnessModule` ``pending=True``: what is not yet due within
    the plan constrains nothing); the plans reach the end of the episode from step
    ``horizon - plan_horizon`` on, whose plan gives the verdict.

    Args:
        skill_env: a :class:`~torchrl_stl.envs.SkillEnv` with a VFS transform (its batch = the episodes).
        planner: any :class:`~torchrl_stl.modules.planners.Planner` (``plan(vfs, *, prefix=None,
            horizon=None) -> Plan`` and ``reset()``; e.g. a ``SkillSequencePlanner``) whose
            objective fits the batch; anything else is a ``TypeError`` before the env is touched.
        horizon: high-level steps of the episode.
        plan_horizon: the most steps one plan covers (``None``: ``horizon``); below ``horizon`` the
            episode runs by receding horizon, which needs ``closed_loop``.
        tensordict: optional reset tensordict (fixed layouts, with ``set_state=True`` semantics).
        progress: optional callable ``(t, horizon)`` called after each high-level step.

    Returns:
        An :class:`EpisodeBatch`.
    """
    check_planner(planner)
    H = horizon if plan_horizon is None else min(int(plan_horizon), horizon)
    if H < 1:
        raise ValueError(f"plan_horizon must be >= 1, got {plan_horizon}")
    if H < horizon and not closed_loop:
        raise ValueError(f"an episode of {horizon} steps planned {H} steps at a time runs by receding horizon, "
                         "which re-plans after every step: closed_loop=True")
    verdict_step = horizon - H
    td = skill_env.reset(tensordict, set_state=True) if tensordict is not None else skill_env.reset()
    base = getattr(skill_env, "base_env", skill_env)
    n_actions = skill_env.action_spec.shape[-1]
    layout = base.contract.layout(td) if base.contract.layout is not None else None
    layout = None if layout is None else {key: v.clone() for key, v in layout.items()}
    has_pos = "position" in td["low_level"].keys()
    realised, executed, times = [td["vfs"]], [], []
    regions, position = [td["low_level", "regions"][:, :1]], [td["low_level", "position"][:, :1]] if has_pos else []
    planner.reset()
    verdict = None
    for t in range(horizon):
        if closed_loop or t == 0:
            prefix = torch.stack(realised, 1) if closed_loop else None
            t0 = time.perf_counter()
            plan = planner.plan(td["vfs"], prefix=prefix, horizon=min(H, horizon - t))
            times.append(time.perf_counter() - t0)
            if t == verdict_step:
                verdict = plan if t == 0 else _joined(plan, prefix, executed)
            seq = plan.skills
        skill = seq[:, 0] if closed_loop else seq[:, t]
        td["action"] = torch.nn.functional.one_hot(skill, n_actions)
        td = skill_env.step(td)["next"]
        realised.append(td["vfs"])
        regions.append(td["low_level", "regions"])
        if has_pos:
            position.append(td["low_level", "position"])
        executed.append(skill)
        if progress is not None:
            progress(t + 1, horizon)
    return EpisodeBatch(
        skills=torch.stack(executed, 1), vfs=torch.stack(realised, 1), predicted_vfs=verdict.trajectory,
        predicted_robustness=verdict.robustness, regions=torch.cat(regions, 1),
        position=torch.cat(position, 1) if has_pos else None, layout=layout, plan_time_s=times,
        evaluations=verdict.evaluations * (horizon if closed_loop else 1), planned_skills=verdict.skills,
        verdict_step=verdict_step,
    )


def _joined(plan, prefix: torch.Tensor, executed: list):
    """``plan`` made at step ``t`` with the realised ``prefix [B, t + 1, k]`` and the ``t`` executed
    skills before it: the whole episode's predicted trajectory and skills."""
    return replace(plan, trajectory=torch.cat((prefix[:, :-1].to(plan.trajectory), plan.trajectory), 1),
                   skills=torch.cat((torch.stack(executed, 1).to(plan.skills), plan.skills), 1))
