"""``torchrl-stl demo``: the paper's case studies phi_a, phi_b, phi_c, end to end on the shipped assets.

For each formula: a random ZoneEnv layout, a skill plan found in the learned VFS (categorical CEM
over the learned dynamics, scored by STL robustness), executed with the shipped skills in the real
environment, and a picture in the style of the paper's Fig. 4 (arena, one trail segment per skill,
start arrow; below it the realised and predicted VFS).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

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


@dataclass
class DemoConfig:
    """Options of the demo.

    Attributes:
        planner: a registered planner name (``cem``, ``mppi``, ``rs``, ... see
            :func:`~torchrl_stl.modules.planners.register_planner`; ``None``: the default setting's,
            see :data:`~torchrl_stl.recipes.evaluate.DEFAULT_SETTING`).
        candidates: candidate sequences per plan (``None``: the setting's).
        closed_loop: re-plan after every high-level step (``None``: closed loop, which did better on
            these tight time windows, docs/RESULTS.md; with ``paper`` open loop).
        paper: the paper's configuration (its reach skills and dynamics, random shooting, open loop).
        avoid: how the options avoid (``formula``, ``search``, ``none``; ``None``: the setting's).
        seed: layout seed of the first case (case n, repeat r uses ``seed + n + 100 * r``).
        seeds: layouts per case; with more than one, the demo reports each case's ground-truth
            task success rate (the formula on the physical trace) over them.
        out: folder for the figures and ``demo.json``.
        plot: write the figures (of the first layout of each case).
    """

    planner: str | None = None
    candidates: int | None = None
    closed_loop: bool | None = None
    paper: bool = False
    avoid: str | None = None
    seed: int = 0
    seeds: int = 1
    out: str = "out/demo"
    plot: bool = True


def run_demo(cfg: DemoConfig) -> dict:
    from .evaluate_skills import wilson_interval
    from .loading import load_skills, resolve
    from .plan import PlanConfig, plan_and_run, plot_episode

    if cfg.seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {cfg.seeds}")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    first = True
    skills = load_skills(paper=cfg.paper)
    eps = dict(eps_reach=resolve(None, skills, "eps_reach"), eps_avoid=resolve(None, skills, "eps_avoid"))
    for n, (name, (words, _)) in enumerate(CASE_STUDIES.items()):
        text = case_formula(name, **eps)
        runs = []
        for r in range(cfg.seeds):
            t0 = time.perf_counter()
            closed = cfg.closed_loop if cfg.closed_loop is not None else not cfg.paper
            res = plan_and_run(PlanConfig(formula=text, planner=cfg.planner, candidates=cfg.candidates,
                                          closed_loop=closed, paper=cfg.paper, avoid=cfg.avoid,
                                          seed=cfg.seed + n + 100 * r), skills=skills)
            if first:
                print(f"STLSP on ZoneEnv with the shipped assets ({res['planner']}, "
                      f"{'closed' if res['closed_loop'] else 'open'} loop, avoid {res['avoid']}"
                      f"{', paper setting' if cfg.paper else ''})\n")
                first = False
            runs.append(res)
            if r == 0:
                steps = max(1, int(min(res["needed_steps"], 24)))
                print(f"{name}: {words}\n  {res['formula']}")
                print(f"  plan {' -> '.join(res['plan'][: steps])}")
                print(f"  robustness predicted {res['predicted_robustness']:+.3f} "
                      f"({'satisfied' if res['predicted_robustness'] > 0 else 'violated'} on the model), realised VFS {res['realised_robustness']:+.3f}; "
                      f"task {'SUCCESS' if res['task_success'] else 'failed'} on the physical trace "
                      f"({time.perf_counter() - t0:.1f} s)")
                visits = sorted(((s, n) for n, s in res["first_visit_step"].items() if s))
                print("  zones entered: " + (", ".join(f"{n} at low-level step {s}" for s, n in visits) or "none"))
                entry = {k: v for k, v in res.items() if k not in ("episode", "skill_names", "goals")}
                if cfg.plot:
                    path = plot_episode(res, out / f"case_{name}.png", steps=steps, title=f"{name}: {res['formula']}")
                    entry["figure"] = str(path)
                    print(f"  figure {path}")
        ok = sum(x["task_success"] for x in runs)
        agree = sum((x["predicted_robustness"] > 0) == x["task_success"] for x in runs)
        entry["seeds"] = cfg.seeds
        entry["task_success_rate"] = ok / cfg.seeds
        entry["task_success_rate_ci95"] = list(wilson_interval(ok, cfg.seeds))
        entry["verdict_agreement"] = agree / cfg.seeds
        entry["per_seed"] = [{"seed": cfg.seed + n + 100 * r, "task_success": x["task_success"],
                              "predicted_robustness": x["predicted_robustness"], "plan": x["plan"]}
                             for r, x in enumerate(runs)]
        if cfg.seeds > 1:
            lo, hi = entry["task_success_rate_ci95"]
            print(f"  over {cfg.seeds} layouts: task success {ok / cfg.seeds:.2f} [{lo:.2f}, {hi:.2f}], "
                  f"verdict = outcome in {agree / cfg.seeds:.2f}")
        print()
        summary[name] = entry
    (out / "demo.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    print(f"summary: {out / 'demo.json'}")
    return summary


def add_demo_parser(sub) -> None:
    d = sub.add_parser("demo", help="the paper's case studies end to end on the shipped assets")
    from .evaluate import planner_choices

    d.add_argument("--planner", choices=planner_choices(),
                   help=f"one of the registered planners ({', '.join(planner_choices())}); default: the default "
                        f"setting's (cem)")
    d.add_argument("--candidates", type=int)
    loop = d.add_mutually_exclusive_group()
    loop.add_argument("--closed-loop", dest="closed_loop", action="store_true", default=None,
                      help="re-plan after every high-level step (the default, except with --paper)")
    loop.add_argument("--open-loop", dest="closed_loop", action="store_false", help="plan once, as the paper")
    d.add_argument("--paper", action="store_true", help="the paper's configuration (reach skills, rs 10k, open loop)")
    d.add_argument("--avoid", choices=["formula", "search", "none"], help="how the options avoid (see evaluate --help)")
    d.add_argument("--seed", type=int, default=DemoConfig.seed)
    d.add_argument("--seeds", type=int, default=DemoConfig.seeds,
                   help="layouts per case; > 1 reports each case's ground-truth task success rate")
    d.add_argument("--out", default=DemoConfig.out, help="output folder (figures, JSON)")
    d.add_argument("--no-plot", action="store_true")

    def _run(args):
        from .cli import UserError

        try:
            run_demo(DemoConfig(planner=args.planner, candidates=args.candidates, closed_loop=args.closed_loop,
                                paper=args.paper, avoid=args.avoid, seed=args.seed, seeds=args.seeds, out=args.out,
                                plot=not args.no_plot))
        except ValueError as e:
            raise UserError(str(e)) from None
        return 0

    d.set_defaults(func=_run)
