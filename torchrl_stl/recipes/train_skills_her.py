"""Recipe: goal-position skills with TD3 and hindsight relabeling (ManiSkill pushing).

Where one environment step is expensive (ManiSkill on the CPU: one simulated env per process, a
few hundred steps per second) on-policy PPO is out of reach; an off-policy learner reuses every
transition many times, and hindsight experience replay (HER, "future" strategy) turns every
failed push into a successful one for the goal the cube actually reached. This needs a skill
conditioned on the goal's *position*: the SkillLibrary reads the shared features and the goal's
observation block only (``obs_features`` + ``goal_select``, ``goal_onehot=False``), so a relabeled
goal is a rewritten block.

The sparse reward is the VFS's: 1 (terminal) when the cube centre enters the goal disc. Twin
critics ``Q(s, a, g)`` are trained by TD3 (see :class:`_TD3`); the library's critic
``V(s, g)`` (the VFS) is regressed on ``min Q(s, pi(s, g), g)``, the value of the deterministic
skill, so ``V ~ gamma ** (steps to push the cube in)``. Checkpoints (networks, optimisers, target
networks, the episode store and RNG states) every ``checkpoint_every`` frames; ``--resume``
continues after a kill.

    torchrl-stl train-skills --env maniskill --out runs/push            # background run
    torchrl-stl train-skills --env maniskill --out runs/push --resume   # after an interruption
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from ..envs.maniskill import CUBE_XY, CUBE_Z

__all__ = ["HERTrainConfig", "train_skills_her", "EpisodeStore", "load_her_config"]

log = logging.getLogger(__name__)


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
        polyak: target networks' soft update weight (TorchRL SoftUpdate ``tau``).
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
        eval_every: frames between deterministic evaluations (0: only at the end).
        eval_episodes: episodes per skill per evaluation.
        early_stop_success: stop once the worst skill's evaluation success reaches this twice in a row.
        checkpoint_every: frames between checkpoints.
        seed: seed of env, networks and sampling.
        threads: torch intra-op threads.
        logger: TorchRL logger backend (``"csv"``, ``"tensorboard"`` or ``""``).
        env_name: the low-level env (``"maniskill"``).
        env: extra keyword arguments of that env.
    """

    total_frames: int = 400_000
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
    early_stop_success: float | None = None
    checkpoint_every: int = 10_000
    seed: int = 0
    threads: int = 1
    logger: str = "csv"
    env_name: str = "maniskill"
    env: dict = field(default_factory=dict)


def load_her_config(path: str | None, **overrides) -> HERTrainConfig:
    """A config from a JSON file (any subset of fields) plus keyword overrides."""
    from .cli import config_from_json

    return config_from_json(HERTrainConfig, path, **overrides)


class EpisodeStore:
    """Whole episodes for hindsight relabeling: ``obs [E, T+1, D]``, ``action [E, T, A]``, lengths.

    ``sample`` draws an episode (uniformly), a step ``t`` and, with probability ``her_ratio``, a
    goal from the achieved positions at steps ``t+1 .. L`` of the same episode (``"future"``).

    Args:
        max_steps: the longest episode ``T``.
        obs_dim, action_dim: sizes.
        capacity: transitions kept (a ring of ``capacity // T`` episodes).
    """

    def __init__(self, max_steps: int, obs_dim: int, action_dim: int, capacity: int):
        self.T = int(max_steps)
        self.E = max(1, capacity // self.T)
        self.obs = torch.zeros(self.E, self.T + 1, obs_dim)
        self.action = torch.zeros(self.E, self.T, action_dim)
        self.length = torch.zeros(self.E, dtype=torch.long)
        self.goal = torch.zeros(self.E, 2)
        self.count = 0  # episodes ever added

    def __len__(self) -> int:
        return min(self.count, self.E)

    def add(self, obs: torch.Tensor, action: torch.Tensor, goal_xy: torch.Tensor) -> None:
        """One episode: ``obs [L+1, D]``, ``action [L, A]``, the original goal position ``[2]``."""
        L = action.shape[0]
        i = self.count % self.E
        self.obs[i, : L + 1] = obs
        self.action[i, :L] = action
        self.length[i], self.goal[i] = L, goal_xy
        self.count += 1

    def sample(self, n: int, her_ratio: float, generator: torch.Generator, *, min_distance: float = 0.0,
               tries: int = 8):
        """``(obs, action, next_obs, goal_xy)`` of ``n`` transitions.

        A relabeled goal is a future cube position at least ``min_distance`` from the cube at ``t``
        (the first of ``tries`` draws that is): a goal the cube is already in is a terminal state
        the real task never visits, and with a pusher that rarely moves the cube such goals would
        be nearly all of them (the critic then learns that not pushing succeeds). Rows without
        such a future keep their episode's goal.
        """
        e = torch.randint(len(self), (n,), generator=generator)
        L = self.length[e]
        t = (torch.rand(n, generator=generator) * L).long()
        goal = self.goal[e].clone()
        her = torch.rand(n, generator=generator) < her_ratio
        eh, th, Lh = e[her], t[her], L[her]
        f = th[:, None] + 1 + (torch.rand(len(eh), tries, generator=generator) * (Lh - th)[:, None]).long()  # [t+1, L]
        cand = self.obs[eh[:, None], f, CUBE_XY]  # achieved cube positions
        ok = (cand - self.obs[eh, th, CUBE_XY][:, None]).norm(dim=-1) >= min_distance
        first = ok.to(torch.int8).argmax(-1)
        chosen = cand[torch.arange(len(eh)), first]
        has = ok.any(-1)
        rows = her.nonzero().squeeze(-1)[has]
        goal[rows] = chosen[has]
        return self.obs[e, t], self.action[e, t], self.obs[e, t + 1], goal

    def state_dict(self) -> dict:
        n = len(self)
        return {"obs": self.obs[:n].clone(), "action": self.action[:n].clone(), "length": self.length[:n].clone(),
                "goal": self.goal[:n].clone(), "count": self.count}

    def load_state_dict(self, sd: dict) -> None:
        n = sd["length"].shape[0]
        self.obs[:n], self.action[:n], self.length[:n], self.goal[:n] = sd["obs"], sd["action"], sd["length"], sd["goal"]
        self.count = sd["count"]


class _QNet(nn.Module):
    """``Q(s, a, g) = mlp([goal-conditioned inputs of (s, g), a])``, inputs built as the library's."""

    def __init__(self, inputs, n_in: int, action_dim: int, hidden, activation):
        super().__init__()
        from torchrl.modules import MLP

        self._inputs = [inputs]  # the library critic's input builder (no parameters of its own)
        self.mlp = MLP(in_features=n_in + action_dim, out_features=1, num_cells=list(hidden),
                       activation_class=activation)

    def forward(self, observation, goal, action):
        return self.mlp(torch.cat([self._inputs[0](observation, goal), action], -1)).squeeze(-1)


class _TD3(nn.Module):
    """TD3 (twin critics, target policy smoothing, delayed actor and targets) on the library's actor,
    with the library's critic ``V`` regressed on ``min Q(s, pi(s))``.

    Written on plain tensors, with fused Adam: 5.9 ms per update at batch 128 on one CPU thread
    (a first version on TorchRL's ``TD3Loss`` took about 15 ms at batch 256 with unfused Adam;
    docs/RESULTS.md), so the updates cost about what the simulator does.
    """

    def __init__(self, lib, n_in: int, action_dim: int, cfg: HERTrainConfig):
        super().__init__()
        import copy

        from ..modules.skills import _ACTIVATIONS

        act = _ACTIVATIONS[cfg.activation]
        self.lib, self.cfg = lib, cfg
        self.inside, self.block = None, None  # set by train_skills_her: disc radius, goal-block slice
        self.q1 = _QNet(lib.critic_net.inputs, n_in, action_dim, cfg.hidden, act)
        self.q2 = _QNet(lib.critic_net.inputs, n_in, action_dim, cfg.hidden, act)
        self.actor_target = copy.deepcopy(lib.actor_net).requires_grad_(False)
        self.q1_target = copy.deepcopy(self.q1).requires_grad_(False)
        self.q2_target = copy.deepcopy(self.q2).requires_grad_(False)
        self.opt_actor = torch.optim.Adam(lib.actor_net.parameters(), lr=cfg.lr, fused=True)
        self.opt_q = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=cfg.lr, fused=True)
        self.opt_v = torch.optim.Adam(lib.critic_net.parameters(), lr=cfg.lr, fused=True)

    def pi(self, net, obs, goal):
        return torch.tanh(net(obs, goal)[0])

    def update(self, obs, goal, action, next_obs, reward, *, actor_turn: bool, generator) -> dict:
        cfg = self.cfg
        with torch.no_grad():
            noise = (torch.randn(action.shape, generator=generator) * 0.2).clamp(-0.5, 0.5)
            na = (self.pi(self.actor_target, next_obs, goal) + noise).clamp(-1, 1)
            nq = torch.minimum(self.q1_target(next_obs, goal, na), self.q2_target(next_obs, goal, na))
            # terminal on success; the return of a 0/1 terminal reward lies in [0, 1]
            y = (reward + cfg.gamma * (1 - reward) * nq).clamp(0.0, 1.0)
        lq = (self.q1(obs, goal, action) - y).square().mean() + (self.q2(obs, goal, action) - y).square().mean()
        self.opt_q.zero_grad(set_to_none=True)
        lq.backward()
        self.opt_q.step()
        row = {"loss_qvalue": float(lq.detach())}
        pa = self.pi(self.lib.actor_net, obs, goal)
        if actor_turn:
            la = -self.q1(obs, goal, pa).mean() + cfg.action_l2 * pa.square().mean()
            self.opt_actor.zero_grad(set_to_none=True)
            la.backward()
            self.opt_actor.step()
            with torch.no_grad():
                for net, tgt in ((self.lib.actor_net, self.actor_target), (self.q1, self.q1_target),
                                 (self.q2, self.q2_target)):
                    for p, pt in zip(net.parameters(), tgt.parameters()):
                        pt.lerp_(p, cfg.polyak)
            row["loss_actor"] = float(la.detach())
        # the VFS critic: V(s, g) <- min_i Q_i(s, pi(s, g), g), the value of the deterministic skill,
        # and V = 1 where the cube already is in the goal disc
        with torch.no_grad():
            pa = pa.detach()
            target = torch.minimum(self.q1(obs, goal, pa), self.q2(obs, goal, pa)).clamp(0.0, 1.0)
        v_obs, v_goal = obs, goal
        m = int(round(cfg.inside_fraction * obs.shape[0]))
        if m and self.inside is not None:
            ins = obs[:m].clone()
            ang = torch.rand(m, generator=generator) * 2 * torch.pi
            rad = self.inside * torch.rand(m, generator=generator).sqrt()
            ins[:, self.block] = torch.stack([rad * torch.cos(ang), rad * torch.sin(ang)], -1)
            v_obs, v_goal = torch.cat([obs, ins]), torch.cat([goal, goal[:m]])
            target = torch.cat([target, torch.ones(m)])
        lv = (self.lib.critic_net(v_obs, v_goal).squeeze(-1) - target).square().mean()
        self.opt_v.zero_grad(set_to_none=True)
        lv.backward()
        self.opt_v.step()
        row["loss_v"] = float(lv.detach())
        return row

    def state_dict(self, *args, **kwargs):
        return {"q1": self.q1.state_dict(), "q2": self.q2.state_dict(), "actor_target": self.actor_target.state_dict(),
                "q1_target": self.q1_target.state_dict(), "q2_target": self.q2_target.state_dict(),
                "opt_actor": self.opt_actor.state_dict(), "opt_q": self.opt_q.state_dict(),
                "opt_v": self.opt_v.state_dict()}

    def load_state_dict(self, sd, *args, **kwargs):
        for key in ("q1", "q2", "actor_target", "q1_target", "q2_target", "opt_actor", "opt_q", "opt_v"):
            getattr(self, key).load_state_dict(sd[key])


def relabel(obs: torch.Tensor, goal_xy: torch.Tensor, shared: int, block: int, groups: int):
    """``(observation, goal one-hot)`` whose goal block 0 is ``goal_xy`` minus the cube position."""
    rel = goal_xy - obs[:, CUBE_XY]
    out = torch.zeros(obs.shape[0], shared + block * groups)
    out[:, :shared] = obs[:, :shared]
    out[:, shared : shared + 2] = rel
    onehot = torch.zeros(obs.shape[0], groups)
    onehot[:, 0] = 1
    return out, onehot


def train_skills_her(cfg: HERTrainConfig, out: str | Path, *, resume: bool = False, progress: bool = True) -> dict:
    """Trains the push skill; returns the final metrics. Writes ``checkpoint.pt`` (resumable),
    ``skills/`` (the library with its manifest) and ``logs/`` to ``out``."""
    from tqdm.auto import tqdm

    from ..envs.maniskill import ON_TABLE_Z, ZONE_RADIUS
    from ..envs.registry import make_goal_env
    from ..modules.skills import SkillLibrary
    from .evaluate_skills import evaluate_skills

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    env_kwargs = dict(cfg.env)
    # no time limit of the env's own: episodes are cut at max_steps here, and chained episodes continue the scene
    env = make_goal_env(cfg.env_name, 1, goal="random", max_steps=0, seed=cfg.seed, **env_kwargs)
    if getattr(env, "goal_select", None) is None:
        raise ValueError(f"{cfg.env_name}: hindsight training needs an env with goal-position blocks "
                         "(ManiSkillZonesEnv(obs='features'))")
    shared, (_, groups, block) = env.shared_dim, env.goal_select
    A = env.action_spec.shape[-1]
    layout = {"obs_dim": env.obs_dim, "colors": list(env.colors), "shared_dim": shared,
              "goal": "goal disc centre minus cube centre (block of the goal colour)"}
    meta = {"env_name": cfg.env_name, "env": env_kwargs, "observation_layout": layout, "gamma": cfg.gamma}
    lib = SkillLibrary(env.colors, env.obs_dim, action_dim=A, hidden=cfg.hidden, activation=cfg.activation,
                       goal_select=env.goal_select, obs_features=shared, goal_onehot=False, meta=meta)
    n_in = shared + block
    td3 = _TD3(lib, n_in, A, cfg)
    td3.inside, td3.block = 0.9 * ZONE_RADIUS, slice(shared, shared + 2)  # relabel() puts the goal in block 0
    store = EpisodeStore(cfg.max_steps, env.obs_dim, A, cfg.capacity)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    state = {"frames": 0, "episodes": 0, "updates": 0, "wall_s": 0.0, "history": [], "recent": []}
    ckpt_path = out / "checkpoint.pt"
    if resume and ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        lib.load_state_dict(ck["library"])
        td3.load_state_dict(ck["td3"])
        store.load_state_dict(ck["store"])
        state = ck["state"]
        torch.set_rng_state(ck["rng"]["torch"])
        gen.set_state(ck["rng"]["gen"])
        env.rng.set_state(ck["rng"]["env"])
        env.set_seed(cfg.seed + 7919 * state["episodes"])
        log.info("resumed from %s at %d frames", ckpt_path, state["frames"])
    elif resume:
        log.info("no checkpoint in %s; starting fresh", out)

    def save_checkpoint():
        tmp = ckpt_path.with_suffix(".tmp")
        torch.save({"library": lib.state_dict(), "td3": td3.state_dict(), "store": store.state_dict(),
                    "state": state, "rng": {"torch": torch.get_rng_state(), "gen": gen.get_state(),
                                            "env": env.rng.get_state()},
                    "config": dataclasses.asdict(cfg)}, tmp)
        tmp.replace(ckpt_path)

    def save_library(metrics: dict, stopped: str):
        lib.save(out / "skills", manifest={
            "recipe": "torchrl_stl.recipes.train_skills_her", "command": "torchrl-stl train-skills --env maniskill",
            "training_config": dataclasses.asdict(cfg), "frames": state["frames"], "updates": state["updates"],
            "training_wall_s": state["wall_s"], "stopped": stopped, "metrics": metrics,
        })

    def evaluate_now() -> dict:
        ev = evaluate_skills(lib, episodes=cfg.eval_episodes, max_steps=cfg.max_steps,
                             seed=100_000 + state["frames"], env_kwargs=env_kwargs, env_name=cfg.env_name)
        row = {f"eval_success_{name}": r["success_rate"] for name, r in ev["skills"].items()}
        row["eval_success_min"] = min(row.values())
        row["eval_success_mean"] = sum(r["success_rate"] for r in ev["skills"].values()) / len(ev["skills"])
        return row

    def update() -> dict:
        o, a, o2, g = store.sample(cfg.batch, cfg.her_ratio, gen, min_distance=ZONE_RADIUS)
        obs, onehot = relabel(o, g, shared, block, groups)
        nobs, _ = relabel(o2, g, shared, block, groups)
        hit = ((o2[:, CUBE_XY] - g).norm(dim=-1) < ZONE_RADIUS) & (o2[:, CUBE_Z] < ON_TABLE_Z)
        state["updates"] += 1
        return td3.update(obs, onehot, a, nobs, hit.float(), actor_turn=state["updates"] % cfg.policy_delay == 0,
                          generator=gen)

    logger = None
    if cfg.logger:
        from torchrl.record.loggers import get_logger

        logger = get_logger(cfg.logger, logger_name=str(out / "logs"), experiment_name="skills")
    bar = tqdm(total=cfg.total_frames, initial=state["frames"], desc="push skill", unit="step", disable=not progress,
               dynamic_ncols=True, smoothing=0.05)
    last_eval = next((r for r in reversed(state["history"]) if "eval_success_min" in r), {})
    t_start = time.perf_counter() - state["wall_s"]
    next_ckpt = (state["frames"] // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    next_eval = (state["frames"] // cfg.eval_every + 1) * cfg.eval_every if cfg.eval_every else None
    debt, stats, stopped, last, chain = 0.0, [], None, None, 0
    while state["frames"] < cfg.total_frames and stopped is None:
        if last is not None and chain < cfg.max_chain and float(torch.rand((), generator=gen)) < cfg.chain_prob:
            free = (~last["inside"][0]).float()  # the next goal: a disc the cube is not in
            new = torch.multinomial(free, 1, generator=gen)
            goal = torch.nn.functional.one_hot(new, len(env.colors)).float()
            env.set_goal(goal)
            td = last.select("observation", "inside", "cube_pos", "zone_pos", "tcp_pos").set("goal", goal)
            chain += 1
        else:
            td, chain = env.reset(), 0
        goal_xy = (td["zone_pos"][0, :, 0] * td["goal"][0][:, None]).sum(0)
        obs_l, act_l, success = [td["observation"][0]], [], False
        for _ in range(cfg.max_steps):
            if state["frames"] < cfg.warmup or torch.rand((), generator=gen) < cfg.random_eps:
                a = torch.rand(1, A, generator=gen) * 2 - 1
            else:
                with torch.no_grad():
                    a = lib.act(td["observation"], td["goal"])
                a = (a + cfg.noise * torch.randn(a.shape, generator=gen)).clamp(-1, 1)
            td["action"] = a
            td = env.step(td)["next"]
            obs_l.append(td["observation"][0])
            act_l.append(a[0])
            state["frames"] += 1
            if state["frames"] >= cfg.warmup and len(store):
                debt += cfg.updates_per_step
                while debt >= 1:
                    stats.append(update())
                    debt -= 1
            if bool(td["done"].any()):
                success = bool(td["terminated"].any())
                break
        last = td
        store.add(torch.stack(obs_l), torch.stack(act_l), goal_xy)
        state["episodes"] += 1
        state["recent"] = (state["recent"] + [float(success)])[-100:]
        bar.update(len(act_l))
        state["wall_s"] = time.perf_counter() - t_start
        if next_eval is not None and state["frames"] >= next_eval:
            next_eval += cfg.eval_every
            prev = last_eval.get("eval_success_min")
            row = {"frames": state["frames"], "wall_s": state["wall_s"], "episodes": state["episodes"],
                   "train_success_100": sum(state["recent"]) / len(state["recent"])}
            if stats:
                row.update({k: sum(s[k] for s in stats if k in s) / max(1, sum(k in s for s in stats))
                            for k in ("loss_qvalue", "loss_actor", "loss_v")})
                stats = []
            row.update(evaluate_now())
            last_eval = row
            state["history"].append(row)
            if logger is not None:
                for key, val in row.items():
                    logger.log_scalar(key, val, step=state["frames"])
            thr = cfg.early_stop_success
            if thr is not None and prev is not None and min(prev, row["eval_success_min"]) >= thr:
                stopped = f"early stop: worst skill success >= {thr} on two evaluations in a row"
        bar.set_postfix(train_sr=f"{sum(state['recent']) / len(state['recent']):.2f}",
                        eval_min=f"{last_eval.get('eval_success_min', float('nan')):.2f}",
                        fps=f"{state['frames'] / max(state['wall_s'], 1e-9):.0f}")
        if state["frames"] >= next_ckpt:
            next_ckpt += cfg.checkpoint_every
            save_checkpoint()
            save_library({k: v for k, v in last_eval.items() if k.startswith("eval_")}, "in progress")
    bar.close()
    if not last_eval or last_eval.get("frames") != state["frames"]:
        last_eval = {"frames": state["frames"], "wall_s": state["wall_s"], **evaluate_now()}
        state["history"].append(last_eval)
    state["stopped"] = stopped or f"budget of {cfg.total_frames} frames reached"
    save_checkpoint()
    save_library({k: v for k, v in last_eval.items() if k.startswith("eval_")}, state["stopped"])
    env.close()
    return {**last_eval, "frames": state["frames"], "wall_s": state["wall_s"]}
