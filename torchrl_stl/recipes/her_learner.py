"""The HER learner of ``train-skills --env maniskill``: its config, the run folder's checkpointed
pieces and the loop in one process (:func:`train_in_process`), on the library's pieces
(:mod:`torchrl_stl.envs.maniskill.her`: the goal-position skills, the relabeling, one episode's play
and the updates, the schedule). The recipe (:mod:`~torchrl_stl.recipes.train_skills_her`) runs it or
its simulator workers (:mod:`~torchrl_stl.recipes.her_workers`), which both import this module.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ..envs.maniskill.her import HERLearner, HERSchedule, fresh_scene, her_setup, next_start, scene_seed
from ..errors import OptionError
from ..setup import load_skills
from .common import config_from_json
from .configs import HERTrainConfig
from .training import SkillTrainingRun

__all__ = ["HERTrainConfig", "load_her_config", "train_in_process", "RECIPE"]

RECIPE = "torchrl_stl.recipes.train_skills_her"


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


