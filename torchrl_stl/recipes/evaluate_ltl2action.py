"""Recipe: the LTL2Action baseline in the evaluate harness (``torchrl-stl evaluate --planner ltl2action``).

Each STL task is translated to its closest untimed LTL formula over the same roles (the colours
bound to i, j, k per episode, drawn as ``evaluate`` draws them):

* ``phi1``: ``F i & G !j``
* ``phi2``: ``F (i & F j) & G !k``
* ``phi3``: ``F (i & F (j & F k))``

``phrasing="sampler"`` gives the policy the same tasks in the forms of its training sampler
instead (``!a U b``, ``!c U (d & (!a U b))``): ``phi1`` ``!j U i``, ``phi2`` ``!k U (i & (!k U j))``
(``phi3``, three reaches without an avoid, has no such form and stays as above). These say less than
the task (nothing is avoided after the last reach); the task success is scored on the timed STL
task either way, and the untimed success on the formulas above.

The policy then drives the robot for the same ``H * tau`` low-level steps as a plan and the episode
is scored with the same metrics: SR, strict SR, NoC and the ground-truth task success (the timed
STL task on the physical trace, which LTL2Action cannot target), plus the untimed success (the
LTL formula on the physical trace, finite-trace semantics). With progression on (default) the
formula the policy sees is progressed by the step's truth assignment (ZoneEnv's ``"inside"``);
once it is decided (true or false) the policy keeps seeing the last undecided formula, so a
violated avoid does not stop the reach part (SR counts reach with contacts allowed). With
progression off the policy sees the initial formula throughout (the STLSP paper's setting).
"""

from __future__ import annotations

import re
import time
from typing import Literal

import torch

__all__ = ["LTL_TASKS", "SAMPLER_TASKS", "PHRASINGS", "evaluate_ltl2action", "ltl_task"]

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


def default_policy_path() -> str:
    """The shipped policy folder (``torchrl_stl/assets/zones/ltl2action``), wherever the package is."""
    from pathlib import Path

    return str(Path(__file__).resolve().parents[1] / "assets" / "zones" / "ltl2action")


@torch.no_grad()
def evaluate_ltl2action(cfg, *, policy=None, progression: Literal["on", "off"] = "on", deterministic: bool = True,
                        progress: bool = True, phrasing: Literal["paper", "sampler"] = "paper") -> dict:
    """Runs ``cfg.episodes`` episodes of ``cfg.task`` with the LTL2Action policy; returns the summary.

    Args:
        cfg: an :class:`~torchrl_stl.recipes.evaluation.EvaluateConfig` (``task``, ``episodes``, ``horizon``,
            ``tau``, ``seed``, ``batch``, ``trajectories``; ``skills`` names the policy
            folder, default the shipped asset). Planner options do not apply.
        policy: a loaded :class:`~torchrl_stl.recipes.train_ltl2action.LTL2ActionPolicy` instead.
        progression: ``"on"`` or ``"off"`` (see the module docstring).
        deterministic: act with the Gaussian's mean.
        progress: show a progress bar.
        phrasing: the formulas the policy sees: ``"paper"`` or ``"sampler"`` (see the module docstring).

    Returns:
        The summary: ``success_rate``, ``strict_success_rate``, ``noc_mean``, ``task_success_rate`` (the
        timed STL task on the physical trace), ``untimed_success_rate`` (the LTL formula on it), their
        95% intervals, and ``per_episode`` records.
    """
    from torchrl.envs.utils import ExplorationType

    from ..progress import progress_bar
    from ..seeding import derive_seed
    from ..tasks import ROLES, make_task
    from ..trajectories import save_trajectories
    from .common import check_output_path
    from .train_ltl2action import load_ltl2action, make_ltl_env

    check_output_path(cfg.trajectories, option="--trajectories")
    if cfg.task not in LTL_TASKS:
        raise ValueError(f"LTL2Action runs the paper's tasks {', '.join(LTL_TASKS)}; got {cfg.task!r}")
    if phrasing not in PHRASINGS:
        raise ValueError(f"--ltl-phrasing must be one of {', '.join(PHRASINGS)}, got {phrasing!r}")
    if policy is None:
        policy = load_ltl2action(cfg.skills or default_policy_path())
    meta = policy.meta
    horizon, tau, batch, eps_reach, eps_avoid = _settings(cfg)
    template = make_task(cfg.task, horizon=horizon, eps_reach=eps_reach, eps_avoid=eps_avoid)
    colors = tuple(meta["props"])
    k = len(colors)
    g = torch.Generator().manual_seed(cfg.seed)
    steps = horizon * tau
    per, kept = [], {"regions": [], "position": [], "layout": [], "roles": []}
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    bar = progress_bar(total=cfg.episodes, desc=f"{cfg.task} ltl2action", unit="episode", disable=not progress)
    t_start = time.perf_counter()
    for b0 in range(0, cfg.episodes, batch):
        B = min(batch, cfg.episodes - b0)
        assign = torch.stack([torch.randperm(k, generator=g)[: len(ROLES)] for _ in range(B)])  # [B, 3]
        bound = [{r: colors[int(assign[i, j])] for j, r in enumerate(ROLES)} for i in range(B)]
        formulas = [ltl_task(cfg.task, b, phrasing) for b in bound]  # what the policy sees
        untimed = [ltl_task(cfg.task, b) for b in bound]              # what the untimed success scores
        # the layouts of evaluate's batch b0 (the same child seed), so that the rows compare episode by episode
        env = make_ltl_env(B, sampler=None, max_steps=None, seed=derive_seed(cfg.seed, "episodes", b0),
                           max_nodes=meta["max_nodes"], max_props=meta["max_props"], progression=progression,
                           env_kwargs=meta.get("env", {}))
        if tuple(env.base_env.colors) != colors:
            raise ValueError(f"the policy's propositions {colors} are not the env's colours {env.base_env.colors}")
        contract = env.base_env.contract  # ZoneEnv's, over the policy's colours
        regions, position, layout = _drive(env, policy, formulas, steps, mode, contract)
        recs, roles = _score(template, formulas, assign, regions, colors=colors, tau=tau, untimed=untimed)
        per.extend(recs)
        for key, val in (("regions", regions), ("position", position), ("layout", layout), ("roles", roles)):
            kept[key].append(val)
        bar.update(B)
    bar.close()
    if cfg.trajectories:
        layout = {key: torch.cat([lay[key] for lay in kept["layout"]]) for key in kept["layout"][0]}
        save_trajectories(cfg.trajectories, regions=torch.cat(kept["regions"]), names=colors,
                          roles=torch.cat(kept["roles"]), tau=tau, horizon=horizon, task=cfg.task,
                          formula=str(template.formula), env=contract.name, position=torch.cat(kept["position"]),
                          layout=layout)
    return _summary(per, cfg=cfg, template=template, progression=progression, deterministic=deterministic,
                    phrasing=phrasing, manifest=policy.manifest, horizon=horizon, tau=tau,
                    wall_s=time.perf_counter() - t_start)


def _settings(cfg) -> tuple:
    """``(horizon, tau, batch, eps_reach, eps_avoid)``: the config's, else ZoneEnv's defaults (the
    policy's env); counts checked (:func:`_check_settings`)."""
    from ..envs.contract import get_env

    d = get_env("zones").settings
    horizon, tau, batch, eps_reach, eps_avoid = (
        d[key] if value is None else value for key, value in (
            ("horizon", cfg.horizon), ("tau", cfg.tau), ("batch", cfg.batch), ("eps_reach", cfg.eps_reach),
            ("eps_avoid", cfg.eps_avoid)))
    _check_settings(horizon=horizon, tau=tau, batch=batch)
    return horizon, tau, batch, eps_reach, eps_avoid


def _check_settings(**counts) -> None:
    """One-line errors for a count below 1 (``horizon``, ``tau``, ``batch``): given as 0 they are
    refused, not replaced by the env's default."""
    from ..errors import OptionError

    for name, value in counts.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise OptionError(f"{name} must be an integer >= 1, got {value!r}")


def _drive(env, policy, formulas, steps: int, mode, contract):
    """Runs the policy ``steps`` low-level steps on ``formulas``; returns the contract's region
    signal ``[B, steps + 1, C]``, its position ``[B, steps + 1, 2]`` (start included) and the
    layout. A decided formula is replaced by the last undecided one (see the module docstring)."""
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


def _score(template, formulas, assign, regions, *, colors, tau: int, untimed=None):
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


def _summary(per: list, *, cfg, template, progression, deterministic, manifest, horizon, tau, wall_s,
             phrasing: str = "paper") -> dict:
    """The result dict of :func:`evaluate_ltl2action` from its per-episode records."""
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
