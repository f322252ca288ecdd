"""Co-safe LTL as a syntax tree of its own: nodes, simplifying constructors, a parser.

The fragment LTL2Action trains on: propositions (here the zone colours), ``!``, ``&``, ``|``,
``X`` (next), ``U`` (until), ``F`` (eventually), ``G`` (always), ``True`` and ``False``. Nodes are
frozen dataclasses, hashable and comparable, so formulas can key caches and tables.

Two ways to build a tree:

* the node classes (``And((a, b))``, ``Until(a, b)``) build exactly what they are given;
* the constructors (:func:`and_`, :func:`or_`, :func:`not_`, :func:`next_`, :func:`eventually`,
  :func:`always`, :func:`until`) simplify as they build (constants, double negation, flattening,
  duplicates, ``p & !p``, syntactic implication between operands, ``F F f``, ...). Every rule is an
  equivalence of LTL on infinite words (``tests/ltl/test_ltl.py`` checks each against the semantics on
  every small lasso word). :func:`simplify` rebuilds a tree with them; :func:`parse` uses them too.

Examples:
    >>> f = parse("!red U (black & (!white U yellow))")
    >>> str(f)
    '!red U (black & (!white U yellow))'
    >>> str(parse("F F red | False"))
    'F red'
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache

__all__ = [
    "FALSE",
    "LTL",
    "TRUE",
    "Always",
    "And",
    "Const",
    "Eventually",
    "LTLSyntaxError",
    "Next",
    "Not",
    "Or",
    "Prop",
    "Until",
    "always",
    "and_",
    "eventually",
    "implies",
    "next_",
    "not_",
    "or_",
    "parse",
    "propositions",
    "simplify",
    "size",
    "until",
]


class LTLSyntaxError(ValueError):
    """A formula string that does not parse (the message names the position)."""


@dataclass(frozen=True)
class LTL:
    """Base of the syntax tree nodes."""

    def children(self) -> tuple[LTL, ...]:
        return ()

    def __str__(self) -> str:
        return _show(self, 0)


@dataclass(frozen=True)
class Prop(LTL):
    """An atomic proposition (a zone colour)."""

    name: str


@dataclass(frozen=True)
class Const(LTL):
    """``True`` or ``False``."""

    value: bool


@dataclass(frozen=True)
class Not(LTL):
    arg: LTL

    def children(self):
        return (self.arg,)


@dataclass(frozen=True)
class And(LTL):
    """Conjunction of two or more operands (n-ary, commutative)."""

    args: tuple

    def children(self):
        return tuple(self.args)


@dataclass(frozen=True)
class Or(LTL):
    """Disjunction of two or more operands (n-ary, commutative)."""

    args: tuple

    def children(self):
        return tuple(self.args)


@dataclass(frozen=True)
class Next(LTL):
    arg: LTL

    def children(self):
        return (self.arg,)


@dataclass(frozen=True)
class Eventually(LTL):
    arg: LTL

    def children(self):
        return (self.arg,)


@dataclass(frozen=True)
class Always(LTL):
    arg: LTL

    def children(self):
        return (self.arg,)


@dataclass(frozen=True)
class Until(LTL):
    left: LTL
    right: LTL

    def children(self):
        return (self.left, self.right)


TRUE, FALSE = Const(True), Const(False)

# printing: binding strength (higher binds tighter)
_PREC = {Or: 1, And: 2, Until: 3, Not: 4, Next: 4, Eventually: 4, Always: 4, Prop: 5, Const: 5}
_UNARY = {Not: "!", Next: "X ", Eventually: "F ", Always: "G "}


def _show(f: LTL, outer: int) -> str:
    p = _PREC[type(f)]
    if isinstance(f, Prop):
        s = f.name
    elif isinstance(f, Const):
        s = "True" if f.value else "False"
    elif type(f) in _UNARY:
        s = _UNARY[type(f)] + _show(f.arg, p)
    elif isinstance(f, Until):  # right-associative
        s = f"{_show(f.left, p + 1)} U {_show(f.right, p)}"
    else:
        op = " & " if isinstance(f, And) else " | "
        s = op.join(_show(a, p + 2) for a in f.args)  # an until operand gets parentheses (readability)
    return f"({s})" if p < outer else s


def size(f: LTL) -> int:
    """Number of nodes of the tree."""
    return 1 + sum(size(c) for c in f.children())


def propositions(f: LTL) -> frozenset[str]:
    """The proposition names that occur in ``f``."""
    if isinstance(f, Prop):
        return frozenset((f.name,))
    out = frozenset()
    for c in f.children():
        out |= propositions(c)
    return out


# ----- simplifying constructors ------------------------------------------------------------------
def _key(f: LTL) -> tuple[int, str]:
    """Canonical operand order of ``&`` / ``|``: smaller trees first, then by text."""
    return size(f), str(f)


def not_(a: LTL) -> LTL:
    """``!a``: ``!True = False``, ``!False = True``, ``!!a = a``."""
    if isinstance(a, Const):
        return Const(not a.value)
    if isinstance(a, Not):
        return a.arg
    return Not(a)


@lru_cache(maxsize=100_000)
def implies(a: LTL, b: LTL) -> bool:
    """A sound, incomplete syntactic check that ``a`` implies ``b`` on every word.

    ``True`` means ``a -> b`` is valid; ``False`` means "not shown".
    """
    if a == b or b == TRUE or a == FALSE:
        return True
    if isinstance(a, And) and any(implies(c, b) for c in a.args):
        return True
    if isinstance(b, Or) and any(implies(a, d) for d in b.args):
        return True
    if isinstance(a, Or) and all(implies(c, b) for c in a.args):
        return True
    if isinstance(b, And) and all(implies(a, d) for d in b.args):
        return True
    if isinstance(a, Always) and implies(a.arg, b):  # G x -> x
        return True
    if isinstance(b, Eventually):
        if implies(a, b.arg):  # x -> F x
            return True
        if isinstance(a, Eventually) and implies(a.arg, b):  # x -> F y gives F x -> F y
            return True
    if isinstance(b, Until) and implies(a, b.right):  # y -> x U y
        return True
    if isinstance(a, Until) and isinstance(b, Eventually) and implies(a.right, b.arg):  # x U y -> F y
        return True
    if isinstance(a, Always) and isinstance(b, Always) and implies(a.arg, b.arg):
        return True
    return False


def _nary(cls, args: Iterable[LTL]) -> LTL:
    unit, zero = (TRUE, FALSE) if cls is And else (FALSE, TRUE)
    flat: list[LTL] = []
    for a in args:
        flat.extend(a.args if isinstance(a, cls) else (a,))
    seen: dict[LTL, None] = {}
    for a in flat:
        if a == zero:
            return zero
        if a != unit:
            seen.setdefault(a, None)
    items = list(seen)
    for a in items:  # p & !p = False, p | !p = True
        if isinstance(a, Not) and a.arg in seen:
            return zero
    # drop an operand that is implied by another (|) or implies another (&): it adds nothing
    kept: list[LTL] = []
    for i, a in enumerate(items):
        others = kept + items[i + 1 :]
        if cls is Or and any(implies(a, d) for d in others):
            continue
        if cls is And and any(implies(d, a) for d in others):
            continue
        kept.append(a)
    if not kept:
        return unit
    if len(kept) == 1:
        return kept[0]
    return cls(tuple(sorted(kept, key=_key)))


def and_(*args: LTL) -> LTL:
    """Conjunction, simplified (flattened, sorted, constants and duplicates removed)."""
    return _nary(And, args)


def or_(*args: LTL) -> LTL:
    """Disjunction, simplified (flattened, sorted, constants and duplicates removed)."""
    return _nary(Or, args)


def next_(a: LTL) -> LTL:
    """``X a``: ``X True = True``, ``X False = False``."""
    return a if isinstance(a, Const) else Next(a)


def eventually(a: LTL) -> LTL:
    """``F a``: constants pass through, ``F F a = F a``."""
    if isinstance(a, (Const, Eventually)):
        return a
    return Eventually(a)


def always(a: LTL) -> LTL:
    """``G a``: constants pass through, ``G G a = G a``."""
    if isinstance(a, (Const, Always)):
        return a
    return Always(a)


def until(a: LTL, b: LTL) -> LTL:
    """``a U b``: ``a U True = True``, ``a U False = False``, ``False U b = b``, ``True U b = F b``,
    and ``b`` itself when ``a`` implies ``b``."""
    if isinstance(b, Const) or a == FALSE or implies(a, b):
        return b
    if a == TRUE:
        return eventually(b)
    return Until(a, b)


@lru_cache(maxsize=100_000)
def simplify(f: LTL) -> LTL:
    """``f`` rebuilt bottom-up with the simplifying constructors (an equivalent formula)."""
    if isinstance(f, (Prop, Const)):
        return f
    if isinstance(f, Not):
        return not_(simplify(f.arg))
    if isinstance(f, And):
        return and_(*map(simplify, f.args))
    if isinstance(f, Or):
        return or_(*map(simplify, f.args))
    if isinstance(f, Next):
        return next_(simplify(f.arg))
    if isinstance(f, Eventually):
        return eventually(simplify(f.arg))
    if isinstance(f, Always):
        return always(simplify(f.arg))
    if isinstance(f, Until):
        return until(simplify(f.left), simplify(f.right))
    raise TypeError(f"not an LTL node: {f!r}")


# ----- parser ------------------------------------------------------------------------------------
_TOKEN = re.compile(r"\s*(?:(?P<op>[!&|()])|(?P<word>[A-Za-z_][A-Za-z0-9_]*))")
_KEYWORDS = {"X", "F", "G", "U", "True", "False", "true", "false"}


def parse(text: str, *, props: Iterable[str] | None = None) -> LTL:
    """Parses an LTL string into a simplified tree.

    Grammar (loosest first): ``|``, then ``&``, then ``U`` (right-associative), then the prefix
    operators ``!``, ``X``, ``F``, ``G``; parentheses group. Propositions are identifiers other
    than ``X F G U True False``.

    Args:
        text: e.g. ``"F (red & F white) & G !black"``.
        props: if given, the allowed proposition names.

    Returns:
        The formula (simplified, see :func:`simplify`).

    Raises:
        LTLSyntaxError: one line with the position of the problem, or the unknown proposition.

    Examples:
        >>> str(parse("F red & G !black", props=("black", "red")))
        'F red & G !black'
    """
    toks: list[tuple[str, int]] = []
    pos, text = 0, str(text)
    while pos < len(text):
        if text[pos:].strip() == "":
            break
        m = _TOKEN.match(text, pos)
        if not m:
            raise LTLSyntaxError(f"unexpected character {text[pos:].lstrip()[:1]!r} at position "
                                 f"{len(text) - len(text[pos:].lstrip())} in {text!r}")
        toks.append((m.group("op") or m.group("word"), m.start(m.lastindex)))
        pos = m.end()
    allowed = None if props is None else set(props)
    i = 0

    def peek():
        return toks[i][0] if i < len(toks) else None

    def fail(what):
        where = f"position {toks[i][1]}" if i < len(toks) else "the end"
        raise LTLSyntaxError(f"{what} at {where} in {text!r}")

    def take(tok=None):
        nonlocal i
        if i >= len(toks) or (tok is not None and toks[i][0] != tok):
            fail(f"expected {tok!r}" if tok else "expected a formula")
        i += 1
        return toks[i - 1][0]

    def disj():
        parts = [conj()]
        while peek() == "|":
            take()
            parts.append(conj())
        return or_(*parts) if len(parts) > 1 else parts[0]

    def conj():
        parts = [unt()]
        while peek() == "&":
            take()
            parts.append(unt())
        return and_(*parts) if len(parts) > 1 else parts[0]

    def unt():
        left = unary()
        if peek() == "U":
            take()
            return until(left, unt())
        return left

    def unary():
        tok = peek()
        if tok == "!":
            take()
            return not_(unary())
        if tok in ("X", "F", "G"):
            take()
            return {"X": next_, "F": eventually, "G": always}[tok](unary())
        if tok == "(":
            take()
            f = disj()
            take(")")
            return f
        if tok in ("True", "true"):
            take()
            return TRUE
        if tok in ("False", "false"):
            take()
            return FALSE
        if tok is None or tok in _KEYWORDS or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", tok):
            fail("expected a formula")
        if allowed is not None and tok not in allowed:
            fail(f"unknown proposition {tok!r} (known: {', '.join(sorted(allowed))})")
        take()
        return Prop(tok)

    if not toks:
        raise LTLSyntaxError(f"empty formula {text!r}")
    out = disj()
    if i < len(toks):
        fail(f"unexpected {toks[i][0]!r}")
    return out
