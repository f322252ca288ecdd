"""Batched quantitative semantics (hard and smooth) of STL formulas.

Every node is evaluated over the whole batch at once on a ``[N, L]`` tensor holding rho(t) for
``t = 0 .. L-1``; a node asks its children only for the prefix of the trace it needs, so
``robustness`` (L = 1 at the root) reads ``horizon + 1`` samples at most.

Finite-trace convention (docs/stl-semantics.md): the window of a temporal operator at t is
``[t+a, min(t+b, T-1)]``; an empty window gives -inf for F and U and +inf for G.

The tree is walked with an explicit stack (post-order), never by Python recursion, so formulas of
any depth evaluate (see :mod:`torchrl_stl.stl.ast`).

Hard semantics:
    * windowed max/min: a reverse cumulative max when every window reaches the trace end,
      ``unfold(...).amax`` for short windows, and the van Herk / Gil-Werman block algorithm
      (O(T) whatever the window) for long ones;
    * bounded until in O(T) through the lattice identity
      ``phi1 U[a,b] phi2 (t) = min(G[0,a] phi1 (t), F[a,b] phi2 (t), phi1 U phi2 (t+a))``,
      the unbounded until being one backward scan ``u(s) = min(r1(s), max(r2(s), u(s+1)))``
      over a trace truncated at ``t + b`` (exact: the bounded until never reads past it).

Smooth semantics replace every min/max of the *definition* by a soft version over the same
set of values (``logsumexp``: ``log sum exp(tau x) / tau``; ``softmax``: the softmax-weighted
mean). Windows are materialised with ``unfold``, so the smooth until costs O(T b^2) memory:
it is meant for gradient-based use on moderate batches.
"""

from __future__ import annotations

from typing import Sequence

import torch

from .ast import (
    Always,
    And,
    Const,
    Eventually,
    Formula,
    Implies,
    Not,
    Or,
    Predicate,
    Until,
)

__all__ = ["evaluate", "soft_max", "soft_min", "window_max", "window_min"]

_APPROX = ("hard", "logsumexp", "softmax")
_SHORT_WINDOW = 12  # unfold+amax below this window length, van Herk above (measured: see RESULTS)


# ----- windowed reductions (hard) ---------------------------------------------------------------
def _fill(s: torch.Tensor, n: int, value: float) -> torch.Tensor:
    return s.new_full((s.shape[0], n), value)


def _pad_to(s: torch.Tensor, n: int, value: float) -> torch.Tensor:
    m = s.shape[-1]
    if m >= n:
        return s[:, :n]
    return torch.cat((s, _fill(s, n - m, value)), dim=-1)


def _window_reduce(s: torch.Tensor, w: int | None, L: int, largest: bool) -> torch.Tensor:
    """``out[:, t] = max/min(s[:, t : t+w])`` for ``t < L`` (``w=None``: to the end).

    Positions past the end of ``s`` are outside every window; an empty window gives -inf (max)
    or +inf (min).
    """
    empty = float("-inf") if largest else float("inf")
    m = s.shape[-1]
    if m == 0:
        return _fill(s, L, empty)
    if w is None or w >= m:
        if L == 1:
            red = s.amax(-1, keepdim=True) if largest else s.amin(-1, keepdim=True)
            return red
        flipped = s.flip(-1)
        cum = (flipped.cummax(-1) if largest else flipped.cummin(-1)).values.flip(-1)
        return _pad_to(cum, L, empty)
    if L == 1:
        head = s[:, :w]
        return head.amax(-1, keepdim=True) if largest else head.amin(-1, keepdim=True)
    if w == 1:
        return _pad_to(s, L, empty)
    padded = _pad_to(s, L + w - 1, empty)
    if w <= _SHORT_WINDOW:
        win = padded.unfold(-1, w, 1)
        return win.amax(-1) if largest else win.amin(-1)
    return _van_herk(padded, w, L, largest, empty)


def _van_herk(x: torch.Tensor, w: int, L: int, largest: bool, empty: float) -> torch.Tensor:
    """Sliding max/min of window ``w`` over ``x`` (length >= L + w - 1) in O(len) work."""
    n = x.shape[0]
    nb = -(-(L + w - 1) // w)
    x = _pad_to(x, nb * w, empty).reshape(n, nb, w)
    op = torch.cummax if largest else torch.cummin
    prefix = op(x, -1).values.reshape(n, nb * w)  # running from each block start
    suffix = op(x.flip(-1), -1).values.flip(-1).reshape(n, nb * w)  # running to each block end
    # window [t, t+w-1] spans the end of t's block (suffix[t]) and the start of the next (prefix[t+w-1])
    a = suffix[:, :L]
    b = prefix[:, w - 1 : w - 1 + L]
    return torch.maximum(a, b) if largest else torch.minimum(a, b)


def window_max(s: torch.Tensor, w: int | None, L: int) -> torch.Tensor:
    """Sliding-window max over the last dim: ``[N, m] -> [N, L]`` (see module docstring)."""
    return _window_reduce(s, w, L, True)


def window_min(s: torch.Tensor, w: int | None, L: int) -> torch.Tensor:
    """Sliding-window min over the last dim: ``[N, m] -> [N, L]``."""
    return _window_reduce(s, w, L, False)


# ----- soft reductions --------------------------------------------------------------------------
def soft_max(x: torch.Tensor, dim: int, temperature: float, mode: str) -> torch.Tensor:
    """Smooth max over ``dim`` that tolerates infinities.

    ``-inf`` entries are left out, any ``+inf`` gives ``+inf`` and an all ``-inf`` slice gives
    ``-inf``; gradients stay finite in every case.
    """
    x = x.movedim(dim, -1)
    neg = x == float("-inf")
    any_pos = (x == float("inf")).any(-1)
    all_neg = neg.all(-1)
    bad = any_pos | all_neg
    xs = torch.where(torch.isfinite(x), x, torch.zeros((), dtype=x.dtype, device=x.device))
    logits = xs * temperature
    logits = logits.masked_fill(neg & ~bad.unsqueeze(-1), float("-inf"))
    if mode == "logsumexp":
        val = torch.logsumexp(logits, -1) / temperature
    else:
        val = (torch.softmax(logits, -1) * xs).sum(-1)
    val = val.masked_fill(any_pos, float("inf"))
    return val.masked_fill(all_neg & ~any_pos, float("-inf"))


def soft_min(x: torch.Tensor, dim: int, temperature: float, mode: str) -> torch.Tensor:
    """Smooth min over ``dim`` (``-soft_max(-x)``)."""
    return -soft_max(-x, dim, temperature, mode)


# ----- evaluators -------------------------------------------------------------------------------
class _Evaluator:
    def __init__(self, z: torch.Tensor, pending: bool = False):
        self.z = z  # [N, T, k]
        self.N, self.T = z.shape[0], z.shape[1]
        # pending: an eventuality (F, U) whose window starts after the last sample is not yet due:
        # +inf (in negation normal form, where no negation sits above it), instead of -inf
        self.pending = pending

    def _not_due(self, out: torch.Tensor, visible: int) -> torch.Tensor:
        """``out`` with the positions ``t >= visible`` (window starting after the trace) set to
        +inf where the evaluation is pending."""
        if self.pending and visible < out.shape[-1]:
            out = out.clone()
            out[:, max(visible, 0):] = float("inf")
        return out

    def full(self, L: int, value: float) -> torch.Tensor:
        return self.z.new_full((self.N, L), value)

    def child_len(self, L: int, hi: int | None) -> int:
        """Prefix of the child's trace needed for windows reaching ``t + hi``, ``t < L``."""
        if hi is None:
            return self.T
        return min(L - 1 + hi, self.T - 1) + 1

    def __call__(self, root: Formula, L: int) -> torch.Tensor:
        """rho of ``root`` at ``t = 0 .. L-1``: ``[N, L]``.

        Iterative post-order over the tree (no Python recursion, any depth): ``todo`` holds
        ``(node, L, ready)`` frames, ``vals`` the results of finished sub-trees in order.
        """
        T = self.T
        todo: list = [(root, L, False)]
        vals: list[torch.Tensor] = []
        push, pop = todo.append, todo.pop
        while todo:
            node, L, ready = pop()
            if isinstance(node, Predicate):
                x = self.z[:, :L, node.index]
                vals.append(x - node.threshold if node.greater else node.threshold - x)
            elif isinstance(node, Const):
                vals.append(self.full(L, float("inf") if node.value else float("-inf")))
            elif not ready:
                if isinstance(node, (Eventually, Always)):
                    if node.interval.lo > T - 1:  # empty window everywhere: the child is not read
                        due = isinstance(node, Eventually) and not self.pending
                        vals.append(self.full(L, float("-inf") if due else float("inf")))
                        continue
                    push((node, L, True))
                    push((node.child, self.child_len(L, node.interval.hi), False))
                elif isinstance(node, Until):
                    if node.interval.lo > T - 1:
                        vals.append(self.full(L, float("inf") if self.pending else float("-inf")))
                        continue
                    Tp = self.child_len(L, node.interval.hi)
                    push((node, L, True))
                    push((node.rhs, Tp, False))
                    push((node.lhs, Tp, False))
                elif isinstance(node, (Not, And, Or, Implies)):
                    push((node, L, True))
                    for c in reversed(node.children()):
                        push((c, L, False))
                else:
                    raise TypeError(f"unknown formula node {type(node).__name__}")
            elif isinstance(node, Not):
                vals[-1] = -vals[-1]
            # (no tensor is kept in a local: children's results are freed as soon as they are
            # used, so the allocator reuses their memory as the recursive version did)
            elif isinstance(node, (And, Or)):
                n = len(node.args)
                out = self.reduce(vals[-n:], largest=isinstance(node, Or))
                del vals[-n:]
                vals.append(out)
                del out
            elif isinstance(node, Implies):
                rhs = vals.pop()
                vals[-1] = self.reduce([-vals[-1], rhs], largest=True)
                del rhs
            elif isinstance(node, (Eventually, Always)):
                a, b = node.interval.lo, node.interval.hi
                child = vals.pop()[:, a:]
                out = self.window(child, None if b is None else b - a + 1, L, isinstance(node, Eventually))
                vals.append(self._not_due(out, child.shape[-1]) if isinstance(node, Eventually) else out)
                del child, out
            else:  # Until
                r2 = vals.pop()
                visible = r2.shape[-1] - node.interval.lo
                vals[-1] = self._not_due(self.until(vals[-1], r2, node.interval.lo, node.interval.hi, L), visible)
                del r2
        (out,) = vals
        return out


class _HardEvaluator(_Evaluator):
    def reduce(self, xs: list[torch.Tensor], largest: bool) -> torch.Tensor:
        op = torch.maximum if largest else torch.minimum
        out = xs[0]
        for x in xs[1:]:
            out = op(out, x)
        return out

    def window(self, s, w, L, largest):
        return _window_reduce(s, w, L, largest)

    def until(self, r1, r2, a, b, L):
        Tp = r1.shape[-1]
        g = _window_reduce(r1, a + 1, L, largest=False)
        # unbounded until u(s), s = a .. Tp-1, by one backward scan (time-major for contiguity)
        r1t, r2t = r1[:, a:].t().contiguous(), r2[:, a:].t().contiguous()
        m = Tp - a
        u = torch.empty_like(r1t)
        u[m - 1] = torch.minimum(r1t[m - 1], r2t[m - 1])
        for s in range(m - 2, -1, -1):
            torch.minimum(r1t[s], torch.maximum(r2t[s], u[s + 1]), out=u[s])
        out = torch.minimum(g, _pad_to(u.t(), L, float("-inf")))
        if b is not None:
            out = torch.minimum(out, _window_reduce(r2[:, a:], b - a + 1, L, largest=True))
        return out


class _SmoothEvaluator(_Evaluator):
    def __init__(self, z, temperature: float, mode: str, pending: bool = False):
        super().__init__(z, pending)
        self.tau, self.mode = temperature, mode

    def _soft(self, x, largest):
        fn = soft_max if largest else soft_min
        return fn(x, -1, self.tau, self.mode)

    def reduce(self, xs, largest):
        return self._soft(torch.stack(xs, -1), largest)

    def _windows(self, s, w, L, fill):
        """``[N, m] -> [N, L, w]`` with ``fill`` outside the signal."""
        return _pad_to(s, L + w - 1, fill).unfold(-1, w, 1)

    def window(self, s, w, L, largest):
        m = s.shape[-1]
        w = m if (w is None or w > m) else w
        if m == 0:
            return self.full(L, float("-inf") if largest else float("inf"))
        fill = float("-inf") if largest else float("inf")
        return self._soft(self._windows(s, w, L, fill), largest)

    def until(self, r1, r2, a, b, L):
        Tp = r1.shape[-1]
        J = Tp  # offsets j = 0 .. Tp-1 (t + j <= Tp - 1)
        inf = float("inf")
        R1 = self._windows(r1, J, L, inf)  # [N, L, J]: r1(t+i)
        R2 = self._windows(r2, J, L, inf)  # [N, L, J]: r2(t+j)
        idx = torch.arange(J, device=r1.device)
        tri = idx.view(J, 1) >= idx.view(1, J)  # [j, i]: i <= j
        P = torch.where(tri, R1.unsqueeze(-2), torch.full((), inf, dtype=r1.dtype, device=r1.device))
        vals = self._soft(torch.cat((P, R2.unsqueeze(-1)), -1), largest=False)  # [N, L, J]
        t = torch.arange(L, device=r1.device).view(L, 1)
        hi = J - 1 if b is None else b
        valid = (idx.view(1, J) >= a) & (idx.view(1, J) <= hi) & (t + idx.view(1, J) <= Tp - 1)
        vals = vals.masked_fill(~valid, float("-inf"))
        return self._soft(vals, largest=True)


def _as_signal(signal) -> torch.Tensor:
    z = signal if isinstance(signal, torch.Tensor) else torch.as_tensor(signal)
    if not (z.is_floating_point()):
        z = z.to(torch.get_default_dtype())
    if z.ndim < 2:
        raise ValueError(f"signal must be shaped [*B, T, k] (time on dim -2), got shape {tuple(z.shape)}")
    if z.shape[-2] == 0:
        raise ValueError("signal has no time steps (T = 0)")
    return z


def evaluate(
    phi: Formula,
    signal,
    *,
    approx: str = "hard",
    temperature: float = 10.0,
    signals: Sequence[str] | None = None,
    trace: bool = False,
    pending: bool = False,
) -> torch.Tensor:
    """Robustness of ``phi`` on ``signal [*B, T, k]``: ``[*B]`` at t = 0, or ``[*B, T]`` with
    ``trace=True``. See :meth:`Formula.robustness` (``pending``: the receding-horizon reading of
    a trace shorter than the formula)."""
    if approx not in _APPROX:
        raise ValueError(f"approx must be one of {_APPROX}, got {approx!r}")
    if approx != "hard" and not (temperature > 0):
        raise ValueError(f"temperature must be > 0, got {temperature}")
    if signals is not None:
        phi = phi.bind(signals)
    if pending:
        phi = phi.nnf()
    unbound, orders = phi._channel_orders()
    z = _as_signal(signal)
    if unbound:
        raise ValueError(
            f"formula {phi} is not bound to channel names: pass signals=(...) here, or build it "
            "with parse(text, signals=...) or Formula.bind(...)"
        )
    if len(orders) > 1:
        raise ValueError(f"formula mixes channel orders {sorted(orders)}; bind it to one order")
    if orders:
        k = len(orders[0])
        if z.shape[-1] != k:
            raise ValueError(
                f"signal has {z.shape[-1]} channels on its last dim, the formula expects {k} "
                f"({', '.join(orders[0])}); signals are shaped [*B, T, k]"
            )
    batch, T = z.shape[:-2], z.shape[-2]
    zf = z.reshape(-1, T, z.shape[-1])
    ev = _HardEvaluator(zf, pending) if approx == "hard" else _SmoothEvaluator(zf, float(temperature), approx, pending)
    L = T if trace else 1
    out = ev(phi, L)
    return out.reshape(*batch, T) if trace else out.reshape(batch)
