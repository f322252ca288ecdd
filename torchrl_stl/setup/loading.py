"""Loading the shipped (or given) assets, with user-facing errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch
from torchrl.envs import TransformedEnv

from ..assets import default_dynamics_path, default_skills_path
from ..envs import SkillEnv
from ..envs.contract import EnvContract, get_env
from ..envs.registry import contract_of
from ..errors import OptionError
from ..modules.dynamics import DynamicsCheckpointError, VFSDynamics
from ..modules.options import OptionSet
from ..modules.skills import SkillCheckpointError, SkillLibrary
from ..tasks import role_names
from ..transforms import VFSTransform

__all__ = ["load_skills", "load_dynamics", "load_assets", "make_skill_env", "resolve", "resolve_defaults",
           "default_options", "option_setup", "option_choices", "adopt_skill_env", "check_skill_env_options",
           "AVOID_MODES"]

# How the high-level actions avoid: "formula" (each goal with the avoid set the formula implies),
# "search" (the planner searches every (goal, avoid set) option), "none" (reach only: the paper).
AVOID_MODES = ("formula", "search", "none")


def library_kind(path: str | Path, error=SkillCheckpointError) -> str | None:
    """The ``kind`` of the skill library saved in ``path`` (its manifest's; ``None`` without one).

    Raises:
        ``error``: a manifest that is not a JSON object.
    """
    from ..files import read_json_object

    man = Path(path) / "manifest.json"
    return read_json_object(man, error, what="skill manifest").get("kind") if man.exists() else None


def load_library(path: str | Path):
    """The skill library saved in ``path``: a :class:`~torchrl_stl.modules.SkillLibrary`, or a
    :class:`~torchrl_stl.envs.maniskill.pixel_skills.PixelSkillLibrary` where its manifest says so."""
    from ..envs.maniskill.pixel_skills import PIXEL_KIND, PixelSkillLibrary

    return PixelSkillLibrary.load(path) if library_kind(path) == PIXEL_KIND else SkillLibrary.load(path)


def load_skills(path: str | None = None, *, env: str | EnvContract | None = None, paper: bool = False):
    """A skill library: ``path``, a ``train-skills`` run folder, or the shipped asset of ``env``
    (with ``paper``: the paper's reach skills).

    Args:
        path: the skills folder, or ``None`` (the shipped asset).
        env: with ``path``: the env the skills must have been trained for (``None``: the one their
            manifest names, which must be registered); without: whose shipped skills (``None``: zones).
        paper: the paper's shipped skills.

    Raises:
        SkillCheckpointError: (a :class:`~torchrl_stl.errors.UserError`) a missing, corrupt or
            incompatible checkpoint, or skills trained for another env than ``env``.
        EnvContractError: (a ``UserError``) skills whose env is not registered.
    """
    if path:
        p = Path(path)
    else:
        name = "zones" if env is None else get_env(env).name
        p = default_skills_path(name, paper=paper)
        if not p.exists():
            raise SkillCheckpointError(f"env {name!r} has no shipped skills: give them (--skills PATH, or skills=...)")
    if p.is_dir() and (p / "skills").is_dir() and not (p / "skills.pt").exists():
        p = p / "skills"
    lib = load_library(p)
    theirs = lib.meta.get("env_name")
    if path and env is not None:
        mine = get_env(env).name
        if theirs is not None and get_env(theirs).name != mine:
            raise SkillCheckpointError(f"--skills {p} were trained for --env {theirs} (their manifest's env_name), "
                                       f"not --env {mine}; drop --env or give skills trained for {mine}")
        contract_of(lib, env)  # their goals are regions of the env
    else:
        contract_of(lib)  # the env they name is known here
    return lib


def load_dynamics(path: str | None = None, *, skills=None, env: str | None = None, paper: bool = False):
    """A VFS dynamics model: ``path`` or the shipped asset of ``env`` (default: the skills' env;
    with ``paper``: the paper's model); checked against ``skills`` if given.

    Raises:
        DynamicsCheckpointError: (a :class:`~torchrl_stl.errors.UserError`) a missing, corrupt or
            mismatched checkpoint.
    """
    if env is None:
        env = contract_of(skills).name if skills is not None else "zones"
    else:
        env = get_env(env).name
    if not path and not default_dynamics_path(env, paper=paper).exists():
        raise DynamicsCheckpointError(f"env {env!r} has no shipped dynamics model: give one (--dynamics PATH, "
                                      f"or dynamics=...)")
    return VFSDynamics.load(Path(path) if path else default_dynamics_path(env, paper=paper),
                            k=None if skills is None else skills.k, names=None if skills is None else skills.names)


def load_assets(cfg, *, skills=None, dynamics=None):
    """The skills and dynamics of a recipe: the given objects, else loaded from ``cfg.skills`` /
    ``cfg.dynamics`` (or the shipped assets of ``cfg.env``, the paper's with ``cfg.paper``).

    Args:
        cfg: a recipe config (``skills``, ``dynamics``, ``env``, ``paper`` fields).
        skills: a :class:`~torchrl_stl.modules.SkillLibrary`, or ``None``.
        dynamics: a :class:`~torchrl_stl.modules.VFSDynamics` over the skills (or their options), or ``None``.

    Returns:
        ``(skills, dynamics)``.
    """
    for name, obj in (("skills", skills), ("dynamics", dynamics)):
        if obj is not None and getattr(cfg, name):
            raise ValueError(f"give the {name} either as a path (cfg.{name} = {getattr(cfg, name)!r}) or as an object, "
                             f"not both")
    if skills is None:
        skills = load_skills(cfg.skills, env=cfg.env, paper=cfg.paper)
    if dynamics is None:
        env = contract_of(skills, cfg.env).name
        return skills, load_dynamics(cfg.dynamics, skills=skills, env=env, paper=cfg.paper)
    if dynamics.k != skills.k:
        raise ValueError(f"the dynamics model is over k = {dynamics.k} skills, the skill library has {skills.k}")
    if getattr(dynamics, "names", None) and tuple(dynamics.names) != tuple(skills.names):
        raise ValueError(f"the dynamics model was trained for skills {list(dynamics.names)}, not {list(skills.names)}")
    return skills, dynamics


def adopt_skill_env(cfg, skill_env, *, keys=("tau", "on_reach")):
    """``cfg`` with the ``keys`` it leaves ``None`` (of ``tau``, ``on_reach``, ``batch``, ``shield``)
    taken from a given high-level env; ``ValueError`` where a set one differs from the env's.

    Args:
        cfg: a recipe config.
        skill_env: ``TransformedEnv(SkillEnv(...), VFSTransform(...))`` (:func:`make_skill_env`).
        keys: the config fields to match.

    Returns:
        The updated config.
    """
    base = getattr(skill_env, "base_env", skill_env)
    if not isinstance(base, SkillEnv) or "vfs" not in skill_env.observation_spec.keys():
        raise TypeError("skill_env must be a SkillEnv with a VFSTransform (torchrl_stl.setup.make_skill_env), "
                        f"got {type(skill_env).__name__}")
    if len(skill_env.batch_size) != 1:
        raise ValueError(f"skill_env must have one batch dimension, got batch size {tuple(skill_env.batch_size)}")
    own = {"tau": base.tau, "on_reach": base.on_reach, "batch": int(skill_env.batch_size[0]), "shield": base.shield}
    for key in keys:
        given = getattr(cfg, key)
        if key == "shield" and given == "off":
            given = own[key] if own[key] is None else given
        if given is not None and given != own[key]:
            raise ValueError(f"{key} = {given!r} but the given skill_env's is {own[key]!r}")
    return dataclasses.replace(cfg, **{key: own[key] for key in keys if key != "shield"})


def execution_options(cfg, skills, dynamics, *, skill_env=None, env=None):
    """The value shield, options, dynamics over them and avoid mode of a ``plan`` / ``evaluate`` run.

    The shield is the given ``skill_env``'s, else ``cfg.shield`` (``"off"``: none; ``None``: the
    skills' own default, :func:`resolve`); then :func:`option_setup`.

    Returns:
        ``(cfg, options, dynamics)`` with ``cfg.shield`` and ``cfg.avoid`` resolved.
    """
    if skill_env is not None:
        shield = getattr(skill_env, "base_env", skill_env).shield
    else:
        shield = None if cfg.shield == "off" else resolve(cfg.shield, skills, "shield", env)
    options, dynamics, avoid_mode = option_setup(skills, dynamics, avoid=cfg.avoid, shield=shield)
    if skill_env is not None:
        check_skill_env_options(skill_env, options)
    return dataclasses.replace(cfg, shield=shield, avoid=avoid_mode), options, dynamics


def check_skill_env_options(skill_env, options) -> None:
    """``ValueError`` unless the given high-level env executes ``options`` (what the planner plans over)."""
    base = getattr(skill_env, "base_env", skill_env)
    if base.options != options:
        raise ValueError(f"the given skill_env executes {base.options.n} other options than the recipe plans over "
                         f"({options.n}); build it with options=torchrl_stl.setup.option_setup(...)[0]")


def resolve(value, skills, key: str, env=None):
    """``value``; else the skills' default ``key`` (:meth:`~torchrl_stl.envs.EnvContract.defaults_for`:
    the skills' own ``meta["defaults"]``, written by the recipe that trained them, e.g. reach-avoid
    skills hold at the goal; else their env's, or ``env``'s)."""
    return value if value is not None else contract_of(skills, env).defaults_for(skills)[key]


def resolve_defaults(cfg, skills, keys, env=None):
    """``cfg`` with its ``None`` fields among ``keys`` filled from the skills' defaults (one lookup,
    :meth:`~torchrl_stl.envs.EnvContract.defaults_for`; ``env``: the env, default ``cfg.env`` or the skills')."""
    defaults = contract_of(skills, env if env is not None else getattr(cfg, "env", None)).defaults_for(skills)
    return dataclasses.replace(cfg, **{key: defaults[key] for key in keys if getattr(cfg, key) is None})


def default_options(skills):
    """The options a skill library executes: every ``(goal, avoid set)`` for reach-avoid skills,
    one per skill otherwise (:class:`~torchrl_stl.modules.options.OptionSet`)."""
    if getattr(skills, "avoid_conditioned", False):
        return OptionSet.reach_avoid(skills.names)
    return OptionSet.reach(skills.names)


def make_skill_env(skills, batch: int, *, seed: int, env=None, tau: int | None = None, on_reach: str | None = None,
                   max_steps: int | None = None, options=None, shield: float | None = None, detour: bool = True,
                   device="cpu"):
    """The high-level env over the skills: ``TransformedEnv(SkillEnv(low, skills), VFSTransform(skills))``
    on a fresh low-level env of ``env`` (an :class:`~torchrl_stl.envs.EnvContract`, a registered
    name or an entry point; ``None``: the env the skills were trained for, ``skills.meta["env_name"]``,
    with their env config ``skills.meta["env"]``), with no goal and no time limit.

    ``tau`` and ``on_reach`` default to the skills' (:func:`resolve`); ``options`` (default: one per
    skill), ``shield`` and ``detour`` are passed to :class:`~torchrl_stl.envs.SkillEnv`; the low-level
    env runs on ``device`` (ManiSkill on CUDA: its GPU simulator), where the skills must be too.

    Examples:
        >>> from torchrl_stl.envs import get_env
        >>> from torchrl_stl.modules import SkillLibrary
        >>> skills = SkillLibrary(("black", "red", "white", "yellow"), 45)
        >>> senv = make_skill_env(skills, 2, seed=0, env="zones", tau=5)
        >>> senv.reset()["vfs"].shape
        torch.Size([2, 4])
    """
    contract = contract_of(skills, env)
    low = contract.make(batch, seed=seed, device=device, **skills.meta.get("env", {}))
    senv = SkillEnv(low, skills, contract=contract, tau=resolve(tau, skills, "tau", contract),
                    on_reach=resolve(on_reach, skills, "on_reach", contract), max_steps=max_steps,
                    options=options, shield=shield, detour=detour)
    return TransformedEnv(senv, VFSTransform(skills))


def option_setup(skills, dynamics, *, avoid: str | None = None, shield: float | None = None):
    """The options the skills execute, the dynamics model over them, and the avoid mode.

    Args:
        skills: the skill library; reach-avoid skills (or a ``shield``) can execute avoid sets.
        dynamics: a VFS dynamics model over these options, or a skill-only model (which then
            reads only each option's goal, :meth:`VFSDynamics.with_options`).
        avoid: one of :data:`AVOID_MODES` (``None``: ``"formula"`` where the skills can avoid,
            else ``"none"``).
        shield: value threshold of SkillEnv's shield (``None``: no shield).

    Returns:
        ``(options, dynamics, avoid)``.

    Raises:
        OptionError: a shield outside ``[0, 1]``, an unknown avoid mode, avoid sets the skills cannot
            execute, or a dynamics model over other options.
    """
    if shield is not None and not 0.0 <= shield <= 1.0:
        raise OptionError(f"--shield is a value threshold in [0, 1], got {shield}")
    can_avoid = getattr(skills, "avoid_conditioned", False) or shield is not None
    mode = avoid or ("formula" if can_avoid else "none")
    if mode not in AVOID_MODES:
        raise OptionError(f"avoid must be one of {', '.join(AVOID_MODES)}, got {mode!r}")
    if mode != "none" and not can_avoid:
        raise OptionError(f"--avoid {mode} needs reach-avoid skills or a value shield (--shield); "
                        f"these skills only reach")
    options = OptionSet.reach_avoid(skills.names) if can_avoid else OptionSet.reach(skills.names)
    if dynamics.n_actions != options.n:
        try:
            dynamics = dynamics.with_options(options)
        except ValueError:
            raise OptionError(f"the dynamics model takes {dynamics.n_actions} actions, the skills execute "
                            f"{options.n} options") from None
    elif dynamics.options is not None and dynamics.options != options:
        raise OptionError("the dynamics model was trained on other options than these skills execute")
    return options, dynamics, mode


def option_choices(options, mode: str, formula, *, assignment=None):
    """The planner's choices (see ``SkillSequencePlanner``) for an avoid mode: ``[B, m]`` option
    indices, or ``None`` (every option) for ``"search"``.

    ``"formula"``: :meth:`OptionSet.for_formula` (each goal with the avoid set the formula scopes
    to it; ``assignment [B, W]`` binds a role formula's ``i, j, k, ...`` to colours); ``"none"``: every
    goal, nothing avoided (one row per assignment)."""
    if mode == "search":
        return None
    if mode == "formula":
        channels = None if assignment is None else role_names(torch.as_tensor(assignment).shape[-1])
        return options.for_formula(formula, channels=channels, assignment=assignment)
    rows = 1 if assignment is None else len(assignment)
    return torch.stack([torch.tensor([options.index(g) for g in range(options.k)])] * rows)
