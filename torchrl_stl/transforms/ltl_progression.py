"""LTLProgressionTransform: an LTL task per env, progressed at every step (LTL2Action's env wrapper).

Each env of the batch carries its current formula in the tensordict, as an id into the
transform's :class:`~torchrl_stl.ltl.FormulaTable` and as the tree tensors the encoder reads. After
every step the formula is progressed through the step's truth assignment (the colours the robot is
inside, ZoneEnv's ``"inside"``); the reward is +1 when it becomes ``True``, -1 when it becomes
``False`` and 0 otherwise, and both decided cases end the episode (``terminated``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Literal

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.transforms import Transform

from ..ltl import LTL, FormulaTable, LTLVocabulary

__all__ = ["LTL_KEYS", "LTLProgressionTransform"]

# out key name -> FormulaTable.graph entry
LTL_KEYS = {"ltl_tokens": "tokens", "ltl_parent": "parent", "ltl_edge": "edge"}


class LTLProgressionTransform(Transform):
    """Samples an LTL task per env at reset and progresses it after every step.

    Args:
        props: proposition names in the order of the truth-value key's last dim (ZoneEnv: its
            ``colors``).
        sampler: ``sampler(n, generator=g) -> list of n formulas`` drawn at every (partial) reset,
            e.g. :class:`~torchrl_stl.ltl.UntilSampler`. ``None``: every reset must be given the
            formulas by :meth:`set_formulas` afterwards (evaluation).

    Keyword Args:
        inside_key: the ``[*B, P]`` bool truth values of the step (ZoneEnv ``"inside"``).
        max_nodes: nodes a formula tree may have (padding length of the tree tensors).
        max_props: the vocabulary's proposition slots.
        progression: ``"on"`` (progress after every step: LTL2Action) or ``"off"`` (the formula
            stays as given; reward 0 and no termination: the STLSP paper's inference setting).
        seed: seed of the formula sampler.

    Keys written at reset and every step (``N = max_nodes``):
        * ``"ltl_id"`` ``[*B]`` long: the formula's id in :attr:`table` (0 ``False``, 1 ``True``).
        * ``"ltl_tokens"``, ``"ltl_parent"``, ``"ltl_edge"`` ``[*B, N]`` long: the tree
          (see :mod:`torchrl_stl.ltl.graph`).
        * ``"reward"`` (+1 / -1 / 0, replacing the env's), ``"terminated"`` and ``"done"`` (or-ed
          with "the formula was decided").

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_stl.envs import ZoneEnv
        >>> from torchrl_stl.ltl import UntilSampler
        >>> base = ZoneEnv([4], seed=0)
        >>> env = TransformedEnv(base, LTLProgressionTransform(base.colors, UntilSampler(base.colors), seed=0))
        >>> td = env.rollout(3)
        >>> td["next", "ltl_tokens"].shape, td["next", "reward"].shape
        (torch.Size([4, 3, 32]), torch.Size([4, 3, 1]))
    """

    def __init__(self, props: Sequence[str], sampler: Callable[..., list] | None = None, *,
                 inside_key: str = "inside", max_nodes: int = 32, max_props: int = 13,
                 progression: Literal["on", "off"] = "on", seed: int | None = None):
        if progression not in ("on", "off"):
            raise ValueError(f"progression must be 'on' or 'off', got {progression!r}")
        super().__init__(in_keys=[inside_key], out_keys=["ltl_id", *LTL_KEYS])
        self.inside_key, self.sampler, self.progression = inside_key, sampler, progression
        self.vocab = LTLVocabulary(props, max_props=max_props)
        self.table = FormulaTable(self.vocab, max_nodes=max_nodes)
        self.max_nodes = int(max_nodes)
        self.rng = torch.Generator()
        self.rng.manual_seed(int(seed) if seed is not None else int(torch.randint(2**31, ()).item()))

    # ----- tensors --------------------------------------------------------------------------------
    def write_ids(self, td: TensorDictBase, ids: torch.Tensor) -> TensorDictBase:
        """Writes formula ids ``[*B]`` and their tree tensors into ``td`` (returned)."""
        td.set("ltl_id", ids)
        for key, name in LTL_KEYS.items():
            td.set(key, self.table.graph(ids)[name])
        return td

    def set_formulas(self, tensordict: TensorDictBase, formulas: Sequence[LTL]) -> TensorDictBase:
        """Writes the given formulas (one per env, flattened batch order) into ``tensordict``."""
        n = tensordict.numel()
        if len(formulas) != n:
            raise ValueError(f"{len(formulas)} formulas for a batch of {n} envs")
        ids = self.table.intern_all(formulas).reshape(tensordict.batch_size)
        return self.write_ids(tensordict, ids)

    def formulas(self, tensordict: TensorDictBase) -> list[LTL]:
        """The current formulas of ``tensordict`` (flattened batch order)."""
        return [self.table.formulas[i] for i in tensordict.get("ltl_id").reshape(-1).tolist()]

    # ----- env hooks ------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        shape = tensordict_reset.batch_size
        n = tensordict_reset.numel()
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(n, -1).any(-1)
        old = tensordict.get("ltl_id", None) if tensordict is not None else None
        if old is None or mask is None:
            ids = torch.full((n,), FormulaTable.TRUE_ID, dtype=torch.long)
            mask = torch.ones(n, dtype=torch.bool)
        else:
            ids = old.reshape(n).clone()
        k = int(mask.sum())
        if k and self.sampler is not None:
            ids[mask] = self.table.intern_all(self.sampler(k, generator=self.rng))
        return self.write_ids(tensordict_reset, ids.reshape(shape))

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        ids = tensordict.get("ltl_id")
        if self.progression == "off":
            self.write_ids(next_tensordict, ids)
            next_tensordict.set("reward", torch.zeros_like(next_tensordict.get("reward")))
            return next_tensordict
        new = self.table.progress_ids(ids, next_tensordict.get(self.inside_key))
        self.write_ids(next_tensordict, new)
        won = (new == FormulaTable.TRUE_ID)[..., None]
        lost = (new == FormulaTable.FALSE_ID)[..., None]
        reward = next_tensordict.get("reward")
        next_tensordict.set("reward", won.to(reward.dtype) - lost.to(reward.dtype))
        decided = won | lost
        next_tensordict.set("terminated", next_tensordict.get("terminated") | decided)
        next_tensordict.set("done", next_tensordict.get("done") | decided)
        if "truncated" in next_tensordict.keys():
            next_tensordict.set("truncated", next_tensordict.get("truncated") & ~decided)
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        B, dev = observation_spec.shape, observation_spec.device
        N = self.max_nodes
        observation_spec["ltl_id"] = Unbounded(shape=B, dtype=torch.long, device=dev)
        observation_spec["ltl_tokens"] = Bounded(0, self.vocab.size - 1, shape=(*B, N), dtype=torch.long, device=dev)
        observation_spec["ltl_parent"] = Bounded(-1, N - 1, shape=(*B, N), dtype=torch.long, device=dev)
        observation_spec["ltl_edge"] = Bounded(0, 3, shape=(*B, N), dtype=torch.long, device=dev)
        return observation_spec

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(props={self.vocab.props}, progression={self.progression!r}, "
                f"formulas={len(self.table)})")
