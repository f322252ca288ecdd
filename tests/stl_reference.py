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


def rho(phi, s, t):
    """Robustness of ``phi`` on signal ``s`` (list of T lists of k floats) at time ``t``."""
    T = len(s)
    if isinstance(phi, Const):
        return math.inf if phi.value else -math.inf
    if isinstance(phi, Predicate):
        x = s[t][phi.index]
        return x - phi.threshold if phi.op in (">", ">=") else phi.threshold - x
    if isinstance(phi, Not):
        return -rho(phi.child, s, t)
    if isinstance(phi, And):
        return min(rho(a, s, t) for a in phi.args)
    if isinstance(phi, Or):
        return max(rho(a, s, t) for a in phi.args)
    if isinstance(phi, Implies):
        return max(-rho(phi.lhs, s, t), rho(phi.rhs, s, t))
    if isinstance(phi, Eventually):
        return max((rho(phi.child, s, u) for u in window(t, phi.interval, T)), default=-math.inf)
    if isinstance(phi, Always):
        return min((rho(phi.child, s, u) for u in window(t, phi.interval, T)), default=math.inf)
    if isinstance(phi, Until):
        best = -math.inf
        for u in window(t, phi.interval, T):
            inner = min(rho(phi.lhs, s, v) for v in range(t, u + 1))
            best = max(best, min(rho(phi.rhs, s, u), inner))
        return best
    raise TypeError(type(phi))


def rho_trace(phi, s):
    return [rho(phi, s, t) for t in range(len(s))]
