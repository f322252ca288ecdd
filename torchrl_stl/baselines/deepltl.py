"""The DeepLTL baseline's pieces: its curricula, its env, its policy files, its evaluation and one training run's state.

:data:`CURRICULA` names the curricula a run trains on; :func:`make_deepltl_env` is ZoneEnv (no goal)
with a :class:`~torchrl_stl.transforms.reach_avoid.ReachAvoidTransform`; a policy folder holds
``policy.pt`` (weights and what they were trained with) and ``manifest.json`` (:func:`save_deepltl`,
:func:`load_deepltl`, :class:`DeepLTLPolicy`); :func:`deepltl_in_distribution_success` scores a
policy on fresh tasks of a curriculum stage; and :class:`DeepLTLTraining` is what
:func:`~torchrl_stl.recipes.train_deepltl.train_deepltl` trains and checkpoints: the env, the
curriculum, the networks, Adam, the counters, the RNGs and the collector's episodes in progress.
"""

from __future__ import annotations

import time
from pathlib import Path

import torch

from .policy_files import MANIFEST_FILE, POLICY_FILE, load_policy, save_policy

__all__ = ["CURRICULA", "DeepLTLPolicy", "DeepLTLTraining", "deepltl_in_distribution_success", "load_deepltl",
           "make_curriculum", "make_deepltl_env", "save_deepltl", "POLICY_FILE", "MANIFEST_FILE"]



def _reach_curriculum(props):
    from ..ltl.curriculum import CurriculumStage, all_reach_tasks

    return [CurriculumStage(tasks=all_reach_tasks(1, props))]


def _zones_curriculum(props):
    from ..ltl.curriculum import zones_curriculum

    return zones_curriculum(props)


# curriculum name -> factory ``props -> stages``
CURRICULA = {"zones": _zones_curriculum, "reach": _reach_curriculum}


def make_curriculum(name: str, props, seed: int):
    """The curriculum :data:`CURRICULA` names, over the propositions ``props``.

    Args:
        name: a key of :data:`CURRICULA`.
        props: the propositions (the env's colours).
        seed: the seed of the curriculum's generator.

    Returns:
        The :class:`~torchrl_stl.ltl.curriculum.Curriculum`.

    Raises:
        OptionError: an unknown name.
    """
    from ..errors import OptionError
    from ..ltl.curriculum import Curriculum

    if name not in CURRICULA:
        raise OptionError(f"unknown curriculum {name!r}; choose from {', '.join(CURRICULA)}")
    return Curriculum(props, CURRICULA[name](props), seed=seed)


def make_deepltl_env(num_envs: int, *, sampler=None, max_steps: int | None = 1000, seed: int = 0, max_len: int = 8,
                     env_kwargs: dict | None = None, base=None):
    """ZoneEnv ``[num_envs]`` (no goal) with a :class:`~torchrl_stl.transforms.reach_avoid.ReachAvoidTransform`.

    Args:
        num_envs: batch size.
        sampler: the sequence sampler (a :class:`~torchrl_stl.ltl.curriculum.Curriculum`, or
            ``None``: sequences given with ``transform.set_sequences``).
        max_steps: time limit; seed: seed of the layouts and of the transform's generator.
        max_len: the sequences' padded length.
        env_kwargs: more ZoneEnv options.
        base: a factory ``(num_envs, max_steps=..., seed=...) -> env`` with ``colors`` and an
            ``"inside"`` key, instead of ZoneEnv (tests).

    Returns:
        The ``TransformedEnv``.
    """
    from torchrl.envs import TransformedEnv

    from ..envs import ZoneEnv
    from ..transforms.reach_avoid import ReachAvoidTransform

    if base is None:
        env = ZoneEnv([num_envs], goal=None, max_steps=max_steps, seed=seed, **(env_kwargs or {}))
    else:
        env = base(num_envs, max_steps=max_steps, seed=seed)
    return TransformedEnv(env, ReachAvoidTransform(env.colors, sampler, max_len=max_len, seed=seed + 1))


@torch.no_grad()
def deepltl_in_distribution_success(actor, *, curriculum: str = "zones", stage: int = -1, episodes: int = 200,
                                    seed: int = 12345, max_steps: int = 1000, max_len: int = 8,
                                    deterministic: bool = True, env_kwargs: dict | None = None, base=None) -> dict:
    """Success on fresh tasks of a curriculum stage: one episode each, on a fresh layout, until the
    sequence is completed or violated or ``max_steps`` pass (a time-out is a failure).

    Args:
        actor: the policy (reads the observation and ``"ra_sets"`` / ``"ra_len"``, writes ``"action"``).
        curriculum: the curriculum's name (:data:`CURRICULA`); stage: its stage (``-1``: the last).
        episodes: episodes (each its own task); seed: seed of layouts and tasks.
        deterministic: act with the Gaussian's mean (else sample).

    Returns:
        ``{"success_rate", "violation_rate", "timeout_rate", "episodes", "mean_steps_to_success",
        "seed", "stage", "deterministic"}``.
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

    probe = base(1, max_steps=None, seed=0) if base is not None else None
    props = probe.colors if probe is not None else None
    if props is None:
        from ..envs.zones import ZONE_COLORS

        props = tuple((env_kwargs or {}).get("colors", ZONE_COLORS))
    cur = make_curriculum(curriculum, props, seed + 2)
    cur.stage = stage % len(cur.stages)
    env = make_deepltl_env(episodes, sampler=cur, max_steps=None, seed=seed, max_len=max_len, env_kwargs=env_kwargs,
                           base=base)
    outcome, steps = torch.zeros(episodes), torch.zeros(episodes)
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    td = env.reset()
    with set_exploration_type(mode), torch.random.fork_rng(devices=[]):
        for t in range(max_steps):
            td = env.step(actor(td))
            r = td["next", "reward"].reshape(-1)
            new = (outcome == 0) & (r != 0)
            outcome[new] = r[new]
            steps[new] = t + 1
            if bool((outcome != 0).all()):
                break
            td = step_mdp(td)
    ok = outcome > 0
    return {"success_rate": float(ok.float().mean()), "violation_rate": float((outcome < 0).float().mean()),
            "timeout_rate": float((outcome == 0).float().mean()), "episodes": episodes,
            "mean_steps_to_success": float(steps[ok].mean()) if ok.any() else float("nan"), "seed": seed,
            "stage": cur.stage, "deterministic": deterministic}


class DeepLTLPolicy:
    """A loaded DeepLTL policy: the TorchRL actor-critic, what it was trained with (``meta``) and its
    manifest (``frames``, ``status``, ``in_distribution_success``, ...; empty if none)."""

    def __init__(self, actor_value, meta: dict, manifest: dict | None = None):
        self.actor_value, self.meta, self.manifest = actor_value, meta, manifest or {}
        self.actor = actor_value.get_policy_operator()
        self.critic = actor_value.get_value_operator()

    @property
    def props(self) -> tuple[str, ...]:
        return tuple(self.meta["props"])

    @property
    def alphabet(self) -> tuple[frozenset, ...]:
        """The letters of the sequence encoding (token ``3 + k`` is letter ``k``)."""
        return tuple(frozenset(a) for a in self.meta["alphabet"])


def _build(meta: dict):
    from torchrl.data import Bounded

    from ..modules.deepltl import make_deepltl_modules

    spec = Bounded(-1.0, 1.0, shape=(meta["action_dim"],))
    av, _, _ = make_deepltl_modules(meta["obs_dim"], meta["vocab_size"], spec)
    return av


def save_deepltl(folder: str | Path, actor_value, meta: dict, manifest: dict) -> Path:
    """Writes ``policy.pt`` (weights and ``meta``) and ``manifest.json`` into ``folder``, atomically
    (:func:`~torchrl_stl.baselines.policy_files.save_policy`)."""
    return save_policy(folder, actor_value, meta, manifest)


def load_deepltl(folder: str | Path) -> DeepLTLPolicy:
    """Loads a policy folder written by :func:`save_deepltl` (or a run folder holding ``deepltl/``).

    Raises:
        ValueError: one line, if the folder has no policy, the file does not match its networks,
            or its bytes differ from its manifest's SHA-256.
    """
    av, meta, manifest = load_policy(folder, _build, run_subfolder="deepltl", name="a DeepLTL")
    return DeepLTLPolicy(av, meta, manifest)


class DeepLTLTraining:
    """The state of one DeepLTL training run: env, curriculum, networks, optimiser, counters, RNGs
    and (once :meth:`ppo` built it) the collector whose episodes in progress a checkpoint keeps.

    Args:
        cfg: the training settings (a :class:`~torchrl_stl.recipes.configs.DeepLTLConfig`).
        base: an env factory in place of ZoneEnv (see :func:`make_deepltl_env`), or ``None``.
    """

    def __init__(self, cfg, base=None):
        from ..modules.deepltl import make_deepltl_modules

        self.cfg, self.base = cfg, base
        self.curriculum = None
        self.env = make_deepltl_env(cfg.num_envs, sampler=None, max_steps=cfg.max_steps, seed=cfg.seed,
                                    max_len=cfg.max_len, env_kwargs=cfg.env, base=base)
        self.low, self.transform = self.env.base_env, self.env.transform
        self.curriculum = make_curriculum(cfg.curriculum, self.low.colors, cfg.seed + 2)
        self.transform.sampler = self.curriculum
        self.meta = {"props": list(self.low.colors), "alphabet": [sorted(a) for a in self.transform.alphabet],
                     "max_len": cfg.max_len, "vocab_size": self.transform.vocab_size, "obs_dim": self.low.obs_dim,
                     "action_dim": self.low.action_spec.shape[-1], "env": dict(cfg.env),
                     "curriculum": cfg.curriculum}
        self.av, self.actor, self.critic = make_deepltl_modules(self.low.obs_dim, self.transform.vocab_size,
                                                                self.low.action_spec_unbatched)
        self.optim = torch.optim.Adam(self.av.parameters(), lr=cfg.lr, eps=cfg.adam_eps)
        self.frames_per_batch = cfg.num_envs * cfg.rollout
        self.n_batches = max(1, -(-cfg.total_frames // self.frames_per_batch))
        self.state = {"batch": 0, "frames": 0, "wall_s": 0.0, "history": []}
        self.collector = None
        self._pending = None  # what load_state_dict read and ppo restores once the collector exists

    def state_dict(self) -> dict:
        """The networks, the optimiser, the counters, the RNG states (torch's, the env's, the
        sampler's), the curriculum, the transform's tasks and the collector's current tensordict."""
        return {"model": self.av.state_dict(), "optim": self.optim.state_dict(), "state": self.state,
                "rng": {"torch": torch.get_rng_state(), "env": self.low.rng.get_state(),
                        "sampler": self.transform.rng.get_state()},
                "curriculum": self.curriculum.state_dict(), "tasks": list(self.transform.tasks),
                "carrier": _carrier(self.collector).clone()}

    def load_state_dict(self, ck: dict) -> None:
        """Restores what :meth:`state_dict` gave: the networks, the optimiser and the counters now;
        the generators and the episodes in progress in :meth:`ppo`, after the collector's first reset."""
        self.av.load_state_dict(ck["model"])
        self.optim.load_state_dict(ck["optim"])
        self.state = ck["state"]
        self._pending = ck

    def _attach(self) -> None:
        ck, self._pending = self._pending, None
        if ck is None:
            return
        self.transform.tasks[:] = []
        self.transform._task_ids.clear()
        self.transform.intern(ck["tasks"])
        self.curriculum.load_state_dict(ck["curriculum"])
        torch.set_rng_state(ck["rng"]["torch"])
        self.low.rng.set_state(ck["rng"]["env"])
        self.transform.rng.set_state(ck["rng"]["sampler"])
        _carrier(self.collector).update(ck["carrier"])

    def evaluate(self, n: int) -> dict:
        """:func:`deepltl_in_distribution_success` of the deterministic policy on ``n`` fresh tasks."""
        cfg = self.cfg
        self.av.eval()
        res = deepltl_in_distribution_success(self.actor, curriculum=cfg.curriculum, episodes=n,
                                              seed=1_000_003 + self.state["batch"], max_steps=cfg.max_steps,
                                              max_len=cfg.max_len, env_kwargs=cfg.env, base=self.base)
        self.av.train()
        return res

    def ppo(self):
        """TorchRL's PPO pieces for the rest of the budget (at least a batch): ``(collector, gae, loss)``.

        The collector is kept (``self.collector``, which :meth:`state_dict` reads), and a loaded
        checkpoint's generators and episodes in progress are restored once it exists. The time limit
        is terminal (no bootstrapping, as the original); the value head alone gives the critic's
        gradients (the actor writes the trunk's output).
        """
        from torchrl.collectors import Collector
        from torchrl.objectives import ClipPPOLoss
        from torchrl.objectives.value import GAE

        cfg = self.cfg
        left = max(self.n_batches - self.state["batch"], 1)
        self.collector = Collector(self.env, self.actor, frames_per_batch=self.frames_per_batch,
                                   total_frames=left * self.frames_per_batch, auto_register_policy_transforms=False)
        self._attach()
        gae = GAE(gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=self.critic, average_gae=False,
                  deactivate_vmap=True)  # the GRU reads packed sequences, which vmap cannot batch
        gae.set_keys(terminated="done")  # a time-out is terminal (no bootstrapping), as the original
        loss_fn = ClipPPOLoss(self.actor, self.av.get_value_head(), clip_epsilon=cfg.clip,
                              entropy_coeff=cfg.entropy / self.meta["action_dim"], critic_coeff=cfg.critic_coeff,
                              loss_critic_type="l2", normalize_advantage=cfg.normalize_advantage, clip_value=True)
        return self.collector, gae, loss_fn

    def summary(self, final_eval: dict | None) -> dict:
        """What the policy's manifest says of the run: frames, batches, wall time, status, the
        curriculum's stage and the in-distribution success (``final_eval``'s, else the last evaluation's)."""
        st = self.state
        last = next((r for r in reversed(st["history"]) if "eval_success" in r), {})
        return {"frames": st["frames"], "batches": st["batch"], "training_wall_s": st["wall_s"],
                "status": st.get("stopped") or "in progress", "curriculum_stage": self.curriculum.stage,
                "in_distribution_success": final_eval["success_rate"] if final_eval else last.get("eval_success"),
                "in_distribution_eval": final_eval or {k: v for k, v in last.items() if k.startswith("eval_")}}

    def record(self, data, stats, t_update: float) -> dict:
        """Counts the batch, moves the curriculum on the per-task success of the episodes that
        ended in it, and returns its history row."""
        nxt, st = data["next"], self.state
        done = nxt["done"].reshape(-1)
        won = (nxt["reward"].reshape(-1) > 0) & done
        tasks = data["ra_task"].reshape(-1)[done].tolist()
        per: dict[int, list] = {}
        for t, w in zip(tasks, won[done].tolist()):
            per.setdefault(t, []).append(w)
        success = {self.transform.tasks[t]: sum(v) / len(v) for t, v in per.items()}
        stage = self.curriculum.stage
        self.curriculum.update(success)
        ended = int(done.sum())
        st["batch"] += 1
        st["frames"] += data.numel()
        return {"batch": st["batch"], "frames": st["frames"], "wall_s": round(st["wall_s"], 2),
                "stage": stage, "next_stage": self.curriculum.stage, "episodes_ended": ended,
                "train_success": int(won.sum()) / max(ended, 1),
                "train_violation": int(((nxt["reward"].reshape(-1) < 0) & done).sum()) / max(ended, 1),
                "loss_objective": float(stats["loss_objective"]), "loss_critic": float(stats["loss_critic"]),
                "entropy": float(stats["entropy"]), "update_s": round(time.perf_counter() - t_update, 2)}


def _carrier(collector):
    """The collector's current tensordict (the root of the next step: the episodes in progress)."""
    td = getattr(collector, "_carrier", None)
    if td is None:
        raise RuntimeError("this TorchRL Collector keeps no _carrier tensordict; resuming needs it")
    return td
