"""Loading the shipped (or given) assets, with user-facing errors."""

from __future__ import annotations

from pathlib import Path

__all__ = ["load_skills", "load_dynamics", "make_skill_env", "resolve"]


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
    """``value``, or the default ``key`` of the skills' env (``envs.registry.ENV_DEFAULTS``)."""
    from ..envs.registry import env_defaults

    return env_defaults(skills.meta.get("env_name", "zones"))[key] if value is None else value


def make_skill_env(skills, batch: int, *, seed: int, tau: int | None = None, on_reach: str | None = None,
                   max_steps: int | None = None):
    """The SkillEnv the skills were trained for: their low-level env (``skills.meta["env_name"]``,
    with its config), no goal and no time limit, recording the tracked position and the zone
    flags; ``tau`` and ``on_reach`` default to the env's (``ENV_DEFAULTS``)."""
    from ..envs import SkillEnv
    from ..envs.registry import make_low_env

    low = make_low_env(skills.meta.get("env_name", "zones"), batch, seed=seed, **skills.meta.get("env", {}))
    return SkillEnv(low, skills, tau=resolve(tau, skills, "tau"), on_reach=resolve(on_reach, skills, "on_reach"),
                    max_steps=max_steps, record=(getattr(low, "position_key", "robot_pos"), "inside"))
