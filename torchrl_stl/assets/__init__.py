"""Pretrained assets shipped with the package, each made by the project's own recipes.

``assets/zones/reach_avoid/``: the default ZoneEnv skills: reach-avoid options that hold at their
goal (``torchrl-stl train-skills --config configs/zones_reach_avoid.json``), with their
``manifest.json`` (command, config, seed, git commit, training time, measured metrics);
``assets/zones/dynamics_reach_avoid/``: their option-conditioned VFS dynamics (``torchrl-stl
train-dynamics``).
``assets/zones/skills/`` and ``assets/zones/dynamics/``: the paper's reach skills and its 2 x 1024
VFS dynamics model (``--paper``); ``assets/zones/dynamics_256/``: a 2 x 256 model of the same.
``assets/maniskill/reach_avoid/``: the default PushCubeToZones-v1 skills: reach-avoid push options
that keep the cube in the gripper's workspace (``torchrl-stl train-skills --env maniskill --config
configs/maniskill_push_avoid.json``, warm-started from the push skill), with their option-conditioned
dynamics ``assets/maniskill/dynamics_reach_avoid/``.
``assets/maniskill/skills/`` and ``assets/maniskill/dynamics/``: the reach-only push skill (``torchrl-stl
train-skills --env maniskill``) and its dynamics (``--paper``).
``assets/zones/ltl2action/`` and ``assets/zones/deepltl/``: the two learned baselines' policies
(``torchrl-stl train-ltl2action`` / ``train-deepltl``, each to its frame budget);
``assets/zones/deepltl_faithful/``: DeepLTL trained in its own zones setting
(``configs/deepltl_faithful.json``), for its faithfulness check.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["asset_path", "default_skills_path", "default_dynamics_path"]

ROOT = Path(__file__).resolve().parent


def asset_path(*parts: str) -> Path:
    return ROOT.joinpath(*parts)


# the default (best measured) assets per env; the paper's configuration uses "skills" / "dynamics"
_DEFAULT = {"zones": ("reach_avoid", "dynamics_reach_avoid"), "maniskill": ("reach_avoid", "dynamics_reach_avoid")}


# the shipped pixel-based assets per env (``--obs pixels``): (skills folder, dynamics folder)
PIXEL_ASSETS = {"maniskill": ("pixel_skills", "dynamics_pixels")}


def pixel_asset_envs() -> list[str]:
    """The envs that ship pixel-based skills (``--obs pixels``)."""
    return list(PIXEL_ASSETS)


def default_skills_path(env: str = "zones", *, paper: bool = False) -> Path:
    """Folder of the shipped skills of ``env`` (``"zones"`` or ``"maniskill"``): the default ones,
    or with ``paper`` the paper's reach skills."""
    name = "skills" if paper else _DEFAULT.get(env, ("skills",))[0]
    return asset_path(env, name)


def default_dynamics_path(env: str = "zones", *, paper: bool = False) -> Path:
    """Folder of the shipped VFS dynamics model of ``env`` (the default one, or the paper's)."""
    name = "dynamics" if paper else _DEFAULT.get(env, (None, "dynamics"))[1]
    return asset_path(env, name)
