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
        skills: ``[B, H]`` executed skill indices.
        vfs: ``[B, H + 1, k]`` realised VFS at the high-level steps.
        predicted_vfs: ``[B, H + 1, k]`` the first plan's predicted VFS trajectory.
        predicted_robustness: ``[B]`` objective of the first plan.
        robot_pos: ``[B, H * tau + 1, 2]`` low-level trail (start included) of the tracked position
            (the env's ``position_key``: the robot in ZoneEnv, the cube in ManiSkill); sample index =
            low-level step, the physical trace of :func:`torchrl_stl.metrics.task_success`.
        inside: ``[B, H * tau, C]`` low-level inside flags (the env's physical radius).
        zone_pos, start_heading: the layouts, for plots and metrics (heading 0 where the env has none).
        plan_time_s: ``[n_plans]`` wall time of every planning call (each covers the whole batch).
        evaluations: candidate trajectories scored per episode.
        planned_skills: ``[B, H]`` the first plan's actions (open loop: the executed ones), the
            plan ``predicted_vfs`` and ``predicted_robustness`` are of.
    """

    skills: torch.Tensor
    vfs: torch.Tensor
    predicted_vfs: torch.Tensor
    predicted_robustness: torch.Tensor
    robot_pos: torch.Tensor
    inside: torch.Tensor
    zone_pos: torch.Tensor
    start_heading: torch.Tensor
    plan_time_s: list = field(default_factory=list)
    evaluations: int = 0
    planned_skills: torch.Tensor | None = None

    def to(self, device) -> "EpisodeBatch":
        """The same batch with every tensor on ``device`` (itself where they are there already)."""
        moved = {f.name: getattr(self, f.name).to(device) for f in fields(self)
                 if isinstance(getattr(self, f.name), torch.Tensor)}
        return replace(self, **moved)

    @property
    def tau(self) -> int:
        return self.inside.shape[1] // self.skills.shape[1]


@torch.no_grad()
def run_episodes(skill_env, planner, *, horizon: int, closed_loop: bool = False, tensordict=None,
                 progress=None) -> EpisodeBatch:
    """Plans and executes one episode per env of ``skill_env``'s batch.

    Open loop: one plan from ``Z(s_0)``, each skill run for ``tau`` low-level steps. Closed loop:
    after every high-level step re-plan from the real VFS, scoring the realised prefix followed
    by the predicted suffix over the remaining (shrinking) horizon; execute the first skill.

    Args:
        skill_env: a :class:`~torchrl_stl.envs.SkillEnv` (its batch = the episodes).
        planner: any :class:`~torchrl_stl.modules.planners.Planner` (``plan(vfs, *, prefix=None,
            horizon=None) -> Plan`` and ``reset()``; e.g. a ``SkillSequencePlanner``) whose
            objective fits the batch; anything else is a ``TypeError`` before the env is touched.
        horizon: high-level steps.
        tensordict: optional reset tensordict (fixed layouts, with ``set_state=True`` semantics).
        progress: optional callable ``(t, horizon)`` called after each high-level step.

    Returns:
        An :class:`EpisodeBatch`.
    """
    check_planner(planner)
    td = skill_env.reset(tensordict, set_state=True) if tensordict is not None else skill_env.reset()
    n_actions = skill_env.action_spec.shape[-1]
    pos_key = skill_env.position_key_of(skill_env.env)
    zone_pos = td["zone_pos"].clone()
    heading = (td["robot_heading"].clone() if "robot_heading" in td.keys()
               else torch.zeros(td.batch_size, device=zone_pos.device))
    realised, trail, inside, executed, times = [td["vfs"]], [td[pos_key][:, None]], [], [], []
    planner.reset()
    first = None
    for t in range(horizon):
        if closed_loop or t == 0:
            prefix = torch.stack(realised, 1) if closed_loop else None
            t0 = time.perf_counter()
            plan = planner.plan(td["vfs"], prefix=prefix, horizon=horizon - t)
            times.append(time.perf_counter() - t0)
            first = first or plan
            seq = plan.skills
        skill = seq[:, 0] if closed_loop else seq[:, t]
        td["action"] = torch.nn.functional.one_hot(skill, n_actions)
        td = skill_env.step(td)["next"]
        realised.append(td["vfs"])
        trail.append(td["low_level", pos_key])
        inside.append(td["low_level", "inside"])
        executed.append(skill)
        if progress is not None:
            progress(t + 1, horizon)
    return EpisodeBatch(
        skills=torch.stack(executed, 1), vfs=torch.stack(realised, 1), predicted_vfs=first.trajectory,
        predicted_robustness=first.robustness, robot_pos=torch.cat(trail, 1), inside=torch.cat(inside, 1),
        zone_pos=zone_pos, start_heading=heading, plan_time_s=times,
        evaluations=first.evaluations * (horizon if closed_loop else 1), planned_skills=first.skills,
    )
