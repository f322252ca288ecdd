"""VFSWorldModelEnv: imagined high-level steps in the Value Function Space."""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded, Composite, OneHot, Unbounded
from torchrl.envs import ModelBasedEnvBase

from ._specs import done_spec

__all__ = ["VFSWorldModelEnv"]


class _WithZeroReward(TensorDictModuleBase):
    """Runs the dynamics and writes a zero reward (a world model must write a reward key)."""

    def __init__(self, dynamics, reward_key="reward"):
        super().__init__()
        self.dynamics, self.reward_key = dynamics, reward_key
        self.in_keys = list(dynamics.in_keys)
        self.out_keys = list(dynamics.out_keys) + [reward_key]

    def forward(self, tensordict):
        tensordict = self.dynamics(tensordict)
        vfs = tensordict.get(self.dynamics.out_keys[0])
        tensordict.set(self.reward_key, vfs.new_zeros((*vfs.shape[:-1], 1)))
        return tensordict


class VFSWorldModelEnv(ModelBasedEnvBase):
    """A model env whose state is the VFS and whose step is one prediction of a VFS dynamics model.

    Action: a one-hot over the model's high-level actions under ``"action"`` (the ``k`` skills, or
    the options of ``dynamics.options``). Reward: zero (STL robustness is not
    additive over time; planners score whole trajectories, see :mod:`torchrl_stl.modules.planners`).
    Never done. Not batch-locked: the reset tensordict sets the batch (planners expand the current
    VFS over their candidates).

    Args:
        dynamics: a :class:`~torchrl_stl.modules.VFSDynamics` (reads ``"vfs"`` and ``"action"``,
            writes ``"vfs"``).

    Keyword Args:
        names: skill names (default: the model's).
        device: device of the env.

    Reset: ``env.reset(TensorDict({"vfs": z0}, batch))`` starts from ``z0``; without it the start
    VFS is drawn uniformly in [0, 1].

    Examples:
        >>> from torchrl_stl.modules import VFSDynamics
        >>> env = VFSWorldModelEnv(VFSDynamics(4, hidden=(32,)))
        >>> td = env.reset(TensorDict({"vfs": torch.full((5, 4), 0.5)}, [5]))
        >>> env.rollout(3, auto_reset=False, tensordict=td)["next", "vfs"].shape
        torch.Size([5, 3, 4])
    """

    def __init__(self, dynamics, *, names: Sequence[str] | None = None, device="cpu"):
        super().__init__(_WithZeroReward(dynamics), device=device, batch_size=torch.Size([]))
        self.dynamics = dynamics
        self.k = dynamics.k
        self.names = tuple(names) if names is not None else (getattr(dynamics, "names", None) or
                                                             tuple(f"skill{i}" for i in range(self.k)))
        k = self.k
        self.observation_spec = Composite(vfs=Bounded(0.0, 1.0, shape=(k,), dtype=torch.float32, device=device),
                                          shape=())
        self.state_spec = Composite(vfs=Bounded(0.0, 1.0, shape=(k,), dtype=torch.float32, device=device), shape=())
        n = getattr(dynamics, "n_actions", k)
        self.action_spec = OneHot(n, shape=(n,), dtype=torch.int64, device=device)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32, device=device)
        self.done_spec = done_spec((), device)
        self._rng = torch.Generator(device=device)
        self._rng.manual_seed(0)

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._rng.manual_seed(int(seed))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        batch = tensordict.batch_size if tensordict is not None else self.batch_size
        vfs = tensordict.get("vfs", None) if tensordict is not None else None
        if vfs is None:
            vfs = torch.rand((*batch, self.k), generator=self._rng, device=self.device)
        elif vfs.shape[-1] != self.k:
            raise ValueError(f"reset 'vfs' has {vfs.shape[-1]} entries, the model expects k = {self.k}")
        done = torch.zeros((*batch, 1), dtype=torch.bool, device=self.device)
        return TensorDict({"vfs": vfs.to(torch.float32), "done": done, "terminated": done.clone(),
                           "truncated": done.clone()}, batch_size=batch, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = super()._step(tensordict)
        done = torch.zeros((*tensordict.batch_size, 1), dtype=torch.bool, device=self.device)
        out.update({"done": done, "terminated": done.clone(), "truncated": done.clone()})
        return out
