"""Recipe: ``torchrl-stl plan "<formula>"``: plan a skill sequence for a formula and run it.

On the shipped assets by default (``--env zones`` or ``--env maniskill``; any env that meets the
:class:`~torchrl_stl.envs.EnvContract` with its skills and dynamics): a random layout
(``--seed``), the formula over the skills' names, a planner on the learned VFS dynamics,
execution in the real env (open loop, or closed loop with ``--closed-loop``), and a picture in the
style of the paper's Fig. 4 (ManiSkill: plus a rendered camera frame with ``--render``). Beside
the verdict on the VFS it reports the ground truth: the formula on the physical low-level trace
(:func:`torchrl_stl.metrics.task_success`); ``--trajectories PATH`` keeps that trace.
"""

from __future__ import annotations

import torch

from ..envs import VFSWorldModelEnv
from ..execute import run_episodes
from ..metrics import physical_robustness
from ..modules.planners import STLObjective
from ..modules.planners.factory import make_planner
from ..modules.planners.precision import torch_dtype
from ..results import PlanResult
from ..scoring import plan_success_probability, verdict_satisfied
from ..setup import make_skill_env, option_choices, resolve_episode, resolve_formula, resolve_setup
from ..stl import parse
from ..trajectories import save_trajectories
from .common import check_output_path
from .configs import PlanConfig

__all__ = ["PlanConfig", "plan_and_run"]


def plan_and_run(cfg: PlanConfig, *, planner=None, skills=None, dynamics=None, skill_env=None) -> PlanResult:
    """Plans and executes one episode; returns a JSON-able summary (``"episode"`` holds the raw batch).

    With only ``cfg`` this is ``torchrl-stl plan``; the keywords swap in objects, as in
    :func:`~torchrl_stl.recipes.evaluation.evaluate`.

    Args:
        cfg: the options.
        planner: ``None`` (``cfg.planner``), a registered name, a factory (see
            :func:`~torchrl_stl.recipes.evaluation.evaluate`; called once, with ``batch=1``), or a
            ready :class:`~torchrl_stl.modules.planners.RetargetablePlanner` (its
            ``set_objective(objective, choices=...)`` is called with the formula's objective).
        skills: a :class:`~torchrl_stl.modules.SkillLibrary` instead of ``cfg.skills``.
        dynamics: a :class:`~torchrl_stl.modules.VFSDynamics` instead of ``cfg.dynamics``.
        skill_env: a high-level env of batch size 1 (:func:`~torchrl_stl.setup.make_skill_env`)
            instead of a fresh one seeded with ``cfg.seed``; its ``tau`` / ``on_reach`` fill or must
            match the config's. It is not closed.

    Returns:
        The summary dict.
    """
    check_output_path(cfg.trajectories, option="--trajectories")  # before the run
    if skill_env is not None and skill_env.batch_size[0] != 1:
        raise ValueError(f"plan runs one episode: the given skill_env has batch {skill_env.batch_size[0]}")
    setup = resolve_setup(cfg, planner=planner, skills=skills, dynamics=dynamics, skill_env=skill_env)
    cfg, contract, skills, dynamics, options = setup.cfg, setup.env, setup.skills, setup.dynamics, setup.options
    factory, ready, avoid_mode = setup.factory, setup.ready, setup.cfg.avoid
    phi = parse(cfg.formula, signals=skills.names)
    setup, planned = resolve_formula(resolve_episode(setup, phi), phi)
    cfg = setup.cfg
    objective = STLObjective(planned, pending=cfg.episode_steps > cfg.horizon)
    choices = option_choices(options, avoid_mode, phi)
    if ready is not None:
        ready.set_objective(objective, choices=choices)
        episode_planner = ready
    else:
        episode_planner = make_planner(factory, VFSWorldModelEnv(dynamics, device=cfg.device), objective,
                                       candidates=cfg.candidates,
                                       horizon=cfg.horizon, iterations=cfg.iterations, seed=cfg.seed,
                                       dtype=torch_dtype(cfg.dtype),
                                       switch_penalty=cfg.switch_penalty, sticky=cfg.sticky, choices=choices,
                                       batch=1)
    senv = skill_env if skill_env is not None else make_skill_env(
        skills, 1, seed=cfg.seed, env=contract, tau=cfg.tau, on_reach=cfg.on_reach, options=options,
        shield=cfg.shield, detour=cfg.detour, device=cfg.device)
    try:
        ep = run_episodes(senv, episode_planner, horizon=cfg.episode_steps, plan_horizon=cfg.horizon,
                          closed_loop=cfg.closed_loop).to("cpu")
        rendered = None
        if cfg.render and hasattr(senv.env, "render_rgb"):
            rendered = str(senv.env.render_rgb(cfg.render))
    finally:  # the env is closed on an error too (not a given one)
        if skill_env is None:
            senv.env.close()
    inside = ep.inside[0]  # [T, k]
    first_visit = {name: _first(inside[:, c]) for c, name in enumerate(skills.names)}
    realised = float(phi.robustness(ep.vfs[0]))
    physical = float(physical_robustness(phi, ep.regions, tau=cfg.tau)[0])
    prob = plan_success_probability(dynamics, objective, ep, seed=cfg.seed)
    if cfg.trajectories:
        save_trajectories(cfg.trajectories, regions=ep.regions, names=skills.names,
                          roles=torch.full((1, 3), -1, dtype=torch.long), tau=cfg.tau, horizon=cfg.episode_steps,
                          task=str(phi), formula=str(phi), env=contract.name, position=ep.position, layout=ep.layout)
    return {
        "formula": str(phi), "planner": cfg.planner, "closed_loop": cfg.closed_loop, "seed": cfg.seed,
        "plan": [options.label(i) for i in ep.skills[0].tolist()], "avoid": avoid_mode, "shield": cfg.shield,
        "detour": cfg.detour, "paper": cfg.paper, "needed_steps": phi.horizon,
        "predicted_robustness": float(ep.predicted_robustness[0]),
        "success_probability": None if prob is None else float(prob[0]),
        "verdict_satisfied": verdict_satisfied(ep.predicted_robustness[0], None if prob is None else prob[0]),
        "realised_robustness": realised, "satisfied": realised > 0,
        "physical_robustness": physical, "task_success": physical > 0,
        "first_visit_step": first_visit, "steps_inside": {n: int(inside[:, c].sum()) for c, n in enumerate(skills.names)},
        "planning_time_s": sum(ep.plan_time_s), "evaluations": ep.evaluations, "dtype": cfg.dtype,
        "env": contract.name, "horizon": cfg.horizon, "episode_steps": cfg.episode_steps, "tau": cfg.tau,
        "planned_formula": str(planned), "rendered": rendered, "sources": dict(setup.sources),
        "episode": ep, "skill_names": skills.names, "goals": [skills.names[int(options.goals[i])]
                                                             for i in ep.skills[0].tolist()],
    }


def _first(hits: torch.Tensor) -> int | None:
    """The 1-based index of the first ``True`` of ``hits [T]``, or ``None``."""
    idx = hits.nonzero()
    return int(idx[0]) + 1 if idx.numel() else None
