"""DeepLTL's training tasks: reach-avoid sequences, their tensor encoding, and the curriculum.

A reach-avoid sequence (a tuple of :class:`~torchrl_stl.ltl.automaton.ReachAvoidStep`) is what
DeepLTL's policy is conditioned on, in training drawn directly (no formula), at test time read off
a formula's DFA. The training tasks over propositions ``P`` (each assignment one proposition
alone, as in ZoneEnv):

* :func:`all_reach_tasks` ``(depth)``: every sequence of ``depth`` single-proposition reach steps,
  no avoid, two consecutive steps different;
* :func:`all_reach_avoid_tasks` ``(depth)``: reach ``p`` avoiding ``q != p`` per step, a step's
  reach neither the next step's reach nor its avoid;
* :class:`RandomReachAvoid` ``(depth, num_reach, num_avoid)``: a random depth, per step a random
  number of reach propositions and of avoid propositions (not reached at this or the previous step).

:class:`Curriculum` walks through stages (:func:`zones_curriculum`: DeepLTL's zones curriculum, its
finite part) and moves on when the success of the tasks that ended in a training batch, aggregated
by mean or min, reaches the stage's threshold. In an explicit stage, tasks are drawn with
probabilities ``softmax(-success / temperature)`` of their last known success.

:func:`encode_sequences` writes sequences as the fixed-size tensors the env and the policy share:
a vocabulary of ``PAD`` (0), ``EPSILON`` (1, unused in the finite fragment), ``NULL`` (2, the empty
set) and one token per letter of the alphabet (from 3), and per step a multi-hot vector of the
reach set and one of the avoid set.

Examples:
    >>> from torchrl_stl.ltl.automaton import zero_or_one
    >>> props = ("black", "red", "white", "yellow")
    >>> len(all_reach_tasks(1, props)), len(all_reach_avoid_tasks(2, props))
    (4, 72)
    >>> sets, lens = encode_sequences(all_reach_avoid_tasks(1, props)[:1], zero_or_one(props), max_len=3)
    >>> sets.shape, lens.tolist(), sets[0, 0].nonzero().tolist()
    (torch.Size([1, 3, 2, 8]), [1], [[0, 4], [1, 5]])
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import torch

from .automaton import ReachAvoidStep

__all__ = ["Curriculum", "CurriculumStage", "EPSILON", "NULL", "PAD", "RandomReachAvoid",
           "all_reach_avoid_tasks", "all_reach_tasks", "encode_sequences", "zones_curriculum"]

PAD, EPSILON, NULL = 0, 1, 2
_FIRST = 3  # the first letter's token


def _one(p: str) -> frozenset:
    return frozenset((frozenset((p,)),))


def all_reach_tasks(depth: int, props: Sequence[str]) -> list[tuple]:
    """Every sequence of ``depth`` single-proposition reach steps (no avoid; consecutive steps differ).

    Args:
        depth: the number of steps.
        props: the propositions.

    Returns:
        The sequences, in DeepLTL's order.
    """
    steps = [ReachAvoidStep(_one(p)) for p in props]
    tasks = [[s] for s in steps]
    for _ in range(depth - 1):
        tasks = [[s] + t for t in tasks for s in steps if s.reach != t[0].reach]
    return [tuple(t) for t in tasks]


def all_reach_avoid_tasks(depth: int, props: Sequence[str]) -> list[tuple]:
    """Every sequence of ``depth`` steps "reach ``p``, avoid ``q``" (``p != q``; a step's reach is
    neither the next step's reach nor its avoid).

    Args:
        depth: the number of steps.
        props: the propositions.

    Returns:
        The sequences, in DeepLTL's order.
    """
    steps = [ReachAvoidStep(_one(p), _one(q)) for p in props for q in props if p != q]
    tasks = [[s] for s in steps]
    for _ in range(depth - 1):
        tasks = [[s] + t for t in tasks for s in steps if s.reach not in (t[0].reach, t[0].avoid)]
    return [tuple(t) for t in tasks]


def _randint(lo_hi, g: torch.Generator) -> int:
    lo, hi = (lo_hi, lo_hi) if isinstance(lo_hi, int) else lo_hi
    return int(torch.randint(lo, hi + 1, (), generator=g))


def _sample(pool: list, k: int, g: torch.Generator) -> list:
    return [pool[i] for i in torch.randperm(len(pool), generator=g)[:k].tolist()]


@dataclass(frozen=True)
class RandomReachAvoid:
    """Random reach-avoid sequences (DeepLTL's ``sample_reach_avoid``).

    Attributes:
        depth: the number of steps, an int or an inclusive ``(low, high)`` range.
        num_reach: reach propositions per step (a disjunction), int or range.
        num_avoid: avoid propositions per step, int or range (fewer if not enough are left: the
            avoid ones are neither this step's nor the previous step's reach).
    """

    depth: int | tuple = 1
    num_reach: int | tuple = 1
    num_avoid: int | tuple = 1

    def __call__(self, props: Sequence[str], generator: torch.Generator) -> tuple:
        g, props = generator, list(props)
        seq, last = [], []
        for _ in range(_randint(self.depth, g)):
            reach = _sample(props, _randint(self.num_reach, g), g)
            pool = [p for p in props if p not in reach and p not in last]
            na = _randint(self.num_avoid, g)
            if na > len(pool):
                if isinstance(self.num_avoid, int):
                    raise ValueError(f"not enough propositions for {na} avoided ones")
                lo = self.num_avoid[0]
                na = _randint((lo, len(pool)), g) if lo < len(pool) else len(pool)
            avoid = _sample(pool, na, g)
            seq.append(ReachAvoidStep(frozenset(frozenset((p,)) for p in reach),
                                      frozenset(frozenset((p,)) for p in avoid)))
            last = reach
        return tuple(seq)


@dataclass
class CurriculumStage:
    """One stage: an explicit task list (drawn by their success) or a random sampler.

    Attributes:
        tasks: the explicit tasks (``None`` for a random stage).
        sampler: the random sampler (``None`` for an explicit stage).
        threshold: the aggregated success that ends the stage (``None``: the last stage).
        aggregate: ``"mean"`` or ``"min"`` over the tasks that ended in a batch.
        temperature: of the explicit stage's softmax over ``-success``.
        success: the explicit tasks' last known success (empty until the first update).
    """

    tasks: list | None = None
    sampler: RandomReachAvoid | None = None
    threshold: float | None = None
    aggregate: str = "mean"
    temperature: float = 0.5
    success: dict = field(default_factory=dict)

    def sample(self, props: Sequence[str], generator: torch.Generator) -> tuple:
        """One task."""
        if self.tasks is None:
            return self.sampler(props, generator)
        if not self.success:
            return self.tasks[int(torch.randint(len(self.tasks), (), generator=generator))]
        s = torch.tensor([self.success[t] for t in self.tasks], dtype=torch.float64)
        probs = torch.softmax(-s / self.temperature, 0)
        return self.tasks[int(torch.multinomial(probs, 1, generator=generator))]

    def update(self, success: dict) -> None:
        """Records the success of the tasks that ended in a batch (explicit stages)."""
        if self.tasks is None:
            return
        if not self.success:
            self.success = {t: 0.0 for t in self.tasks}
        self.success.update({t: v for t, v in success.items() if t in self.success})


class Curriculum:
    """DeepLTL's curriculum: stages of tasks, each ended by a success threshold.

    Args:
        props: the propositions of the tasks.
        stages: the stages, in order (:func:`zones_curriculum`).
        seed: seed of the task draws.

    Attributes:
        stage: the current stage's index.
        rng: the ``torch.Generator`` of the draws (part of :meth:`state_dict`).
    """

    def __init__(self, props: Sequence[str], stages: Sequence[CurriculumStage], *, seed: int = 0):
        if not stages:
            raise ValueError("a curriculum needs at least one stage")
        self.props, self.stages, self.stage = tuple(props), list(stages), 0
        self.rng = torch.Generator().manual_seed(int(seed))

    @property
    def current(self) -> CurriculumStage:
        """The current stage."""
        return self.stages[self.stage]

    def sample(self, n: int, *, generator: torch.Generator | None = None) -> list[tuple]:
        """``n`` tasks of the current stage (drawn with ``generator``, default :attr:`rng`)."""
        g = self.rng if generator is None else generator
        return [self.current.sample(self.props, g) for _ in range(n)]

    def __call__(self, n: int, *, generator: torch.Generator | None = None) -> list[tuple]:
        return self.sample(n, generator=generator)

    def update(self, success: dict) -> bool:
        """Records a batch's per-task success (task -> fraction of its ended episodes that succeeded)
        and moves to the next stage if the aggregate reaches the threshold.

        Returns:
            Whether the stage changed.
        """
        st = self.current
        if st.threshold is None or not success:
            return False
        st.update(success)
        vals = list(success.values())
        agg = sum(vals) / len(vals) if st.aggregate == "mean" else min(vals)
        if agg >= st.threshold and self.stage < len(self.stages) - 1:
            self.stage += 1
            return True
        return False

    def state_dict(self) -> dict:
        """The stage, the explicit stages' success tables and the generator state."""
        return {"stage": self.stage, "success": [dict(s.success) for s in self.stages], "rng": self.rng.get_state()}

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict`."""
        self.stage = int(state["stage"])
        for s, succ in zip(self.stages, state["success"]):
            s.success = dict(succ)
        self.rng.set_state(state["rng"])


def zones_curriculum(props: Sequence[str]) -> list[CurriculumStage]:
    """DeepLTL's zones curriculum, its finite part (the reach-stay tasks of its stages 4 to 6 need
    an infinite-horizon automaton and are left out, so those stages are their reach-avoid sampler alone).

    Args:
        props: the propositions.

    Returns:
        The stages: reach 1 (min success, temperature as given), reach 2, reach-avoid 1 and 2
        (all explicit), then random reach-avoid sequences of depth 1, 2 and 1 to 3.
    """
    return [
        CurriculumStage(tasks=all_reach_tasks(1, props), threshold=0.8, aggregate="min", temperature=0.5),
        CurriculumStage(tasks=all_reach_tasks(2, props), threshold=0.95),
        CurriculumStage(tasks=all_reach_avoid_tasks(1, props), threshold=0.95),
        CurriculumStage(tasks=all_reach_avoid_tasks(2, props), threshold=0.9),
        CurriculumStage(sampler=RandomReachAvoid(1, (1, 2), (0, 2)), threshold=0.9),
        CurriculumStage(sampler=RandomReachAvoid(2, (1, 2), (1, 2)), threshold=0.9),
        CurriculumStage(sampler=RandomReachAvoid((1, 3), (1, 2), (0, 3))),
    ]


def encode_sequences(seqs: Sequence[Sequence[ReachAvoidStep]], alphabet: Sequence[frozenset], *,
                     max_len: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The tensors of reach-avoid sequences (see the module docstring).

    Args:
        seqs: ``n`` sequences, each at most ``max_len`` steps.
        alphabet: the letters (e.g. :func:`~torchrl_stl.ltl.automaton.zero_or_one`); token ``3 + k``
            is ``alphabet[k]``.
        max_len: the padded length.

    Returns:
        ``(sets, lens)``: ``sets`` ``[n, max_len, 2, 3 + len(alphabet)]`` bool (step, reach / avoid,
        token; an empty set is ``NULL``, padding steps are all false) and ``lens`` ``[n]`` long.

    Raises:
        ValueError: a sequence longer than ``max_len``, or an assignment not in the alphabet.
    """
    index = {frozenset(a): _FIRST + k for k, a in enumerate(alphabet)}
    sets = torch.zeros(len(seqs), max_len, 2, _FIRST + len(index), dtype=torch.bool)
    lens = torch.zeros(len(seqs), dtype=torch.long)
    for i, seq in enumerate(seqs):
        if len(seq) > max_len:
            raise ValueError(f"a reach-avoid sequence of {len(seq)} steps is longer than max_len = {max_len}")
        lens[i] = len(seq)
        for j, step in enumerate(seq):
            for side, group in enumerate((step.reach, step.avoid)):
                if not group:
                    sets[i, j, side, NULL] = True
                for a in group:
                    if a not in index:
                        raise ValueError(f"assignment {sorted(a)} is not in the alphabet")
                    sets[i, j, side, index[a]] = True
    return sets, lens

