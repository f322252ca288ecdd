"""Immutable STL formula trees.

Every node is a frozen dataclass: structural equality, hashable, printable back to text that
:func:`torchrl_stl.stl.parse` reads to an equal tree. The quantitative semantics live in
:mod:`torchrl_stl.stl.robustness`; this module only describes formulas.

Channel binding: a :class:`Predicate` names a channel (``"red"``); to evaluate it the formula must
know the channel order of the signal. :func:`~torchrl_stl.stl.parse` with ``signals=`` binds every
predicate; builder formulas are bound with :meth:`Formula.bind` (or ``signals=`` at evaluation).
Binding does not change equality: two formulas are equal when they read the same channel names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Iterator, Literal, Sequence

if TYPE_CHECKING:  # pragma: no cover
    import torch

__all__ = [
    "Formula",
    "Const",
    "Predicate",
    "Not",
    "And",
    "Or",
    "Implies",
    "Eventually",
    "Always",
    "Until",
    "Interval",
    "Signal",
    "F",
    "G",
    "U",
    "true",
    "false",
    "resolve_channel",
]

Approx = Literal["hard", "logsumexp", "softmax"]
CompareOp = Literal[">", ">=", "<", "<="]

# Printing precedence, loosest first (the parser uses the same ladder).
_PREC_IMPLIES, _PREC_OR, _PREC_AND, _PREC_UNTIL, _PREC_UNARY, _PREC_ATOM = range(1, 7)


@dataclass(frozen=True)
class Interval:
    """A closed discrete-time interval ``[lo, hi]``; ``hi=None`` means unbounded (``inf``)."""

    lo: int = 0
    hi: int | None = None

    def __post_init__(self) -> None:
        for name, v in (("lower", self.lo), ("upper", self.hi)):
            if v is None and name == "upper":
                continue
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"interval {name} bound must be a non-negative integer, got {v!r}")
            if v < 0:
                raise ValueError(f"interval {name} bound must be non-negative, got {v}")
        if self.hi is not None and self.hi < self.lo:
            raise ValueError(f"empty interval [{self.lo},{self.hi}]: lower bound exceeds upper bound")

    @classmethod
    def make(cls, spec: "Interval | tuple | Sequence | None") -> "Interval":
        """Builds an interval from ``None`` (``[0, inf]``), a pair ``(lo, hi)`` or an Interval."""
        if spec is None:
            return cls()
        if isinstance(spec, Interval):
            return spec
        lo, hi = spec
        if hi is not None and isinstance(hi, float) and math.isinf(hi):
            hi = None
        return cls(lo, hi)

    @property
    def unbounded(self) -> bool:
        return self.hi is None

    def __str__(self) -> str:
        return f"[{self.lo},{'inf' if self.hi is None else self.hi}]"


class Formula:
    """Base class of STL formula nodes.

    Formulas compose with ``&`` (and), ``|`` (or), ``~`` (not) and :meth:`implies`; temporal
    operators come from :data:`F`, :data:`G` and :data:`U`.

    Examples:
        >>> from torchrl_stl.stl import Signal, F, G
        >>> red = Signal("red")
        >>> phi = F[0, 2](G[0, 5](red > 0.9))
        >>> str(phi)
        'F[0,2] G[0,5] (red > 0.9)'
        >>> phi.horizon
        7
    """

    _prec: int = _PREC_ATOM

    # ----- structure ----------------------------------------------------------------------------
    def children(self) -> tuple["Formula", ...]:
        return ()

    def walk(self) -> Iterator["Formula"]:
        """Yields every node, parents before children."""
        yield self
        for c in self.children():
            yield from c.walk()

    @property
    def horizon(self) -> int | float:
        """Largest time offset the formula reads at t = 0 (``math.inf`` if unbounded).

        A trace needs ``horizon + 1`` samples for no window to be clipped.
        """
        raise NotImplementedError

    @property
    def channels(self) -> tuple[str, ...]:
        """Channel names read, in order of first appearance."""
        seen: dict[str, None] = {}
        for node in self.walk():
            if isinstance(node, Predicate):
                seen.setdefault(node.channel, None)
        return tuple(seen)

    @property
    def signals(self) -> tuple[str, ...] | None:
        """The channel order this formula is bound to, or ``None`` if (partly) unbound."""
        sigs = {n.signals for n in self.walk() if isinstance(n, Predicate)}
        if len(sigs) == 1:
            return next(iter(sigs))
        return None if sigs else ()

    def bind(self, signals: Sequence[str]) -> "Formula":
        """Returns the same formula with every predicate bound to the channel order ``signals``.

        Raises:
            KeyError: a channel is not among ``signals`` (the message lists the known ones).
        """
        signals = tuple(signals)
        return self._map_predicates(
            lambda p: replace(p, channel=resolve_channel(p.channel, signals), signals=signals)
        )

    def _map_predicates(self, fn) -> "Formula":
        raise NotImplementedError

    # ----- composition --------------------------------------------------------------------------
    def __and__(self, other: "Formula") -> "Formula":
        return And((self, _as_formula(other)))

    def __or__(self, other: "Formula") -> "Formula":
        return Or((self, _as_formula(other)))

    def __invert__(self) -> "Formula":
        return Not(self)

    def implies(self, other: "Formula") -> "Formula":
        return Implies(self, _as_formula(other))

    def until(self, other: "Formula", interval=None) -> "Formula":
        return Until(self, _as_formula(other), Interval.make(interval))

    # ----- evaluation ---------------------------------------------------------------------------
    def robustness(
        self,
        signal: "torch.Tensor",
        *,
        approx: Approx = "hard",
        temperature: float = 10.0,
        signals: Sequence[str] | None = None,
    ) -> "torch.Tensor":
        """Robustness at t = 0.

        Args:
            signal: ``[*B, T, k]`` trace (time on dim -2, channels on dim -1). Floating dtype and
                device are kept; integer input is cast to the default float dtype.
            approx: ``"hard"`` (exact min/max), ``"logsumexp"`` or ``"softmax"`` (smooth, for
                gradients; converge to hard as ``temperature`` grows).
            temperature: inverse temperature of the smooth approximations.
            signals: channel order, needed only if the formula was not bound when built.

        Returns:
            ``[*B]`` robustness values.
        """
        from .robustness import evaluate

        return evaluate(self, signal, approx=approx, temperature=temperature, signals=signals, trace=False)

    def robustness_trace(
        self,
        signal: "torch.Tensor",
        *,
        approx: Approx = "hard",
        temperature: float = 10.0,
        signals: Sequence[str] | None = None,
    ) -> "torch.Tensor":
        """Robustness at every t: ``[*B, T]`` for a ``[*B, T, k]`` signal (see :meth:`robustness`)."""
        from .robustness import evaluate

        return evaluate(self, signal, approx=approx, temperature=temperature, signals=signals, trace=True)

    # ----- printing -----------------------------------------------------------------------------
    def _fmt(self, min_prec: int) -> str:
        text = self._text()
        return f"({text})" if self._prec < min_prec else text

    def _text(self) -> str:
        raise NotImplementedError

    def __str__(self) -> str:
        return self._text()


def _as_formula(x) -> Formula:
    if isinstance(x, Formula):
        return x
    if isinstance(x, bool):
        return Const(x)
    raise TypeError(f"expected an STL formula, got {type(x).__name__}")


def resolve_channel(name: str, signals: Sequence[str]) -> str:
    """Maps ``name`` (``red`` or ``V_red``) to an entry of ``signals``.

    Raises:
        KeyError: with the list of known channels.
    """
    if name in signals:
        return name
    if name.startswith("V_") and name[2:] in signals:
        return name[2:]
    if f"V_{name}" in signals:
        return f"V_{name}"
    raise KeyError(f"unknown channel {name!r}; known channels: {', '.join(signals) or '(none)'}")


# ----- leaves -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Const(Formula):
    """``true`` (robustness +inf) or ``false`` (-inf)."""

    value: bool

    @property
    def horizon(self) -> int:
        return 0

    def _map_predicates(self, fn) -> Formula:
        return self

    def _text(self) -> str:
        return "true" if self.value else "false"



true = Const(True)
false = Const(False)


@dataclass(frozen=True)
class Predicate(Formula):
    """``channel op threshold``; rho = x - c for ``>``/``>=``, c - x for ``<``/``<=``."""

    channel: str
    op: CompareOp
    threshold: float
    signals: tuple[str, ...] | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.op not in (">", ">=", "<", "<="):
            raise ValueError(f"unknown comparison {self.op!r}; expected one of > >= < <=")
        thr = float(self.threshold)
        if not math.isfinite(thr):
            raise ValueError(f"predicate threshold must be finite, got {self.threshold!r}")
        object.__setattr__(self, "threshold", thr)
        if self.signals is not None:
            object.__setattr__(self, "signals", tuple(self.signals))
            if self.channel not in self.signals:
                raise KeyError(
                    f"unknown channel {self.channel!r}; known channels: {', '.join(self.signals)}"
                )

    @property
    def index(self) -> int | None:
        return None if self.signals is None else self.signals.index(self.channel)

    @property
    def greater(self) -> bool:
        return self.op in (">", ">=")

    @property
    def horizon(self) -> int:
        return 0

    def _map_predicates(self, fn) -> Formula:
        return fn(self)

    def _text(self) -> str:
        return f"{self.channel} {self.op} {self.threshold!r}"



class Signal:
    """A named channel for building predicates in code: ``Signal("red") > 0.9``."""

    def __init__(self, name: str):
        self.name = name

    def __gt__(self, c: float) -> Predicate:
        return Predicate(self.name, ">", c)

    def __ge__(self, c: float) -> Predicate:
        return Predicate(self.name, ">=", c)

    def __lt__(self, c: float) -> Predicate:
        return Predicate(self.name, "<", c)

    def __le__(self, c: float) -> Predicate:
        return Predicate(self.name, "<=", c)

    def __repr__(self) -> str:
        return f"Signal({self.name!r})"


# ----- boolean connectives ----------------------------------------------------------------------
@dataclass(frozen=True)
class Not(Formula):
    child: Formula
    _prec = _PREC_UNARY

    def children(self):
        return (self.child,)

    @property
    def horizon(self):
        return self.child.horizon

    def _map_predicates(self, fn):
        return Not(self.child._map_predicates(fn))

    def _text(self):
        return "!" + _unary_operand(self.child)



def _flatten(cls, items) -> tuple[Formula, ...]:
    out: list[Formula] = []
    for it in items:
        it = _as_formula(it)
        out.extend(it.args if isinstance(it, cls) else (it,))
    return tuple(out)


@dataclass(frozen=True)
class And(Formula):
    """n-ary conjunction (min). Nested conjunctions are flattened on construction."""

    args: tuple[Formula, ...]
    _prec = _PREC_AND

    def __post_init__(self):
        args = _flatten(And, self.args)
        if len(args) < 2:
            raise ValueError("And needs at least two operands")
        object.__setattr__(self, "args", args)

    def children(self):
        return self.args

    @property
    def horizon(self):
        return max(a.horizon for a in self.args)

    def _map_predicates(self, fn):
        return And(tuple(a._map_predicates(fn) for a in self.args))

    def _text(self):
        return " & ".join(a._fmt(_PREC_UNTIL) for a in self.args)



@dataclass(frozen=True)
class Or(Formula):
    """n-ary disjunction (max). Nested disjunctions are flattened on construction."""

    args: tuple[Formula, ...]
    _prec = _PREC_OR

    def __post_init__(self):
        args = _flatten(Or, self.args)
        if len(args) < 2:
            raise ValueError("Or needs at least two operands")
        object.__setattr__(self, "args", args)

    def children(self):
        return self.args

    @property
    def horizon(self):
        return max(a.horizon for a in self.args)

    def _map_predicates(self, fn):
        return Or(tuple(a._map_predicates(fn) for a in self.args))

    def _text(self):
        return " | ".join(a._fmt(_PREC_AND) for a in self.args)



@dataclass(frozen=True)
class Implies(Formula):
    """``lhs -> rhs`` = max(-rho(lhs), rho(rhs)); right-associative."""

    lhs: Formula
    rhs: Formula
    _prec = _PREC_IMPLIES

    def children(self):
        return (self.lhs, self.rhs)

    @property
    def horizon(self):
        return max(self.lhs.horizon, self.rhs.horizon)

    def _map_predicates(self, fn):
        return Implies(self.lhs._map_predicates(fn), self.rhs._map_predicates(fn))

    def _text(self):
        return f"{self.lhs._fmt(_PREC_OR)} -> {self.rhs._fmt(_PREC_IMPLIES)}"



# ----- temporal operators -----------------------------------------------------------------------
def _unary_operand(child: Formula) -> str:
    # Predicates under a unary operator print in parentheses for readability: F[0,2] (red > 0.9).
    if isinstance(child, Predicate):
        return f"({child})"
    return child._fmt(_PREC_UNARY)


def _interval_text(iv: Interval) -> str:
    return "" if (iv.lo == 0 and iv.hi is None) else str(iv)


def _add_horizon(a, b):
    return math.inf if (a is None or math.isinf(a) or math.isinf(b)) else a + b


@dataclass(frozen=True)
class _Windowed(Formula):
    """A unary temporal operator over the window [t+a, min(t+b, T-1)] (base of F and G)."""

    child: Formula
    interval: Interval = Interval()
    _prec = _PREC_UNARY
    _symbol = "?"

    def children(self):
        return (self.child,)

    @property
    def horizon(self):
        return _add_horizon(self.interval.hi, self.child.horizon)

    def _map_predicates(self, fn):
        return type(self)(self.child._map_predicates(fn), self.interval)

    def _text(self):
        return f"{self._symbol}{_interval_text(self.interval)} {_unary_operand(self.child)}"


@dataclass(frozen=True)
class Eventually(_Windowed):
    """``F[a,b] child``: max of the child over the window [t+a, min(t+b, T-1)] (-inf if empty)."""

    _symbol = "F"


@dataclass(frozen=True)
class Always(_Windowed):
    """``G[a,b] child``: min of the child over the window [t+a, min(t+b, T-1)] (+inf if empty)."""

    _symbol = "G"


@dataclass(frozen=True)
class Until(Formula):
    """Non-strict bounded until: max over t' in [t+a, min(t+b, T-1)] of
    min(rho(rhs, t'), min over t'' in [t, t'] of rho(lhs, t'')); right-associative."""

    lhs: Formula
    rhs: Formula
    interval: Interval = Interval()
    _prec = _PREC_UNTIL

    def children(self):
        return (self.lhs, self.rhs)

    @property
    def horizon(self):
        return _add_horizon(self.interval.hi, max(self.lhs.horizon, self.rhs.horizon))

    def _map_predicates(self, fn):
        return Until(self.lhs._map_predicates(fn), self.rhs._map_predicates(fn), self.interval)

    def _text(self):
        iv = _interval_text(self.interval)
        rhs = f"({self.rhs})" if isinstance(self.rhs, Predicate) else self.rhs._fmt(_PREC_UNTIL)
        return f"{_unary_operand(self.lhs)} U{iv} {rhs}"



# ----- builders ---------------------------------------------------------------------------------
class _TemporalBuilder:
    """``F(phi)``, ``F(phi, (a, b))`` or ``F[a, b](phi)``; likewise G and U (two operands)."""

    def __init__(self, name: str, make, arity: int, interval: Interval | None = None):
        self._name, self._make, self._arity, self._interval = name, make, arity, interval

    def __getitem__(self, bounds) -> "_TemporalBuilder":
        if not isinstance(bounds, tuple) or len(bounds) != 2:
            raise TypeError(f"use {self._name}[lo, hi](...)")
        return _TemporalBuilder(self._name, self._make, self._arity, Interval.make(bounds))

    def __call__(self, *args, interval=None):
        if len(args) == self._arity + 1 and interval is None:
            *args, interval = args
        if len(args) != self._arity:
            raise TypeError(f"{self._name} takes {self._arity} formula operand(s)")
        iv = Interval.make(interval) if interval is not None else (self._interval or Interval())
        return self._make(*[_as_formula(a) for a in args], iv)

    def __repr__(self) -> str:
        return f"{self._name}{self._interval or ''}"


F = _TemporalBuilder("F", lambda c, iv: Eventually(c, iv), 1)
G = _TemporalBuilder("G", lambda c, iv: Always(c, iv), 1)
U = _TemporalBuilder("U", lambda a, b, iv: Until(a, b, iv), 2)
