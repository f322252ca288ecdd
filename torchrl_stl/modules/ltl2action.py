"""LTL2Action's actor-critic: an observation network and a formula encoder, shared, feeding a
Gaussian policy head and a value head (the original's layer sizes).

* env net: ``obs -> 128 -> 64`` (ReLU);
* formula: :class:`~torchrl_stl.modules.ltl_encoder.LTLGraphEncoder` (or the GRU ablation), 32;
* actor: ``cat(64, 32) -> 64 -> 64 -> 64`` (ReLU) ``-> (mean, std)`` with mean ``2 tanh(.)`` and
  std ``softplus(.) + 1e-3``, an independent Normal per action dim (the env clips to [-1, 1]);
  with ``max_std`` the std is ``1e-3 + (max_std - 1e-3) sigmoid(.)`` instead (bounded; see
  :class:`GaussianHead`);
* critic: ``96 -> 64 -> 64 -> 1`` (tanh).
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from .ltl_encoder import LTLGraphEncoder, LTLGRUEncoder

__all__ = ["LTL_IN_KEYS", "GaussianHead", "LTL2ActionTrunk", "make_ltl2action_modules"]

LTL_IN_KEYS = ("observation", "ltl_tokens", "ltl_parent", "ltl_edge")


class LTL2ActionTrunk(nn.Module):
    """``(obs [*B, D], tokens, parent, edge [*B, N]) -> [*B, 64 + 32]`` (env features, formula embedding).

    Args:
        obs_dim: observation size.
        vocab_size: the formula vocabulary's size.
        encoder: ``"rgcn"`` (default) or ``"gru"`` (the ablation).
        impl: the RGCN's implementation (``"scatter"`` or ``"dense"``).
    """

    def __init__(self, obs_dim: int, vocab_size: int, *, encoder: Literal["rgcn", "gru"] = "rgcn",
                 impl: str = "scatter"):
        super().__init__()
        self.env_net = nn.Sequential(nn.Linear(obs_dim, 128), nn.ReLU(), nn.Linear(128, 64), nn.ReLU())
        if encoder == "rgcn":
            self.formula = LTLGraphEncoder(vocab_size, impl=impl)
        elif encoder == "gru":
            self.formula = LTLGRUEncoder(vocab_size)
        else:
            raise ValueError(f"encoder must be 'rgcn' or 'gru', got {encoder!r}")
        self.out_dim = 64 + self.formula.out_dim

    def forward(self, obs, tokens, parent, edge):
        return torch.cat([self.env_net(obs), self.formula(tokens, parent, edge)], -1)


class GaussianHead(nn.Module):
    """``x -> (loc, scale)``: an MLP, then mean ``2 tanh`` and std ``softplus + 1e-3``.

    Args:
        in_dim, action_dim: input and action sizes.
        hidden: the MLP's hidden widths.
        max_std: ``None`` (the original's unbounded softplus) or an upper bound: the std is then
            ``1e-3 + (max_std - 1e-3) * sigmoid(.)``. With actions clipped to [-1, 1] a std above
            about 1 adds no exploration, only entropy, so an entropy bonus can grow it without end.
    """

    def __init__(self, in_dim: int, action_dim: int, hidden=(64, 64, 64), max_std: float | None = None):
        super().__init__()
        if max_std is not None and not max_std > 1e-3:
            raise ValueError(f"max_std must be > 1e-3 or None, got {max_std}")
        self.max_std = max_std
        layers, d = [], in_dim
        for h in hidden:
            layers += [nn.Linear(d, h), nn.ReLU()]
            d = h
        layers.append(nn.Linear(d, 2 * action_dim))
        self.net = nn.Sequential(*layers)

    def forward(self, x):
        mean, std = self.net(x).chunk(2, -1)
        if self.max_std is None:
            return 2.0 * torch.tanh(mean), nn.functional.softplus(std) + 1e-3
        return 2.0 * torch.tanh(mean), 1e-3 + (self.max_std - 1e-3) * torch.sigmoid(std)


def make_ltl2action_modules(obs_dim: int, vocab_size: int, action_spec, *, encoder: str = "rgcn",
                            impl: str = "scatter", max_std: float | None = None):
    """The TorchRL actor-critic: an ``ActorValueOperator`` over the shared trunk.

    Args:
        obs_dim: observation size.
        vocab_size: the formula vocabulary's size.
        action_spec: the env's unbatched action spec (its last dim is the action size).
        encoder, impl: see :class:`LTL2ActionTrunk`.
        max_std: the policy's std bound (:class:`GaussianHead`; ``None``: unbounded, the original).

    Returns:
        ``(actor_value, actor, critic)``: the operator, its policy (a ``ProbabilisticActor`` writing
        ``"action"`` and ``"action_log_prob"``) and its value operator (``"state_value"``).

    Examples:
        >>> from torchrl.data import Bounded
        >>> from tensordict import TensorDict
        >>> av, actor, critic = make_ltl2action_modules(45, 23, Bounded(-1, 1, shape=(2,)))
        >>> td = TensorDict({"observation": torch.zeros(3, 45), "ltl_tokens": torch.tensor([[8] + [0] * 7] * 3),
        ...                  "ltl_parent": torch.full((3, 8), -1), "ltl_edge": torch.zeros(3, 8, dtype=torch.long)}, [3])
        >>> actor(td)["action"].shape, critic(td)["state_value"].shape
        (torch.Size([3, 2]), torch.Size([3, 1]))
    """
    from torchrl.modules import ActorValueOperator, IndependentNormal, ProbabilisticActor, ValueOperator

    act_dim = action_spec.shape[-1]
    trunk = LTL2ActionTrunk(obs_dim, vocab_size, encoder=encoder, impl=impl)
    common = TensorDictModule(trunk, in_keys=list(LTL_IN_KEYS), out_keys=["ltl2action_hidden"])
    head = TensorDictModule(GaussianHead(trunk.out_dim, act_dim, max_std=max_std), in_keys=["ltl2action_hidden"],
                            out_keys=["loc", "scale"])
    actor = ProbabilisticActor(head, in_keys=["loc", "scale"], distribution_class=IndependentNormal,
                               return_log_prob=True, spec=action_spec, safe=False)
    d = trunk.out_dim
    critic_net = nn.Sequential(nn.Linear(d, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, 1))
    value = ValueOperator(critic_net, in_keys=["ltl2action_hidden"])
    av = ActorValueOperator(common, actor, value)
    return av, av.get_policy_operator(), av.get_value_operator()
