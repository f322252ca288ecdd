"""Recipe: train the DeepLTL baseline (a policy conditioned on reach-avoid sequences) with TorchRL's PPO pieces.

ZoneEnv (no goal) wrapped in :class:`~torchrl_stl.transforms.reach_avoid.ReachAvoidTransform`,
whose sequences come from DeepLTL's curriculum (:func:`~torchrl_stl.ltl.curriculum.zones_curriculum`);
reward +1 when the last step is reached, -1 with termination on an avoided assignment, 0
otherwise; the time limit is treated as terminal (no bootstrapping, as the original). After every
batch the per-task success of the episodes that ended in it moves the curriculum on. PPO with the
original's zones hyper-parameters (:class:`DeepLTLConfig`, ``configs/deepltl.json``), collected with
TorchRL's ``Collector``, advantages by ``GAE``, the loss ``ClipPPOLoss``.

Checkpoints every ``checkpoint_every`` batches into the run folder hold everything the run depends
on: the networks, the optimiser, the curriculum (stage, success tables, generator), the env's and
the sampler's generators, torch's generator, and the collector's current tensordict (the episodes
in progress), so a resumed run continues bit-identically. The policy is written with its manifest
to ``OUT/deepltl/`` at every checkpoint.
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from ..configs import count, number, option
from ..files import check_sha256, read_json_object
from ..runs import atomic_save, atomic_write, write_manifest

__all__ = ["CURRICULA", "DeepLTLConfig", "DeepLTLPolicy", "deepltl_in_distribution_success", "load_deepltl",
           "load_deepltl_config", "make_deepltl_env", "save_deepltl", "train_deepltl"]

log = logging.getLogger(__name__)

POLICY_FILE, MANIFEST_FILE = "policy.pt", "manifest.json"


def _reach_curriculum(props):
    from ..ltl.curriculum import CurriculumStage, all_reach_tasks

    return [CurriculumStage(tasks=all_reach_tasks(1, props))]


def _zones_curriculum(props):
    from ..ltl.curriculum import zones_curriculum

    return zones_curriculum(props)


# curriculum name -> factory ``props -> stages``
CURRICULA = {"zones": _zones_curriculum, "reach": _reach_curriculum}


@dataclass
class DeepLTLConfig:
    """DeepLTL training configuration (defaults: the original's zones setting).

    Attributes:
        num_envs: parallel ZoneEnvs (``frames_per_batch = num_envs * rollout``; the original: 16
            processes x 4096 steps = 65,536 frames per update).
        rollout: steps per env per batch.
        total_frames: environment steps (the original: 15 M).
        max_steps: episode time limit (the original: 1000), treated as terminal.
        gamma: discount (0.998).
        lmbda: GAE lambda (0.95).
        lr: Adam learning rate (3e-4, constant).
        adam_eps: Adam epsilon.
        epochs: PPO epochs per batch (10).
        minibatch: PPO minibatch size (2048; at most a batch).
        clip: PPO clip epsilon, also for the value (0.2).
        entropy: entropy bonus coefficient on the entropy averaged over the action dims, as the
            original (0.003; TorchRL's loss sums over the dims, so it is given ``entropy / action_dim``).
        critic_coeff: value loss weight (0.5).
        max_grad_norm: gradient clipping (0.5).
        normalize_advantage: normalise advantages per minibatch (the original: no).
        max_len: padded length of the sequences.
        curriculum: the curriculum (:data:`CURRICULA`): ``"zones"`` (DeepLTL's, its finite part) or
            ``"reach"`` (one stage of single reach tasks; tests, smoke runs).
        eval_every: batches between in-distribution evaluations (0: only at the end).
        eval_episodes: episodes (each a fresh task of the last stage and layout) per evaluation.
        final_eval_episodes: episodes of the evaluation written into the manifest.
        checkpoint_every: batches between checkpoints (and policy exports; ``>= 1``, and always at the end).
        seed: seed of env, curriculum and networks.
        threads: torch intra-op threads (set by the caller).
        env: extra ZoneEnv keyword arguments (``num_bins``, ``lidar_gain``, ...).
    """

    num_envs: int = option(16, parse=count(1, 100_000), help="parallel ZoneEnvs (default {default})")
    rollout: int = option(4096, parse=count(1, 10_000_000), help="steps per env per batch (default {default})")
    total_frames: int = option(15_000_000, parse=count(1), help="environment steps (default {default})")
    max_steps: int = option(1000, parse=count(1), help="episode time limit, treated as terminal (default {default})")
    gamma: float = option(0.998, parse=number(0.0, 1.0))
    lmbda: float = option(0.95, parse=number(0.0, 1.0))
    lr: float = option(3e-4, parse=number(0.0, 1.0))
    adam_eps: float = 1e-8
    epochs: int = option(10, parse=count(1, 1000))
    minibatch: int = option(2048, parse=count(1))
    clip: float = option(0.2, parse=number(0.0, 10.0))
    entropy: float = option(0.003, parse=number(0.0, 10.0))
    critic_coeff: float = option(0.5, parse=number(0.0, 100.0))
    max_grad_norm: float = option(0.5, parse=number(0.0, 1e6))
    normalize_advantage: bool = option(False, help="normalise advantages per minibatch (the original: no)")
    max_len: int = option(8, parse=count(1, 64), help="padded length of the sequences (default {default})")
    curriculum: str = option("zones", choices=tuple(CURRICULA), help="the curriculum (default {default})")
    eval_every: int = option(10, parse=count(0), help="batches between in-distribution evaluations (0: at the end)")
    eval_episodes: int = option(200, parse=count(1))
    final_eval_episodes: int = option(200, parse=count(1))
    checkpoint_every: int = option(2, parse=count(1), help="batches between checkpoints (default {default})")
    seed: int = option(0)
    threads: int = option(1, parse=count(1, 1024), help="torch intra-op threads (default {default})")
    env: dict = field(default_factory=dict)


def load_deepltl_config(path: str | None, **overrides) -> DeepLTLConfig:
    """A config from a JSON file (any subset of fields) plus non-``None`` keyword overrides.

    Raises:
        OptionError: unknown fields.
    """
    from .common import config_from_json

    return config_from_json(DeepLTLConfig, path, **overrides)


def _curriculum(name: str, props, seed: int):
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
    cur = _curriculum(curriculum, props, seed + 2)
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
    """Writes ``policy.pt`` (weights and ``meta``) and ``manifest.json`` into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_save({"state_dict": actor_value.state_dict(), "meta": meta}, folder / POLICY_FILE)
    write_manifest(folder / MANIFEST_FILE, {**manifest, "meta": meta}, artifacts=[POLICY_FILE], default=None)
    return folder


def load_deepltl(folder: str | Path) -> DeepLTLPolicy:
    """Loads a policy folder written by :func:`save_deepltl` (or a run folder holding ``deepltl/``).

    Raises:
        ValueError: one line, if the folder has no policy or the file does not match its networks.
    """
    folder = Path(folder)
    if (folder / "deepltl" / POLICY_FILE).exists() and not (folder / POLICY_FILE).exists():
        folder = folder / "deepltl"
    path = folder / POLICY_FILE
    if not path.is_file():
        raise ValueError(f"{folder}: no DeepLTL policy ({POLICY_FILE} missing)")
    man_path = folder / MANIFEST_FILE
    manifest = read_json_object(man_path, ValueError, what="policy manifest") if man_path.is_file() else {}
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
        av = _build(ck["meta"])
        av.load_state_dict(ck["state_dict"])
    except Exception as e:  # a corrupt or foreign file: one line
        raise ValueError(f"{path}: not a DeepLTL policy of this version ({type(e).__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else ''})") from None
    check_sha256(folder, manifest, ValueError)  # a readable file, but not the one saved
    av.eval()
    return DeepLTLPolicy(av, ck["meta"], manifest)


# Fields a resumed run must keep (the rest, such as total_frames or eval_every, may change).
_RESUME_FIXED = ("num_envs", "rollout", "max_steps", "gamma", "lmbda", "lr", "adam_eps", "epochs", "minibatch", "clip",
                 "entropy", "critic_coeff", "max_grad_norm", "normalize_advantage", "max_len", "curriculum", "seed",
                 "env")


class _Run:
    """The state of one training run: env, curriculum, networks, optimiser, counters, and how they are saved."""

    def __init__(self, cfg: DeepLTLConfig, out: Path, base, command: str):
        from ..modules.deepltl import make_deepltl_modules

        self.cfg, self.out, self.base, self.command = cfg, out, base, command
        self.curriculum = None
        self.env = make_deepltl_env(cfg.num_envs, sampler=None, max_steps=cfg.max_steps, seed=cfg.seed,
                                    max_len=cfg.max_len, env_kwargs=cfg.env, base=base)
        self.low, self.transform = self.env.base_env, self.env.transform
        self.curriculum = _curriculum(cfg.curriculum, self.low.colors, cfg.seed + 2)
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
        self.ckpt = out / "checkpoint.pt"
        self.pending = None  # what load() read and attach() restores once the collector exists

    def load(self) -> None:
        """Reads the checkpoint (networks, optimiser, counters now; generators and episodes in
        :meth:`attach`, after the collector's first reset).

        Raises:
            ValueError: the checkpoint was written with other fixed settings.
        """
        if not self.ckpt.exists():
            log.info("no checkpoint in %s; starting fresh", self.out)
            return
        ck = torch.load(self.ckpt, map_location="cpu", weights_only=False)
        saved = {**dataclasses.asdict(DeepLTLConfig()), **ck.get("config", {})}
        changed = sorted(k for k in _RESUME_FIXED if saved[k] != getattr(self.cfg, k))
        if changed:
            raise ValueError(f"{self.ckpt}: trained with other settings ("
                             + ", ".join(f"{k}={saved[k]!r}, now {getattr(self.cfg, k)!r}" for k in changed)
                             + "); use a new out folder or the run's own config")
        self.av.load_state_dict(ck["model"])
        self.optim.load_state_dict(ck["optim"])
        self.state = ck["state"]
        self.pending = ck
        log.info("resumed from %s at batch %d (%d frames)", self.ckpt, self.state["batch"], self.state["frames"])

    def attach(self, collector) -> None:
        """Restores, after the collector was built, the generators and the episodes in progress."""
        ck, self.pending = self.pending, None
        if ck is None:
            return
        self.transform.tasks[:] = []
        self.transform._task_ids.clear()
        self.transform.intern(ck["tasks"])
        self.curriculum.load_state_dict(ck["curriculum"])
        torch.set_rng_state(ck["rng"]["torch"])
        self.low.rng.set_state(ck["rng"]["env"])
        self.transform.rng.set_state(ck["rng"]["sampler"])
        _carrier(collector).update(ck["carrier"])

    def evaluate(self, n: int) -> dict:
        cfg = self.cfg
        self.av.eval()
        res = deepltl_in_distribution_success(self.actor, curriculum=cfg.curriculum, episodes=n,
                                              seed=1_000_003 + self.state["batch"], max_steps=cfg.max_steps,
                                              max_len=cfg.max_len, env_kwargs=cfg.env, base=self.base)
        self.av.train()
        return res

    def save(self, collector, final_eval: dict | None) -> None:
        """Checkpoint, history.csv and the exported policy with its manifest."""
        atomic_save({"model": self.av.state_dict(), "optim": self.optim.state_dict(), "state": self.state,
                    "rng": {"torch": torch.get_rng_state(), "env": self.low.rng.get_state(),
                            "sampler": self.transform.rng.get_state()},
                    "curriculum": self.curriculum.state_dict(), "tasks": list(self.transform.tasks),
                    "carrier": _carrier(collector).clone(), "config": dataclasses.asdict(self.cfg)}, self.ckpt)
        rows = self.state["history"]
        with atomic_write(self.out / "history.csv") as tmp, open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=sorted({k for r in rows for k in r}))
            w.writeheader()
            w.writerows(rows)
        last = next((r for r in reversed(rows) if "eval_success" in r), {})
        st = self.state
        manifest = {
            "recipe": "torchrl_stl.recipes.train_deepltl", "command": self.command,
            "training_config": dataclasses.asdict(self.cfg), "frames": st["frames"], "batches": st["batch"],
            "training_wall_s": st["wall_s"], "status": st.get("stopped") or "in progress",
            "curriculum_stage": self.curriculum.stage,
            "in_distribution_success": final_eval["success_rate"] if final_eval else last.get("eval_success"),
            "in_distribution_eval": final_eval or {k: v for k, v in last.items() if k.startswith("eval_")},
        }
        save_deepltl(self.out / "deepltl", self.av, self.meta, manifest)

    def ppo_pieces(self):
        """TorchRL's ``GAE`` and ``ClipPPOLoss`` with the run's settings."""
        from torchrl.objectives import ClipPPOLoss
        from torchrl.objectives.value import GAE

        cfg = self.cfg
        gae = GAE(gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=self.critic, average_gae=False,
                  deactivate_vmap=True)  # the GRU reads packed sequences, which vmap cannot batch
        gae.set_keys(terminated="done")  # a time-out is terminal (no bootstrapping), as the original
        # the actor writes the trunk's output, so the value head alone gives the critic's gradients
        loss_fn = ClipPPOLoss(self.actor, self.av.get_value_head(), clip_epsilon=cfg.clip,
                              entropy_coeff=cfg.entropy / self.meta["action_dim"], critic_coeff=cfg.critic_coeff,
                              loss_critic_type="l2", normalize_advantage=cfg.normalize_advantage, clip_value=True)
        return gae, loss_fn

    def after_batch(self, row: dict, collector) -> bool:
        """Evaluates, records the row, checkpoints when due; whether the budget is spent."""
        cfg, st = self.cfg, self.state
        final = st["batch"] >= self.n_batches
        if cfg.eval_every and st["batch"] % cfg.eval_every == 0 and not final:
            ev = self.evaluate(cfg.eval_episodes)
            row.update(eval_success=ev["success_rate"], eval_violation=ev["violation_rate"],
                       eval_timeout=ev["timeout_rate"])
        st["history"].append(row)
        log.info("batch %d frames %d: %s", st["batch"], st["frames"], row)
        if final:
            st["stopped"] = f"budget of {cfg.total_frames} frames reached"
            st["final_eval"] = self.evaluate(cfg.final_eval_episodes)
        if st["batch"] % cfg.checkpoint_every == 0 or final:
            self.save(collector, st.get("final_eval") if final else None)
        return final

    def record(self, data, stats, t_update: float) -> dict:
        """Counts the batch, moves the curriculum, and returns its history row."""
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


def train_deepltl(cfg: DeepLTLConfig, out: str | Path, *, resume: bool = False, progress: bool = True,
                  command: str | None = None, base=None) -> dict:
    """Trains the policy; returns the last history row. Writes to ``out``: ``checkpoint.pt``
    (resumable), ``history.csv``, ``deepltl/`` (``policy.pt`` + ``manifest.json``).

    ``base`` replaces ZoneEnv by another env factory (see :func:`make_deepltl_env`; tests). The
    caller sets torch's thread count (``cfg.threads``).

    Raises:
        OptionError: settings no run can train with (a minibatch larger than a batch, no epoch,
            ``checkpoint_every < 1``, an unknown curriculum), before anything is written.
        RunLockError: another live run is writing ``out``.
        ValueError: ``resume`` with a checkpoint of other settings.
    """
    from torchrl.collectors import Collector

    from ..errors import OptionError
    from ..progress import progress_bar
    from ..runs import RunLock
    from .skill_training import check_ppo_settings, ppo_epochs

    check_ppo_settings(cfg)
    if cfg.curriculum not in CURRICULA:
        raise OptionError(f"unknown curriculum {cfg.curriculum!r}; choose from {', '.join(CURRICULA)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    with RunLock(out, command="train-deepltl", note=log.warning):
        run = _Run(cfg, out, base, command or "train_deepltl (Python)")
        if resume:
            run.load()
        st = run.state
        left = run.n_batches - st["batch"]
        collector = Collector(run.env, run.actor, frames_per_batch=run.frames_per_batch,
                              total_frames=max(left, 1) * run.frames_per_batch, auto_register_policy_transforms=False)
        run.attach(collector)
        if left <= 0:
            st["stopped"] = st.get("stopped") or f"budget of {cfg.total_frames} frames reached"
            st["final_eval"] = run.evaluate(cfg.final_eval_episodes)
            run.save(collector, st["final_eval"])
            collector.shutdown()
            return {"frames": st["frames"], "in_distribution_success": st["final_eval"]["success_rate"]}
        st.pop("stopped", None)
        gae, loss_fn = run.ppo_pieces()
        bar = progress_bar(total=run.n_batches, initial=st["batch"], desc="deepltl", unit="batch",
                           disable=not progress, dynamic_ncols=True, mininterval=10)
        t_start = time.perf_counter() - st["wall_s"]
        for data in collector:
            t_update = time.perf_counter()
            with torch.no_grad():
                gae(data)
            stats = ppo_epochs(data.reshape(-1), loss_fn, run.optim, run.av.parameters(), cfg)
            st["wall_s"] = time.perf_counter() - t_start
            row = run.record(data, stats, t_update)
            final = run.after_batch(row, collector)
            bar.set_postfix(stage=row["next_stage"], train_sr=f"{row['train_success']:.2f}",
                            fps=f"{st['frames'] / max(st['wall_s'], 1e-9):.0f}")
            bar.update(1)
            if final:
                break
        bar.close()
        collector.shutdown()
        return st["history"][-1] | ({"in_distribution_success": st["final_eval"]["success_rate"]}
                                    if "final_eval" in st else {})
