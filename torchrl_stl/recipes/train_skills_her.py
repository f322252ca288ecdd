"""Recipe: goal-position skills with TD3 and hindsight relabeling (ManiSkill pushing).

Where one environment step is expensive (ManiSkill on the CPU: one simulated env per process, a
few hundred steps per second) on-policy PPO is out of reach; an off-policy learner reuses every
transition many times, and hindsight experience replay (HER, "future" strategy) turns every
failed push into a successful one for the goal the cube actually reached. This needs a skill
conditioned on the goal's *position*: the SkillLibrary reads the shared features and the goal's
observation block only (``obs_features`` + ``goal_select``, ``goal_onehot=False``), so a relabeled
goal is a rewritten block.

The sparse reward is the VFS's: 1 (terminal) when the cube centre enters the goal disc. Twin
critics ``Q(s, a, g)`` are trained by TD3 (:class:`~torchrl_stl.objectives.td3.GoalTD3`); the library's critic
``V(s, g)`` (the VFS) is regressed on ``min Q(s, pi(s, g), g)``, the value of the deterministic
skill, so ``V ~ gamma ** (steps to push the cube in)``. Checkpoints (networks, optimisers, target
networks, the episode store and RNG states) every ``checkpoint_every`` frames; ``--resume``
continues after a kill.

    torchrl-stl train-skills --env maniskill --out runs/push            # background run
    torchrl-stl train-skills --env maniskill --out runs/push --resume   # after an interruption

Reach-avoid options (``avoid_prob > 0``, configs/maniskill_push_avoid.json): each episode also
draws an avoid set (every non-goal colour with probability ``avoid_prob``, ManiSkillZonesEnv
``avoid="random"``), and with ``workspace`` the cube leaving the reachable box is a failure too. A
transition that ends in an avoided disc or loses the cube is terminal with value 0 for every goal
it does not reach; relabeled goals come from the episode's positions before termination, and every
colour's disc block stays in the observation (the goal's own block carries the relabeled goal), so
the networks read the avoid multi-hot and the nearest avoided disc (``avoid_aggregate="nearest"``).
``init_from`` warm-starts actor and V from reach skills (new input columns at zero); the fresh twin
critics first learn alone for ``critic_warmup`` updates, under the warm-started actor.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from ..envs.maniskill.her import relabel, relabel_in_place
from .her_learner import RECIPE, HERTrainConfig, _check_schedule, load_her_config, train_in_process
from .her_workers import train_with_workers
from .training import run_folder

__all__ = ["HERTrainConfig", "train_skills_her", "load_her_config", "relabel", "relabel_in_place"]


def train_skills_her(cfg: HERTrainConfig, out: str | Path, *, resume: bool = False, progress: bool = True,
                     note: Callable[[str], None] | None = None) -> dict:
    """Trains the push skill; returns the final metrics. Writes ``checkpoint.pt`` (resumable),
    ``skills/`` (the library with its manifest) and ``logs/`` to ``out`` (:class:`SkillTrainingRun`).
    ``out`` is locked while this runs (:func:`~.training.run_folder`; ``note`` gets its one-line notes).

    Raises:
        OptionError: ``checkpoint_every < 1`` or ``eval_every < 0``, before any work.
        RunLockError: another live run is writing ``out``.
        SkillCheckpointError: ``resume`` with a corrupt checkpoint or one of other settings.
    """
    _check_schedule(cfg)
    with run_folder(out, cfg, recipe=RECIPE, command="train-skills --env maniskill", resume=resume,
                    note=note) as ck:
        if cfg.workers:  # simulator workers play the episodes while this process learns
            return train_with_workers(cfg, out, ck, progress=progress)
        return train_in_process(cfg, out, ck, progress=progress)
