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

import torch
from tensordict import TensorDict

from ..modules.options import OptionSet

__all__ = ["DynamicsTrainConfig", "train_dynamics", "evaluate_dynamics", "MeanChangeBaseline"]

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
        threads: torch threads.
        save_dtype: dtype of the saved weights (``"float32"`` or ``"bfloat16"``).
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


def train_dynamics(cfg: DynamicsTrainConfig, data: str | Path, out: str | Path, *, progress: bool = True) -> dict:
    """Trains a :class:`VFSDynamics` on the dataset in ``data``; saves the best to ``out``."""
    from tqdm.auto import tqdm

    from ..modules.dynamics import VFSDynamics
    from .collect import load_dataset

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    _, eps, meta = load_dataset(data)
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
    best, best_state, best_epoch, history = float("inf"), None, -1, []
    t0 = time.perf_counter()
    bar = tqdm(range(cfg.max_epochs), desc="dynamics", unit="epoch", disable=not progress)
    E = cfg.ensemble
    for epoch in bar:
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
        history.append({"epoch": epoch + 1, "train_mse": train_mse, "val_mse": val})
        bar.set_postfix(train=f"{train_mse:.5f}", val=f"{val:.5f}")
        if val < best - 1e-7:
            best, best_epoch = val, epoch + 1
            best_state = {key: v.clone() for key, v in net.state_dict().items()}
        elif epoch + 1 - best_epoch >= cfg.patience:
            break
    bar.close()
    net.load_state_dict(best_state)
    wall = time.perf_counter() - t0
    persistence = float(((x_va - y_va) ** 2).mean())
    metrics = {"val_one_step_mse": best, "val_persistence_mse": persistence, "best_epoch": best_epoch,
               "epochs_run": len(history), "train_transitions": int(x_tr.shape[0]),
               "val_transitions": int(x_va.shape[0]), "train_wall_s": wall}
    dtype = {"float32": None, "bfloat16": torch.bfloat16}[cfg.save_dtype]
    model.save(out, dtype=dtype, manifest={
        "recipe": "torchrl_stl.recipes.train_dynamics", "command": "torchrl-stl train-dynamics",
        "training_config": dataclasses.asdict(cfg), "data": {"path": str(data), **{key: meta.get(key) for key in (
            "transitions", "episodes", "horizon", "tau", "skill_names")}},
        "val_episode_indices_seed": cfg.seed, "metrics": metrics,
    })
    (Path(out) / "history.json").write_text(json.dumps(history) + "\n")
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

    t = sub.add_parser("train-dynamics", help="train the VFS dynamics model on a collected dataset")
    t.add_argument("--data", default="runs/data")
    t.add_argument("--out", default="runs/dynamics")
    t.add_argument("--config", help="JSON with DynamicsTrainConfig fields")
    t.add_argument("--hidden", help="comma-separated hidden widths, e.g. 1024,1024")
    t.add_argument("--ensemble", type=int)
    t.add_argument("--max-epochs", type=int)
    t.add_argument("--seed", type=int)

    def _train(args):
        from .cli import UserError

        try:
            data = json.loads(Path(args.config).read_text()) if args.config else {}
            if args.hidden:
                data["hidden"] = [int(h) for h in args.hidden.split(",")]
            for key in ("ensemble", "max_epochs", "seed"):
                if getattr(args, key) is not None:
                    data[key] = getattr(args, key)
            if "hidden" in data:
                data["hidden"] = tuple(data["hidden"])
            cfg = DynamicsTrainConfig(**data)
            metrics = train_dynamics(cfg, args.data, args.out)
        except (TypeError, ValueError, FileNotFoundError) as e:
            raise UserError(str(e)) from None
        print(json.dumps(metrics, indent=2))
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
