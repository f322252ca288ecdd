"""Hypothesis strategies for STL formulas and signals, shared by the STL tests."""

from hypothesis import strategies as st

from torchrl_stl.stl import Always, And, Eventually, Implies, Interval, Not, Or, Predicate, Until, false, true

SIGNALS = ("a", "b", "c")
OPS = (">", ">=", "<", "<=")


def intervals(max_bound=8, unbounded=True):
    hi = st.integers(0, max_bound)
    if unbounded:
        hi = st.one_of(hi, st.none())
    return st.tuples(st.integers(0, max_bound), hi).map(
        lambda p: Interval(p[0], None) if p[1] is None else Interval(min(p), max(p))
    )


def predicates(signals=SIGNALS):
    thr = st.integers(-10, 10).map(lambda i: i / 10)
    return st.builds(
        Predicate, st.sampled_from(signals), st.sampled_from(OPS), thr, st.just(tuple(signals))
    )


def formulas(depth=4, *, consts=True, implies=True, unbounded=True, max_bound=8, signals=SIGNALS):
    leaf = predicates(signals)
    if consts:
        leaf = st.one_of(leaf, leaf, leaf, st.sampled_from([true, false]))
    if depth == 0:
        return leaf
    sub = formulas(depth - 1, consts=consts, implies=implies, unbounded=unbounded,
                   max_bound=max_bound, signals=signals)
    iv = intervals(max_bound, unbounded)
    options = [
        leaf,
        sub.map(Not),
        st.lists(sub, min_size=2, max_size=3).map(lambda xs: And(tuple(xs))),
        st.lists(sub, min_size=2, max_size=3).map(lambda xs: Or(tuple(xs))),
        st.tuples(sub, iv).map(lambda p: Eventually(*p)),
        st.tuples(sub, iv).map(lambda p: Always(*p)),
        st.tuples(sub, sub, iv).map(lambda p: Until(*p)),
    ]
    if implies:
        options.append(st.tuples(sub, sub).map(lambda p: Implies(*p)))
    return st.one_of(*options)


def signals_batch(max_T=12, k=len(SIGNALS), max_B=3):
    """Lists of B traces, each of T samples of k values (ties are likely: a coarse grid)."""
    val = st.integers(-20, 20).map(lambda i: i / 10)
    return st.integers(1, max_T).flatmap(
        lambda T: st.lists(
            st.lists(st.lists(val, min_size=k, max_size=k), min_size=T, max_size=T),
            min_size=1, max_size=max_B,
        )
    )
