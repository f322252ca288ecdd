"""LTL progression: what is left of a formula after one step with a given truth assignment.

``progress(f, true_props)`` is the formula that the rest of the word must satisfy, given that the
current step makes exactly ``true_props`` true (the rule of Bacchus and Kabanza that LTL2Action
uses): ``prog(p) = True`` iff ``p`` holds, ``prog(X f) = f``, ``prog(F f) = F f | prog(f)``,
``prog(G f) = G f & prog(f)``, ``prog(a U b) = prog(b) | (prog(a) & a U b)``, and the Boolean
operators pass through. The result is built with the simplifying constructors, so a formula that
is decided becomes ``True`` or ``False``. For every word ``w``: ``sigma w |= f`` iff
``w |= progress(f, sigma)`` (``tests/ltl/test_ltl.py`` checks it on every small lasso word).

Examples:
    >>> from torchrl_stl.ltl import parse
    >>> f = parse("!red U (black & (!white U yellow))")
    >>> str(progress(f, {"black", "yellow"}))
    'True'
    >>> str(progress(parse("F red & G !black"), {"red"}))
    'G !black'
    >>> str(progress(f, {"red"}))
    'False'
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import lru_cache

from .formula import (
    LTL,
    Always,
    And,
    Const,
    Eventually,
    Next,
    Not,
    Or,
    Prop,
    Until,
    always,
    and_,
    eventually,
    not_,
    or_,
    until,
)

__all__ = ["progress"]


def progress(f: LTL, true_props: Iterable[str]) -> LTL:
    """The progression of ``f`` through one step where exactly ``true_props`` hold (cached).

    Args:
        f: a formula.
        true_props: the propositions true at this step (any iterable of names).

    Returns:
        The progressed, simplified formula (``TRUE`` / ``FALSE`` once decided).
    """
    return _progress(f, frozenset(true_props))


@lru_cache(maxsize=200_000)
def _progress(f: LTL, sigma: frozenset) -> LTL:
    if isinstance(f, Const):
        return f
    if isinstance(f, Prop):
        return Const(f.name in sigma)
    if isinstance(f, Not):
        return not_(_progress(f.arg, sigma))
    if isinstance(f, And):
        return and_(*(_progress(a, sigma) for a in f.args))
    if isinstance(f, Or):
        return or_(*(_progress(a, sigma) for a in f.args))
    if isinstance(f, Next):
        return f.arg
    if isinstance(f, Eventually):
        return or_(eventually(f.arg), _progress(f.arg, sigma))
    if isinstance(f, Always):
        return and_(always(f.arg), _progress(f.arg, sigma))
    if isinstance(f, Until):
        return or_(_progress(f.right, sigma), and_(_progress(f.left, sigma), until(f.left, f.right)))
    raise TypeError(f"not an LTL node: {f!r}")
