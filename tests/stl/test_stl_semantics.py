"""Hard robustness against the brute-force reference (tests/stl_reference.py) and rtamt."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_stl.stl import parse
from torchrl_stl.stl.robustness import window_max, window_min

from rtamt_bridge import rtamt_spec
from stl_reference import rho, rho_trace
from strategies import SIGNALS, formulas, signals_batch


def assert_matches(actual, expected):
    actual = np.asarray(actual, dtype=np.float64)
    expected = np.asarray(expected, dtype=np.float64)
    assert actual.shape == expected.shape
    same_inf = (np.isinf(actual) & np.isinf(expected) & (np.sign(actual) == np.sign(expected)))
    close = np.isclose(actual, expected, rtol=0, atol=1e-9)
    assert np.all(same_inf | close), f"\nactual   {actual}\nexpected {expected}"


@settings(max_examples=400, deadline=None)
@given(formulas(depth=4), signals_batch())
def test_hard_matches_definition(phi, batch):
    z = torch.tensor(batch, dtype=torch.float64)  # [B, T, k]
    assert_matches(phi.robustness(z), [rho(phi, s, 0) for s in batch])
    assert_matches(phi.robustness_trace(z), [rho_trace(phi, s) for s in batch])


@settings(max_examples=150, deadline=None)
@given(formulas(depth=2, max_bound=30), signals_batch(max_T=40, max_B=2))
def test_long_windows_match_definition(phi, batch):
    # windows longer than the unfold threshold go through the van Herk path
    z = torch.tensor(batch, dtype=torch.float64)
    assert_matches(phi.robustness_trace(z), [rho_trace(phi, s) for s in batch])


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 60), st.integers(1, 50), st.one_of(st.none(), st.integers(1, 70)), st.integers(0, 2**31))
def test_window_reductions(m, L, w, seed):
    g = torch.Generator().manual_seed(seed)
    s = torch.randint(-5, 5, (3, m), generator=g).double()
    for fn, red, empty in ((window_max, max, -math.inf), (window_min, min, math.inf)):
        out = fn(s, w, L)
        ref = [[red(s[n, t : (m if w is None else t + w)].tolist(), default=empty) for t in range(L)]
               for n in range(3)]
        assert_matches(out, ref)


def test_leading_batch_dims_and_dtype():
    phi = parse("(a > 0) U[1,3] (b > 0.5) & G[0,2] (c < 1)", signals=SIGNALS)
    z = torch.randn(2, 3, 7, 3, dtype=torch.float64)
    r = phi.robustness(z)
    assert r.shape == (2, 3) and r.dtype == torch.float64
    assert phi.robustness_trace(z).shape == (2, 3, 7)
    flat = phi.robustness(z.reshape(6, 7, 3)).reshape(2, 3)
    assert torch.equal(r, flat)
    assert phi.robustness(z[0, 0]).shape == ()
    assert phi.robustness(z.float()).dtype == torch.float32
    assert phi.robustness(torch.ones(4, 3, dtype=torch.int64)).dtype == torch.get_default_dtype()


def test_empty_window_conventions():
    z = torch.zeros(1, 3, 3)
    sig = SIGNALS
    assert parse("F[5,6] (a > 0)", sig).robustness(z).item() == -math.inf
    assert parse("G[5,6] (a > 0)", sig).robustness(z).item() == math.inf
    assert parse("(a > 0) U[5,6] (b > 0)", sig).robustness(z).item() == -math.inf
    # clipped windows: F[0,10] on a 3-sample trace reads samples 0..2
    z[0, 2, 0] = 4.0
    assert parse("F[0,10] (a > 1)", sig).robustness(z).item() == 3.0
    # non-strict until: phi1 must hold at t' too
    z = torch.tensor([[[1.0, -1, 0], [-1.0, 1, 0]]])
    assert parse("(a > 0) U[0,1] (b > 0)", sig).robustness(z).item() == -1.0


def test_paper_formulas_hand_checked():
    sig = ("black", "red", "white", "yellow")
    T = 25
    z = torch.zeros(T, 4)
    z[3:10, 1] = 0.95  # red high from step 3 to 9
    phi_a = parse("F[0,2] G[0,5] (red > 0.9)", sig)
    # the best start in [0,2] is 2: G[0,5] over 2..7 contains step 2 (red = 0) -> -0.9
    assert phi_a.robustness(z).item() == pytest.approx(-0.9)
    z[2, 1] = 0.95
    assert phi_a.robustness(z).item() == pytest.approx(0.05)


def rtamt_robustness(phi, trace):
    pytest.importorskip("rtamt")
    spec = rtamt_spec(phi, SIGNALS)
    data = {"time": list(range(len(trace)))}
    for i, name in enumerate(SIGNALS):
        data[name] = [row[i] for row in trace]
    return spec.evaluate(data)[0][1]


@settings(max_examples=60, deadline=None)
@given(formulas(depth=3, consts=False, unbounded=False), signals_batch(max_T=10, max_B=1))
def test_against_rtamt(phi, batch):
    # rtamt agrees with the definition when every window of the formula fits in the trace
    trace = batch[0]
    need = max(phi.horizon + 1, 2)  # rtamt cannot evaluate a one-sample trace
    if len(trace) < need:
        trace = trace + [trace[-1]] * (need - len(trace))
    ours = phi.robustness(torch.tensor([trace], dtype=torch.float64)).item()
    assert ours == pytest.approx(rtamt_robustness(phi, trace), abs=1e-9)
