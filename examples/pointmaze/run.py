"""PointMaze end to end: PPO skills, VFS data, VFS dynamics, a formula battery.

    python examples/pointmaze/run.py --quick   # the shipped skills + a short PPO run (CI; a few minutes)
    python examples/pointmaze/run.py           # trains the skills from scratch (resumable), the full battery

Uses only torchrl_stl's public API. The env is registered by its contract (:mod:`maze`). The skills are
trained by the library's PPO recipe (``train_skills``, settings in ``ppo.json``) on the library's generic
goal env over that contract; :class:`learned.MazeSkills` reads the trained library as a VFS. Then the
recipes ``collect``, ``train_dynamics`` and ``evaluate`` do the rest. Every formula is a template over
roles ``i, j, k`` that each episode binds to distinct random regions; ``task_success_rate`` is the formula
judged on the env's own region signal at every low-level step. The last line printed is a JSON summary.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))  # maze.py, learned.py

import torch  # noqa: E402

from torchrl_stl.envs import is_registered, register_env  # noqa: E402
from torchrl_stl.recipes import (  # noqa: E402
    CollectConfig,
    DynamicsTrainConfig,
    EvaluateConfig,
    SkillTrainConfig,
    collect,
    evaluate,
    evaluate_skills,
    load_skills,
    train_dynamics,
    train_skills,
)

import maze  # noqa: E402
from learned import MazeSkills  # noqa: E402

PPO_CONFIG = HERE / "ppo.json"  # the settings of the shipped skills (skills/manifest.json has them too)
SHIPPED = HERE / "skills"  # what `run.py` (full mode) trained, copied: skills.pt + manifest.json
ER = EA = 0.9  # MazeSkills' VFS: V_i > 0.9 exactly while region i holds


def battery(horizon: int) -> dict:
    """The formula battery: roles i, j, k are distinct random regions in every episode."""
    H, a, b = horizon, horizon // 3, 2 * horizon // 3
    return {
        "reach": f"F[0,{H}] (i > {ER})",
        "sequence": f"F[0,{a}] (i > {ER}) & F[{a},{b}] (j > {ER}) & F[{b},{H}] (k > {ER})",
        "avoid": f"F[0,{H}] (i > {ER}) & G[0,{H}] (j < {EA})",
        "until": f"(j < {EA}) U[0,{H}] (i > {ER})",
        "sequence_avoid": f"F[0,{H // 2}] (i > {ER}) & F[{H // 2},{H}] (j > {ER}) & G[0,{H}] (k < {EA})",
    }


MODES = {
    # ppo_frames: the PPO run's budget (None: ppo.json's); skill_episodes: per-goal check of the skills
    "quick": {"ppo_frames": 65_536, "ppo_eval_episodes": 16, "skill_episodes": 16, "transitions": 768,
              "num_envs": 64, "hidden": (128, 128), "max_epochs": 60, "episodes": 32},
    "full": {"ppo_frames": None, "ppo_eval_episodes": None, "skill_episodes": 100, "transitions": 4608,
             "num_envs": 128, "hidden": (256, 256), "max_epochs": 200, "episodes": 100},
}


def ppo_config(**overrides) -> SkillTrainConfig:
    """``ppo.json`` as a :class:`SkillTrainConfig`, with ``overrides`` (``None`` values ignored)."""
    data = {**json.loads(PPO_CONFIG.read_text()), **{k: v for k, v in overrides.items() if v is not None}}
    return SkillTrainConfig(**{**data, "hidden": tuple(data["hidden"])})


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="the small run (CI): plans with the shipped skills")
    p.add_argument("--skills", default=None, help="plan with these skills (a skills or train_skills folder) "
                   "instead of training them (full mode) or the shipped ones (quick mode)")
    p.add_argument("--out", default="runs/pointmaze", help="where the PPO run, the data and the dynamics go")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--formulas", default=None, help="comma-separated names of the battery (default: all)")
    args = p.parse_args(argv)
    name = "quick" if args.quick else "full"
    mode, out = MODES[name], Path(args.out) / name
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    if not is_registered(maze.contract.name):
        register_env(maze.contract)
    summary = {"env": maze.contract.name, "mode": name}

    # 1. skills: the library's PPO recipe on the maze (quick: a short run from scratch, to show it trains;
    #    full: the whole run, resumed where a killed one stopped)
    cfg = ppo_config(total_frames=mode["ppo_frames"], eval_episodes=mode["ppo_eval_episodes"],
                     eval_every=0 if args.quick else None, seed=args.seed)
    if args.quick or args.skills is None:
        t = time.perf_counter()
        row = train_skills(cfg, out / "ppo", resume=not args.quick, progress=False, note=print)
        summary["ppo"] = {"frames": row["frames"], "wall_s": round(time.perf_counter() - t, 1),
                          "training_wall_s": round(row["wall_s"], 1),
                          **{k: round(v, 3) for k, v in row.items() if k.startswith("eval_success")}}
        print(f"PPO {row['frames']} frames, {row['wall_s']:.0f} s: eval success per goal "
              f"{ {k[13:]: round(v, 2) for k, v in row.items() if k.startswith('eval_success_')} }", flush=True)
    path = args.skills or (SHIPPED if args.quick else out / "ppo" / "skills")
    skills = MazeSkills(load_skills(str(path), env=maze.contract.name), defaults={"eps_reach": ER, "eps_avoid": EA})
    settings = maze.contract.defaults_for(skills)
    summary.update(skills=str(path), tau=settings["tau"], horizon=settings["horizon"],
                   frame_skip=skills.meta["env"]["frame_skip"])

    # 2. the skills alone: each goal from corridor starts, reach-only and with random avoid sets
    t = time.perf_counter()
    per_goal = {}
    for avoid_prob in (0.0, 0.25):
        ev = evaluate_skills(skills, episodes=mode["skill_episodes"], max_steps=2 * settings["tau"], seed=args.seed,
                             env_kwargs=skills.meta["env"], avoid_prob=avoid_prob, batch=250)
        per_goal[f"avoid_prob={avoid_prob}"] = {g: {"success": r["success_rate"], "ci95": r["ci95"],
                                                    "mean_steps": r["mean_steps"], "violation": r["violation_rate"]}
                                                for g, r in ev["skills"].items()}
    summary["skill_eval"] = {**per_goal, "max_steps": 2 * settings["tau"],
                             "wall_s": round(time.perf_counter() - t, 1)}
    print(f"skills ({time.perf_counter() - t:.0f} s):", json.dumps(
        {k: {g: r["success"] for g, r in v.items()} for k, v in per_goal.items()}), flush=True)

    # 3. VFS data and the VFS dynamics
    H = settings["horizon"]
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

    # 4. the formula battery, planned on the learned dynamics, judged on the env's region signal
    formulas = battery(H)
    per = {}
    for fname in (args.formulas.split(",") if args.formulas else formulas):
        t = time.perf_counter()
        res = evaluate(EvaluateConfig(task=formulas[fname], env=maze.contract.name, episodes=mode["episodes"],
                                      dynamics=str(out / "dynamics"), seed=args.seed), skills=skills, progress=False)
        per[fname] = {key: res[key] for key in ("task_success_rate", "task_success_rate_ci95", "success_rate",
                                                 "verdict_agreement", "noc_mean", "realised_robustness_mean",
                                                 "planning_time_s_per_episode", "planner", "avoid", "episodes")}
        per[fname].update(formula=formulas[fname], wall_s=round(time.perf_counter() - t, 1))
        print(f"{fname:15s} {formulas[fname]:70s} task success {res['task_success_rate']:.2f} "
              f"verdict agreement {res['verdict_agreement']:.2f} ({per[fname]['wall_s']} s)", flush=True)
    summary["formulas"] = per
    summary["task_success_rate"] = sum(v["task_success_rate"] for v in per.values()) / len(per)
    print(json.dumps(summary, default=str))
    return summary


if __name__ == "__main__":
    main()
