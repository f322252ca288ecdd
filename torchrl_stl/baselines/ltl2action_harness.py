"""The LTL2Action baseline on the paper's STL tasks: each task's closest untimed LTL formula
(:func:`ltl_task`, over the roles i, j, k bound to colours), the policy driving a batch of episodes
on them (:func:`drive_ltl2action`), their scoring with the evaluate harness's metrics plus the
untimed success (:func:`score_ltl_episodes`) and the summary (:func:`ltl2action_summary`). The
recipe is :mod:`~torchrl_stl.recipes.evaluate_ltl2action` (whose module docstring gives the
phrasings and the progression rule).
"""

from __future__ import annotations

import re

import torch

__all__ = ["LTL_TASKS", "SAMPLER_TASKS", "PHRASINGS", "ltl_task", "check_counts", "drive_ltl2action",
           "score_ltl_episodes", "ltl2action_summary"]

# the closest untimed LTL formula of each STL task template, over the roles i, j, k
LTL_TASKS = {
    "phi1": "F i & G !j",
    "phi2": "F (i & F j) & G !k",
    "phi3": "F (i & F (j & F k))",
}

# the same tasks in the forms of the training sampler (until chains), where there is one
SAMPLER_TASKS = {**LTL_TASKS, "phi1": "!j U i", "phi2": "!k U (i & (!k U j))"}
PHRASINGS = {"paper": LTL_TASKS, "sampler": SAMPLER_TASKS}


def ltl_task(task: str, colors: dict[str, str], phrasing: str = "paper"):
    """The LTL formula of ``task`` with its roles bound to colours.

    Args:
        task: ``phi1``, ``phi2`` or ``phi3``.
        colors: role -> colour name, e.g. ``{"i": "red", "j": "black", "k": "white"}``.
        phrasing: ``"paper"`` (:data:`LTL_TASKS`) or ``"sampler"`` (:data:`SAMPLER_TASKS`).

    Returns:
        The :class:`~torchrl_stl.ltl.LTL` formula.

    Examples:
        >>> str(ltl_task("phi2", {"i": "red", "j": "white", "k": "black"}))
        'G !black & F (red & F white)'
    """
    from ..ltl import parse

    if task not in LTL_TASKS:
        raise ValueError(f"LTL2Action runs the paper's tasks {', '.join(LTL_TASKS)}; got {task!r}")
    if phrasing not in PHRASINGS:
        raise ValueError(f"phrasing must be one of {', '.join(PHRASINGS)}, got {phrasing!r}")
    text = re.sub(r"\b([ijk])\b", lambda m: colors[m.group(1)], PHRASINGS[phrasing][task])
    return parse(text)


def check_counts(**counts) -> None:
    """One-line errors for a count below 1 (``horizon``, ``tau``, ``batch``): given as 0 they are
    refused, not replaced by the env's default."""
    from ..errors import OptionError

    for name, value in counts.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise OptionError(f"{name} must be an integer >= 1, got {value!r}")


def drive_ltl2action(env, policy, formulas, steps: int, mode, contract):
    """Runs the policy ``steps`` low-level steps on ``formulas``; returns the contract's region
    signal ``[B, steps + 1, C]``, its position ``[B, steps + 1, 2]`` (start included) and the
    layout. A decided formula is replaced by the last undecided one (see
    :mod:`~torchrl_stl.recipes.evaluate_ltl2action`)."""
    from torchrl.envs.utils import set_exploration_type, step_mdp

    from ..ltl import FormulaTable

    transform = env.transform
    td = transform.set_formulas(env.reset(), formulas)
    layout = {key: v.clone() for key, v in contract.layout(td).items()}
    sig, pos = [contract.signal(td)], [contract.position(td).clone()]
    with set_exploration_type(mode):
        for _ in range(steps):
            td = env.step(policy.actor(td))
            nxt = td["next"]
            new = nxt["ltl_id"]
            decided = (new == FormulaTable.TRUE_ID) | (new == FormulaTable.FALSE_ID)
            transform.write_ids(nxt, torch.where(decided, td["ltl_id"], new))
            sig.append(contract.signal(nxt))
            pos.append(contract.position(nxt).clone())
            td = step_mdp(td)
    return torch.stack(sig, 1), torch.stack(pos, 1), layout


def score_ltl_episodes(template, formulas, assign, regions, *, colors, tau: int, untimed=None):
    """Per-episode records (SR, strict SR, NoC, timed task success, untimed success of the ``untimed``
    formulas, default ``formulas``) and the roles ``[B, 3]``."""
    from ..ltl import finite_trace_holds
    from ..metrics import episode_metrics, physical_robustness
    from ..tasks import ROLES

    B = assign.shape[0]
    unused = [j for j, r in enumerate(ROLES) if r not in template.roles]
    truth = regions > 0  # [B, steps + 1, C], start included
    inside = truth[:, 1:]
    reach = assign.gather(1, torch.tensor([[ROLES.index(r) for r in template.reach]] * B, dtype=torch.long))
    avoid_idx = torch.tensor([[ROLES.index(r) for r in template.avoid]] * B, dtype=torch.long).reshape(B, -1)
    avoid = assign.gather(1, avoid_idx) if avoid_idx.numel() else avoid_idx
    m = episode_metrics(inside, reach, avoid)
    roles = assign.clone()
    roles[:, unused] = -1
    physical = physical_robustness(template.formula, regions, tau=tau, roles=roles)
    scored = formulas if untimed is None else untimed
    untimed = torch.stack([finite_trace_holds(f, truth[i : i + 1], colors)[0] for i, f in enumerate(scored)])
    recs = [{"colors": {r: colors[int(assign[i, j])] for j, r in enumerate(ROLES)},
             "formula": str(formulas[i]), "success": bool(m["success"][i]),
             "strict_success": bool(m["strict_success"][i]), "noc": int(m["noc"][i]),
             "task_success": bool(physical[i] > 0), "physical_robustness": float(physical[i]),
             "untimed_success": bool(untimed[i])} for i in range(B)]
    return recs, roles


def ltl2action_summary(per: list, *, cfg, template, progression, deterministic, manifest, horizon, tau, wall_s,
                       phrasing: str = "paper") -> dict:
    """The result dict of :func:`~torchrl_stl.recipes.evaluate_ltl2action.evaluate_ltl2action` from its
    per-episode records."""
    from ..metrics import mean_ci, wilson_interval

    n = len(per)

    def rate(key):
        c = sum(p[key] for p in per)
        return c / n, list(wilson_interval(c, n))

    sr, sr_ci = rate("success")
    strict, strict_ci = rate("strict_success")
    ts, ts_ci = rate("task_success")
    us, us_ci = rate("untimed_success")
    noc = mean_ci([p["noc"] for p in per])
    return {
        "env": "zones", "task": cfg.task, "formula": str(template.formula), "ltl_formula": PHRASINGS[phrasing][cfg.task],
        "ltl_phrasing": phrasing, "planner": "ltl2action", "progression": progression, "deterministic": deterministic,
        "policy_frames": manifest.get("frames"),
        "policy_status": manifest.get("status"), "episodes": n, "horizon": horizon, "tau": tau,
        "success_rate": sr, "success_rate_ci95": sr_ci, "strict_success_rate": strict,
        "strict_success_rate_ci95": strict_ci, "noc_mean": noc[0], "noc_ci95": [max(0.0, noc[1]), noc[2]],
        "task_success_rate": ts, "task_success_rate_ci95": ts_ci,
        "untimed_success_rate": us, "untimed_success_rate_ci95": us_ci,
        "wall_s": wall_s, "seed": cfg.seed, "per_episode": per,
    }
