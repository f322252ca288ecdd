"""Recipe: train the ZoneEnv goal-reaching skills with TorchRL's PPO pieces (``torchrl-stl train-skills``).

One goal-conditioned actor/critic (the SkillLibrary) on a batched ZoneEnv with a random goal colour per
episode; sparse reward 1 on entering a zone of the goal colour (terminal), time-out as truncation
(bootstrapped by GAE). Checkpoints every few batches; ``--resume`` continues after a kill. The pieces:
:mod:`torchrl_stl.objectives.ppo`, :mod:`torchrl_stl.collectors`.
"""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch

from ..collectors import collector_for_the_rest, make_goal_env
from ..configs import count, number, option
from ..modules.skills import make_library
from ..objectives.ppo import PPOSchedule, anneal_lr, check_ppo_settings, ppo_epochs, ppo_loss
from ..setup import load_skills
from .common import config_from_json, device_option, env_help, env_option, resolve_device
from .training import SkillTrainingRun, run_folder

__all__ = ["SkillTrainConfig", "train_skills", "load_config", "check_ppo_settings", "ppo_epochs", "make_library"]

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
    """A config from a JSON file plus keyword overrides (:func:`~torchrl_stl.recipes.common.config_from_json`)."""
    return config_from_json(SkillTrainConfig, path, **overrides)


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
    env = make_goal_env(cfg, cfg.device)  # the device resolved by train_skills
    lib = make_library(cfg, env)
    if cfg.init_from and ck is None:
        lib.init_from(load_skills(cfg.init_from))
    lib.to(cfg.device)  # drawn (and warm-started) on the CPU, then moved: the same start on every device
    actor, critic = lib.make_actor(env.action_spec_unbatched), lib.make_critic()
    optim = torch.optim.Adam(lib.parameters(), lr=cfg.lr, eps=1e-5)
    frames_per_batch = cfg.num_envs * cfg.rollout
    n_batches = max(1, cfg.total_frames // frames_per_batch)
    run = SkillTrainingRun(out, cfg, lib, parts={"library": lib, "optim": optim}, generators={"env": env.rng},
                           state={"batch": 0, "frames": 0, "wall_s": 0.0, "history": []},
                           recipe=RECIPE, command="torchrl-stl train-skills",
                           eval_kwargs={"max_steps": cfg.eval_max_steps, "avoid_prob": cfg.avoid_prob})
    with contextlib.ExitStack() as stack:
        collector = collector_for_the_rest(cfg, env, actor, stack, done=ck["state"]["batch"] if ck is not None else 0,
                                           batches=n_batches, parts=run.parts)
        return _ppo_loop(cfg, run, ck, lib, collector, actor, critic, optim, n_batches, progress)


def _ppo_loop(cfg: SkillTrainConfig, run: SkillTrainingRun, ck, lib, collector, actor, critic, optim, n_batches: int,
              progress: bool) -> dict:
    """Resumes ``run`` from ``ck`` and trains to ``n_batches`` (or finalises a finished run)."""
    run.resume(ck)
    state = run.state
    if collector is None:  # nothing left to train (e.g. resumed with a smaller budget): finalise
        return PPOSchedule.finalise(run)
    state.pop("stopped", None)  # a larger budget continues a finished run
    remote = cfg.collector == "ray"
    if remote:
        collector.update_policy_weights_(actor)  # the workers hold a copy from before the resume
    gae, loss_fn = ppo_loss(cfg, actor, critic)
    schedule = PPOSchedule(cfg, run, n_batches, progress=progress)
    for data in collector:
        anneal_lr(optim, cfg, state["batch"], n_batches)
        with torch.no_grad():
            gae(data)
        stats = ppo_epochs(data.reshape(-1), loss_fn, optim, lib.parameters(), cfg)
        if remote:
            collector.update_policy_weights_(actor)  # the next batch is collected with the new weights
        if schedule.batch_done(data, stats):
            break
    schedule.close()
    if not remote:
        collector.shutdown()
    return state["history"][-1]


