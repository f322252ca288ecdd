"""``Formula.tighten_for_sampling``: a formula satisfied on the high-level samples is satisfied at
every instant between them, checked against the plain-Python reference on a finer trace whose
values between two samples lie between theirs (docs/stl-semantics.md, "Between the samples").
"""

import random

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from torchrl_stl.recipes import case_formula
from torchrl_stl.stl import Always, And, Eventually, Interval, Or, Predicate, Until, parse
from torchrl_stl.tasks import make_task

from stl_reference import rho as reference_rho
from strategies import SIGNALS, formulas, signals_batch


def scaled(phi, m: int):
    """``phi`` with every bound in fine steps (``m`` per sample)."""
    return phi.map_tree(interval=lambda iv: Interval(iv.lo * m, None if iv.hi is None else iv.hi * m))


def finer(samples, m: int, rng: random.Random):
    """``(T - 1) m + 1`` values per channel: the samples at every ``m``-th, each in-between value
    drawn between its two samples' values."""
    out = []
    for s in range(len(samples) - 1):
        a, b = samples[s], samples[s + 1]
        out.append(list(a))
        for _ in range(m - 1):
            out.append([min(x, y) + rng.random() * abs(x - y) for x, y in zip(a, b)])
    out.append(list(samples[-1]))
    return out


def temporal(depth: int):
    """Formulas where the sampling matters: eventualities, invariants and untils nested in each other
    and in choices, over predicates at 0.5 of signals that jump between 0 and 1."""
    leaf = st.builds(Predicate, st.sampled_from(SIGNALS), st.sampled_from((">", "<")), st.just(0.5),
                     st.just(SIGNALS))
    if depth == 0:
        return leaf
    sub = temporal(depth - 1)
    iv = st.tuples(st.integers(0, 2), st.integers(0, 3)).map(lambda p: Interval(p[0], p[0] + p[1]))
    return st.one_of(
        leaf,
        st.lists(sub, min_size=2, max_size=2).map(lambda xs: And(tuple(xs))),
        st.lists(sub, min_size=2, max_size=2).map(lambda xs: Or(tuple(xs))),
        st.tuples(sub, iv).map(lambda p: Eventually(*p)),
        st.tuples(sub, iv).map(lambda p: Always(*p)),
        st.tuples(sub, sub, iv).map(lambda p: Until(*p)),
    )


jumpy = st.integers(2, 9).flatmap(lambda T: st.lists(
    st.lists(st.sampled_from((0.0, 0.0, 1.0, 1.0, 0.3, 0.7)), min_size=len(SIGNALS), max_size=len(SIGNALS)),
    min_size=T, max_size=T))


def _check_between(phi, samples, m, seed):
    try:
        tight = phi.tighten_for_sampling()
    except ValueError:  # a negated until: no negation normal form
        assume(False)
    if reference_rho(tight, samples, 0) > 0:
        fine = finer(samples, m, random.Random(seed))
        assert reference_rho(scaled(phi, m), fine, 0) > 0, (str(phi), str(tight), samples, fine)


@settings(max_examples=600, deadline=None)
@given(st.one_of(temporal(3), st.builds(Always, temporal(2), st.just(Interval(0, 3)))), jumpy, st.integers(2, 3),
       st.integers(0, 2**32 - 1))
def test_satisfied_on_the_samples_means_satisfied_between_them(phi, samples, m, seed):
    _check_between(phi, samples, m, seed)


@settings(max_examples=200, deadline=None)
@given(formulas(depth=3, max_bound=4), signals_batch(max_T=7, max_B=1), st.integers(2, 3), st.integers(0, 2**32 - 1))
def test_satisfied_on_the_samples_means_satisfied_between_them_any_formula(phi, batch, m, seed):
    """The whole grammar (negations, implications, constants, unbounded windows)."""
    _check_between(phi, batch[0], m, seed)


@settings(max_examples=200, deadline=None)
@given(formulas(depth=3, max_bound=4), signals_batch(max_T=7, max_B=1))
def test_tightened_implies_the_formula_on_the_samples(phi, batch):
    """Tightening only removes plans: satisfied tightened, satisfied as written (at the samples)."""
    try:
        tight = phi.tighten_for_sampling()
    except ValueError:
        assume(False)
    if reference_rho(tight, batch[0], 0) > 0:
        assert reference_rho(phi, batch[0], 0) > 0


def test_the_untightened_formula_can_fail_between_samples():
    """The property the tests above check fails for the formula as written: G F visits on the
    samples leave instants whose deadline has no visit."""
    phi = parse("G[0,2] F[0,1] (a > 0.5)", signals=SIGNALS)
    samples = [[1.0, 0, 0], [0.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0]]
    fine = [[1.0, 0, 0], [0.0, 0, 0], [0.0, 0, 0], [0.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0], [0.0, 0, 0]]
    assert reference_rho(phi, samples, 0) > 0 and reference_rho(scaled(phi, 2), fine, 0) < 0
    tight = phi.tighten_for_sampling()
    assert str(tight) == "G[0,1] F[1,1] (a > 0.5)" and reference_rho(tight, samples, 0) < 0


@pytest.mark.parametrize("text, expected", [
    ("G[0,12] (F[0,8] (a > 0.9) & F[0,8] (b > 0.9))", "G[0,11] (F[1,8] (a > 0.9) & F[1,8] (b > 0.9))"),
    ("F[0,4] (a > 0.9) & G[0,6] (a > 0.9 -> F[0,3] (b > 0.9))",
     "F[0,4] (a > 0.9) & G[0,5] (G[0,1] (a <= 0.9) | F[1,3] (b > 0.9))"),
    ("G[0,5] (a > 0.9 | b > 0.9)", "G[0,4] (G[0,1] (a > 0.9) | G[0,1] (b > 0.9))"),
    ("(F[0,2] (a > 0.9)) U[0,4] (b > 0.9)", "F[1,2] (a > 0.9) U[0,4] (b > 0.9)"),
    ("G[0,3] ((a < 0.2) U[1,3] (b > 0.9))", "G[0,2] ((a < 0.2) U[2,3] (b > 0.9))"),
    ("G[0,4] F[0,3] (a > 0.9 & F[0,2] (b > 0.9))", "G[0,3] F[1,3] (a > 0.9 & F[0,2] (b > 0.9))"),
])
def test_tightened_by_hand(text, expected):
    assert str(parse(text, signals=SIGNALS).tighten_for_sampling()) == expected


@pytest.mark.parametrize("text", [
    "F[0,8] (a > 0.9) & G[0,8] (b < 0.2)", "F[0,2] G[0,5] (a > 0.9)", "(a < 0.2) U[0,4] (b > 0.9 & c < 0.2)",
    "F[0,3] (a > 0.9 & F[0,3] (b > 0.9))", "G[0,5] (a > 0.9 & b < 0.2)",
])
def test_nothing_to_tighten_is_the_formula_itself(text):
    phi = parse(text, signals=SIGNALS)
    assert phi.tighten_for_sampling() is phi


def test_the_papers_tasks_are_not_tightened():
    for name in ("phi1", "phi2", "phi3"):
        phi = make_task(name, horizon=24).formula
        assert phi.tighten_for_sampling() is phi
    for case in ("phi_a", "phi_b", "phi_c"):
        phi = parse(case_formula(case, eps_reach=0.9, eps_avoid=0.2))
        assert phi.tighten_for_sampling() is phi


def test_a_negated_until_is_refused():
    with pytest.raises(ValueError, match="negated until"):
        parse("!((a < 0.2) U[0,3] (b > 0.9)) & G[0,3] F[0,1] (a > 0.9)", signals=SIGNALS).tighten_for_sampling()
