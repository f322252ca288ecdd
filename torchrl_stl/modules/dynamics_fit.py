"""Fitting a :class:`~torchrl_stl.modules.VFSDynamics` to collected episodes, and scoring it.

What :func:`~torchrl_stl.recipes.dynamics_training.train_dynamics` runs: the split of a dataset
by episode (:func:`split_episodes`), the transitions of episodes (:func:`episodes_to_transitions`),
one training run's model, optimiser and epochs (:class:`DynamicsFit`), the cross-fitted held-out
errors (:func:`cross_fitted_errors`), and the scores against the persistence and mean-change
baselines (:func:`evaluate_dynamics`, :class:`MeanChangeBaseline`).
"""

from __future__ import annotations

import dataclasses
import hashlib

import torch
from tensordict import TensorDict

from .dynamics import VFSDynamics
from .errors_model import DynamicsErrors
from .options import OptionSet

__all__ = ["DynamicsFit", "MeanChangeBaseline", "split_episodes", "episodes_to_transitions", "data_identity",
           "cross_fitted_errors", "evaluate_dynamics", "held_out_errors", "CHECKPOINT_FORMAT"]

CHECKPOINT_FORMAT = "torchrl_stl.train_dynamics/1"


class MeanChangeBaseline:
    """``Z_t+1 = clamp(Z_t + mean change under action s)``, fitted on training transitions
    (``n_actions``: the skills, or the options, the data was collected with)."""

    def __init__(self, vfs, skill, next_vfs, n_actions: int):
        delta = next_vfs - vfs
        self.mean = torch.stack([delta[skill == i].mean(0) if (skill == i).any() else torch.zeros(vfs.shape[-1])
                                 for i in range(n_actions)])

    def __call__(self, vfs, skill_onehot):
        return (vfs + skill_onehot.float() @ self.mean).clamp(0, 1)


def split_episodes(eps: TensorDict, val_fraction: float, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(train, held-out)`` episode indices: a seeded permutation, ``val_fraction`` of them (at
    least one) held out."""
    n = eps.shape[0]
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed))
    n_val = max(1, int(round(n * val_fraction)))
    return perm[n_val:], perm[:n_val]


def episodes_to_transitions(eps: TensorDict, k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(vfs, skill, next_vfs)`` of every high-level step of the episodes ``eps``."""
    vfs, skill = eps["vfs"], eps["skill"]
    return vfs[:, :-1].reshape(-1, k), skill.reshape(-1), vfs[:, 1:].reshape(-1, k)


def data_identity(eps: TensorDict, meta: dict) -> dict:
    """What a checkpoint records of its dataset: counts, skills, and a digest of the episodes."""
    h = hashlib.sha1()
    for key in ("vfs", "skill"):
        h.update(eps[key].contiguous().numpy().tobytes())
    return {"episodes": int(eps.shape[0]), "k": meta["k"], "skill_names": list(meta["skill_names"]),
            "digest": h.hexdigest()}


class DynamicsFit:
    """One training run of a dynamics model: data split, model, AdamW, the learning-rate schedule,
    the minibatch generator and the loop's state (``epoch``, ``best``, ``best_epoch``,
    ``best_state``, ``history``, ``wall_s``).

    Args:
        cfg: the training settings (a :class:`~torchrl_stl.recipes.DynamicsTrainConfig`; its
            ``device`` already resolved).
        eps: the dataset's episodes.
        meta: the dataset's ``meta.json`` (``k``, ``skill_names``, ``options``).
    """

    def __init__(self, cfg, eps: TensorDict, meta: dict):
        self.cfg, self.meta = cfg, meta
        k = self.k = meta["k"]
        options = OptionSet.from_config(meta["options"]) if meta.get("options") else None
        self.n_actions = options.n if options is not None else k
        tr_idx, va_idx = split_episodes(eps, cfg.val_fraction, cfg.seed)
        if options is not None and not options.has_avoid:
            options = None  # the paper's skills: the model reads the skill one-hot itself
        self.model = VFSDynamics(k, cfg.hidden, ensemble=cfg.ensemble, names=meta["skill_names"], options=options)
        self.model.to(cfg.device)
        self.set_data(eps[tr_idx], eps[va_idx])
        self.net = self.model.net
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.sched = torch.optim.lr_scheduler.ReduceLROnPlateau(self.opt, factor=0.5,
                                                                patience=max(2, cfg.patience // 3))
        self.g = torch.Generator().manual_seed(cfg.seed)
        self.data_id = data_identity(eps, meta)
        self.state = {"epoch": 0, "best": float("inf"), "best_epoch": -1, "best_state": None, "history": [],
                      "wall_s": 0.0}

    def set_data(self, train: TensorDict, val: TensorDict) -> None:
        """The training and held-out episodes, as transitions on the training device."""
        k, n, dev = self.k, self.n_actions, self.cfg.device
        self.x_tr, s_tr, self.y_tr = episodes_to_transitions(train, k)
        self.x_va, s_va, self.y_va = episodes_to_transitions(val, k)
        self.a_tr = torch.nn.functional.one_hot(s_tr, n).float().to(dev)
        self.a_va = torch.nn.functional.one_hot(s_va, n).float().to(dev)
        self.x_tr, self.y_tr, self.x_va, self.y_va = (x.to(dev) for x in (self.x_tr, self.y_tr, self.x_va, self.y_va))

    # ----- checkpoints --------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """The checkpoint: the network, optimiser, schedule, loop state, RNG states (torch's, the
        minibatches'), the config and the data's identity (:func:`data_identity`)."""
        return {"format": CHECKPOINT_FORMAT, "model": self.net.state_dict(), "optim": self.opt.state_dict(),
                "sched": self.sched.state_dict(), "state": self.state,
                "rng": {"torch": torch.get_rng_state(), "minibatch": self.g.get_state()},
                "config": dataclasses.asdict(self.cfg), "data": self.data_id}

    @staticmethod
    def check_format(ck: dict, path) -> None:
        """Raises ValueError unless ``ck`` (read from ``path``) is a dynamics-training checkpoint."""
        if ck.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{path}: not a train-dynamics checkpoint; remove it or train without --resume")

    def check_data(self, ck: dict, path) -> None:
        """Raises ValueError unless the checkpoint ``ck`` (read from ``path``) was trained on this data."""
        if ck["data"] != self.data_id:
            was, now = ck["data"], self.data_id
            what = (f"{was['episodes']} episodes, now {now['episodes']}" if was["episodes"] != now["episodes"]
                    else "other skills" if was["skill_names"] != now["skill_names"] else "other episodes")
            raise ValueError(f"--resume: {path} was trained on other data ({what}); resume on the same --data or "
                             f"train into another --out")

    def load_state_dict(self, ck: dict) -> None:
        """Restores what :meth:`state_dict` gave (and the global torch RNG)."""
        self.net.load_state_dict(ck["model"])
        self.opt.load_state_dict(ck["optim"])
        self.sched.load_state_dict(ck["sched"])
        self.state = ck["state"]
        torch.set_rng_state(ck["rng"]["torch"])
        self.g.set_state(ck["rng"]["minibatch"])

    # ----- training -----------------------------------------------------------------------------
    def patience_out(self) -> bool:
        """Whether ``patience`` epochs passed without a better held-out score."""
        state = self.state
        return bool(state["history"]) and state["epoch"] - state["best_epoch"] >= self.cfg.patience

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

    def best_model(self, data) -> dict:
        """Puts the best epoch's weights into the model, on the CPU; returns their held-out metrics.

        Raises:
            ValueError: no epoch had a finite held-out score (``data`` names the dataset).
        """
        cfg, state = self.cfg, self.state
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
        return metrics


def cross_fitted_errors(cfg, eps: TensorDict, meta: dict, *, epochs: int) -> DynamicsErrors:
    """Every transition's one-step error under a model that never saw its episode: ``K`` models,
    each trained ``epochs`` epochs on the other folds at the configured learning rate (no early stopping
    and no learning-rate schedule: its fold is what it is measured on, so the fold steers nothing).

    Raises:
        ValueError: fewer episodes than folds.
    """
    K, n = cfg.error_folds, eps.shape[0]
    if n < K:
        raise ValueError(f"error_folds = {K} needs at least {K} episodes, the data has {n}")
    folds = torch.randperm(n, generator=torch.Generator().manual_seed(cfg.seed + 1)).chunk(K)
    parts = []
    for i, fold in enumerate(folds):
        rest = torch.cat([f for j, f in enumerate(folds) if j != i])
        torch.manual_seed(cfg.seed + 100 + i)
        t = DynamicsFit(cfg, eps, meta)
        t.set_data(eps[rest], eps[fold])
        for _ in range(epochs):
            t.epoch(schedule=False)
        t.model.to("cpu")
        t.model.net.eval()
        parts.append(DynamicsErrors.from_transitions(t.model, t.x_va.cpu(), t.a_va.cpu(), t.y_va.cpu()))
    return DynamicsErrors(torch.cat([p.pred for p in parts]), torch.cat([p.goal for p in parts]),
                          torch.cat([p.error for p in parts]))


def held_out_errors(model: VFSDynamics, eps: TensorDict) -> DynamicsErrors:
    """``model``'s one-step errors on the episodes ``eps`` (which it must not have been trained on)."""
    x, s, y = episodes_to_transitions(eps, model.k)
    return DynamicsErrors.from_transitions(model, x, torch.nn.functional.one_hot(s, model.n_actions).float(), y)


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
