"""Skill evaluation: deterministic success rate and steps to reach, per skill, on random layouts."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict

__all__ = ["evaluate_skills", "wilson_interval"]


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


@torch.no_grad()
def evaluate_skills(
    skills,
    *,
    episodes: int = 1000,
    max_steps: int = 500,
    seed: int = 12345,
    env_kwargs: dict | None = None,
    batch: int = 4096,
    env_name: str | None = None,
) -> dict:
    """Runs each skill's deterministic policy from ``episodes`` random layouts.

    An episode succeeds when the robot enters a zone of the skill's colour within ``max_steps``
    low-level steps.

    Returns:
        ``{"skills": {name: {"success_rate", "ci95", "mean_steps", "episodes"}}, "max_steps", "seed"}``;
        ``mean_steps`` is over successful episodes.
    """
    from ..envs.registry import make_goal_env

    env_kwargs = dict(env_kwargs or skills.meta.get("env", {}))
    env_name = env_name or skills.meta.get("env_name", "zones")
    if env_name == "maniskill":
        batch = 1  # the CPU simulation backend runs one env per process
    k = skills.k
    goals_all = torch.arange(k).repeat_interleave(episodes)
    steps_all = torch.full((k * episodes,), -1, dtype=torch.long)
    reused = None
    for start in range(0, k * episodes, batch):
        goals = goals_all[start : start + batch]
        n = goals.numel()
        if env_name == "zones":
            env = make_goal_env(env_name, n, goal="random", max_steps=None, seed=seed + start, **env_kwargs)
        else:  # one simulator, reset per episode (building a ManiSkill scene costs far more than a reset)
            if reused is None:
                reused = make_goal_env(env_name, n, goal="random", max_steps=max_steps + 1, seed=seed, **env_kwargs)
            env = reused
        skills.check_env(env)
        goal = torch.nn.functional.one_hot(goals, k).float()
        td = env.reset(TensorDict({"goal": goal}, [n]), set_state=True)
        reached = torch.zeros(n, dtype=torch.bool)
        steps = torch.full((n,), -1, dtype=torch.long)
        for t in range(max_steps):
            td["action"] = skills.act(td["observation"], td["goal"])
            td = env.step(td)["next"]
            hit = (td["inside"] & (goal > 0.5)).any(-1) & ~reached
            steps[hit] = t + 1
            reached |= hit
            if bool(reached.all()):
                break
        steps_all[start : start + n] = steps
    if reused is not None:
        reused.close()
    out = {}
    for i, name in enumerate(skills.names):
        s = steps_all[goals_all == i]
        ok = s > 0
        succ = int(ok.sum())
        out[name] = {
            "success_rate": succ / episodes,
            "ci95": list(wilson_interval(succ, episodes)),
            "mean_steps": float(s[ok].float().mean()) if succ else None,
            "episodes": episodes,
        }
    return {"skills": out, "max_steps": max_steps, "seed": seed}
