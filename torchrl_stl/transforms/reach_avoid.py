"""ReachAvoidTransform: a reach-avoid sequence per env, advanced as its steps are reached (DeepLTL's env wrapper).

At every (partial) reset each env draws a sequence from the sampler (in training the
:class:`~torchrl_stl.ltl.curriculum.Curriculum`). After every step the step's truth assignment (the
colours the robot is inside, ZoneEnv's ``"inside"``) is checked against the current step of the
sequence, avoid first: an avoided assignment gives reward -1 and ends the episode
(``terminated``); a reached one drops the step, and reward +1 and termination when it was the last;
the reward is 0 otherwise (the env's own reward is replaced, as DeepLTL's ``SequenceWrapper``,
except an env step that itself ends the episode with a negative reward, such as ZoneEnv's
``wall_termination``: it keeps that reward, as DeepLTL's walls).

The remaining sequence is kept in the tensordict, so a step is a pure function of it:

* ``"ra_sets"`` ``[*B, L, 2, V]`` bool: per remaining step (the current one first) the multi-hot
  reach and avoid sets over the tokens of :func:`~torchrl_stl.ltl.curriculum.encode_sequences`;
* ``"ra_len"`` ``[*B]`` long: the remaining steps;
* ``"ra_task"`` ``[*B]`` long: the id of the episode's whole sequence in :attr:`ReachAvoidTransform.tasks`
  (the curriculum's per-task success).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.transforms import Transform

from ..ltl.automaton import zero_or_one
from ..ltl.curriculum import encode_sequences

__all__ = ["RA_KEYS", "ReachAvoidTransform"]

RA_KEYS = ("ra_sets", "ra_len")  # what the policy reads besides the observation
_FIRST = 3


class ReachAvoidTransform(Transform):
    """Samples a reach-avoid sequence per env at reset and advances it after every step.

    Args:
        props: proposition names in the order of the truth-value key's last dim (ZoneEnv: its ``colors``).
        sampler: ``sampler(n, generator=g) -> n sequences`` drawn at every (partial) reset (a
            :class:`~torchrl_stl.ltl.curriculum.Curriculum`); ``None``: sequences are given with
            :meth:`set_sequences` (evaluation).

    Keyword Args:
        alphabet: the assignments the env can produce (default: nothing or one proposition).
        inside_key: the ``[*B, P]`` bool truth values of the step.
        max_len: the padded sequence length ``L``.
        seed: seed of the sampler's generator.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_stl.envs import ZoneEnv
        >>> from torchrl_stl.ltl.curriculum import Curriculum, zones_curriculum
        >>> base = ZoneEnv([4], seed=0)
        >>> curriculum = Curriculum(base.colors, zones_curriculum(base.colors))
        >>> env = TransformedEnv(base, ReachAvoidTransform(base.colors, curriculum))
        >>> td = env.rollout(3)
        >>> td["next", "ra_sets"].shape, td["next", "reward"].shape
        (torch.Size([4, 3, 8, 2, 8]), torch.Size([4, 3, 1]))
    """

    def __init__(self, props: Sequence[str], sampler: Callable[..., list] | None = None, *,
                 alphabet: Sequence[frozenset] | None = None, inside_key: str = "inside", max_len: int = 8,
                 seed: int | None = None):
        super().__init__(in_keys=[inside_key], out_keys=["ra_sets", "ra_len", "ra_task"])
        self.props, self.sampler, self.inside_key = tuple(props), sampler, inside_key
        self.alphabet = tuple(frozenset(a) for a in (alphabet if alphabet is not None else zero_or_one(self.props)))
        self.max_len = int(max_len)
        self.vocab_size = _FIRST + len(self.alphabet)
        self.tasks: list[tuple] = []
        self._task_ids: dict[tuple, int] = {}
        table = torch.zeros(len(self.alphabet), len(self.props), dtype=torch.bool)
        for k, a in enumerate(self.alphabet):
            unknown = sorted(a - set(self.props))
            if unknown:
                raise ValueError(f"alphabet letter {sorted(a)} names unknown propositions {unknown}")
            for p in a:
                table[k, self.props.index(p)] = True
        self._letters = table
        self.rng = torch.Generator()
        self.rng.manual_seed(int(seed) if seed is not None else int(torch.randint(2**31, ()).item()))

    # ----- tensors --------------------------------------------------------------------------------
    def intern(self, seqs: Sequence[tuple]) -> torch.Tensor:
        """The ids of sequences in :attr:`tasks` (added if new), ``[n]`` long."""
        out = []
        for s in seqs:
            s = tuple(s)
            if s not in self._task_ids:
                self._task_ids[s] = len(self.tasks)
                self.tasks.append(s)
            out.append(self._task_ids[s])
        return torch.tensor(out, dtype=torch.long)

    def set_sequences(self, tensordict: TensorDictBase, seqs: Sequence[tuple]) -> TensorDictBase:
        """Writes the given sequences (one per env, flattened batch order) into ``tensordict`` (returned).

        Raises:
            ValueError: not one sequence per env, or a sequence longer than ``max_len``.
        """
        n = tensordict.numel()
        if len(seqs) != n:
            raise ValueError(f"{len(seqs)} sequences for a batch of {n} envs")
        sets, lens = encode_sequences(seqs, self.alphabet, max_len=self.max_len)
        shape = tensordict.batch_size
        tensordict.set("ra_sets", sets.reshape(*shape, *sets.shape[1:]))
        tensordict.set("ra_len", lens.reshape(shape))
        tensordict.set("ra_task", self.intern(seqs).reshape(shape))
        return tensordict

    def letter_index(self, inside: torch.Tensor) -> torch.Tensor:
        """The alphabet index of each truth assignment ``[*B, P]`` -> ``[*B]`` long.

        Raises:
            ValueError: an assignment that is not a letter of the alphabet.
        """
        match = (inside.bool()[..., None, :] == self._letters.to(inside.device)).all(-1)  # [*B, A]
        if not bool(match.any(-1).all()):
            bad = inside[~match.any(-1)][0].nonzero().flatten().tolist()
            raise ValueError(f"assignment {[self.props[i] for i in bad]} is not in the alphabet")
        return match.to(torch.int8).argmax(-1)

    # ----- env hooks ------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        shape, n = tensordict_reset.batch_size, tensordict_reset.numel()
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(n, -1).any(-1)
        old = tensordict.get("ra_sets", None) if tensordict is not None else None
        if old is None or mask is None:
            sets = torch.zeros(n, self.max_len, 2, self.vocab_size, dtype=torch.bool)
            lens = torch.zeros(n, dtype=torch.long)
            tasks = torch.zeros(n, dtype=torch.long)
            mask = torch.ones(n, dtype=torch.bool)
        else:
            sets = old.reshape(n, *old.shape[-3:]).clone()
            lens = tensordict.get("ra_len").reshape(n).clone()
            tasks = tensordict.get("ra_task").reshape(n).clone()
        k = int(mask.sum())
        if k and self.sampler is not None:
            seqs = self.sampler(k, generator=self.rng)
            new_sets, new_lens = encode_sequences(seqs, self.alphabet, max_len=self.max_len)
            sets[mask], lens[mask], tasks[mask] = new_sets, new_lens, self.intern(seqs)
        tensordict_reset.set("ra_sets", sets.reshape(*shape, *sets.shape[1:]))
        tensordict_reset.set("ra_len", lens.reshape(shape))
        tensordict_reset.set("ra_task", tasks.reshape(shape))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        sets, lens = tensordict.get("ra_sets"), tensordict.get("ra_len")
        tok = (_FIRST + self.letter_index(next_tensordict.get(self.inside_key)))[..., None, None]  # [*B, 1, 1]
        cur = sets[..., 0, :, :].gather(-1, tok.expand(*tok.shape[:-2], 2, 1)).squeeze(-1)  # [*B, 2]
        active = lens > 0
        violated = cur[..., 1] & active
        reached = cur[..., 0] & active & ~violated
        shifted = torch.cat([sets[..., 1:, :, :], torch.zeros_like(sets[..., :1, :, :])], -3)
        new_sets = torch.where(reached[..., None, None, None], shifted, sets)
        new_lens = lens - reached.long()
        success = reached & (new_lens == 0)
        next_tensordict.set("ra_sets", new_sets)
        next_tensordict.set("ra_len", new_lens)
        next_tensordict.set("ra_task", tensordict.get("ra_task"))
        reward = next_tensordict.get("reward")
        new_reward = (success.to(reward.dtype) - violated.to(reward.dtype))[..., None]
        # an env step that itself ends the episode with a penalty (ZoneEnv's wall_termination) keeps it
        penalty = next_tensordict.get("terminated") & (reward < 0) & ~success[..., None]
        next_tensordict.set("reward", torch.where(penalty, reward, new_reward))
        decided = (success | violated)[..., None]
        next_tensordict.set("terminated", next_tensordict.get("terminated") | decided)
        next_tensordict.set("done", next_tensordict.get("done") | decided)
        if "truncated" in next_tensordict.keys():
            next_tensordict.set("truncated", next_tensordict.get("truncated") & ~decided)
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        B, dev = observation_spec.shape, observation_spec.device
        observation_spec["ra_sets"] = Categorical(2, shape=(*B, self.max_len, 2, self.vocab_size), dtype=torch.bool,
                                                  device=dev)
        observation_spec["ra_len"] = Bounded(0, self.max_len, shape=B, dtype=torch.long, device=dev)
        observation_spec["ra_task"] = Unbounded(shape=B, dtype=torch.long, device=dev)
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(props={self.props}, max_len={self.max_len}, tasks={len(self.tasks)})"
