"""Recipe: the DeepLTL baseline in the evaluate harness (``torchrl-stl evaluate --planner deepltl``).

DeepLTL follows co-safe LTL without deadlines, so each STL task is given to it as its untimed
co-safe reading (:func:`~torchrl_stl.baselines.deepltl_harness.deepltl_reading`): ``phi1`` and ``phi2`` in
the until forms LTL2Action's rows use (``!j U i``, ``!k U (i & (!k U j))``), ``phi3`` and the other
templates over the roles i, j, k (the formula battery's) and the case studies ``phi_a``, ``phi_b``,
``phi_c`` (over colours) as their own untimed reading; a reading outside the co-safe fragment
(``G``, a negated eventuality) is a one-line error. The roles are bound to colours per episode as
``evaluate`` binds them, on the same layouts.

The policy then drives the robot for the same ``H * tau`` low-level steps as a plan, choosing its
reach-avoid sequence by its value at the start and whenever the automaton moves
(:class:`~torchrl_stl.modules.deepltl.SequenceController`), and the episode is scored with the
harness's metrics: SR, strict SR, NoC, the ground-truth task success (the timed STL task on the
physical trace), the untimed success (the untimed LTL formula on it), DeepLTL's own success (the
followed formula satisfied), the steps to it and the wall time, with 95% intervals.
"""

from __future__ import annotations

import time
from pathlib import Path

import torch

from ..baselines.deepltl_harness import bind_roles, deepltl_reading, deepltl_summary, drive_deepltl, score_deepltl_episodes

__all__ = ["evaluate_deepltl", "default_policy_path", "deepltl_task_template"]

_NO_POLICY = ("no DeepLTL policy is shipped yet ({path}); pass --policy-folder DIR (a policy or run folder "
              "of train-deepltl), or train one: torchrl-stl train-deepltl --out DIR")


def default_policy_path() -> str:
    """The shipped policy folder (``torchrl_stl/assets/zones/deepltl``), wherever the package is."""
    return str(Path(__file__).resolve().parents[1] / "assets" / "zones" / "deepltl")


def deepltl_task_template(task: str, *, horizon: int, eps_reach: float, eps_avoid: float, colors):
    """``(template, over_roles)``: the :class:`~torchrl_stl.tasks.TaskTemplate` of ``task`` (``phi1``
    to ``phi3``, a template over the roles, or a case study of ``torchrl-stl demo`` by name, over
    the colours) and whether it binds roles."""
    from ..stl import parse
    from ..stl.ast import Predicate
    from ..tasks import TaskTemplate, make_task
    from .demo import CASE_STUDIES, case_formula

    if task not in CASE_STUDIES:
        return make_task(task, horizon=horizon, eps_reach=eps_reach, eps_avoid=eps_avoid), True
    phi = parse(case_formula(task, eps_reach=eps_reach, eps_avoid=eps_avoid), signals=tuple(colors))
    preds = [n for n in phi.walk() if isinstance(n, Predicate)]
    reach = tuple(dict.fromkeys(p.channel for p in preds if p.greater))
    avoid = tuple(c for c in dict.fromkeys(p.channel for p in preds if not p.greater) if c not in reach)
    return TaskTemplate(task, phi, reach, avoid), False


@torch.no_grad()
def evaluate_deepltl(cfg, *, policy=None, policy_folder: str | None = None, deterministic: bool = True,
                     progress: bool = True, threshold: float | None = 0.4) -> dict:
    """Runs ``cfg.episodes`` episodes of ``cfg.task`` with the DeepLTL policy; returns the summary.

    Args:
        cfg: an :class:`~torchrl_stl.recipes.evaluation.EvaluateConfig` (``task``, ``episodes``,
            ``horizon``, ``tau``, ``seed``, ``batch``, ``eps_reach``, ``eps_avoid``, ``trajectories``;
            ``skills`` may name the policy folder). Planner options do not apply.
        policy: a loaded :class:`~torchrl_stl.baselines.deepltl.DeepLTLPolicy` instead.
        policy_folder: the policy (or run) folder; default ``cfg.skills``, else the shipped asset.
        deterministic: act with the Gaussian's mean (the original's setting in its zones).
        progress: show a progress bar.
        threshold: the value gap of DeepLTL's avoid refinement (``None``: none).

    Returns:
        The summary (:func:`~torchrl_stl.baselines.deepltl_harness.deepltl_summary`) with ``per_episode`` records.

    Raises:
        ValueError: one line: no policy (none shipped yet, or the folder holds none), a task
            outside the co-safe fragment, a policy whose propositions are not the env's colours.
    """
    from torchrl.envs.utils import ExplorationType

    from ..baselines.deepltl import load_deepltl
    from ..envs import ZoneEnv
    from ..progress import progress_bar
    from ..seeding import derive_seed
    from ..tasks import ROLES
    from ..trajectories import save_batched_trajectories
    from .common import check_output_path
    from .evaluate_ltl2action import _settings

    check_output_path(cfg.trajectories, option="--trajectories")
    if policy is None:
        folder = policy_folder or cfg.skills
        if folder is None and not Path(default_policy_path()).is_dir():
            raise ValueError(_NO_POLICY.format(path=default_policy_path()))
        policy = load_deepltl(folder or default_policy_path())
    env_kwargs = dict(policy.meta.get("env", {}))
    horizon, tau, batch, eps_reach, eps_avoid = _settings(cfg)
    colors = policy.props
    template, over_roles = deepltl_task_template(cfg.task, horizon=horizon, eps_reach=eps_reach, eps_avoid=eps_avoid,
                                                 colors=colors)
    reading = deepltl_reading(cfg.task, template.formula, over_roles=over_roles)
    k = len(colors)
    g = torch.Generator().manual_seed(cfg.seed)
    steps = horizon * tau
    per, kept = [], {"regions": [], "position": [], "layout": [], "roles": []}
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    bar = progress_bar(total=cfg.episodes, desc=f"{cfg.task} deepltl", unit="episode", disable=not progress)
    t_start = time.perf_counter()
    for b0 in range(0, cfg.episodes, batch):
        B = min(batch, cfg.episodes - b0)
        assign = torch.stack([torch.randperm(k, generator=g)[: len(ROLES)] for _ in range(B)])  # [B, 3]
        bound = [{r: colors[int(assign[i, j])] for j, r in enumerate(ROLES)} if over_roles else {} for i in range(B)]
        followed = [bind_roles(reading.followed, b) for b in bound]
        untimed = [bind_roles(reading.untimed, b) for b in bound]
        # the layouts of evaluate's batch b0 (the same child seed), so that the rows compare episode by episode
        env = ZoneEnv([B], goal=None, max_steps=None, seed=derive_seed(cfg.seed, "episodes", b0), **env_kwargs)
        if tuple(env.colors) != colors:
            raise ValueError(f"the policy's propositions {colors} are not the env's colours {env.colors}")
        contract = env.contract
        regions, position, layout, accepted_at = drive_deepltl(env, policy, followed, steps, mode, contract,
                                                               threshold=threshold)
        recs, roles = score_deepltl_episodes(template, followed, untimed, assign, regions, accepted_at,
                                             colors=colors, tau=tau, over_roles=over_roles)
        per.extend(recs)
        for key, val in (("regions", regions), ("position", position), ("layout", layout), ("roles", roles)):
            kept[key].append(val)
        bar.update(B)
    bar.close()
    if cfg.trajectories:
        save_batched_trajectories(cfg.trajectories, kept, names=colors, tau=tau, horizon=horizon, task=cfg.task,
                                  formula=str(template.formula), env=contract.name)
    return deepltl_summary(per, cfg=cfg, template=template, reading=reading, deterministic=deterministic,
                           manifest=policy.manifest, horizon=horizon, tau=tau, wall_s=time.perf_counter() - t_start,
                           threshold=threshold, env_kwargs=env_kwargs)
