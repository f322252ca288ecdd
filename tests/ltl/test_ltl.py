"""The LTL syntax tree, its simplification and progression, against the semantics of LTL on
ultimately periodic (lasso) words, computed here from the definition."""

import itertools

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_stl.ltl import (
    FALSE,
    TRUE,
    Always,
    And,
    Const,
    Eventually,
    LTLSyntaxError,
    Next,
    Not,
    Or,
    Prop,
    ReachSampler,
    Until,
    UntilSampler,
    finite_trace_holds,
    parse,
    progress,
    simplify,
    size,
)

PROPS = ("a", "b")
LETTERS = [frozenset(s) for r in range(len(PROPS) + 1) for s in itertools.combinations(PROPS, r)]


# ----- the reference: LTL on lasso words u v^omega, from the definition -----------------------------
def lasso_holds(f, prefix, loop):
    """Whether u v^omega satisfies f at position 0 (least fixpoint for U over the n positions)."""
    word = list(prefix) + list(loop)
    n = len(word)

    def succ(i):
        return i + 1 if i + 1 < n else len(prefix)

    def ev(g):
        if isinstance(g, Const):
            return [g.value] * n
        if isinstance(g, Prop):
            return [g.name in w for w in word]
        if isinstance(g, Not):
            return [not v for v in ev(g.arg)]
        if isinstance(g, And):
            vals = [ev(a) for a in g.args]
            return [all(v[i] for v in vals) for i in range(n)]
        if isinstance(g, Or):
            vals = [ev(a) for a in g.args]
            return [any(v[i] for v in vals) for i in range(n)]
        if isinstance(g, Next):
            v = ev(g.arg)
            return [v[succ(i)] for i in range(n)]
        if isinstance(g, Until):
            a, b = ev(g.left), ev(g.right)
            u = [False] * n
            for _ in range(n + 1):
                u = [b[i] or (a[i] and u[succ(i)]) for i in range(n)]
            return u
        if isinstance(g, Eventually):
            return ev(Until(TRUE, g.arg))
        if isinstance(g, Always):
            return [not v for v in ev(Until(TRUE, Not(g.arg)))]
        raise TypeError(g)

    return ev(f)[0]


WORDS = [(u, v) for lu in range(3) for u in itertools.product(LETTERS, repeat=lu)
         for lv in (1, 2) for v in itertools.product(LETTERS, repeat=lv)]


def raw_formulas():
    """Random trees built with the plain node classes (no simplification)."""
    leaves = st.sampled_from([Prop("a"), Prop("b"), TRUE, FALSE])

    def extend(children):
        return st.one_of(
            children.map(Not), children.map(Next), children.map(Eventually), children.map(Always),
            st.tuples(children, children).map(lambda t: And(t)), st.tuples(children, children).map(lambda t: Or(t)),
            st.tuples(children, children).map(lambda t: Until(*t)))

    return st.recursive(leaves, extend, max_leaves=6)


@settings(max_examples=150)
@given(raw_formulas())
def test_simplify_is_equivalent_on_every_small_lasso_word(f):
    g = simplify(f)
    assert size(g) <= size(f)
    for u, v in WORDS:
        assert lasso_holds(g, u, v) == lasso_holds(f, u, v), (str(f), str(g), u, v)


@settings(max_examples=150)
@given(raw_formulas())
def test_progression_matches_the_semantics(f):
    """sigma w |= f  iff  w |= progress(f, sigma), for every letter sigma and small lasso w."""
    for sigma in LETTERS:
        p = progress(f, sigma)
        for u, v in WORDS:
            assert lasso_holds(p, u, v) == lasso_holds(f, (sigma,) + tuple(u), v), (str(f), set(sigma), str(p))


def test_boolean_simplification_matches_the_truth_table():
    """Pure propositional formulas: the simplified form has the same truth table."""
    a, b = Prop("a"), Prop("b")
    cases = [And((a, Not(a))), Or((a, Not(a))), And((a, Or((a, b)))), Or((a, And((a, b)))), Not(Not(b)),
             And((TRUE, Or((FALSE, a)))), Or((And((a, b)), And((b, a))))]
    for f in cases:
        g = simplify(f)
        for sigma in LETTERS:
            assert progress(g, sigma) == progress(f, sigma)  # decided at once: the truth value
    assert simplify(And((a, Not(a)))) == FALSE and simplify(Or((a, Not(a)))) == TRUE


def test_decided_formulas_and_known_progressions():
    f = parse("!red U (black & (!white U yellow))")
    assert progress(f, {"red"}) == FALSE
    assert progress(f, {"black", "yellow"}) == TRUE
    assert progress(f, set()) == f
    assert progress(progress(f, {"black"}), {"white"}) == progress(f, {"white"})  # both leave only the outer until
    g = parse("F (red & F white) & G !black")
    assert str(progress(g, {"red"})) == "F white & G !black"
    assert progress(g, {"black"}) == FALSE
    assert progress(parse("F red"), {"red"}) == TRUE


@settings(max_examples=100)
@given(raw_formulas())
def test_parse_round_trips_the_printed_form(f):
    g = simplify(f)
    assert parse(str(g)) == g


@pytest.mark.parametrize("text, fragment", [
    ("", "empty formula"), ("F", "expected a formula at the end"), ("a &", "expected a formula"),
    ("(a | b", "expected ')'"), ("a b", "unexpected 'b'"), ("a $ b", "unexpected character '$'"),
    ("F purple", "unknown proposition 'purple'")])
def test_parse_errors_are_one_line(text, fragment):
    with pytest.raises(LTLSyntaxError) as e:
        parse(text, props=("a", "b", "red"))
    assert fragment in str(e.value) and "\n" not in str(e.value)


def test_samplers():
    s = UntilSampler(("black", "red", "white", "yellow"))
    forms = s.all_formulas()
    assert len(forms) == 36 and len(set(forms)) == 36
    drawn = s.sample(500, generator=torch.Generator().manual_seed(0))
    assert set(drawn) <= set(forms) and len(set(drawn)) > 30
    reach = ReachSampler(("a", "b")).sample(50, generator=torch.Generator().manual_seed(0))
    assert {str(f) for f in reach} == {"F a", "F b"}
    with pytest.raises(ValueError):
        UntilSampler(("a", "b", "c"))


def finite_reference(f, word):
    """Finite-trace semantics, literally (strong next)."""
    def holds(g, i):
        if isinstance(g, Const):
            return g.value
        if isinstance(g, Prop):
            return g.name in word[i]
        if isinstance(g, Not):
            return not holds(g.arg, i)
        if isinstance(g, And):
            return all(holds(a, i) for a in g.args)
        if isinstance(g, Or):
            return any(holds(a, i) for a in g.args)
        if isinstance(g, Next):
            return i + 1 < len(word) and holds(g.arg, i + 1)
        if isinstance(g, Eventually):
            return any(holds(g.arg, j) for j in range(i, len(word)))
        if isinstance(g, Always):
            return all(holds(g.arg, j) for j in range(i, len(word)))
        if isinstance(g, Until):
            return any(holds(g.right, j) and all(holds(g.left, m) for m in range(i, j)) for j in range(i, len(word)))
        raise TypeError(g)

    return holds(f, 0)


@settings(max_examples=100)
@given(raw_formulas(), st.lists(st.sampled_from(LETTERS), min_size=1, max_size=5))
def test_finite_trace_check_matches_the_definition(f, word):
    truth = torch.tensor([[p in w for p in PROPS] for w in word])[None]
    assert bool(finite_trace_holds(f, truth, PROPS)[0]) == finite_reference(f, word)
