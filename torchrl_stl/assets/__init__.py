"""Pretrained assets shipped with the package, each made by the project's own recipes.

``assets/zones/skills/``: the ZoneEnv skill library (``torchrl-stl train-skills``), with its
``manifest.json`` (command, config, seed, git commit, training time, measured metrics).
``assets/zones/dynamics/``: the VFS dynamics model (``torchrl-stl train-dynamics``), with its manifest.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["asset_path", "default_skills_path", "default_dynamics_path"]

ROOT = Path(__file__).resolve().parent


def asset_path(*parts: str) -> Path:
    return ROOT.joinpath(*parts)


def default_skills_path() -> Path:
    """Folder of the shipped ZoneEnv skills."""
    return asset_path("zones", "skills")


def default_dynamics_path() -> Path:
    """Folder of the shipped ZoneEnv VFS dynamics model."""
    return asset_path("zones", "dynamics")
