"""``torchrl-stl demo``: the paper's case studies phi_a, phi_b, phi_c, end to end on the shipped assets.

For each formula: a random ZoneEnv layout, a skill plan found in the learned VFS (categorical CEM
over the learned dynamics, scored by STL robustness), executed with the shipped skills in the real
environment, and a picture in the style of the paper's Fig. 4 (arena, one trail segment per skill,
start arrow; below it the realised and predicted VFS).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

from ..envs.contract import get_env
from ..metrics import wilson_interval
from ..runs import atomic_write_json
from ..setup import load_skills, resolve
from ..viz import plot_episode
from .configs import DemoConfig
from .plan import PlanConfig, plan_and_run

__all__ = ["DemoConfig", "run_demo", "CASE_STUDIES", "case_formula"]

CASE_STUDIES = {
    "phi_a": ("reach red within 2 steps and stay for 5", "F[0,2] G[0,5] (red > {er})"),
    "phi_b": (
        "avoid yellow until red (within 2), then avoid white until black (within 2)",
        "(yellow < {ea}) U[0,2] (red > {er} & ((white < {ea}) U[0,2] (black > {er})))",
    ),
    "phi_c": (
        "red within 3, then black within 3, then yellow within 4",
        "F[0,3] (red > {er} & F[0,3] (black > {er} & F[0,4] (yellow > {er})))",
    ),
}
"""The paper's case studies: ``(words, formula)`` with the thresholds as ``{er}`` (reach) and
``{ea}`` (avoid). The paper writes 0.9 and 0.2, calibrated for its skills; :func:`case_formula`
fills in the thresholds of the skills that run them, as the phi1-3 templates do."""


def case_formula(name: str, *, eps_reach: float, eps_avoid: float) -> str:
    """The formula of case study ``name`` with the given thresholds.

    Examples:
        >>> case_formula("phi_a", eps_reach=0.9, eps_avoid=0.2)
        'F[0,2] G[0,5] (red > 0.9)'
    """
    return CASE_STUDIES[name][1].format(er=eps_reach, ea=eps_avoid)


def run_demo(cfg: DemoConfig, *, on_case: Callable[[str, str, dict], None] | None = None) -> dict:
    """Plans and runs each case study of :data:`CASE_STUDIES` on ``cfg.seeds`` layouts.

    Args:
        cfg: the options.
        on_case: called after each case as ``on_case(name, words, entry)`` (the command line prints
            it); ``entry`` is the case's record below.

    Returns:
        ``{case name: entry}`` (also written to ``cfg.out/demo.json``): the first layout's plan
        summary (:func:`~torchrl_stl.recipes.plan.plan_and_run` without the raw episode), its
        ``figure`` (with ``cfg.plot``) and ``wall_s``, and over the layouts ``task_success_rate``
        (with its 95% interval), ``verdict_agreement`` and ``per_seed``.
    """
    if cfg.seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {cfg.seeds}")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    closed = cfg.closed_loop if cfg.closed_loop is not None else not cfg.paper
    summary = {}
    skills = load_skills(paper=cfg.paper)
    eps = dict(eps_reach=resolve(None, skills, "eps_reach"), eps_avoid=resolve(None, skills, "eps_avoid"))
    for n, (name, (words, _)) in enumerate(CASE_STUDIES.items()):
        text = case_formula(name, **eps)
        runs = []
        for r in range(cfg.seeds):
            t0 = time.perf_counter()
            runs.append(plan_and_run(PlanConfig(formula=text, planner=cfg.planner, candidates=cfg.candidates,
                                                 closed_loop=closed, paper=cfg.paper, avoid=cfg.avoid,
                                                 seed=cfg.seed + n + 100 * r), skills=skills))
            if r == 0:
                wall = time.perf_counter() - t0
        res = runs[0]
        entry = {k: v for k, v in res.items() if k not in ("episode", "skill_names", "goals")}
        entry["wall_s"] = wall
        if cfg.plot:
            steps = max(1, int(min(res["needed_steps"], 24)))
            entry["figure"] = str(plot_episode(res, out / f"case_{name}.png", contract=get_env(res["env"]), steps=steps,
                                               title=f"{name}: {res['formula']}"))
        ok = sum(x["task_success"] for x in runs)
        entry.update(seeds=cfg.seeds, task_success_rate=ok / cfg.seeds,
                     task_success_rate_ci95=list(wilson_interval(ok, cfg.seeds)),
                     verdict_agreement=sum(x["verdict_satisfied"] == x["task_success"] for x in runs) / cfg.seeds,
                     per_seed=[{"seed": cfg.seed + n + 100 * r, "task_success": x["task_success"],
                                "predicted_robustness": x["predicted_robustness"],
                                "success_probability": x["success_probability"], "plan": x["plan"]}
                               for r, x in enumerate(runs)])
        if on_case is not None:
            on_case(name, words, entry)
        summary[name] = entry
    atomic_write_json(out / "demo.json", summary, default=str)
    return summary
