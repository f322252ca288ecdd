"""Recipes: train and evaluate the VFS dynamics (``torchrl-stl train-dynamics`` / ``evaluate-dynamics``).

Training: MSE on the transitions of a collected dataset, split by *episode* into train and
held-out sets, Adam, early stopping on the held-out one-step MSE, the best model saved with a
manifest. Evaluation (on episodes the model never saw): one-step MSE and the MSE of open-loop
multi-step predictions (the planner's use), next to the persistence baseline (Z_t+1 = Z_t) and a
per-skill mean-change baseline (Z_t+1 = clamp(Z_t + mean change of that skill)).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDict

from ..modules.options import OptionSet

__all__ = ["DynamicsTrainConfig", "train_dynamics", "evaluate_dynamics", "MeanChangeBaseline", "CHECKPOINT"]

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
    """

    hidden: tuple = (1024, 1024)
    ensemble: int = 1
    lr: float = 1e-3
    weight_decay: float = 1e-5
    batch_size: int = 512
    max_epochs: int = 200
    patience: int = 15
    val_fraction: float = 0.1
    seed: int = 0
    threads: int = 2
    save_dtype: str = "float32"
    checkpoint_every: int = 1
    stop_after_epochs: int | None = None


CHECKPOINT = "checkpoint.pt"
_CHECKPOINT_FORMAT = "torchrl_stl.train_dynamics/1"
# what a resumed run must share with the checkpoint (the budget, threads and checkpointing may change)
_RESUME_FIELDS = ("hidden", "ensemble", "lr", "weight_decay", "batch_size", "val_fraction", "seed", "save_dtype")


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
    import hashlib

    h = hashlib.sha1()
    for key in ("vfs", "skill"):
        h.update(eps[key].contiguous().numpy().tobytes())
    return {"episodes": int(eps.shape[0]), "k": meta["k"], "skill_names": list(meta["skill_names"]),
            "digest": h.hexdigest()}


def _save_checkpoint(path: Path, payload: dict) -> None:
    """``torch.save`` to a temp file, then ``os.replace``: a kill never leaves half a checkpoint."""
    import os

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
        data: a collected dataset folder (:func:`~torchrl_stl.recipes.collect.collect`).
        out: the model folder (``dynamics.pt``, ``manifest.json``, ``history.json``,
            ``checkpoint.pt``).
        resume: continue from ``out/checkpoint.pt`` (with none, start fresh and say so).
        progress: show a progress bar.
        note: receives one-line notes (resuming, starting fresh, a stale lock taken over);
            default: logged at WARNING.

    Returns:
        The metrics (as in the manifest); with ``cfg.stop_after_epochs`` reached first:
        ``{"paused": True, "epochs_run": ..., "best_epoch": ..., "val_one_step_mse": ...}``.

    Raises:
        ValueError: bad settings; ``resume`` with other settings or data than the checkpoint's.
        FileNotFoundError: no dataset in ``data``.
        RunLockError: another live run is writing ``out``.
    """
    from tqdm.auto import tqdm

    from ..modules.dynamics import VFSDynamics
    from .collect import load_dataset
    from .runlock import RunLock

    note = note or log.warning
    if cfg.max_epochs < 1 or cfg.batch_size < 1 or cfg.checkpoint_every < 1 or cfg.patience < 1:
        raise ValueError("max_epochs, batch_size, patience and checkpoint_every must be positive")
    if not 0.0 < cfg.val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in (0, 1), got {cfg.val_fraction}")
    if cfg.save_dtype not in ("float32", "bfloat16"):
        raise ValueError(f"save_dtype must be float32 or bfloat16, got {cfg.save_dtype!r}")
    cfg = dataclasses.replace(cfg, hidden=tuple(cfg.hidden))
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: not a folder")
    _, eps, meta = load_dataset(data)  # before taking the lock: a missing dataset creates no folder
    with RunLock(out, command="train-dynamics", note=note):
        torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        k = meta["k"]
        options = OptionSet.from_config(meta["options"]) if meta.get("options") else None
        n = options.n if options is not None else k
        tr_idx, va_idx = _split(eps, cfg.val_fraction, cfg.seed)
        x_tr, s_tr, y_tr = _episodes_to_transitions(eps[tr_idx], k)
        x_va, s_va, y_va = _episodes_to_transitions(eps[va_idx], k)
        a_tr = torch.nn.functional.one_hot(s_tr, n).float()
        a_va = torch.nn.functional.one_hot(s_va, n).float()
        if options is not None and not options.has_avoid:
            options = None  # the paper's skills: the model reads the skill one-hot itself
        model = VFSDynamics(k, cfg.hidden, ensemble=cfg.ensemble, names=meta["skill_names"], options=options)
        net = model.net
        opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=max(2, cfg.patience // 3))
        g = torch.Generator().manual_seed(cfg.seed)
        data_id = _data_identity(eps, meta)
        state = {"epoch": 0, "best": float("inf"), "best_epoch": -1, "best_state": None, "history": [],
                 "wall_s": 0.0}
        ckpt_path = out / CHECKPOINT
        if resume and ckpt_path.exists():
            ck = _load_checkpoint(ckpt_path, cfg, data_id)
            net.load_state_dict(ck["model"])
            opt.load_state_dict(ck["optim"])
            sched.load_state_dict(ck["sched"])
            state = ck["state"]
            torch.set_rng_state(ck["rng"]["torch"])
            g.set_state(ck["rng"]["minibatch"])
            threads = ck["config"].get("threads")
            note(f"resuming the training in {out} after epoch {state['epoch']} (best held-out MSE "
                 f"{state['best']:.6g} at epoch {state['best_epoch']})"
                 + (f"; threads changed from {threads} to {cfg.threads}: the last bits may differ from an "
                    f"uninterrupted run" if threads != cfg.threads else ""))
        elif resume:
            note(f"--resume: no checkpoint in {out}; starting fresh")
        elif ckpt_path.exists():
            note(f"{out} holds a checkpoint; training from scratch (pass --resume to continue it)")

        def save_checkpoint():
            _save_checkpoint(ckpt_path, {
                "format": _CHECKPOINT_FORMAT, "model": net.state_dict(), "optim": opt.state_dict(),
                "sched": sched.state_dict(), "state": state,
                "rng": {"torch": torch.get_rng_state(), "minibatch": g.get_state()},
                "config": dataclasses.asdict(cfg), "data": data_id})

        E = cfg.ensemble
        bar = tqdm(total=cfg.max_epochs, initial=min(state["epoch"], cfg.max_epochs), desc="dynamics", unit="epoch",
                   disable=not progress)
        t0, wall0 = time.perf_counter(), state["wall_s"]
        paused = False
        while True:
            epoch = state["epoch"]
            if epoch >= cfg.max_epochs or (state["history"] and epoch - state["best_epoch"] >= cfg.patience):
                break
            if cfg.stop_after_epochs is not None and epoch >= cfg.stop_after_epochs:
                paused = True
                break
            net.train()
            perm = torch.randperm(x_tr.shape[0], generator=g)
            tot = 0.0
            for i in range(0, x_tr.shape[0], cfg.batch_size):
                idx = perm[i : i + cfg.batch_size]
                if E == 1:
                    pred = net.predict_raw(x_tr[idx], a_tr[idx])
                    loss = ((pred - y_tr[idx]) ** 2).sum(-1).mean()
                else:  # every member on its own bootstrap-free shuffle of the same batch
                    pred = net.members_raw(x_tr[idx], a_tr[idx])
                    loss = ((pred - y_tr[idx]) ** 2).sum(-1).mean() * E
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                tot += float(loss.detach()) * idx.numel()
            net.eval()
            with torch.no_grad():
                val = float(((net(x_va, a_va) - y_va) ** 2).mean())
            train_mse = tot / x_tr.shape[0] / k / max(E, 1)
            sched.step(val)
            state["epoch"] = epoch + 1
            state["history"].append({"epoch": epoch + 1, "train_mse": train_mse, "val_mse": val})
            bar.update(1)
            bar.set_postfix(train=f"{train_mse:.5f}", val=f"{val:.5f}")
            if val < state["best"] - 1e-7:
                state["best"], state["best_epoch"] = val, epoch + 1
                state["best_state"] = {key: v.clone() for key, v in net.state_dict().items()}
            state["wall_s"] = wall0 + time.perf_counter() - t0
            if state["epoch"] % cfg.checkpoint_every == 0:
                save_checkpoint()
        bar.close()
        state["wall_s"] = wall0 + time.perf_counter() - t0
        save_checkpoint()  # the last weights (not the best): a larger budget continues from here
        if paused:
            log.info("paused after epoch %d (stop_after_epochs); checkpoint %s", state["epoch"], ckpt_path)
            return {"paused": True, "epochs_run": state["epoch"], "best_epoch": state["best_epoch"],
                    "val_one_step_mse": state["best"], "checkpoint": str(ckpt_path)}
        if state["best_state"] is None:
            raise ValueError(f"the held-out MSE was never finite in {state['epoch']} epochs (NaN or inf in {data}?)")
        net.load_state_dict(state["best_state"])
        persistence = float(((x_va - y_va) ** 2).mean())
        metrics = {"val_one_step_mse": state["best"], "val_persistence_mse": persistence,
                   "best_epoch": state["best_epoch"], "epochs_run": len(state["history"]),
                   "train_transitions": int(x_tr.shape[0]), "val_transitions": int(x_va.shape[0]),
                   "train_wall_s": state["wall_s"]}
        dtype = {"float32": None, "bfloat16": torch.bfloat16}[cfg.save_dtype]
        model.save(out, dtype=dtype, manifest={
            "recipe": "torchrl_stl.recipes.train_dynamics", "command": "torchrl-stl train-dynamics",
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


def add_parsers(sub) -> None:
    from .cli import add_env_argument

    t = sub.add_parser("train-dynamics", help="train the VFS dynamics model on a collected dataset",
                       description="Train the VFS dynamics model on a collected dataset. OUT/checkpoint.pt is "
                       "written every epoch; after a kill, --resume continues it (bit-identical to an "
                       "uninterrupted run).")
    t.add_argument("--data", default="runs/data")
    t.add_argument("--out", default="runs/dynamics")
    t.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt (starts fresh if there is none)")
    t.add_argument("--config", help="JSON with DynamicsTrainConfig fields")
    t.add_argument("--hidden", help="comma-separated hidden widths, e.g. 1024,1024")
    t.add_argument("--ensemble", type=int)
    t.add_argument("--max-epochs", type=int)
    t.add_argument("--seed", type=int, help="seed of the split, the init and the minibatches (default 0)")

    def _train(args):
        import sys

        from .cli import UserError, _shown
        from .runlock import RunLockError

        def note(msg: str) -> None:
            print(f"torchrl-stl: {msg}", file=sys.stderr)

        try:
            data = {}
            if args.config:
                try:
                    data = json.loads(Path(args.config).read_text())
                except json.JSONDecodeError as e:
                    raise ValueError(f"--config {_shown(args.config)}: not valid JSON ({e})") from None
                except OSError as e:
                    raise ValueError(f"--config {_shown(args.config)}: cannot read ({_shown(e.strerror or e)})") from None
            if not isinstance(data, dict):
                raise ValueError(f"--config {args.config}: expected a JSON object of DynamicsTrainConfig fields")
            if args.hidden:
                try:
                    data["hidden"] = [int(h) for h in args.hidden.split(",")]
                except ValueError:
                    raise ValueError(f"--hidden: expected comma-separated integers, got {args.hidden!r}") from None
            for key in ("ensemble", "max_epochs", "seed"):
                if getattr(args, key) is not None:
                    data[key] = getattr(args, key)
            if "hidden" in data:
                data["hidden"] = tuple(data["hidden"])
            known = {f.name for f in dataclasses.fields(DynamicsTrainConfig)}
            unknown = sorted(set(data) - known)
            if unknown:
                raise ValueError(f"unknown DynamicsTrainConfig options {unknown}; known: {sorted(known)}")
            cfg = DynamicsTrainConfig(**data)
            metrics = train_dynamics(cfg, args.data, args.out, resume=args.resume, note=note)
        except (TypeError, ValueError, FileNotFoundError, RunLockError) as e:
            raise UserError(str(e).splitlines()[0] if str(e) else type(e).__name__) from None
        except OSError as e:
            raise UserError(f"{_shown(e.filename or args.out)}: {_shown(e.strerror or e)}") from None
        print(json.dumps(metrics, indent=2))
        if metrics.get("paused"):
            print(f"paused after {metrics['epochs_run']} epochs; checkpoint: {metrics['checkpoint']} (--resume continues)")
        else:
            print(f"model: {args.out}")
        return 0

    t.set_defaults(func=_train)

    e = sub.add_parser("evaluate-dynamics", help="one-step and open-loop errors on fresh episodes vs baselines")
    e.add_argument("--model", help="dynamics folder (default: the shipped asset of --env)")
    add_env_argument(e, "whose shipped assets")
    e.add_argument("--data", help="dataset whose training split fits the mean-change baseline (default: a fresh "
                                   "collection of --fit-episodes)")
    e.add_argument("--episodes", type=int, default=500, help="fresh held-out episodes to collect and score")
    e.add_argument("--horizon", type=int, default=24)
    e.add_argument("--seed", type=int, default=987)
    e.add_argument("--skills", help="skill folder (default: the shipped asset)")
    e.add_argument("--json")
    e.add_argument("--update-manifest", action="store_true",
                   help="record the result under 'evaluation' in the model folder's manifest.json")

    def _eval(args):
        import tempfile

        from ..assets import default_dynamics_path
        from ..modules.dynamics import DynamicsCheckpointError, VFSDynamics
        from .cli import UserError, _write_json
        from .collect import CollectConfig, collect, load_dataset

        try:
            model = VFSDynamics.load(args.model or default_dynamics_path(args.env))
            data_tau = model.manifest.get("data", {}).get("tau")  # score on the tau the model was trained for
            if args.data:
                _, fit_eps, _ = load_dataset(args.data)
            with tempfile.TemporaryDirectory() as tmp:
                cfg = CollectConfig(transitions=(args.episodes + (0 if args.data else args.episodes)) * args.horizon,
                                    horizon=args.horizon, seed=args.seed, skills=args.skills, tau=data_tau,
                                    env=args.env)
                collect(cfg, tmp)
                _, fresh, _ = load_dataset(tmp)
            if not args.data:
                fit_eps, fresh = fresh[args.episodes:], fresh[: args.episodes]
            fresh = fresh[: args.episodes]
            fit = MeanChangeBaseline(*_episodes_to_transitions(fit_eps, model.k), model.n_actions)
        except (DynamicsCheckpointError, FileNotFoundError, ValueError) as err:
            raise UserError(str(err)) from None
        res = evaluate_dynamics(model, fresh, baseline=fit, horizon=args.horizon)
        for name in ("one_step", f"open_loop_{res['horizon']}"):
            r = res[name]
            print(f"{name:>12}: model {r['model_mse']:.5f}   persistence {r['persistence_mse']:.5f}   "
                  f"mean-change {r['mean_change_mse']:.5f}")
        print(f"({res['episodes']} fresh episodes)")
        _write_json(args.json, res)
        if args.update_manifest:
            from .cli import record_evaluation

            record_evaluation(model.manifest_path, res)
        return 0

    e.set_defaults(func=_eval)
