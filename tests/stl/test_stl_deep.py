"""Deep and long formulas: no Python recursion anywhere (parser, tree operations, evaluators).

Every case runs under the default recursion limit (1000), ten times below the depths tested, so a
recursive code path anywhere fails with RecursionError.
"""

import copy
import math
import pickle
import sys

import pytest
import torch

from torchrl_stl.stl import And, F, G, Not, Or, Signal, parse

from stl_reference import rho as reference_rho

S = ("red", "blue")
DEEP = 10_000
CHAIN = 2_000


@pytest.fixture(autouse=True)
def default_recursion_limit():
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(1000)
    yield
    sys.setrecursionlimit(old)


def nested(n):
    return {
        "not": ("!" * n + "(red > 0.5)", 0),
        "tilde-not": ("~ " * n + "red > 0.5", 0),
        "F-bounded": ("F[0,1] " * n + "(red > 0.5)", n),
        "G-unbounded": ("G " * n + "(red > 0.5)", math.inf),
        "parens": ("(" * n + "red > 0.5" + ")" * n, 0),
        "and-nested": ("(red > 0.1 & " * n + "blue > 0.2" + ")" * n, 0),
        "and-or-nested": ("(red > 0.1 & (blue < 0.9 | " * (n // 2) + "blue > 0.2" + "))" * (n // 2), 0),
        "not-F-and": ("(red > 0.1 & !F[0,1] (" * (n // 2) + "blue > 0.2" + "))" * (n // 2), n // 2),
    }


def chains(n):
    return {
        "and-chain": (" & ".join(["red > 0.1"] * n), 0),
        "or-chain": (" | ".join(["red > 0.1", "blue < 0.3"] * (n // 2)), 0),
        "until-chain": (" U ".join(["red > 0.1", "blue < 0.3"] * (n // 2)), math.inf),
        "bounded-until-chain": (" U[0,1] ".join(["red > 0.1"] * n), n - 1),
        "implies-chain": (" -> ".join(["red > 0.1", "blue < 0.3"] * (n // 2)), 0),
    }


CASES = {**nested(DEEP), **chains(CHAIN)}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_deep_and_long_formulas_parse_print_and_compare(name):
    text, horizon = CASES[name]
    phi = parse(text, signals=S)
    assert phi.horizon == horizon
    assert phi.channels in (("red",), ("red", "blue"), ("blue", "red"))
    printed = str(phi)
    again = parse(printed, signals=S)
    assert again == phi and hash(again) == hash(phi) and str(again) == printed
    assert parse(text).bind(S) == phi  # unbound parse, then bind
    assert phi.signals == S
    assert repr(phi).count("Predicate(") == sum(1 for n in phi.walk() if type(n).__name__ == "Predicate")
    assert pickle.loads(pickle.dumps(phi)) == phi
    assert copy.deepcopy(phi) is phi
    assert phi != parse("red > 0.25", signals=S)


# T = 4 keeps the deep evaluations fast; min_samples is far above it, so windows are clipped here
# (the engine's convention), which is what the CLI's --allow-short scores.
@pytest.mark.parametrize("name", sorted(CASES))
def test_deep_and_long_formulas_evaluate(name):
    text, _ = CASES[name]
    phi = parse(text, signals=S)
    z = torch.rand(2, 4, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    rho = phi.robustness(z)
    trace = phi.robustness_trace(z)
    assert rho.shape == (2,) and trace.shape == (2, 4)
    assert torch.equal(trace[:, 0], rho)
    smooth = phi.robustness(z, approx="logsumexp", temperature=50.0)
    assert smooth.shape == (2,) and not torch.isnan(smooth).any()


def test_deep_until_and_implies_match_the_definition():
    # The reference recurses (and is exponential in the temporal depth), so the formulas stay
    # small; our side runs the same iterative code as above.
    z = torch.rand(3, 5, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    for text in (" U[0,2] ".join(["red > 0.3", "blue < 0.6"] * 3), " -> ".join(["red > 0.3", "blue < 0.6"] * 50),
                 "!F[0,1] (" * 10 + "red > 0.4" + ")" * 10):
        phi = parse(text, signals=S)
        for b in range(3):
            assert phi.robustness(z)[b].item() == pytest.approx(reference_rho(phi, z[b].tolist(), 0))


@pytest.mark.slow
def test_builder_api_deep_trees():
    red, blue = Signal("red"), Signal("blue")
    phi = red > 0.5
    for i in range(DEEP):
        phi = ~F[1, 2](phi) if i % 2 else G(phi)
    phi = phi.bind(S)
    assert phi.horizon == math.inf and phi.min_samples == DEEP + 1
    assert parse(str(phi), signals=S) == phi
    assert phi.robustness(torch.rand(2, 3, 2)).shape == (2,)
    psi = red > 0.1
    for _ in range(DEEP):
        psi = (blue > 0.2).until(psi.implies(red < 0.9), (0, 2))
    psi = psi.bind(S)
    assert psi.horizon == 2 * DEEP and len(list(psi.walk())) == 4 * DEEP + 1
    assert psi.robustness(torch.rand(2, 3, 2)).shape == (2,)
    # nested n-ary nodes flatten: 10,000 levels of (x & (x & ...)) make one And
    chi = blue > 0.0
    for _ in range(DEEP):
        chi = And((red > 0.1, chi))
    assert len(chi.args) == DEEP + 1 and chi == parse(" & ".join(["red > 0.1"] * DEEP + ["blue > 0"]))
    # alternating And/Or cannot flatten: a tree 10,000 deep
    alt = blue > 0.0
    for i in range(DEEP):
        alt = (Or if i % 2 else And)((red > 0.1, alt))
    assert hash(alt) == hash(parse(str(alt))) and alt == parse(str(alt))


def test_equal_deep_trees_built_separately():
    a = parse("!" * DEEP + "(red > 0.5)")
    b = Signal("red") > 0.5
    for _ in range(DEEP):
        b = Not(b)
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    c = Signal("red") > 0.6
    for _ in range(DEEP):
        c = Not(c)
    assert a != c


def test_min_samples():
    assert parse("F[2,5] G[1,3] (red > 0)").min_samples == 9
    assert parse("F[2,inf] G[1,3] (red > 0)").min_samples == 6
    assert parse("(red > 0) U[3,inf] F[0,2] (blue > 0)").min_samples == 6
    assert parse("red > 0").min_samples == 1
