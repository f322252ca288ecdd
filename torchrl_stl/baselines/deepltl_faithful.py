"""DeepLTL's own setting: a ZoneEnv configured like its zones (:data:`DEEPLTL_ZONE_ENV`), its six
finite zones tasks with the success figures its repository reports (:data:`DEEPLTL_FINITE_TASKS`),
and the original's evaluation of a policy on one such task (:func:`finite_task_success`: an episode
ends on success, on a violation, on a wall or at the time limit). docs/deepltl.md names the sources.
"""

from __future__ import annotations

import torch

__all__ = ["DEEPLTL_COLORS", "DEEPLTL_ZONE_ENV", "DEEPLTL_MAX_STEPS", "DEEPLTL_FINITE_TASKS", "finite_task_success"]

DEEPLTL_COLORS = ("blue", "green", "magenta", "yellow")
"""The propositions of DeepLTL's zones (two zones of each colour), sorted as its wrapper sorts them."""

DEEPLTL_ZONE_ENV = {"colors": list(DEEPLTL_COLORS), "zone_radius": 0.4, "lidar_gain": 0.5, "num_bins": 16,
                    "wall_termination": True, "wall": 3.3, "wall_sensor": True}
"""ZoneEnv options of DeepLTL's zones: zone size, lidar gain and bins, walls farther out that end
the episode with a penalty, and the wall sensor (``configs/deepltl_faithful.json`` trains on them)."""

DEEPLTL_MAX_STEPS = 1000
"""The time limit of DeepLTL's zones episodes."""

# name -> (formula in this package's LTL syntax, the original's text, reported success rate, reported mean steps)
DEEPLTL_FINITE_TASKS = {
    "zones1": ("F (green & (!blue U yellow)) & F magenta", "F (green & (!blue U yellow)) & F magenta", 0.9216, 303.4),
    "zones2": ("(F blue) & (!blue U (green & F yellow))", "(F blue) & (!blue U (green & F yellow))", 0.912, 300.0),
    "zones3": ("F (blue | green) & F yellow & F magenta", "F (blue | green) & F yellow & F magenta", 0.9624, 259.7),
    "zones4": ("!(magenta | yellow) U (blue & F green)", "!(magenta | yellow) U (blue & F green)", 0.9008, 203.4),
    "zones5": ("!green U ((blue | magenta) & (!green U yellow))", "!green U ((blue | magenta) & (!green U yellow))",
               0.9124, 187.1),
    "zones6": ("(!(green | blue) | (!yellow U magenta)) U yellow", "((green | blue) => (!yellow U magenta)) U yellow",
               0.978, 106.2),
}
"""DeepLTL's finite zones tasks (its finite-task evaluation script), each with the mean over its five
seeds of the success rate and of the steps to success in its results table (docs/deepltl.md); the
implication is written as a disjunction."""


@torch.no_grad()
def finite_task_success(policy, formula, *, episodes: int = 500, seed: int = 1, batch: int = 100,
                        max_steps: int = DEEPLTL_MAX_STEPS, deterministic: bool = True,
                        threshold: float | None = 0.4, env_kwargs: dict | None = None) -> dict:
    """The original's evaluation of one finite task: every episode on a fresh layout, until the
    formula is satisfied (success), violated (its automaton dead), a wall ends it (with the env's
    ``wall_termination``) or ``max_steps`` pass.

    Args:
        policy: a :class:`~torchrl_stl.baselines.deepltl.DeepLTLPolicy`.
        formula: a co-safe :class:`~torchrl_stl.ltl.LTL` formula (or its text) over the policy's propositions.
        episodes: episodes; seed: seed of the layouts; batch: episodes run at once.
        max_steps: the time limit; deterministic: act with the Gaussian's mean.
        threshold: the value gap of DeepLTL's avoid refinement (``None``: none).
        env_kwargs: ZoneEnv options (default: the policy's).

    Returns:
        ``{"success_rate", "success_rate_ci95", "violation_rate", "wall_rate", "timeout_rate",
        "mean_steps", "mean_steps_ci95", "episodes", "seed", "deterministic"}``; the steps are those
        of the successful episodes.
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

    from ..envs import ZoneEnv
    from ..ltl.automaton import DFA
    from ..ltl.formula import parse
    from ..metrics import mean_ci, wilson_interval
    from ..modules.deepltl import SequenceController
    from ..seeding import derive_seed

    formula = parse(formula) if isinstance(formula, str) else formula
    env_kwargs = dict(policy.meta.get("env", {}) if env_kwargs is None else env_kwargs)
    dfa = DFA.from_formula(formula, policy.alphabet)
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    outcome, steps = [], []  # per episode: "success" | "violation" | "wall" | "timeout"
    for b0 in range(0, episodes, batch):
        B = min(batch, episodes - b0)
        env = ZoneEnv([B], goal=None, max_steps=None, seed=derive_seed(seed, "finite", b0), **env_kwargs)
        ctl = SequenceController(policy.critic, [dfa] * B, policy.props, max_len=int(policy.meta["max_len"]),
                                 threshold=threshold)
        td = ctl.reset(env.reset())
        result, at = ["timeout"] * B, [0] * B
        with set_exploration_type(mode):
            for t in range(max_steps):
                td = env.step(policy.actor(td))
                nxt = td["next"]
                ctl.update(nxt)
                wall = nxt["terminated"].reshape(B).tolist()
                acc, dead = ctl.accepted.tolist(), ctl.violated.tolist()
                for i in range(B):
                    if result[i] == "timeout":
                        if acc[i]:
                            result[i], at[i] = "success", t + 1
                        elif dead[i]:
                            result[i] = "violation"
                        elif wall[i]:
                            result[i] = "wall"
                if all(r != "timeout" for r in result):
                    break
                td = step_mdp(td)
        outcome.extend(result)
        steps.extend(a for r, a in zip(result, at) if r == "success")
    n = len(outcome)
    ok = outcome.count("success")
    ms = mean_ci(steps) if steps else (None, None, None)
    return {"success_rate": ok / n, "success_rate_ci95": list(wilson_interval(ok, n)),
            "violation_rate": outcome.count("violation") / n, "wall_rate": outcome.count("wall") / n,
            "timeout_rate": outcome.count("timeout") / n, "mean_steps": ms[0], "mean_steps_ci95": [ms[1], ms[2]],
            "episodes": n, "seed": seed, "deterministic": deterministic}
