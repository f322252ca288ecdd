"""Loading the shipped (or given) assets, with user-facing errors."""

from __future__ import annotations

from pathlib import Path

__all__ = ["load_skills", "load_dynamics", "make_skill_env", "resolve", "default_options"]


def load_skills(path: str | None = None, *, env: str | None = None):
    """A skill library: ``path``, a ``train-skills`` run folder, or the shipped asset of ``env``."""
    from ..assets import default_skills_path
    from ..modules.skills import SkillCheckpointError, SkillLibrary
    from .cli import UserError

    p = Path(path) if path else default_skills_path(env or "zones")
    if p.is_dir() and (p / "skills").is_dir() and not (p / "skills.pt").exists():
        p = p / "skills"
    try:
        return SkillLibrary.load(p)
    except SkillCheckpointError as e:
        raise UserError(str(e)) from None


def load_dynamics(path: str | None = None, *, skills=None, env: str | None = None):
    """A VFS dynamics model: ``path`` or the shipped asset of ``env`` (default: the skills' env);
    checked against ``skills`` if given."""
    from ..assets import default_dynamics_path
    from ..modules.dynamics import DynamicsCheckpointError, VFSDynamics
    from .cli import UserError

    try:
        if env is None:
            env = skills.meta.get("env_name", "zones") if skills is not None else "zones"
        return VFSDynamics.load(Path(path) if path else default_dynamics_path(env),
                                k=None if skills is None else skills.k,
                                names=None if skills is None else skills.names)
    except DynamicsCheckpointError as e:
        raise UserError(str(e)) from None


def resolve(value, skills, key: str):
    """``value``; else the skills' own default (``skills.meta["defaults"][key]``, written by the
    recipe that trained them, e.g. reach-avoid skills hold at the goal); else the default ``key`` of
    the skills' env (``envs.registry.ENV_DEFAULTS``)."""
    from ..envs.registry import env_defaults

    if value is not None:
        return value
    own = skills.meta.get("defaults", {})
    return own[key] if key in own else env_defaults(skills.meta.get("env_name", "zones"))[key]


def default_options(skills):
    """The options a skill library executes: every ``(goal, avoid set)`` for reach-avoid skills,
    one per skill otherwise (:class:`~torchrl_stl.modules.options.OptionSet`)."""
    from ..modules.options import OptionSet

    if getattr(skills, "avoid_conditioned", False):
        return OptionSet.reach_avoid(skills.names)
    return OptionSet.reach(skills.names)


def make_skill_env(skills, batch: int, *, seed: int, tau: int | None = None, on_reach: str | None = None,
                   max_steps: int | None = None, options=None, shield: float | None = None):
    """The high-level env over the skills: ``TransformedEnv(SkillEnv(low, skills), VFSTransform(skills))``
    on the low-level env the skills were trained for (``skills.meta["env_name"]``, with its config),
    with no goal and no time limit, recording the tracked position and the zone flags.

    ``tau`` and ``on_reach`` default to the env's (``ENV_DEFAULTS``); ``options`` (default: one per
    skill) and ``shield`` are passed to :class:`~torchrl_stl.envs.SkillEnv`."""
    from torchrl.envs import TransformedEnv

    from ..envs import SkillEnv
    from ..envs.registry import make_low_env
    from ..transforms import VFSTransform

    low = make_low_env(skills.meta.get("env_name", "zones"), batch, seed=seed, **skills.meta.get("env", {}))
    senv = SkillEnv(low, skills, tau=resolve(tau, skills, "tau"), on_reach=resolve(on_reach, skills, "on_reach"),
                    max_steps=max_steps, record=(getattr(low, "position_key", "robot_pos"), "inside"),
                    options=options, shield=shield)
    return TransformedEnv(senv, VFSTransform(skills))
