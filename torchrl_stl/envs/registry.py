"""The low-level envs by name (``zones`` or ``maniskill``): one :class:`EnvSpec` each.

A spec holds everything the recipes need to know about an env: how to build it, its execution and
task defaults, whether its episodes share one simulator, and how to draw it. Recipes look it up
once (:func:`env_spec`, or :func:`spec_of` for a skill library) instead of branching on the name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping

import torch

from .zones import ZoneEnv

__all__ = ["EnvSpec", "ENV_SPECS", "ENV_NAMES", "ENV_DEFAULTS", "env_spec", "spec_of", "env_defaults",
           "make_goal_env", "make_low_env"]


def _make_zones(batch: int, *, goal, max_steps: int | None, seed: int, **kwargs):
    return ZoneEnv([batch], goal=goal, max_steps=max_steps, seed=seed, **kwargs)


def _make_maniskill(batch: int, *, goal, max_steps: int | None, seed: int, device=None, **kwargs):
    from .maniskill import ManiSkillZonesEnv  # optional: needs the maniskill extra

    if device is not None and torch.device(device).type == "cuda":
        kwargs.setdefault("sim_backend", "physx_cuda")  # the GPU simulator (and renderer): its tensors on CUDA
    if max_steps is not None:
        kwargs.setdefault("max_episode_steps", max_steps)
    return ManiSkillZonesEnv(batch, goal=goal, seed=seed, **kwargs)


@dataclass(frozen=True)
class EnvSpec:
    """What the recipes know about one low-level env.

    Attributes:
        name: the env's name (``--env``, ``skills.meta["env_name"]``).
        factory: ``factory(batch, *, goal, max_steps, seed, **env_kwargs)`` builds the batched,
            goal-conditioned env (``max_steps``: the time limit; ``None`` keeps the env's own,
            ``0`` none, as ManiSkill's ``max_episode_steps``).
        defaults: execution and task defaults: ``tau`` (low-level steps per skill), ``horizon``
            (high-level steps), ``metric_radius`` (the SR / NoC contact test), ``batch`` (episodes
            per batch), ``on_reach`` (SkillEnv), ``shield`` (value shield, ``None``: none),
            ``skill_max_steps`` (a skill evaluation's episode length), ``eps_reach`` /
            ``eps_avoid`` (the task templates' thresholds). A skill library's own
            ``meta["defaults"]`` override them (:meth:`defaults_for`).
        low_env_kwargs: keyword arguments of the goal-free env under a SkillEnv.
        one_simulator: its episodes share one simulator, re-seeded per episode, one env per
            process (ManiSkill's CPU backend: building a scene costs far more than a reset).
        arena: half-width of the square drawn as the walls.
        zone_radius: the zones' radius in pictures.
        heading: whether pictures show the robot's heading.
        skill_algo: how ``train-skills`` trains its skills by default: ``"ppo"`` (many cheap
            batched steps) or ``"her"`` (TD3 + hindsight relabeling, for an expensive simulator).
    """

    name: str
    factory: Callable
    defaults: Mapping = field(default_factory=dict)
    low_env_kwargs: Mapping = field(default_factory=dict)
    one_simulator: bool = False
    arena: float = 2.4
    zone_radius: float = 0.25
    heading: bool = True
    skill_algo: str = "ppo"

    def make(self, batch: int, *, goal=None, max_steps: int | None = None, seed: int, **kwargs):
        """The batched env (see ``factory``)."""
        return self.factory(batch, goal=goal, max_steps=max_steps, seed=seed, **kwargs)

    def make_low(self, batch: int, *, seed: int, **kwargs):
        """The goal-free env under a :class:`~torchrl_stl.envs.SkillEnv`: no goal, no time limit."""
        return self.factory(batch, goal=None, max_steps=None, seed=seed, **{**kwargs, **self.low_env_kwargs})

    def defaults_for(self, skills=None) -> dict:
        """The env's :attr:`defaults`, updated with ``skills.meta["defaults"]`` (the skills' own)."""
        own = {} if skills is None else skills.meta.get("defaults", {})
        return {**self.defaults, **own}

    def plot_geometry(self) -> dict:
        """Keyword arguments of :func:`~torchrl_stl.viz.plot_zones` for this env."""
        return {"arena": self.arena, "zone_radius": self.zone_radius}


ENV_SPECS = {
    "zones": EnvSpec(
        "zones", _make_zones,
        defaults={"tau": 100, "horizon": 24, "metric_radius": 0.25, "batch": 100, "on_reach": "continue",
                  "shield": None, "skill_max_steps": 500, "eps_reach": 0.9, "eps_avoid": 0.2}),
    # ManiSkill pushes are short: V_j < 0.2 would be false at almost every start, which would leave
    # G(avoid) no say in the plan, so its avoid threshold is higher (docs/RESULTS.md)
    "maniskill": EnvSpec(
        "maniskill", _make_maniskill,
        defaults={"tau": 50, "horizon": 6, "metric_radius": 0.05, "batch": 1, "on_reach": "hold", "shield": None,
                  "skill_max_steps": 50, "eps_reach": 0.9, "eps_avoid": 0.7},
        low_env_kwargs={"max_episode_steps": 0}, one_simulator=True, arena=0.3, zone_radius=0.05, heading=False,
        skill_algo="her"),
}
ENV_NAMES = tuple(ENV_SPECS)
ENV_DEFAULTS = {name: dict(spec.defaults) for name, spec in ENV_SPECS.items()}


def env_spec(name: str) -> EnvSpec:
    """The spec of env ``name``; ``ValueError`` naming the known ones otherwise."""
    if name not in ENV_SPECS:
        raise ValueError(f"unknown env {name!r}; choose from {ENV_NAMES}")
    return ENV_SPECS[name]


def spec_of(skills) -> EnvSpec:
    """The spec of the env a skill library was trained on (``skills.meta["env_name"]``, ZoneEnv if unset)."""
    return env_spec(skills.meta.get("env_name", "zones"))


def env_defaults(name: str) -> dict:
    """The defaults of env ``name`` (:attr:`EnvSpec.defaults`)."""
    return dict(env_spec(name).defaults)


def make_goal_env(name: str, batch: int, *, goal, max_steps: int | None, seed: int, **kwargs):
    """A batched low-level env: ``ZoneEnv([batch], ...)`` or ``ManiSkillZonesEnv(batch, ...)`` (:meth:`EnvSpec.make`)."""
    return env_spec(name).make(batch, goal=goal, max_steps=max_steps, seed=seed, **kwargs)


def make_low_env(name: str, batch: int, *, seed: int, **kwargs):
    """The goal-free low-level env under a SkillEnv (:meth:`EnvSpec.make_low`); ManiSkill's CPU
    backend runs one env per process, so ``batch`` must be 1 there."""
    return env_spec(name).make_low(batch, seed=seed, **kwargs)

