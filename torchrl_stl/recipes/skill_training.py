"""Recipe: train the ZoneEnv goal-reaching skills with TorchRL's PPO pieces (``torchrl-stl train-skills``).

One goal-conditioned actor/critic (the SkillLibrary) on a batched ZoneEnv with a random goal colour per
episode; sparse reward 1 on entering a zone of the goal colour (terminal), time-out as truncation
(bootstrapped by GAE). Checkpoints every few batches; ``--resume`` continues after a kill. The pieces:
:mod:`torchrl_stl.objectives.ppo`, :mod:`torchrl_stl.collectors`.
"""

from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path
from typing import Callable

import torch

from ..collectors import collector_for_the_rest, make_goal_env
from ..modules.skills import make_library
from ..objectives.ppo import PPOSchedule, anneal_lr, check_ppo_settings, ppo_epochs, ppo_loss
from ..setup import load_skills
from .common import config_from_json, resolve_device
from .configs import SkillTrainConfig
from .training import SkillTrainingRun, run_folder

__all__ = ["SkillTrainConfig", "train_skills", "load_config", "check_ppo_settings", "ppo_epochs", "make_library"]

RECIPE = "torchrl_stl.recipes.skill_training"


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


