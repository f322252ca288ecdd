"""Loading the shipped (or given) assets, with user-facing errors."""

from __future__ import annotations

from pathlib import Path

__all__ = ["load_skills", "load_dynamics"]


def load_skills(path: str | None = None):
    """A skill library: ``path``, a ``train-skills`` run folder, or the shipped asset."""
    from ..assets import default_skills_path
    from ..modules.skills import SkillCheckpointError, SkillLibrary
    from .cli import UserError

    p = Path(path) if path else default_skills_path()
    if p.is_dir() and (p / "skills").is_dir() and not (p / "skills.pt").exists():
        p = p / "skills"
    try:
        return SkillLibrary.load(p)
    except SkillCheckpointError as e:
        raise UserError(str(e)) from None


def load_dynamics(path: str | None = None, *, skills=None):
    """A VFS dynamics model: ``path`` or the shipped asset; checked against ``skills`` if given."""
    from ..assets import default_dynamics_path
    from ..modules.dynamics import DynamicsCheckpointError, VFSDynamics
    from .cli import UserError

    try:
        return VFSDynamics.load(Path(path) if path else default_dynamics_path(),
                                k=None if skills is None else skills.k,
                                names=None if skills is None else skills.names)
    except DynamicsCheckpointError as e:
        raise UserError(str(e)) from None
