"""Independent brute-force STL semantics, written literally from docs/stl-semantics.md.

Plain Python over lists; no torch, no shared code with the library beyond reading the formula
tree's public fields.
"""

import math

from torchrl_stl.stl import Always, And, Const, Eventually, Implies, Not, Or, Predicate, Until


def window(t, interval, T):
    lo = t + interval.lo
    hi = T - 1 if interval.hi is None else min(t + interval.hi, T - 1)
    return range(lo, hi + 1)  # empty when lo > hi


def hard_max(xs):
    return max(xs, default=-math.inf)


def hard_min(xs):
    return min(xs, default=math.inf)


def rho(phi, s, t, smax=hard_max, smin=hard_min):
    """Robustness of ``phi`` on signal ``s`` (list of T lists of k floats) at time ``t``.

    ``smax`` / ``smin`` reduce a list of values (an empty one too): the max / min of the definition
    by default; the smooth semantics pass soft ones, over the same sets of values.
    """
    T = len(s)

    def r(f, u):
        return rho(f, s, u, smax, smin)

    if isinstance(phi, Const):
        return math.inf if phi.value else -math.inf
    if isinstance(phi, Predicate):
        x = s[t][phi.index]
        return x - phi.threshold if phi.op in (">", ">=") else phi.threshold - x
    if isinstance(phi, Not):
        return -r(phi.child, t)
    if isinstance(phi, And):
        return smin([r(a, t) for a in phi.args])
    if isinstance(phi, Or):
        return smax([r(a, t) for a in phi.args])
    if isinstance(phi, Implies):
        return smax([-r(phi.lhs, t), r(phi.rhs, t)])
    if isinstance(phi, Eventually):
        return smax([r(phi.child, u) for u in window(t, phi.interval, T)])
    if isinstance(phi, Always):
        return smin([r(phi.child, u) for u in window(t, phi.interval, T)])
    if isinstance(phi, Until):
        # sup over t' of min(rho2(t'), inf over t'' in [t, t'] of rho1(t'')), as one min over the union
        return smax([smin([r(phi.lhs, v) for v in range(t, u + 1)] + [r(phi.rhs, u)])
                     for u in window(t, phi.interval, T)])
    raise TypeError(type(phi))


def rho_trace(phi, s):
    return [rho(phi, s, t) for t in range(len(s))]
