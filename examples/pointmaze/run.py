"""PointMaze end to end: collect VFS data, train the VFS dynamics, evaluate a formula battery.

    python examples/pointmaze/run.py --quick        # a few minutes on 2 cores
    python examples/pointmaze/run.py                # the full run

Uses only torchrl_stl's public API: the env is registered by its contract (:mod:`maze`), the skills
are an object (:class:`scripted.WaypointSkills`, scripted for now), and the recipes ``collect``,
``train_dynamics`` and ``evaluate`` do the rest. Every formula is a template over roles ``i, j, k``
that each episode binds to distinct random regions; ``task_success_rate`` is the formula judged on
the env's own ``"in_region"`` flags at every low-level step. The last line printed is a JSON summary.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))  # maze.py, scripted.py

import torch  # noqa: E402

from torchrl_stl.envs import is_registered, register_env  # noqa: E402
from torchrl_stl.recipes import (  # noqa: E402
    CollectConfig,
    DynamicsTrainConfig,
    EvaluateConfig,
    collect,
    evaluate,
    train_dynamics,
)

import maze  # noqa: E402
from scripted import WaypointSkills  # noqa: E402

H = maze.contract.settings["horizon"]  # options per episode
ER, EA = maze.contract.settings["eps_reach"], maze.contract.settings["eps_avoid"]

# the formula battery: roles i, j, k are distinct random regions in every episode
FORMULAS = {
    "reach": f"F[0,{H}] (i > {ER})",
    "sequence": f"F[0,{H // 3}] (i > {ER}) & F[{H // 3},{2 * H // 3}] (j > {ER}) & F[{2 * H // 3},{H}] (k > {ER})",
    "avoid": f"F[0,{H}] (i > {ER}) & G[0,{H}] (j < {EA})",
    "until": f"(j < {EA}) U[0,{H}] (i > {ER})",
    "sequence_avoid": f"F[0,{H // 2}] (i > {ER}) & F[{H // 2},{H}] (j > {ER}) & G[0,{H}] (k < {EA})",
}

MODES = {  # transitions collected, dynamics epochs, episodes per formula
    "quick": {"transitions": 768, "num_envs": 64, "hidden": (128, 128), "max_epochs": 60, "episodes": 32},
    "full": {"transitions": 4608, "num_envs": 128, "hidden": (256, 256), "max_epochs": 200, "episodes": 100},
}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="the small run (CI)")
    p.add_argument("--out", default="runs/pointmaze", help="where the data and the dynamics go")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--formulas", default=",".join(FORMULAS), help="comma-separated names of FORMULAS")
    args = p.parse_args(argv)
    mode = MODES["quick" if args.quick else "full"]
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    if not is_registered(maze.contract.name):
        register_env(maze.contract)
    out = Path(args.out) / ("quick" if args.quick else "full")
    skills = WaypointSkills()
    summary = {"env": maze.contract.name, "mode": "quick" if args.quick else "full", "skills": "scripted",
               "tau": maze.contract.settings["tau"], "horizon": H}

    t = time.perf_counter()
    meta = collect(CollectConfig(transitions=mode["transitions"], horizon=H, num_envs=mode["num_envs"],
                                 env=maze.contract.name, seed=args.seed), out / "data", skills=skills, progress=False)
    summary["collect_s"] = round(time.perf_counter() - t, 1)
    summary["transitions"] = meta.get("transitions", mode["transitions"])

    t = time.perf_counter()
    dyn = train_dynamics(DynamicsTrainConfig(hidden=mode["hidden"], max_epochs=mode["max_epochs"], seed=args.seed,
                                             threads=torch.get_num_threads()),
                         out / "data", out / "dynamics", progress=False)
    summary["train_dynamics_s"] = round(time.perf_counter() - t, 1)
    summary["dynamics"] = {k: dyn[k] for k in ("val_one_step_mse", "val_persistence_mse", "epochs_run") if k in dyn}

    per = {}
    for name in args.formulas.split(","):
        t = time.perf_counter()
        res = evaluate(EvaluateConfig(task=FORMULAS[name], env=maze.contract.name, episodes=mode["episodes"],
                                      dynamics=str(out / "dynamics"), seed=args.seed), skills=skills, progress=False)
        per[name] = {key: res[key] for key in ("task_success_rate", "success_rate", "verdict_agreement", "noc_mean",
                                                "realised_robustness_mean", "planning_time_s_per_episode", "planner")}
        per[name]["wall_s"] = round(time.perf_counter() - t, 1)
        print(f"{name:15s} {FORMULAS[name]:70s} task success {res['task_success_rate']:.2f} "
              f"({per[name]['wall_s']} s)", flush=True)
    summary["formulas"] = per
    summary["task_success_rate"] = sum(v["task_success_rate"] for v in per.values()) / len(per)
    print(json.dumps(summary, default=str))
    return summary


if __name__ == "__main__":
    main()
