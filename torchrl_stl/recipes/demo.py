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

__all__ = ["DemoConfig", "run_demo", "CASE_STUDIES"]

CASE_STUDIES = {
    "phi_a": ("reach red within 2 steps and stay for 5", "F[0,2] G[0,5] (red > 0.9)"),
    "phi_b": (
        "avoid yellow until red (within 2), then avoid white until black (within 2)",
        "(yellow < 0.2) U[0,2] (red > 0.9 & ((white < 0.2) U[0,2] (black > 0.9)))",
    ),
    "phi_c": (
        "red within 3, then black within 3, then yellow within 4",
        "F[0,3] (red > 0.9 & F[0,3] (black > 0.9 & F[0,4] (yellow > 0.9)))",
    ),
}


@dataclass
class DemoConfig:
    """Options of the demo.

    Attributes:
        planner: ``cem`` (default), ``mppi`` or ``rs``.
        candidates: candidate sequences per plan.
        closed_loop: re-plan after every high-level step.
        seed: layout seed of the first case (case n uses ``seed + n``).
        out: folder for the figures and ``demo.json``.
        plot: write the figures.
    """

    planner: str = "cem"
    candidates: int = 10_000
    closed_loop: bool = True
    seed: int = 0
    out: str = "out/demo"
    plot: bool = True


def run_demo(cfg: DemoConfig) -> dict:
    from .plan import PlanConfig, plan_and_run, plot_episode

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    print(f"STLSP on ZoneEnv with the shipped skills and VFS dynamics ({cfg.planner}, "
          f"{'closed' if cfg.closed_loop else 'open'} loop, {cfg.candidates} candidates per plan)\n")
    for n, (name, (words, text)) in enumerate(CASE_STUDIES.items()):
        t0 = time.perf_counter()
        res = plan_and_run(PlanConfig(formula=text, planner=cfg.planner, candidates=cfg.candidates,
                                      closed_loop=cfg.closed_loop, seed=cfg.seed + n))
        steps = max(1, int(min(res["needed_steps"], 24)))
        plan = res["plan"][: steps]
        print(f"{name}: {words}\n  {res['formula']}")
        print(f"  plan {' -> '.join(plan)}")
        print(f"  robustness predicted {res['predicted_robustness']:+.3f}, realised {res['realised_robustness']:+.3f}"
              f" -> {'SATISFIED' if res['satisfied'] else 'violated'} on the realised VFS "
              f"({time.perf_counter() - t0:.1f} s)")
        visits = sorted(((s, n) for n, s in res["first_visit_step"].items() if s))
        print("  zones entered: " + (", ".join(f"{n} at low-level step {s}" for s, n in visits) or "none"))
        entry = {k: v for k, v in res.items() if k not in ("episode", "skill_names")}
        if cfg.plot:
            path = plot_episode(res, out / f"case_{name}.png", steps=steps, title=f"{name}: {res['formula']}")
            entry["figure"] = str(path)
            print(f"  figure {path}")
        print()
        summary[name] = entry
    (out / "demo.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    print(f"summary: {out / 'demo.json'}")
    return summary


def add_demo_parser(sub) -> None:
    d = sub.add_parser("demo", help="the paper's case studies end to end on the shipped assets")
    d.add_argument("--planner", default=DemoConfig.planner, choices=["rs", "cem", "mppi"])
    d.add_argument("--candidates", type=int, default=DemoConfig.candidates)
    d.add_argument("--open-loop", action="store_true", help="plan once, as the paper (default: closed loop)")
    d.add_argument("--seed", type=int, default=DemoConfig.seed)
    d.add_argument("--out", default=DemoConfig.out, help="output folder (figures, JSON)")
    d.add_argument("--no-plot", action="store_true")

    def _run(args):
        run_demo(DemoConfig(planner=args.planner, candidates=args.candidates, closed_loop=not args.open_loop,
                            seed=args.seed, out=args.out, plot=not args.no_plot))
        return 0

    d.set_defaults(func=_run)
