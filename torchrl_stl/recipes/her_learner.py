"""The HER learner of ``train-skills --env maniskill``: its config, the run folder's checkpointed
pieces and the loop in one process (:func:`train_in_process`), on the library's pieces
(:mod:`torchrl_stl.envs.maniskill.her`: the goal-position skills, the relabeling, one episode's play
and the updates, the schedule). The recipe (:mod:`~torchrl_stl.recipes.train_skills_her`) runs it or
its simulator workers (:mod:`~torchrl_stl.recipes.her_workers`), which both import this module.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch

from ..configs import count, number, option
from ..envs.maniskill.her import HERLearner, HERSchedule, fresh_scene, her_setup, next_start, scene_seed
from ..errors import OptionError
from ..setup import load_skills
from .common import config_from_json, env_option
from .training import SkillTrainingRun

__all__ = ["HERTrainConfig", "load_her_config", "train_in_process", "RECIPE"]

RECIPE = "torchrl_stl.recipes.train_skills_her"


@dataclass
class HERTrainConfig:
    """TD3 + HER training configuration.

    Attributes:
        total_frames: environment steps to train for.
        max_steps: training episode length (time limit, truncation).
        gamma: discount; V ~ gamma ** (steps to push the cube into the disc).
        lr: Adam learning rate of actor, critics and V.
        batch: transitions per update.
        updates_per_step: gradient updates per environment step.
        warmup: uniformly random steps before learning starts.
        her_ratio: fraction of sampled transitions whose goal is relabeled to a later achieved cube position.
        noise: std of the Gaussian exploration noise.
        random_eps: probability of a uniformly random action.
        action_l2: penalty on the squared (pre-noise) actions, keeps the pusher smooth. Values here
            live in [0, 1] (HER's own 1.0 was for returns in [-50, 0]): keep it small or the
            cheapest policy, not moving, wins.
        polyak: the target networks' soft-update weight (TD3's ``tau``): after every actor update,
            ``target += polyak * (online - target)`` for the actor and both critics.
        policy_delay: critic updates per actor update (TD3).
        chain_prob: probability that an episode continues from where the previous one ended, with a
            new goal (a disc the cube is not in), as skills run in a SkillEnv: one after another.
        max_chain: episodes in a row without a reset at most.
        inside_fraction: extra share of each V batch with the cube already inside the goal disc,
            target 1 (the VFS meaning of "at the goal"; such states are terminal, so the critics
            never see them and V would be extrapolated there).
        hidden: hidden widths of all networks.
        activation: activation of all networks.
        capacity: transitions the episode store keeps (oldest episodes dropped).
        eval_every: frames between deterministic evaluations (``>= 0``; 0: only at the end).
        eval_episodes: episodes per skill per evaluation.
        early_stop_success: stop once the worst skill's evaluation success reaches this twice in a row.
        checkpoint_every: frames between checkpoints (``>= 1``; and always at the end).
        seed: seed of env, networks and sampling.
        threads: torch intra-op threads.
        logger: TorchRL logger backend (``"csv"``, ``"tensorboard"`` or ``""``).
        avoid_prob: ``> 0``: reach-avoid options (see the module docstring): each non-goal colour
            is avoided with this probability per episode; entering one fails the episode.
        workspace: the cube leaving ManiSkillZonesEnv's reachable box (``WORKSPACE``) fails the
            episode (value 0): the skill learns to keep the cube where it can push it back.
        avoid_aggregate: how the networks see the avoided discs (SkillLibrary's; ``"nearest"``).
        init_from: a skills folder (or run folder) to warm-start actor and V from (fresh runs only).
        critic_warmup: updates at the start that train the twin critics only (actor and V kept).
        anchor: weight of the actor's squared distance to the warm-started actor's action
            (:class:`~torchrl_stl.objectives.td3.GoalTD3`; 0: none).
        policy_lr: learning rate of actor and V (``None``: ``lr``; a warm start wants a lower one).
        env_name: the low-level env (``"maniskill"``).
        env: extra keyword arguments of that env.
        workers: ``0``: one process acts and learns, step by step. ``N >= 1``: N simulator
            processes (Ray actors; the ``distributed`` extra) play the episodes with the learner's
            latest weights while this process learns from them (:mod:`~torchrl_stl.recipes.her_workers`).
        worker_steps: environment steps a worker plays per call (whole episodes; the weights it acts
            with are at most two calls old).
        ray_address: a Ray cluster to join (``None``: a local instance of ``workers`` CPUs).
        obs_noise: ``> 0``: the actor sees the scene as a perception estimate would, its cube and
            disc positions off by Gaussian errors of this std (metres; :func:`~torchrl_stl.envs.
            maniskill.scene_noise`), while the critics and V read the true state (an asymmetric
            actor-critic): a skill that pushes well from a camera's estimate (the pixel skills act
            through the teacher on theirs). In the updates each sample draws its own error; while
            acting an episode keeps one and redraws it with probability ``obs_noise_switch`` per step
            (a camera's errors last).
        obs_noise_switch: see ``obs_noise``.
    """

    total_frames: int = option(400_000, parse=count(1))
    max_steps: int = 50
    gamma: float = 0.95
    lr: float = 1e-3
    batch: int = 128
    updates_per_step: float = 0.5
    warmup: int = 2_000
    her_ratio: float = 0.8
    noise: float = 0.2
    random_eps: float = 0.2
    action_l2: float = 0.02
    polyak: float = 0.05
    policy_delay: int = 2
    inside_fraction: float = 0.25
    chain_prob: float = 0.5
    max_chain: int = 3
    hidden: tuple = (256, 256)
    activation: str = "relu"
    capacity: int = 1_000_000
    eval_every: int = 20_000
    eval_episodes: int = 25
    early_stop_success: float | None = option(None, parse=number(0.0, 1.0))
    checkpoint_every: int = 10_000
    seed: int = option(0)
    threads: int = 1
    logger: str = option("csv")
    avoid_prob: float = 0.0
    workspace: bool = False
    avoid_aggregate: str = "nearest"
    init_from: str | None = None
    critic_warmup: int = 0
    anchor: float = 0.0
    policy_lr: float | None = None
    env_name: str = option("maniskill", flag="--env", parse=env_option, metavar="ENV")
    env: dict = field(default_factory=dict)
    workers: int = option(0, parse=count(0, 10_000))
    worker_steps: int = 200
    ray_address: str | None = option(None, metavar="ADDR")
    obs_noise: float = 0.0
    obs_noise_switch: float = 0.05

    def __post_init__(self):
        if not (isinstance(self.workers, int) and 0 <= self.workers):
            raise ValueError(f"workers must be an integer >= 0, got {self.workers!r}")
        if not (isinstance(self.worker_steps, int) and self.worker_steps >= 1):
            raise ValueError(f"worker_steps must be an integer >= 1, got {self.worker_steps!r}")
        if self.ray_address and not self.workers:
            raise ValueError("ray_address needs workers >= 1")
        if not (self.obs_noise >= 0 and 0 <= self.obs_noise_switch <= 1):
            raise ValueError(f"obs_noise must be >= 0 and obs_noise_switch in [0, 1], got {self.obs_noise!r}, "
                             f"{self.obs_noise_switch!r}")
        if self.obs_noise and not (self.avoid_prob > 0 or self.workspace):
            raise ValueError("obs_noise needs the reach-avoid layout (avoid_prob > 0 or workspace), where every "
                             "disc keeps its block")


def load_her_config(path: str | None, **overrides) -> HERTrainConfig:
    """A config from a JSON file (any subset of fields) plus keyword overrides
    (:func:`~torchrl_stl.recipes.common.config_from_json`)."""
    return config_from_json(HERTrainConfig, path, **overrides)


def _check_schedule(cfg: HERTrainConfig) -> None:
    """One-line errors for a checkpoint or evaluation interval the schedule cannot count with
    (``checkpoint_every = 0`` divided by zero)."""
    for name, low, what in (("checkpoint_every", 1, " (frames between checkpoints)"),
                            ("eval_every", 0, " (0: evaluate only at the end)")):
        value = getattr(cfg, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise OptionError(f"{name} must be an integer >= {low}{what}, got {value!r}")


def _setup(cfg: HERTrainConfig):
    """The env, the skills, their TD3 learner and the episode store of a run (:func:`~torchrl_stl.envs.
    maniskill.her.her_setup`; ``init_from`` loaded with :func:`~torchrl_stl.setup.load_skills`)."""
    return her_setup(cfg, load=load_skills)


def train_in_process(cfg: HERTrainConfig, out: str | Path, ck: dict | None, *, progress: bool) -> dict:
    """The HER loop in this process (no simulator workers): episodes, updates, checkpoints, from
    the checkpoint ``ck`` of the run folder ``out`` (``None``: a fresh run)."""
    torch.manual_seed(cfg.seed)
    env, lib, td3, store = _setup(cfg)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    run = _training_run(cfg, out, lib, td3, store, gen)
    if run.resume(ck):  # the scene the uninterrupted run started at this checkpoint (fresh_scene)
        env.set_seed(scene_seed(cfg, run.state))
    state = run.state
    learner = HERLearner(cfg, env, td3, store, gen, state)
    schedule = HERSchedule(cfg, run, learner, progress=progress)
    last, chain = None, 0
    while state["frames"] < cfg.total_frames and schedule.stopped is None:
        td, chain = next_start(cfg, env, last, chain, gen)
        last, steps, success = learner.episode(td, lib)
        schedule.episode_done(steps, success)
        if schedule.checkpoint_due():
            run.save("in progress", frames=state["frames"], updates=state["updates"])
            # a resumed run starts from a fresh scene: so does this one, so both go on alike
            env = learner.env = fresh_scene(cfg, env, scene_seed(cfg, state))
            last, chain = None, 0
    result = schedule.finish()
    env.close()
    return result


def _training_run(cfg: HERTrainConfig, out, lib, td3, store, gen) -> SkillTrainingRun:
    """The run folder's checkpointed pieces (the same for one process and for workers, so either
    resumes the other's checkpoint). The env's own RNG is not among them: after a checkpoint
    every run, resumed or not, goes on in a fresh scene seeded from the episode count
    (:func:`~torchrl_stl.envs.maniskill.her.scene_seed`)."""
    return SkillTrainingRun(out, cfg, lib, parts={"library": lib, "td3": td3, "store": store},
                            generators={"gen": gen},
                            state={"frames": 0, "episodes": 0, "updates": 0, "wall_s": 0.0, "history": [], "recent": []},
                            recipe=RECIPE, command="torchrl-stl train-skills --env maniskill",
                            eval_kwargs={"max_steps": cfg.max_steps, "avoid_prob": cfg.avoid_prob})


