"""Goal-conditioned low-level envs by name, for the recipes (``zones`` or ``maniskill``)."""

from __future__ import annotations

__all__ = ["make_goal_env", "make_low_env", "ENV_NAMES", "ENV_DEFAULTS", "env_defaults"]

ENV_NAMES = ("zones", "maniskill")

# Execution and task defaults per env: low-level steps per skill, plan horizon (high-level steps),
# the radius of the SR / NoC contact test, episodes per batch (ManiSkill's CPU backend: 1), and
# what a skill does once its goal is reached (SkillEnv on_reach), the episode length of a skill
# evaluation (evaluate-skills), the task templates' predicate thresholds, and the value shield of
# execution (None: none). A skill library's own meta["defaults"] override these (recipes.loading.resolve).
ENV_DEFAULTS = {
    "zones": {"tau": 100, "horizon": 24, "metric_radius": 0.25, "batch": 100, "on_reach": "continue", "shield": None,
              "skill_max_steps": 500, "eps_reach": 0.9, "eps_avoid": 0.2},
    # ManiSkill pushes are short (V = 0.2 is ~22 cm from a disc): V_j < 0.2 is false at the start of
    # 92% of episodes, which would leave G(avoid) no say in the plan; V_j < 0.7 (~6 cm, 7 steps from
    # entering) holds at 97% of starts (docs/RESULTS.md)
    "maniskill": {"tau": 50, "horizon": 6, "metric_radius": 0.05, "batch": 1, "on_reach": "hold", "shield": None,
                  "skill_max_steps": 50, "eps_reach": 0.9, "eps_avoid": 0.7},
}


def env_defaults(name: str) -> dict:
    """The defaults of env ``name`` (see ``ENV_DEFAULTS``)."""
    if name not in ENV_DEFAULTS:
        raise ValueError(f"unknown env {name!r}; choose from {ENV_NAMES}")
    return dict(ENV_DEFAULTS[name])


def make_goal_env(name: str, batch: int, *, goal, max_steps: int | None, seed: int, **kwargs):
    """A batched low-level env: ``ZoneEnv([batch], ...)`` or ``ManiSkillZonesEnv(batch, ...)``.

    ``max_steps`` is the time limit (ManiSkill: its ``max_episode_steps``; ``None`` keeps its own, ``0`` none).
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


def make_low_env(name: str, batch: int, *, seed: int, **kwargs):
    """The goal-free low-level env under a :class:`~torchrl_stl.envs.SkillEnv`: no goal, no time limit.

    ManiSkill's CPU backend runs one env per process, so ``batch`` must be 1 there."""
    if name == "zones":
        return make_goal_env(name, batch, goal=None, max_steps=None, seed=seed, **kwargs)
    if name == "maniskill":
        kwargs["max_episode_steps"] = 0
        return make_goal_env(name, batch, goal=None, max_steps=None, seed=seed, **kwargs)
    raise ValueError(f"unknown env {name!r}; choose from {ENV_NAMES}")
