"""Smooth robustness: convergence to hard, gradients, and STLRobustnessLoss."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from tensordict import TensorDict

from torchrl_stl.objectives import STLRobustnessLoss
from torchrl_stl.stl import parse, soft_max

from strategies import formulas, signals_batch


@pytest.mark.parametrize("mode", ["logsumexp", "softmax"])
@settings(max_examples=120, deadline=None)
@given(phi=formulas(depth=3), batch=signals_batch(max_T=8))
def test_smooth_converges_to_hard(mode, phi, batch):
    z = torch.tensor(batch, dtype=torch.float64)
    hard = phi.robustness_trace(z).numpy()
    errs = []
    for tau in (10.0, 100.0, 1e4):
        soft = phi.robustness_trace(z, approx=mode, temperature=tau).numpy()
        assert not np.isnan(soft).any()
        inf = np.isinf(hard)
        assert np.array_equal(soft[inf], hard[inf])
        errs.append(np.abs(soft[~inf] - hard[~inf]).max(initial=0.0))
    # every soft op over n values is within log(n)/tau (logsumexp) of the hard one
    assert errs[-1] < 1e-2
    assert errs[-1] <= errs[0] + 1e-12


def test_soft_max_bounds_and_infinities():
    x = torch.tensor([[0.0, 1.0, 3.0], [-math.inf, 2.0, -math.inf], [-math.inf] * 3, [1.0, math.inf, 0.0]])
    lse = soft_max(x, -1, 10.0, "logsumexp")
    sm = soft_max(x, -1, 10.0, "softmax")
    assert lse[0] >= 3.0 and lse[0] <= 3.0 + math.log(3) / 10
    assert sm[0] <= 3.0 and sm[0] > 2.9
    assert lse[1] == pytest.approx(2.0) and sm[1] == pytest.approx(2.0)
    assert lse[2] == -math.inf and sm[2] == -math.inf
    assert lse[3] == math.inf and sm[3] == math.inf
    x.requires_grad_(True)
    soft_max(x, -1, 10.0, "softmax").masked_fill(torch.tensor([False, False, True, True]), 0).sum().backward()
    assert torch.isfinite(x.grad).all()


@pytest.mark.parametrize("mode", ["logsumexp", "softmax"])
def test_gradcheck(mode):
    phi = parse("F[0,3] (a > 0.2 & G[0,2] (b < 0.5)) | (a > 0) U[1,3] (b > 0.1)", signals=("a", "b"))
    z = torch.randn(3, 6, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: phi.robustness(x, approx=mode, temperature=5.0), (z,))


def test_gradient_reaches_signal_through_empty_windows():
    phi = parse("F[0,2] (a > 0) & G[4,9] (b < 1) & (a > 0) U[3,8] (b > 0)", signals=("a", "b"))
    z = torch.randn(4, 5, 2, requires_grad=True)
    phi.robustness(z, approx="logsumexp").sum().backward()
    assert torch.isfinite(z.grad).all() and z.grad.abs().sum() > 0


def test_loss_module_keys_and_gradient():
    loss = STLRobustnessLoss("F[0,4] (red > 0.9)", signals=("red", "blue"), margin=0.1)
    z = torch.zeros(6, 5, 2, requires_grad=True)
    out = loss(TensorDict({"vfs": z}, batch_size=[6]))
    out["loss_stl"].backward()
    assert z.grad is not None and z.grad[..., 0].abs().sum() > 0
    assert out["robustness_hard"].item() == pytest.approx(-0.9)
    assert out["satisfaction"].item() == 0.0
    loss.set_keys(signal=("next", "traj"))
    assert loss.in_keys == [("next", "traj")]
    with pytest.raises(KeyError, match="set_keys"):
        loss(TensorDict({"vfs": z}, batch_size=[6]))
    out = loss(TensorDict({("next", "traj"): z.detach()}, batch_size=[6]))
    # logsumexp over 5 equal values overshoots the max by log(5) / temperature
    assert out["loss_stl"].item() == pytest.approx(0.1 + 0.9 - math.log(5) / 10, abs=1e-5)


def test_loss_module_raises_robustness_of_learnable_signal():
    torch.manual_seed(0)
    sig = ("black", "red", "white", "yellow")
    loss = STLRobustnessLoss(
        "F[0,3] (red > 0.9 & F[0,3] (black > 0.9)) & G[0,9] (yellow < 0.2)", sig, margin=0.05,
        temperature=20.0,
    )
    logits = torch.nn.Parameter(torch.randn(16, 10, 4))
    opt = torch.optim.Adam([logits], lr=0.1)
    first = None
    for _ in range(300):
        out = loss(TensorDict({"vfs": torch.sigmoid(logits)}, batch_size=[16]))
        first = out["robustness_hard"].item() if first is None else first
        opt.zero_grad()
        out["loss_stl"].backward()
        opt.step()
    rho = loss.formula.robustness(torch.sigmoid(logits))
    assert first < 0 and (rho > 0.04).all(), rho


def test_loss_rejects_bad_options():
    with pytest.raises(ValueError, match="approx"):
        STLRobustnessLoss("a > 0", ("a",), approx="max")
    with pytest.raises(ValueError):
        STLRobustnessLoss("a > 0", ("a",)).set_keys(vfs="x")
