"""Recipe: train the ZoneEnv goal-reaching skills with TorchRL's PPO pieces.

One goal-conditioned actor/critic (the SkillLibrary) on a batched ZoneEnv with a random goal
colour per episode; sparse reward 1 on entering a zone of the goal colour (terminal), time-out
as truncation (bootstrapped by GAE). Checkpoints every few batches and resumes after a kill.

    torchrl-stl train-skills --out runs/skills            # full run
    torchrl-stl train-skills --out runs/skills --resume   # continue after an interruption
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

__all__ = ["SkillTrainConfig", "train_skills", "load_config"]

log = logging.getLogger(__name__)


@dataclass
class SkillTrainConfig:
    """PPO skill training configuration (fields mirror the pieces they configure).

    Attributes:
        num_envs: parallel ZoneEnvs in the collector.
        rollout: steps per env per batch (``frames_per_batch = num_envs * rollout``).
        total_frames: environment steps to train for.
        max_steps: training episode time limit (truncation).
        gamma: discount; V ~ gamma ** (steps to reach), so it fixes what a value threshold means.
        lmbda: GAE lambda.
        lr: Adam learning rate (linearly annealed to 0 when ``anneal_lr``).
        epochs: PPO epochs per batch.
        minibatch: PPO minibatch size.
        clip: PPO clip epsilon.
        entropy: entropy bonus coefficient.
        critic_coeff: critic loss weight.
        max_grad_norm: gradient clipping.
        hidden: hidden widths of actor and critic.
        activation: activation of actor and critic.
        goal_lidar: also feed the goal colour's lidar to the networks (SkillLibrary ``goal_select``).
        anneal_lr: anneal the learning rate linearly.
        eval_every: batches between deterministic evaluations (0: never).
        eval_episodes: episodes per skill per evaluation.
        eval_max_steps: low-level steps an evaluation episode may take.
        early_stop_success: stop once the worst skill's evaluation success reaches this on two
            evaluations in a row (``None``: train for ``total_frames``).
        checkpoint_every: batches between checkpoints.
        seed: seed of env, networks and sampling.
        threads: torch intra-op threads.
        logger: TorchRL logger backend (``"csv"``, ``"tensorboard"`` or ``""``).
        avoid_prob: ``> 0`` trains reach-avoid options (ZoneEnv ``avoid="random"``): each non-goal
            colour is avoided with this probability per episode, entering one ends the episode as
            a failure, and the networks read the avoid set (``SkillLibrary(avoid_conditioned=True)``).
        inside_value: the library's value is 1 inside a goal zone (``SkillLibrary(inside_threshold=...)``,
            from the lidar), so ``V_i > eps_reach`` at a sample means "in a zone of colour i".
        init_from: a skills folder (or run folder) to warm-start from: its weights, with zeros for
            the inputs it lacks (``SkillLibrary.init_from``); the networks' sizes must match.
        defaults: execution defaults stored with the skills (``meta["defaults"]``; e.g.
            ``{"on_reach": "hold", "eps_avoid": 0.9}``): ``plan`` / ``evaluate`` / ``collect`` use them
            in place of the env's (``recipes.loading.resolve``).
        env_name: the low-level env: ``"zones"`` (ZoneEnv) or ``"maniskill"`` (PushCubeToZones-v1).
        env: extra keyword arguments of that env (ZoneEnv: num_bins, colors, yaw_model, ...).
    """

    num_envs: int = 1024
    rollout: int = 64
    total_frames: int = 20_000_000
    max_steps: int = 500
    gamma: float = 0.99
    lmbda: float = 0.95
    lr: float = 3e-4
    epochs: int = 4
    minibatch: int = 8192
    clip: float = 0.2
    entropy: float = 1e-3
    critic_coeff: float = 0.5
    max_grad_norm: float = 0.5
    hidden: tuple = (256, 256)
    activation: str = "tanh"
    goal_lidar: bool = True
    anneal_lr: bool = True
    eval_every: int = 10
    eval_episodes: int = 256
    eval_max_steps: int = 500
    early_stop_success: float | None = None
    checkpoint_every: int = 5
    seed: int = 0
    threads: int = 2
    logger: str = "csv"
    avoid_prob: float = 0.0
    inside_value: bool = False
    init_from: str | None = None
    defaults: dict = field(default_factory=dict)
    env_name: str = "zones"
    env: dict = field(default_factory=dict)


def load_config(path: str | None, **overrides) -> SkillTrainConfig:
    """A config from a JSON file (any subset of fields) plus keyword overrides."""
    from .cli import config_from_json

    return config_from_json(SkillTrainConfig, path, **overrides)


def _rng_state(env) -> dict:
    return {"torch": torch.get_rng_state(), "env": env.rng.get_state()}


def train_skills(cfg: SkillTrainConfig, out: str | Path, *, resume: bool = False, progress: bool = True) -> dict:
    """Trains the skills; returns the final metrics. Writes to ``out``:
    ``checkpoint.pt`` (resumable), ``skills/`` (the library with its manifest), ``logs/``."""
    from torchrl.collectors import Collector
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE
    from tqdm.auto import tqdm

    from ..envs.registry import make_goal_env
    from ..modules.skills import SkillLibrary
    from .evaluate_skills import evaluate_skills
    from .ppo import ppo_epochs

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    env_kwargs = dict(cfg.env)
    train_kwargs = dict(avoid="random", avoid_prob=cfg.avoid_prob) if cfg.avoid_prob > 0 else {}
    env = make_goal_env(cfg.env_name, cfg.num_envs, goal="random", max_steps=cfg.max_steps, seed=cfg.seed,
                        **env_kwargs, **train_kwargs)
    layout = {"obs_dim": env.obs_dim, "colors": list(env.colors), "goal": "one-hot appended, colour order"}
    select = None
    if cfg.env_name == "zones":
        layout.update(agent_dim=env.agent_dim, num_bins=env.num_bins)
        select = (env.agent_dim, env.num_colors, env.num_bins) if cfg.goal_lidar else None
    meta = {"env_name": cfg.env_name, "env": env_kwargs, "observation_layout": layout, "gamma": cfg.gamma}
    if cfg.defaults:
        meta["defaults"] = dict(cfg.defaults)
    if cfg.avoid_prob > 0:
        layout["avoid"] = "multi-hot appended, then the max of the avoid colours' lidars"
    inside = None
    if cfg.inside_value:
        if select is None:
            raise ValueError("inside_value needs the goal lidar (goal_lidar=True, env 'zones')")
        inside = math.exp(-env.lidar_gain * env.zone_radius)
    lib = SkillLibrary(env.colors, env.obs_dim, action_dim=env.action_spec.shape[-1], hidden=cfg.hidden,
                       activation=cfg.activation, goal_select=select, avoid_conditioned=cfg.avoid_prob > 0,
                       inside_threshold=inside, meta=meta)
    if cfg.init_from and not (resume and (out / "checkpoint.pt").exists()):
        from .loading import load_skills

        lib.init_from(load_skills(cfg.init_from))
    actor, critic = lib.make_actor(env.action_spec_unbatched), lib.make_critic()
    optim = torch.optim.Adam(lib.parameters(), lr=cfg.lr, eps=1e-5)
    frames_per_batch = cfg.num_envs * cfg.rollout
    n_batches = max(1, cfg.total_frames // frames_per_batch)
    state = {"batch": 0, "frames": 0, "wall_s": 0.0, "history": []}
    ckpt_path = out / "checkpoint.pt"
    if resume and ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        lib.load_state_dict(ck["model"])
        optim.load_state_dict(ck["optim"])
        state = ck["state"]
        torch.set_rng_state(ck["rng"]["torch"])
        env.rng.set_state(ck["rng"]["env"])
        log.info("resumed from %s at batch %d (%d frames)", ckpt_path, state["batch"], state["frames"])
    elif resume:
        log.info("no checkpoint in %s; starting fresh", out)
    remaining = n_batches - state["batch"]

    def evaluate_now() -> dict:
        lib.eval()
        ev = evaluate_skills(lib, episodes=cfg.eval_episodes, max_steps=cfg.eval_max_steps,
                             seed=10_000 + state["batch"], env_kwargs=env_kwargs, env_name=cfg.env_name,
                             avoid_prob=cfg.avoid_prob)
        lib.train()
        row = {f"eval_success_{name}": r["success_rate"] for name, r in ev["skills"].items()}
        row["eval_success_min"] = min(row.values())
        return row

    def save_checkpoint():
        tmp = ckpt_path.with_suffix(".tmp")
        torch.save({"model": lib.state_dict(), "optim": optim.state_dict(), "state": state,
                    "rng": _rng_state(env), "config": dataclasses.asdict(cfg)}, tmp)
        tmp.replace(ckpt_path)

    def save_library(metrics: dict, stopped: str):
        lib.save(out / "skills", manifest={
            "recipe": "torchrl_stl.recipes.train_skills", "command": "torchrl-stl train-skills",
            "training_config": dataclasses.asdict(cfg), "frames": state["frames"], "batches": state["batch"],
            "training_wall_s": state["wall_s"], "stopped": stopped, "metrics": metrics,
        })

    if remaining <= 0:
        # nothing left to train (e.g. resumed with a smaller budget): finalise what is there
        metrics = evaluate_now()
        state["stopped"] = state.get("stopped") or f"budget of {cfg.total_frames} frames reached"
        save_checkpoint()
        save_library(metrics, state["stopped"])
        log.info("training complete (%s)", state["stopped"])
        return {**metrics, "frames": state["frames"], "wall_s": state["wall_s"]}
    state.pop("stopped", None)  # a larger budget continues a finished run

    collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=remaining * frames_per_batch,
                          auto_register_policy_transforms=False)
    gae = GAE(gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=critic, average_gae=False)
    loss_fn = ClipPPOLoss(actor, critic, clip_epsilon=cfg.clip, entropy_coeff=cfg.entropy,
                          critic_coeff=cfg.critic_coeff, loss_critic_type="l2", normalize_advantage=True)
    logger = None
    if cfg.logger:
        from torchrl.record.loggers import get_logger

        logger = get_logger(cfg.logger, logger_name=str(out / "logs"), experiment_name="skills")

    bar = tqdm(total=n_batches, initial=state["batch"], desc="skills", unit="batch", disable=not progress,
               dynamic_ncols=True)
    last_eval = next((r for r in reversed(state["history"]) if "eval_success_min" in r), {})
    t_start = time.perf_counter() - state["wall_s"]
    for data in collector:
        b = state["batch"]
        if cfg.anneal_lr:
            for group in optim.param_groups:
                group["lr"] = cfg.lr * (1 - b / n_batches)
        with torch.no_grad():
            gae(data)
        stats = ppo_epochs(loss_fn, optim, lib.parameters(), data, epochs=cfg.epochs, minibatch=cfg.minibatch,
                           max_grad_norm=cfg.max_grad_norm)
        ended = int(data["next", "done"].sum())
        # fraction of the episodes that ended in this batch by reaching (biased high early on)
        train_sr = float((data["next", "terminated"] & (data["next", "reward"] > 0)).sum()) / max(ended, 1)
        state["batch"] = b + 1
        state["frames"] += data.numel()
        state["wall_s"] = time.perf_counter() - t_start
        row = {"batch": state["batch"], "frames": state["frames"], "wall_s": state["wall_s"], "train_success": train_sr,
               "episodes_ended": ended, "loss_objective": float(stats["loss_objective"]),
               "loss_critic": float(stats["loss_critic"]), "entropy": float(stats.get("entropy", torch.tensor(0.0)))}
        final = state["batch"] == n_batches
        if (cfg.eval_every and state["batch"] % cfg.eval_every == 0) or final:
            prev_min = last_eval.get("eval_success_min")
            row.update(evaluate_now())
            last_eval = row
            thr = cfg.early_stop_success
            if thr is not None and prev_min is not None and min(prev_min, row["eval_success_min"]) >= thr:
                state["stopped"] = f"early stop: worst skill success >= {thr} on two evaluations in a row"
                final = True
        state["history"].append(row)
        if logger is not None:
            for key, val in row.items():
                if isinstance(val, (int, float)):
                    logger.log_scalar(key, val, step=state["frames"])
        bar.set_postfix(train_sr=f"{train_sr:.2f}", eval_min=f"{last_eval.get('eval_success_min', float('nan')):.2f}",
                        fps=f"{state['frames'] / max(state['wall_s'], 1e-9):.0f}")
        bar.update(1)
        if final:
            state["stopped"] = state.get("stopped") or f"budget of {cfg.total_frames} frames reached"
        if state["batch"] % cfg.checkpoint_every == 0 or final:
            save_checkpoint()
            save_library({k: v for k, v in last_eval.items() if k.startswith("eval_")},
                         state.get("stopped") or "in progress")
        if final:
            break
    bar.close()
    collector.shutdown()
    return state["history"][-1]


def add_parser(sub) -> None:
    from .cli import add_env_argument

    p = sub.add_parser("train-skills", help="train goal-reaching skills (ZoneEnv: PPO; ManiSkill: TD3 + HER)")
    p.add_argument("--config", help="JSON file with SkillTrainConfig fields")
    p.add_argument("--out", default="runs/skills", help="run folder (checkpoint, logs, skills/)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--total-frames", type=int)
    p.add_argument("--num-envs", type=int)
    add_env_argument(p, "low-level env", dest="env_name", default=None)
    p.add_argument("--algo", choices=["ppo", "her"],
                   help="ppo (default for zones: SkillTrainConfig) or her (default for maniskill: TD3 + hindsight "
                        "relabeling, HERTrainConfig; --num-envs does not apply)")
    p.add_argument("--seed", type=int)
    p.add_argument("--logger", help="csv (default), tensorboard, or '' for none")
    p.add_argument("--early-stop-success", type=float,
                   help="stop when the worst skill's eval success reaches this twice in a row")

    def _run(args):
        from .cli import UserError

        algo = args.algo or ("her" if args.env_name == "maniskill" else "ppo")
        try:
            if algo == "her":
                from .train_skills_her import load_her_config, train_skills_her

                cfg = load_her_config(args.config, total_frames=args.total_frames, seed=args.seed, logger=args.logger,
                                      early_stop_success=args.early_stop_success, env_name=args.env_name)
                run = train_skills_her
            else:
                cfg = load_config(args.config, total_frames=args.total_frames, num_envs=args.num_envs, seed=args.seed,
                                  logger=args.logger, early_stop_success=args.early_stop_success,
                                  env_name=args.env_name)
                run = train_skills
        except (ValueError, OSError, json.JSONDecodeError) as e:
            raise UserError(str(e)) from None
        final = run(cfg, args.out, resume=args.resume)
        print(json.dumps({k: v for k, v in final.items() if k.startswith(("eval_", "train_", "frames", "wall"))},
                         indent=2))
        print(f"skills: {Path(args.out) / 'skills'}")
        return 0

    p.set_defaults(func=_run)
