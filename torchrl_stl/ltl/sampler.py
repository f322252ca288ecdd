"""LTL2Action's training sampler over distinct propositions.

``UntilSampler`` draws, with equal probability, one of LTL2Action's "Until_1_2_1_1" shapes over
distinct propositions: ``!a U b`` (one avoid-until-reach) or ``!c U (d & (!a U b))`` (two in
sequence). Over 4 colours that is 12 + 24 = 36 formulas.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from .formula import LTL, Prop, and_, eventually, not_, until

__all__ = ["SAMPLERS", "ReachSampler", "UntilSampler"]


class UntilSampler:
    """Random ``!a U b`` / ``!c U (d & (!a U b))`` over distinct propositions.

    Args:
        props: the proposition names (at least 4).

    Examples:
        >>> s = UntilSampler(("black", "red", "white", "yellow"))
        >>> g = torch.Generator().manual_seed(0)
        >>> len(s.all_formulas())
        36
        >>> s.sample(2, generator=g)[0] in s.all_formulas()
        True
    """

    def __init__(self, props: Sequence[str]):
        self.props = tuple(props)
        if len(set(self.props)) < 4:
            raise ValueError(f"UntilSampler needs 4 distinct propositions, got {self.props}")

    def _make(self, depth: int, perm: Sequence[int]) -> LTL:
        a, b, c, d = (Prop(self.props[i]) for i in perm[:4])
        inner = until(not_(a), b)
        return inner if depth == 1 else until(not_(c), and_(d, inner))

    def sample(self, n: int, *, generator: torch.Generator | None = None) -> list[LTL]:
        """``n`` formulas (depth 1 or 2 with probability 1/2 each; colours distinct)."""
        depth = torch.randint(1, 3, (n,), generator=generator).tolist()
        out = []
        for k in depth:
            perm = torch.randperm(len(self.props), generator=generator).tolist()
            out.append(self._make(k, perm))
        return out

    def all_formulas(self) -> list[LTL]:
        """Every formula the sampler can draw (each once)."""
        import itertools

        seen: dict[LTL, None] = {}
        for perm in itertools.permutations(range(len(self.props)), 4):
            seen.setdefault(self._make(1, perm), None)
            seen.setdefault(self._make(2, perm), None)
        return list(seen)

    def __call__(self, n: int, *, generator: torch.Generator | None = None) -> list[LTL]:
        return self.sample(n, generator=generator)


class ReachSampler:
    """``F p`` for a random proposition ``p``: the one-proposition tasks (tests, smoke runs).

    Args:
        props: the proposition names.

    Examples:
        >>> [str(f) for f in ReachSampler(("a", "b")).all_formulas()]
        ['F a', 'F b']
    """

    def __init__(self, props: Sequence[str]):
        self.props = tuple(props)

    def sample(self, n: int, *, generator: torch.Generator | None = None) -> list[LTL]:
        idx = torch.randint(len(self.props), (n,), generator=generator).tolist()
        return [eventually(Prop(self.props[i])) for i in idx]

    def all_formulas(self) -> list[LTL]:
        return [eventually(Prop(p)) for p in self.props]

    def __call__(self, n: int, *, generator: torch.Generator | None = None) -> list[LTL]:
        return self.sample(n, generator=generator)


SAMPLERS = {"until": UntilSampler, "reach": ReachSampler}
