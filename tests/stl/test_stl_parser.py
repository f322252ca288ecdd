"""Parser: round trips, precedence, the builder API and every error path."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_stl.stl import (
    Always,
    And,
    Const,
    Eventually,
    F,
    G,
    Implies,
    Interval,
    Not,
    Or,
    Predicate,
    Signal,
    STLSyntaxError,
    U,
    Until,
    parse,
)

from strategies import SIGNALS, formulas

ZONES = ("black", "red", "white", "yellow")
PAPER = {
    "phi_a": "F[0,2] G[0,5] (red > 0.9)",
    "phi_b": "(yellow < 0.2) U[0,2] (red > 0.9 & ((white < 0.2) U[0,2] (black > 0.9)))",
    "phi_c": "F[0,3] (red > 0.9 & F[0,3] (black > 0.9 & F[0,4] (yellow > 0.9)))",
    "phi_1": "F[0,24] (red > 0.9) & G[0,24] (yellow < 0.2)",
    "phi_2": "F[0,12] (red > 0.9) & F[12,24] (white > 0.9) & G[0,24] (black < 0.2)",
    "phi_3": "F[0,8] (red > 0.9) & F[8,16] (white > 0.9) & F[16,24] (black > 0.9)",
}


def P(name, op, c):
    return Predicate(name, op, c, signals=SIGNALS)


a, b, c = P("a", ">", 0.0), P("b", ">", 0.0), P("c", ">", 0.0)


@settings(max_examples=300, deadline=None)
@given(formulas(depth=4))
def test_round_trip(phi):
    text = str(phi)
    again = parse(text, signals=SIGNALS)
    assert again == phi, text
    assert str(again) == text


@pytest.mark.parametrize("name", sorted(PAPER))
def test_paper_formulas_round_trip(name):
    phi = parse(PAPER[name], signals=ZONES)
    assert parse(str(phi), signals=ZONES) == phi


@pytest.mark.parametrize(
    "text, expected",
    [
        ("a > 0 & b > 0 | c > 0", Or((And((a, b)), c))),
        ("a > 0 | b > 0 & c > 0", Or((a, And((b, c))))),
        ("a > 0 -> b > 0 -> c > 0", Implies(a, Implies(b, c))),
        ("a > 0 | b > 0 -> c > 0", Implies(Or((a, b)), c)),
        ("!a > 0 & b > 0", And((Not(a), b))),
        ("F a > 0 & b > 0", And((Eventually(a), b))),
        ("a > 0 U b > 0 & c > 0", And((Until(a, b), c))),
        ("a > 0 & b > 0 U c > 0", And((a, Until(b, c)))),
        ("a > 0 U b > 0 U c > 0", Until(a, Until(b, c))),
        ("F[0,2] G[1,3] a > 0", Eventually(Always(a, Interval(1, 3)), Interval(0, 2))),
        ("!F a > 0", Not(Eventually(a))),
        ("a > 0 & b > 0 & c > 0", And((a, b, c))),
        ("(a > 0 & b > 0) & c > 0", And((a, b, c))),
        ("a > 0 && b > 0 and c > 0", And((a, b, c))),
        ("a > 0 || b > 0 or c > 0", Or((a, b, c))),
        ("a > 0 => b > 0", Implies(a, b)),
        ("a > 0 implies b > 0", Implies(a, b)),
        ("not a > 0", Not(a)),
        ("~a > 0", Not(a)),
        ("eventually[1,inf] a > 0", Eventually(a, Interval(1, None))),
        ("always a > 0", Always(a)),
        ("a > 0 until[0,3] b > 0", Until(a, b, Interval(0, 3))),
        ("0 < a", P("a", ">", 0.0)),
        ("1.5 >= b", P("b", "<=", 1.5)),
        ("V_a > 0", a),
        ("a > -1e-3", P("a", ">", -0.001)),
        ("true & false", And((Const(True), Const(False)))),
        ("F[ 0 , 2 ]\n  (a > 0)", Eventually(a, Interval(0, 2))),
    ],
)
def test_precedence_and_aliases(text, expected):
    assert parse(text, signals=SIGNALS) == expected


def test_builder_api_equals_parser():
    red, black = Signal("red"), Signal("black")
    built = F[0, 3](red > 0.9) & G(black < 0.2, (0, 24))
    assert built.bind(ZONES) == parse("F[0,3] (red > 0.9) & G[0,24] (black < 0.2)", ZONES)
    assert U[0, 2](red > 0.1, black > 0.9) == Until(red > 0.1, black > 0.9, Interval(0, 2))
    assert (red > 1).until(black > 1, (0, 2)) == U[0, 2](red > 1, black > 1)
    assert ~(red > 1) == Not(red > 1)
    assert ((red > 1) | (black > 1)).implies(red < 0) == Implies(Or((red > 1, black > 1)), red < 0)
    assert (0.5 < red) == (red > 0.5)


def test_horizon_and_channels():
    phi = parse(PAPER["phi_b"], ZONES)
    assert phi.horizon == 4
    assert phi.channels == ("yellow", "red", "white", "black")
    assert parse(PAPER["phi_a"], ZONES).horizon == 7
    assert parse(PAPER["phi_c"], ZONES).horizon == 10
    assert parse("F (red > 0)", ZONES).horizon == math.inf
    assert parse("red > 0", ZONES).horizon == 0


def test_formulas_are_immutable_and_hashable():
    phi = parse(PAPER["phi_c"], ZONES)
    with pytest.raises(AttributeError):
        phi.interval = Interval(0, 1)
    assert len({phi, parse(PAPER["phi_c"], ZONES)}) == 1


@pytest.mark.parametrize(
    "text, col, fragment",
    [
        ("F[3,1] (red > 1)", 5, "lower bound exceeds upper bound"),
        ("F[0,2.5] (red > 1)", 5, "non-negative integers"),
        ("F[-1,2] (red > 1)", 3, "non-negative integers"),
        ("F[0,inf (red > 1)", 9, "expected ']'"),
        ("F[0 2] (red > 1)", 5, "expected ','"),
        ("F[inf,2] (red > 1)", 3, "expected a non-negative integer"),
        ("red >", 6, "expected a number"),
        ("red 0.5", 5, "expected a comparison"),
        ("(red > 1", 9, "expected ')'"),
        ("red > 1 black > 1", 9, "expected an operator or end of input"),
        ("red > 1 &", 10, "expected a formula"),
        ("", 1, "expected a formula"),
        ("red > 1 $", 9, "unexpected character '$'"),
        ("0.5 < 0.7", 7, "expected a channel name"),
    ],
)
def test_error_positions(text, col, fragment):
    with pytest.raises(STLSyntaxError) as info:
        parse(text, signals=ZONES)
    err = info.value
    assert err.col == col and err.line == 1
    assert fragment in str(err)
    assert f"col {col}" in str(err)


def test_error_line_and_pointer():
    with pytest.raises(STLSyntaxError) as info:
        parse("F[0,2] (red > 0.9)\n  & G[0,x] (black < 0.2)", signals=ZONES)
    assert (info.value.line, info.value.col) == (2, 9)
    assert info.value.pointer().splitlines()[1] == " " * 8 + "^"


def test_unknown_channel_lists_known_ones():
    with pytest.raises(STLSyntaxError, match="unknown channel 'blue'; known channels: black, red, white, yellow"):
        parse("F (blue > 0.9)", signals=ZONES)
    with pytest.raises(KeyError, match="known channels"):
        (Signal("blue") > 1).bind(ZONES)


def test_bad_builder_arguments():
    with pytest.raises(ValueError, match="exceeds"):
        F[3, 1]
    with pytest.raises(ValueError, match="integer"):
        Interval(0, 2.5)
    with pytest.raises(ValueError, match="finite"):
        Signal("a") > math.nan
    with pytest.raises(TypeError):
        F(Signal("a") > 0, Signal("a") < 1)
    with pytest.raises(ValueError, match="keywords"):
        parse("a > 0", signals=("a", "F"))


GARBAGE_ALPHABET = list("FGU!~&|-><=()[],.0123456789 abcred_V") + ["inf", "true", "until", "->", "\n"]


@settings(max_examples=1000, deadline=None)
@given(st.one_of(st.text(max_size=40), st.lists(st.sampled_from(GARBAGE_ALPHABET), max_size=25).map("".join)))
def test_fuzzed_input_only_raises_syntax_error(text):
    try:
        phi = parse(text, signals=("a", "b", "c", "red"))
    except STLSyntaxError:
        return
    assert parse(str(phi), signals=("a", "b", "c", "red")) == phi
