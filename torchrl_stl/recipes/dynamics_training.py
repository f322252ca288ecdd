"""Recipe: train the VFS dynamics (``torchrl-stl train-dynamics``).

MSE on the transitions of a collected dataset, split by *episode* into train and held-out sets,
Adam, early stopping on the held-out one-step MSE, the best model saved with a manifest (the
fitting itself: :class:`~torchrl_stl.modules.dynamics_fit.DynamicsFit`). Evaluation (on episodes
the model never saw, ``evaluate-dynamics``: :mod:`~torchrl_stl.recipes.dynamics_evaluation`):
one-step MSE and the MSE of open-loop multi-step predictions (the planner's use), next to the
persistence baseline (Z_t+1 = Z_t) and a per-skill mean-change baseline (Z_t+1 = clamp(Z_t + mean
change of that skill)).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path
from typing import Callable

import torch

from ..errors import OptionError
from ..modules.dynamics_fit import (
    DynamicsFit,
    MeanChangeBaseline,
    cross_fitted_errors,
    evaluate_dynamics,
)
from ..modules.errors_model import DynamicsErrors
from ..progress import progress_bar
from ..runs import CHECKPOINT, RunFolder, atomic_write_json
from .collection import load_dataset
from .common import resolve_device
from .configs import DynamicsTrainConfig
from .dynamics_evaluation import evaluate_dynamics_on_fresh_episodes

__all__ = ["DynamicsTrainConfig", "train_dynamics", "evaluate_dynamics", "MeanChangeBaseline", "CHECKPOINT",
           "evaluate_dynamics_on_fresh_episodes"]

log = logging.getLogger(__name__)


# what a resumed run must share with the checkpoint (the budget, threads and checkpointing may change)
_RESUME_FIELDS = ("hidden", "ensemble", "lr", "weight_decay", "batch_size", "val_fraction", "seed", "save_dtype",
                  "loss")
LOSSES = ("mse", "l1")


def _check_config(cfg: DynamicsTrainConfig) -> DynamicsTrainConfig:
    """``cfg`` with its device resolved; raises ValueError on settings no run can train with."""
    if cfg.max_epochs < 1 or cfg.batch_size < 1 or cfg.checkpoint_every < 1 or cfg.patience < 1:
        raise ValueError("max_epochs, batch_size, patience and checkpoint_every must be positive")
    if not 0.0 < cfg.val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in (0, 1), got {cfg.val_fraction}")
    if cfg.save_dtype not in ("float32", "bfloat16"):
        raise ValueError(f"save_dtype must be float32 or bfloat16, got {cfg.save_dtype!r}")
    if cfg.loss not in LOSSES:
        raise ValueError(f"loss must be one of {', '.join(LOSSES)}, got {cfg.loss!r}")
    if cfg.error_folds == 1 or cfg.error_folds < 0:
        raise ValueError(f"error_folds must be 0 (the validation split) or at least 2, got {cfg.error_folds}")
    return dataclasses.replace(cfg, hidden=tuple(cfg.hidden), device=str(resolve_device(cfg.device)))


def _checked_checkpoint(run: RunFolder, t: DynamicsFit) -> dict:
    """The run's checkpoint, checked to be train-dynamics' with ``t``'s settings and data."""
    ck = run.load_checkpoint(OptionError, what="checkpoint")
    t.check_format(ck, run.checkpoint_path)
    run.mismatch_error(ValueError, ck["config"], dataclasses.asdict(t.cfg), _RESUME_FIELDS)
    t.check_data(ck, run.checkpoint_path)
    return ck


def train_dynamics(cfg: DynamicsTrainConfig, data: str | Path, out: str | Path, *, resume: bool = False,
                   progress: bool = True, note: Callable[[str], None] | None = None) -> dict:
    """Trains a :class:`VFSDynamics` on the dataset in ``data``; saves the best to ``out``.

    Every ``cfg.checkpoint_every`` epochs (and at the end) ``out/checkpoint.pt`` is replaced
    atomically: the network, AdamW and ReduceLROnPlateau states, the best state so far, the
    history, the epoch, the wall time and the RNG states (torch's and the minibatch generator's).
    With ``resume`` training continues from it and gives bit-identical weights to an uninterrupted
    run (same data, settings and ``threads``). ``out`` is locked while this runs.

    Args:
        cfg: the training settings.
        data: a collected dataset folder (:func:`~torchrl_stl.recipes.collection.collect`).
        out: the model folder (``dynamics.pt``, ``manifest.json``, ``history.json``,
            ``checkpoint.pt``).
        resume: continue from ``out/checkpoint.pt`` (with none, start fresh and say so).
        progress: show a progress bar.
        note: receives one-line notes (resuming, starting fresh, a stale lock taken over);
            default: logged at WARNING.

    Returns:
        The metrics (as in the manifest); with ``cfg.stop_after_epochs`` reached first:
        ``{"paused": True, "epochs_run": ..., "best_epoch": ..., "val_one_step_<loss>": ...}``.

    Raises:
        ValueError: bad settings; ``resume`` with other settings or data than the checkpoint's.
        FileNotFoundError: no dataset in ``data``.
        RunLockError: another live run is writing ``out``.
    """
    note = note or log.warning
    cfg = _check_config(cfg)
    run = RunFolder(out, command="train-dynamics", note=note, error=ValueError)
    run.check()
    _, eps, meta = load_dataset(data)  # before taking the lock: a missing dataset creates no folder
    with run:
        torch.manual_seed(cfg.seed)
        t = DynamicsFit(cfg, eps, meta)
        _resume_or_start(run, t, resume)
        bar = progress_bar(total=cfg.max_epochs, initial=min(t.state["epoch"], cfg.max_epochs), desc="dynamics",
                           unit="epoch", disable=not progress)
        t0, wall0 = time.perf_counter(), t.state["wall_s"]
        paused = False
        while t.state["epoch"] < cfg.max_epochs and not t.patience_out():
            if cfg.stop_after_epochs is not None and t.state["epoch"] >= cfg.stop_after_epochs:
                paused = True
                break
            row = t.epoch()
            bar.update(1)
            bar.set_postfix(train=f"{row[f'train_{cfg.loss}']:.5f}", val=f"{row[f'val_{cfg.loss}']:.5f}")
            t.state["wall_s"] = wall0 + time.perf_counter() - t0
            if t.state["epoch"] % cfg.checkpoint_every == 0:
                run.save_checkpoint(t.state_dict())
        bar.close()
        t.state["wall_s"] = wall0 + time.perf_counter() - t0
        run.save_checkpoint(t.state_dict())  # the last weights (not the best): a larger budget continues from here
        if paused:
            log.info("paused after epoch %d (stop_after_epochs); checkpoint %s", t.state["epoch"], run.checkpoint_path)
            return {"paused": True, "epochs_run": t.state["epoch"], "best_epoch": t.state["best_epoch"],
                    f"val_one_step_{cfg.loss}": t.state["best"], "checkpoint": str(run.checkpoint_path)}
        errors = None
        if cfg.error_folds:
            errors = cross_fitted_errors(cfg, eps, meta, epochs=max(1, t.state["best_epoch"]))
        return _save_best(t, Path(out), data, errors=errors)


def _resume_or_start(run: RunFolder, t: DynamicsFit, resume: bool) -> None:
    """Loads the checkpoint into ``t`` with ``resume`` (saying so), or notes why training starts fresh."""
    cfg = t.cfg
    ck = run.resume_or_fresh(resume, lambda path: _checked_checkpoint(run, t))
    if ck is None:
        return
    t.load_state_dict(ck)
    state, threads = t.state, ck["config"].get("threads")
    run.note(f"resuming the training in {run.path} after epoch {state['epoch']} (best held-out MSE "
             f"{state['best']:.6g} at epoch {state['best_epoch']})"
             + (f"; threads changed from {threads} to {cfg.threads}: the last bits may differ from an "
                f"uninterrupted run" if threads != cfg.threads else ""))


def _save_best(t: DynamicsFit, out: Path, data, *, errors: DynamicsErrors | None = None) -> dict:
    """Saves the best model (manifest, history) to the run folder; returns its metrics."""
    cfg, state, meta = t.cfg, t.state, t.meta
    metrics = t.best_model(data)
    dtype = {"float32": None, "bfloat16": torch.bfloat16}[cfg.save_dtype]
    if errors is None:
        errors = DynamicsErrors.from_transitions(t.model, t.x_va, t.a_va, t.y_va)
        source = "held-out episodes of the training data (the validation split, which also picked the best epoch)"
    else:
        source = (f"held-out episodes, cross-fitted: {cfg.error_folds} models trained {state['best_epoch']} epochs "
                  f"on all but one fold, each measured on its fold")
    t.model.errors = errors
    t.model.save(out, dtype=dtype, manifest={
        "errors": {"source": source},
        "recipe": "torchrl_stl.recipes.dynamics_training", "command": "torchrl-stl train-dynamics",
        "training_config": dataclasses.asdict(cfg), "data": {"path": str(data), **{key: meta.get(key) for key in (
            "transitions", "episodes", "horizon", "tau", "skill_names")}},
        "val_episode_indices_seed": cfg.seed, "metrics": metrics,
    })
    atomic_write_json(out / "history.json", state["history"], indent=None)
    return metrics
