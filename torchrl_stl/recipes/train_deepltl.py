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

import dataclasses
import logging
import time
from pathlib import Path

import torch

from ..baselines.deepltl import (
    CURRICULA,
    MANIFEST_FILE,
    POLICY_FILE,
    DeepLTLPolicy,
    DeepLTLTraining,
    deepltl_in_distribution_success,
    load_deepltl,
    make_deepltl_env,
    save_deepltl,
)
from ..errors import OptionError
from ..runs import RunFolder, atomic_write_csv
from .configs import DeepLTLConfig

__all__ = ["CURRICULA", "DeepLTLConfig", "DeepLTLPolicy", "MANIFEST_FILE", "POLICY_FILE",
           "deepltl_in_distribution_success", "load_deepltl", "load_deepltl_config", "make_deepltl_env",
           "save_deepltl", "train_deepltl"]

log = logging.getLogger(__name__)


def load_deepltl_config(path: str | None, **overrides) -> DeepLTLConfig:
    """A config from a JSON file (any subset of fields) plus non-``None`` keyword overrides.

    Raises:
        OptionError: unknown fields.
    """
    from .common import config_from_json

    return config_from_json(DeepLTLConfig, path, **overrides)


# Fields a resumed run must keep (the rest, such as total_frames or eval_every, may change).
_RESUME_FIXED = ("num_envs", "rollout", "max_steps", "gamma", "lmbda", "lr", "adam_eps", "epochs", "minibatch", "clip",
                 "entropy", "critic_coeff", "max_grad_norm", "normalize_advantage", "max_len", "curriculum", "seed",
                 "env")
_CHECKPOINT_KEYS = ("model", "optim", "state", "rng", "curriculum", "tasks", "carrier")


def _resume(run: RunFolder, t: DeepLTLTraining, resume: bool) -> None:
    """Loads the run's checkpoint into ``t`` with ``resume`` (checked against ``t.cfg``), or notes
    why training starts fresh.

    Raises:
        ValueError: the checkpoint is unreadable or was trained with other settings.
    """
    def load(path: Path) -> dict:
        ck = run.load_checkpoint(OptionError, what="train-deepltl checkpoint", keys=_CHECKPOINT_KEYS,
                                 weights_only=False)
        saved = {**dataclasses.asdict(DeepLTLConfig()), **ck.get("config", {})}  # older files lack new fields
        run.mismatch_error(ValueError, saved, dataclasses.asdict(t.cfg), _RESUME_FIXED)
        return ck

    ck = run.resume_or_fresh(resume, load)
    if ck is not None:
        t.load_state_dict(ck)
        log.info("resumed from %s at batch %d (%d frames)", run.checkpoint_path, t.state["batch"], t.state["frames"])


def _save(run: RunFolder, t: DeepLTLTraining, command: str, final_eval: dict | None) -> None:
    """Checkpoint, history.csv and the exported policy with its manifest."""
    run.save_checkpoint({**t.state_dict(), "config": dataclasses.asdict(t.cfg)})
    atomic_write_csv(run.path / "history.csv", t.state["history"])
    manifest = {"recipe": "torchrl_stl.recipes.train_deepltl", "command": command,
                "training_config": dataclasses.asdict(t.cfg), **t.summary(final_eval)}
    save_deepltl(run.path / "deepltl", t.av, t.meta, manifest)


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
    from .skill_training import check_ppo_settings, ppo_epochs

    check_ppo_settings(cfg)
    if cfg.curriculum not in CURRICULA:
        raise OptionError(f"unknown curriculum {cfg.curriculum!r}; choose from {', '.join(CURRICULA)}")
    folder = RunFolder(out, command="train-deepltl", note=log.warning)
    folder.check()
    command = command or "train_deepltl (Python)"
    torch.manual_seed(cfg.seed)
    with folder:
        run = DeepLTLTraining(cfg, base)
        _resume(folder, run, resume)
        st = run.state
        collector, gae, loss_fn = run.ppo()
        if run.n_batches - st["batch"] <= 0:
            st["stopped"] = st.get("stopped") or f"budget of {cfg.total_frames} frames reached"
            st["final_eval"] = run.evaluate(cfg.final_eval_episodes)
            _save(folder, run, command, st["final_eval"])
            collector.shutdown()
            return {"frames": st["frames"], "in_distribution_success": st["final_eval"]["success_rate"]}
        st.pop("stopped", None)
        bar = folder.progress(total=run.n_batches, initial=st["batch"], desc="deepltl", unit="batch",
                              disable=not progress, dynamic_ncols=True, mininterval=10)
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
                ev = run.evaluate(cfg.eval_episodes)
                row.update(eval_success=ev["success_rate"], eval_violation=ev["violation_rate"],
                           eval_timeout=ev["timeout_rate"])
            st["history"].append(row)
            log.info("batch %d frames %d: %s", st["batch"], st["frames"], row)
            if final:
                st["stopped"] = f"budget of {cfg.total_frames} frames reached"
                st["final_eval"] = run.evaluate(cfg.final_eval_episodes)
            if st["batch"] % cfg.checkpoint_every == 0 or final:
                _save(folder, run, command, st.get("final_eval") if final else None)
            bar.set_postfix(stage=row["next_stage"], train_sr=f"{row['train_success']:.2f}",
                            fps=f"{st['frames'] / max(st['wall_s'], 1e-9):.0f}")
            bar.update(1)
            if final:
                break
        bar.close()
        collector.shutdown()
        return st["history"][-1] | ({"in_distribution_success": st["final_eval"]["success_rate"]}
                                    if "final_eval" in st else {})
