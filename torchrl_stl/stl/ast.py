"""Immutable STL formula trees.

Every node is a frozen dataclass: structural equality, hashable, printable back to text that
:func:`torchrl_stl.stl.parse` reads to an equal tree. The quantitative semantics live in
:mod:`torchrl_stl.stl.robustness`; this module only describes formulas.

Channel binding: a :class:`Predicate` names a channel (``"red"``); to evaluate it the formula must
know the channel order of the signal. :func:`~torchrl_stl.stl.parse` with ``signals=`` binds every
predicate; builder formulas are bound with :meth:`Formula.bind` (or ``signals=`` at evaluation).
Binding does not change equality: two formulas are equal when they read the same channel names.

Deep formulas: nothing here recurses in Python over the depth of a tree. Every node computes its
hash, :attr:`~Formula.horizon` and :attr:`~Formula.min_samples` from its children's when it is
built (children always exist first, so that is O(1) per node); equality, ``str``, ``repr``,
:meth:`~Formula.walk`, :meth:`~Formula.bind`, pickling and the evaluators of
:mod:`torchrl_stl.stl.robustness` walk the tree with explicit stacks. A formula 10,000 (or
100,000) levels deep, from :func:`~torchrl_stl.stl.parse` or built in Python, works like a small
one: there is no depth limit, only memory and time linear in the size of the tree. (Shared
sub-trees are visited once per occurrence, except by :meth:`~Formula.bind`.)
"""

from __future__ import annotations

import dataclasses
import math
import operator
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
    operators come from :data:`F`, :data:`G` and :data:`U`. Every operation on a tree (equality,
    hashing, printing, :meth:`walk`, :meth:`bind`, evaluation) is iterative, so trees of any depth
    work (see the module docstring).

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
    # Set once by _finish() when the node is built: structural hash, horizon, min_samples - 1.
    _hash: int
    _horizon: int | float
    _reach: int

    # ----- construction -------------------------------------------------------------------------
    def _finish(self) -> None:
        """Checks the children and caches the synthesised attributes: O(1) Python work per node,
        whatever its depth (the children are already built). And/Or do their own (``_NAry``)."""
        cs = self.children()
        for c in cs:
            if not isinstance(c, Formula):
                raise TypeError(f"{type(self).__name__} operands must be STL formulas, got {type(c).__name__}")
        object.__setattr__(self, "_hash", hash((type(self).__name__, self._key(), tuple(map(_HASH, cs)))))
        object.__setattr__(self, "_horizon", self._own_horizon(cs))
        object.__setattr__(self, "_reach", self._own_reach(cs))

    def _key(self) -> tuple:
        """The node's own fields (not its children) that take part in equality."""
        return ()

    def _own_horizon(self, cs: tuple["Formula", ...]) -> int | float:
        return max(map(_HORIZON, cs), default=0)

    def _own_reach(self, cs: tuple["Formula", ...]) -> int:
        return max(map(_REACH, cs), default=0)

    def _with_children(self, cs: tuple["Formula", ...]) -> "Formula":
        """The same node over new children."""
        return self

    # ----- structure ----------------------------------------------------------------------------
    def children(self) -> tuple["Formula", ...]:
        """Direct sub-formulas, in order (empty for leaves)."""
        return ()

    def walk(self) -> Iterator["Formula"]:
        """Yields every node, parents before children (depth-first, left to right)."""
        stack: list[Formula] = [self]
        while stack:
            node = stack.pop()
            yield node
            cs = node.children()
            if cs:
                stack.extend(reversed(cs))

    @property
    def horizon(self) -> int | float:
        """Largest time offset the formula reads at t = 0 (``math.inf`` if unbounded).

        A trace needs ``horizon + 1`` samples for no window to be clipped.
        """
        return self._horizon

    @property
    def min_samples(self) -> int:
        """Samples a trace needs so that no window at t = 0 is clipped by its end.

        ``horizon + 1`` for a bounded formula; an unbounded window ``[a, inf]`` counts as
        ``[a, a]`` (it reads to the end of any trace, but the trace must reach ``t + a``).
        """
        return self._reach + 1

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

    def _channel_orders(self) -> tuple[bool, tuple[tuple[str, ...], ...]]:
        """``(some predicate is unbound, the distinct channel orders bound)``; cached (the tree
        is immutable), so evaluating a formula again does not walk it."""
        cached = self.__dict__.get("_orders")
        if cached is None:
            preds = [n for n in self.walk() if isinstance(n, Predicate)]
            orders = tuple({p.signals: None for p in preds if p.signals is not None})
            cached = (any(p.signals is None for p in preds), orders)
            object.__setattr__(self, "_orders", cached)
        return cached

    def bind(self, signals: Sequence[str]) -> "Formula":
        """Returns the same formula with every predicate bound to the channel order ``signals``.

        Args:
            signals: channel names in signal order (dim -1 of the traces).

        Returns:
            The bound formula (equal to this one).

        Raises:
            KeyError: a channel is not among ``signals`` (the message lists the known ones).
        """
        signals = tuple(signals)
        return self.map_tree(
            predicate=lambda p: replace(p, channel=resolve_channel(p.channel, signals), signals=signals)
        )

    def map_tree(self, *, predicate=None, interval=None) -> "Formula":
        """The tree with every predicate ``p`` replaced by ``predicate(p)`` and every temporal
        operator's interval ``iv`` by ``interval(iv)`` (either may be ``None``: unchanged).
        Post-order over an explicit stack (formulas of any depth), each shared sub-tree mapped once.

        Examples:
            >>> from torchrl_stl.stl import parse
            >>> str(parse("F[0,2] (a > 0.9)").map_tree(interval=lambda iv: Interval(iv.lo, iv.hi * 10)))
            'F[0,20] (a > 0.9)'
        """
        done: dict[int, Formula] = {}
        stack: list[tuple[Formula, bool]] = [(self, False)]
        while stack:
            node, expanded = stack.pop()
            key = id(node)
            if key in done:
                continue
            cs = node.children()
            if not cs:
                done[key] = predicate(node) if predicate is not None and isinstance(node, Predicate) else node
            elif expanded:
                new = node._with_children(tuple(done[id(c)] for c in cs))
                if interval is not None and isinstance(new, (_Windowed, Until)):
                    new = replace(new, interval=interval(new.interval))
                done[key] = new
            else:
                stack.append((node, True))
                stack.extend((c, False) for c in cs if id(c) not in done)
        return done[id(self)]

    def nnf(self) -> "Formula":
        """The negation normal form: negations pushed down to the predicates (``!(x > c)`` is
        ``x <= c``, ``!F`` is ``G !``, ``!(a & b)`` is ``!a | !b``, ``a -> b`` is ``!a | b``), with the
        same robustness on every signal. What the receding-horizon reading (``pending=True`` of
        :meth:`robustness`) evaluates, where a not-yet-due eventuality must stay optimistic.

        Raises:
            ValueError: a negated until (the grammar has no release operator to push it through).

        Examples:
            >>> from torchrl_stl.stl import parse
            >>> str(parse("!(F[0,2] (a > 0.9) & (b < 0.2 -> G (a > 0.5)))").nnf())
            'G[0,2] (a <= 0.9) | b < 0.2 & F (a <= 0.5)'
        """
        cached = self.__dict__.get("_nnf")
        if cached is None:  # built once per formula: the pending reading asks at every evaluation
            cached = _rebuild(self, _nnf_parts, _nnf_leaf, _nnf_build)
            object.__setattr__(self, "_nnf", cached)
            object.__setattr__(cached, "_nnf", cached)  # a negation normal form is its own
        return cached

    def tighten_for_sampling(self) -> "Formula":
        """The formula over the high-level samples whose satisfaction implies the formula's between
        them, where every interval counts high-level steps and the signal between two samples lies
        between their values (each predicate's robustness at least the smaller of the two): what a
        skill guarantees by holding at its goal and by keeping out of its avoid set.

        Built in negation normal form (:meth:`nnf`) by two readings of every sub-formula: *at* a
        sample (``S``) and *at every instant* from a sample to the next (``D``):

        - ``G[a,b] x`` at a sample: ``G[a,b-1] D(x)`` (``G[a,b] x`` itself for a conjunction of
          predicates ``x``); ``F[a,b] x``: ``F[a,b] S(x)``; ``x U[a,b] y``: ``D(x) U[a,b] S(y)``.
        - ``D(p) = G[0,1] p`` for a conjunction of predicates ``p``; ``D(F[a,b] x) = F[a+1,b] S(x)``
          (the samples in every instant's window: one step of the deadline is lost);
          ``D(G[a,b] x) = G[a,b] D(x)``; ``D(x U[a,b] y) = D(x) U[a+1,b] S(y)``; ``&`` and ``|``
          apply ``D`` to each operand (so ``G (p -> F q)`` asks, per step, for ``!p`` at both its
          samples or for ``q`` within the deadline of the step's every instant).

        ``G G`` and ``F F`` windows are merged. A formula with nothing to tighten (the paper's
        tasks: reach, avoid, stay, until over conjunctions of predicates) is returned itself.

        Raises:
            ValueError: a negated until (no negation normal form).

        Examples:
            >>> from torchrl_stl.stl import parse
            >>> str(parse("G[0,6] (F[0,3] (b > 0.9))").tighten_for_sampling())
            'G[0,5] F[1,3] (b > 0.9)'
            >>> str(parse("F[0,4] (a > 0.9) & G[0,6] (a > 0.9 -> F[0,3] (b > 0.9))").tighten_for_sampling())
            'F[0,4] (a > 0.9) & G[0,5] (G[0,1] (a <= 0.9) | F[1,3] (b > 0.9))'
        """
        root = self.nnf()
        out = _rebuild(root, _sampling_parts, _sampling_leaf, _sampling_build)
        return self if out == root else out

    # ----- equality, hashing, copying -----------------------------------------------------------
    def __eq__(self, other) -> bool:
        if self is other:
            return True
        if not isinstance(other, Formula):
            return NotImplemented
        stack = [(self, other)]
        while stack:
            x, y = stack.pop()
            if x is y:
                continue
            if type(x) is not type(y) or x._hash != y._hash or x._key() != y._key():
                return False
            cx, cy = x.children(), y.children()
            if len(cx) != len(cy):
                return False
            stack.extend(zip(cx, cy))
        return True

    def __hash__(self) -> int:
        return self._hash

    def __copy__(self) -> "Formula":
        return self  # immutable

    def __deepcopy__(self, memo) -> "Formula":
        return self  # immutable

    def __reduce__(self):
        # Pickle a flat post-order list, not nested objects (pickle itself recurses).
        ops = []
        stack: list[tuple[Formula, bool]] = [(self, False)]
        while stack:
            node, expanded = stack.pop()
            cs = node.children()
            if expanded or not cs:
                ops.append((type(node), len(cs), node._fields()))
            else:
                stack.append((node, True))
                stack.extend((c, False) for c in reversed(cs))
        return (_unflatten, (ops,))

    def _fields(self) -> dict:
        """Constructor keyword arguments other than the children."""
        return {}

    @classmethod
    def _build(cls, cs: list["Formula"], fields: dict) -> "Formula":
        return cls(*cs, **fields)

    # ----- composition --------------------------------------------------------------------------
    def __and__(self, other: "Formula") -> "Formula":
        return And((self, _as_formula(other)))

    def __or__(self, other: "Formula") -> "Formula":
        return Or((self, _as_formula(other)))

    def __invert__(self) -> "Formula":
        return Not(self)

    def implies(self, other: "Formula") -> "Formula":
        """``self -> other``."""
        return Implies(self, _as_formula(other))

    def until(self, other: "Formula", interval=None) -> "Formula":
        """``self U[interval] other`` (``interval``: ``None`` for ``[0, inf]``, or ``(lo, hi)``)."""
        return Until(self, _as_formula(other), Interval.make(interval))

    # ----- evaluation ---------------------------------------------------------------------------
    def robustness(
        self,
        signal: "torch.Tensor",
        *,
        approx: Approx = "hard",
        temperature: float = 10.0,
        signals: Sequence[str] | None = None,
        pending: bool = False,
    ) -> "torch.Tensor":
        """Robustness at t = 0.

        The signal is not checked for NaN, infinities or a length below :attr:`min_samples`
        (windows are clipped to the trace); :func:`torchrl_stl.stl.check_signal` does that.

        Args:
            signal: ``[*B, T, k]`` trace (time on dim -2, channels on dim -1). Floating dtype and
                device are kept; integer input is cast to the default float dtype.
            approx: ``"hard"`` (exact min/max), ``"logsumexp"`` or ``"softmax"`` (smooth, for
                gradients; converge to hard as ``temperature`` grows).
            temperature: inverse temperature of the smooth approximations.
            signals: channel order, needed only if the formula was not bound when built.
            pending: the receding-horizon reading of a trace that may be shorter than the formula
                (the realised prefix and a planned suffix): evaluated in negation normal form
                (:meth:`nnf`), an eventuality (``F``, ``U``) whose window starts after the last sample
                is not yet due (+inf: it constrains nothing now) instead of violated; one whose
                window has started must be met within the trace; an invariant (``G``) is checked on
                the samples there are. On a trace that covers the formula (``T > horizon``) it
                equals the standard robustness.

        Returns:
            ``[*B]`` robustness values.
        """
        from .robustness import evaluate

        return evaluate(self, signal, approx=approx, temperature=temperature, signals=signals, trace=False,
                        pending=pending)

    def robustness_trace(
        self,
        signal: "torch.Tensor",
        *,
        approx: Approx = "hard",
        temperature: float = 10.0,
        signals: Sequence[str] | None = None,
        pending: bool = False,
    ) -> "torch.Tensor":
        """Robustness at every t: ``[*B, T]`` for a ``[*B, T, k]`` signal (see :meth:`robustness`)."""
        from .robustness import evaluate

        return evaluate(self, signal, approx=approx, temperature=temperature, signals=signals, trace=True,
                        pending=pending)

    # ----- printing -----------------------------------------------------------------------------
    def _pieces(self) -> list:
        """This node's text as strings and ``(child, min_prec)`` pairs (a child whose precedence
        is below ``min_prec`` prints in parentheses)."""
        raise NotImplementedError

    def __str__(self) -> str:
        out: list[str] = []
        stack: list = [(self, 0)]
        while stack:
            item = stack.pop()
            if isinstance(item, str):
                out.append(item)
                continue
            node, min_prec = item
            parts = node._pieces()
            if node._prec < min_prec:
                parts = ["(", *parts, ")"]
            stack.extend(reversed(parts))
        return "".join(out)

    def __repr__(self) -> str:
        out: list[str] = []
        stack: list = [self]
        while stack:
            item = stack.pop()
            if isinstance(item, str):
                out.append(item)
                continue
            parts: list = [f"{type(item).__name__}("]
            for i, f in enumerate(x for x in dataclasses.fields(item) if x.repr):
                parts.append(f"{', ' if i else ''}{f.name}=")
                v = getattr(item, f.name)
                if isinstance(v, Formula):
                    parts.append(v)
                elif isinstance(v, tuple) and v and all(isinstance(a, Formula) for a in v):
                    parts.append("(")
                    for j, a in enumerate(v):
                        parts.extend((", ", a) if j else (a,))
                    parts.append(")")
                else:
                    parts.append(repr(v))
            parts.append(")")
            stack.extend(reversed(parts))
        return "".join(out)


_HASH = operator.attrgetter("_hash")
_HORIZON = operator.attrgetter("_horizon")
_REACH = operator.attrgetter("_reach")


def _unflatten(ops) -> Formula:
    """Rebuilds a tree from :meth:`Formula.__reduce__`'s post-order list."""
    vals: list[Formula] = []
    for cls, n, fields in ops:
        cs = vals[len(vals) - n:] if n else []
        if n:
            del vals[len(vals) - n:]
        vals.append(cls._build(cs, fields))
    (root,) = vals
    return root


def _as_formula(x) -> Formula:
    if isinstance(x, Formula):
        return x
    if isinstance(x, bool):
        return Const(x)
    raise TypeError(f"expected an STL formula, got {type(x).__name__}")


def resolve_channel(name: str, signals: Sequence[str]) -> str:
    """Maps ``name`` (``red`` or ``V_red``) to an entry of ``signals``.

    Args:
        name: channel name as written in a formula.
        signals: known channel names.

    Returns:
        The matching entry of ``signals``.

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


def _operand(child: Formula, prec: int):
    # Predicates under a unary operator (or right of U) print in parentheses: F[0,2] (red > 0.9).
    return (child, _PREC_ATOM + 1) if isinstance(child, Predicate) else (child, prec)


def _interval_text(iv: Interval) -> str:
    return "" if (iv.lo == 0 and iv.hi is None) else str(iv)


def _reach_of(iv: Interval) -> int:
    # the last offset a window at t = 0 must reach: hi, or lo for an unbounded window
    return iv.lo if iv.hi is None else iv.hi


def _add_horizon(a, b):
    return math.inf if (a is None or math.isinf(a) or math.isinf(b)) else a + b


# ----- leaves -----------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False, repr=False)
class Const(Formula):
    """``true`` (robustness +inf) or ``false`` (-inf)."""

    value: bool

    def __post_init__(self) -> None:
        self._finish()

    def _key(self):
        return (self.value,)

    def _fields(self):
        return {"value": self.value}

    def _pieces(self):
        return ["true" if self.value else "false"]


true = Const(True)
"""The formula that always holds (robustness +inf)."""
false = Const(False)
"""The formula that never holds (robustness -inf)."""


@dataclass(frozen=True, eq=False, repr=False)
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
        self._finish()

    @property
    def index(self) -> int | None:
        """Position of the channel in the bound order, ``None`` if unbound."""
        return None if self.signals is None else self.signals.index(self.channel)

    @property
    def greater(self) -> bool:
        """``True`` for ``>``/``>=``."""
        return self.op in (">", ">=")

    def _key(self):
        return (self.channel, self.op, self.threshold)

    def _fields(self):
        return {"channel": self.channel, "op": self.op, "threshold": self.threshold, "signals": self.signals}

    def _pieces(self):
        return [f"{self.channel} {self.op} {self.threshold!r}"]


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
@dataclass(frozen=True, eq=False, repr=False)
class Not(Formula):
    """``!child``: rho = -rho(child)."""

    child: Formula
    _prec = _PREC_UNARY

    def __post_init__(self) -> None:
        self._finish()

    def children(self):
        return (self.child,)

    def _with_children(self, cs):
        return Not(cs[0])

    def _pieces(self):
        return ["!", _operand(self.child, _PREC_UNARY)]


class _NAry(Formula):
    """Shared code of And and Or: ``args`` flattened on construction.

    Flattening ``a & (b & (c & ...))`` copies the inner argument tuples, so the per-node work
    avoids Python loops over them: horizon and reach come from the operands as given (an inner
    conjunction has cached its own), and the node's hash is computed on first use, once (each
    operand's hash is computed when the node is built, so that never recurses).
    """

    args: tuple[Formula, ...]
    _joiner = "?"
    _operand_prec = _PREC_ATOM

    def __post_init__(self):
        if not isinstance(self.args, (tuple, list)):
            raise TypeError(f"{type(self).__name__} takes a tuple of formulas, got {type(self.args).__name__}")
        cls = type(self)
        out: list[Formula] = []
        horizon, reach = 0, 0
        for it in self.args:
            it = _as_formula(it)
            if type(it) is cls:
                out.extend(it.args)
            else:
                it._hash  # noqa: B018 - computed now, so that computing ours never recurses
                out.append(it)
            horizon = max(horizon, it._horizon)
            reach = max(reach, it._reach)
        if len(out) < 2:
            raise ValueError(f"{cls.__name__} needs at least two operands")
        object.__setattr__(self, "args", tuple(out))
        object.__setattr__(self, "_horizon", horizon)
        object.__setattr__(self, "_reach", reach)

    @property
    def _hash(self) -> int:  # type: ignore[override]
        h = self.__dict__.get("_lazy_hash")
        if h is None:
            h = hash((type(self).__name__, (), tuple(map(_HASH, self.args))))
            object.__setattr__(self, "_lazy_hash", h)
        return h

    def children(self):
        return self.args

    def _with_children(self, cs):
        return type(self)(tuple(cs))

    @classmethod
    def _build(cls, cs, fields):
        return cls(tuple(cs))

    def _pieces(self):
        parts: list = []
        for i, a in enumerate(self.args):
            if i:
                parts.append(self._joiner)
            parts.append((a, self._operand_prec))
        return parts


@dataclass(frozen=True, eq=False, repr=False)
class And(_NAry):
    """n-ary conjunction (min). Nested conjunctions are flattened on construction."""

    args: tuple[Formula, ...]
    _prec = _PREC_AND
    _joiner = " & "
    _operand_prec = _PREC_UNTIL


@dataclass(frozen=True, eq=False, repr=False)
class Or(_NAry):
    """n-ary disjunction (max). Nested disjunctions are flattened on construction."""

    args: tuple[Formula, ...]
    _prec = _PREC_OR
    _joiner = " | "
    _operand_prec = _PREC_AND


@dataclass(frozen=True, eq=False, repr=False)
class Implies(Formula):
    """``lhs -> rhs`` = max(-rho(lhs), rho(rhs)); right-associative."""

    lhs: Formula
    rhs: Formula
    _prec = _PREC_IMPLIES

    def __post_init__(self) -> None:
        self._finish()

    def children(self):
        return (self.lhs, self.rhs)

    def _with_children(self, cs):
        return Implies(cs[0], cs[1])

    def _pieces(self):
        return [(self.lhs, _PREC_OR), " -> ", (self.rhs, _PREC_IMPLIES)]


# ----- temporal operators -----------------------------------------------------------------------
@dataclass(frozen=True, eq=False, repr=False)
class _Windowed(Formula):
    """A unary temporal operator over the window [t+a, min(t+b, T-1)] (base of F and G)."""

    child: Formula
    interval: Interval = Interval()
    _prec = _PREC_UNARY
    _symbol = "?"

    def __post_init__(self) -> None:
        if not isinstance(self.interval, Interval):
            object.__setattr__(self, "interval", Interval.make(self.interval))
        self._finish()

    def children(self):
        return (self.child,)

    def _key(self):
        return (self.interval,)

    def _fields(self):
        return {"interval": self.interval}

    def _own_horizon(self, cs):
        return _add_horizon(self.interval.hi, cs[0]._horizon)

    def _own_reach(self, cs):
        return _reach_of(self.interval) + cs[0]._reach

    def _with_children(self, cs):
        return type(self)(cs[0], self.interval)

    def _pieces(self):
        return [f"{self._symbol}{_interval_text(self.interval)} ", _operand(self.child, _PREC_UNARY)]


@dataclass(frozen=True, eq=False, repr=False)
class Eventually(_Windowed):
    """``F[a,b] child``: max of the child over the window [t+a, min(t+b, T-1)] (-inf if empty)."""

    _symbol = "F"


@dataclass(frozen=True, eq=False, repr=False)
class Always(_Windowed):
    """``G[a,b] child``: min of the child over the window [t+a, min(t+b, T-1)] (+inf if empty)."""

    _symbol = "G"


@dataclass(frozen=True, eq=False, repr=False)
class Until(Formula):
    """Non-strict bounded until: max over t' in [t+a, min(t+b, T-1)] of
    min(rho(rhs, t'), min over t'' in [t, t'] of rho(lhs, t'')); right-associative."""

    lhs: Formula
    rhs: Formula
    interval: Interval = Interval()
    _prec = _PREC_UNTIL

    def __post_init__(self) -> None:
        if not isinstance(self.interval, Interval):
            object.__setattr__(self, "interval", Interval.make(self.interval))
        self._finish()

    def children(self):
        return (self.lhs, self.rhs)

    def _key(self):
        return (self.interval,)

    def _fields(self):
        return {"interval": self.interval}

    def _own_horizon(self, cs):
        return _add_horizon(self.interval.hi, max(cs[0]._horizon, cs[1]._horizon))

    def _own_reach(self, cs):
        return _reach_of(self.interval) + max(cs[0]._reach, cs[1]._reach)

    def _with_children(self, cs):
        return Until(cs[0], cs[1], self.interval)

    def _pieces(self):
        return [_operand(self.lhs, _PREC_UNARY), f" U{_interval_text(self.interval)} ",
                _operand(self.rhs, _PREC_UNTIL)]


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
"""Builds :class:`Eventually`: ``F(phi)``, ``F(phi, (a, b))`` or ``F[a, b](phi)``."""
G = _TemporalBuilder("G", lambda c, iv: Always(c, iv), 1)
"""Builds :class:`Always`: ``G(phi)``, ``G(phi, (a, b))`` or ``G[a, b](phi)``."""
U = _TemporalBuilder("U", lambda a, b, iv: Until(a, b, iv), 2)
"""Builds :class:`Until`: ``U(phi, psi)``, ``U(phi, psi, (a, b))`` or ``U[a, b](phi, psi)``."""


# ----- negation normal form (Formula.nnf) --------------------------------------------------------
_NEGATED_OP = {">": "<=", ">=": "<", "<": ">=", "<=": ">"}
# "the next sample exists": +inf before the last sample, -inf at it (tighten_for_sampling)
_NEXT_SAMPLE = Eventually(Const(True), Interval(1, 1))


def _nnf_parts(node: Formula, neg: bool) -> list[tuple[Formula, bool]]:
    """The ``(child, negated)`` frames the NNF of ``node`` (negated if ``neg``) is built from."""
    if isinstance(node, Not):
        return [(node.child, not neg)]
    if isinstance(node, Implies):
        return [(node.lhs, not neg), (node.rhs, neg)]
    if isinstance(node, Until):
        if neg:
            raise ValueError(f"no negation normal form for the negated until !({node}): the grammar has no release "
                             f"operator; state what must hold instead")
        return [(node.lhs, False), (node.rhs, False)]
    return [(c, neg) for c in node.children()]


def _nnf_leaf(node: Formula, neg: bool) -> Formula:
    if not neg:
        return node
    if isinstance(node, Const):
        return Const(not node.value)
    return replace(node, op=_NEGATED_OP[node.op])


def _nnf_build(node: Formula, neg: bool, cs: list[Formula]) -> Formula:
    if isinstance(node, Not):
        return cs[0]
    if isinstance(node, Implies):  # a -> b = !a | b; !(a -> b) = a & !b
        return And(tuple(cs)) if neg else Or(tuple(cs))
    if isinstance(node, (And, Or)):
        flip = {And: Or, Or: And}[type(node)] if neg else type(node)
        return flip(tuple(cs))
    if isinstance(node, (Eventually, Always)):
        flip = {Eventually: Always, Always: Eventually}[type(node)] if neg else type(node)
        return flip(cs[0], node.interval)
    return node._with_children(tuple(cs))  # Until (not negated)


def _rebuild(root: Formula, parts, leaf, build) -> Formula:
    """``root`` rebuilt bottom-up over an explicit stack (formulas of any depth), every node read
    under a flag (``nnf``: negated; ``tighten_for_sampling``: at every instant), the root under
    ``False``. ``parts(node, flag)`` gives the ``(child, flag)`` frames the node is built from (empty
    or ``None``: a leaf, ``leaf(node, flag)``), ``build(node, flag, children)`` the node; each
    ``(sub-tree, flag)`` is built once."""
    done: dict[tuple[int, bool], Formula] = {}
    stack: list[tuple[Formula, bool, bool]] = [(root, False, False)]  # (node, flag, expanded)
    while stack:
        node, flag, expanded = stack.pop()
        key = (id(node), flag)
        if key in done:
            continue
        frames = parts(node, flag)
        if not frames:
            done[key] = leaf(node, flag)
        elif expanded:
            done[key] = build(node, flag, [done[(id(c), f)] for c, f in frames])
        else:
            stack.append((node, flag, True))
            stack.extend((c, f, False) for c, f in frames if (id(c), f) not in done)
    return done[(id(root), False)]


def _sampling_leaf(node: Formula, every: bool) -> Formula:
    """A conjunction of predicates: at every instant of a step, at both its samples (the samples'
    values bound the instants')."""
    return _windowed(Always, node, 0, 1) if every and not isinstance(node, Const) else node


def _pointwise(node: Formula) -> bool:
    """A conjunction of predicates (negation normal form): holding at two consecutive samples, it
    holds at every instant between them when each predicate's value lies between the samples'. Not
    a disjunction: ``a | b`` can hold at both samples (``a`` at one, ``b`` at the other) and at no
    instant in between."""
    return not any(isinstance(n, (_Windowed, Until, Or)) for n in node.walk())


def _sampling_parts(node: Formula, every: bool) -> list[tuple[Formula, bool]] | None:
    """The ``(child, read at every instant)`` frames :meth:`Formula.tighten_for_sampling` builds
    ``node`` (negation normal form; ``every``: the ``D`` reading) from; ``None`` for a pointwise node."""
    if _pointwise(node):
        return None
    if isinstance(node, Always):
        iv = node.interval
        return [(node.child, every or iv.hi is None or iv.hi > iv.lo)]
    if isinstance(node, Eventually):
        iv = node.interval
        return [(node.child, every and iv.hi is not None and iv.hi == iv.lo)]
    if isinstance(node, Until):
        iv = node.interval
        at_instant = every and iv.hi is not None and iv.hi == iv.lo  # the witness is an instant, not a sample
        lhs = node.lhs if _pointwise(node.lhs) and not at_instant else None
        return [(node.lhs, lhs is None), (node.rhs, at_instant)]
    return [(c, every) for c in node.children()]  # And, Or


def _sampling_build(node: Formula, every: bool, cs: list[Formula]) -> Formula:
    """``node`` read at a sample (``S``) or at every instant to the next sample (``every``: ``D``) from
    its children's readings ``cs`` (:meth:`Formula.tighten_for_sampling`)."""
    iv = getattr(node, "interval", None)
    lo, hi = (iv.lo, iv.hi) if iv is not None else (0, 0)
    if isinstance(node, Always):
        if every:  # every instant from s to s + 1: the windows of s and s + 1 joined
            return _windowed(Always, cs[0], lo, hi)
        if hi is None or hi > lo:  # the steps s + a .. s + b - 1, each to its next sample
            return _windowed(Always, cs[0], lo, None if hi is None else hi - 1)
        return _windowed(Always, cs[0], lo, hi)
    if isinstance(node, Eventually):
        if every and (hi is None or hi > lo):  # a sample in every instant's window
            return _windowed(Eventually, cs[0], lo + 1, hi)
        if every:  # F[a,a] at every instant of a step: the child over step s + a, which must end in the trace
            return _windowed(Eventually, And((cs[0], _NEXT_SAMPLE)), lo, lo)
        return _windowed(Eventually, cs[0], lo, hi)
    if isinstance(node, Until):
        lhs, rhs = cs
        if not every:
            return Until(lhs, rhs, Interval(lo, hi))
        if hi is None or hi > lo:
            return Until(lhs, rhs, Interval(lo + 1, hi))
        # U[a,a] at every instant: the lhs over [s, s + a + 1], the rhs at every instant of step s + a
        return And((_windowed(Always, lhs, 0, lo), _windowed(Eventually, And((rhs, _NEXT_SAMPLE)), lo, lo)))
    return node._with_children(tuple(cs))


def _windowed(kind, child: Formula, lo: int, hi: int | None) -> Formula:
    """``kind[lo,hi] child`` with ``[0,0]`` dropped and a same-kind child's window merged (exact:
    the union of the child's windows over the outer one is one window)."""
    if isinstance(child, kind):
        c = child.interval
        lo, hi, child = lo + c.lo, None if hi is None or c.hi is None else hi + c.hi, child.child
    if lo == 0 and hi == 0:
        return child
    return kind(child, Interval(lo, hi))
