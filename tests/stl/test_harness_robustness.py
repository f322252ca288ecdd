"""The STL engine's smooth semantics and its checks against a plain-Python reference (issue 17).

The smooth semantics (docs/stl-semantics.md and robustness.py's docstring) replace every min / max
of the definition by a soft one *over the same set of values*: ``logsumexp`` is
``log(sum(exp(tau x))) / tau``, ``softmax`` the softmax(tau x)-weighted mean; a soft max leaves
``-inf`` out, is ``+inf`` if any value is, and ``-inf`` over no finite value. The until is
``softmax over t' in [t+a, t+b] of softmin({rho2(t')} + {rho1(t'') : t <= t'' <= t'})``. The
reference is the brute-force definition (tests/stl_reference.py) with these soft reductions, in
``math`` over lists, evaluated at every t.
"""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_stl.stl import parse
from torchrl_stl.stl.robustness import evaluate, soft_max, soft_min, window_max, window_min

from stl_reference import rho
from strategies import SIGNALS, formulas, signals_batch


def ref_soft_max(xs, tau, mode):
    xs = list(xs)
    if any(x == math.inf for x in xs):
        return math.inf
    xs = [x for x in xs if x != -math.inf]
    if not xs:
        return -math.inf
    m = max(xs)
    e = [math.exp(tau * (x - m)) for x in xs]
    if mode == "logsumexp":
        return m + math.log(sum(e)) / tau
    return sum(w * x for w, x in zip(e, xs)) / sum(e)


def ref_soft_min(xs, tau, mode):
    return -ref_soft_max([-x for x in xs], tau, mode)


def soft_rho(phi, s, t, tau, mode):
    return rho(phi, s, t, smax=lambda xs: ref_soft_max(xs, tau, mode), smin=lambda xs: ref_soft_min(xs, tau, mode))


def close(a, b, tol=1e-7):
    if math.isinf(b) or math.isinf(a):
        return a == b
    return abs(a - b) <= tol * max(1.0, abs(b))


@pytest.mark.parametrize("mode", ["logsumexp", "softmax"])
@settings(max_examples=80, deadline=None)
@given(phi=formulas(depth=3, max_bound=5), batch=signals_batch(max_T=7, max_B=2),
       tau=st.sampled_from([0.5, 2.0, 7.0]))
def test_smooth_semantics_match_the_reference(mode, phi, batch, tau):
    z = torch.tensor(batch, dtype=torch.float64)
    got = phi.robustness_trace(z, approx=mode, temperature=tau)
    at0 = phi.robustness(z, approx=mode, temperature=tau)
    for b, s in enumerate(batch):
        for t in range(len(s)):
            want = soft_rho(phi, s, t, tau, mode)
            assert close(got[b, t].item(), want), (str(phi), b, t, got[b, t].item(), want)
        assert close(at0[b].item(), soft_rho(phi, s, 0, tau, mode))


FIXED = ["F[0,1] (a > 0)", "G[1,3] (b < 0.5)", "(a > 0) U[0,2] (b > 0)", "(a > 0) U[1,3] (c > 0.2)",
         "F[0,2] G[0,1] (a > 0) | !(b > 0.3)", "(a > 0) -> F[1,2] (c > 0)", "G (a > -1) & F (b > 0)",
         "(b > 0) U (c > 0)", "F[2,4] (a > 0) & G[0,2] (c < 0.8)"]


@pytest.mark.parametrize("mode", ["logsumexp", "softmax"])
@pytest.mark.parametrize("text", FIXED)
def test_smooth_traces_of_fixed_formulas(mode, text):
    """Every t of the trace: windows that end before the trace does, nested and unbounded ones."""
    phi = parse(text, SIGNALS)
    z = torch.rand(2, 8, 3, generator=torch.Generator().manual_seed(len(text)), dtype=torch.float64) * 2 - 1
    for tau in (0.5, 3.0):
        got = phi.robustness_trace(z, approx=mode, temperature=tau)
        for b in range(2):
            s = z[b].tolist()
            for t in range(8):
                assert close(got[b, t].item(), soft_rho(phi, s, t, tau, mode)), (text, tau, b, t)


@pytest.mark.parametrize("text", FIXED + ["(a > 0) U[2,3] (b > 0.5)", "!((c < 0) U[1,2] (a > 0.3))"])
def test_hard_traces_of_fixed_formulas(text):
    """The hard engine at every t against the definition: bounded untils whose window ends before
    the trace does (the lattice identity's F[a,b] and G[0,a] terms), on signals with long runs."""
    phi = parse(text, SIGNALS)
    g = torch.Generator().manual_seed(len(text) + 1)
    z = torch.rand(3, 9, 3, generator=g, dtype=torch.float64) * 2 - 1
    z[2] = torch.where(z[2] > -0.5, 0.7, -0.7)  # long runs of one sign
    got = phi.robustness_trace(z)
    for b in range(3):
        s = z[b].tolist()
        for t in range(9):
            assert close(got[b, t].item(), rho(phi, s, t)), (text, b, t)


def test_smooth_by_hand():
    sig = ("a", "b")
    z = torch.tensor([[0.0, 1.0], [2.0, -1.0], [1.0, 0.5]], dtype=torch.float64)  # [T=3, k=2]
    tau = 2.0
    # F[0,2] (a > 0): logsumexp of (0, 2, 1) at tau 2
    lse = math.log(math.exp(0) + math.exp(4) + math.exp(2)) / 2
    assert parse("F[0,2] (a > 0)", sig).robustness(z, approx="logsumexp", temperature=tau).item() == pytest.approx(lse)
    w = [math.exp(0), math.exp(4), math.exp(2)]
    sm = (0 * w[0] + 2 * w[1] + 1 * w[2]) / sum(w)
    assert parse("F[0,2] (a > 0)", sig).robustness(z, approx="softmax", temperature=tau).item() == pytest.approx(sm)
    # G[1,2] (b < 1): soft min of (2, 0.5)
    g = -math.log(math.exp(-4) + math.exp(-1)) / 2
    assert parse("G[1,2] (b < 1)", sig).robustness(z, approx="logsumexp", temperature=tau).item() == pytest.approx(g)
    # default temperature is 10
    d = math.log(math.exp(0) + math.exp(20) + math.exp(10)) / 10
    assert parse("F[0,2] (a > 0)", sig).robustness(z, approx="logsumexp").item() == pytest.approx(d)


def test_soft_reductions_on_other_dims_and_min():
    x = torch.tensor([[0.0, 3.0], [1.0, -math.inf], [2.0, 5.0]])  # reduce over dim 0
    got = soft_max(x, 0, 1.0, "logsumexp")
    assert got[0].item() == pytest.approx(ref_soft_max([0.0, 1.0, 2.0], 1.0, "logsumexp"))
    assert got[1].item() == pytest.approx(ref_soft_max([3.0, 5.0], 1.0, "logsumexp"))
    got = soft_min(x, 0, 3.0, "softmax")
    assert got[0].item() == pytest.approx(ref_soft_min([0.0, 1.0, 2.0], 3.0, "softmax"))
    assert got[1].item() == -math.inf
    assert soft_min(torch.tensor([math.inf, math.inf]), 0, 1.0, "softmax").item() == math.inf
    assert soft_min(torch.tensor([math.inf, 2.0]), 0, 1.0, "logsumexp").item() == pytest.approx(2.0)


def test_window_reductions_at_the_edges_by_hand():
    s = torch.tensor([[3.0, 1.0, 4.0, 1.0, 5.0]])
    assert window_max(s, 2, 5).tolist() == [[3.0, 4.0, 4.0, 5.0, 5.0]]
    assert window_min(s, 2, 7).tolist() == [[1.0, 1.0, 1.0, 1.0, 5.0, math.inf, math.inf]]
    assert window_max(s, None, 3).tolist() == [[5.0, 5.0, 5.0]]
    assert window_min(s, None, 1).tolist() == [[1.0]]
    assert window_max(s, 3, 1).tolist() == [[4.0]]
    assert window_min(s, 1, 6).tolist() == [[3.0, 1.0, 4.0, 1.0, 5.0, math.inf]]
    assert window_max(s[:, :0], 2, 2).tolist() == [[-math.inf, -math.inf]]
    assert window_max(s, 9, 2).tolist() == [[5.0, 5.0]]
    long = torch.arange(40.0)[None]
    assert window_min(long, 13, 30).tolist() == [list(map(float, range(30)))]
    assert window_max(long, 13, 30).tolist() == [[float(min(t + 12, 39)) for t in range(30)]]


def test_until_by_hand():
    sig = ("a", "b")
    # a holds at 0..2, b first at 2: a U[1,3] b holds with margin min(a over 0..2, b at 2)
    z = torch.tensor([[1.0, -1.0], [2.0, -2.0], [0.5, 3.0], [-1.0, 4.0]])
    phi = parse("(a > 0) U[1,3] (b > 0)", sig)
    want = max(min(-2.0, 1.0, 2.0), min(3.0, 1.0, 2.0, 0.5), min(4.0, 1.0, 2.0, 0.5, -1.0))
    assert phi.robustness(z).item() == pytest.approx(want)
    trace = phi.robustness_trace(z)
    assert trace.shape == (4,) and trace[0].item() == pytest.approx(want)
    assert trace[2].item() == pytest.approx(min(4.0, 0.5, -1.0))  # window [3, 5] clipped to 3
    assert trace[3].item() == -math.inf  # window [4, 6] is past the end
    assert trace[1].item() == pytest.approx(max(min(3.0, 2.0, 0.5), min(4.0, 2.0, 0.5, -1.0)))
    unb = parse("(a > 0) U (b > 0)", sig)
    assert unb.robustness(z).item() == pytest.approx(max(min(-1.0, 1.0), min(-2.0, 1.0, 2.0), 0.5, -1.0))


def test_evaluate_checks_its_options():
    phi = parse("F[0,1] (a > 0)", SIGNALS)
    z = torch.zeros(3, 3)
    with pytest.raises(ValueError):
        evaluate(phi, z, approx="max")
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError):
            evaluate(phi, z, approx="logsumexp", temperature=bad)
    assert evaluate(phi, z, approx="hard", temperature=0.0).item() == 0.0  # unused by hard
    with pytest.raises(ValueError):
        evaluate(phi, torch.zeros(3))  # no time dim
    with pytest.raises(ValueError):
        evaluate(phi, torch.zeros(0, 3))  # T = 0
    with pytest.raises(ValueError):
        evaluate(phi, torch.zeros(3, 2))  # 2 channels, 3 expected
    with pytest.raises(ValueError):
        evaluate(parse("F[0,1] (a > 0)"), z)  # unbound
    assert evaluate(parse("F[0,1] (b > 0)"), torch.tensor([[0.0, 1.0, 0.0]]), signals=SIGNALS).item() == 1.0
    mixed = parse("F[0,1] (a > 0)", ("a", "b")) & parse("b > 0", ("b", "a"))
    with pytest.raises(ValueError):
        evaluate(mixed, torch.zeros(2, 2))
    assert evaluate(phi, [[0.5, 0, 0], [1.5, 0, 0]]).item() == 1.5  # nested lists are signals too
    ints = evaluate(phi, torch.tensor([[1, 0, 0], [2, 0, 0]]))
    assert ints.dtype == torch.get_default_dtype() and ints.item() == 2.0
    tr = evaluate(phi, torch.zeros(2, 4, 3), trace=True)
    assert tr.shape == (2, 4)


def test_constant_formulas_and_empty_windows_in_smooth_mode():
    z = torch.zeros(1, 3, 3)
    for mode in ("logsumexp", "softmax"):
        assert parse("F[5,6] (a > 0)", SIGNALS).robustness(z, approx=mode).item() == -math.inf
        assert parse("G[5,6] (a > 0)", SIGNALS).robustness(z, approx=mode).item() == math.inf
        assert parse("(a > 0) U[4,6] (b > 0)", SIGNALS).robustness(z, approx=mode).item() == -math.inf
        assert parse("true & (a > -1)", SIGNALS).robustness(z, approx=mode).item() == pytest.approx(1.0)


@pytest.mark.parametrize("w", [13, 14, 17, 25])
def test_long_window_reductions_on_every_block_alignment(w):
    """The van Herk path (windows above 12) for every L and trace length around its block
    boundaries, against the brute-force window."""
    g = torch.Generator().manual_seed(w)
    for L in range(1, 2 * w + 2):
        for m in sorted({L + w - 1, L + w, L + w + 3, L, max(1, L - 5)}):
            s = torch.randint(-9, 9, (2, m), generator=g).double()
            for fn, red, empty in ((window_max, max, -math.inf), (window_min, min, math.inf)):
                got = fn(s, w, L).tolist()
                want = [[red(s[n, t : t + w].tolist(), default=empty) for t in range(L)] for n in range(2)]
                assert got == want, (w, L, m)


@pytest.mark.parametrize("approx", ["hard", "logsumexp", "softmax"])
def test_evaluation_stays_on_the_device_of_the_signal(approx):
    """Planning runs on the model env's device: every tensor the engine makes must be made there
    (``meta`` stands in for an accelerator: it fails on any mix with non-scalar CPU tensors)."""
    texts = ["(a > 0) U[1,3] (b > 0) & F[0,2] (c < 1) | G (a > 0) -> !(b > 0)",
             "G[0,20] (a > 0) & F[2,30] (b < 0.5) & (c > 0) U (a > 0)",  # long windows, unbounded until
             "F[40,50] (a > 0) | G[40,50] (b > 0) | (a > 0) U[40,50] (c > 0) | true & !false"]  # empty windows
    z = torch.zeros(2, 25, 3, device="meta")
    for text in texts:
        phi = parse(text, SIGNALS)
        assert phi.robustness(z, approx=approx).device.type == "meta"
        assert phi.robustness_trace(z, approx=approx).shape == (2, 25)


def test_integer_signals_are_read_as_floats():
    """An integer signal is cast to the default float dtype: the same robustness as its float copy,
    also where the engine fills a whole trace with +-inf (an empty window, a constant)."""
    zi = torch.tensor([[[1, 0, 2], [0, 3, 1], [2, 2, 0]]])  # [1, T=3, 3]
    zf = zi.to(torch.get_default_dtype())
    for text in ("F[5,6] (a > 0)", "G[4,5] (b < 1) & F[0,2] (c > 1)", "(a > 0) U[0,1] (b > 2)", "F[0,2] (a > 1)"):
        phi = parse(text, SIGNALS)
        assert phi.robustness(zi).dtype == torch.get_default_dtype()
        assert torch.equal(phi.robustness(zi), phi.robustness(zf)), text
        assert torch.equal(evaluate(phi, zi, trace=True), evaluate(phi, zf, trace=True)), text


def test_the_default_temperature_is_ten():
    phi = parse("F[0,2] (a > 0) & G[0,1] (b < 0.5)", SIGNALS)
    z = torch.rand(3, 4, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    for mode in ("logsumexp", "softmax"):
        assert torch.equal(evaluate(phi, z, approx=mode), evaluate(phi, z, approx=mode, temperature=10.0))
        assert not torch.equal(evaluate(phi, z, approx=mode), evaluate(phi, z, approx=mode, temperature=11.0))
