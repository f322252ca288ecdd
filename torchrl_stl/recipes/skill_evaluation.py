"""Skill evaluation: deterministic success rate and steps to reach, per skill, on random layouts."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict

from ..envs.registry import contract_of
from ..metrics import wilson_interval
from ..modules.skills import observation_of
from ..results import SkillEvaluation

__all__ = ["evaluate_skills", "wilson_interval"]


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
    avoid_prob: float = 0.0,
    device="cpu",
) -> SkillEvaluation:
    """Runs each skill's deterministic policy from ``episodes`` random layouts.

    An episode succeeds when the robot enters a zone of the skill's colour within ``max_steps``
    low-level steps. With ``avoid_prob > 0`` (reach-avoid skills), every other colour is avoided
    with that probability per episode, and an episode that enters an avoid zone first fails.

    Returns:
        ``{"skills": {name: {"success_rate", "ci95", "mean_steps", "episodes", "violation_rate"}},
        "max_steps", "seed", "avoid_prob"}``; ``mean_steps`` is over successful episodes;
        ``violation_rate`` is the fraction of episodes that entered an avoid zone. Envs with an
        ``out_of_workspace(td)`` test (ManiSkill: the cube where the gripper cannot push it back)
        add ``lost_rate``: the fraction of episodes that lost the cube before reaching.

    The envs (and the episodes' bookkeeping) run on ``device``, where the skills must be; the
    layouts and avoid sets are drawn on the CPU, so every device evaluates the same episodes.
    """
    env_kwargs = dict(env_kwargs or skills.meta.get("env", {}))
    spec = contract_of(skills, env_name)
    k = skills.k
    if spec.one_simulator:  # one simulator for every batch, so every batch has the same size
        # the CPU backend runs one env per process; the GPU one (ManiSkill on CUDA) a batch of them
        batch = 1 if torch.device(device).type == "cpu" else math.gcd(min(batch, k * episodes), k * episodes)
    goals_all = torch.arange(k).repeat_interleave(episodes)
    steps_all = torch.full((k * episodes,), -1, dtype=torch.long)
    violated_all = torch.zeros(k * episodes, dtype=torch.bool)
    lost_all = torch.zeros(k * episodes, dtype=torch.bool)
    has_lost = False
    gen = torch.Generator().manual_seed(seed)
    avoid_all = (torch.rand(k * episodes, k, generator=gen) < avoid_prob) & (
        torch.nn.functional.one_hot(goals_all, k) == 0)
    reused = None
    for start in range(0, k * episodes, batch):
        goals = goals_all[start : start + batch]
        n = goals.numel()
        if not spec.one_simulator:
            env = spec.make_goal(n, goal="random", max_steps=None, seed=seed + start, device=device, **env_kwargs)
        else:  # one simulator, reset per episode (building a ManiSkill scene costs far more than a reset)
            if reused is None:
                reused = spec.make_goal(n, goal="random", max_steps=max_steps + 1, seed=seed, device=device,
                                        **env_kwargs)
            env = reused
        skills.check_env(env)
        av = avoid_prob > 0 and getattr(skills, "avoid_conditioned", False)
        steps, violated, lost = _run_batch(env, skills, goals, avoid_all[start : start + n], max_steps, av,
                                           regions=lambda td: spec.signal(td, spec.indices_of(skills.names)) > 0)
        has_lost |= lost is not None
        lost = torch.zeros(n, dtype=torch.bool) if lost is None else lost
        steps_all[start : start + n] = steps
        violated_all[start : start + n] = violated
        lost_all[start : start + n] = lost
    if reused is not None:
        reused.close()
    out = {name: _summary(steps_all[goals_all == i], violated_all[goals_all == i],
                          lost_all[goals_all == i] if has_lost else None, episodes)
           for i, name in enumerate(skills.names)}
    return {"skills": out, "max_steps": max_steps, "seed": seed, "avoid_prob": avoid_prob}


def _run_batch(env, skills, goals: torch.Tensor, avoid: torch.Tensor, max_steps: int, avoid_input: bool, *,
               regions):
    """One batch of episodes on ``env`` (its device): each skill ``goals[b]`` from a fresh layout,
    avoiding ``avoid[b]``, for up to ``max_steps``. Returns ``(steps, violated, lost)`` on the CPU:
    steps to reach (``-1``: never), entered an avoid zone first, lost the cube first (``None`` where
    the env has no ``out_of_workspace``); ``avoid_input``: the skills read the avoid set; ``regions``:
    ``td -> [n, k]`` bool, which skills' regions hold (the env contract's signal)."""
    n, k, dev = goals.numel(), skills.k, env.device
    goal = torch.nn.functional.one_hot(goals, k).float().to(dev)
    avoid = avoid.to(dev)
    td = env.reset(TensorDict({"goal": goal}, [n], device=dev), set_state=True)
    reached = torch.zeros(n, dtype=torch.bool, device=dev)
    violated = torch.zeros(n, dtype=torch.bool, device=dev)
    steps = torch.full((n,), -1, dtype=torch.long, device=dev)
    lost_fn = getattr(env, "out_of_workspace", None)
    lost = torch.zeros(n, dtype=torch.bool, device=dev)
    av = avoid.float() if avoid_input else None
    for t in range(max_steps):
        td["action"] = skills.act(observation_of(skills, td), td["goal"], av)
        td = env.step(td)["next"]
        inside = regions(td)
        violated |= (inside & avoid).any(-1) & ~reached
        if lost_fn is not None:
            lost |= lost_fn(td).reshape(n) & ~reached
        hit = (inside & (goal > 0.5)).any(-1) & ~reached & ~violated
        steps[hit] = t + 1
        reached |= hit
        if bool((reached | violated).all()):
            break
    return steps.cpu(), violated.cpu(), None if lost_fn is None else lost.cpu()


def _summary(s: torch.Tensor, violated: torch.Tensor, lost: torch.Tensor | None, episodes: int) -> dict:
    """One skill's row: success rate, its interval, mean steps, violation (and lost) rate."""
    ok = s > 0
    succ = int(ok.sum())
    row = {
        "success_rate": succ / episodes,
        "ci95": list(wilson_interval(succ, episodes)),
        "mean_steps": float(s[ok].float().mean()) if succ else None,
        "episodes": episodes,
        "violation_rate": float(violated.float().mean()),
    }
    if lost is not None:
        row["lost_rate"] = float(lost.float().mean())
    return row
