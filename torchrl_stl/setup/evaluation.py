"""An evaluation of planned episodes, resolved once and run batch by batch.

:func:`prepare_evaluation` resolves an ``evaluate`` config (:func:`~torchrl_stl.setup.resolve_setup`)
and its task into an :class:`Evaluation`, whose :meth:`Evaluation.batch` plans, executes and scores
one batch of episodes; :func:`draw_batches` draws every batch's role colours up front from the seed,
so that batches run in any order (or on Ray workers: :func:`worker_evaluation`, :func:`worker_batch`)
give the serial result. :func:`finish_evaluation` writes the traces and turns the batches' records
into the result (:func:`evaluation_summary`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from ..envs import VFSWorldModelEnv
from ..envs.contract import EnvContract
from ..errors import OptionError
from ..execute import run_episodes
from ..modules.planners import PlanningError, ReferenceMSEObjective, reference_trajectory
from ..modules.planners.factory import make_planner
from ..modules.planners.precision import torch_dtype
from ..results import EpisodeRecord, EvaluationResult
from ..scoring import episode_records, summarize_records
from ..seeding import derive_seed
from ..tasks import ROLES, RoleSTLObjective, resolve_task, role_names
from ..trajectories import save_trajectories
from .loading import make_skill_env, option_choices
from .resolution import Setup, resolve_episode, resolve_formula, resolve_setup

__all__ = ["Evaluation", "prepare_evaluation", "draw_batches", "worker_evaluation", "worker_batch",
           "evaluation_summary", "finish_evaluation", "reference_objective"]


def reference_objective(template, assign, horizon, k, level):
    names = role_names(assign.shape[-1])
    refs = torch.stack([reference_trajectory([int(a[names.index(r)]) for r in template.reach], horizon, k,
                                             level=level) for a in assign])
    return ReferenceMSEObjective(refs)


def draw_batches(cfg, k: int, fixed: torch.Tensor | None = None) -> list[tuple[int, int, torch.Tensor]]:
    """``(first episode, size, role colours [B, W])`` of every batch, drawn in order from ``cfg.seed``
    (``W = 3``; ``fixed [W]``: the same colours in every episode, a formula over the region names)."""
    g = torch.Generator().manual_seed(cfg.seed)
    out = []
    for b0 in range(0, cfg.episodes, cfg.batch):
        B = min(cfg.batch, cfg.episodes - b0)
        if fixed is not None:
            out.append((b0, B, fixed.reshape(1, -1).expand(B, -1).clone()))
        else:
            out.append((b0, B, torch.stack([torch.randperm(k, generator=g)[: len(ROLES)] for _ in range(B)])))
    return out


@dataclass
class Evaluation:
    """What an evaluation resolves once (:func:`prepare_evaluation`): the config (an
    :class:`~torchrl_stl.recipes.evaluation.EvaluateConfig`, every default filled in), the assets,
    the task and how to plan."""

    cfg: object
    contract: EnvContract
    skills: object
    dynamics: object
    options: object
    template: object
    factory: object
    ready: object
    baseline: bool
    setup: Setup | None = None
    shared_env: object = None
    planned: object = None  # the formula the planner scores (resolve_formula)
    fixed_assignment: torch.Tensor | None = None  # [W]: a formula over the region names binds the same regions

    def batch(self, b0: int, B: int, assign: torch.Tensor, skill_env=None) -> dict:
        """Runs and scores the batch of episodes ``b0 .. b0 + B - 1`` with role colours ``assign``."""
        senv = self.env_for(B, b0, skill_env)
        cfg = self.cfg
        stl = RoleSTLObjective(self.planned, assign, pending=cfg.episode_steps > cfg.horizon)
        source = self.template.formula
        sample = None if self.planned is None or str(self.planned) == str(source) else \
            RoleSTLObjective(source, assign, pending=cfg.episode_steps > cfg.horizon)
        ep = run_episodes(senv, self.planner_for(assign, stl, B, b0), horizon=cfg.episode_steps,
                          plan_horizon=cfg.horizon, closed_loop=cfg.closed_loop).to("cpu")  # scored on the CPU
        records, roles = episode_records(ep, template=self.template, assign=assign, objective=stl,
                                         options=self.options, names=self.skills.names, dynamics=self.dynamics,
                                         seed=self.cfg.seed, sample_objective=sample)
        return {"records": records, "regions": ep.regions, "position": ep.position, "layout": ep.layout,
                "roles": roles, "plan_time_s": list(ep.plan_time_s), "evaluations": ep.evaluations * B}

    def close(self) -> None:
        if self.shared_env is not None:
            self.shared_env.env.close()
            self.shared_env = None

    def env_for(self, B: int, b0: int, skill_env=None):
        """The high-level env of the batch starting at episode ``b0``: the given one, a fresh one, or
        the one simulator every batch shares (:attr:`~torchrl_stl.envs.EnvContract.one_simulator`)."""
        cfg = self.cfg
        if skill_env is not None:
            return skill_env
        kw = dict(env=self.contract, tau=cfg.tau, on_reach=cfg.on_reach, options=self.options, shield=cfg.shield,
                  detour=cfg.detour, device=cfg.device)
        if not self.contract.one_simulator:
            return make_skill_env(self.skills, B, seed=derive_seed(cfg.seed, "episodes", b0), **kw)
        if self.shared_env is None:
            self.shared_env = make_skill_env(self.skills, B, seed=derive_seed(cfg.seed, "episodes", 0), **kw)
        self.shared_env.set_seed(derive_seed(cfg.seed, "episodes", b0))  # each batch its own layouts, whoever runs it
        return self.shared_env

    def planner_for(self, assign: torch.Tensor, stl, B: int, b0: int):
        """The batch's planner: the ready one retargeted, or a new one from the factory."""
        cfg, k = self.cfg, self.skills.k
        objective = reference_objective(self.template, assign, cfg.horizon, k, cfg.eps_reach) if self.baseline else stl
        choices = option_choices(self.options, cfg.avoid, self.template.formula, assignment=assign)
        if self.ready is not None:
            self.ready.set_objective(objective, choices=choices)
            return self.ready
        return make_planner(self.factory, VFSWorldModelEnv(self.dynamics, device=cfg.device), objective,
                            candidates=cfg.candidates,
                            horizon=cfg.horizon, iterations=cfg.iterations,
                            seed=derive_seed(cfg.seed, "planner", b0),
                            dtype=torch_dtype(cfg.dtype),
                            switch_penalty=cfg.switch_penalty, sticky=cfg.sticky,
                            chunk_size=max(1, cfg.chunk_rows // B), choices=choices, batch=B)


def prepare_evaluation(cfg, planner, skills, dynamics, skill_env) -> Evaluation:
    """Resolves the config once (:func:`~torchrl_stl.setup.resolve_setup`) and the task (the recipe
    checks the ``trajectories`` path before)."""
    name = cfg.planner if planner is None else planner
    baseline = isinstance(name, str) and name == "vfs"
    setup = resolve_setup(cfg, planner=planner, skills=skills, dynamics=dynamics, skill_env=skill_env,
                          allow_vfs=True, adopt=("tau", "on_reach", "batch", "shield"))
    cfg, contract = setup.cfg, setup.env
    if skill_env is not None and cfg.episodes % cfg.batch:
        raise ValueError(f"episodes = {cfg.episodes} is not a multiple of the given skill_env's batch {cfg.batch}")
    if contract.one_simulator and skill_env is None and cfg.batch > 1 and cfg.episodes % cfg.batch:
        raise OptionError(f"--episodes {cfg.episodes} is not a multiple of --batch {cfg.batch}: every batch runs on "
                          f"the one {contract.name} simulator, built for --batch envs")
    template, fixed = resolve_task(cfg.task, setup.skills.names, horizon=cfg.horizon, eps_reach=cfg.eps_reach,
                                   eps_avoid=cfg.eps_avoid)
    setup, planned = resolve_formula(resolve_episode(setup, template.formula), template.formula)
    cfg = setup.cfg
    if baseline and cfg.episode_steps > cfg.horizon:
        raise PlanningError(f"the vfs baseline plans whole episodes: the formula needs {cfg.episode_steps} steps, "
                            f"raise --horizon to {cfg.episode_steps}")
    return Evaluation(cfg, contract, setup.skills, setup.dynamics, setup.options, template, setup.factory,
                       setup.ready, baseline, setup=setup, planned=planned, fixed_assignment=fixed)


def worker_evaluation(cfg) -> "Evaluation":
    """A worker's evaluation, resolved again from the driver's resolved config (``workers > 1``)."""
    return prepare_evaluation(cfg, None, None, None, None)


def worker_batch(run: "Evaluation", item) -> dict:
    return run.batch(*item)


def evaluation_summary(run: Evaluation, per: list[EpisodeRecord], *, times: list[float], evaluations: int,
             wall: float) -> EvaluationResult:
    """The evaluation's summary (what ``--json`` writes) from the per-episode records."""
    cfg, n = run.cfg, len(per)
    return EvaluationResult(**{
        "env": run.contract.name,
        "task": cfg.task, "formula": str(run.template.formula), "planner": cfg.planner, "closed_loop": cfg.closed_loop,
        "horizon": cfg.horizon, "episode_steps": cfg.episode_steps, "receding_horizon": cfg.episode_steps > cfg.horizon,
        "between_samples": cfg.between_samples, "planned_formula": str(run.planned),
        "avoid": cfg.avoid, "shield": cfg.shield, "detour": cfg.detour, "paper": cfg.paper,
        "switch_penalty": cfg.switch_penalty, **summarize_records(per),
        "planning_time_s_per_episode": sum(times) / n, "planning_calls": len(times),
        "evaluations_per_episode": evaluations / n, "wall_s": wall,
        "config": dataclasses.asdict(cfg), "sources": dict(run.setup.sources) if run.setup else {},
        "per_episode": per,
    })


def finish_evaluation(run: Evaluation, outs: list[dict], *, wall: float) -> EvaluationResult:
    """The result of the batches ``outs`` (:meth:`Evaluation.batch`, in episode order) that took
    ``wall`` seconds; writes the physical traces to ``run.cfg.trajectories`` where it is set."""
    cfg, skills = run.cfg, run.skills
    per = [r for out in outs for r in out["records"]]
    times = [t for out in outs for t in out["plan_time_s"]]
    evals = sum(out["evaluations"] for out in outs)
    if cfg.trajectories:
        regions, roles = (torch.cat([out[key] for out in outs]) for key in ("regions", "roles"))
        position = None if outs[0]["position"] is None else torch.cat([out["position"] for out in outs])
        layout = None if outs[0]["layout"] is None else {
            key: torch.cat([out["layout"][key] for out in outs]) for key in outs[0]["layout"]}
        save_trajectories(cfg.trajectories, regions=regions, names=skills.names, roles=roles, tau=cfg.tau,
                          horizon=cfg.episode_steps, task=cfg.task, formula=str(run.template.formula),
                          env=run.contract.name, position=position, layout=layout)
    return evaluation_summary(run, per, times=times, evaluations=evals, wall=wall)
