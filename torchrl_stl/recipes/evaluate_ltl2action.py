"""Recipe: the LTL2Action baseline in the evaluate harness (``torchrl-stl evaluate --planner ltl2action``).

Each STL task is translated to its closest untimed LTL formula over the same roles (the colours
bound to i, j, k per episode, drawn as ``evaluate`` draws them):

* ``phi1``: ``F i & G !j``
* ``phi2``: ``F (i & F j) & G !k``
* ``phi3``: ``F (i & F (j & F k))``

``phrasing="sampler"`` gives the policy the same tasks in the forms of its training sampler
instead (``!a U b``, ``!c U (d & (!a U b))``): ``phi1`` ``!j U i``, ``phi2`` ``!k U (i & (!k U j))``
(``phi3``, three reaches without an avoid, has no such form and stays as above). These say less than
the task (nothing is avoided after the last reach); the task success is scored on the timed STL
task either way, and the untimed success on the formulas above.

The policy then drives the robot for the same ``H * tau`` low-level steps as a plan and the episode
is scored with the same metrics: SR, strict SR, NoC and the ground-truth task success (the timed
STL task on the physical trace, which LTL2Action cannot target), plus the untimed success (the
LTL formula on the physical trace, finite-trace semantics). With progression on (default) the
formula the policy sees is progressed by the step's truth assignment (ZoneEnv's ``"inside"``);
once it is decided (true or false) the policy keeps seeing the last undecided formula, so a
violated avoid does not stop the reach part (SR counts reach with contacts allowed). With
progression off the policy sees the initial formula throughout (the STLSP paper's setting).
"""

from __future__ import annotations

import time
from typing import Literal

import torch

from ..baselines.ltl2action_harness import (
    LTL_TASKS,
    PHRASINGS,
    SAMPLER_TASKS,
    check_counts,
    drive_ltl2action,
    ltl2action_summary,
    ltl_task,
    score_ltl_episodes,
)

__all__ = ["LTL_TASKS", "SAMPLER_TASKS", "PHRASINGS", "evaluate_ltl2action", "ltl_task"]


def default_policy_path() -> str:
    """The shipped policy folder (``torchrl_stl/assets/zones/ltl2action``), wherever the package is."""
    from pathlib import Path

    return str(Path(__file__).resolve().parents[1] / "assets" / "zones" / "ltl2action")


@torch.no_grad()
def evaluate_ltl2action(cfg, *, policy=None, progression: Literal["on", "off"] = "on", deterministic: bool = True,
                        progress: bool = True, phrasing: Literal["paper", "sampler"] = "paper") -> dict:
    """Runs ``cfg.episodes`` episodes of ``cfg.task`` with the LTL2Action policy; returns the summary.

    Args:
        cfg: an :class:`~torchrl_stl.recipes.evaluation.EvaluateConfig` (``task``, ``episodes``, ``horizon``,
            ``tau``, ``seed``, ``batch``, ``trajectories``; ``skills`` names the policy
            folder, default the shipped asset). Planner options do not apply.
        policy: a loaded :class:`~torchrl_stl.recipes.train_ltl2action.LTL2ActionPolicy` instead.
        progression: ``"on"`` or ``"off"`` (see the module docstring).
        deterministic: act with the Gaussian's mean.
        progress: show a progress bar.
        phrasing: the formulas the policy sees: ``"paper"`` or ``"sampler"`` (see the module docstring).

    Returns:
        The summary: ``success_rate``, ``strict_success_rate``, ``noc_mean``, ``task_success_rate`` (the
        timed STL task on the physical trace), ``untimed_success_rate`` (the LTL formula on it), their
        95% intervals, and ``per_episode`` records.
    """
    from torchrl.envs.utils import ExplorationType

    from ..progress import progress_bar
    from ..seeding import derive_seed
    from ..tasks import ROLES, make_task
    from ..trajectories import save_batched_trajectories
    from .common import check_output_path
    from .train_ltl2action import load_ltl2action, make_ltl_env

    check_output_path(cfg.trajectories, option="--trajectories")
    if cfg.task not in LTL_TASKS:
        raise ValueError(f"LTL2Action runs the paper's tasks {', '.join(LTL_TASKS)}; got {cfg.task!r}")
    if phrasing not in PHRASINGS:
        raise ValueError(f"--ltl-phrasing must be one of {', '.join(PHRASINGS)}, got {phrasing!r}")
    if policy is None:
        policy = load_ltl2action(cfg.skills or default_policy_path())
    meta = policy.meta
    horizon, tau, batch, eps_reach, eps_avoid = _settings(cfg)
    template = make_task(cfg.task, horizon=horizon, eps_reach=eps_reach, eps_avoid=eps_avoid)
    colors = tuple(meta["props"])
    k = len(colors)
    g = torch.Generator().manual_seed(cfg.seed)
    steps = horizon * tau
    per, kept = [], {"regions": [], "position": [], "layout": [], "roles": []}
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    bar = progress_bar(total=cfg.episodes, desc=f"{cfg.task} ltl2action", unit="episode", disable=not progress)
    t_start = time.perf_counter()
    for b0 in range(0, cfg.episodes, batch):
        B = min(batch, cfg.episodes - b0)
        assign = torch.stack([torch.randperm(k, generator=g)[: len(ROLES)] for _ in range(B)])  # [B, 3]
        bound = [{r: colors[int(assign[i, j])] for j, r in enumerate(ROLES)} for i in range(B)]
        formulas = [ltl_task(cfg.task, b, phrasing) for b in bound]  # what the policy sees
        untimed = [ltl_task(cfg.task, b) for b in bound]              # what the untimed success scores
        # the layouts of evaluate's batch b0 (the same child seed), so that the rows compare episode by episode
        env = make_ltl_env(B, sampler=None, max_steps=None, seed=derive_seed(cfg.seed, "episodes", b0),
                           max_nodes=meta["max_nodes"], max_props=meta["max_props"], progression=progression,
                           env_kwargs=meta.get("env", {}))
        if tuple(env.base_env.colors) != colors:
            raise ValueError(f"the policy's propositions {colors} are not the env's colours {env.base_env.colors}")
        contract = env.base_env.contract  # ZoneEnv's, over the policy's colours
        regions, position, layout = drive_ltl2action(env, policy, formulas, steps, mode, contract)
        recs, roles = score_ltl_episodes(template, formulas, assign, regions, colors=colors, tau=tau, untimed=untimed)
        per.extend(recs)
        for key, val in (("regions", regions), ("position", position), ("layout", layout), ("roles", roles)):
            kept[key].append(val)
        bar.update(B)
    bar.close()
    if cfg.trajectories:
        save_batched_trajectories(cfg.trajectories, kept, names=colors, tau=tau, horizon=horizon, task=cfg.task,
                                  formula=str(template.formula), env=contract.name)
    return ltl2action_summary(per, cfg=cfg, template=template, progression=progression, deterministic=deterministic,
                              phrasing=phrasing, manifest=policy.manifest, horizon=horizon, tau=tau,
                              wall_s=time.perf_counter() - t_start)


def _settings(cfg) -> tuple:
    """``(horizon, tau, batch, eps_reach, eps_avoid)``: the config's, else ZoneEnv's defaults (the
    policy's env); counts checked (:func:`check_counts`)."""
    from ..envs.contract import get_env

    d = get_env("zones").settings
    horizon, tau, batch, eps_reach, eps_avoid = (
        d[key] if value is None else value for key, value in (
            ("horizon", cfg.horizon), ("tau", cfg.tau), ("batch", cfg.batch), ("eps_reach", cfg.eps_reach),
            ("eps_avoid", cfg.eps_avoid)))
    check_counts(horizon=horizon, tau=tau, batch=batch)
    return horizon, tau, batch, eps_reach, eps_avoid


