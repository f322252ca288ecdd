"""Hindsight experience replay for the goal-position push skills (``train-skills --env maniskill``).

The pieces of the recipe's learner (:mod:`~torchrl_stl.recipes.her_learner`): the training env and
its skills, TD3 learner and episode store (:func:`her_setup`), the goal relabeling (:func:`relabel`,
:func:`relabel_in_place`), one exploring episode (:func:`play_episode`, chained as skills run in a
SkillEnv: :func:`next_start`), the updates it pays for (:class:`HERLearner`), the schedule of
evaluations and checkpoints (:class:`HERSchedule`) and the fresh scenes a run goes on in after a
checkpoint (:func:`scene_seed`, :func:`fresh_scene`). ``cfg`` is the recipe's
:class:`~torchrl_stl.recipes.her_learner.HERTrainConfig` throughout.
"""

from __future__ import annotations

from typing import Callable

import torch

from ...data import EpisodeStore
from ...modules.skills import GoalConditioned, SkillLibrary, with_goal_block
from ...objectives.td3 import GoalTD3
from ...progress import progress_bar
from ...seeding import derive_seed
from ..contract import get_env
from .layout import CUBE_XY, CUBE_Z, ON_TABLE_Z, scene_noise, with_scene_error
from .task import ZONE_RADIUS

__all__ = ["relabel", "relabel_in_place", "make_her_env", "her_setup", "scene_seed", "fresh_scene", "next_start",
           "play_episode", "HERLearner", "HERSchedule"]


def relabel(obs: torch.Tensor, goal_xy: torch.Tensor, shared: int, block: int, groups: int):
    """``(observation, goal one-hot)`` whose goal block 0 is ``goal_xy`` minus the cube position."""
    rel = goal_xy - obs[:, CUBE_XY]
    out = torch.zeros(obs.shape[0], shared + block * groups)
    out[:, :shared] = obs[:, :shared]
    out[:, shared : shared + 2] = rel
    onehot = torch.zeros(obs.shape[0], groups)
    onehot[:, 0] = 1
    return out, onehot


def relabel_in_place(obs: torch.Tensor, goal_xy: torch.Tensor, goal_index: torch.Tensor, shared: int, block: int,
                     groups: int):
    """``(observation, goal one-hot)`` with every colour's block kept and the block of each row's
    goal colour (``goal_index [B]``) rewritten to ``goal_xy`` minus the cube position: the avoided
    discs stay where they are, and the goal colour is never avoided."""
    out = with_goal_block(obs, goal_index, goal_xy - obs[:, CUBE_XY], offset=shared, size=block)
    return out, torch.nn.functional.one_hot(goal_index, groups).float()


def _avoids(cfg) -> bool:
    return cfg.avoid_prob > 0 or cfg.workspace


def make_her_env(cfg):
    """The training env (one simulated scene), seeded with ``cfg.seed``."""
    extra = {}
    if cfg.avoid_prob > 0:
        extra.update(avoid="random", avoid_prob=cfg.avoid_prob)
    if cfg.workspace:
        extra["workspace"] = True
    return get_env(cfg.env_name).make_goal(1, goal="random", max_steps=0, seed=cfg.seed, **cfg.env, **extra)


def her_setup(cfg, *, load: Callable | None = None):
    """The env (no time limit of its own: episodes are cut at ``max_steps`` here, and chained
    episodes continue the scene), the position-goal library, its TD3 learner and the episode store.

    Args:
        cfg: the run's :class:`~torchrl_stl.recipes.her_learner.HERTrainConfig`.
        load: loads the skills of ``cfg.init_from`` (a path) to warm-start from (the recipe's
            :func:`~torchrl_stl.setup.load_skills`); needed where ``cfg.init_from`` is set.

    Returns:
        ``(env, library, td3, store)``.
    """
    env = make_her_env(cfg)
    if getattr(env, "goal_select", None) is None:
        raise ValueError(f"{cfg.env_name}: hindsight training needs an env with goal-position blocks "
                         "(ManiSkillZonesEnv(obs='features'))")
    shared, block = env.shared_dim, env.goal_select[2]
    A = env.action_spec.shape[-1]
    layout = {"obs_dim": env.obs_dim, "colors": list(env.colors), "shared_dim": shared,
              "goal": "goal disc centre minus cube centre (block of the goal colour)"}
    avoid = cfg.avoid_prob > 0
    if avoid:
        layout["avoid"] = ("multi-hot appended, then the nearest avoided disc centre minus cube centre and an "
                           "empty-set flag" if cfg.avoid_aggregate == "nearest" else
                           "multi-hot appended, then the max of the avoided colours' blocks")
    meta = {"env_name": cfg.env_name, "env": dict(cfg.env), "observation_layout": layout, "gamma": cfg.gamma}
    if cfg.workspace:
        meta["workspace"] = list(env.workspace)
    lib = SkillLibrary(env.colors, env.obs_dim, action_dim=A, hidden=cfg.hidden, activation=cfg.activation,
                       goal_select=env.goal_select, obs_features=shared, goal_onehot=False, meta=meta,
                       avoid_conditioned=avoid, avoid_aggregate=cfg.avoid_aggregate if avoid else "max")
    if cfg.init_from:  # before the learner copies the actor into its target (a resume overwrites both)
        lib.init_from(load(cfg.init_from))
    n_in = shared + GoalConditioned.extra_features(env.goal_select, avoid=avoid, k=lib.k,
                                                   avoid_aggregate=lib.avoid_aggregate)
    # relabel(): goal in block 0; relabel_in_place(): in the goal colour's own block
    goal_block = (shared, block) if _avoids(cfg) else slice(shared, shared + 2)
    td3 = GoalTD3(lib, n_in, A, gamma=cfg.gamma, lr=cfg.lr, hidden=cfg.hidden, activation=cfg.activation,
                  action_l2=cfg.action_l2, polyak=cfg.polyak, inside_fraction=cfg.inside_fraction,
                  inside_radius=0.9 * ZONE_RADIUS, goal_block=goal_block, anchor=cfg.anchor,
                  policy_lr=cfg.policy_lr)
    store = EpisodeStore(cfg.max_steps, env.obs_dim, A, cfg.capacity, achieved=CUBE_XY,
                         avoid_dim=lib.k if avoid else 0)
    return env, lib, td3, store


def scene_seed(cfg, state: dict) -> int:
    """The seed of the fresh scene a run starts (or resumes) with after ``state["episodes"]`` episodes:
    a child of ``cfg.seed`` (:func:`~torchrl_stl.seeding.derive_seed`), so no two runs share one."""
    return derive_seed(cfg.seed, "her-scene", state["episodes"])


def fresh_scene(cfg, env, seed: int):
    """The env after a checkpoint, as a resumed run builds it: ``env`` (if any) closed, a new
    simulator seeded with ``seed`` (from the episode count, :func:`scene_seed`), so a killed and
    resumed run goes on exactly as an uninterrupted one (one env build, about a second, per checkpoint)."""
    if env is not None:
        env.close()
    env = make_her_env(cfg)
    env.set_seed(seed)
    return env


def next_start(cfg, env, last, chain: int, gen):
    """The next episode's first state: with ``cfg.chain_prob`` (at most ``cfg.max_chain`` in a row)
    where the last one ended, with a new goal (a disc the cube is not in), as skills run in a
    SkillEnv; else a reset. Returns it and the chain length."""
    failed = last is not None and bool(last.get("failed", torch.zeros(1, dtype=torch.bool)).any())
    if (last is not None and not failed and chain < cfg.max_chain
            and float(torch.rand((), generator=gen)) < cfg.chain_prob):
        goal, avoid = env.next_task(last["inside"], gen)
        env.set_goal(goal)
        td = last.select("observation", "inside", "cube_pos", "zone_pos", "tcp_pos").set("goal", goal)
        if avoid is not None:  # a new avoid set, never a disc the cube is in
            env.set_avoid(avoid)
            td.set("avoid", avoid)
        return td, chain + 1
    return env.reset(), 0


def play_episode(cfg, env, td, lib, gen: torch.Generator, *, frames: int,
                 after_step: Callable[[], None] | None = None):
    """One exploring episode of ``lib`` from ``td`` in ``env``: uniformly random actions while
    ``frames`` (the run's frame count at its start, plus its own steps) is under ``cfg.warmup`` or
    with probability ``cfg.random_eps``, else the skill's action plus Gaussian noise;
    ``after_step`` is called after every step. Returns ``(last state, record, steps, success)``;
    the record (``obs [L+1, D]``, ``action [L, A]``, ``goal_xy``, ``avoid``, ``goal_index``,
    ``failed``) is what the episode store keeps."""
    A = env.action_spec.shape[-1]
    goal_xy = (td["zone_pos"][0, :, 0] * td["goal"][0][:, None]).sum(0)
    avoid = td["avoid"] if "avoid" in td.keys() else None
    obs_l, act_l, success, failed = [td["observation"][0]], [], False, False
    error = None
    for i in range(cfg.max_steps):
        if cfg.obs_noise and (error is None or torch.rand((), generator=gen) < cfg.obs_noise_switch):
            error = scene_noise(td["observation"].shape[:-1], cfg.obs_noise, lib.k, gen)
        if frames + i < cfg.warmup or torch.rand((), generator=gen) < cfg.random_eps:
            a = torch.rand(1, A, generator=gen) * 2 - 1
        else:
            seen = td["observation"] if error is None else with_scene_error(td["observation"], error)
            with torch.no_grad():
                a = lib.act(seen, td["goal"], avoid)
            a = (a + cfg.noise * torch.randn(a.shape, generator=gen)).clamp(-1, 1)
        td["action"] = a
        td = env.step(td)["next"]
        obs_l.append(td["observation"][0])
        act_l.append(a[0])
        if after_step is not None:
            after_step()
        if bool(td["done"].any()):
            success = bool((td["terminated"] & (td["reward"] > 0)).any())
            failed = bool(td["terminated"].any()) and not success
            break
    if _avoids(cfg):
        td.set("failed", torch.tensor([[failed]]))
    record = {"obs": torch.stack(obs_l), "action": torch.stack(act_l), "goal_xy": goal_xy,
              "avoid": None if avoid is None else avoid[0], "goal_index": int(td["goal"][0].argmax()),
              "failed": failed}
    return td, record, len(act_l), success


class HERLearner:
    """Acting and learning in one episode: exploration, the store, the updates per step."""

    def __init__(self, cfg, env, td3: GoalTD3, store: EpisodeStore, gen, state: dict):
        self.cfg, self.env, self.td3, self.store, self.gen, self.state = cfg, env, td3, store, gen, state
        self.shared, (_, self.groups, self.block) = env.shared_dim, env.goal_select
        # the update debt and the loss sums since the last evaluation are checkpointed with the state
        state.setdefault("update_debt", 0.0)
        state.setdefault("loss_sums", {})

    def episode(self, td, lib):
        """Runs one episode from ``td`` (stored for relabeling), updating as it goes; returns its
        last state, its steps and whether it reached the goal."""
        last, record, steps, success = play_episode(self.cfg, self.env, td, lib, self.gen,
                                                    frames=self.state["frames"], after_step=self.step_done)
        self.store_episode(record)
        return last, steps, success

    def step_done(self) -> None:
        """One more environment step: the frame count and the updates it pays for."""
        state, cfg = self.state, self.cfg
        state["frames"] += 1
        if state["frames"] >= cfg.warmup and len(self.store):
            state["update_debt"] += cfg.updates_per_step
            while state["update_debt"] >= 1:
                self._record(self.update())
                state["update_debt"] -= 1

    def store_episode(self, record: dict) -> None:
        """Adds a :func:`play_episode` record to the store."""
        if _avoids(self.cfg):
            self.store.add(record["obs"], record["action"], record["goal_xy"], avoid=record["avoid"],
                           goal_index=record["goal_index"], failed=record["failed"])
        else:
            self.store.add(record["obs"], record["action"], record["goal_xy"])

    def update(self) -> dict:
        if _avoids(self.cfg):
            return self.update_avoid()
        cfg, gen = self.cfg, self.gen
        o, a, o2, g = self.store.sample(cfg.batch, cfg.her_ratio, gen, min_distance=ZONE_RADIUS)
        obs, onehot = relabel(o, g, self.shared, self.block, self.groups)
        nobs, _ = relabel(o2, g, self.shared, self.block, self.groups)
        hit = ((o2[:, CUBE_XY] - g).norm(dim=-1) < ZONE_RADIUS) & (o2[:, CUBE_Z] < ON_TABLE_Z)
        self.state["updates"] += 1
        return self.td3.update(obs, onehot, a, nobs, hit.float(),
                               actor_turn=self.state["updates"] % cfg.policy_delay == 0, generator=gen)

    def update_avoid(self) -> dict:
        """The reach-avoid update: every block kept, the episode's avoid set, failures terminal."""
        cfg, gen = self.cfg, self.gen
        o, a, o2, g, x = self.store.sample(cfg.batch, cfg.her_ratio, gen, min_distance=ZONE_RADIUS, with_extra=True)
        args = (x["goal_index"], self.shared, self.block, self.groups)
        obs, onehot = relabel_in_place(o, g, *args)
        nobs, _ = relabel_in_place(o2, g, *args)
        hit = ((o2[:, CUBE_XY] - g).norm(dim=-1) < ZONE_RADIUS) & (o2[:, CUBE_Z] < ON_TABLE_Z)
        avoid = x["avoid"] if self.store.avoid_dim else None
        self.state["updates"] += 1
        views = {}
        if cfg.obs_noise:  # the actor's view: the state as an estimate with its errors sees it
            views = {name: with_scene_error(o_, scene_noise(o_.shape[:-1], cfg.obs_noise, onehot.shape[-1], gen))
                     for name, o_ in (("actor_obs", obs), ("next_actor_obs", nobs))}
        return self.td3.update(obs, onehot, a, nobs, hit.float(), avoid=avoid, terminal=x["failed"] & ~hit,
                               actor_turn=self.state["updates"] % cfg.policy_delay == 0, generator=gen,
                               learn_policy=self.state["updates"] > cfg.critic_warmup, **views)

    _LOSSES = ("loss_qvalue", "loss_actor", "loss_v")

    def _record(self, stats: dict) -> None:
        """Adds one update's losses to the sums (``{loss: (sum, count)}``, in update order)."""
        sums = self.state["loss_sums"]
        for k in self._LOSSES:
            total, n = sums.get(k, (0.0, 0))
            sums[k] = (total + stats[k], n + 1) if k in stats else (total, n)

    def mean_losses(self) -> dict:
        """The mean of each loss since the last call (0 for a loss no update computed; ``{}`` without updates)."""
        sums, self.state["loss_sums"] = self.state["loss_sums"], {}
        return {k: total / max(1, n) for k, (total, n) in sums.items()}


class HERSchedule:
    """What happens as frames go by: the progress bar, the evaluations (with early stop) and the
    checkpoints' due points; :meth:`finish` evaluates and saves at the end."""

    def __init__(self, cfg, run, learner: "HERLearner", *, progress: bool):
        self.cfg, self.run, self.learner, self.state = cfg, run, learner, run.state
        frames = self.state["frames"]
        self.bar = progress_bar(total=cfg.total_frames, initial=frames, desc="push skill", unit="step",
                                disable=not progress, dynamic_ncols=True, smoothing=0.05)
        run.start_clock()
        self.next_ckpt = (frames // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        self.next_eval = (frames // cfg.eval_every + 1) * cfg.eval_every if cfg.eval_every else None
        self.stopped: str | None = None

    def episode_done(self, steps: int, success: bool) -> None:
        """Counts an episode of ``steps`` steps (already in ``state["frames"]``); evaluates when due."""
        state, run, cfg = self.state, self.run, self.cfg
        state["episodes"] += 1
        state["recent"] = (state["recent"] + [float(success)])[-100:]
        self.bar.update(steps)
        run.tick()
        if self.next_eval is not None and state["frames"] >= self.next_eval:
            self.next_eval += cfg.eval_every
            previous = run.last_eval()
            row = {"frames": state["frames"], "wall_s": state["wall_s"], "episodes": state["episodes"],
                   "train_success_100": sum(state["recent"]) / len(state["recent"]), **self.learner.mean_losses()}
            row.update(run.evaluate(100_000 + state["frames"]))
            state["history"].append(row)
            run.log(row, state["frames"])
            self.stopped = run.early_stop(previous, row)
        self.bar.set_postfix(train_sr=f"{sum(state['recent']) / len(state['recent']):.2f}",
                             eval_min=f"{run.last_eval().get('eval_success_min', float('nan')):.2f}",
                             fps=f"{state['frames'] / max(state['wall_s'], 1e-9):.0f}")

    def checkpoint_due(self) -> bool:
        """Whether a checkpoint is due now (then the next one is counted from here)."""
        if self.state["frames"] < self.next_ckpt:
            return False
        while self.next_ckpt <= self.state["frames"]:
            self.next_ckpt += self.cfg.checkpoint_every
        return True

    def finish(self) -> dict:
        """The final evaluation (unless one was just made) and save; the final metrics."""
        state, run = self.state, self.run
        self.bar.close()
        if run.last_eval().get("frames") != state["frames"]:
            state["history"].append({"frames": state["frames"], "wall_s": state["wall_s"],
                                     **run.evaluate(100_000 + state["frames"])})
        state["stopped"] = self.stopped or run.budget_reached()
        run.save(state["stopped"], frames=state["frames"], updates=state["updates"])
        return {**run.last_eval(), "frames": state["frames"], "wall_s": state["wall_s"]}
