"""Recipe: train the LTL2Action baseline (a formula-conditioned policy) with TorchRL's PPO pieces.

ZoneEnv (no goal) wrapped in :class:`~torchrl_stl.transforms.LTLProgressionTransform` with
LTL2Action's sampler (``!a U b`` and ``!c U (d & (!a U b))`` over distinct colours); reward +1 / -1
when the formula becomes true / false (terminal), 0 otherwise; the time limit is treated as
terminal too (no bootstrapping, as the original). PPO with the original's hyper-parameters
(:class:`LTL2ActionConfig`). Checkpoints every few batches into the run folder and resumes after
a kill; the policy is written with its manifest to ``OUT/ltl2action/`` at every checkpoint.

    torchrl-stl train-ltl2action --config configs/ltl2action.json --out runs/ltl2action            # full run
    torchrl-stl train-ltl2action --config configs/ltl2action.json --out runs/ltl2action --resume   # continue
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from ..configs import option

__all__ = [
    "LTL2ActionConfig",
    "LTL2ActionPolicy",
    "in_distribution_success",
    "load_ltl2action",
    "make_ltl_env",
    "save_ltl2action",
    "train_ltl2action",
]

log = logging.getLogger(__name__)

POLICY_FILE, MANIFEST_FILE = "policy.pt", "manifest.json"


@dataclass
class LTL2ActionConfig:
    """LTL2Action training configuration (defaults: the original's PPO setting).

    Attributes:
        num_envs: parallel ZoneEnvs (``frames_per_batch = num_envs * rollout``; the original:
            16 processes x 4096 = 65,536 frames per update).
        rollout: steps per env per batch.
        total_frames: environment steps (the original: about 22 M).
        max_steps: episode time limit (the original: 1000), treated as terminal.
        gamma: discount (0.998).
        lmbda: GAE lambda (0.95).
        lr: Adam learning rate (3e-4, constant).
        epochs: PPO epochs per batch (10).
        minibatch: PPO minibatch size (2048; at most a batch, ``num_envs * rollout``).
        clip: PPO clip epsilon, also for the value (0.2).
        entropy: entropy bonus coefficient (0.003).
        critic_coeff: value loss weight (0.5).
        max_grad_norm: gradient clipping (0.5).
        normalize_advantage: normalise advantages per minibatch (the original: no).
        max_std: upper bound of the policy's std (``None``: the original's unbounded softplus; see
            :class:`~torchrl_stl.modules.ltl2action.GaussianHead`).
        encoder: ``"rgcn"`` (the original's default) or ``"gru"`` (the ablation).
        impl: the RGCN implementation (``"scatter"`` or ``"dense"``; same function).
        max_nodes: padding length of the formula trees.
        max_props: proposition slots of the fixed vocabulary (13, as the original's 22 columns).
        eval_every: batches between in-distribution evaluations (0: only at the end).
        eval_formulas: fresh sampler formulas (one episode each) per evaluation.
        final_eval_formulas: formulas of the evaluation written into the manifest.
        checkpoint_every: batches between checkpoints (and policy exports; ``>= 1``, and always at the end).
        seed: seed of env, sampler and networks.
        threads: torch intra-op threads.
        sampler: the task sampler (:data:`~torchrl_stl.ltl.SAMPLERS`): ``"until"`` (the original's
            ``!a U b`` / ``!c U (d & (!a U b))``) or ``"reach"`` (``F p``, one proposition).
        env: extra ZoneEnv keyword arguments (``num_bins``, ``yaw_model``, ...).
    """

    num_envs: int = 256
    rollout: int = 256
    total_frames: int = option(22_000_000)
    max_steps: int = 1000
    gamma: float = 0.998
    lmbda: float = 0.95
    lr: float = 3e-4
    epochs: int = 10
    minibatch: int = 2048
    clip: float = 0.2
    entropy: float = 0.003
    critic_coeff: float = 0.5
    max_grad_norm: float = 0.5
    normalize_advantage: bool = False
    max_std: float | None = None
    encoder: str = "rgcn"
    impl: str = "scatter"
    max_nodes: int = 32
    max_props: int = 13
    eval_every: int = 10
    eval_formulas: int = 200
    final_eval_formulas: int = 200
    checkpoint_every: int = 2
    seed: int = option(0)
    threads: int = 1
    sampler: str = "until"
    env: dict = field(default_factory=dict)


def load_config(path: str | None, **overrides) -> LTL2ActionConfig:
    """A config from a JSON file (any subset of fields) plus non-``None`` keyword overrides."""
    from .common import config_from_json

    return config_from_json(LTL2ActionConfig, path, **overrides)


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
    """Writes ``policy.pt`` (weights and ``meta``) and ``manifest.json`` into ``folder``."""
    from ..modules.skills import git_commit

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / (POLICY_FILE + ".tmp")
    torch.save({"state_dict": actor_value.state_dict(), "meta": meta}, tmp)
    tmp.replace(folder / POLICY_FILE)
    man = {**manifest, "git_commit": git_commit(), "meta": meta}
    (folder / MANIFEST_FILE).write_text(json.dumps(man, indent=2) + "\n")
    return folder


def load_ltl2action(folder: str | Path) -> LTL2ActionPolicy:
    """Loads a policy folder written by :func:`save_ltl2action` (or a run folder holding ``ltl2action/``).

    Raises:
        ValueError: one line, if the folder has no policy or the file does not match its networks.
    """
    folder = Path(folder)
    if (folder / "ltl2action" / POLICY_FILE).exists() and not (folder / POLICY_FILE).exists():
        folder = folder / "ltl2action"
    path = folder / POLICY_FILE
    if not path.is_file():
        raise ValueError(f"{folder}: no LTL2Action policy ({POLICY_FILE} missing)")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
        av = _build(ck["meta"])
        av.load_state_dict(ck["state_dict"])
    except Exception as e:  # a corrupt or foreign file: one line
        raise ValueError(f"{path}: not an LTL2Action policy of this version ({type(e).__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else ''})") from None
    av.eval()
    man_path = folder / MANIFEST_FILE
    manifest = json.loads(man_path.read_text()) if man_path.is_file() else {}
    return LTL2ActionPolicy(av, ck["meta"], manifest)


# Fields a resumed run must keep (the rest, such as total_frames or eval_every, may change).
_RESUME_FIXED = ("num_envs", "rollout", "max_steps", "gamma", "lmbda", "lr", "epochs", "minibatch", "clip",
                 "entropy", "critic_coeff", "max_grad_norm", "normalize_advantage", "max_std", "encoder",
                 "max_nodes", "max_props", "seed", "sampler", "env")


class _Run:
    """The state of one training run: env, networks, optimiser, counters, and how they are saved."""

    def __init__(self, cfg: LTL2ActionConfig, out: Path, base, command: str):
        from ..modules.ltl2action import make_ltl2action_modules

        self.cfg, self.out, self.base, self.command = cfg, out, base, command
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
        self.ckpt = out / "checkpoint.pt"

    def load(self) -> None:
        if not self.ckpt.exists():
            log.info("no checkpoint in %s; starting fresh", self.out)
            return
        ck = torch.load(self.ckpt, map_location="cpu", weights_only=False)
        saved = {**dataclasses.asdict(LTL2ActionConfig()), **ck.get("config", {})}  # older files lack new fields
        changed = sorted(k for k in _RESUME_FIXED if saved[k] != getattr(self.cfg, k))
        if changed:
            raise ValueError(f"{self.ckpt}: trained with other settings ("
                             + ", ".join(f"{k}={saved[k]!r}, now {getattr(self.cfg, k)!r}" for k in changed)
                             + "); use a new --out or the run's own config")
        self.av.load_state_dict(ck["model"])
        self.optim.load_state_dict(ck["optim"])
        self.state = ck["state"]
        torch.set_rng_state(ck["rng"]["torch"])
        self.low.rng.set_state(ck["rng"]["env"])
        self.transform.rng.set_state(ck["rng"]["sampler"])
        log.info("resumed from %s at batch %d (%d frames)", self.ckpt, self.state["batch"], self.state["frames"])

    def evaluate(self, n: int) -> dict:
        cfg = self.cfg
        self.av.eval()
        res = in_distribution_success(self.actor, formulas=n, seed=1_000_003 + self.state["batch"],
                                      max_steps=cfg.max_steps, max_nodes=cfg.max_nodes, max_props=cfg.max_props,
                                      env_kwargs=cfg.env, sampler=cfg.sampler, base=self.base)
        self.av.train()
        return res

    def save(self, final_eval: dict | None) -> None:
        """Checkpoint, history.csv and the exported policy with its manifest."""
        tmp = self.ckpt.with_suffix(".tmp")
        torch.save({"model": self.av.state_dict(), "optim": self.optim.state_dict(), "state": self.state,
                    "rng": {"torch": torch.get_rng_state(), "env": self.low.rng.get_state(),
                            "sampler": self.transform.rng.get_state()},
                    "config": dataclasses.asdict(self.cfg)}, tmp)
        tmp.replace(self.ckpt)
        rows = self.state["history"]
        with open(self.out / "history.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=sorted({k for r in rows for k in r}))
            w.writeheader()
            w.writerows(rows)
        last = next((r for r in reversed(rows) if "eval_success" in r), {})
        st = self.state
        manifest = {
            "recipe": "torchrl_stl.recipes.train_ltl2action", "command": self.command,
            "training_config": dataclasses.asdict(self.cfg), "frames": st["frames"], "batches": st["batch"],
            "training_wall_s": st["wall_s"], "status": st.get("stopped") or "in progress",
            "in_distribution_success": final_eval["success_rate"] if final_eval else last.get("eval_success"),
            "in_distribution_eval": final_eval or {k: v for k, v in last.items() if k.startswith("eval_")},
        }
        save_ltl2action(self.out / "ltl2action", self.av, self.meta, manifest)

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


def train_ltl2action(cfg: LTL2ActionConfig, out: str | Path, *, resume: bool = False, progress: bool = True,
                     command: str | None = None, base=None) -> dict:
    """Trains the policy; returns the last history row. Writes to ``out``: ``checkpoint.pt``
    (resumable), ``history.csv``, ``ltl2action/`` (``policy.pt`` + ``manifest.json``).

    ``base`` replaces ZoneEnv by another env factory (see :func:`make_ltl_env`; tests). The caller
    sets torch's thread count (the CLI: ``cfg.threads``).

    Raises:
        OptionError: settings no run can train with (a minibatch larger than a batch, no epoch,
            ``checkpoint_every < 1``: :func:`~torchrl_stl.recipes.skill_training.check_ppo_settings`),
            before anything is written.
        RunLockError: another live run is writing ``out``.
        ValueError: ``resume`` with a checkpoint of other settings.
    """
    from torchrl.collectors import Collector
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    from ..progress import progress_bar
    from .runlock import RunLock
    from .skill_training import check_ppo_settings, ppo_epochs

    check_ppo_settings(cfg)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    with RunLock(out, command="train-ltl2action", note=log.warning):
        run = _Run(cfg, out, base, command or "train_ltl2action (Python)")
        if resume:
            run.load()
        st = run.state
        if run.n_batches - st["batch"] <= 0:
            st["stopped"] = st.get("stopped") or f"budget of {cfg.total_frames} frames reached"
            st["final_eval"] = run.evaluate(cfg.final_eval_formulas)
            run.save(st["final_eval"])
            return {"frames": st["frames"], "in_distribution_success": st["final_eval"]["success_rate"]}
        st.pop("stopped", None)
        collector = Collector(run.env, run.actor, frames_per_batch=run.frames_per_batch,
                              total_frames=(run.n_batches - st["batch"]) * run.frames_per_batch,
                              auto_register_policy_transforms=False)
        gae = GAE(gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=run.critic, average_gae=False,
                  deactivate_vmap=True)  # the encoder de-duplicates trees (torch.unique), which vmap cannot batch
        gae.set_keys(terminated="done")  # a time-out is terminal (no bootstrapping), as the original
        # The loss runs the actor first and the critic on the same tensordict: the value head alone
        # reads the trunk's output the actor wrote, so the trunk runs once per minibatch (the same
        # gradients as the full critic, tests/test_ltl2action.py; about 30% faster).
        loss_fn = ClipPPOLoss(run.actor, run.av.get_value_head(), clip_epsilon=cfg.clip, entropy_coeff=cfg.entropy,
                              critic_coeff=cfg.critic_coeff, loss_critic_type="l2",
                              normalize_advantage=cfg.normalize_advantage, clip_value=True)
        bar = progress_bar(total=run.n_batches, initial=st["batch"], desc="ltl2action", unit="batch", disable=not progress,
                   dynamic_ncols=True, mininterval=10)
        t_start = time.perf_counter() - st["wall_s"]
        for data in collector:
            t_update = time.perf_counter()
            with torch.no_grad():
                gae(data)
            stats = ppo_epochs(data.reshape(-1), loss_fn, run.optim, run.av.parameters(), cfg)
            st["wall_s"] = time.perf_counter() - t_start
            row = run.record(data, stats, t_update)
            final = st["batch"] >= run.n_batches
            if cfg.eval_every and st["batch"] % cfg.eval_every == 0 and not final:
                ev = run.evaluate(cfg.eval_formulas)
                row.update(eval_success=ev["success_rate"], eval_violation=ev["violation_rate"],
                           eval_timeout=ev["timeout_rate"])
            st["history"].append(row)
            bar.set_postfix(train_sr=f"{row['train_success']:.2f}", fps=f"{st['frames'] / st['wall_s']:.0f}")
            bar.update(1)
            log.info("batch %d frames %d: %s", st["batch"], st["frames"], row)
            if final:
                st["stopped"] = f"budget of {cfg.total_frames} frames reached"
                st["final_eval"] = run.evaluate(cfg.final_eval_formulas)
            if st["batch"] % cfg.checkpoint_every == 0 or final:
                run.save(st.get("final_eval") if final else None)
            if final:
                break
        bar.close()
        collector.shutdown()
        return st["history"][-1] | ({"in_distribution_success": st["final_eval"]["success_rate"]}
                                    if "final_eval" in st else {})
