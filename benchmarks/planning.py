"""Planning speed and quality.

1. Latency of one plan in the paper's setting (random shooting, 10,000 candidates, horizon 24) in
   float32 and bfloat16, next to the bare cost of the same number of dynamics forward passes
   (the planner's overhead: rollout bookkeeping, TorchRL env steps, robustness).
2. Best robustness found against model evaluations for random shooting, categorical CEM and
   MPPI on the same start states (real start VFS from random ZoneEnv layouts), phi_1..phi_3.
3. The gradient planner against CEM at equal wall time, in the default setting of ``evaluate``
   (the shipped reach-avoid skills and dynamics over options, the formula's avoid sets, sticky
   candidates and the switch tie-break, bfloat16): both get the same ``num_candidates`` budget (the
   gradient planner converts it to restarts, see ``GradientPlanner``), run interleaved on the
   same start states, and the wall times are reported next to the robustness.

    python benchmarks/planning.py --json docs/results/speed/bench_planning.json --plot docs/results/speed/planning_budget.png
    python benchmarks/planning.py --sections grad --grad-json docs/results/speed/bench_grad_vs_cem.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchrl_stl.envs import VFSWorldModelEnv, ZoneEnv  # noqa: E402
from torchrl_stl.modules.planners import DEFAULT_SETTING, PLANNERS  # noqa: E402
from torchrl_stl.setup import load_dynamics, load_skills, option_choices, option_setup, resolve  # noqa: E402
from torchrl_stl.tasks import RoleSTLObjective, make_task  # noqa: E402


def bare_forward(net, n_rows: int, H: int, dtype, chunk: int) -> float:
    z = torch.rand(chunk, net.k)
    a = torch.nn.functional.one_hot(torch.randint(net.k, (chunk,)), net.k).float()
    ctx = torch.autocast("cpu", dtype=dtype) if dtype is not None else torch.no_grad()
    t0 = time.perf_counter()
    with torch.no_grad(), ctx:
        for _ in range(0, n_rows, chunk):
            x = z
            for _ in range(H):
                x = net(x, a)
    return time.perf_counter() - t0


def latency(dynamics, repeats: int, candidates: int, H: int) -> list[dict]:
    rows = []
    task = make_task("phi1", horizon=H)
    for name, dtype in (("float32", None), ("bfloat16", torch.bfloat16)):
        obj = RoleSTLObjective(task.formula, torch.tensor([[1, 3, 0]]))
        planner = PLANNERS["rs"](VFSWorldModelEnv(dynamics), obj, horizon=H, num_candidates=candidates,
                                 chunk_size=candidates, dtype=dtype, warm_start=False)
        z0 = torch.rand(1, dynamics.k)
        planner.plan(z0)
        plan_t = statistics.median([planner.plan(z0).time_s for _ in range(repeats)])
        bare_t = statistics.median([bare_forward(dynamics.net, candidates, H, dtype, candidates) for _ in range(repeats)])
        rows.append({"dtype": name, "candidates": candidates, "horizon": H, "plan_s": plan_t, "bare_forward_s": bare_t,
                     "overhead": plan_t / bare_t - 1})
    return rows


def budget_curves(skills, dynamics, budgets, n_starts: int, H: int, seed: int, dtype) -> dict:
    g = torch.Generator().manual_seed(seed)
    env = ZoneEnv([n_starts], goal=None, seed=seed, **skills.meta.get("env", {}))
    z0 = skills.values(env.reset()["observation"]).detach()
    assign = torch.stack([torch.randperm(skills.k, generator=g)[:3] for _ in range(n_starts)])
    out = {}
    for task_name in ("phi1", "phi2", "phi3"):
        task = make_task(task_name, horizon=H)
        obj = RoleSTLObjective(task.formula, assign)
        out[task_name] = {}
        for pname in ("rs", "cem", "mppi"):
            vals = []
            for n in budgets:
                kwargs = dict(horizon=H, num_candidates=n, seed=seed, dtype=dtype, chunk_size=max(1, 200_000 // n_starts))
                if pname != "rs":
                    kwargs["iterations"] = 4
                planner = PLANNERS[pname](VFSWorldModelEnv(dynamics), obj, **kwargs)
                vals.append(float(planner.plan(z0).robustness.mean()))
            out[task_name][pname] = vals
    return out


def default_problem(skills, options, avoid_mode, task_name: str, n_starts: int, H: int, seed: int):
    """Start VFS of ``n_starts`` random layouts, random role colours, the role objective and the
    option choices of the default setting (the avoid sets the formula scopes to each goal), as
    ``evaluate`` builds them."""
    g = torch.Generator().manual_seed(seed)
    env = ZoneEnv([n_starts], goal=None, seed=seed, **skills.meta.get("env", {}))
    z0 = skills.values(env.reset()["observation"]).detach()
    assign = torch.stack([torch.randperm(skills.k, generator=g)[:3] for _ in range(n_starts)])
    task = make_task(task_name, horizon=H, eps_reach=resolve(None, skills, "eps_reach"),
                     eps_avoid=resolve(None, skills, "eps_avoid"))
    return z0, RoleSTLObjective(task.formula, assign), option_choices(options, avoid_mode, task.formula,
                                                                      assignment=assign)


def grad_vs_cem(skills, budgets, n_starts: int, seeds, H: int, iterations: int, dynamics=None) -> dict:
    """Best predicted robustness and wall time of ``cem`` and ``grad`` for every task, budget and
    seed (a seed: new layouts and colours), in the default setting; the two planners alternate
    which runs first."""
    options, dynamics, avoid_mode = option_setup(skills, load_dynamics(dynamics, skills=skills),
                                                 shield=resolve(None, skills, "shield"))
    kw = dict(horizon=H, dtype=torch.bfloat16, chunk_size=max(1, 200_000 // n_starts), iterations=iterations,
              switch_penalty=DEFAULT_SETTING["switch_penalty"], sticky=DEFAULT_SETTING["sticky"])
    runs = []
    for task_name in ("phi1", "phi2", "phi3"):
        for seed in seeds:
            z0, obj, choices = default_problem(skills, options, avoid_mode, task_name, n_starts, H, seed)
            for n in budgets:
                order = ("cem", "grad") if (seed + n) % 2 == 0 else ("grad", "cem")
                res = {}
                for pname in order:
                    planner = PLANNERS[pname](VFSWorldModelEnv(dynamics), obj, num_candidates=n, seed=seed,
                                              choices=choices, **kw)
                    plan = planner.plan(z0)
                    res[pname] = (plan.robustness, plan.time_s)
                diff = res["grad"][0] - res["cem"][0]
                runs.append({"task": task_name, "seed": seed, "budget": n,
                             **{f"{p}_mean": float(r.mean()) for p, (r, _) in res.items()},
                             **{f"{p}_min": float(r.min()) for p, (r, _) in res.items()},
                             **{f"{p}_s": t for p, (_, t) in res.items()},
                             "grad_better": int((diff > 1e-6).sum()), "grad_worse": int((diff < -1e-6).sum())})
                r = runs[-1]
                print(f"  {task_name} seed {seed} budget {n:>5}: cem {r['cem_mean']:+.4f} ({r['cem_s']:.2f} s)  "
                      f"grad {r['grad_mean']:+.4f} ({r['grad_s']:.2f} s)  grad better/worse on "
                      f"{r['grad_better']}/{r['grad_worse']} of {n_starts}", flush=True)
    summary = []
    for task_name in ("phi1", "phi2", "phi3"):
        for n in budgets:
            rs = [r for r in runs if r["task"] == task_name and r["budget"] == n]
            med = {key: statistics.median(r[key] for r in rs) for key in ("cem_mean", "grad_mean", "cem_min", "grad_min",
                                                                            "cem_s", "grad_s")}
            med["time_ratio"] = statistics.median(r["grad_s"] / r["cem_s"] for r in rs)
            summary.append({"task": task_name, "budget": n, **med, "grad_better": sum(r["grad_better"] for r in rs),
                            "grad_worse": sum(r["grad_worse"] for r in rs), "starts": n_starts * len(rs)})
    return {"starts": n_starts, "seeds": list(seeds), "budgets": list(budgets), "horizon": H,
            "dynamics_hidden": list(dynamics.net.hidden), "options": options.n, "avoid": avoid_mode,
            "summary": summary, "runs": runs}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--skills")
    p.add_argument("--dynamics", help="model for the latency table (default: the shipped 2 x 1024)")
    p.add_argument("--curve-dynamics", default="torchrl_stl/assets/zones/dynamics_256",
                   help="model for the budget curves (default: the shipped 2 x 256)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--candidates", type=int, default=10_000)
    p.add_argument("--horizon", type=int, default=24)
    p.add_argument("--budgets", type=int, nargs="+", default=[250, 1000, 4000, 10_000])
    p.add_argument("--starts", type=int, default=32)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json")
    p.add_argument("--plot")
    p.add_argument("--sections", nargs="+", choices=["latency", "curves", "grad"], default=["latency", "curves", "grad"])
    p.add_argument("--grad-budgets", type=int, nargs="+", default=[250, 1000, 4000])
    p.add_argument("--grad-starts", type=int, default=32)
    p.add_argument("--grad-seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--grad-json", help="write the grad-vs-CEM comparison here")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    skills = load_skills(a.skills)
    if "grad" in a.sections:
        print(f"Gradient planner vs CEM, default setting, {a.grad_starts} start states per seed, seeds {a.grad_seeds}")
        cmp = grad_vs_cem(skills, a.grad_budgets, a.grad_starts, a.grad_seeds, a.horizon, 4)
        print(f"{'task':>5} {'budget':>6} {'cem mean':>9} {'grad mean':>9} {'cem min':>8} {'grad min':>8} "
              f"{'cem s':>6} {'grad s':>6} {'ratio':>5} better/worse")
        for r in cmp["summary"]:
            print(f"{r['task']:>5} {r['budget']:>6} {r['cem_mean']:+9.4f} {r['grad_mean']:+9.4f} {r['cem_min']:+8.4f} "
                  f"{r['grad_min']:+8.4f} {r['cem_s']:6.2f} {r['grad_s']:6.2f} {r['time_ratio']:5.2f} "
                  f"{r['grad_better']}/{r['grad_worse']} of {r['starts']}")
        if a.grad_json:
            Path(a.grad_json).write_text(json.dumps(cmp, indent=2) + "\n")
    if not {"latency", "curves"} & set(a.sections):
        return 0
    dynamics = load_dynamics(a.dynamics, skills=skills)
    lat = latency(dynamics, a.repeats, a.candidates, a.horizon)
    print(f"Plan latency, random shooting, {a.candidates} candidates x horizon {a.horizon}, dynamics "
          f"{dynamics.net.hidden}, 1 thread (median of {a.repeats})")
    for r in lat:
        print(f"  {r['dtype']:>8}: plan {r['plan_s']:.3f} s, bare forward passes {r['bare_forward_s']:.3f} s, "
              f"overhead {100 * r['overhead']:+.1f}%")
    curve_dyn = load_dynamics(a.curve_dynamics, skills=skills)
    curves = budget_curves(skills, curve_dyn, a.budgets, a.starts, a.horizon, a.seed, torch.bfloat16)
    print(f"\nMean best predicted robustness over {a.starts} start states vs candidates per plan "
          f"(dynamics {curve_dyn.net.hidden})")
    print(f"{'task':>5} {'planner':>7} " + " ".join(f"{b:>8}" for b in a.budgets))
    for task, per in curves.items():
        for pname, vals in per.items():
            print(f"{task:>5} {pname:>7} " + " ".join(f"{v:+8.3f}" for v in vals))
    res = {"latency": lat, "budget_curves": {"budgets": a.budgets, "starts": a.starts, **curves},
           "dynamics_hidden": list(dynamics.net.hidden), "curve_dynamics_hidden": list(curve_dyn.net.hidden)}
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    if a.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
        for ax, (task, per) in zip(axes, curves.items()):
            for pname, vals in per.items():
                ax.plot(a.budgets, vals, "-o", label=pname)
            ax.set_xscale("log")
            ax.set_title(task)
            ax.set_xlabel("candidate trajectories per plan")
        axes[0].set_ylabel("mean best predicted robustness")
        axes[0].legend()
        fig.tight_layout()
        fig.savefig(a.plot, dpi=110)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
