"""The receding-horizon reading of a short trace (``pending=True``) and the negation normal form,
against an independent plain-Python reference written from their definitions (docs/stl-semantics.md,
"Receding horizon"): an eventuality whose window starts after the last sample is not yet due (+inf),
one that has started must be met within the trace, an invariant is checked on the samples there are.
"""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_stl.stl import Always, And, Const, Eventually, Implies, Not, Or, Predicate, STLRobustnessModule, Until, parse

from stl_reference import rho as reference_rho
from stl_reference import window
from strategies import SIGNALS, formulas, signals_batch


class NegatedUntil(Exception):
    pass


def pending_rho(phi, s, t, neg=False):
    """Robustness of ``phi`` (``neg``: of ``!phi``) at ``t`` on ``s`` under the pending reading, with
    the polarity carried down instead of a rewritten formula."""
    T = len(s)

    def r(f, u, n=neg):
        return pending_rho(f, s, u, n)

    if isinstance(phi, Const):
        v = math.inf if phi.value else -math.inf
        return -v if neg else v
    if isinstance(phi, Predicate):
        x = s[t][phi.index]
        v = x - phi.threshold if phi.op in (">", ">=") else phi.threshold - x
        return -v if neg else v
    if isinstance(phi, Not):
        return r(phi.child, t, not neg)
    if isinstance(phi, (And, Or)):
        vals = [r(a, t) for a in phi.args]
        conj = isinstance(phi, And) != neg  # !(a & b) = !a | !b
        return min(vals) if conj else max(vals)
    if isinstance(phi, Implies):  # a -> b = !a | b
        a, b = r(phi.lhs, t, not neg), r(phi.rhs, t)
        return min(a, b) if neg else max(a, b)
    if isinstance(phi, (Eventually, Always)):
        eventually = isinstance(phi, Eventually) != neg  # !G = F !
        vals = [r(phi.child, u) for u in window(t, phi.interval, T)]
        if eventually:
            return math.inf if t + phi.interval.lo > T - 1 else max(vals, default=-math.inf)
        return min(vals, default=math.inf)
    if isinstance(phi, Until):
        if neg:
            raise NegatedUntil
        if t + phi.interval.lo > T - 1:
            return math.inf
        return max([min([r(phi.lhs, v) for v in range(t, u + 1)] + [r(phi.rhs, u)])
                    for u in window(t, phi.interval, T)], default=-math.inf)
    raise TypeError(type(phi))


def _close(a, b):
    return (math.isinf(a) and a == b) or abs(a - b) < 1e-5


@settings(max_examples=400, deadline=None)
@given(formulas(depth=4), signals_batch())
def test_pending_robustness_matches_the_reference(phi, batch):
    z = torch.tensor(batch, dtype=torch.float64)
    try:
        want = [pending_rho(phi, s, 0) for s in batch]
    except NegatedUntil:
        with pytest.raises(ValueError, match="negated until"):
            phi.robustness(z, pending=True)
        return
    got = phi.robustness(z, pending=True).tolist()
    assert all(_close(g, w) for g, w in zip(got, want)), (str(phi), got, want)
    trace = phi.robustness_trace(z, pending=True)
    for b, s in enumerate(batch):
        assert all(_close(float(trace[b, t]), pending_rho(phi, s, t)) for t in range(len(s)))


@settings(max_examples=300, deadline=None)
@given(formulas(depth=4, unbounded=False, max_bound=4), st.data())
def test_on_a_trace_that_covers_the_formula_pending_is_the_standard_robustness(phi, data):
    T = int(phi.horizon) + 1 + data.draw(st.integers(0, 3))
    batch = data.draw(st.lists(st.lists(st.lists(st.integers(-20, 20).map(lambda i: i / 10), min_size=3, max_size=3),
                                        min_size=T, max_size=T), min_size=1, max_size=2))
    z = torch.tensor(batch, dtype=torch.float64)
    try:
        got = phi.robustness(z, pending=True)
    except ValueError:
        return  # a negated until: refused (above)
    assert torch.equal(got, phi.robustness(z))
    assert all(_close(float(g), reference_rho(phi, s, 0)) for g, s in zip(got, batch))


@settings(max_examples=400, deadline=None)
@given(formulas(depth=4), signals_batch())
def test_the_negation_normal_form_keeps_the_robustness_and_has_no_negation_above_a_predicate(phi, batch):
    try:
        n = phi.nnf()
    except ValueError as e:
        assert "negated until" in str(e)
        return
    assert not any(isinstance(f, (Not, Implies)) for f in n.walk())
    z = torch.tensor(batch, dtype=torch.float64)
    assert torch.equal(n.robustness(z), phi.robustness(z))


def test_pending_examples_by_hand():
    s = ("a", "b")
    z = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.0, 0.5]]])  # 3 samples
    rho = lambda text, **kw: float(parse(text, signals=s).robustness(z, **kw))  # noqa: E731
    assert rho("F[5,6] (a > 0.5)") == -math.inf  # standard: an empty window is violated
    assert rho("F[5,6] (a > 0.5)", pending=True) == math.inf  # pending: not yet due
    assert rho("F[2,6] (a > 0.5)", pending=True) == -0.5  # started: judged on the samples there are
    assert rho("!G[5,6] (a < 0.5)", pending=True) == math.inf  # = F[5,6] (a >= 0.5): not yet due
    assert rho("F[0,1] (a > 0.5) & F[4,9] (b > 0.9)", pending=True) == 0.5  # the part due now decides
    assert rho("(a < 2) U[3,4] (b > 0.9)", pending=True) == math.inf
    with pytest.raises(ValueError, match="negated until"):
        rho("!((a < 2) U[0,4] (b > 0.9))", pending=True)
    with pytest.raises(ValueError, match="negated until"):  # refused when the module is built
        STLRobustnessModule("!((a < 2) U[0,4] (b > 0.9))", signals=s, pending=True)


def test_the_smooth_pending_reading_is_the_hard_one_at_a_high_temperature():
    phi = parse("F[0,1] (a > 0.5) & F[4,9] (b > 0.9) & G[0,9] (a < 1.5)", signals=SIGNALS[:2])
    z = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.0, 0.5]]])
    hard = STLRobustnessModule(phi, pending=True)(z)
    soft = STLRobustnessModule(phi, pending=True, approx="logsumexp", temperature=1e4)(z)
    assert torch.allclose(hard, soft, atol=1e-3) and float(hard) == 0.5
