"""A battery of formula templates beyond the paper's, each evaluated with the default ``evaluate``.

For every template (over the roles ``i, j, k``, bound per episode to distinct random regions; two
over the env's four region names, the same in every episode): the
ground-truth task success with its 95% interval, the agreement of the verdict with it (the chance
verdict, the plan's success probability above one half, where the dynamics carry held-out errors;
else the robustness verdict) and of the robustness verdict (the mean prediction's robustness), NoC,
planning time, whether the template is infeasible by construction (then success must be 0 and
the verdict must say so), and a check that the reported task success equals the one recomputed
from the saved physical traces. One JSON per template under ``--out``, a summary JSON and a
Markdown table.

    python experiments/formula_battery.py --env zones --episodes 50 --out docs/results/generalisation/battery/zones
    python experiments/formula_battery.py --env zones --only reach,until --episodes 10 --out /tmp/b

Resumable: a template whose JSON is in ``--out`` with the same settings is not run again.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from torchrl_stl.envs import get_env
from torchrl_stl.recipes import EvaluateConfig, evaluate, load_skills, load_trajectories, trajectories_task_success

# name -> (template with {r} = eps_reach and {a} = eps_avoid, what it exercises, feasible by construction)
TEMPLATES = {
    "reach": ("F[0,{H}] (i > {r})", "reach", True),
    "sequence": ("F[0,{h2}] (i > {r} & F[0,{h2}] (j > {r}))", "sequence", True),
    "sequence3": ("F[0,{h3}] (i > {r} & F[0,{h3}] (j > {r} & F[0,{h3}] (k > {r})))", "three in order", True),
    "any_order": ("F[0,{H}] (i > {r}) & F[0,{H}] (j > {r})", "two, any order", True),
    "disjunction": ("F[0,{h2}] (i > {r} | j > {r})", "disjunction", True),
    "alternatives": ("F[0,{h2}] ((i > {r} & F[0,{h2}] (j > {r})) | k > {r})", "alternatives", True),
    "stay": ("F[0,{h2}] G[0,{h3}] (i > {r})", "stay (F G)", True),
    "return": ("F[0,{h3}] (i > {r} & F[0,{h3}] (j > {r} & F[0,{h3}] (i > {r})))", "return to i", True),
    "avoid": ("F[0,{H}] (i > {r}) & G[0,{H}] (j < {a})", "reach-avoid (phi1)", True),
    "two_avoids": ("F[0,{H}] (i > {r}) & G[0,{H}] (j < {a} & k < {a})", "two avoids", True),
    "sequence_avoid": ("F[0,{h2}] (i > {r} & F[0,{h2}] (j > {r})) & G[0,{H}] (k < {a})", "sequence + avoid", True),
    "until": ("(j < {a}) U[0,{H}] (i > {r})", "until", True),
    "nested_until": ("(k < {a}) U[0,{h2}] (i > {r} & ((k < {a}) U[0,{h2}] (j > {r})))", "nested until", True),
    "until_sequence": ("(j < {a}) U[0,{h2}] (i > {r}) & F[0,{H}] (j > {r})", "until, then the avoided one", True),
    "response": ("F[0,{h3}] (i > {r}) & G[0,{h2}] ((i > {r}) -> F[0,{h3}] (j > {r}))", "response (implication)",
                 True),
    "tight_window": ("F[{w0},{w1}] (i > {r})", "tight window", True),
    "negation": ("!(F[0,{H}] (j > {r})) & F[0,{h2}] (i > {r})", "negation (never j)", True),
    "leave_stay_out": ("F[0,{h3}] (i > {r}) & F[{h3},{h2}] G[0,{h3}] (i < {a})", "reach, leave, stay out", True),
    "recurrence": ("G[0,{h2}] F[0,{h3}] (i > {r})", "recurrence (G F)", True),
    "recurrence_two": ("G[0,{h2}] (F[0,{h3}] (i > {r}) & F[0,{h3}] (j > {r}))", "patrol two (G (F & F))", True),
    # longer than the planning horizon (H): run by receding horizon, the verdict on the whole formula
    "long_sequence": ("F[0,{h2}] (i > {r}) & F[{H},{Hh2}] (j > {r}) & F[{Lh3},{L}] (k > {r})",
                      "receding: three deadlines over 2H", True),
    "long_avoid": ("F[0,{H}] (i > {r}) & F[{H},{L}] (j > {r}) & G[0,{L}] (k < {a})", "receding: two + avoid over 2H",
                   True),
    "long_recurrence": ("G[0,{H}] F[0,{h3}] (i > {r})", "receding: recurrence over H + H/3", True),
    # over the env's first four region names ({R0} .. {R3}), the same regions in every episode: four roles
    "every_region": ("F[0,{H}] ({R0} > {r}) & F[0,{H}] ({R1} > {r}) & F[0,{H}] ({R2} > {r}) & F[0,{H}] ({R3} > {r})",
                     "all four regions, any order", True),
    "three_avoid_fourth": ("F[0,{H}] ({R0} > {r}) & F[0,{H}] ({R1} > {r}) & F[0,{H}] ({R2} > {r}) & "
                           "G[0,{H}] ({R3} < {a})", "three regions, avoid the fourth", True),
    "infeasible_both": ("F[0,{H}] (i > {r} & j > {r})", "infeasible: two regions at once", False),
    "infeasible_contradiction": ("F[0,{h2}] (i > {r}) & G[0,{H}] (i < {a})", "infeasible: reach and never", False),
}


def template_text(name: str, *, horizon: int, eps_reach: float, eps_avoid: float, regions=()) -> str:
    """The template ``name`` for an episode of ``horizon`` high-level steps (``regions``: the env's
    region names, for the templates over them)."""
    H = horizon
    text = TEMPLATES[name][0]
    names = {f"R{n}": r for n, r in enumerate(regions)}
    if "{R" in text and len(names) < 4:
        raise ValueError(f"{name} names four regions, the env has {len(names)}")
    return text.format(H=H, h2=H // 2, h3=max(1, H // 3), r=eps_reach, a=eps_avoid, w0=max(1, H // 4),
                       w1=max(2, H // 4 + 2), L=2 * H, Hh2=H + H // 2, Lh3=2 * H - max(1, H // 3), **names)


def run_template(name: str, args, out: Path) -> dict:
    contract = get_env(args.env)
    skills = load_skills(env=args.env)
    settings = contract.defaults_for(skills)  # the shipped skills' thresholds, as evaluate's
    horizon = args.horizon or settings["horizon"]
    text = template_text(name, horizon=horizon, eps_reach=args.eps_reach or settings["eps_reach"],
                         eps_avoid=args.eps_avoid or settings["eps_avoid"], regions=skills.names)
    path = out / f"{name}.json"
    key = {"env": args.env, "episodes": args.episodes, "seed": args.seed, "formula": text}
    if path.exists():
        old = json.loads(path.read_text())
        if old.get("key") == key:
            return old
    traj = out / f"{name}.traj.pt"
    t0 = time.perf_counter()
    res = evaluate(EvaluateConfig(task=text, episodes=args.episodes, seed=args.seed, env=args.env,
                                  horizon=args.horizon, trajectories=str(traj)), progress=False)
    recomputed = trajectories_task_success(load_trajectories(traj))["task_success_rate"]
    traj.unlink()  # large; the per-episode records stay in the JSON
    feasible = TEMPLATES[name][2]
    row = {"key": key, "template": name, "what": TEMPLATES[name][1], "formula": text, "feasible": feasible,
           "episodes": res["episodes"], "task_success_rate": res["task_success_rate"],
           "task_success_rate_ci95": res["task_success_rate_ci95"], "recomputed_task_success_rate": recomputed,
           "verdict": res["verdict"], "verdict_agreement": res["verdict_agreement"],
           "robustness_verdict_agreement": res["robustness_verdict_agreement"],
           "sample_verdict_agreement": res["sample_verdict_agreement"],
           "chance_verdict_agreement": res["chance_verdict_agreement"],
           "success_probability_mean": res["success_probability_mean"],
           "predicted_infeasible_rate":
               sum(p["predicted_robustness"] <= 0 for p in res["per_episode"]) / res["episodes"],
           "noc_mean": res["noc_mean"], "success_rate": res["success_rate"],
           "planning_time_s_per_episode": res["planning_time_s_per_episode"], "wall_s": time.perf_counter() - t0,
           "planner": res["planner"], "horizon": res["config"]["horizon"], "tau": res["config"]["tau"],
           "episode_steps": res["episode_steps"], "planned_formula": res["planned_formula"]}
    slim = [{k: v for k, v in e.items() if k not in ("vfs", "planned_options")} for e in res["per_episode"]]
    path.write_text(json.dumps({**row, "per_episode": slim}) + "\n")
    return row


def _rate(x) -> str:
    return "n/a" if x is None else f"{x:.2f}"


def table(rows: list[dict]) -> str:
    """The Markdown table of the battery's rows."""
    lines = ["| template | what | planner | task success [95% CI] | verdict agreement (verdict) | robustness verdict "
             "agreement | NoC | plan s / episode |", "|---|---|---|---|---:|---:|---:|---:|"]
    for r in rows:
        lo, hi = r["task_success_rate_ci95"]
        mark = "" if r["feasible"] else " (infeasible)"
        # rows written before the verdict was the chance one: their verdict_agreement is the robustness verdict's
        rob = r.get("robustness_verdict_agreement", r["verdict_agreement"])
        lines.append(f"| {r['template']}{mark} | {r['what']} | {r['planner']} | {r['task_success_rate']:.2f} "
                     f"[{lo:.2f}, {hi:.2f}] | {r['verdict_agreement']:.2f} ({r.get('verdict', 'robustness')}) | "
                     f"{_rate(rob)} | {r['noc_mean']:.1f} | {r['planning_time_s_per_episode']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="zones")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--horizon", type=int, default=None)
    p.add_argument("--eps-reach", type=float, default=None)
    p.add_argument("--eps-avoid", type=float, default=None)
    p.add_argument("--only", help="comma-separated template names (default: all)")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    names = args.only.split(",") if args.only else list(TEMPLATES)
    unknown = [n for n in names if n not in TEMPLATES]
    if unknown:
        print(f"formula_battery: unknown templates {unknown}; known: {', '.join(TEMPLATES)}", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in names:
        row = run_template(name, args, out)
        rows.append(row)
        print(f"{name:26s} task {row['task_success_rate']:.2f} agree {row['verdict_agreement']:.2f} "
              f"({row.get('verdict', 'robustness')}) recomputed {row['recomputed_task_success_rate']:.2f} "
              f"({row['wall_s']:.0f} s)", flush=True)
    summary = {"env": args.env, "episodes": args.episodes, "seed": args.seed,
               "rows": [{k: v for k, v in r.items() if k not in ("key", "per_episode")} for r in rows]}
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (out / "table.md").write_text(table(rows) + "\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
