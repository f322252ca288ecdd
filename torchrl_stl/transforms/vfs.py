"""VFSTransform: observations -> the Value Function Space (the vector of skill values)."""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

__all__ = ["VFSTransform"]


class VFSTransform(Transform):
    """Writes ``"vfs" = [V_1(obs), ..., V_k(obs)]`` (each in [0, 1]) from a :class:`SkillLibrary`.

    The abstraction ``Z(s)`` of the paper. Computed under ``no_grad`` on every step and reset,
    declared in the observation spec, and applied by ``forward`` to samples of a replay buffer
    (both the root and the ``("next", ...)`` entries).

    Args:
        skills: a :class:`~torchrl_stl.modules.SkillLibrary` (anything with ``values(obs)`` and ``k``).
        in_keys: the observation key(s).
        out_keys: the VFS key(s).

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_stl.envs import ZoneEnv
        >>> from torchrl_stl.modules import SkillLibrary
        >>> skills = SkillLibrary(["black", "red", "white", "yellow"], obs_dim=45)
        >>> env = TransformedEnv(ZoneEnv([4], seed=0), VFSTransform(skills))
        >>> env.reset()["vfs"].shape
        torch.Size([4, 4])
    """

    def __init__(self, skills, in_keys: Sequence[NestedKey] | None = None, out_keys: Sequence[NestedKey] | None = None):
        in_keys = ["observation"] if in_keys is None else list(in_keys)
        out_keys = ["vfs"] if out_keys is None else list(out_keys)
        if len(in_keys) != len(out_keys):
            raise ValueError("VFSTransform needs as many out_keys as in_keys")
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.skills = skills

    @property
    def k(self) -> int:
        return self.skills.k

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.skills.values(obs)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = super().forward(tensordict)
        nxt = tensordict.get("next", None)
        if isinstance(nxt, TensorDictBase):
            for in_key, out_key in zip(self.in_keys, self.out_keys):
                obs = nxt.get(in_key, None)
                if obs is not None:
                    nxt.set(out_key, self._apply_transform(obs))
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            src = observation_spec[in_key]
            observation_spec[out_key] = Bounded(0.0, 1.0, shape=(*src.shape[:-1], self.k), dtype=src.dtype,
                                                device=src.device)
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(k={self.k}, in_keys={self.in_keys}, out_keys={self.out_keys})"
