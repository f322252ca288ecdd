"""Pretrained assets shipped with the package, each made by the project's own recipes.

``assets/zones/skills/``: the ZoneEnv skill library (``torchrl-stl train-skills``), with its
``manifest.json`` (command, config, seed, git commit, training time, measured metrics).
``assets/zones/dynamics/``: the VFS dynamics model (``torchrl-stl train-dynamics``), with its manifest.
``assets/maniskill/skills/`` and ``assets/maniskill/dynamics/``: the same for PushCubeToZones-v1
(the push skill from ``torchrl-stl train-skills --env maniskill``).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["asset_path", "default_skills_path", "default_dynamics_path"]

ROOT = Path(__file__).resolve().parent


def asset_path(*parts: str) -> Path:
    return ROOT.joinpath(*parts)


def default_skills_path(env: str = "zones") -> Path:
    """Folder of the shipped skills of ``env`` (``"zones"`` or ``"maniskill"``)."""
    return asset_path(env, "skills")


def default_dynamics_path(env: str = "zones") -> Path:
    """Folder of the shipped VFS dynamics model of ``env``."""
    return asset_path(env, "dynamics")
