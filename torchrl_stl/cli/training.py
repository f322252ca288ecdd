"""``torchrl-stl train-skills``, ``collect``, ``train-dynamics`` and ``evaluate-dynamics``."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from ..configs import add_config_arguments, config_from_args
from ..data.collected import CALL_FIELDS as RESUMED_FIELDS  # what a resumed collection keeps of its call
from ..distributed import require_ray
from ..envs.contract import get_env
from ..errors import UserError, one_line
from ..recipes.collection import CollectConfig, collect, interrupted_collection
from ..recipes.common import write_json
from ..recipes.dynamics_training import DynamicsTrainConfig, evaluate_dynamics_on_fresh_episodes, train_dynamics
from ..recipes.her_learner import HERTrainConfig
from ..recipes.skill_training import SkillTrainConfig, train_skills
from ..recipes.train_skills_her import train_skills_her
from ..runs import RunLockError
from .args import add_env_argument, add_obs_argument, apply_obs, config_errors, count, note, record_evaluation

__all__ = ["PARSERS"]


# ----- train-skills -----------------------------------------------------------------------------
def add_train_skills(sub, name: str, help_text: str) -> None:
    p = sub.add_parser(name, help=help_text)
    p.add_argument("--config", help="JSON file with SkillTrainConfig fields")
    p.add_argument("--out", default="runs/skills", help="run folder (checkpoint, logs, skills/)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--algo", choices=["ppo", "her"],
                   help="ppo (default for zones: SkillTrainConfig) or her (default for maniskill: TD3 + hindsight "
                        "relabeling, HERTrainConfig; --num-envs does not apply)")
    add_config_arguments(p, SkillTrainConfig)
    add_config_arguments(p, HERTrainConfig)  # its flags are SkillTrainConfig's (the same names)
    p.set_defaults(func=run_train_skills)


def run_train_skills(args) -> int:
    algo = args.algo or get_env(args.env_name or "zones").skill_algo
    if algo == "her":
        if args.collector or args.device:
            raise UserError("--collector / --device apply to --algo ppo (her: --workers N plays the episodes "
                            "on N simulator workers)")
        if args.ray_address and not args.workers:
            raise UserError("--ray-address needs --workers N")
        cfg, run = config_from_args(HERTrainConfig, args, args.config), train_skills_her
    else:
        cfg, run = config_from_args(SkillTrainConfig, args, args.config), train_skills
    if getattr(cfg, "collector", "single") == "ray" or (algo == "her" and cfg.workers):
        require_ray()  # before any work: which extra to install
    torch.set_num_threads(cfg.threads)
    try:
        final = run(cfg, args.out, resume=args.resume, note=note)
    except RunLockError as e:
        raise UserError(str(e)) from None
    print(json.dumps({k: v for k, v in final.items() if k.startswith(("eval_", "train_", "frames", "wall"))}, indent=2))
    print(f"skills: {Path(args.out) / 'skills'}")
    return 0


# ----- collect ----------------------------------------------------------------------------------
def add_collect(sub, name: str, help_text: str) -> None:
    p = sub.add_parser(name, help=help_text,
                       description="Collect VFS transitions with random options into a dataset folder (extended "
                       "if it exists). Batches are committed as they finish; after a kill, --resume finishes the "
                       "interrupted collection with its own settings.")
    p.add_argument("--out", default="runs/data", help="dataset folder (extended if it exists)")
    p.add_argument("--resume", action="store_true",
                   help="finish the collection interrupted in --out (its own settings; starts fresh if there is none)")
    p.add_argument("--config", help="JSON file with CollectConfig fields (the flags given override it)")
    add_config_arguments(p, CollectConfig)
    add_obs_argument(p)
    p.add_argument("--workers", type=count(1, 10_000), default=1,
                   help="run the batches on N Ray workers (the distributed extra); the same dataset as 1")
    p.add_argument("--ray-address", metavar="ADDR", help="with --workers: join the Ray cluster at ADDR")
    p.set_defaults(func=run_collect)


def run_collect(args) -> int:
    apply_obs(args, dynamics=False)
    if args.ray_address and args.workers == 1:
        raise UserError("--ray-address needs --workers N > 1")
    if args.workers > 1:
        require_ray()
    try:
        prog = interrupted_collection(args.out) if args.resume and Path(args.out).is_dir() else None
        recorded = {k: v for k, v in prog["config"].items() if k in RESUMED_FIELDS} if prog else {}
        cfg = config_from_args(CollectConfig, args, args.config, base=recorded)
        torch.set_num_threads(cfg.threads)
        meta = collect(cfg, args.out, resume=args.resume, note=note, workers=args.workers,
                       ray_address=args.ray_address)
    except (ValueError, FileNotFoundError, RunLockError) as e:
        raise UserError(str(e)) from None
    except OSError as e:
        raise UserError(f"--out {one_line(args.out)}: {one_line(e.strerror or e)}") from None
    run = meta["this_run"]
    if run["nothing_to_do"]:
        print(f"dataset {args.out}: {meta['transitions']} transitions, {meta['episodes']} episodes (unchanged)")
        return 0
    call = meta["calls"][-1]
    done = f"added {call['added_transitions']} transitions in {call['wall_s']:.1f} s"
    if run["resumed"]:
        done += f" (this run: {run['added_transitions']})"
    print(f"{done}; dataset {args.out}: {meta['transitions']} transitions, {meta['episodes']} episodes")
    return 0


# ----- train-dynamics / evaluate-dynamics -------------------------------------------------------
def add_train_dynamics(sub, name: str, help_text: str) -> None:
    t = sub.add_parser(name, help=help_text,
                       description="Train the VFS dynamics model on a collected dataset. OUT/checkpoint.pt is "
                       "written every epoch; after a kill, --resume continues it (bit-identical to an "
                       "uninterrupted run).")
    t.add_argument("--data", default="runs/data")
    t.add_argument("--out", default="runs/dynamics")
    t.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt (starts fresh if there is none)")
    t.add_argument("--config", help="JSON with DynamicsTrainConfig fields")
    add_config_arguments(t, DynamicsTrainConfig)
    t.set_defaults(func=run_train_dynamics)


def run_train_dynamics(args) -> int:
    cfg = config_from_args(DynamicsTrainConfig, args, args.config)
    torch.set_num_threads(cfg.threads)
    try:
        metrics = train_dynamics(cfg, args.data, args.out, resume=args.resume, note=note)
    except (TypeError, ValueError, FileNotFoundError, RunLockError) as e:
        raise UserError(str(e).splitlines()[0] if str(e) else type(e).__name__) from None
    except OSError as e:
        raise UserError(f"{one_line(e.filename or args.out)}: {one_line(e.strerror or e)}") from None
    print(json.dumps(metrics, indent=2))
    if metrics.get("paused"):
        print(f"paused after {metrics['epochs_run']} epochs; checkpoint: {metrics['checkpoint']} (--resume continues)")
    else:
        print(f"model: {args.out}")
    return 0


def add_evaluate_dynamics(sub, name: str, help_text: str) -> None:
    e = sub.add_parser(name, help=help_text)
    e.add_argument("--model", help="dynamics folder (default: the shipped asset of --env)")
    add_env_argument(e, "whose shipped assets")
    e.add_argument("--data", help="dataset whose training split fits the mean-change baseline (default: a fresh "
                                   "collection of --fit-episodes)")
    e.add_argument("--episodes", type=count(1, 1_000_000), default=500, help="fresh held-out episodes to collect and score")
    e.add_argument("--horizon", type=count(1, 10_000), default=24)
    e.add_argument("--seed", type=int, default=987)
    e.add_argument("--skills", help="skill folder (default: the shipped asset)")
    e.add_argument("--json")
    e.add_argument("--update-manifest", action="store_true",
                   help="record the result under 'evaluation' in the model folder's manifest.json")
    e.add_argument("--save-errors", action="store_true",
                   help="keep the model's one-step errors on the fresh episodes in its folder (errors.pt): plan and "
                        "evaluate then report each plan's success probability")
    e.set_defaults(func=run_evaluate_dynamics)


def run_evaluate_dynamics(args) -> int:
    try:
        model, res = evaluate_dynamics_on_fresh_episodes(args.model, env=args.env, data=args.data,
                                                         episodes=args.episodes, horizon=args.horizon, seed=args.seed,
                                                         skills=args.skills, save_errors=args.save_errors)
    except (FileNotFoundError, ValueError) as err:
        raise UserError(str(err)) from None
    for part in ("one_step", f"open_loop_{res['horizon']}"):
        r = res[part]
        print(f"{part:>12}: model {r['model_mse']:.5f}   persistence {r['persistence_mse']:.5f}   "
              f"mean-change {r['mean_change_mse']:.5f}")
    print(f"({res['episodes']} fresh episodes)")
    write_json(args.json, res)
    if args.update_manifest:
        record_evaluation(model.manifest_path, res)
    if args.save_errors:
        print(f"held-out errors ({len(model.errors)} transitions) saved in {Path(model.manifest_path).parent}")
    return 0


PARSERS = {"train-skills": add_train_skills, "collect": add_collect, "train-dynamics": add_train_dynamics,
           "evaluate-dynamics": add_evaluate_dynamics}


# ----- distill-pixels ---------------------------------------------------------------------------
def add_distill_pixels(sub, name: str, help_text: str) -> None:
    from ..recipes.distill_pixels import DistillConfig

    p = sub.add_parser(name, help=help_text,
                       description="Distil the state-based ManiSkill push skills into skills that read only the "
                       "camera image, the gripper's proprioception and the goal (DAgger; ParallelEnv rendering "
                       "workers; resumable).")
    p.add_argument("--config", help="JSON file with DistillConfig fields (configs/maniskill_pixels.json)")
    p.add_argument("--out", default="runs/pixel_skills", help="run folder (checkpoint, data, logs, skills/)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    add_config_arguments(p, DistillConfig)
    p.set_defaults(func=run_distill_pixels)


def run_distill_pixels(args) -> int:
    from ..recipes.distill_pixels import DistillConfig, distill_pixels

    cfg = config_from_args(DistillConfig, args, args.config)
    with config_errors(args.config):
        cfg.validate()
    torch.set_num_threads(cfg.threads)
    try:
        final = distill_pixels(cfg, args.out, resume=args.resume, note=note)
    except RunLockError as e:
        raise UserError(str(e)) from None
    except ValueError as e:
        raise UserError(one_line(e)) from None
    print(json.dumps(final, indent=2))
    print(f"skills: {Path(args.out) / 'skills'}")
    return 0


PARSERS["distill-pixels"] = add_distill_pixels
