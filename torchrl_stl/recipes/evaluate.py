"""Recipe: the paper's Table II / Table I experiments (``torchrl-stl evaluate``).

Every episode draws a fresh random layout and random distinct colours for the roles i, j, k of
the task template (seeded), plans with the chosen planner on the learned VFS dynamics, executes
the skills in the real low-level env (ZoneEnv or ManiSkill; open or closed loop) and scores SR, strict SR, NoC, the
realised robustness, and the ground-truth task success (the formula on the physical low-level trace,
:func:`torchrl_stl.metrics.task_success`). Episodes run in batches: one planning call plans every episode of a batch.

``--trajectories PATH`` keeps the physical traces (:data:`TRAJECTORY_KEYS`) for re-scoring, e.g. at
another zone radius (:func:`trajectories_task_success`).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import torch

__all__ = ["EvaluateConfig", "PlanningOptions", "evaluate", "make_planner", "planner_choices", "resolve_planner", "TRAJECTORY_KEYS", "check_output_file",
           "save_trajectories", "load_trajectories", "trajectories_task_success", "METRICS_LEGEND"]

# The keys of a --trajectories file (torch.save of a dict).
TRAJECTORY_KEYS = ("robot_pos", "zone_pos", "colors", "roles", "tau", "horizon", "radius", "task", "formula")

METRICS_LEGEND = ("SR = reach zones entered in order, avoid contacts allowed; strict SR = SR with NoC 0; NoC = steps "
                  "in avoid zones; task success = the formula on the physical trace (reach: inside, avoid: outside)")


@dataclass
class PlanningOptions:
    """The options ``plan`` and ``evaluate`` share (each is documented on :class:`EvaluateConfig`)."""

    planner: str | None = None
    candidates: int | None = None
    iterations: int = 4
    horizon: int | None = None
    tau: int | None = None
    closed_loop: bool | None = None
    avoid: str | None = None
    shield: float | str | None = None
    switch_penalty: float | None = None
    sticky: float | None = None
    paper: bool = False
    seed: int = 0
    dtype: str = "bfloat16"
    metric_radius: float | None = None
    on_reach: str | None = None
    env: str = "zones"
    skills: str | None = None
    dynamics: str | None = None
    trajectories: str | None = None


@dataclass
class EvaluateConfig(PlanningOptions):
    """Options of an evaluation.

    Attributes:
        task: ``phi1``, ``phi2``, ``phi3`` or a template over roles i, j, k.
        episodes: episodes (random layouts and colours).
        planner: ``rs`` (the paper's random shooting), ``cem``, ``mppi``, ``exhaustive`` (all ``k ** H``
            sequences: small horizons only), ``grad`` (gradient ascent on relaxed sequences), a name added with
            :func:`~torchrl_stl.modules.planners.register_planner`, or ``vfs`` (the paper's VFS
            baseline: random shooting on the MSE to a reference trajectory). ``None``: the default setting's (:data:`DEFAULT_SETTING`,
            or :data:`PAPER_SETTING` with ``paper``).
        candidates: candidate sequences per plan (the paper: 10,000; ``None``: the setting's).
        iterations: CEM / MPPI refits (the candidates are split over them).
        horizon: high-level steps (``None``: the env's default; ZoneEnv 24 as the paper, ManiSkill 6).
        tau: low-level steps per skill (``None``: the env's; ZoneEnv 100 as the paper, ManiSkill 50).
        closed_loop: re-plan after every high-level step (``None``: the setting's).
        avoid: how the options avoid (``recipes.loading.AVOID_MODES``): ``"formula"`` (each goal's
            option avoids the colours the formula keeps away from), ``"search"`` (the planner
            searches every (goal, avoid set) option) or ``"none"`` (reach only: the paper).
            ``None``: the setting's, or ``"none"`` for skills that cannot avoid.
        shield: a value shield at execution (SkillEnv ``shield``: GCRL-LTL's rule) with this
            threshold; lets the paper's reach skills execute avoid sets. ``None``: the skills' own
            default (the default ZoneEnv skills: 0.5), ``"off"``: none.
        switch_penalty: the planners' tie-break per change of option (``SkillSequencePlanner``;
            ``None``: the setting's).
        sticky: half of the planners' first candidates repeat their previous option with this
            probability per step (``SkillSequencePlanner``; ``None``: the setting's).
        paper: the paper's configuration: its reach skills and 2 x 1024 dynamics (unless
            ``skills`` / ``dynamics`` are given), and :data:`PAPER_SETTING` for the fields left ``None``.
        eps_reach, eps_avoid: predicate thresholds (``None``: the env's; ZoneEnv 0.9 / 0.2 as the paper,
            ManiSkill 0.9 / 0.7).
        metric_radius: radius of the SR / NoC contact test (``None``: the env's physical zone radius,
            ZoneEnv 0.25 (the original code's effective 0.5 is an option), ManiSkill 0.05).
        seed: seed of layouts, colours and planners.
        batch: episodes per planning batch (``None``: the env's; ManiSkill's CPU backend runs 1).
        on_reach: SkillEnv ``on_reach`` (``None``: the env's; ManiSkill holds the cube in the disc).
        env: whose shipped assets to use when ``skills`` / ``dynamics`` are not given.
        dtype: ``float32`` or ``bfloat16`` model inference.
        chunk_rows: rows (episodes x candidates) rolled out at once.
        skills, dynamics: asset folders (default: the shipped ones).
        trajectories: write the physical traces here (``torch.save``, keys :data:`TRAJECTORY_KEYS`);
            the folder must exist (checked before the run).
    """

    task: str = "phi1"
    episodes: int = 100
    eps_reach: float | None = None
    eps_avoid: float | None = None
    batch: int | None = None
    chunk_rows: int = 200_000


# The settings of ``plan`` / ``evaluate`` for the fields left None: the measured best (docs/RESULTS.md,
# "The robot does what the formula says") and the paper's (random shooting 10k, open loop, reach only).
DEFAULT_SETTING = {"planner": "cem", "candidates": 4000, "closed_loop": False, "avoid": None, "switch_penalty": 1e-3,
                   "sticky": 0.9}
PAPER_SETTING = {"planner": "rs", "candidates": 10_000, "closed_loop": False, "avoid": "none", "switch_penalty": 0.0, "sticky": 0.0}


def resolve_setting(cfg):
    """``cfg`` with its ``None`` planner / candidates / closed_loop / avoid filled from
    :data:`DEFAULT_SETTING` (or :data:`PAPER_SETTING` with ``cfg.paper``)."""
    setting = PAPER_SETTING if cfg.paper else DEFAULT_SETTING
    return dataclasses.replace(cfg, **{key: val for key, val in setting.items() if getattr(cfg, key) is None})


def check_output_file(path: str | None, *, option: str = "--trajectories") -> None:
    """Raises :class:`~torchrl_stl.recipes.cli.UserError` unless ``path`` can be written: its folder
    exists and it is not itself a folder (``None`` passes)."""
    from .cli import UserError

    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{option} {path}: is a folder; give a file name")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(f"{option} {path}: folder {parent} does not exist")


def save_trajectories(path: str | Path, *, robot_pos: torch.Tensor, zone_pos: torch.Tensor, colors: Sequence[str],
                      roles: torch.Tensor, tau: int, horizon: int, radius: float, task: str, formula: str) -> Path:
    """Writes the physical traces of a batch of episodes (``torch.save`` of a dict of :data:`TRAJECTORY_KEYS`).

    Args:
        robot_pos: ``[E, H * tau + 1, 2]`` tracked positions, start included (the cube in ManiSkill).
        zone_pos: ``[E, C, Z, 2]`` zone centres.
        colors: the ``C`` colour names.
        roles: ``[E, 3]`` colour index bound to roles ``i, j, k`` (``-1``: the role is not used).
        tau, horizon: low-level steps per skill, high-level steps.
        radius: the zone radius of the metrics.
        task, formula: the task name and the formula (template) text.

    Returns:
        The path.
    """
    E = robot_pos.shape[0]
    if robot_pos.shape != (E, horizon * tau + 1, 2):
        raise ValueError(f"robot_pos must be [E, H * tau + 1, 2] = [{E}, {horizon * tau + 1}, 2], "
                         f"got {tuple(robot_pos.shape)}")
    if zone_pos.shape[:2] != (E, len(colors)) or roles.shape != (E, 3):
        raise ValueError(f"zone_pos {tuple(zone_pos.shape)} / roles {tuple(roles.shape)} do not match E = {E}, "
                         f"C = {len(colors)}")
    data = {"robot_pos": robot_pos.detach().cpu().float(), "zone_pos": zone_pos.detach().cpu().float(),
            "colors": [str(c) for c in colors], "roles": roles.detach().cpu().long(), "tau": int(tau),
            "horizon": int(horizon), "radius": float(radius), "task": str(task), "formula": str(formula)}
    torch.save(data, path)
    return Path(path)


def load_trajectories(path: str | Path) -> dict:
    """Reads a ``--trajectories`` file (see :func:`save_trajectories`); checks its keys."""
    data = torch.load(path, weights_only=True)
    missing = [k for k in TRAJECTORY_KEYS if k not in data]
    if missing:
        raise ValueError(f"{path}: not a trajectories file (missing {missing})")
    return data


def trajectories_task_success(data: dict, *, radius: float | None = None) -> dict:
    """Ground-truth task success of a ``--trajectories`` record, re-scored at ``radius``.

    Args:
        data: the dict of :func:`load_trajectories`.
        radius: zone radius (``None``: the record's).

    Returns:
        ``{"task_success": [E] bool, "physical_robustness": [E], "task_success_rate": float, "radius": float}``.

    Examples:
        >>> data = {"robot_pos": torch.tensor([[[0.6, 0.0], [0.3, 0.0], [0.1, 0.0]]]),
        ...         "zone_pos": torch.tensor([[[[0.0, 0.0]], [[0.0, 5.0]]]]), "colors": ["red", "blue"],
        ...         "roles": torch.tensor([[-1, -1, -1]]), "tau": 1, "horizon": 2, "radius": 0.05,
        ...         "task": "F[0,2] (red > 0.9)", "formula": "F[0,2] (red > 0.9)"}
        >>> trajectories_task_success(data)["task_success_rate"], trajectories_task_success(data, radius=0.25)["task_success_rate"]
        (0.0, 1.0)
    """
    from ..metrics import physical_robustness
    from ..stl import parse
    from ..tasks import ROLES

    r = float(data["radius"] if radius is None else radius)
    roles = torch.as_tensor(data["roles"], dtype=torch.long)
    if (roles >= 0).any():  # a role template
        phi = parse(data["formula"], signals=ROLES)
        rho = physical_robustness(phi, data["robot_pos"], data["zone_pos"], tau=int(data["tau"]), radius=r,
                                  roles=roles)
    else:
        phi = parse(data["formula"], signals=tuple(data["colors"]))
        rho = physical_robustness(phi, data["robot_pos"], data["zone_pos"], tau=int(data["tau"]), radius=r)
    ok = rho > 0
    return {"task_success": ok, "physical_robustness": rho,
            "task_success_rate": float(ok.double().mean()) if ok.numel() else float("nan"), "radius": r}


def planner_choices(*, baseline: bool = False) -> list[str]:
    """The ``--planner`` choices: the registered planner names
    (:func:`~torchrl_stl.modules.planners.register_planner`), and ``vfs`` with ``baseline``."""
    from ..modules.planners import planner_names

    return planner_names() + (["vfs"] if baseline else [])


def make_planner(planner, env, objective, *, candidates: int, horizon: int, iterations: int = 4, seed: int = 0,
                 dtype: torch.dtype | None = None, chunk_size: int = 10_000, choices: torch.Tensor | None = None,
                 switch_penalty: float = 0.0, sticky: float = 0.0, batch: int | None = None):
    """A planner from a registered name or a factory, searching over ``choices``.

    Args:
        planner: a registered name (``rs``, ``cem``, ``mppi``, ``exhaustive``, or one added with
            :func:`~torchrl_stl.modules.planners.register_planner`; ``vfs`` is ``rs``), or a factory
            ``(env, objective, **options) -> planner`` (a planner class whose ``__init__`` takes them
            too), called with the options below that its signature names (all with ``**kwargs``).
        env: the model env.
        objective: ``traj [B, N, T, k] -> [B, N]``.
        candidates: passed as ``num_candidates``.
        horizon, iterations, seed, dtype, chunk_size, choices, switch_penalty, sticky: the planner
            options (see :class:`~torchrl_stl.modules.planners.SkillSequencePlanner`).
        batch: episodes planned at once (for factories that want it).

    Returns:
        The planner (checked against :class:`~torchrl_stl.modules.planners.Planner`).
    """
    from ..modules.planners import check_planner, get_planner
    from ..modules.planners.registry import call_factory

    if isinstance(planner, str):
        factory = get_planner("rs" if planner == "vfs" else planner)
    elif callable(planner):
        factory = planner
    else:
        raise TypeError(f"planner must be a registered name or a factory, got {type(planner).__name__}")
    out = call_factory(factory, env, objective, horizon=horizon, num_candidates=candidates, iterations=iterations,
                       seed=seed, dtype=dtype, chunk_size=chunk_size, choices=choices,
                       switch_penalty=switch_penalty, sticky=sticky, batch=batch)
    check_planner(out)
    return out


def resolve_planner(cfg, planner=None):
    """What a recipe plans with: ``cfg`` resolved (:func:`resolve_setting`) with its ``planner``
    field naming it, and either a factory (name or callable) or a ready planner object.

    Args:
        cfg: an :class:`EvaluateConfig` or :class:`~torchrl_stl.recipes.plan.PlanConfig`.
        planner: ``None`` (``cfg.planner``); a registered name (replaces ``cfg.planner``); a
            factory (a callable or a planner class, see :func:`make_planner`), named by its
            registered name or its ``__name__``; or a ready planner object (a
            :class:`~torchrl_stl.modules.planners.RetargetablePlanner`), named by its class.

    Returns:
        ``(cfg, factory, ready)``: exactly one of ``factory`` and ``ready`` is not ``None``.
    """
    from torchrl.modules.planners import MPCPlannerBase

    from ..modules.planners import check_planner, get_planner
    from ..modules.planners.protocol import implements
    from ..modules.planners.registry import name_of

    if planner is None or isinstance(planner, str):
        cfg = resolve_setting(cfg if planner is None else dataclasses.replace(cfg, planner=planner))
        if cfg.planner != "vfs" or not isinstance(cfg, EvaluateConfig):
            get_planner(cfg.planner)  # unknown names fail before the assets load
        return cfg, cfg.planner, None
    if not isinstance(planner, type) and (implements(planner, "plan") or isinstance(planner, MPCPlannerBase)):
        check_planner(planner, need_set_objective=True)
        return resolve_setting(dataclasses.replace(cfg, planner=type(planner).__name__)), None, planner
    if callable(planner):
        label = name_of(planner) or getattr(planner, "__name__", type(planner).__name__)
        return resolve_setting(dataclasses.replace(cfg, planner=label)), planner, None
    raise TypeError(f"planner must be a registered name, a factory or a planner object, got {type(planner).__name__}")


def _reference_for(template, assign, horizon, k, level):
    from ..modules.planners import ReferenceMSEObjective, reference_trajectory
    from ..tasks import ROLES

    refs = torch.stack([reference_trajectory([int(a[ROLES.index(r)]) for r in template.reach], horizon, k,
                                             level=level) for a in assign])
    return ReferenceMSEObjective(refs)


def evaluate(cfg: EvaluateConfig, *, planner=None, skills=None, dynamics=None, skill_env=None,
             progress: bool = True) -> dict:
    """Runs the evaluation; returns the summary (and per-episode records under ``"per_episode"``).

    With only ``cfg`` this is ``torchrl-stl evaluate``; the keywords swap in objects. Given the
    same configuration, a registered name, its factory or the loaded skills / dynamics give the
    same result as the CLI (timings aside).

    Args:
        cfg: the options.
        planner: ``None`` (``cfg.planner``); a registered name; a factory, called for every batch
            of episodes as ``factory(model_env, objective, *, horizon, choices, batch, num_candidates,
            iterations, seed, dtype, chunk_size, switch_penalty, sticky)`` with the keywords its
            signature names (a planner class whose ``__init__`` names the ones it uses works as
            is); or a ready planner object, reused for every batch: since the objective (each
            episode's role assignment) and the options it may pick change per batch, it must
            implement :class:`~torchrl_stl.modules.planners.RetargetablePlanner`
            (``set_objective(objective, *, choices=None)``, called before each batch) and keeps its
            own seed and budget. The result's ``"planner"`` is the registered name, else the
            factory's ``__name__`` or the object's class name. The ``vfs`` baseline objective is
            used only for the name ``vfs``.
        skills: a :class:`~torchrl_stl.modules.SkillLibrary` instead of ``cfg.skills``.
        dynamics: a :class:`~torchrl_stl.modules.VFSDynamics` instead of ``cfg.dynamics``.
        skill_env: a high-level env (:func:`~torchrl_stl.recipes.loading.make_skill_env`) used for
            every batch instead of a fresh one per batch: its batch size is the batch (``cfg.episodes``
            must be a multiple), its ``tau`` / ``on_reach`` fill or must match the config's, its
            options must be those planned over; layouts come from its own generator. It is not closed.
        progress: show a progress bar.

    Returns:
        The summary dict (what ``--json`` writes).
    """
    from tqdm.auto import tqdm

    from ..envs import VFSWorldModelEnv
    from ..execute import run_episodes
    from ..metrics import (episode_metrics, inside_zones, mean_ci, physical_robustness, verdict_agreement,
                           verdict_confusion)
    from ..tasks import ROLES, RoleSTLObjective, make_task
    from .evaluate_skills import wilson_interval
    from .loading import adopt_skill_env, execution_options, load_assets, make_skill_env, option_choices, resolve

    check_output_file(cfg.trajectories)  # before the long run
    torch.set_num_threads(1)
    name = cfg.planner if planner is None else planner
    baseline = isinstance(name, str) and name == "vfs"
    cfg, factory, ready = resolve_planner(cfg, planner)
    if skill_env is not None:
        cfg = adopt_skill_env(cfg, skill_env, keys=("tau", "on_reach", "batch", "shield"))
        if cfg.episodes % cfg.batch:
            raise ValueError(f"episodes = {cfg.episodes} is not a multiple of the given skill_env's batch {cfg.batch}")
    skills, dynamics = load_assets(cfg, skills=skills, dynamics=dynamics)
    cfg, options, dynamics = execution_options(cfg, skills, dynamics, skill_env=skill_env)
    avoid_mode = cfg.avoid
    cfg = dataclasses.replace(cfg, **{key: resolve(getattr(cfg, key), skills, key)
                                                        for key in ("horizon", "tau", "metric_radius", "batch",
                                                                    "on_reach", "eps_reach", "eps_avoid")})
    template = make_task(cfg.task, horizon=cfg.horizon, eps_reach=cfg.eps_reach, eps_avoid=cfg.eps_avoid)
    shared_env = None  # ManiSkill: one simulator for every episode (a scene costs far more than a reset)
    k = skills.k
    dtype = {"float32": None, "bfloat16": torch.bfloat16}[cfg.dtype]
    g = torch.Generator().manual_seed(cfg.seed)
    per, times, evals = [], [], 0
    kept = {"robot_pos": [], "zone_pos": [], "roles": []}
    unused = [j for j, r in enumerate(ROLES) if r not in template.roles]
    bar = tqdm(total=cfg.episodes, desc=f"{cfg.task} {cfg.planner}{' closed' if cfg.closed_loop else ''}",
               unit="episode", disable=not progress)
    t_start = time.perf_counter()
    for b0 in range(0, cfg.episodes, cfg.batch):
        B = min(cfg.batch, cfg.episodes - b0)
        assign = torch.stack([torch.randperm(k, generator=g)[: len(ROLES)] for _ in range(B)])  # [B, 3]
        env_kw = dict(tau=cfg.tau, on_reach=cfg.on_reach, options=options, shield=cfg.shield)
        if skill_env is not None:
            senv = skill_env
        elif skills.meta.get("env_name", "zones") == "zones":
            senv = make_skill_env(skills, B, seed=cfg.seed * 100_003 + b0, **env_kw)
        else:
            if shared_env is None:
                shared_env = make_skill_env(skills, B, seed=cfg.seed * 100_003, **env_kw)
            senv = shared_env
        stl = RoleSTLObjective(template.formula, assign)
        objective = _reference_for(template, assign, cfg.horizon, k, cfg.eps_reach) if baseline else stl
        choices = option_choices(options, avoid_mode, template.formula, assignment=assign)
        if ready is not None:
            ready.set_objective(objective, choices=choices)
            batch_planner = ready
        else:
            batch_planner = make_planner(factory, VFSWorldModelEnv(dynamics), objective, candidates=cfg.candidates,
                                         horizon=cfg.horizon, iterations=cfg.iterations, seed=cfg.seed + b0,
                                         dtype=dtype, switch_penalty=cfg.switch_penalty, sticky=cfg.sticky,
                                         chunk_size=max(1, cfg.chunk_rows // B), choices=choices, batch=B)
        ep = run_episodes(senv, batch_planner, horizon=cfg.horizon, closed_loop=cfg.closed_loop)
        inside = inside_zones(ep.robot_pos[:, 1:], ep.zone_pos, cfg.metric_radius)
        reach = torch.tensor([[ROLES.index(r) for r in template.reach]] * B, dtype=torch.long)
        avoid = torch.tensor([[ROLES.index(r) for r in template.avoid]] * B, dtype=torch.long).reshape(B, -1)
        reach, avoid = assign.gather(1, reach), assign.gather(1, avoid) if avoid.numel() else avoid
        m = episode_metrics(inside, reach, avoid)
        realised = stl(ep.vfs[:, None])[:, 0]
        predicted = stl(ep.predicted_vfs[:, None])[:, 0]
        roles = assign.clone()
        roles[:, unused] = -1
        physical = physical_robustness(template.formula, ep.robot_pos, ep.zone_pos, tau=cfg.tau,
                                       radius=cfg.metric_radius, roles=roles)
        if cfg.trajectories:
            kept["robot_pos"].append(ep.robot_pos)
            kept["zone_pos"].append(ep.zone_pos)
            kept["roles"].append(roles)
        for i in range(B):
            per.append({"colors": {r: skills.names[int(assign[i, j])] for j, r in enumerate(ROLES)},
                        "success": bool(m["success"][i]), "strict_success": bool(m["strict_success"][i]),
                        "noc": int(m["noc"][i]), "realised_robustness": float(realised[i]),
                        "predicted_robustness": float(predicted[i]),
                        "task_success": bool(physical[i] > 0), "physical_robustness": float(physical[i]),
                        "skills": [options.label(s) for s in ep.skills[i].tolist()]})
        times.extend(ep.plan_time_s)
        evals += ep.evaluations * B
        bar.update(B)
    bar.close()
    if shared_env is not None:
        shared_env.env.close()
    n = len(per)
    succ = sum(p["success"] for p in per)
    strict = sum(p["strict_success"] for p in per)
    noc = mean_ci([p["noc"] for p in per])
    rr = mean_ci([p["realised_robustness"] for p in per])
    pr = mean_ci([p["predicted_robustness"] for p in per])
    wall = time.perf_counter() - t_start
    task_ok = torch.tensor([p["task_success"] for p in per], dtype=torch.bool)
    n_ok = int(task_ok.sum())
    predicted_rho = [p["predicted_robustness"] for p in per]
    realised_rho = [p["realised_robustness"] for p in per]
    if cfg.trajectories:
        save_trajectories(cfg.trajectories, robot_pos=torch.cat(kept["robot_pos"]), zone_pos=torch.cat(kept["zone_pos"]),
                          colors=skills.names, roles=torch.cat(kept["roles"]), tau=cfg.tau, horizon=cfg.horizon,
                          radius=cfg.metric_radius, task=cfg.task, formula=str(template.formula))
    return {
        "env": skills.meta.get("env_name", "zones"),
        "task": cfg.task, "formula": str(template.formula), "planner": cfg.planner, "closed_loop": cfg.closed_loop,
        "avoid": avoid_mode, "shield": cfg.shield, "paper": cfg.paper, "switch_penalty": cfg.switch_penalty,
        "episodes": n, "success_rate": succ / n, "success_rate_ci95": list(wilson_interval(succ, n)),
        "strict_success_rate": strict / n, "strict_success_rate_ci95": list(wilson_interval(strict, n)),
        "noc_mean": noc[0], "noc_ci95": [max(0.0, noc[1]), noc[2]],  # normal interval, clipped at 0
        "realised_robustness_mean": rr[0], "predicted_robustness_mean": pr[0],
        "realised_satisfaction_rate": sum(p["realised_robustness"] > 0 for p in per) / n,
        "task_success_rate": n_ok / n, "task_success_rate_ci95": list(wilson_interval(n_ok, n)),
        "task_success_radius": cfg.metric_radius,
        "verdict_agreement": verdict_agreement(predicted_rho, task_ok),
        "verdict_confusion": verdict_confusion(predicted_rho, task_ok),
        "realised_verdict_agreement": verdict_agreement(realised_rho, task_ok),
        "realised_verdict_confusion": verdict_confusion(realised_rho, task_ok),
        "planning_time_s_per_episode": sum(times) / n, "planning_calls": len(times),
        "evaluations_per_episode": evals / n, "wall_s": wall,
        "config": dataclasses.asdict(cfg), "per_episode": per,
    }


def _shield_arg(text: str):
    if text.strip().lower() == "off":
        return "off"
    try:
        return float(text)
    except ValueError:
        import argparse

        raise argparse.ArgumentTypeError(f"expected a value threshold in [0, 1] or 'off', got {text!r}") from None


def add_option_arguments(p) -> None:
    """``--closed-loop`` / ``--open-loop``, ``--avoid``, ``--shield`` and ``--paper`` (plan and evaluate)."""
    from .cli import number
    from .loading import AVOID_MODES

    loop = p.add_mutually_exclusive_group()
    loop.add_argument("--closed-loop", dest="closed_loop", action="store_true", default=None,
                      help="re-plan after every high-level step")
    loop.add_argument("--open-loop", dest="closed_loop", action="store_false", help="execute the first plan")
    p.add_argument("--avoid", choices=AVOID_MODES,
                   help="formula: each goal's option avoids what the formula keeps away from (default with "
                        "reach-avoid skills); search: the planner picks avoid sets too; none: reach only (the paper)")
    p.add_argument("--shield", type=_shield_arg, metavar="V|off",
                   help="value shield at execution: retreat while an avoided colour's value exceeds V and the goal's "
                        "(default: the skills' own, 0.5 for the default ZoneEnv skills, none for the paper's; off: none)")
    p.add_argument("--switch-penalty", type=number(0.0, None), metavar="C",
                   help=f"planner tie-break: score minus C per change of option (default {DEFAULT_SETTING['switch_penalty']}, "
                        "--paper 0)")
    p.add_argument("--sticky", type=number(0.0, 1.0, open_high=True), metavar="P",
                   help=f"half of the first candidates repeat their previous option with probability P per step "
                        f"(default {DEFAULT_SETTING['sticky']}, --paper 0)")
    p.add_argument("--paper", action="store_true",
                   help="the paper's configuration: its reach skills and 2x1024 dynamics, random shooting 10k, "
                        "open loop, no avoid sets, eps 0.9 / 0.2")


def add_parser(sub) -> None:
    from .cli import add_execution_arguments, count, number

    p = sub.add_parser("evaluate", help="the paper's experiments: SR / strict SR / NoC over random episodes")
    p.add_argument("--task", default="phi1", help="phi1 | phi2 | phi3 | a template over roles i, j, k")
    p.add_argument("--episodes", type=count(1, 1_000_000), default=100)
    names = planner_choices()
    p.add_argument("--planner", choices=planner_choices(baseline=True),
                   help=f"one of the registered planners ({', '.join(names)}) or vfs (the paper's VFS baseline: "
                        f"rs on the MSE to a reference VFS trajectory); default {DEFAULT_SETTING['planner']} "
                        f"(--paper: {PAPER_SETTING['planner']})")
    p.add_argument("--candidates", type=count(1, 10_000_000),
                   help=f"default {DEFAULT_SETTING['candidates']} (--paper: {PAPER_SETTING['candidates']})")
    p.add_argument("--iterations", type=count(1, 1000), default=EvaluateConfig.iterations)
    add_execution_arguments(p)
    add_option_arguments(p)
    p.add_argument("--eps-reach", type=number(0.0, 1.0), help="reach threshold (default: the env's, 0.9)")
    p.add_argument("--eps-avoid", type=number(0.0, 1.0), help="avoid threshold (default: the env's, zones 0.2, maniskill 0.7)")
    p.add_argument("--metric-radius", type=number(0.0, None, open_low=True), help="SR / NoC contact radius (default: the env's zone radius)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch", type=count(1, 100_000), help="episodes per planning batch (default: the env's)")
    p.add_argument("--dtype", default=EvaluateConfig.dtype, choices=["float32", "bfloat16"])
    p.add_argument("--skills")
    p.add_argument("--dynamics")
    p.add_argument("--json")
    p.add_argument("--trajectories", metavar="PATH",
                   help="write the physical traces (torch.save dict: robot_pos, zone_pos, roles, ...) here")

    def _run(args):
        from ..modules.planners import PlanningError
        from ..stl import STLSyntaxError
        from .cli import UserError, _write_json, check_output_path

        check_output_path(args.json, option="--json")  # before the run
        cfg = EvaluateConfig(task=args.task, episodes=args.episodes, planner=args.planner, candidates=args.candidates,
                             iterations=args.iterations, horizon=args.horizon, tau=args.tau,
                             closed_loop=args.closed_loop, avoid=args.avoid, shield=args.shield, paper=args.paper,
                             switch_penalty=args.switch_penalty, sticky=args.sticky,
                             eps_reach=args.eps_reach, eps_avoid=args.eps_avoid,
                             metric_radius=args.metric_radius, seed=args.seed, batch=args.batch, dtype=args.dtype,
                             on_reach=args.on_reach, env=args.env, skills=args.skills, dynamics=args.dynamics,
                             trajectories=args.trajectories)
        try:
            res = evaluate(cfg)
        except (STLSyntaxError, PlanningError) as e:
            raise UserError(str(e)) from None
        lo, hi = res["success_rate_ci95"]
        print(f"{res['env']} {res['task']} ({res['formula']}), planner {res['planner']}"
              f"{' closed loop' if res['closed_loop'] else ' open loop'}, avoid {res['avoid']}"
              f"{', shield ' + str(res['shield']) if res['shield'] is not None else ''}"
              f"{', paper setting' if res['paper'] else ''}, {res['episodes']} episodes")
        print(f"  SR {res['success_rate']:.3f} [{lo:.3f}, {hi:.3f}]   strict SR {res['strict_success_rate']:.3f}   "
              f"NoC {res['noc_mean']:.1f} [{res['noc_ci95'][0]:.1f}, {res['noc_ci95'][1]:.1f}]")
        print(f"  robustness: predicted {res['predicted_robustness_mean']:+.3f}, realised "
              f"{res['realised_robustness_mean']:+.3f} (satisfied in {100 * res['realised_satisfaction_rate']:.0f}%)"
              f"   planning {res['planning_time_s_per_episode']:.2f} s / episode")
        tlo, thi = res["task_success_rate_ci95"]
        print(f"  task success {res['task_success_rate']:.3f} [{tlo:.3f}, {thi:.3f}] (formula on the physical trace, "
              f"radius {res['task_success_radius']})   verdict (rho > 0) = task success: predicted {res['verdict_agreement']:.2f}, "
              f"realised VFS {res['realised_verdict_agreement']:.2f}")
        print(f"  ({METRICS_LEGEND})")
        if args.trajectories:
            print(f"  trajectories {args.trajectories}")
        _write_json(args.json, res)
        return 0

    p.set_defaults(func=_run)
