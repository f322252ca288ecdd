"""Formulas as tensors: a fixed token vocabulary, the syntax tree as (tokens, parent, edge) rows,
and a table that interns formulas and caches their progression for batched lookup.

A tree of ``n <= max_nodes`` nodes is laid out in prefix (pre-)order, root first, padded to
``max_nodes``:

* ``tokens [N]`` long: the node's token id (:class:`LTLVocabulary`; 0 is padding);
* ``parent [N]`` long: the index of the node's parent (``-1`` for the root and padding);
* ``edge [N]`` long: the relation of the edge from the node to its parent: 1 ``arg`` (operand of
  ``!``, ``X``, ``F``, ``G``, ``&``, ``|``), 2 ``arg1`` (left of ``U``), 3 ``arg2`` (right of
  ``U``); 0 for the root and padding. Relation 0 is also the self edge every node has.

The prefix order of the tokens is also the token sequence the GRU ablation reads.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch

from .formula import LTL, Always, And, Const, Eventually, Next, Not, Or, Prop, Until
from .progression import progress

__all__ = ["EDGE_TYPES", "OPERATORS", "FormulaTable", "LTLVocabulary"]

OPERATORS = ("!", "&", "|", "X", "U", "F", "G")
EDGE_TYPES = ("self", "arg", "arg1", "arg2")
_OP_OF = {Not: "!", And: "&", Or: "|", Next: "X", Until: "U", Eventually: "F", Always: "G"}


class LTLVocabulary:
    """The fixed token vocabulary: padding, 7 operators, ``True``, ``False``, then ``max_props``
    proposition slots in the given order (LTL2Action's 22 one-hot columns with 13 slots).

    The columns do not depend on which formulas are seen (the original's alphabetical columns
    differed between its environments); a proposition's column is its position in ``props``.

    Args:
        props: proposition names in slot order (ZoneEnv: its colours).
        max_props: proposition slots (>= ``len(props)``).

    Examples:
        >>> v = LTLVocabulary(("black", "red"))
        >>> v.size, v.feature_dim, v.token("U"), v.token("red")
        (23, 22, 5, 11)
    """

    def __init__(self, props: Sequence[str], max_props: int = 13):
        self.props = tuple(props)
        if len(self.props) > max_props:
            raise ValueError(f"{len(self.props)} propositions do not fit {max_props} slots")
        self.max_props = int(max_props)
        names = ("<pad>",) + OPERATORS + ("True", "False")
        self._index = {n: i for i, n in enumerate(names)}
        for j, p in enumerate(self.props):
            self._index[("prop", p)] = len(names) + j
        self.size = len(names) + self.max_props
        self.feature_dim = self.size - 1  # padding has no column

    def token(self, name: str) -> int:
        """Token id of an operator symbol, ``"True"``/``"False"``, or a proposition name."""
        if name in self._index:
            return self._index[name]
        try:
            return self._index[("prop", name)]
        except KeyError:
            raise ValueError(f"unknown proposition {name!r}; the vocabulary has {self.props}") from None

    def node_token(self, f: LTL) -> int:
        if isinstance(f, Prop):
            return self.token(f.name)
        if isinstance(f, Const):
            return self.token("True" if f.value else "False")
        return self.token(_OP_OF[type(f)])

    def encode(self, f: LTL, max_nodes: int) -> tuple[list[int], list[int], list[int]]:
        """``(tokens, parent, edge)`` of ``f`` in prefix order, padded to ``max_nodes``."""
        tokens, parent, edge = [], [], []

        def visit(node: LTL, par: int, rel: int):
            me = len(tokens)
            tokens.append(self.node_token(node))
            parent.append(par)
            edge.append(rel)
            kids = node.children()
            for k, child in enumerate(kids):
                visit(child, me, (2 + k) if isinstance(node, Until) else 1)

        visit(f, -1, 0)
        if len(tokens) > max_nodes:
            raise ValueError(f"formula {f} has {len(tokens)} nodes, more than max_nodes = {max_nodes}")
        pad = max_nodes - len(tokens)
        return tokens + [0] * pad, parent + [-1] * pad, edge + [0] * pad


class FormulaTable:
    """Interned formulas with their tensors and a cached progression table.

    Formula ids index ``tokens`` / ``parent`` / ``edge`` (``[capacity, max_nodes]``) and the
    progression table ``[capacity, 2 ** len(props)]`` (entry ``-1`` until computed). Id 0 is
    ``False`` and id 1 is ``True``.

    Args:
        vocab: the vocabulary (its ``props`` are the bits of an assignment code, bit c = prop c).
        max_nodes: padding length of a tree.

    Examples:
        >>> from torchrl_stl.ltl import parse
        >>> t = FormulaTable(LTLVocabulary(("a", "b")), max_nodes=8)
        >>> i = t.intern(parse("!a U b"))
        >>> t.progress_ids(torch.tensor([i, i, i]), torch.tensor([[False, False], [False, True], [True, False]])).tolist()
        [2, 1, 0]
    """

    FALSE_ID, TRUE_ID = 0, 1

    def __init__(self, vocab: LTLVocabulary, max_nodes: int = 32, device: torch.device | str = "cpu"):
        self.vocab, self.max_nodes, self.device = vocab, int(max_nodes), torch.device(device)
        self.num_props = len(vocab.props)
        self.formulas: list[LTL] = []
        self._ids: dict[LTL, int] = {}
        cap = 64
        self.tokens = torch.zeros(cap, self.max_nodes, dtype=torch.long, device=self.device)
        self.parent = torch.full((cap, self.max_nodes), -1, dtype=torch.long, device=self.device)
        self.edge = torch.zeros(cap, self.max_nodes, dtype=torch.long, device=self.device)
        self.next = torch.full((cap, 2 ** self.num_props), -1, dtype=torch.long, device=self.device)
        self._bits = 2 ** torch.arange(self.num_props, device=self.device)
        from .formula import FALSE, TRUE

        self.intern(FALSE)
        self.intern(TRUE)

    def __len__(self) -> int:
        return len(self.formulas)

    def _grow(self) -> None:
        cap = self.tokens.shape[0] * 2

        def grown(t, fill):
            out = torch.full((cap, t.shape[1]), fill, dtype=t.dtype, device=t.device)
            out[: t.shape[0]] = t
            return out

        self.tokens, self.parent = grown(self.tokens, 0), grown(self.parent, -1)
        self.edge, self.next = grown(self.edge, 0), grown(self.next, -1)

    def intern(self, f: LTL) -> int:
        """The id of ``f`` (added with its tensors if new)."""
        i = self._ids.get(f)
        if i is not None:
            return i
        tok, par, edge = self.vocab.encode(f, self.max_nodes)
        i = len(self.formulas)
        if i >= self.tokens.shape[0]:
            self._grow()
        self.tokens[i] = torch.tensor(tok)
        self.parent[i] = torch.tensor(par)
        self.edge[i] = torch.tensor(edge)
        self.formulas.append(f)
        self._ids[f] = i
        return i

    def intern_all(self, formulas: Iterable[LTL]) -> torch.Tensor:
        """Ids ``[n]`` of the given formulas."""
        return torch.tensor([self.intern(f) for f in formulas], dtype=torch.long, device=self.device)

    def assignment_code(self, inside: torch.Tensor) -> torch.Tensor:
        """``[*B, P]`` bool truth values -> ``[*B]`` long codes (bit c = proposition c)."""
        return (inside.to(torch.long) * self._bits).sum(-1)

    def progress_ids(self, ids: torch.Tensor, inside: torch.Tensor) -> torch.Tensor:
        """Progressed ids ``[*B]`` for formula ids ``[*B]`` and truth values ``inside [*B, P]``.

        Pairs not yet in the table are progressed once (in Python) and cached.
        """
        code = self.assignment_code(inside)
        out = self.next[ids, code]
        missing = out < 0
        if bool(missing.any()):
            pairs = torch.unique(torch.stack([ids[missing], code[missing]], -1), dim=0).tolist()
            for i, c in pairs:
                sigma = [p for k, p in enumerate(self.vocab.props) if (c >> k) & 1]
                j = self.intern(progress(self.formulas[i], sigma))
                self.next[i, c] = j
            out = self.next[ids, code]
        return out

    def graph(self, ids: torch.Tensor) -> dict[str, torch.Tensor]:
        """``{"tokens", "parent", "edge"}``, each ``[*B, max_nodes]``, for ids ``[*B]``."""
        return {"tokens": self.tokens[ids], "parent": self.parent[ids], "edge": self.edge[ids]}
