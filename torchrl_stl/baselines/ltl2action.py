"""The LTL2Action baseline's pieces: its env, its policy files, its evaluation and one training run's state.

:func:`make_ltl_env` is ZoneEnv (no goal) with an :class:`~torchrl_stl.transforms.LTLProgressionTransform`;
a policy folder holds ``policy.pt`` (weights and what they were trained with) and ``manifest.json``
(:func:`save_ltl2action`, :func:`load_ltl2action`, :class:`LTL2ActionPolicy`);
:func:`in_distribution_success` scores a policy on fresh formulas of its training sampler; and
:class:`LTL2ActionTraining` is what :func:`~torchrl_stl.recipes.train_ltl2action.train_ltl2action`
trains and checkpoints: the env, the networks, Adam, the counters and the RNGs.
"""

from __future__ import annotations

import time
from pathlib import Path

import torch

from .policy_files import MANIFEST_FILE, POLICY_FILE, load_policy, save_policy

__all__ = ["LTL2ActionPolicy", "LTL2ActionTraining", "in_distribution_success", "load_ltl2action", "make_ltl_env",
           "save_ltl2action", "POLICY_FILE", "MANIFEST_FILE"]



def make_ltl_env(num_envs: int, *, sampler=True, max_steps: int | None = 1000, seed: int = 0, max_nodes: int = 32,
                 max_props: int = 13, progression: str = "on", env_kwargs: dict | None = None, base=None):
    """ZoneEnv ``[num_envs]`` (no goal) with an :class:`~torchrl_stl.transforms.LTLProgressionTransform`.

    Args:
        num_envs: batch size.
        sampler: ``True`` (LTL2Action's :class:`~torchrl_stl.ltl.UntilSampler` over the colours),
            a name of :data:`~torchrl_stl.ltl.SAMPLERS`, a sampler callable, or ``None`` (formulas
            given with ``transform.set_formulas``).
        base: a factory ``(num_envs, max_steps=..., seed=...) -> env`` with ``colors`` and an
            ``"inside"`` key, instead of ZoneEnv (tests).
        max_steps: time limit; seed: seed of layouts and formulas; env_kwargs: more ZoneEnv options.
        max_nodes, max_props, progression: the transform's.

    Returns:
        The ``TransformedEnv``.
    """
    from torchrl.envs import TransformedEnv

    from ..envs import ZoneEnv
    from ..ltl import SAMPLERS, UntilSampler
    from ..transforms.ltl_progression import LTLProgressionTransform

    if base is None:
        base = ZoneEnv([num_envs], goal=None, max_steps=max_steps, seed=seed, **(env_kwargs or {}))
    else:
        base = base(num_envs, max_steps=max_steps, seed=seed)
    if sampler is True:
        sampler = UntilSampler(base.colors)
    elif isinstance(sampler, str):
        if sampler not in SAMPLERS:
            raise ValueError(f"unknown sampler {sampler!r}; choose from {', '.join(SAMPLERS)}")
        sampler = SAMPLERS[sampler](base.colors)
    t = LTLProgressionTransform(base.colors, sampler, max_nodes=max_nodes, max_props=max_props,
                                progression=progression, seed=seed + 1)
    return TransformedEnv(base, t)


@torch.no_grad()
def in_distribution_success(actor, *, formulas: int = 200, seed: int = 12345, max_steps: int = 1000,
                            deterministic: bool = True, max_nodes: int = 32, max_props: int = 13,
                            env_kwargs: dict | None = None, sampler=True, base=None) -> dict:
    """Success rate on fresh formulas from the training sampler: one episode each, on a fresh
    layout, until the formula is decided or ``max_steps`` pass (a time-out is a failure).

    Args:
        actor: the policy (reads the observation and the ``ltl_*`` tree keys, writes ``"action"``).
        formulas: episodes (each its own formula); seed: seed of layouts and formulas.
        deterministic: act with the Gaussian's mean (else sample).

    Returns:
        ``{"success_rate", "violation_rate", "timeout_rate", "episodes", "mean_steps_to_success", "seed"}``.
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

    env = make_ltl_env(formulas, sampler=sampler, max_steps=None, seed=seed, max_nodes=max_nodes,
                       max_props=max_props, env_kwargs=env_kwargs, base=base)
    outcome = torch.zeros(formulas)  # +1 / -1 at the first decision, 0 = not yet
    steps = torch.zeros(formulas)
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    td = env.reset()
    with set_exploration_type(mode):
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
            "timeout_rate": float((outcome == 0).float().mean()), "episodes": formulas,
            "mean_steps_to_success": float(steps[ok].mean()) if ok.any() else float("nan"), "seed": seed,
            "deterministic": deterministic}


class LTL2ActionPolicy:
    """A loaded LTL2Action policy: the TorchRL actor, what it was trained with (``meta``) and its
    manifest (``frames``, ``status``, ``in_distribution_success``, ...; empty if none)."""

    def __init__(self, actor_value, meta: dict, manifest: dict | None = None):
        self.actor_value, self.meta, self.manifest = actor_value, meta, manifest or {}
        self.actor = actor_value.get_policy_operator()
        self.critic = actor_value.get_value_operator()

    @property
    def props(self) -> tuple[str, ...]:
        return tuple(self.meta["props"])


def _build(meta: dict):
    from torchrl.data import Bounded

    from ..ltl import LTLVocabulary
    from ..modules.ltl2action import make_ltl2action_modules

    vocab = LTLVocabulary(meta["props"], max_props=meta["max_props"])
    spec = Bounded(-1.0, 1.0, shape=(meta["action_dim"],))
    av, _, _ = make_ltl2action_modules(meta["obs_dim"], vocab.size, spec, encoder=meta["encoder"], impl=meta["impl"],
                                    max_std=meta.get("max_std"))
    return av


def save_ltl2action(folder: str | Path, actor_value, meta: dict, manifest: dict) -> Path:
    """Writes ``policy.pt`` (weights and ``meta``) and ``manifest.json`` into ``folder``, atomically
    (:func:`~torchrl_stl.baselines.policy_files.save_policy`)."""
    return save_policy(folder, actor_value, meta, manifest)


def load_ltl2action(folder: str | Path) -> LTL2ActionPolicy:
    """Loads a policy folder written by :func:`save_ltl2action` (or a run folder holding ``ltl2action/``).

    Raises:
        ValueError: one line, if the folder has no policy, the file does not match its networks,
            or its bytes differ from its manifest's SHA-256.
    """
    av, meta, manifest = load_policy(folder, _build, run_subfolder="ltl2action", name="an LTL2Action")
    return LTL2ActionPolicy(av, meta, manifest)


class LTL2ActionTraining:
    """The state of one LTL2Action training run: env, networks, optimiser, counters and RNGs.

    Args:
        cfg: the training settings (a :class:`~torchrl_stl.recipes.train_ltl2action.LTL2ActionConfig`).
        base: an env factory in place of ZoneEnv (see :func:`make_ltl_env`), or ``None``.
    """

    def __init__(self, cfg, base=None):
        from ..modules.ltl2action import make_ltl2action_modules

        self.cfg, self.base = cfg, base
        self.env = make_ltl_env(cfg.num_envs, sampler=cfg.sampler, max_steps=cfg.max_steps, seed=cfg.seed,
                                max_nodes=cfg.max_nodes, max_props=cfg.max_props, env_kwargs=cfg.env, base=base)
        low, self.transform = self.env.base_env, self.env.transform
        self.low = low
        self.meta = {"props": list(low.colors), "max_props": cfg.max_props, "max_nodes": cfg.max_nodes,
                     "obs_dim": low.obs_dim, "action_dim": low.action_spec.shape[-1], "encoder": cfg.encoder,
                     "impl": cfg.impl, "env": dict(cfg.env), "sampler": cfg.sampler, "max_std": cfg.max_std}
        self.av, self.actor, self.critic = make_ltl2action_modules(
            low.obs_dim, self.transform.vocab.size, low.action_spec_unbatched, encoder=cfg.encoder, impl=cfg.impl,
            max_std=cfg.max_std)
        self.optim = torch.optim.Adam(self.av.parameters(), lr=cfg.lr)
        self.frames_per_batch = cfg.num_envs * cfg.rollout
        self.n_batches = max(1, -(-cfg.total_frames // self.frames_per_batch))
        self.state = {"batch": 0, "frames": 0, "wall_s": 0.0, "history": []}

    def state_dict(self) -> dict:
        """The networks, the optimiser, the counters and the RNG states (torch's, the env's, the sampler's)."""
        return {"model": self.av.state_dict(), "optim": self.optim.state_dict(), "state": self.state,
                "rng": {"torch": torch.get_rng_state(), "env": self.low.rng.get_state(),
                        "sampler": self.transform.rng.get_state()}}

    def load_state_dict(self, ck: dict) -> None:
        """Restores what :meth:`state_dict` gave (and the global torch RNG)."""
        self.av.load_state_dict(ck["model"])
        self.optim.load_state_dict(ck["optim"])
        self.state = ck["state"]
        torch.set_rng_state(ck["rng"]["torch"])
        self.low.rng.set_state(ck["rng"]["env"])
        self.transform.rng.set_state(ck["rng"]["sampler"])

    def evaluate(self, n: int) -> dict:
        """:func:`in_distribution_success` of the deterministic policy on ``n`` fresh formulas."""
        cfg = self.cfg
        self.av.eval()
        res = in_distribution_success(self.actor, formulas=n, seed=1_000_003 + self.state["batch"],
                                      max_steps=cfg.max_steps, max_nodes=cfg.max_nodes, max_props=cfg.max_props,
                                      env_kwargs=cfg.env, sampler=cfg.sampler, base=self.base)
        self.av.train()
        return res

    def ppo(self):
        """TorchRL's PPO pieces for the rest of the budget: ``(collector, gae, loss)``.

        The time limit is terminal (no bootstrapping, as the original). The loss runs the actor
        first and the critic on the same tensordict: the value head alone reads the trunk's output
        the actor wrote, so the trunk runs once per minibatch (the same gradients as the full critic).
        """
        from torchrl.collectors import Collector
        from torchrl.objectives import ClipPPOLoss
        from torchrl.objectives.value import GAE

        cfg = self.cfg
        collector = Collector(self.env, self.actor, frames_per_batch=self.frames_per_batch,
                              total_frames=(self.n_batches - self.state["batch"]) * self.frames_per_batch,
                              auto_register_policy_transforms=False)
        gae = GAE(gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=self.critic, average_gae=False,
                  deactivate_vmap=True)  # the encoder de-duplicates trees (torch.unique), which vmap cannot batch
        gae.set_keys(terminated="done")  # a time-out is terminal (no bootstrapping), as the original
        loss_fn = ClipPPOLoss(self.actor, self.av.get_value_head(), clip_epsilon=cfg.clip, entropy_coeff=cfg.entropy,
                              critic_coeff=cfg.critic_coeff, loss_critic_type="l2",
                              normalize_advantage=cfg.normalize_advantage, clip_value=True)
        return collector, gae, loss_fn

    def summary(self, final_eval: dict | None) -> dict:
        """What the policy's manifest says of the run: frames, batches, wall time, status and the
        in-distribution success (``final_eval``'s, else the last evaluation's)."""
        st = self.state
        last = next((r for r in reversed(st["history"]) if "eval_success" in r), {})
        return {"frames": st["frames"], "batches": st["batch"], "training_wall_s": st["wall_s"],
                "status": st.get("stopped") or "in progress",
                "in_distribution_success": final_eval["success_rate"] if final_eval else last.get("eval_success"),
                "in_distribution_eval": final_eval or {k: v for k, v in last.items() if k.startswith("eval_")}}

    def record(self, data, stats, t_update: float) -> dict:
        """Counts the batch and returns its history row (training outcomes, losses, timings)."""
        nxt, st = data["next"], self.state
        ended = int(nxt["done"].sum())
        st["batch"] += 1
        st["frames"] += data.numel()
        return {"batch": st["batch"], "frames": st["frames"], "wall_s": round(st["wall_s"], 2),
                "episodes_ended": ended, "train_success": int((nxt["reward"] > 0).sum()) / max(ended, 1),
                "train_violation": int((nxt["reward"] < 0).sum()) / max(ended, 1),
                "loss_objective": float(stats["loss_objective"]), "loss_critic": float(stats["loss_critic"]),
                "entropy": float(stats["entropy"]), "update_s": round(time.perf_counter() - t_update, 2),
                "formulas_seen": len(self.transform.table)}
