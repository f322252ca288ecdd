"""The HER learner of ``train-skills --env maniskill``: its config, the goal-position skills, the
relabeling, one episode's play and the updates, the schedule, and the loop in one process
(:func:`train_in_process`). The recipe (:mod:`~torchrl_stl.recipes.train_skills_her`) runs it or
its simulator workers (:mod:`~torchrl_stl.recipes.her_workers`), which both import this module.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch

from ..configs import count, number, option
from ..data import EpisodeStore
from ..envs.contract import get_env
from ..envs.maniskill import CUBE_XY, CUBE_Z, ON_TABLE_Z, ZONE_RADIUS, scene_noise, with_scene_error
from ..errors import OptionError
from ..modules.skills import GoalConditioned, SkillLibrary, with_goal_block
from ..objectives.td3 import GoalTD3
from ..progress import progress_bar
from ..seeding import derive_seed
from .common import config_from_json, env_option
from .training import SkillTrainingRun

__all__ = ["HERTrainConfig", "load_her_config", "relabel", "relabel_in_place", "train_in_process", "play_episode",
           "RECIPE"]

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


def _avoids(cfg: HERTrainConfig) -> bool:
    return cfg.avoid_prob > 0 or cfg.workspace


def _make_env(cfg: HERTrainConfig):
    """The training env (one simulated scene), seeded with ``cfg.seed``."""
    extra = {}
    if cfg.avoid_prob > 0:
        extra.update(avoid="random", avoid_prob=cfg.avoid_prob)
    if cfg.workspace:
        extra["workspace"] = True
    return get_env(cfg.env_name).make_goal(1, goal="random", max_steps=0, seed=cfg.seed, **cfg.env, **extra)


def _setup(cfg: HERTrainConfig):
    """The env (no time limit of its own: episodes are cut at ``max_steps`` here, and chained
    episodes continue the scene), the position-goal library, its TD3 learner and the episode store."""
    env = _make_env(cfg)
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
        from .loading import load_skills

        lib.init_from(load_skills(cfg.init_from))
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


def _check_schedule(cfg: HERTrainConfig) -> None:
    """One-line errors for a checkpoint or evaluation interval the schedule cannot count with
    (``checkpoint_every = 0`` divided by zero)."""
    for name, low, what in (("checkpoint_every", 1, " (frames between checkpoints)"),
                            ("eval_every", 0, " (0: evaluate only at the end)")):
        value = getattr(cfg, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise OptionError(f"{name} must be an integer >= {low}{what}, got {value!r}")


def train_in_process(cfg: HERTrainConfig, out: str | Path, ck: dict | None, *, progress: bool) -> dict:
    """The HER loop in this process (no simulator workers): episodes, updates, checkpoints, from
    the checkpoint ``ck`` of the run folder ``out`` (``None``: a fresh run)."""
    torch.manual_seed(cfg.seed)
    env, lib, td3, store = _setup(cfg)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    run = _training_run(cfg, out, lib, td3, store, gen)
    if run.resume(ck):  # the scene the uninterrupted run started at this checkpoint (_fresh_scene)
        env.set_seed(_scene_seed(cfg, run.state))
    state = run.state
    learner = _Learner(cfg, env, td3, store, gen, state)
    schedule = _Schedule(cfg, run, learner, progress=progress)
    last, chain = None, 0
    while state["frames"] < cfg.total_frames and schedule.stopped is None:
        td, chain = _next_start(cfg, env, last, chain, gen)
        last, steps, success = learner.episode(td, lib)
        schedule.episode_done(steps, success)
        if schedule.checkpoint_due():
            run.save("in progress", frames=state["frames"], updates=state["updates"])
            # a resumed run starts from a fresh scene: so does this one, so both go on alike
            env = learner.env = _fresh_scene(cfg, env, _scene_seed(cfg, state))
            last, chain = None, 0
    result = schedule.finish()
    env.close()
    return result


def _training_run(cfg: HERTrainConfig, out, lib, td3, store, gen) -> SkillTrainingRun:
    """The run folder's checkpointed pieces (the same for one process and for workers, so either
    resumes the other's checkpoint). The env's own RNG is not among them: after a checkpoint
    every run, resumed or not, goes on in a fresh scene seeded from the episode count
    (:func:`_scene_seed`)."""
    return SkillTrainingRun(out, cfg, lib, parts={"library": lib, "td3": td3, "store": store},
                            generators={"gen": gen},
                            state={"frames": 0, "episodes": 0, "updates": 0, "wall_s": 0.0, "history": [], "recent": []},
                            recipe=RECIPE, command="torchrl-stl train-skills --env maniskill",
                            eval_kwargs={"max_steps": cfg.max_steps, "avoid_prob": cfg.avoid_prob})


class _Schedule:
    """What happens as frames go by: the progress bar, the evaluations (with early stop) and the
    checkpoints' due points; :meth:`finish` evaluates and saves at the end."""

    def __init__(self, cfg: HERTrainConfig, run: SkillTrainingRun, learner: "_Learner", *, progress: bool):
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


def _scene_seed(cfg: HERTrainConfig, state: dict) -> int:
    """The seed of the fresh scene a run starts (or resumes) with after ``state["episodes"]`` episodes:
    a child of ``cfg.seed`` (:func:`~torchrl_stl.seeding.derive_seed`), so no two runs share one."""
    return derive_seed(cfg.seed, "her-scene", state["episodes"])


def _fresh_scene(cfg: HERTrainConfig, env, seed: int):
    """The env after a checkpoint, as a resumed run builds it: ``env`` (if any) closed, a new
    simulator seeded with ``seed`` (from the episode count, :func:`_scene_seed`), so a killed and
    resumed run goes on exactly as an uninterrupted one (one env build, about a second, per checkpoint)."""
    if env is not None:
        env.close()
    env = _make_env(cfg)
    env.set_seed(seed)
    return env


def _next_start(cfg: HERTrainConfig, env, last, chain: int, gen):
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


def play_episode(cfg: HERTrainConfig, env, td, lib, gen: torch.Generator, *, frames: int,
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


class _Learner:
    """Acting and learning in one episode: exploration, the store, the updates per step."""

    def __init__(self, cfg: HERTrainConfig, env, td3: GoalTD3, store: EpisodeStore, gen, state: dict):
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
