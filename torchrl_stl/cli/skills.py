"""``torchrl-stl evaluate-skills``, ``plot-values`` and ``zones-picture``: the skills and the arena."""

from __future__ import annotations

import time

import torch

from ..configs import add_config_arguments, config_from_args
from ..envs.zones_figures import ZonesPictureConfig, plot_value_maps, zones_picture
from ..errors import UserError
from ..recipes.common import write_json
from ..recipes.skill_evaluation import evaluate_skills
from ..setup import load_skills, resolve
from .args import add_device_argument, add_env_argument, add_obs_argument, apply_obs, count, number, record_evaluation

__all__ = ["PARSERS"]


def add_evaluate_skills(sub, name: str, help_text: str) -> None:
    e = sub.add_parser(name, help=help_text)
    e.add_argument("--skills", help="skill folder (default: the shipped asset of --env)")
    add_env_argument(e, "whose shipped skills")
    add_obs_argument(e)
    e.add_argument("--episodes", type=count(1, 1_000_000), default=1000)
    e.add_argument("--max-steps", type=count(1, 1_000_000),
                   help="low-level steps per episode (default: the env's, zones 500, maniskill 50 = one skill execution)")
    e.add_argument("--seed", type=int, default=12345)
    e.add_argument("--avoid-prob", type=number(0.0, 1.0),
                   help="reach-avoid skills: each other colour is avoided with this probability per episode, and "
                        "entering one fails it (default: 0.5 for reach-avoid skills, 0 otherwise)")
    e.add_argument("--paper", action="store_true", help="the paper's reach skills (ZoneEnv)")
    e.add_argument("--json", help="write the result as JSON")
    e.add_argument("--update-manifest", action="store_true",
                   help="record the result under 'evaluation' in the skill folder's manifest.json")
    add_device_argument(e, "the skills and the envs")
    e.set_defaults(func=run_evaluate_skills)


def run_evaluate_skills(args) -> int:
    torch.set_num_threads(1)
    apply_obs(args, dynamics=False)
    lib = load_skills(args.skills, env=args.env, paper=args.paper).to(args.device)
    max_steps = resolve(args.max_steps, lib, "skill_max_steps")
    avoid_prob = args.avoid_prob if args.avoid_prob is not None else (
        0.5 if getattr(lib, "avoid_conditioned", False) else 0.0)
    if not 0.0 <= avoid_prob <= 1.0:
        raise UserError(f"--avoid-prob must be in [0, 1], got {avoid_prob}")
    t0 = time.perf_counter()
    res = evaluate_skills(lib, episodes=args.episodes, max_steps=max_steps, seed=args.seed, avoid_prob=avoid_prob,
                          device=args.device)
    res["eval_wall_s"] = time.perf_counter() - t0
    lost = any("lost_rate" in r for r in res["skills"].values())
    print(f"{'skill':>8} {'success':>8} {'95% CI':>15} {'mean steps':>11} {'entered avoid':>14}"
          + (f" {'cube lost':>10}" if lost else "")
          + f"   ({args.episodes} episodes, <= {max_steps} steps, avoid probability {avoid_prob})")
    for skill, r in res["skills"].items():
        ms = f"{r['mean_steps']:.1f}" if r["mean_steps"] is not None else "-"
        print(f"{skill:>8} {r['success_rate']:8.3f} [{r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}] {ms:>11} "
              f"{r['violation_rate']:14.3f}" + (f" {r['lost_rate']:10.3f}" if lost else ""))
    write_json(args.json, res)
    if args.update_manifest:
        record_evaluation(lib.manifest_path, res)
    return 0


def add_plot_values(sub, name: str, help_text: str) -> None:
    p = sub.add_parser(name, help=help_text)
    p.add_argument("--skills", help="skill folder (default: the shipped asset)")
    p.add_argument("--seed", type=int, default=0, help="layout seed")
    p.add_argument("--resolution", type=count(2, 2000), default=60)
    p.add_argument("--out", default="docs/results/skills/value_maps.png")
    p.set_defaults(func=run_plot_values)


def run_plot_values(args) -> int:
    out = plot_value_maps(load_skills(args.skills), seed=args.seed, resolution=args.resolution, out=args.out)
    print(f"picture: {out}")
    return 0


def add_zones_picture(sub, name: str, help_text: str) -> None:
    p = sub.add_parser(name, help=help_text)
    add_config_arguments(p, ZonesPictureConfig)
    p.set_defaults(func=run_zones_picture)


def run_zones_picture(args) -> int:
    try:
        res = zones_picture(config_from_args(ZonesPictureConfig, args))
    except ValueError as e:
        raise UserError(str(e)) from None
    for v in res["visits"]:
        at = v["reached_at_step"]
        print(f"{v['goal']:>7}: {'reached after ' + str(at) + ' steps' if at else 'not reached'}")
    print(f"picture: {res['out']}")
    return 0


PARSERS = {"evaluate-skills": add_evaluate_skills, "plot-values": add_plot_values, "zones-picture": add_zones_picture}
