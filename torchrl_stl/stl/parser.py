"""Parser for the STL syntax of ``docs/stl-semantics.md``.

Grammar (precedence, tightest first: unary ``! F G``, ``U``, ``&``, ``|``, ``->``)::

    implies := or ( ('->' | '=>' | 'implies') implies )?          right-associative
    or      := and ( ('|' | '||' | 'or') and )*                     n-ary
    and     := until ( ('&' | '&&' | 'and') until )*                n-ary
    until   := unary ( ('U' | 'until') interval? until )?           right-associative
    unary   := ('!' | '~' | 'not') unary
             | ('F' | 'eventually' | 'G' | 'always') interval? unary
             | primary
    primary := 'true' | 'false' | '(' implies ')' | NAME op NUMBER | NUMBER op NAME
    interval:= '[' INT ',' (INT | 'inf') ']'                        omitted: [0, inf]

The parser is an operator-precedence (shunting-yard) loop over explicit operator and operand
stacks, not recursive descent: nesting depth (``!!!...``, ``((((...``, ``F F F ...``, long
``U``/``->`` chains) costs memory, never Python recursion, so there is no depth limit. The trees
it builds are likewise handled without recursion (:mod:`torchrl_stl.stl.ast`). Thresholds must be
finite and interval bounds at most 18 digits; both are syntax errors otherwise.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Sequence

from .ast import (
    Always,
    And,
    Const,
    Eventually,
    Formula,
    Implies,
    Interval,
    Not,
    Or,
    Predicate,
    Until,
    resolve_channel,
)

__all__ = ["parse", "STLSyntaxError", "check_channel_names"]


class STLSyntaxError(ValueError):
    """A formula string that does not parse.

    Attributes:
        line, col: 1-based position of the offending token.
        expected: what the parser expected there.
        text: the whole input.
    """

    def __init__(self, message: str, *, line: int, col: int, text: str, expected: str | None = None):
        self.line, self.col, self.text, self.expected, self.reason = line, col, text, expected, message
        super().__init__(f"line {line}, col {col}: {message}")

    def pointer(self) -> str:
        """The offending line with a caret under the position."""
        src = self.text.splitlines()[self.line - 1] if self.text.splitlines() else ""
        return f"{src}\n{' ' * (self.col - 1)}^"


_KEYWORDS = {
    "true": "TRUE",
    "false": "FALSE",
    "not": "NOT",
    "F": "F",
    "eventually": "F",
    "G": "G",
    "always": "G",
    "U": "U",
    "until": "U",
    "and": "AND",
    "or": "OR",
    "implies": "IMPLIES",
    "inf": "INF",
}
_SYMBOLS = [
    ("->", "IMPLIES"),
    ("=>", "IMPLIES"),
    ("&&", "AND"),
    ("||", "OR"),
    (">=", "CMP"),
    ("<=", "CMP"),
    (">", "CMP"),
    ("<", "CMP"),
    ("&", "AND"),
    ("|", "OR"),
    ("!", "NOT"),
    ("~", "NOT"),
    ("(", "LPAREN"),
    (")", "RPAREN"),
    ("[", "LBRACK"),
    ("]", "RBRACK"),
    (",", "COMMA"),
]
_NUMBER = re.compile(r"[+-]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?")
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_DESCR = {
    "LPAREN": "'('",
    "RPAREN": "')'",
    "LBRACK": "'['",
    "RBRACK": "']'",
    "COMMA": "','",
    "CMP": "a comparison (>, >=, <, <=)",
    "NUMBER": "a number",
    "NAME": "a channel name",
    "EOF": "end of input",
}


@dataclass(frozen=True)
class _Tok:
    kind: str
    text: str
    pos: int


def _tokenize(text: str, err) -> list[_Tok]:
    toks: list[_Tok] = []
    i, n = 0, len(text)
    while i < n:
        ch = text[i]
        if ch.isspace():
            i += 1
            continue
        for sym, kind in _SYMBOLS:
            if text.startswith(sym, i):
                toks.append(_Tok(kind, sym, i))
                i += len(sym)
                break
        else:
            m = _NUMBER.match(text, i)
            if m and not (ch in "+-" and toks and toks[-1].kind in ("NUMBER", "NAME", "RPAREN")):
                toks.append(_Tok("NUMBER", m.group(), i))
                i = m.end()
                continue
            m = _NAME.match(text, i)
            if m:
                word = m.group()
                toks.append(_Tok(_KEYWORDS.get(word, "NAME"), word, i))
                i = m.end()
                continue
            raise err(i, f"unexpected character {ch!r}")
    toks.append(_Tok("EOF", "", n))
    return toks


class _Parser:
    def __init__(self, text: str, signals: tuple[str, ...] | None):
        self.text, self.signals = text, signals
        self.toks = _tokenize(text, self._error)
        self.i = 0

    # -- helpers ---------------------------------------------------------------------------------
    def _error(self, pos: int, message: str, expected: str | None = None) -> STLSyntaxError:
        line = self.text.count("\n", 0, pos) + 1
        col = pos - (self.text.rfind("\n", 0, pos) + 1) + 1
        return STLSyntaxError(message, line=line, col=col, text=self.text, expected=expected)

    @property
    def tok(self) -> _Tok:
        return self.toks[self.i]

    def _found(self) -> str:
        return "end of input" if self.tok.kind == "EOF" else repr(self.tok.text)

    def _expect(self, kind: str, what: str | None = None) -> _Tok:
        if self.tok.kind != kind:
            what = what or _DESCR.get(kind, kind)
            raise self._error(self.tok.pos, f"expected {what}, found {self._found()}", expected=what)
        t = self.tok
        self.i += 1
        return t

    def _accept(self, kind: str) -> _Tok | None:
        if self.tok.kind == kind:
            t = self.tok
            self.i += 1
            return t
        return None

    # -- grammar ---------------------------------------------------------------------------------
    def parse(self) -> Formula:
        """Operator-precedence (shunting-yard) parse of the grammar above with explicit stacks.

        ``ops`` holds pending operators ``[kind, payload, n]`` (``n``: operands of an n-ary
        ``&``/``|`` so far, minus one) and open parentheses; ``vals`` the finished operands.
        """
        ops: list[list] = []
        vals: list[Formula] = []
        open_parens = 0
        while True:
            # ---- operand position: prefix operators and '(' stack up, then one atom
            t = self.tok
            if t.kind == "NOT":
                self.i += 1
                ops.append(["NOT", None, 0])
                continue
            if t.kind in ("F", "G"):
                self.i += 1
                ops.append([t.kind, self.interval(), 0])
                continue
            if t.kind == "LPAREN":
                self.i += 1
                ops.append(["LPAREN", t, 0])
                open_parens += 1
                continue
            vals.append(self.atom())
            # ---- operator position: binary operators, ')' and the end
            while True:
                t = self.tok
                prec = _BINARY_PREC.get(t.kind)
                if prec is not None:
                    self.i += 1
                    payload = self.interval() if t.kind == "U" else None
                    while ops and ops[-1][0] != "LPAREN":
                        top_prec = _PREC[ops[-1][0]]
                        if top_prec < prec or (top_prec == prec and t.kind in _RIGHT_ASSOC):
                            break
                        if top_prec == prec and ops[-1][0] == t.kind:  # n-ary & or |: one more operand
                            break
                        _reduce(ops, vals)
                    if t.kind in ("AND", "OR") and ops and ops[-1][0] == t.kind:
                        ops[-1][2] += 1
                    else:
                        ops.append([t.kind, payload, 1 if t.kind in ("AND", "OR") else 0])
                    break
                if t.kind == "RPAREN" and open_parens:
                    self.i += 1
                    while ops[-1][0] != "LPAREN":
                        _reduce(ops, vals)
                    ops.pop()
                    open_parens -= 1
                    continue
                if open_parens:
                    raise self._error(t.pos, f"expected ')', found {self._found()}", expected="')'")
                if t.kind != "EOF":
                    raise self._error(
                        t.pos, f"expected an operator or end of input, found {self._found()}",
                        expected="an operator or end of input",
                    )
                while ops:
                    _reduce(ops, vals)
                (phi,) = vals
                return phi

    def interval(self) -> Interval:
        if not self._accept("LBRACK"):
            return Interval()
        lo = self._bound(allow_inf=False)
        self._expect("COMMA")
        hi_tok = self.tok
        hi = self._bound(allow_inf=True)
        self._expect("RBRACK")
        if hi is not None and hi < lo:
            raise self._error(
                hi_tok.pos, f"empty interval [{lo},{hi}]: lower bound exceeds upper bound",
                expected="an upper bound >= the lower bound",
            )
        return Interval(lo, hi)

    def _bound(self, *, allow_inf: bool) -> int | None:
        what = "a non-negative integer or 'inf'" if allow_inf else "a non-negative integer"
        if allow_inf and self._accept("INF"):
            return None
        t = self.tok
        if t.kind != "NUMBER":
            raise self._error(t.pos, f"expected {what}, found {self._found()}", expected=what)
        if not re.fullmatch(r"\+?\d+", t.text):
            raise self._error(t.pos, f"interval bounds must be non-negative integers, found {t.text!r}",
                              expected=what)
        if len(t.text.lstrip("+0")) > _MAX_BOUND_DIGITS:
            raise self._error(t.pos, f"interval bound {t.text} is too large (at most {_MAX_BOUND_DIGITS} digits)",
                              expected=what)
        self.i += 1
        return int(t.text)

    def atom(self) -> Formula:
        """``true``, ``false`` or a predicate (``NAME op NUMBER`` or ``NUMBER op NAME``)."""
        t = self.tok
        if self._accept("TRUE"):
            return Const(True)
        if self._accept("FALSE"):
            return Const(False)
        if t.kind == "NAME":
            self.i += 1
            op = self._expect("CMP").text
            num = self._expect("NUMBER")
            return self._predicate(t, op, num)
        if t.kind == "NUMBER":
            self.i += 1
            op = self._expect("CMP").text
            name = self._expect("NAME")
            flipped = {">": "<", ">=": "<=", "<": ">", "<=": ">="}[op]
            return self._predicate(name, flipped, t)
        what = "a formula (predicate, 'true', 'false', '(', '!', 'F', 'G')"
        raise self._error(t.pos, f"expected {what}, found {self._found()}", expected=what)

    def _threshold(self, tok: _Tok) -> float:
        value = float(tok.text)
        if not math.isfinite(value):
            raise self._error(tok.pos, f"threshold {tok.text!r} is not a finite number",
                              expected="a finite number")
        return value

    def _predicate(self, name_tok: _Tok, op: str, num_tok: _Tok) -> Predicate:
        name = name_tok.text
        if self.signals is None:
            return Predicate(name, op, self._threshold(num_tok))
        try:
            channel = resolve_channel(name, self.signals)
        except KeyError:
            raise self._error(
                name_tok.pos,
                f"unknown channel {name!r}; known channels: {', '.join(self.signals) or '(none)'}",
                expected="a known channel name",
            ) from None
        return Predicate(channel, op, self._threshold(num_tok), signals=self.signals)


_PREC = {"IMPLIES": 1, "OR": 2, "AND": 3, "U": 4, "NOT": 5, "F": 5, "G": 5}
_BINARY_PREC = {k: _PREC[k] for k in ("IMPLIES", "OR", "AND", "U")}
_RIGHT_ASSOC = ("IMPLIES", "U")
_MAX_BOUND_DIGITS = 18


def _reduce(ops: list[list], vals: list[Formula]) -> None:
    """Pops the top operator of ``ops`` and replaces its operands on ``vals`` by the node."""
    kind, payload, n = ops.pop()
    if kind == "NOT":
        vals[-1] = Not(vals[-1])
    elif kind == "F":
        vals[-1] = Eventually(vals[-1], payload)
    elif kind == "G":
        vals[-1] = Always(vals[-1], payload)
    elif kind in ("AND", "OR"):
        args = tuple(vals[-n - 1:])
        del vals[-n - 1:]
        vals.append(And(args) if kind == "AND" else Or(args))
    else:
        rhs = vals.pop()
        vals[-1] = Until(vals[-1], rhs, payload) if kind == "U" else Implies(vals[-1], rhs)


def parse(text: str, signals: Sequence[str] | None = None) -> Formula:
    """Parses an STL formula.

    Args:
        text: formula in the project syntax, e.g. ``"F[0,2] G[0,5] (red > 0.9)"``.
        signals: channel names in signal order (dim -1 of the traces). With it, every predicate
            is bound (``V_red`` resolves to ``red``) and unknown names are errors; without it,
            names are kept as written and must be bound later (:meth:`Formula.bind`).

    Returns:
        The immutable formula tree.

    Raises:
        STLSyntaxError: with line, column and what was expected.

    Examples:
        >>> phi = parse("F[0,2] G[0,5] (V_red > 0.9)", signals=("black", "red", "white", "yellow"))
        >>> str(phi), phi.horizon, phi.channels
        ('F[0,2] G[0,5] (red > 0.9)', 7, ('red',))
    """
    if not isinstance(text, str):
        raise TypeError(f"parse expects a string, got {type(text).__name__}")
    sigs = None if signals is None else check_channel_names(signals)
    return _Parser(text, sigs).parse()


def check_channel_names(names: Sequence[str]) -> tuple[str, ...]:
    """Checks channel names for :func:`parse`: identifiers, not keywords, no duplicates.

    Args:
        names: channel names in signal order.

    Returns:
        The names as a tuple.

    Raises:
        ValueError: one line listing the offending names.
    """
    sigs = tuple(names)
    bad = [s for s in sigs if not isinstance(s, str) or not _NAME.fullmatch(s) or s in _KEYWORDS]
    if bad:
        raise ValueError(f"invalid channel names (identifiers, not keywords): {bad}")
    dups = sorted({s for s in sigs if sigs.count(s) > 1})
    if dups:
        raise ValueError(f"duplicate channel names {dups} in {sigs}")
    return sigs
