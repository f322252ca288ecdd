"""Recipe: ``torchrl-stl plan "<formula>"``: plan a skill sequence for a formula and run it.

On the shipped assets by default (``--env zones`` or ``--env maniskill``): a random layout
(``--seed``), the formula over the colour channels, a planner on the learned VFS dynamics,
execution in the real env (open loop, or closed loop with ``--closed-loop``), and a picture in the
style of the paper's Fig. 4 (ManiSkill: plus a rendered camera frame with ``--render``). Beside
the verdict on the VFS it reports the ground truth: the formula on the physical low-level trace
(:func:`torchrl_stl.metrics.task_success`); ``--trajectories PATH`` keeps that trace.
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass
from pathlib import Path

import torch

from ..envs import VFSWorldModelEnv
from ..envs.registry import env_spec, spec_of
from ..execute import run_episodes
from ..metrics import inside_zones, physical_robustness
from ..modules.planners import STLObjective
from ..modules.planners.precision import torch_dtype
from ..results import PlanResult
from ..stl import parse
from ..viz import COLOR_HEX, plot_zones
from .common import check_output_path
from .evaluate import PlanningOptions, make_planner, plan_success_probability, resolve_planner, save_trajectories
from .loading import adopt_skill_env, execution_options, load_assets, make_skill_env, option_choices, resolve_defaults

__all__ = ["PlanConfig", "plan_and_run", "plot_episode"]


@dataclass
class PlanConfig(PlanningOptions):
    """Options of ``plan``: the formula, a ManiSkill render path, and the options it shares with
    ``evaluate`` (:class:`~torchrl_stl.recipes.evaluate.PlanningOptions`, documented on
    :class:`~torchrl_stl.recipes.evaluate.EvaluateConfig`; ``trajectories`` writes the one episode
    in evaluate's format, E = 1, roles -1)."""

    formula: str = "F[0,2] G[0,5] (red > 0.9)"
    render: str | None = None  # ManiSkill: write the final camera frame here (PNG)


def plan_and_run(cfg: PlanConfig, *, planner=None, skills=None, dynamics=None, skill_env=None) -> PlanResult:
    """Plans and executes one episode; returns a JSON-able summary (``"episode"`` holds the raw batch).

    With only ``cfg`` this is ``torchrl-stl plan``; the keywords swap in objects, as in
    :func:`~torchrl_stl.recipes.evaluate.evaluate`.

    Args:
        cfg: the options.
        planner: ``None`` (``cfg.planner``), a registered name, a factory (see
            :func:`~torchrl_stl.recipes.evaluate.evaluate`; called once, with ``batch=1``), or a
            ready :class:`~torchrl_stl.modules.planners.RetargetablePlanner` (its
            ``set_objective(objective, choices=...)`` is called with the formula's objective).
        skills: a :class:`~torchrl_stl.modules.SkillLibrary` instead of ``cfg.skills``.
        dynamics: a :class:`~torchrl_stl.modules.VFSDynamics` instead of ``cfg.dynamics``.
        skill_env: a high-level env of batch size 1 (:func:`~torchrl_stl.recipes.loading.make_skill_env`)
            instead of a fresh one seeded with ``cfg.seed``; its ``tau`` / ``on_reach`` fill or must
            match the config's. It is not closed.

    Returns:
        The summary dict.
    """
    check_output_path(cfg.trajectories, option="--trajectories")  # before the run
    cfg, factory, ready = resolve_planner(cfg, planner)
    if skill_env is not None:
        cfg = adopt_skill_env(cfg, skill_env, keys=("tau", "on_reach", "shield"))
        if skill_env.batch_size[0] != 1:
            raise ValueError(f"plan runs one episode: the given skill_env has batch {skill_env.batch_size[0]}")
    skills, dynamics = load_assets(cfg, skills=skills, dynamics=dynamics)
    cfg, options, dynamics = execution_options(cfg, skills, dynamics, skill_env=skill_env)
    skills, dynamics = skills.to(cfg.device), dynamics.to(cfg.device)  # nn.Module.to: in place
    avoid_mode = cfg.avoid
    cfg = resolve_defaults(cfg, skills, ("horizon", "tau", "metric_radius", "on_reach"))
    phi = parse(cfg.formula, signals=skills.names)
    objective = STLObjective(phi)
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
        skills, 1, seed=cfg.seed, tau=cfg.tau, on_reach=cfg.on_reach, options=options, shield=cfg.shield,
        detour=cfg.detour, device=cfg.device)
    ep = run_episodes(senv, episode_planner, horizon=cfg.horizon, closed_loop=cfg.closed_loop).to("cpu")
    rendered = None
    if cfg.render and hasattr(senv.env, "render_rgb"):
        rendered = str(senv.env.render_rgb(cfg.render))
    if skill_env is None:
        senv.env.close()
    inside = inside_zones(ep.robot_pos[:, 1:], ep.zone_pos, cfg.metric_radius)[0]  # [T, C]
    first_visit = {name: _first(inside[:, c]) for c, name in enumerate(skills.names)}
    realised = float(phi.robustness(ep.vfs[0]))
    physical = float(physical_robustness(phi, ep.robot_pos, ep.zone_pos, tau=cfg.tau, radius=cfg.metric_radius)[0])
    prob = plan_success_probability(dynamics, objective, ep, seed=cfg.seed)
    if cfg.trajectories:
        save_trajectories(cfg.trajectories, robot_pos=ep.robot_pos, zone_pos=ep.zone_pos, colors=skills.names,
                          roles=torch.full((1, 3), -1, dtype=torch.long), tau=cfg.tau, horizon=cfg.horizon,
                          radius=cfg.metric_radius, task=str(phi), formula=str(phi))
    return {
        "formula": str(phi), "planner": cfg.planner, "closed_loop": cfg.closed_loop, "seed": cfg.seed,
        "plan": [options.label(i) for i in ep.skills[0].tolist()], "avoid": avoid_mode, "shield": cfg.shield,
        "detour": cfg.detour, "paper": cfg.paper,
        "needed_steps": phi.horizon, "predicted_robustness": float(ep.predicted_robustness[0]),
        "success_probability": None if prob is None else float(prob[0]),
        "realised_robustness": realised, "satisfied": realised > 0,
        "physical_robustness": physical, "task_success": physical > 0,
        "first_visit_step": first_visit, "steps_inside": {n: int(inside[:, c].sum()) for c, n in enumerate(skills.names)},
        "planning_time_s": sum(ep.plan_time_s), "evaluations": ep.evaluations, "dtype": cfg.dtype,
        "env": spec_of(skills).name, "horizon": cfg.horizon, "tau": cfg.tau,
        "metric_radius": cfg.metric_radius, "rendered": rendered,
        "episode": ep, "skill_names": skills.names, "goals": [skills.names[int(options.goals[i])]
                                                             for i in ep.skills[0].tolist()],
    }


def _first(hits: torch.Tensor) -> int | None:
    """The 1-based index of the first ``True`` of ``hits [T]``, or ``None``."""
    idx = hits.nonzero()
    return int(idx[0]) + 1 if idx.numel() else None


def plot_episode(res: dict, path: str | Path, *, steps: int | None = None, title: str | None = None) -> Path:
    """The paper's Fig. 4 style: the arena, one trail segment per executed skill (in its colour),
    the start arrow; and below, the realised VFS against the predicted one."""
    import matplotlib  # optional: only pictures need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep, names = res["episode"], res["skill_names"]
    H = ep.skills.shape[1] if steps is None else min(steps, ep.skills.shape[1])
    tau = ep.tau
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(4.6, 7.2), gridspec_kw={"height_ratios": [4.6, 2.2]})
    goals = res.get("goals") or [names[int(s)] for s in ep.skills[0].tolist()]
    segs = [(t * tau, (t + 1) * tau, goals[t]) for t in range(H)]
    spec = env_spec(res.get("env", "zones"))  # ManiSkill: the table seen from above; the trail is the cube's
    heading = ep.start_heading[0] if spec.heading else None
    eps = spec.defaults
    plot_zones(ep.zone_pos[0], ep.robot_pos[0, 0], heading, colors=names, trail=ep.robot_pos[0, : H * tau + 1],
               segments=segs, ax=ax, **spec.plot_geometry())
    ax.set_title("\n".join(textwrap.wrap(title or res["formula"], 58)), fontsize=8)
    for c, name in enumerate(names):
        col = COLOR_HEX.get(name, name)
        ax2.plot(range(H + 1), ep.vfs[0, : H + 1, c].numpy(), "-o", ms=2.5, color=col, label=name)
        ax2.plot(range(H + 1), ep.predicted_vfs[0, : H + 1, c].numpy(), "--", lw=0.9, color=col)
    ax2.axhline(eps["eps_reach"], ls=":", lw=0.8, color="green")
    ax2.axhline(eps["eps_avoid"], ls=":", lw=0.8, color="purple")
    ax2.set_xlabel("high-level step (solid: realised VFS, dashed: predicted)", fontsize=8)
    ax2.set_ylim(0, 1.02)
    ax2.legend(fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, 1.25))
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)
