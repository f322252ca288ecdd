"""Recipe: train the ZoneEnv goal-reaching skills with TorchRL's PPO pieces.

One goal-conditioned actor/critic (the SkillLibrary) on a batched ZoneEnv with a random goal
colour per episode; sparse reward 1 on entering a zone of the goal colour (terminal), time-out
as truncation (bootstrapped by GAE). Checkpoints every few batches and resumes after a kill.

    torchrl-stl train-skills --out runs/skills            # full run
    torchrl-stl train-skills --out runs/skills --resume   # continue after an interruption
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch
from torchrl.collectors import Collector
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from ..configs import count, number, option
from ..envs.contract import get_env
from ..errors import OptionError
from ..modules.skills import SkillLibrary
from ..progress import progress_bar
from ..seeding import derive_seed
from .common import config_from_json, device_option, env_help, env_option, resolve_device
from .loading import load_skills
from .training import SkillTrainingRun, run_folder

__all__ = ["SkillTrainConfig", "train_skills", "load_config", "check_ppo_settings"]

RECIPE = "torchrl_stl.recipes.skill_training"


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
        minibatch: PPO minibatch size (at most a batch, ``num_envs * rollout``).
        clip: PPO clip epsilon.
        entropy: entropy bonus coefficient.
        critic_coeff: critic loss weight.
        max_grad_norm: gradient clipping.
        hidden: hidden widths of actor and critic.
        activation: activation of actor and critic.
        goal_lidar: also feed the goal colour's lidar to the networks (SkillLibrary ``goal_select``).
        anneal_lr: anneal the learning rate linearly.
        eval_every: batches between deterministic evaluations (0: only at the end).
        eval_episodes: episodes per skill per evaluation.
        eval_max_steps: low-level steps an evaluation episode may take.
        early_stop_success: stop once the worst skill's evaluation success reaches this on two
            evaluations in a row (``None``: train for ``total_frames``).
        checkpoint_every: batches between checkpoints (``>= 1``; and always at the end).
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
        collector: ``"single"`` (TorchRL's ``Collector`` over one batched env in this process) or
            ``"ray"`` (TorchRL's ``RayCollector``: ``workers`` processes, each with a batched env of
            ``num_envs / workers``, the policy's weights pushed to them after every update; the
            ``distributed`` extra). A resumed ``"ray"`` run starts its episodes afresh.
        workers: collection workers of ``collector="ray"``.
        ray_address: a Ray cluster to join (``None``: a local instance of ``workers`` CPUs).
        env_name: the low-level env: ``"zones"`` (ZoneEnv) or ``"maniskill"`` (PushCubeToZones-v1).
        env: extra keyword arguments of that env (ZoneEnv: num_bins, colors, yaw_model, ...).
        shaping: envs trained through a :class:`~torchrl_stl.envs.RegionGoalEnv` (no goal mode of
            their own): potential-based shaping of the reward by the goal region's signal
            (``RegionGoalEnv(shaping=...)``, with ``gamma``); 0: sparse reward only.
        device: where the env, the networks and the PPO updates run (``"cpu"``, ``"cuda"``,
            ``"cuda:N"``, ``"auto"``; the single collector only). The initial weights are drawn on the
            CPU; a run may resume on another device (its last bits then differ).
    """

    num_envs: int = option(1024, parse=count(1, 100_000))
    rollout: int = 64
    total_frames: int = option(20_000_000, parse=count(1))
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
    early_stop_success: float | None = option(None, parse=number(0.0, 1.0), help=(
        "stop when the worst skill's eval success reaches this twice in a row"))
    checkpoint_every: int = 5
    seed: int = option(0)
    threads: int = 2
    logger: str = option("csv", help="csv (default), tensorboard, or '' for none")
    avoid_prob: float = 0.0
    inside_value: bool = False
    init_from: str | None = None
    defaults: dict = field(default_factory=dict)
    collector: str = option("single", choices=("single", "ray"), help=(
        "ppo: single (default: one process) or ray (TorchRL's RayCollector; the distributed extra)"))
    workers: int = option(2, parse=count(1, 10_000), help=(
        "ppo with --collector ray: collection workers (default 2); her: simulator workers that play the episodes "
        "while this process learns (default: none, one process)"))
    ray_address: str | None = option(None, metavar="ADDR", help=(
        "with --collector ray or her --workers: join this Ray cluster (default: a local instance)"))
    env_name: str = option("zones", flag="--env", parse=env_option, metavar="ENV", help=env_help(
        "low-level env: {names} or package.module:attribute (an EnvContract; trained on its RegionGoalEnv where it "
        "has no goal mode of its own) (default zones)"))
    env: dict = field(default_factory=dict)
    shaping: float = 0.0
    device: str = option("cpu", parse=device_option, metavar="DEVICE", help=(
        "ppo: where the env, the networks and the updates run: cpu | cuda | cuda:N | auto (default: the config's, "
        "else cpu)"))


    def __post_init__(self):
        if self.collector not in ("single", "ray"):
            raise ValueError(f"collector must be 'single' or 'ray', got {self.collector!r}")
        if self.collector == "ray":
            if not (isinstance(self.workers, int) and self.workers >= 1):
                raise ValueError(f"workers must be an integer >= 1, got {self.workers!r}")
            if self.num_envs % self.workers:
                raise ValueError(f"num_envs = {self.num_envs} must be a multiple of workers = {self.workers} "
                                 f"(each worker runs num_envs / workers envs)")
            if str(self.device) != "cpu":
                raise ValueError(f"device {self.device!r}: the ray collector's workers run on the CPU; use "
                                 f"collector 'single' on a GPU")


def load_config(path: str | None, **overrides) -> SkillTrainConfig:
    """A config from a JSON file (any subset of fields) plus keyword overrides
    (:func:`~torchrl_stl.recipes.common.config_from_json`)."""
    return config_from_json(SkillTrainConfig, path, **overrides)


def _count(name: str, value, low: int, what: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise OptionError(f"{name} must be an integer >= {low}{what}, got {value!r}")


def check_ppo_settings(cfg, *, checkpoint_unit: str = "batches") -> None:
    """Refuses, in one line and before any work, PPO settings no run can train with: a minibatch
    larger than a batch (``num_envs * rollout``: no update would run), no epoch, or
    ``checkpoint_every`` / ``eval_every`` out of range (``checkpoint_every = 0`` divided by zero
    after the first batch). :func:`train_skills` and
    :func:`~torchrl_stl.recipes.train_ltl2action.train_ltl2action` call it.

    Args:
        cfg: a config with ``num_envs``, ``rollout``, ``minibatch``, ``epochs``, ``checkpoint_every``
            and ``eval_every`` (:class:`SkillTrainConfig`, ``LTL2ActionConfig``).
        checkpoint_unit: what ``checkpoint_every`` counts, for the message.

    Raises:
        OptionError: the first setting out of range.
    """
    for name in ("num_envs", "rollout", "epochs", "minibatch"):
        _count(name, getattr(cfg, name), 1)
    _count("checkpoint_every", cfg.checkpoint_every, 1, f" ({checkpoint_unit} between checkpoints)")
    _count("eval_every", cfg.eval_every, 0, " (0: evaluate only at the end)")
    frames = cfg.num_envs * cfg.rollout
    if cfg.minibatch > frames:
        raise OptionError(f"minibatch = {cfg.minibatch} is larger than a batch (num_envs * rollout = {cfg.num_envs} * "
                          f"{cfg.rollout} = {frames} frames), so no PPO update would run; use minibatch <= {frames} "
                          f"or more num_envs / rollout")


def _goal_env_options(cfg: SkillTrainConfig) -> dict:
    """What the goal env is built with beyond the env's own options: the avoid sets, and the
    shaping of a RegionGoalEnv (only where it is asked for: the built-in goal modes have none)."""
    out = dict(avoid="random", avoid_prob=cfg.avoid_prob) if cfg.avoid_prob > 0 else {}
    if cfg.shaping:
        out.update(shaping=cfg.shaping, gamma=cfg.gamma)
    return out


def make_library(cfg: SkillTrainConfig, env) -> SkillLibrary:
    """The goal-conditioned actor / critic library for ``env`` (ZoneEnv's goal mode, or any env's
    :class:`~torchrl_stl.envs.RegionGoalEnv`: the skills read its ``"observation"`` and a goal
    one-hot over its regions), described for the recipes that load it."""
    names = tuple(env.names)
    obs_dim = int(env.observation_spec["observation"].shape[-1])
    layout = {"obs_dim": obs_dim, "colors": list(names), "goal": "one-hot appended, goal order"}
    select = None
    blocks = getattr(env, "observation_blocks", None)  # optional goal-env piece: one block per region
    if blocks is not None:
        layout.update(agent_dim=blocks[0], num_bins=blocks[2])
        select = tuple(blocks) if cfg.goal_lidar else None
    meta = {"env_name": cfg.env_name, "env": dict(cfg.env), "observation_layout": layout, "gamma": cfg.gamma}
    if cfg.defaults:
        meta["defaults"] = dict(cfg.defaults)
    if cfg.avoid_prob > 0:
        layout["avoid"] = "multi-hot appended" + (", then the max of the avoid colours' lidars" if select else "")
    inside = None
    if cfg.inside_value:
        if select is None or getattr(env, "inside_value", None) is None:
            raise ValueError("inside_value needs the goal's observation block (goal_lidar=True) and a goal env with "
                             "observation_blocks and inside_value (env 'zones')")
        inside = float(env.inside_value)
    return SkillLibrary(names, obs_dim, action_dim=env.action_spec.shape[-1], hidden=cfg.hidden,
                        activation=cfg.activation, goal_select=select, avoid_conditioned=cfg.avoid_prob > 0,
                        inside_threshold=inside, meta=meta)


def train_skills(cfg: SkillTrainConfig, out: str | Path, *, resume: bool = False, progress: bool = True,
                 note: Callable[[str], None] | None = None) -> dict:
    """Trains the skills with PPO; returns the last history row. Writes to ``out``: ``checkpoint.pt``
    (resumable), ``skills/`` (the library with its manifest), ``logs/`` (:class:`SkillTrainingRun`).
    ``out`` is locked while this runs (:func:`~.training.run_folder`; ``note`` gets its one-line notes).

    Raises:
        OptionError: settings no run can train with (:func:`check_ppo_settings`), before any work.
        RunLockError: another live run is writing ``out``.
        SkillCheckpointError: ``resume`` with a corrupt checkpoint or one of other settings.
    """
    check_ppo_settings(cfg)
    cfg = dataclasses.replace(cfg, device=str(resolve_device(cfg.device)))
    with run_folder(out, cfg, recipe=RECIPE, command="train-skills", resume=resume, note=note) as ck:
        return _train_skills(cfg, out, ck, progress=progress)


def _train_skills(cfg: SkillTrainConfig, out: str | Path, ck: dict | None, *, progress: bool) -> dict:
    torch.manual_seed(cfg.seed)
    device = cfg.device  # resolved by train_skills
    avoid = _goal_env_options(cfg)
    env = get_env(cfg.env_name).make_goal(cfg.num_envs, goal="random", max_steps=cfg.max_steps, seed=cfg.seed,
                        device=device, **cfg.env, **avoid)
    lib = make_library(cfg, env)
    if cfg.init_from and ck is None:
        lib.init_from(load_skills(cfg.init_from))
    lib.to(device)  # drawn (and warm-started) on the CPU, then moved: the same start on every device
    actor, critic = lib.make_actor(env.action_spec_unbatched), lib.make_critic()
    optim = torch.optim.Adam(lib.parameters(), lr=cfg.lr, eps=1e-5)
    frames_per_batch = cfg.num_envs * cfg.rollout
    n_batches = max(1, cfg.total_frames // frames_per_batch)
    run = SkillTrainingRun(out, cfg, lib, parts={"library": lib, "optim": optim}, generators={"env": env.rng},
                           state={"batch": 0, "frames": 0, "wall_s": 0.0, "history": []},
                           recipe=RECIPE, command="torchrl-stl train-skills",
                           eval_kwargs={"max_steps": cfg.eval_max_steps, "avoid_prob": cfg.avoid_prob})
    done_batches = ck["state"]["batch"] if ck is not None else 0
    collector = None
    with contextlib.ExitStack() as stack:
        if n_batches > done_batches:
            # built before the RNGs are restored: its first reset draws from them, as in the uninterrupted run
            collector = _make_collector(cfg, env, actor, frames_per_batch, (n_batches - done_batches) * frames_per_batch,
                                        stack)
            if cfg.collector == "single":
                run.parts["carrier"] = _Carrier(collector)
        return _ppo_loop(cfg, run, ck, lib, env, collector, actor, critic, optim, n_batches, progress)


def _make_collector(cfg: SkillTrainConfig, env, actor, frames_per_batch: int, total: int, stack):
    """TorchRL's ``Collector`` over ``env``, or a ``RayCollector`` over ``cfg.workers`` envs of
    ``num_envs / workers`` each (its Ray session entered on ``stack``; worker ``w``'s env seeded
    ``derive_seed(cfg.seed, "ray-worker", w)``)."""
    if cfg.collector == "single":
        return Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=total,
                         auto_register_policy_transforms=False)
    from torchrl.collectors.distributed import RayCollector

    from ..distributed import ray_session

    stack.enter_context(ray_session(cfg.workers, cfg.ray_address))
    per = cfg.num_envs // cfg.workers
    avoid = _goal_env_options(cfg)
    makers = [functools.partial(get_env(cfg.env_name).make_goal, per, goal="random", max_steps=cfg.max_steps,
                                seed=derive_seed(cfg.seed, "ray-worker", w), **cfg.env, **avoid)
              for w in range(cfg.workers)]
    collector = RayCollector(makers, actor, frames_per_batch=frames_per_batch, total_frames=total, sync=True,
                             remote_configs={"num_cpus": 1}, collector_kwargs={"auto_register_policy_transforms": False})
    stack.callback(collector.shutdown)
    return collector


def _ppo_loop(cfg: SkillTrainConfig, run: SkillTrainingRun, ck, lib, env, collector, actor, critic, optim,
              n_batches: int, progress: bool) -> dict:
    """Resumes ``run`` from ``ck`` and trains to ``n_batches`` (or finalises a finished run)."""
    run.resume(ck)
    state = run.state
    if collector is None:  # nothing left to train (e.g. resumed with a smaller budget): finalise
        metrics = run.evaluate(10_000 + state["batch"])
        state["stopped"] = state.get("stopped") or run.budget_reached()
        run.save(state["stopped"], metrics=metrics, frames=state["frames"], batches=state["batch"])
        return {**metrics, "frames": state["frames"], "wall_s": state["wall_s"]}
    state.pop("stopped", None)  # a larger budget continues a finished run
    remote = cfg.collector == "ray"
    if remote:
        collector.update_policy_weights_(actor)  # the workers hold a copy from before the resume
    gae = GAE(gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=critic, average_gae=False)
    loss_fn = ClipPPOLoss(actor, critic, clip_epsilon=cfg.clip, entropy_coeff=cfg.entropy,
                          critic_coeff=cfg.critic_coeff, loss_critic_type="l2", normalize_advantage=True)
    bar = progress_bar(total=n_batches, initial=state["batch"], desc="skills", unit="batch", disable=not progress,
               dynamic_ncols=True)
    run.start_clock()
    for data in collector:
        if cfg.anneal_lr:
            for group in optim.param_groups:
                group["lr"] = cfg.lr * (1 - state["batch"] / n_batches)
        with torch.no_grad():
            gae(data)
        stats = ppo_epochs(data.reshape(-1), loss_fn, optim, lib.parameters(), cfg)
        if remote:
            collector.update_policy_weights_(actor)  # the next batch is collected with the new weights
        state["batch"] += 1
        state["frames"] += data.numel()
        row = {"batch": state["batch"], "frames": state["frames"], "wall_s": run.tick(), **_batch_row(data, stats)}
        final = state["batch"] == n_batches
        if (cfg.eval_every and state["batch"] % cfg.eval_every == 0) or final:
            previous = run.last_eval()
            row.update(run.evaluate(10_000 + state["batch"]))
            stop = run.early_stop(previous, row)
            if stop:
                state["stopped"], final = stop, True
        state["history"].append(row)
        run.log(row, state["frames"])
        bar.set_postfix(train_sr=f"{row['train_success']:.2f}",
                        eval_min=f"{run.last_eval().get('eval_success_min', float('nan')):.2f}",
                        fps=f"{state['frames'] / max(state['wall_s'], 1e-9):.0f}")
        bar.update(1)
        if final:
            state["stopped"] = state.get("stopped") or run.budget_reached()
        if state["batch"] % cfg.checkpoint_every == 0 or final:
            run.save(state.get("stopped") or "in progress", frames=state["frames"], batches=state["batch"])
        if final:
            break
    bar.close()
    if not remote:
        collector.shutdown()
    return state["history"][-1]


class _Carrier:
    """The collector's running env state (ZoneEnv keeps all of it in the tensordict) as a checkpoint
    part, so that a resumed run continues every episode where it was, bit for bit. A checkpoint
    without it (an older run) resumes from the collector's fresh reset."""

    optional = True

    def __init__(self, collector):
        self.collector = collector

    def state_dict(self) -> dict:
        return {"carrier": self.collector._carrier.clone()}

    def load_state_dict(self, sd: dict) -> None:
        saved = sd.get("carrier")
        if saved is not None:
            carrier = self.collector._carrier
            if saved.batch_size != carrier.batch_size:
                raise ValueError(f"the checkpoint's env batch {tuple(saved.batch_size)} is not this run's "
                                 f"{tuple(carrier.batch_size)}")
            carrier.update(saved)


def ppo_epochs(flat, loss_fn, optim, params, cfg: SkillTrainConfig):
    """``cfg.epochs`` passes of clipped PPO over a flat batch in shuffled minibatches; the mean losses."""
    params = list(params)
    stats = []
    for _ in range(cfg.epochs):
        perm = torch.randperm(flat.shape[0])
        for i in range(0, flat.shape[0] - cfg.minibatch + 1, cfg.minibatch):
            losses = loss_fn(flat[perm[i : i + cfg.minibatch]])
            total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
            optim.zero_grad(set_to_none=True)
            total.backward()
            torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
            optim.step()
            stats.append(losses.detach())
    return torch.stack(stats).mean()


def _batch_row(data, stats) -> dict:
    """A batch's training numbers: the fraction of its ended episodes that reached (biased high
    early on), how many ended, and the mean losses."""
    ended = int(data["next", "done"].sum())
    reached = float((data["next", "terminated"] & (data["next", "reward"] > 0)).sum())
    return {"train_success": reached / max(ended, 1), "episodes_ended": ended,
            "loss_objective": float(stats["loss_objective"]), "loss_critic": float(stats["loss_critic"]),
            "entropy": float(stats.get("entropy", torch.tensor(0.0)))}
