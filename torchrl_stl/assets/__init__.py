"""Pretrained assets shipped with the package, each made by the project's own recipes.

``assets/zones/skills/``: the ZoneEnv skill library (``torchrl-stl train-skills``), with its
``manifest.json`` (command, config, seed, git commit, training time, measured metrics).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["asset_path", "default_skills_path"]

ROOT = Path(__file__).resolve().parent


def asset_path(*parts: str) -> Path:
    return ROOT.joinpath(*parts)


def default_skills_path() -> Path:
    """Folder of the shipped ZoneEnv skills."""
    return asset_path("zones", "skills")
