"""LTL on finite traces, batched: does a recorded trace satisfy the (untimed) formula?

The standard finite-trace semantics: ``F f`` needs ``f`` at some step of the trace, ``G f`` at
every step, ``X f`` needs a next step (strong next), ``a U b`` needs ``b`` at some step with ``a``
before it. Used to score the LTL2Action baseline's untimed success on the physical trace.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from .formula import LTL, Always, And, Const, Eventually, Next, Not, Or, Prop, Until

__all__ = ["finite_trace_holds"]


def finite_trace_holds(f: LTL, truth: torch.Tensor, props: Sequence[str]) -> torch.Tensor:
    """Whether each trace satisfies ``f`` from its first step.

    Args:
        f: the formula.
        truth: ``[*B, T, P]`` bool: proposition ``p`` true at step ``t`` (``T >= 1``).
        props: the ``P`` proposition names in the last dim's order.

    Returns:
        ``[*B]`` bool.

    Examples:
        >>> from torchrl_stl.ltl import parse
        >>> w = torch.tensor([[[False, False], [True, False], [False, True]]])  # a at 1, b at 2
        >>> finite_trace_holds(parse("F (a & F b)"), w, ("a", "b")).tolist()
        [True]
        >>> finite_trace_holds(parse("F (b & F a)"), w, ("a", "b")).tolist()
        [False]
    """
    names = {p: i for i, p in enumerate(props)}

    def ev(g: LTL) -> torch.Tensor:  # [*B, T]
        if isinstance(g, Const):
            return torch.full(truth.shape[:-1], g.value, dtype=torch.bool, device=truth.device)
        if isinstance(g, Prop):
            if g.name not in names:
                raise ValueError(f"proposition {g.name!r} is not one of {tuple(props)}")
            return truth[..., names[g.name]].bool()
        if isinstance(g, Not):
            return ~ev(g.arg)
        if isinstance(g, (And, Or)):
            vals = [ev(a) for a in g.args]
            out = vals[0]
            for v in vals[1:]:
                out = out & v if isinstance(g, And) else out | v
            return out
        if isinstance(g, Next):
            v = ev(g.arg)
            return torch.cat([v[..., 1:], torch.zeros_like(v[..., :1])], -1)
        if isinstance(g, Eventually):
            return ev(g.arg).flip(-1).to(torch.int8).cummax(-1).values.flip(-1).bool()
        if isinstance(g, Always):
            return ev(g.arg).flip(-1).to(torch.int8).cummin(-1).values.flip(-1).bool()
        if isinstance(g, Until):
            a, b = ev(g.left), ev(g.right)
            out = torch.empty_like(b)
            nxt = torch.zeros_like(b[..., 0])
            for t in range(b.shape[-1] - 1, -1, -1):
                nxt = b[..., t] | (a[..., t] & nxt)
                out[..., t] = nxt
            return out
        raise TypeError(f"not an LTL node: {g!r}")

    return ev(f)[..., 0]
