"""stl.check_signal: NaN, infinities, shapes and traces shorter than the formula reads."""

import math

import numpy as np
import pytest
import torch

from torchrl_stl.stl import SignalError, check_signal, parse

ZONES = ("black", "red")


def test_accepts_a_good_signal_and_casts():
    phi = parse("F[0,2] (red > 0.9)", signals=ZONES)
    z = check_signal(np.zeros((4, 3, 2), dtype=np.int64), phi)
    assert z.dtype == torch.get_default_dtype() and z.shape == (4, 3, 2)
    assert check_signal(torch.zeros(3, 2, dtype=torch.float64), phi).dtype == torch.float64


@pytest.mark.parametrize(
    "value, kind, fragment",
    [(math.nan, "nan", "contains NaN at t = 1, channel 1 ('red')"),
     (math.inf, "inf", "contains +inf at t = 1"),
     (-math.inf, "inf", "contains -inf at t = 1")],
)
def test_rejects_non_finite_values(value, kind, fragment):
    phi = parse("red > 0", signals=ZONES)
    z = torch.zeros(3, 2)
    z[1, 1] = value
    with pytest.raises(SignalError, match=fragment.replace("(", r"\(").replace(")", r"\)").replace("+", r"\+")) as info:
        check_signal(z, phi)
    assert info.value.kind == kind and "\n" not in str(info.value)
    zb = torch.zeros(2, 3, 2)
    zb[1, 2, 0] = value
    zb[0, 0, 0] = value
    with pytest.raises(SignalError, match=r"batch index \(0,\), t = 0, channel 0 \('black'\).*2 non-finite"):
        check_signal(zb, phi)


def test_short_signal_names_both_lengths_unless_allowed():
    phi = parse("G[5,10] (red > 0.9)", signals=ZONES)
    with pytest.raises(SignalError, match=r"has 3 samples but the formula needs 11 \(horizon 10 \+ 1\)") as info:
        check_signal(torch.zeros(3, 2), phi)
    assert (info.value.kind, info.value.length, info.value.needed) == ("short", 3, 11)
    z = check_signal(torch.full((3, 2), 0.1), phi, allow_short=True)
    assert phi.robustness(z).item() == math.inf  # the documented convention: an empty G window is +inf
    assert parse("F[5,10] (red > 0.9)", signals=ZONES).robustness(z).item() == -math.inf
    check_signal(torch.zeros(11, 2), phi)  # exactly long enough


def test_unbounded_formulas_need_their_lower_bounds():
    phi = parse("F[4,inf] G[0,2] (red > 0)", signals=ZONES)
    assert phi.min_samples == 7
    with pytest.raises(SignalError, match="needs 7 .*unbounded ones read to the end"):
        check_signal(torch.zeros(6, 2), phi)
    check_signal(torch.zeros(7, 2), phi)
    check_signal(torch.zeros(1, 2), parse("F (red > 0)", signals=ZONES))


@pytest.mark.parametrize(
    "signal, fragment",
    [(torch.zeros(3), "shaped \\[\\*B, T, k\\]"),
     (torch.zeros(0, 2), "empty"),
     (torch.zeros(3, 3), "3 channels on its last dim, the formula expects 2"),
     (torch.zeros(3, 2, dtype=torch.complex64), "real-valued"),
     ([["a", "b"]], "not a numeric array")],
)
def test_rejects_bad_shapes_and_dtypes(signal, fragment):
    with pytest.raises(SignalError, match=fragment):
        check_signal(signal, parse("red > 0", signals=ZONES))


def test_without_a_formula_only_values_and_shape_are_checked():
    check_signal(torch.zeros(1, 5))
    with pytest.raises(SignalError, match="NaN"):
        check_signal(torch.tensor([[0.0, math.nan]]), signals=("a", "b"))
    with pytest.raises(SignalError, match="expects 3"):
        check_signal(torch.zeros(2, 2), signals=("a", "b", "c"))
