"""DeepLTL's actor-critic: a policy conditioned on a reach-avoid sequence (the paper's zones sizes).

* env net: ``obs -> 128 -> 64`` (tanh after each layer);
* sequence encoder (:class:`ReachAvoidEncoder`): per step, the reach set and the avoid set each
  through DeepSets (the sum of the members' 16-dimensional token embeddings, then
  ``16 -> 32 -> 16`` with ReLU after each layer), the two concatenated (32), then a GRU (hidden 32)
  over the steps from the last one to the current one, whose final state is the embedding;
* actor: ``cat(64, 32) -> 64 -> 64 -> 64`` (ReLU), mean ``tanh(linear)``, std
  ``softplus(tanh(linear)) + 1e-3`` (state dependent), an independent Normal per action dim;
* critic: ``96 -> 64 -> 64 -> 1`` (tanh).

The linear layers start with zero biases, and orthogonal weights in the env net, the actor and the
critic (the set network's weights, the embedding and the GRU keep PyTorch's default). DeepLTL's epsilon action (a jump of its
limit-deterministic automaton, for infinite-horizon tasks) has no place in the finite fragment
and is left out.

At test time :func:`choose_sequences` picks, per env, the candidate sequence (from
:meth:`~torchrl_stl.ltl.automaton.DFA.sequences`) whose value the critic rates highest in the
env's current state; :class:`SequenceController` does it over a batch of envs, choosing again
whenever an env's automaton state changes (as the original's agent).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn

from ..ltl.curriculum import PAD, encode_sequences

__all__ = ["DEEPLTL_IN_KEYS", "DeepLTLGaussianHead", "DeepLTLTrunk", "ReachAvoidEncoder", "SequenceController",
           "choose_sequences", "make_deepltl_modules"]

DEEPLTL_IN_KEYS = ("observation", "ra_sets", "ra_len")


def _mlp(sizes: Sequence[int], act: type[nn.Module], *, final: bool = True, orthogonal: bool = True) -> nn.Sequential:
    layers = []
    for i in range(len(sizes) - 1):
        lin = nn.Linear(sizes[i], sizes[i + 1])
        if orthogonal:
            nn.init.orthogonal_(lin.weight)
        nn.init.zeros_(lin.bias)
        layers.append(lin)
        if final or i < len(sizes) - 2:
            layers.append(act())
    return nn.Sequential(*layers)


class ReachAvoidEncoder(nn.Module):
    """``(sets [*B, L, 2, V], lens [*B]) -> [*B, 2 * set_layers[-1]]``: DeepSets per set, GRU over the steps.

    Args:
        vocab_size: ``V``, the tokens (:func:`~torchrl_stl.ltl.curriculum.encode_sequences`).
        embed_dim: token embedding size (``PAD`` embeds to zero).
        set_layers: the DeepSets MLP's widths after the sum.
        rnn_layers: GRU layers.

    Examples:
        >>> enc = ReachAvoidEncoder(8)
        >>> enc(torch.zeros(3, 4, 2, 8, dtype=torch.bool), torch.tensor([1, 2, 4])).shape
        torch.Size([3, 32])
    """

    def __init__(self, vocab_size: int, *, embed_dim: int = 16, set_layers: Sequence[int] = (32, 16),
                 rnn_layers: int = 1):
        super().__init__()
        self.embedding = nn.Embedding(vocab_size, embed_dim, padding_idx=PAD)
        self.set_net = _mlp([embed_dim, *set_layers], nn.ReLU, orthogonal=False)
        d = 2 * set_layers[-1]
        self.rnn = nn.GRU(d, d, num_layers=rnn_layers, batch_first=True)
        self.out_dim = d

    def set_embedding(self, sets: torch.Tensor) -> torch.Tensor:
        """``[*, V]`` multi-hot -> ``[*, set_layers[-1]]``: the sum of the members' embeddings, then the MLP."""
        return self.set_net(sets.to(self.embedding.weight.dtype) @ self.embedding.weight)

    def forward(self, sets: torch.Tensor, lens: torch.Tensor) -> torch.Tensor:
        batch = sets.shape[:-3]
        L = sets.shape[-3]
        sets = sets.reshape(-1, L, *sets.shape[-2:])
        lens = lens.reshape(-1).clamp(1, L)  # a finished sequence (terminal state) reads as its padding step
        x = self.set_embedding(sets).flatten(-2)  # [N, L, 2 * S]: cat(reach, avoid)
        # the GRU reads the steps last to first, so the current step comes last (as DeepLTL)
        idx = (lens[:, None] - 1 - torch.arange(L, device=lens.device)).clamp(min=0)
        x = x.gather(1, idx[..., None].expand(-1, -1, x.shape[-1]))
        packed = nn.utils.rnn.pack_padded_sequence(x, lens.cpu(), batch_first=True, enforce_sorted=False)
        _, h = self.rnn(packed)
        return h[-1].reshape(*batch, self.out_dim)


class DeepLTLTrunk(nn.Module):
    """``(obs [*B, D], sets, lens) -> [*B, 64 + 32]``: env features and sequence embedding.

    Args:
        obs_dim: observation size.
        vocab_size: the sequence tokens.
        env_layers: the env net's widths.
        embed_dim, set_layers, rnn_layers: :class:`ReachAvoidEncoder`'s.
    """

    def __init__(self, obs_dim: int, vocab_size: int, *, env_layers: Sequence[int] = (128, 64), embed_dim: int = 16,
                 set_layers: Sequence[int] = (32, 16), rnn_layers: int = 1):
        super().__init__()
        self.env_net = _mlp([obs_dim, *env_layers], nn.Tanh)
        self.sequence = ReachAvoidEncoder(vocab_size, embed_dim=embed_dim, set_layers=set_layers,
                                          rnn_layers=rnn_layers)
        self.out_dim = env_layers[-1] + self.sequence.out_dim

    def forward(self, obs, sets, lens):
        return torch.cat([self.env_net(obs), self.sequence(sets, lens)], -1)


class DeepLTLGaussianHead(nn.Module):
    """``x -> (loc, scale)``: a ReLU MLP, mean ``tanh(linear)``, std ``softplus(tanh(linear)) + 1e-3``.

    Args:
        in_dim, action_dim: input and action sizes.
        hidden: the MLP's widths.
    """

    def __init__(self, in_dim: int, action_dim: int, hidden: Sequence[int] = (64, 64, 64)):
        super().__init__()
        self.enc = _mlp([in_dim, *hidden], nn.ReLU)
        self.mu = _mlp([hidden[-1], action_dim], nn.Tanh)
        self.std = _mlp([hidden[-1], action_dim], nn.Tanh)

    def forward(self, x):
        h = self.enc(x)
        return self.mu(h), nn.functional.softplus(self.std(h)) + 1e-3


def make_deepltl_modules(obs_dim: int, vocab_size: int, action_spec, **trunk_kwargs):
    """The TorchRL actor-critic: an ``ActorValueOperator`` over the shared trunk.

    Args:
        obs_dim: observation size.
        vocab_size: the sequence tokens (``ReachAvoidTransform.vocab_size``).
        action_spec: the env's unbatched action spec (its last dim is the action size).
        **trunk_kwargs: :class:`DeepLTLTrunk`'s sizes.

    Returns:
        ``(actor_value, actor, critic)``: the operator, its policy (a ``ProbabilisticActor``
        reading ``"observation"``, ``"ra_sets"``, ``"ra_len"`` and writing ``"action"`` and
        ``"action_log_prob"``) and its value operator (``"state_value"``).

    Examples:
        >>> from torchrl.data import Bounded
        >>> from tensordict import TensorDict
        >>> av, actor, critic = make_deepltl_modules(45, 8, Bounded(-1, 1, shape=(2,)))
        >>> td = TensorDict({"observation": torch.zeros(3, 45), "ra_sets": torch.zeros(3, 4, 2, 8, dtype=torch.bool),
        ...                  "ra_len": torch.ones(3, dtype=torch.long)}, [3])
        >>> actor(td)["action"].shape, critic(td)["state_value"].shape
        (torch.Size([3, 2]), torch.Size([3, 1]))
    """
    from torchrl.modules import ActorValueOperator, IndependentNormal, ProbabilisticActor, ValueOperator

    act_dim = action_spec.shape[-1]
    trunk = DeepLTLTrunk(obs_dim, vocab_size, **trunk_kwargs)
    common = TensorDictModule(trunk, in_keys=list(DEEPLTL_IN_KEYS), out_keys=["deepltl_hidden"])
    head = TensorDictModule(DeepLTLGaussianHead(trunk.out_dim, act_dim), in_keys=["deepltl_hidden"],
                            out_keys=["loc", "scale"])
    actor = ProbabilisticActor(head, in_keys=["loc", "scale"], distribution_class=IndependentNormal,
                               return_log_prob=True, spec=action_spec, safe=False)
    value = ValueOperator(_mlp([trunk.out_dim, 64, 64, 1], nn.Tanh, final=False), in_keys=["deepltl_hidden"])
    av = ActorValueOperator(common, actor, value)
    return av, av.get_policy_operator(), av.get_value_operator()


@torch.no_grad()
def choose_sequences(critic, tensordict: TensorDictBase, candidates: Sequence[Sequence[tuple]],
                     alphabet: Sequence[frozenset], *, max_len: int) -> tuple[list[int], list[list[float]]]:
    """DeepLTL's test-time choice: per env, the candidate sequence of the highest value.

    Args:
        critic: the value operator (reads ``"observation"``, ``"ra_sets"``, ``"ra_len"``, writes ``"state_value"``).
        tensordict: the envs' current state, batch ``[n]`` (flat).
        candidates: per env a non-empty list of sequences (e.g. ``dfa.sequences(state)``).
        alphabet: the letters of the encoding.
        max_len: the encoding's padded length (the transform's).

    Returns:
        ``(choice, values)``: per env the index of the chosen candidate, and every candidate's value.

    Raises:
        ValueError: an env without candidates, or a candidate longer than ``max_len``.
    """
    n = tensordict.numel()
    if len(candidates) != n:
        raise ValueError(f"{len(candidates)} candidate lists for a batch of {n} envs")
    if any(not c for c in candidates):
        raise ValueError("an env has no candidate sequence (its automaton state cannot reach acceptance)")
    owner = torch.tensor([i for i, c in enumerate(candidates) for _ in c])
    flat = [s for c in candidates for s in c]
    sets, lens = encode_sequences(flat, alphabet, max_len=max_len)
    td = tensordict.reshape(-1)[owner].select("observation").clone()
    td.set("ra_sets", sets)
    td.set("ra_len", lens)
    vals = critic(td).get("state_value").reshape(-1).tolist()
    choice, values, k = [], [], 0
    for c in candidates:
        v = vals[k:k + len(c)]
        k += len(c)
        choice.append(max(range(len(v)), key=v.__getitem__))
        values.append(v)
    return choice, values


class SequenceController:
    """DeepLTL at test time over a batch of envs: one DFA per env, advanced by every step's truth
    assignment; at the start and whenever an env's automaton state changes, its sequences are read
    off the DFA (with the value-based avoid refinement), the one of the highest value is chosen and
    written into the tensordict the actor reads.

    Args:
        critic: the value operator.
        dfas: one :class:`~torchrl_stl.ltl.automaton.DFA` per env (flattened batch order), all over
            the same alphabet.
        props: proposition names in the order of the truth-value key's last dim.

    Keyword Args:
        max_len: the encoding's padded length (the policy's training ``max_len``).
        inside_key: the ``[*B, P]`` bool truth values of the step just taken.
        threshold: the value gap of DeepLTL's avoid refinement (see
            :meth:`~torchrl_stl.ltl.automaton.DFA.sequences`; ``None``: no refinement).

    Attributes:
        states: the current automaton state per env.
        sequences: the chosen sequence per env (``None`` once accepted or dead).
    """

    def __init__(self, critic, dfas: Sequence, props: Sequence[str], *, max_len: int, inside_key: str = "inside",
                 threshold: float | None = 0.4):
        if not dfas:
            raise ValueError("no automaton given")
        self.critic, self.dfas, self.props = critic, list(dfas), tuple(props)
        self.alphabet = self.dfas[0].alphabet
        if any(d.alphabet != self.alphabet for d in self.dfas):
            raise ValueError("the automata must share one alphabet")
        self.max_len, self.inside_key, self.threshold = int(max_len), inside_key, threshold
        self.states = [d.initial for d in self.dfas]
        self.sequences: list = [None] * len(self.dfas)

    @property
    def accepted(self) -> torch.Tensor:
        """``[n]`` bool: the env's automaton reached acceptance."""
        return torch.tensor([s == d.accepting for s, d in zip(self.states, self.dfas)])

    @property
    def violated(self) -> torch.Tensor:
        """``[n]`` bool: the env's automaton is in a dead state."""
        return torch.tensor([s in d.dead for s, d in zip(self.states, self.dfas)])

    def value_fn(self, td: TensorDictBase, i: int):
        """``seqs -> values``: the critic's value of sequences in env ``i``'s current state."""
        row = td.reshape(-1)[i : i + 1]

        def value(seqs):
            choice, values = choose_sequences(self.critic, row, [list(seqs)], self.alphabet, max_len=self.max_len)
            return values[0]

        return value

    def _write(self, td: TensorDictBase, envs: list[int]) -> None:
        for i in envs:
            dfa, s = self.dfas[i], self.states[i]
            if s == dfa.accepting or s in dfa.dead:
                self.sequences[i] = None
                continue
            value = self.value_fn(td, i)
            cands = dfa.sequences(s, value=value if self.threshold is not None else None,
                                  threshold=self.threshold if self.threshold is not None else 0.0)
            vals = value(cands)
            self.sequences[i] = cands[max(range(len(cands)), key=vals.__getitem__)]
        seqs = [s if s is not None else () for s in self.sequences]
        sets, lens = encode_sequences(seqs, self.alphabet, max_len=self.max_len)
        td.set("ra_sets", sets.reshape(*td.batch_size, *sets.shape[1:]))
        td.set("ra_len", lens.reshape(td.batch_size))

    def reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Starts every automaton at its initial state and chooses the first sequences (``tensordict`` returned)."""
        if tensordict.numel() != len(self.dfas):
            raise ValueError(f"{len(self.dfas)} automata for a batch of {tensordict.numel()} envs")
        self.states = [d.initial for d in self.dfas]
        self._write(tensordict, list(range(len(self.dfas))))
        return tensordict

    def update(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Advances the automata by the step's assignment (``tensordict[inside_key]``, the state
        after the step) and chooses again where the state changed (``tensordict`` returned)."""
        inside = tensordict.get(self.inside_key).reshape(len(self.dfas), -1).tolist()
        changed = []
        for i, row in enumerate(inside):
            a = frozenset(p for p, v in zip(self.props, row) if v)
            new = self.dfas[i].step(self.states[i], a)
            if new != self.states[i]:
                self.states[i] = new
                changed.append(i)
        if changed:
            self._write(tensordict, changed)
        else:
            seqs = [s if s is not None else () for s in self.sequences]
            sets, lens = encode_sequences(seqs, self.alphabet, max_len=self.max_len)
            tensordict.set("ra_sets", sets.reshape(*tensordict.batch_size, *sets.shape[1:]))
            tensordict.set("ra_len", lens.reshape(tensordict.batch_size))
        return tensordict
