"""Collecting a goal env's batches for PPO skill training: the goal env a recipe's config builds
(:func:`make_goal_env`, with :func:`goal_env_options`), TorchRL's ``Collector`` or ``RayCollector``
over it (:func:`make_collector`) and the collector's running env state as a checkpoint part
(:class:`CollectorCarrier`). ``cfg`` is the recipe's
:class:`~torchrl_stl.recipes.skill_training.SkillTrainConfig`.
"""

from __future__ import annotations

import functools

from torchrl.collectors import Collector

from .envs.contract import get_env
from .seeding import derive_seed

__all__ = ["goal_env_options", "make_goal_env", "make_collector", "collector_for_the_rest", "CollectorCarrier"]


def goal_env_options(cfg) -> dict:
    """What the goal env is built with beyond the env's own options: the avoid sets, and the
    shaping of a RegionGoalEnv (only where it is asked for: the built-in goal modes have none)."""
    out = dict(avoid="random", avoid_prob=cfg.avoid_prob) if cfg.avoid_prob > 0 else {}
    if cfg.shaping:
        out.update(shaping=cfg.shaping, gamma=cfg.gamma)
    return out


def make_goal_env(cfg, device):
    """The training env: ``cfg.num_envs`` goal envs of ``cfg.env_name`` (a random goal per episode,
    ``cfg.max_steps`` steps, seeded with ``cfg.seed``) on ``device``, with :func:`goal_env_options`."""
    avoid = goal_env_options(cfg)
    return get_env(cfg.env_name).make_goal(cfg.num_envs, goal="random", max_steps=cfg.max_steps, seed=cfg.seed,
                                           device=device, **cfg.env, **avoid)


def make_collector(cfg, env, actor, frames_per_batch: int, total: int, stack):
    """TorchRL's ``Collector`` over ``env``, or a ``RayCollector`` over ``cfg.workers`` envs of
    ``num_envs / workers`` each (its Ray session entered on ``stack``; worker ``w``'s env seeded
    ``derive_seed(cfg.seed, "ray-worker", w)``)."""
    if cfg.collector == "single":
        return Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=total,
                         auto_register_policy_transforms=False)
    from torchrl.collectors.distributed import RayCollector

    from .distributed import ray_session

    stack.enter_context(ray_session(cfg.workers, cfg.ray_address))
    per = cfg.num_envs // cfg.workers
    avoid = goal_env_options(cfg)
    makers = [functools.partial(get_env(cfg.env_name).make_goal, per, goal="random", max_steps=cfg.max_steps,
                                seed=derive_seed(cfg.seed, "ray-worker", w), **cfg.env, **avoid)
              for w in range(cfg.workers)]
    collector = RayCollector(makers, actor, frames_per_batch=frames_per_batch, total_frames=total, sync=True,
                             remote_configs={"num_cpus": 1}, collector_kwargs={"auto_register_policy_transforms": False})
    stack.callback(collector.shutdown)
    return collector


def collector_for_the_rest(cfg, env, actor, stack, *, done: int, batches: int, parts: dict):
    """The collector of a run's batches left after ``done`` of ``batches`` (:func:`make_collector`;
    ``None`` where none are left), built before the run's RNGs are restored (its first reset draws from
    them, as in the uninterrupted run); the single collector's :class:`CollectorCarrier` is added to
    the run's checkpoint ``parts``."""
    if batches <= done:
        return None
    frames_per_batch = cfg.num_envs * cfg.rollout
    collector = make_collector(cfg, env, actor, frames_per_batch, (batches - done) * frames_per_batch, stack)
    if cfg.collector == "single":
        parts["carrier"] = CollectorCarrier(collector)
    return collector


class CollectorCarrier:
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
