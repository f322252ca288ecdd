"""Recipes: train and evaluate the VFS dynamics (``torchrl-stl train-dynamics`` / ``evaluate-dynamics``).

Training: MSE on the transitions of a collected dataset, split by *episode* into train and
held-out sets, Adam, early stopping on the held-out one-step MSE, the best model saved with a
manifest. Evaluation (on episodes the model never saw): one-step MSE and the MSE of open-loop
multi-step predictions (the planner's use), next to the persistence baseline (Z_t+1 = Z_t) and a
per-skill mean-change baseline (Z_t+1 = clamp(Z_t + mean change of that skill)).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDict

from ..configs import count, option, widths
from ..envs.registry import contract_of
from ..modules.dynamics import VFSDynamics
from ..modules.errors_model import DynamicsErrors
from ..modules.options import OptionSet
from ..progress import progress_bar
from .collection import CollectConfig, collect, load_dataset
from .common import device_help, device_option, resolve_device
from .loading import load_dynamics, load_skills
from .runlock import RunLock

__all__ = ["DynamicsTrainConfig", "train_dynamics", "evaluate_dynamics", "MeanChangeBaseline", "CHECKPOINT",
           "evaluate_dynamics_on_fresh_episodes"]

log = logging.getLogger(__name__)


@dataclass
class DynamicsTrainConfig:
    """Options of dynamics training.

    Attributes:
        hidden: hidden widths (the paper: 1024, 1024).
        ensemble: ensemble members.
        lr: Adam learning rate.
        weight_decay: AdamW weight decay.
        batch_size: minibatch size.
        max_epochs: epoch budget.
        patience: epochs without held-out improvement before stopping.
        val_fraction: fraction of episodes held out.
        seed: seed of the split, the init and the minibatches.
        threads: torch threads (a resumed run is bit-identical only with the same number).
        save_dtype: dtype of the saved weights (``"float32"`` or ``"bfloat16"``).
        checkpoint_every: epochs between writes of ``checkpoint.pt`` (and always at the end).
        stop_after_epochs: pause once this many epochs are done (checkpoint written, no model
            saved; ``--resume`` continues), e.g. to train in time slices; ``None``: never.
        loss: ``"mse"`` (the paper's: the model predicts the mean next VFS) or ``"l1"`` (the median).
            Where a skill's outcome is two-valued (the cube reaches the disc, V = 1, or not) the
            mean lies between them, below a reach threshold of 0.9 however often the push succeeds;
            the median is the likelier outcome. The held-out score that picks the best epoch is the
            same loss; ``val_one_step_mse`` is reported either way.
        error_folds: how the held-out one-step errors saved with the model
            (:class:`~torchrl_stl.modules.DynamicsErrors`: the plans' success probabilities) are
            measured. ``0``: on the validation split (few transitions on a small dataset); ``K >= 2``:
            cross-fitted, ``K`` more models of the same settings, each trained for the best epoch's
            number of epochs on all episodes but one of ``K`` folds, measured on that fold, so every
            transition gives one error (``K`` times the training cost).
        device: where the network and the data sit while training (``"cpu"``, ``"cuda"``,
            ``"cuda:N"``, ``"auto"``); the initial weights and the minibatch order are drawn on the
            CPU, so only the arithmetic differs between devices; the model is saved on the CPU.
    """

    hidden: tuple = option((1024, 1024), parse=widths, help="comma-separated hidden widths, e.g. 1024,1024")
    ensemble: int = option(1, parse=count(1, 1000))
    lr: float = 1e-3
    weight_decay: float = 1e-5
    batch_size: int = 512
    max_epochs: int = option(200, parse=count(1))
    patience: int = 15
    val_fraction: float = 0.1
    seed: int = option(0, help="seed of the split, the init and the minibatches (default {default})")
    threads: int = 2
    save_dtype: str = "float32"
    checkpoint_every: int = 1
    stop_after_epochs: int | None = None
    loss: str = option("mse", choices=("mse", "l1"), help=(
        "mse (default: the mean next VFS) or l1 (the median: the likelier of a push's outcomes)"))
    error_folds: int = option(0, metavar="K", help=(
        "measure the held-out errors behind the plans' success probabilities on every transition, with K >= 2 "
        "cross-fitted models (K times the training cost); default 0: on the validation split"))
    device: str = option("cpu", parse=device_option, metavar="DEVICE", help=device_help("the network and the data"))


CHECKPOINT = "checkpoint.pt"
_CHECKPOINT_FORMAT = "torchrl_stl.train_dynamics/1"
# what a resumed run must share with the checkpoint (the budget, threads and checkpointing may change)
_RESUME_FIELDS = ("hidden", "ensemble", "lr", "weight_decay", "batch_size", "val_fraction", "seed", "save_dtype",
                  "loss")
LOSSES = ("mse", "l1")


class MeanChangeBaseline:
    """``Z_t+1 = clamp(Z_t + mean change under action s)``, fitted on training transitions
    (``n_actions``: the skills, or the options, the data was collected with)."""

    def __init__(self, vfs, skill, next_vfs, n_actions: int):
        delta = next_vfs - vfs
        self.mean = torch.stack([delta[skill == i].mean(0) if (skill == i).any() else torch.zeros(vfs.shape[-1])
                                 for i in range(n_actions)])

    def __call__(self, vfs, skill_onehot):
        return (vfs + skill_onehot.float() @ self.mean).clamp(0, 1)


def _split(eps: TensorDict, val_fraction: float, seed: int):
    n = eps.shape[0]
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed))
    n_val = max(1, int(round(n * val_fraction)))
    return perm[n_val:], perm[:n_val]


def _episodes_to_transitions(eps: TensorDict, k: int):
    vfs, skill = eps["vfs"], eps["skill"]
    return vfs[:, :-1].reshape(-1, k), skill.reshape(-1), vfs[:, 1:].reshape(-1, k)


def _data_identity(eps: TensorDict, meta: dict) -> dict:
    """What a checkpoint records of its dataset: counts, skills, and a digest of the episodes."""
    h = hashlib.sha1()
    for key in ("vfs", "skill"):
        h.update(eps[key].contiguous().numpy().tobytes())
    return {"episodes": int(eps.shape[0]), "k": meta["k"], "skill_names": list(meta["skill_names"]),
            "digest": h.hexdigest()}


def _save_checkpoint(path: Path, payload: dict) -> None:
    """``torch.save`` to a temp file, then ``os.replace``: a kill never leaves half a checkpoint."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        torch.save(payload, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _load_checkpoint(path: Path, cfg: DynamicsTrainConfig, data_id: dict) -> dict:
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same user error
        raise ValueError(f"{path}: not a readable checkpoint ({type(e).__name__}); remove it or train without "
                         f"--resume") from None
    if not isinstance(ck, dict) or ck.get("format") != _CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a train-dynamics checkpoint; remove it or train without --resume")
    saved = ck["config"]
    diff = [f"{f}={getattr(cfg, f)!r} (checkpoint {saved.get(f)!r})" for f in _RESUME_FIELDS
            if (tuple(saved.get(f)) if f == "hidden" else saved.get(f)) != getattr(cfg, f)]
    if diff:
        raise ValueError(f"--resume: {path} was trained with other settings: {', '.join(diff)}; resume with its "
                         f"settings or train into another --out")
    if ck["data"] != data_id:
        was, now = ck["data"], data_id
        what = (f"{was['episodes']} episodes, now {now['episodes']}" if was["episodes"] != now["episodes"]
                else "other skills" if was["skill_names"] != now["skill_names"] else "other episodes")
        raise ValueError(f"--resume: {path} was trained on other data ({what}); resume on the same --data or "
                         f"train into another --out")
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
    cfg = dataclasses.replace(cfg, hidden=tuple(cfg.hidden), device=str(resolve_device(cfg.device)))
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: not a folder")
    _, eps, meta = load_dataset(data)  # before taking the lock: a missing dataset creates no folder
    with RunLock(out, command="train-dynamics", note=note):
        torch.manual_seed(cfg.seed)
        t = _Training(cfg, eps, meta, out)
        t.resume_or_start(resume, note)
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
                t.save_checkpoint()
        bar.close()
        t.state["wall_s"] = wall0 + time.perf_counter() - t0
        t.save_checkpoint()  # the last weights (not the best): a larger budget continues from here
        if paused:
            log.info("paused after epoch %d (stop_after_epochs); checkpoint %s", t.state["epoch"], t.ckpt_path)
            return {"paused": True, "epochs_run": t.state["epoch"], "best_epoch": t.state["best_epoch"],
                    f"val_one_step_{cfg.loss}": t.state["best"], "checkpoint": str(t.ckpt_path)}
        errors = None
        if cfg.error_folds:
            errors = _cross_fitted_errors(cfg, eps, meta, out, epochs=max(1, t.state["best_epoch"]))
        return t.save_best(data, errors=errors)


def _cross_fitted_errors(cfg: DynamicsTrainConfig, eps: TensorDict, meta: dict, out: Path, *,
                         epochs: int) -> DynamicsErrors:
    """Every transition's one-step error under a model that never saw its episode: ``K`` models,
    each trained ``epochs`` epochs on the other folds at the configured learning rate (no early stopping
    and no learning-rate schedule: its fold is what it is measured on, so the fold steers nothing)."""
    K, n = cfg.error_folds, eps.shape[0]
    if n < K:
        raise ValueError(f"error_folds = {K} needs at least {K} episodes, the data has {n}")
    folds = torch.randperm(n, generator=torch.Generator().manual_seed(cfg.seed + 1)).chunk(K)
    parts = []
    for i, fold in enumerate(folds):
        rest = torch.cat([f for j, f in enumerate(folds) if j != i])
        torch.manual_seed(cfg.seed + 100 + i)
        t = _Training(cfg, eps, meta, out)
        t.set_data(eps[rest], eps[fold])
        for _ in range(epochs):
            t.epoch(schedule=False)
        t.model.to("cpu")
        t.model.net.eval()
        parts.append(DynamicsErrors.from_transitions(t.model, t.x_va.cpu(), t.a_va.cpu(), t.y_va.cpu()))
    return DynamicsErrors(torch.cat([p.pred for p in parts]), torch.cat([p.goal for p in parts]),
                          torch.cat([p.error for p in parts]))


class _Training:
    """The state of one :func:`train_dynamics` run: data split, model, optimiser, checkpoint."""

    def __init__(self, cfg: DynamicsTrainConfig, eps: TensorDict, meta: dict, out: Path):
        self.cfg, self.meta, self.out, self.ckpt_path = cfg, meta, out, out / CHECKPOINT
        k = self.k = meta["k"]
        options = OptionSet.from_config(meta["options"]) if meta.get("options") else None
        self.n_actions = options.n if options is not None else k
        tr_idx, va_idx = _split(eps, cfg.val_fraction, cfg.seed)
        if options is not None and not options.has_avoid:
            options = None  # the paper's skills: the model reads the skill one-hot itself
        self.model = VFSDynamics(k, cfg.hidden, ensemble=cfg.ensemble, names=meta["skill_names"], options=options)
        self.model.to(cfg.device)  # resolved by train_dynamics
        self.set_data(eps[tr_idx], eps[va_idx])
        self.net = self.model.net
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.sched = torch.optim.lr_scheduler.ReduceLROnPlateau(self.opt, factor=0.5,
                                                                patience=max(2, cfg.patience // 3))
        self.g = torch.Generator().manual_seed(cfg.seed)
        self.data_id = _data_identity(eps, meta)
        self.state = {"epoch": 0, "best": float("inf"), "best_epoch": -1, "best_state": None, "history": [],
                      "wall_s": 0.0}

    def set_data(self, train: TensorDict, val: TensorDict) -> None:
        """The training and held-out episodes, as transitions on the training device."""
        k, n, dev = self.k, self.n_actions, self.cfg.device
        self.x_tr, s_tr, self.y_tr = _episodes_to_transitions(train, k)
        self.x_va, s_va, self.y_va = _episodes_to_transitions(val, k)
        self.a_tr = torch.nn.functional.one_hot(s_tr, n).float().to(dev)
        self.a_va = torch.nn.functional.one_hot(s_va, n).float().to(dev)
        self.x_tr, self.y_tr, self.x_va, self.y_va = (x.to(dev) for x in (self.x_tr, self.y_tr, self.x_va, self.y_va))

    def resume_or_start(self, resume: bool, note: Callable[[str], None]) -> None:
        """Loads the checkpoint with ``resume`` (saying so), or notes why training starts fresh."""
        cfg, out = self.cfg, self.out
        if resume and self.ckpt_path.exists():
            ck = _load_checkpoint(self.ckpt_path, cfg, self.data_id)
            self.net.load_state_dict(ck["model"])
            self.opt.load_state_dict(ck["optim"])
            self.sched.load_state_dict(ck["sched"])
            self.state = state = ck["state"]
            torch.set_rng_state(ck["rng"]["torch"])
            self.g.set_state(ck["rng"]["minibatch"])
            threads = ck["config"].get("threads")
            note(f"resuming the training in {out} after epoch {state['epoch']} (best held-out MSE "
                 f"{state['best']:.6g} at epoch {state['best_epoch']})"
                 + (f"; threads changed from {threads} to {cfg.threads}: the last bits may differ from an "
                    f"uninterrupted run" if threads != cfg.threads else ""))
        elif resume:
            note(f"--resume: no checkpoint in {out}; starting fresh")
        elif self.ckpt_path.exists():
            note(f"{out} holds a checkpoint; training from scratch (pass --resume to continue it)")

    def patience_out(self) -> bool:
        state = self.state
        return bool(state["history"]) and state["epoch"] - state["best_epoch"] >= self.cfg.patience

    def save_checkpoint(self) -> None:
        _save_checkpoint(self.ckpt_path, {
            "format": _CHECKPOINT_FORMAT, "model": self.net.state_dict(), "optim": self.opt.state_dict(),
            "sched": self.sched.state_dict(), "state": self.state,
            "rng": {"torch": torch.get_rng_state(), "minibatch": self.g.get_state()},
            "config": dataclasses.asdict(self.cfg), "data": self.data_id})

    def epoch(self, *, schedule: bool = True) -> dict:
        """One pass over the training transitions, then the held-out MSE; returns the history row.
        ``schedule``: let the held-out score step the learning-rate schedule."""
        cfg, net, E, state = self.cfg, self.net, self.cfg.ensemble, self.state
        x_tr, a_tr, y_tr = self.x_tr, self.a_tr, self.y_tr
        net.train()
        perm = torch.randperm(x_tr.shape[0], generator=self.g).to(x_tr.device)  # drawn on the CPU
        tot = 0.0
        for i in range(0, x_tr.shape[0], cfg.batch_size):
            idx = perm[i : i + cfg.batch_size]
            if E == 1:
                loss = self._error(net.predict_raw(x_tr[idx], a_tr[idx]) - y_tr[idx]).sum(-1).mean()
            else:  # every member on the same minibatch (no bootstrap; they differ by their initial weights)
                loss = self._error(net.members_raw(x_tr[idx], a_tr[idx]) - y_tr[idx]).sum(-1).mean() * E
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            self.opt.step()
            tot += float(loss.detach()) * idx.numel()
        net.eval()
        with torch.no_grad():
            val = float(self._error(net(self.x_va, self.a_va) - self.y_va).mean())
        if schedule:
            self.sched.step(val)
        state["epoch"] += 1
        row = {"epoch": state["epoch"], f"train_{cfg.loss}": tot / x_tr.shape[0] / self.k / max(E, 1),
               f"val_{cfg.loss}": val}
        state["history"].append(row)
        if val < state["best"] - 1e-7:
            state["best"], state["best_epoch"] = val, state["epoch"]
            state["best_state"] = {key: v.clone() for key, v in net.state_dict().items()}
        return row

    def _error(self, diff: torch.Tensor) -> torch.Tensor:
        """The training loss per element: squared (``mse``) or absolute (``l1``) error."""
        return diff.abs() if self.cfg.loss == "l1" else diff**2

    def save_best(self, data, *, errors: DynamicsErrors | None = None) -> dict:
        """Saves the best model (manifest, history) to the run folder; returns its metrics."""
        cfg, state, meta, out = self.cfg, self.state, self.meta, self.out
        if state["best_state"] is None:
            raise ValueError(f"the held-out MSE was never finite in {state['epoch']} epochs (NaN or inf in {data}?)")
        self.net.load_state_dict(state["best_state"])
        self.model.to("cpu")  # saved (and shipped) on the CPU
        self.x_va, self.y_va, self.a_va = self.x_va.cpu(), self.y_va.cpu(), self.a_va.cpu()
        with torch.no_grad():  # the best epoch's held-out MSE, whichever loss picked it
            val_mse = float(((self.net(self.x_va, self.a_va) - self.y_va) ** 2).mean())
        metrics = {"val_one_step_mse": val_mse, "val_persistence_mse": float(((self.x_va - self.y_va) ** 2).mean()),
                   "best_epoch": state["best_epoch"], "epochs_run": len(state["history"]),
                   "train_transitions": int(self.x_tr.shape[0]), "val_transitions": int(self.x_va.shape[0]),
                   "train_wall_s": state["wall_s"]}
        if cfg.loss != "mse":
            metrics[f"val_one_step_{cfg.loss}"] = state["best"]
        dtype = {"float32": None, "bfloat16": torch.bfloat16}[cfg.save_dtype]
        if errors is None:
            errors = DynamicsErrors.from_transitions(self.model, self.x_va, self.a_va, self.y_va)
            source = "held-out episodes of the training data (the validation split, which also picked the best epoch)"
        else:
            source = (f"held-out episodes, cross-fitted: {cfg.error_folds} models trained {state['best_epoch']} epochs "
                      f"on all but one fold, each measured on its fold")
        self.model.errors = errors
        self.model.save(out, dtype=dtype, manifest={
            "errors": {"source": source},
            "recipe": "torchrl_stl.recipes.dynamics_training", "command": "torchrl-stl train-dynamics",
            "training_config": dataclasses.asdict(cfg), "data": {"path": str(data), **{key: meta.get(key) for key in (
                "transitions", "episodes", "horizon", "tau", "skill_names")}},
            "val_episode_indices_seed": cfg.seed, "metrics": metrics,
        })
        hist = out / "history.json"
        hist.with_name(hist.name + ".tmp").write_text(json.dumps(state["history"]) + "\n")
        hist.with_name(hist.name + ".tmp").replace(hist)
        return metrics


@torch.no_grad()
def evaluate_dynamics(model, eps: TensorDict, *, baseline: MeanChangeBaseline, horizon: int = 24) -> dict:
    """One-step and open-loop ``horizon``-step MSE of ``model`` on the episodes ``eps`` against the
    persistence and mean-change baselines."""
    k = model.k
    vfs, skill = eps["vfs"], eps["skill"]  # [N, H+1, k], [N, H]
    n, H = skill.shape
    horizon = min(horizon, H)
    a = torch.nn.functional.one_hot(skill, getattr(model, "n_actions", k)).float()
    x, y = vfs[:, :-1], vfs[:, 1:]
    net = model.net if hasattr(model, "net") else model
    one = {"model_mse": float(((net(x, a) - y) ** 2).mean()),
           "persistence_mse": float(((x - y) ** 2).mean()),
           "mean_change_mse": float(((baseline(x, a) - y) ** 2).mean())}
    zm = zb = vfs[:, 0]
    err_m, err_b = [], []
    for t in range(horizon):
        zm, zb = net(zm, a[:, t]), baseline(zb, a[:, t])
        err_m.append(((zm - vfs[:, t + 1]) ** 2).mean(-1))
        err_b.append(((zb - vfs[:, t + 1]) ** 2).mean(-1))
    persist = ((vfs[:, :1] - vfs[:, 1 : horizon + 1]) ** 2).mean(-1)
    open_loop = {"model_mse": float(torch.stack(err_m, 1).mean()),
                 "persistence_mse": float(persist.mean()),
                 "mean_change_mse": float(torch.stack(err_b, 1).mean()),
                 "model_mse_by_step": [float(e.mean()) for e in err_m],
                 "persistence_mse_by_step": [float(e) for e in persist.mean(0)]}
    return {"one_step": one, f"open_loop_{horizon}": open_loop, "episodes": n, "horizon": horizon}


def evaluate_dynamics_on_fresh_episodes(model: str | Path | None = None, *, env: str | None = None, data=None,
                                        episodes: int = 500, horizon: int = 24, seed: int = 987,
                                        skills: str | None = None, save_errors: bool = False):
    """``torchrl-stl evaluate-dynamics``: :func:`evaluate_dynamics` on freshly collected episodes.

    Args:
        model: the dynamics folder (``None``: the shipped asset of the skills' env).
        env: whose shipped assets to use (``None``: zones, or with ``skills`` their env; an error if
            ``skills`` were trained for another).
        data: a dataset folder whose episodes fit the mean-change baseline (``None``: as many more
            fresh episodes).
        episodes: fresh held-out episodes to collect and score (with the model's ``tau``).
        horizon: high-level steps per episode, and of the open-loop test.
        seed: the collection's seed.
        skills: the skill folder (``None``: the shipped asset).
        save_errors: also keep the model's one-step errors on the fresh episodes in its folder
            (:func:`save_held_out_errors`): they give its plans' success probabilities.

    Returns:
        ``(model, result)``: the loaded :class:`~torchrl_stl.modules.VFSDynamics` and the result of
        :func:`evaluate_dynamics`.

    Raises:
        DynamicsCheckpointError, FileNotFoundError, ValueError: a bad model or dataset.
    """
    lib = load_skills(skills, env=env)  # skills of another env than --env: an error
    model = load_dynamics(model, skills=lib)  # default: the shipped model of the skills' env, checked against them
    env = contract_of(lib, env).name
    data_tau = model.manifest.get("data", {}).get("tau")  # score on the tau the model was trained for
    if data:
        _, fit_eps, _ = load_dataset(data)
    with tempfile.TemporaryDirectory() as tmp:
        collect(CollectConfig(transitions=(episodes + (0 if data else episodes)) * horizon, horizon=horizon, seed=seed,
                              skills=skills, tau=data_tau, env=env), tmp, progress=False)
        _, fresh, _ = load_dataset(tmp)
    if not data:
        fit_eps, fresh = fresh[episodes:], fresh[:episodes]
    fit = MeanChangeBaseline(*_episodes_to_transitions(fit_eps, model.k), model.n_actions)
    res = evaluate_dynamics(model, fresh[:episodes], baseline=fit, horizon=horizon)
    if save_errors:
        save_held_out_errors(model, fresh[:episodes], source=f"{episodes} fresh episodes of {horizon} options "
                                                              f"(evaluate-dynamics, seed {seed})")
    return model, res


def save_held_out_errors(model: VFSDynamics, eps: TensorDict, *, source: str) -> DynamicsErrors:
    """Measures ``model``'s one-step errors on the episodes ``eps`` (which it must not have been
    trained on) and writes them beside it (``errors.pt``; the manifest's ``"errors"`` says from
    what), leaving its weights as they are. Returns them."""
    x, s, y = _episodes_to_transitions(eps, model.k)
    errors = DynamicsErrors.from_transitions(model, x, torch.nn.functional.one_hot(s, model.n_actions).float(), y)
    folder = Path(model.manifest_path).parent
    errors.save(folder)
    model.errors = errors
    manifest = json.loads(Path(model.manifest_path).read_text())
    manifest["errors"] = {"source": source, **errors.summary()}
    tmp = Path(model.manifest_path).with_name("manifest.json.tmp")
    tmp.write_text(json.dumps(manifest, indent=2, default=str) + "\n")
    tmp.replace(model.manifest_path)
    model.manifest = manifest
    return errors
