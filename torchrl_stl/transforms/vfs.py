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
        skills: a :class:`~torchrl_stl.modules.SkillLibrary` (anything with ``values(obs)`` and ``k``),
            or skills with ``obs_keys`` (:class:`~torchrl_stl.envs.maniskill.pixel_skills.PixelSkillLibrary`),
            which get the sub-tensordict of those keys.
        in_keys: the observation key(s) (fixed to the skills' ``obs_keys`` where they have them).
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
        self._obs_keys = tuple(getattr(skills, "obs_keys", None) or ())
        if self._obs_keys:  # pixel skills: the values of the sub-tensordict of their keys, one output
            if in_keys is not None and tuple(in_keys) != self._obs_keys:
                raise ValueError(f"these skills read {list(self._obs_keys)}; in_keys cannot change that")
            in_keys, out_keys = list(self._obs_keys), ["vfs"] if out_keys is None else list(out_keys)
            if len(out_keys) != 1:
                raise ValueError("VFSTransform over skills with obs_keys writes one out_key")
        else:
            in_keys = ["observation"] if in_keys is None else list(in_keys)
            out_keys = ["vfs"] if out_keys is None else list(out_keys)
            if len(in_keys) != len(out_keys):
                raise ValueError("VFSTransform needs as many out_keys as in_keys")
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.skills = skills

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        if not self._obs_keys:
            return super()._call(next_tensordict)
        if all(key in next_tensordict.keys() for key in self._obs_keys):
            with torch.no_grad():
                next_tensordict.set(self.out_keys[0], self.skills.values(next_tensordict.select(*self._obs_keys)))
        return next_tensordict

    @property
    def k(self) -> int:
        return self.skills.k

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.skills.values(obs)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._obs_keys:
            self._call(tensordict)
            nxt = tensordict.get("next", None)
            if isinstance(nxt, TensorDictBase):
                self._call(nxt)
            return tensordict
        tensordict = super().forward(tensordict)
        nxt = tensordict.get("next", None)
        if isinstance(nxt, TensorDictBase):
            for in_key, out_key in zip(self.in_keys, self.out_keys):
                obs = nxt.get(in_key, None)
                if obs is not None:
                    nxt.set(out_key, self._apply_transform(obs))
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self._obs_keys:
            src = observation_spec[self._obs_keys[-1]]
            observation_spec[self.out_keys[0]] = Bounded(0.0, 1.0, shape=(*observation_spec.shape, self.k),
                                                         dtype=torch.float32, device=src.device)
            return observation_spec
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            src = observation_spec[in_key]
            observation_spec[out_key] = Bounded(0.0, 1.0, shape=(*src.shape[:-1], self.k), dtype=src.dtype,
                                                device=src.device)
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(k={self.k}, in_keys={self.in_keys}, out_keys={self.out_keys})"
