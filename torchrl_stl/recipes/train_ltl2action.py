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

import dataclasses
import logging
import time
from pathlib import Path

import torch

from ..baselines.ltl2action import (
    MANIFEST_FILE,
    POLICY_FILE,
    LTL2ActionPolicy,
    LTL2ActionTraining,
    in_distribution_success,
    load_ltl2action,
    make_ltl_env,
    save_ltl2action,
)
from ..errors import OptionError
from ..runs import RunFolder, atomic_write_csv
from .configs import LTL2ActionConfig

__all__ = [
    "LTL2ActionConfig",
    "LTL2ActionPolicy",
    "MANIFEST_FILE",
    "POLICY_FILE",
    "in_distribution_success",
    "load_ltl2action",
    "make_ltl_env",
    "save_ltl2action",
    "train_ltl2action",
]

log = logging.getLogger(__name__)


def load_config(path: str | None, **overrides) -> LTL2ActionConfig:
    """A config from a JSON file (any subset of fields) plus non-``None`` keyword overrides."""
    from .common import config_from_json

    return config_from_json(LTL2ActionConfig, path, **overrides)


# Fields a resumed run must keep (the rest, such as total_frames or eval_every, may change).
_RESUME_FIXED = ("num_envs", "rollout", "max_steps", "gamma", "lmbda", "lr", "epochs", "minibatch", "clip",
                 "entropy", "critic_coeff", "max_grad_norm", "normalize_advantage", "max_std", "encoder",
                 "max_nodes", "max_props", "seed", "sampler", "env")


def _resume(run: RunFolder, t: LTL2ActionTraining, resume: bool) -> None:
    """Loads the run's checkpoint into ``t`` with ``resume`` (checked against ``t.cfg``), or notes
    why training starts fresh.

    Raises:
        ValueError: the checkpoint is unreadable or was trained with other settings.
    """
    def load(path: Path) -> dict:
        ck = run.load_checkpoint(OptionError, what="train-ltl2action checkpoint",
                                 keys=("model", "optim", "state", "rng"), weights_only=False)
        saved = {**dataclasses.asdict(LTL2ActionConfig()), **ck.get("config", {})}  # older files lack new fields
        run.mismatch_error(ValueError, saved, dataclasses.asdict(t.cfg), _RESUME_FIXED)
        return ck

    ck = run.resume_or_fresh(resume, load)
    if ck is not None:
        t.load_state_dict(ck)
        log.info("resumed from %s at batch %d (%d frames)", run.checkpoint_path, t.state["batch"], t.state["frames"])


def _save(run: RunFolder, t: LTL2ActionTraining, command: str, final_eval: dict | None) -> None:
    """Checkpoint, history.csv and the exported policy with its manifest."""
    run.save_checkpoint({**t.state_dict(), "config": dataclasses.asdict(t.cfg)})
    atomic_write_csv(run.path / "history.csv", t.state["history"])
    manifest = {"recipe": "torchrl_stl.recipes.train_ltl2action", "command": command,
                "training_config": dataclasses.asdict(t.cfg), **t.summary(final_eval)}
    save_ltl2action(run.path / "ltl2action", t.av, t.meta, manifest)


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
    from .skill_training import check_ppo_settings, ppo_epochs

    check_ppo_settings(cfg)
    folder = RunFolder(out, command="train-ltl2action", note=log.warning)
    folder.check()
    command = command or "train_ltl2action (Python)"
    torch.manual_seed(cfg.seed)
    with folder:
        run = LTL2ActionTraining(cfg, base)
        _resume(folder, run, resume)
        st = run.state
        if run.n_batches - st["batch"] <= 0:
            st["stopped"] = st.get("stopped") or f"budget of {cfg.total_frames} frames reached"
            st["final_eval"] = run.evaluate(cfg.final_eval_formulas)
            _save(folder, run, command, st["final_eval"])
            return {"frames": st["frames"], "in_distribution_success": st["final_eval"]["success_rate"]}
        st.pop("stopped", None)
        collector, gae, loss_fn = run.ppo()
        bar = folder.progress(total=run.n_batches, initial=st["batch"], desc="ltl2action", unit="batch",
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
                _save(folder, run, command, st.get("final_eval") if final else None)
            if final:
                break
        bar.close()
        collector.shutdown()
        return st["history"][-1] | ({"in_distribution_success": st["final_eval"]["success_rate"]}
                                    if "final_eval" in st else {})
