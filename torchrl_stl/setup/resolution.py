"""One setup, resolved once: what a ``plan`` or ``evaluate`` loop needs, from its config.

:func:`resolve_setup` turns a :class:`~torchrl_stl.recipes.evaluation.PlanningOptions` config (and
objects given in place of names and folders) into a :class:`Setup`: the env contract, the skills,
the dynamics over the options they execute, the planner (a factory or a ready object), the device
and dtype, and the config with every default filled in, together with where each value came from
(:attr:`Setup.sources`, printed by ``--explain``). The loops below it read the setup, never the
config's ``None`` fields again. The order of resolution is fixed: the planner setting (default or
the paper's), a given high-level env, the assets, the env, the options (avoid mode and shield),
then the execution defaults (the skills' own, else the env's, else the library's), and last the
default planner (``"auto"``: :func:`~torchrl_stl.modules.planners.factory.choose_planner`, from
the dynamics, the options and the horizon).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from ..envs.contract import DEFAULT_SETTINGS, EnvContract
from ..envs.registry import contract_of
from ..modules.planners import PlanningError
from ..modules.planners.chance import check_chance_setup
from ..modules.planners.factory import AUTO, choose_planner, resolve_planner
from ..seeding import derive_seed
from .loading import adopt_skill_env, execution_options, load_assets

__all__ = ["Setup", "resolve_setup", "resolve_episode", "resolve_formula", "BETWEEN_SAMPLES"]

BETWEEN_SAMPLES = ("tighten", "samples")


@dataclass
class Setup:
    """Everything a plan / evaluate loop needs, resolved once (:func:`resolve_setup`).

    Attributes:
        cfg: the config with every default filled in (``env`` by name).
        env: the low-level env's :class:`~torchrl_stl.envs.EnvContract`.
        skills: the skills (on ``cfg.device``).
        dynamics: the VFS dynamics over :attr:`options` (on ``cfg.device``).
        options: the high-level actions the skills execute (:class:`~torchrl_stl.modules.OptionSet`).
        factory: the planner factory (a registered name or a callable), or ``None``.
        ready: a ready planner object, or ``None`` (exactly one of the two is set).
        skill_env: the high-level env given in place of fresh ones, or ``None``.
        sources: for every resolved field, where its value came from (``"given"``, ``"default
            setting"``, ``"the skills' defaults"``, ``"env zones"``, ...).
    """

    cfg: object
    env: EnvContract
    skills: object
    dynamics: object
    options: object
    factory: object = None
    ready: object = None
    skill_env: object = None
    sources: dict = field(default_factory=dict)

    def explain(self) -> str:
        """One line per config field: its value and where it came from."""
        width = max(len(f.name) for f in dataclasses.fields(self.cfg))
        lines = []
        for f in dataclasses.fields(self.cfg):
            value = getattr(self.cfg, f.name)
            lines.append(f"{f.name:<{width}}  {value!r:<24}  {self.sources.get(f.name, 'config default')}")
        return "\n".join(lines)


def _note_changes(before, after, source: str, sources: dict) -> None:
    for f in dataclasses.fields(after):
        if getattr(before, f.name) != getattr(after, f.name):
            sources[f.name] = source


_EXECUTION_KEYS = ("horizon", "tau", "batch", "on_reach", "eps_reach", "eps_avoid")


def resolve_setup(cfg, *, planner=None, skills=None, dynamics=None, skill_env=None, allow_vfs: bool = False,
                  adopt=("tau", "on_reach", "shield")) -> Setup:
    """Resolves a ``plan`` / ``evaluate`` config once (see the module docstring).

    Args:
        cfg: the config (a :class:`~torchrl_stl.recipes.evaluation.PlanningOptions`); ``cfg.env`` a
            registered name, an entry point or an :class:`~torchrl_stl.envs.EnvContract`.
        planner: see :func:`~torchrl_stl.modules.planners.factory.resolve_planner`.
        skills: any :class:`~torchrl_stl.modules.Skills` in place of ``cfg.skills``.
        dynamics: a :class:`~torchrl_stl.modules.VFSDynamics` in place of ``cfg.dynamics``.
        skill_env: a high-level env used in place of fresh ones; its settings named in ``adopt``
            fill the config's (or must equal them).
        allow_vfs: ``planner="vfs"`` (evaluate's baseline) is allowed.
        adopt: the config fields taken from ``skill_env``.

    Returns:
        The :class:`Setup`.
    """
    sources = {f.name: "given" for f in dataclasses.fields(cfg) if getattr(cfg, f.name) is not None}
    for f in dataclasses.fields(cfg):  # a field left at its class default was not given
        if f.default is not dataclasses.MISSING and getattr(cfg, f.name) == f.default and f.default is not None:
            sources[f.name] = "config default"
    derive_seed(cfg.seed)  # any seed in [0, 2**64 - 1]; else a one-line error before any work
    before = cfg
    cfg, factory, ready = resolve_planner(cfg, planner, allow_vfs=allow_vfs)
    _note_changes(before, cfg, "paper setting (--paper)" if cfg.paper else "default setting", sources)
    if planner is not None:
        sources["planner"] = "given"
    for key, label in (("device", "resolved"), ("dtype", "measured fastest here")):
        if getattr(before, key) != getattr(cfg, key):
            sources[key] = f"{label} ({getattr(before, key)})"
    if skill_env is not None:
        before, cfg = cfg, adopt_skill_env(cfg, skill_env, keys=adopt)
        _note_changes(before, cfg, "the given skill_env", sources)
    given_env = cfg.env
    skills, dynamics = load_assets(cfg, skills=skills, dynamics=dynamics)
    if skill_env is not None:
        contract = getattr(skill_env, "base_env", skill_env).contract
    else:
        contract = contract_of(skills, given_env)
    sources["env"] = "given" if given_env is not None else "the skills' meta['env_name']"
    sources.setdefault("skills", "shipped asset")
    sources.setdefault("dynamics", "shipped asset")
    cfg = dataclasses.replace(cfg, env=contract.name)  # the config records the env by name
    before = cfg
    cfg, options, dynamics = execution_options(cfg, skills, dynamics, skill_env=skill_env, env=contract)
    if before.avoid is None:
        sources["avoid"] = "the skills: 'formula' where they can avoid, else 'none'"
    if before.shield is None:
        sources["shield"] = "the given skill_env" if skill_env is not None else _default_source("shield", skills,
                                                                                                contract)
    skills, dynamics = skills.to(cfg.device), dynamics.to(cfg.device)  # nn.Module.to: in place
    defaults = contract.defaults_for(skills)
    fill = {key: defaults[key] for key in _EXECUTION_KEYS if hasattr(cfg, key) and getattr(cfg, key) is None}
    cfg = dataclasses.replace(cfg, **fill)
    for key in fill:
        sources[key] = _default_source(key, skills, contract)
    n_choices = options.n if cfg.avoid == "search" else options.k
    if factory == AUTO:  # the default planner, now that the dynamics and the options are known
        budget = [key for key in ("candidates", "iterations") if sources.get(key) == "given"]
        if budget:  # a sampling planner's budget was given: the planner that reads it
            factory, why = "cem", f"auto: cem (--{budget[0]} given: a sampling planner's budget)"
        else:
            factory, why = choose_planner(dynamics, n_choices, cfg.horizon)
        cfg = dataclasses.replace(cfg, planner=factory)
        sources["planner"] = why
    elif factory == "chance":  # the chance planner's needs, checked before any env is built
        check_chance_setup(dynamics, n_choices, cfg.horizon)
    return Setup(cfg=cfg, env=contract, skills=skills, dynamics=dynamics, options=options, factory=factory,
                 ready=ready, skill_env=skill_env, sources=sources)


def _default_source(key: str, skills, contract: EnvContract) -> str:
    if key in getattr(skills, "meta", {}).get("defaults", {}):
        return "the skills' defaults (meta['defaults'])"
    if key in contract.defaults:
        return f"the env's defaults ({contract.name})"
    return "library default" if key in DEFAULT_SETTINGS else "config default"


def resolve_episode(setup: Setup, formula) -> Setup:
    """Fills ``episode_steps`` for ``formula`` (a :class:`~torchrl_stl.stl.Formula`): the high-level
    steps an episode runs. Left ``None``, the planning horizon, or the formula's horizon where it is
    longer (then the episode runs by receding horizon: plans of ``horizon`` steps, re-planned after
    every step, so ``closed_loop`` is switched on unless it was given off).

    Raises:
        PlanningError: the formula is longer than the given ``episode_steps``; or a receding
            horizon with ``closed_loop`` given off.

    Returns:
        The setup with ``cfg.episode_steps`` (and maybe ``cfg.closed_loop``) resolved and their sources.
    """
    cfg, sources = setup.cfg, dict(setup.sources)
    need, H = formula.horizon, cfg.horizon
    if cfg.episode_steps is None:
        steps = H if math.isinf(need) or need <= H else int(need)
        sources["episode_steps"] = ("the formula's horizon (longer than --horizon: receding horizon)" if steps > H
                                    else "the planning horizon (--horizon)")
    else:
        steps = int(cfg.episode_steps)
        if not math.isinf(need) and need > steps:
            raise PlanningError(f"the formula needs {need} high-level steps ({formula}), the episode has {steps} "
                                f"(--episode-steps); raise --episode-steps or shorten the formula's intervals")
    closed = cfg.closed_loop
    if steps > H and not closed:
        if sources.get("closed_loop") == "given":
            raise PlanningError(f"an episode of {steps} steps with plans of {H} (--horizon) runs by receding horizon, "
                                f"which re-plans after every step: drop --open-loop, or raise --horizon to {steps}")
        closed = True
        sources["closed_loop"] = "receding horizon (the episode is longer than --horizon)"
    return dataclasses.replace(setup, cfg=dataclasses.replace(cfg, episode_steps=steps, closed_loop=closed),
                               sources=sources)


def resolve_formula(setup: Setup, formula) -> tuple[Setup, object]:
    """The formula the planner scores for ``formula`` (after :func:`resolve_episode`): tightened so
    that a plan satisfied on the high-level samples is satisfied between them
    (:meth:`~torchrl_stl.stl.Formula.tighten_for_sampling`) with ``cfg.between_samples == "tighten"``,
    itself with ``"samples"`` (the paper's reading: the formula on the samples only). A formula with
    a negated until has no negation normal form to tighten: it is planned on the samples, and
    ``between_samples`` says so with its source.

    Raises:
        PlanningError: an unknown ``between_samples``; or a negated until in an episode that runs by
            receding horizon (whose reading of a short plan needs the negation normal form).

    Returns:
        ``(setup, planned formula)``.
    """
    cfg, sources = setup.cfg, dict(setup.sources)
    if cfg.between_samples not in BETWEEN_SAMPLES:
        raise PlanningError(f"between_samples must be one of {', '.join(BETWEEN_SAMPLES)}, got {cfg.between_samples!r}")
    try:
        formula.nnf()
    except ValueError as e:
        if cfg.episode_steps is not None and cfg.episode_steps > cfg.horizon:
            raise PlanningError(f"an episode longer than --horizon runs by receding horizon, which reads the formula in "
                                f"negation normal form: {e}") from None
        if cfg.between_samples == "tighten":
            cfg = dataclasses.replace(cfg, between_samples="samples")
            sources["between_samples"] = "a negated until: no negation normal form to tighten"
        return dataclasses.replace(setup, cfg=cfg, sources=sources), formula
    planned = formula.tighten_for_sampling() if cfg.between_samples == "tighten" else formula
    return setup, planned
