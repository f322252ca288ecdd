"""STLSP (the library's default) against DeepLTL and LTL2Action, task by task, on ZoneEnv.

For each of phi1-phi3 and the three case studies: task success on the physical trace (the timed
STL task) with its 95% interval, success on the untimed LTL reading, NoC, the low-level steps until
the task's co-safe reading is first satisfied, and wall time per episode; for each method its
training frames and wall clock, whether it is zero-shot and what it cannot express. The STLSP rows
are run here (``evaluate`` with the shipped default assets, 100 episodes, seed 0, kept under
``docs/results/baselines/stlsp/``; an existing row is reused); DeepLTL's and LTL2Action's are read
from their rows (``experiments/deepltl_rows.sh``, ``experiments/ltl2action_rows.sh``).

    python experiments/baseline_comparison.py --out docs/results/baselines/comparison.json
    python experiments/baseline_comparison.py --episodes 4 --only phi1 --stlsp-dir /tmp/stlsp --out /tmp/c.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

from torchrl_stl.assets import asset_path, default_dynamics_path, default_skills_path
from torchrl_stl.baselines.deepltl_harness import bind_roles, deepltl_reading, untimed_ltl_text
from torchrl_stl.envs import get_env
from torchrl_stl.errors import OptionError
from torchrl_stl.ltl import TRUE, NotCoSafeError, finite_trace_holds, progress
from torchrl_stl.metrics import wilson_interval
from torchrl_stl.recipes import CASE_STUDIES, EvaluateConfig, case_formula, evaluate, load_skills, load_trajectories
from torchrl_stl.stl import parse
from torchrl_stl.tasks import role_names

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results" / "baselines"
TASKS = ("phi1", "phi2", "phi3", "phi_a", "phi_b", "phi_c")
STLSP_COMMAND = "python experiments/baseline_comparison.py --out docs/results/baselines/comparison.json"


def steps_to_reading(reading, truth: torch.Tensor, names) -> int | None:
    """The first low-level step at which the co-safe LTL ``reading`` is satisfied on the boolean
    region trace ``truth [T + 1, C]`` (the start is step 0), or ``None`` if it never is."""
    f = reading
    for t in range(truth.shape[0]):
        f = progress(f, [names[c] for c in truth[t].nonzero().flatten().tolist()])
        if f == TRUE:
            return t
    return None


def stlsp_row(task: str, episodes: int, seed: int, path: Path) -> dict:
    """Runs (or reuses) the STLSP row of ``task``: evaluate's summary plus the untimed success and
    the steps to the co-safe reading, from the episodes' physical traces."""
    key = {"task": task, "episodes": episodes, "seed": seed}
    if path.exists():
        old = json.loads(path.read_text())
        if old.get("key") == key:
            return old
    with tempfile.TemporaryDirectory() as tmp:
        traj_path = Path(tmp) / "traj.pt"
        t0 = time.perf_counter()
        text = task
        if task in CASE_STUDIES:  # over the colours, at the shipped skills' thresholds (as evaluate's default)
            s = get_env("zones").defaults_for(load_skills())
            text = case_formula(task, eps_reach=s["eps_reach"], eps_avoid=s["eps_avoid"])
        res = evaluate(EvaluateConfig(task=text, episodes=episodes, seed=seed, trajectories=str(traj_path)),
                       progress=False)
        wall = time.perf_counter() - t0
        traj = load_trajectories(traj_path)
    names = list(traj["names"])
    roles = torch.as_tensor(traj["roles"], dtype=torch.long)
    over_roles = bool((roles >= 0).any())
    slots = role_names(roles.shape[1])  # i, j, k (and l, ... where the formula names more regions)
    formula = parse(traj["formula"], signals=slots if over_roles else tuple(names))
    try:
        reading = deepltl_reading(task, formula, over_roles=over_roles)
        followed_text, untimed_text = reading.followed, reading.untimed
    except NotCoSafeError:  # no co-safe reading (F G): no steps to success, the untimed formula all the same
        followed_text, untimed_text = None, untimed_ltl_text(formula)
    truth = torch.as_tensor(traj["regions"]) > 0
    steps, untimed_ok = [], []
    for e in range(truth.shape[0]):
        colors = {r: names[int(roles[e, i])] for i, r in enumerate(slots) if over_roles and int(roles[e, i]) >= 0}
        if followed_text is not None:
            steps.append(steps_to_reading(bind_roles(followed_text, colors), truth[e], names))
        untimed_ok.append(bool(finite_trace_holds(bind_roles(untimed_text, colors), truth[e][None], tuple(names))[0]))
    reached = [s for s in steps if s is not None]
    n = len(untimed_ok)
    row = {"key": key, "method": "STLSP", "task": task, "formula": res["formula"], "episodes": res["episodes"],
           "task_success_rate": res["task_success_rate"], "task_success_rate_ci95": res["task_success_rate_ci95"],
           "untimed_success_rate": sum(untimed_ok) / n,
           "untimed_success_rate_ci95": list(wilson_interval(sum(untimed_ok), n)),
           "noc_mean": res["noc_mean"], "steps_to_success_mean": sum(reached) / len(reached) if reached else None,
           "wall_s_per_episode": wall / n, "verdict_agreement": res["verdict_agreement"],
           "followed_formula": followed_text, "untimed_formula": untimed_text, "command": STLSP_COMMAND}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(row, indent=1) + "\n")
    return row


def baseline_row(method: str, task: str, path: Path) -> dict | None:
    """A DeepLTL or LTL2Action row from its result file (``None`` where it was not run)."""
    if not path.exists():
        return None
    d = json.loads(path.read_text())
    return {"method": method, "task": task, "formula": d["formula"], "episodes": d["episodes"],
            "task_success_rate": d["task_success_rate"], "task_success_rate_ci95": d["task_success_rate_ci95"],
            "untimed_success_rate": d.get("untimed_success_rate"),
            "untimed_success_rate_ci95": d.get("untimed_success_rate_ci95"), "noc_mean": d["noc_mean"],
            "steps_to_success_mean": d.get("steps_to_success_mean"),
            "wall_s_per_episode": d.get("wall_s_per_episode", d["wall_s"] / max(d["episodes"], 1)),
            "followed_formula": d.get("followed_formula", d.get("ltl_formula"))}


def battery_rows(stlsp_summary: Path, deepltl_dir: Path) -> list[dict]:
    """The formula battery side by side: STLSP's row of each template (its battery summary) and
    DeepLTL's (``battery_<template>.json``), or the one-line reason DeepLTL refused it."""
    rows = []
    for r in json.loads(stlsp_summary.read_text())["rows"]:
        name = r["template"]
        row = {"template": name, "what": r["what"], "feasible": r["feasible"],
               "stlsp_task_success_rate": r["task_success_rate"],
               "stlsp_task_success_rate_ci95": r["task_success_rate_ci95"], "stlsp_episodes": r["episodes"]}
        done, refused = deepltl_dir / f"battery_{name}.json", deepltl_dir / f"battery_{name}.refused.txt"
        if done.exists():
            d = json.loads(done.read_text())
            row.update(deepltl_task_success_rate=d["task_success_rate"],
                       deepltl_task_success_rate_ci95=d["task_success_rate_ci95"],
                       deepltl_untimed_success_rate=d["untimed_success_rate"], deepltl_episodes=d["episodes"],
                       deepltl_followed=d["followed_formula"], deepltl="runs")
        elif refused.exists():
            reason = refused.read_text().strip().splitlines()[-1]
            row.update(deepltl="refused: outside the co-safe fragment" if "co-safe" in reason else "refused",
                       deepltl_reason=reason.removeprefix("torchrl-stl: error: "))
        else:
            continue
        rows.append(row)
    return rows


def _manifest(path: Path) -> dict:
    return json.loads(path.read_text()) if path.exists() else {}


def methods() -> list[dict]:
    """Each method's training cost (frames, wall clock, from the shipped manifests), whether it is
    zero-shot and what it cannot express."""
    skills = _manifest(default_skills_path() / "manifest.json")
    dyn = _manifest(default_dynamics_path() / "manifest.json")
    data = dyn.get("data", {})
    data_frames = int(data.get("transitions", 0)) * int(data.get("tau", 0))
    deepltl = _manifest(asset_path("zones", "deepltl", "manifest.json"))
    l2a = _manifest(asset_path("zones", "ltl2action", "manifest.json"))
    return [
        {"method": "STLSP", "frames": skills.get("frames", 0) + data_frames,
         "what_frames": f"skills {skills.get('frames', 0):,} (PPO) + VFS data {data_frames:,} "
                        f"({data.get('transitions', 0):,} options x {data.get('tau', 0)} steps)",
         "training_wall_s": skills.get("training_wall_s", 0.0) + dyn.get("metrics", {}).get("train_wall_s", 0.0),
         "zero_shot": "yes: any STL formula over the skills' regions, planned at run time",
         "cannot_express": "infinite-horizon tasks (every window is bounded)"},
        {"method": "DeepLTL", "frames": deepltl.get("frames"), "what_frames": "PPO over its curriculum",
         "training_wall_s": deepltl.get("training_wall_s"),
         "zero_shot": "yes: any co-safe LTL formula, through its automaton's reach-avoid sequences",
         "cannot_express": "deadlines (no time bounds); here also G and negated eventualities (finite fragment)"},
        {"method": "LTL2Action", "frames": l2a.get("frames"), "what_frames": "PPO over its formula sampler",
         "training_wall_s": l2a.get("training_wall_s"),
         "zero_shot": "yes, within its sampler's formula shapes (other phrasings fail)",
         "cannot_express": "deadlines (no time bounds)"},
    ]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only", help="comma-separated tasks (default: " + ", ".join(TASKS) + ")")
    p.add_argument("--stlsp-dir", default=str(RESULTS / "stlsp"), help="where the STLSP rows are kept")
    p.add_argument("--battery", default=str(ROOT / "docs" / "results" / "generalisation" / "battery" / "zones_final"
                                            / "summary.json"), help="STLSP's battery summary to set beside DeepLTL's rows")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    tasks = args.only.split(",") if args.only else list(TASKS)
    unknown = [t for t in tasks if t not in TASKS]
    if unknown or args.episodes < 1:
        print(f"baseline_comparison: unknown tasks {unknown} (known: {', '.join(TASKS)})" if unknown
              else "baseline_comparison: --episodes must be >= 1", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    rows, not_run = [], []
    for task in tasks:
        try:
            r = stlsp_row(task, args.episodes, args.seed, Path(args.stlsp_dir) / f"{task}.json")
            rows.append({k: v for k, v in r.items() if k != "key"})
        except OptionError as e:  # a task evaluate cannot run, said why
            not_run.append({"method": "STLSP", "task": task, "reason": str(e)})
        name = f"t2_deepltl_{task}" if task.startswith("phi") and task[3:].isdigit() else f"case_{task}"
        for method, path in (("DeepLTL", RESULTS / "deepltl" / f"{name}.json"),
                             ("LTL2Action (its sampler's phrasing)", RESULTS / f"t2_ltl2action_sampler_{task}.json"),
                             ("LTL2Action (the paper's phrasing)", RESULTS / f"t2_ltl2action_{task}.json")):
            b = baseline_row(method, task, path)
            if b is not None:
                rows.append(b)
        print(f"{task}: " + ", ".join(f"{r['method']} {r.get('task_success_rate', float('nan')):.2f}" for r in rows
                                      if r["task"] == task), flush=True)
    battery = (battery_rows(Path(args.battery), RESULTS / "deepltl") if Path(args.battery).exists() else [])
    out = {"tasks": rows, "not_run": not_run, "methods": methods(), "battery": battery, "episodes": args.episodes,
           "seed": args.seed, "command": STLSP_COMMAND}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
