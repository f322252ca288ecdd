"""How sure a plan is: the dynamics' own held-out errors, sampled back onto its predictions.

A deterministic VFS model predicts the *mean* next VFS. Where an option's outcome is two-valued (a
push lands the cube in its disc and the goal value jumps to 1, or it misses), the mean sits between
the two, so a plan's predicted robustness says "violated" for plans that usually succeed. The
:class:`DynamicsErrors` keep the one-step errors ``next - f(vfs, option)`` the model made on
transitions it was not trained on, and turn a plan into ``M`` sampled VFS trajectories: every
step takes the model's prediction plus one held-out error, drawn among the held-out transitions of
the same goal whose *predicted* goal value was nearest to this prediction (a quarter of them, at
least ``neighbours``). The key is the prediction because an outcome that is two-valued makes the
error so: a push predicted at 0.75 that lands needs an error of +0.25, one predicted at 0.95 only
+0.05; and a goal already reached (predicted near 1) draws the small errors of reached goals. The
share of sampled trajectories that satisfy the formula is the plan's success probability
(:meth:`DynamicsErrors.success_probability`), reported beside the predicted robustness.

Steps are drawn independently given the sampled VFS: where failures chain in ways the VFS does not
show (a lost cube fails every later push), the pool's errors mix those chains into every step, and
the chance of a long plan tends to be understated.

Examples:
    >>> import torch

from ..runs import atomic_save
    >>> from torchrl_stl.modules import VFSDynamics
    >>> f = VFSDynamics(2, hidden=(8,))
    >>> vfs, act = torch.rand(40, 2), torch.eye(2)[torch.randint(2, (40,))]
    >>> errs = DynamicsErrors.from_transitions(f, vfs, act, torch.rand(40, 2))
    >>> errs.rollouts(f, torch.rand(3, 2), torch.zeros(3, 4, dtype=torch.long), samples=16).shape
    torch.Size([3, 16, 5, 2])
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

from ..runs import atomic_save

__all__ = ["DynamicsErrors", "ERRORS_FILE"]

ERRORS_FILE = "errors.pt"


class DynamicsErrors:
    """A pool of held-out one-step errors of a VFS dynamics model, grouped by the option's goal.

    Args:
        pred: ``[N, k]`` the model's (clamped) prediction of each held-out transition's next VFS.
        goal: ``[N]`` the goal index of each transition's option.
        error: ``[N, k]`` ``next_vfs - pred``.
        neighbours: the fewest nearest same-goal transitions an error is drawn from.
        share: the share of the goal's transitions an error is drawn from, where that is more.
    """

    def __init__(self, pred: torch.Tensor, goal: torch.Tensor, error: torch.Tensor, *, neighbours: int = 8,
                 share: float = 0.25):
        self.pred = torch.as_tensor(pred, dtype=torch.float32)
        self.goal = torch.as_tensor(goal, dtype=torch.long).reshape(-1)
        self.error = torch.as_tensor(error, dtype=torch.float32)
        self.neighbours, self.share = int(neighbours), float(share)
        n = self.goal.numel()
        if n == 0 or self.pred.shape != self.error.shape or self.pred.dim() != 2 or self.pred.shape[0] != n:
            raise ValueError(f"need N >= 1 transitions with pred and error [N, k] and goal [N]; got pred "
                             f"{tuple(self.pred.shape)}, goal {tuple(self.goal.shape)}, error {tuple(self.error.shape)}")
        if bool(((self.goal < 0) | (self.goal >= self.k)).any()):
            raise ValueError(f"goal indices must be in [0, {self.k})")
        if self.neighbours < 1:
            raise ValueError(f"neighbours must be >= 1, got {neighbours}")
        if not 0.0 <= self.share <= 1.0:
            raise ValueError(f"share must be in [0, 1], got {share}")
        self._by_goal: dict = {}  # (goal, device) -> the goal's pool sorted by predicted value

    @property
    def k(self) -> int:
        return self.pred.shape[1]

    def __len__(self) -> int:
        return self.goal.numel()

    @staticmethod
    def goals_of(model) -> torch.Tensor:
        """``[n_actions]`` the goal index of each of ``model``'s high-level actions."""
        opts = getattr(model, "options", None)
        return opts.goals.clone() if opts is not None else torch.arange(model.k)

    @classmethod
    @torch.no_grad()
    def from_transitions(cls, model, vfs: torch.Tensor, action: torch.Tensor, next_vfs: torch.Tensor, *,
                         neighbours: int = 8, share: float = 0.25) -> "DynamicsErrors":
        """The errors of ``model`` (a :class:`~torchrl_stl.modules.VFSDynamics`) on held-out
        transitions: ``vfs [N, k]``, ``action [N, n]`` one-hot, ``next_vfs [N, k]``."""
        net = model.net
        dev = next(net.parameters()).device
        vfs, action, next_vfs = vfs.float().cpu(), action.float().cpu(), next_vfs.float().cpu()
        pred = net(vfs.to(dev), action.to(dev)).cpu()
        goal = cls.goals_of(model)[action.argmax(-1)]
        return cls(pred, goal, next_vfs - pred, neighbours=neighbours, share=share)

    # ----- sampling -----------------------------------------------------------------------------
    def _sorted(self, gi: int, device) -> tuple[torch.Tensor, torch.Tensor]:
        """Goal ``gi``'s pool (all of it where the goal has none), sorted by the predicted goal
        value: ``(keys [C], errors [C, k])``, cached per device."""
        cache, key = self._by_goal, (gi, str(device))
        if key not in cache:
            cand = (self.goal == gi).nonzero().squeeze(1)
            if cand.numel() == 0:
                cand = torch.arange(len(self))
            keys, order = self.pred[cand, gi].sort()
            cache[key] = (keys.contiguous().to(device), self.error[cand[order]].to(device))
        return cache[key]

    def _draw(self, pred: torch.Tensor, goal: torch.Tensor, g: torch.Generator) -> torch.Tensor:
        """One held-out error per row of ``pred [N, k]`` (goal ``[N]``): uniform among the ``m``
        same-goal pool entries nearest in the predicted goal value (in the pool sorted by it, the
        ``m`` nearest are a window, found by bisection)."""
        out = torch.empty_like(pred)
        for gi in goal.unique().tolist():
            rows = (goal == gi).nonzero().squeeze(1)
            keys, errs = self._sorted(gi, pred.device)
            c = keys.numel()
            m = min(max(self.neighbours, math.ceil(self.share * c)), c)
            lo = _nearest_window(keys, pred[rows, gi].contiguous(), m)
            pick = torch.randint(m, (rows.numel(),), generator=g).to(pred.device)
            out[rows] = errs[lo + pick]
        return out

    @torch.no_grad()
    def rollouts(self, model, vfs0: torch.Tensor, skills: torch.Tensor, *, samples: int = 200,
                 seed: int = 0) -> torch.Tensor:
        """``samples`` sampled VFS trajectories of each plan: ``vfs0 [B, k]``, ``skills [B, H]``
        (action indices) -> ``[B, samples, H + 1, k]`` (the start included)."""
        if vfs0.shape[-1] != self.k:
            raise ValueError(f"vfs0 has {vfs0.shape[-1]} entries, the errors were measured on k = {self.k}")
        net = model.net
        dev = next(net.parameters()).device
        B, H = skills.shape
        g = torch.Generator().manual_seed(int(seed))
        goals = self.goals_of(model).to(dev)
        v = vfs0.float().to(dev)[:, None].expand(B, samples, self.k).reshape(-1, self.k)
        traj = [v]
        eye = torch.eye(net.n_actions, device=dev)
        for t in range(H):
            a = skills[:, t].to(dev)[:, None].expand(B, samples).reshape(-1)
            pred = net(v, eye[a])
            v = (pred + self._draw(pred, goals[a], g)).clamp(0.0, 1.0)
            traj.append(v)
        return torch.stack(traj, 1).reshape(B, samples, H + 1, self.k)

    @torch.no_grad()
    def tree_levels(self, model, vfs0: torch.Tensor, options: torch.Tensor, horizon: int, *, samples: int = 200,
                    seed: int = 0, chunk_rows: int = 2**17) -> list[torch.Tensor]:
        """``samples`` sampled VFS trajectories of *every* sequence of ``horizon`` options out of
        ``options [B, m]`` (action indices, per row), grown as a tree: sequences that share their
        first ``t`` options share their first ``t`` sampled steps (``samples`` per node), so the
        model is called ``m + m**2 + ... + m**H`` times per sample instead of ``H * m**H``, and
        sequences are compared on common draws.

        Returns:
            The sampled states at every depth ``t = 0 .. H``: ``[B, m**t, samples, k]`` (depth 0 the
            start); node ``n``'s children are ``n * m + c`` for the options ``c`` in order.
            :meth:`tree_trajectories` reads the sequences' trajectories out of them.

        The model sees at most ``chunk_rows`` rows at once (bounds the memory of a large tree).
        """
        if vfs0.shape[-1] != self.k:
            raise ValueError(f"vfs0 has {vfs0.shape[-1]} entries, the errors were measured on k = {self.k}")
        net = model.net
        dev = next(net.parameters()).device
        B, m = options.shape
        H, S, k = int(horizon), int(samples), self.k
        g = torch.Generator().manual_seed(int(seed))
        goals = self.goals_of(model).to(dev)
        eye = torch.eye(net.n_actions, device=dev)
        opts = options.to(dev)
        v = vfs0.float().to(dev)[:, None, None].expand(B, 1, S, k)  # [B, nodes, S, k]
        levels = [v]
        for _ in range(H):
            n = v.shape[1]
            a = opts[:, None, :, None].expand(B, n, m, S).reshape(-1)
            flat = v[:, :, None].expand(B, n, m, S, k).reshape(-1, k)
            nxt = torch.empty_like(flat)
            for i in range(0, flat.shape[0], int(chunk_rows)):
                rows = slice(i, i + int(chunk_rows))
                pred = net(flat[rows], eye[a[rows]])
                nxt[rows] = (pred + self._draw(pred, goals[a[rows]], g)).clamp(0.0, 1.0)
            v = nxt.reshape(B, n * m, S, k)
            levels.append(v)
        return levels

    @staticmethod
    def tree_trajectories(levels: list[torch.Tensor], start: int = 0, stop: int | None = None) -> torch.Tensor:
        """The sampled trajectories of the sequences ``start .. stop - 1`` (in the order of
        :func:`~torchrl_stl.modules.planners.all_sequences`: the first option the most significant
        digit) of a tree (:meth:`tree_levels`): ``[B, stop - start, samples, H + 1, k]``."""
        leaves = levels[-1].shape[1]
        stop = leaves if stop is None else int(stop)
        idx = torch.arange(int(start), stop, device=levels[0].device)
        return torch.stack([lv[:, idx // (leaves // lv.shape[1])] for lv in levels], 3)

    def tree_rollouts(self, model, vfs0: torch.Tensor, options: torch.Tensor, horizon: int, *, samples: int = 200,
                      seed: int = 0) -> torch.Tensor:
        """All of a tree's trajectories (:meth:`tree_levels`, :meth:`tree_trajectories`):
        ``[B, m**H, samples, H + 1, k]``."""
        return self.tree_trajectories(self.tree_levels(model, vfs0, options, horizon, samples=samples, seed=seed))

    @torch.no_grad()
    def success_probability(self, model, objective, vfs0: torch.Tensor, skills: torch.Tensor, *,
                            samples: int = 200, seed: int = 0) -> torch.Tensor:
        """``[B]``: the share of ``samples`` sampled trajectories of each plan with
        ``objective(traj) > 0`` (``objective``: ``[B, M, T, k] -> [B, M]``, e.g. an
        :class:`~torchrl_stl.modules.planners.STLObjective`)."""
        traj = self.rollouts(model, vfs0, skills, samples=samples, seed=seed)
        return (objective(traj) > 0).float().mean(-1).cpu()

    # ----- files --------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"pred": self.pred, "goal": self.goal, "error": self.error, "neighbours": self.neighbours,
                "share": self.share}

    @classmethod
    def from_state_dict(cls, state: dict) -> "DynamicsErrors":
        return cls(state["pred"], state["goal"], state["error"], neighbours=state["neighbours"],
                   share=state.get("share", 0.25))

    def save(self, directory: str | Path) -> Path:
        return atomic_save(self.state_dict(), Path(directory) / ERRORS_FILE)

    def summary(self) -> dict:
        """What a manifest records of the pool."""
        return {"file": ERRORS_FILE, "transitions": len(self), "neighbours": self.neighbours, "share": self.share,
                "per_goal": torch.bincount(self.goal, minlength=self.k).tolist(),
                "mean_abs_error": float(self.error.abs().mean())}


def _nearest_window(keys: torch.Tensor, q: torch.Tensor, m: int) -> torch.Tensor:
    """``[Q]`` the start of the window ``keys[lo : lo + m]`` of the ``m`` entries of the sorted
    ``keys [C]`` nearest to each query ``q [Q]``: the first ``lo`` whose left end is no farther
    from the query than the entry just past its right end."""
    c = keys.numel()
    pos = torch.searchsorted(keys, q)
    lo_l, lo_r = (pos - m).clamp(0, c - m), pos.clamp(0, c - m)
    while bool((lo_l < lo_r).any()):
        mid = (lo_l + lo_r) // 2
        right = (mid + m).clamp(max=c - 1)
        ok = (mid + m >= c) | (q - keys[mid] <= keys[right] - q)
        lo_r = torch.where(ok, mid, lo_r)
        lo_l = torch.where(ok, lo_l, mid + 1)
    return lo_l
