"""Goal-conditioned low-level envs by name, for the recipes (``zones`` or ``maniskill``)."""

from __future__ import annotations

__all__ = ["make_goal_env", "ENV_NAMES"]

ENV_NAMES = ("zones", "maniskill")


def make_goal_env(name: str, batch: int, *, goal, max_steps: int | None, seed: int, **kwargs):
    """A batched low-level env: ``ZoneEnv([batch], ...)`` or ``ManiSkillZonesEnv(batch, ...)``.

    ``max_steps`` is the time limit (ManiSkill: its ``max_episode_steps``; ``None`` keeps its own).
    """
    if name == "zones":
        from .zones import ZoneEnv

        return ZoneEnv([batch], goal=goal, max_steps=max_steps, seed=seed, **kwargs)
    if name == "maniskill":
        from .maniskill import ManiSkillZonesEnv

        if max_steps is not None:
            kwargs.setdefault("max_episode_steps", max_steps)
        return ManiSkillZonesEnv(batch, goal=goal, seed=seed, **kwargs)
    raise ValueError(f"unknown env {name!r}; choose from {ENV_NAMES}")
