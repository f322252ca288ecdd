"""Recursive-descent parser for the STL syntax of ``shared/docs/stl-semantics.md``.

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
"""

from __future__ import annotations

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

__all__ = ["parse", "STLSyntaxError"]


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
        phi = self.implies()
        if self.tok.kind != "EOF":
            raise self._error(
                self.tok.pos, f"expected an operator or end of input, found {self._found()}",
                expected="an operator or end of input",
            )
        return phi

    def implies(self) -> Formula:
        lhs = self.or_()
        if self._accept("IMPLIES"):
            return Implies(lhs, self.implies())
        return lhs

    def or_(self) -> Formula:
        args = [self.and_()]
        while self._accept("OR"):
            args.append(self.and_())
        return args[0] if len(args) == 1 else Or(tuple(args))

    def and_(self) -> Formula:
        args = [self.until()]
        while self._accept("AND"):
            args.append(self.until())
        return args[0] if len(args) == 1 else And(tuple(args))

    def until(self) -> Formula:
        lhs = self.unary()
        if self._accept("U"):
            iv = self.interval()
            return Until(lhs, self.until(), iv)
        return lhs

    def unary(self) -> Formula:
        if self._accept("NOT"):
            return Not(self.unary())
        for kind, node in (("F", Eventually), ("G", Always)):
            if self._accept(kind):
                iv = self.interval()
                return node(self.unary(), iv)
        return self.primary()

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
        self.i += 1
        return int(t.text)

    def primary(self) -> Formula:
        t = self.tok
        if self._accept("TRUE"):
            return Const(True)
        if self._accept("FALSE"):
            return Const(False)
        if self._accept("LPAREN"):
            phi = self.implies()
            self._expect("RPAREN")
            return phi
        if t.kind == "NAME":
            self.i += 1
            op = self._expect("CMP").text
            num = self._expect("NUMBER")
            return self._predicate(t, op, float(num.text))
        if t.kind == "NUMBER":
            self.i += 1
            op = self._expect("CMP").text
            name = self._expect("NAME")
            flipped = {">": "<", ">=": "<=", "<": ">", "<=": ">="}[op]
            return self._predicate(name, flipped, float(t.text))
        what = "a formula (predicate, 'true', 'false', '(', '!', 'F', 'G')"
        raise self._error(t.pos, f"expected {what}, found {self._found()}", expected=what)

    def _predicate(self, name_tok: _Tok, op: str, value: float) -> Predicate:
        name = name_tok.text
        if self.signals is None:
            return Predicate(name, op, value)
        try:
            channel = resolve_channel(name, self.signals)
        except KeyError:
            raise self._error(
                name_tok.pos,
                f"unknown channel {name!r}; known channels: {', '.join(self.signals) or '(none)'}",
                expected="a known channel name",
            ) from None
        return Predicate(channel, op, value, signals=self.signals)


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
    sigs = None if signals is None else tuple(signals)
    if sigs is not None:
        bad = [s for s in sigs if not _NAME.fullmatch(s) or s in _KEYWORDS]
        if bad:
            raise ValueError(f"invalid channel names (identifiers, not keywords): {bad}")
        if len(set(sigs)) != len(sigs):
            raise ValueError(f"duplicate channel names in {sigs}")
    return _Parser(text, sigs).parse()
