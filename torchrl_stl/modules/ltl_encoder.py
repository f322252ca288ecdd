"""Formula encoders of LTL2Action: a relational graph network over the syntax tree (the default)
and a GRU over the prefix tokens (the ablation).

Both read the tree tensors of :mod:`torchrl_stl.ltl.graph` (``tokens``, ``parent``, ``edge``, each
``[*B, N]``) and return a ``[*B, 32]`` embedding. A batch usually holds few distinct formulas, so
both encode each distinct tree once and gather (exact, gradients included).
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

__all__ = ["LTLGRUEncoder", "LTLGraphEncoder", "unique_trees"]


_HASH = torch.randint(1, 2**61, (1024,), generator=torch.Generator().manual_seed(0))


def unique_trees(tokens: torch.Tensor, parent: torch.Tensor, edge: torch.Tensor):
    """Distinct rows of the flattened batch: ``(tokens [U, n], parent [U, n], edge [U, n], inverse [*B])``.

    ``n <= N`` drops the trailing columns that are padding in every row (trees are in prefix order,
    so their nodes are a prefix). Rows are grouped by a 64-bit hash and then checked for exact
    equality (``torch.unique(dim=0)``, about 10x slower, if a hash ever collides).
    """
    batch = tokens.shape[:-1]
    N = tokens.shape[-1]
    tokens, parent, edge = tokens.reshape(-1, N), parent.reshape(-1, N), edge.reshape(-1, N)
    used = (tokens > 0).any(0)
    n = int(used.nonzero().max()) + 1 if bool(used.any()) else 1
    rows = torch.cat([tokens[:, :n], parent[:, :n] + 1, edge[:, :n]], -1)
    if rows.shape[-1] <= _HASH.numel():
        key = (rows * _HASH[: rows.shape[-1]].to(rows.device)).sum(-1)
        _, inverse = torch.unique(key, return_inverse=True)
        first = torch.full((int(inverse.max()) + 1,), rows.shape[0], dtype=torch.long, device=rows.device)
        first = first.scatter_reduce(0, inverse, torch.arange(rows.shape[0], device=rows.device), "amin")
        uniq = rows[first]
        if not bool((uniq[inverse] == rows).all()):  # a hash collision: exact grouping
            uniq, inverse = torch.unique(rows, dim=0, return_inverse=True)
    else:
        uniq, inverse = torch.unique(rows, dim=0, return_inverse=True)
    return uniq[:, :n], uniq[:, n : 2 * n] - 1, uniq[:, 2 * n :], inverse.reshape(batch)


class LTLGraphEncoder(nn.Module):
    """LTL2Action's RGCN_8x32_ROOT_SHARED: one relational graph convolution, shared, applied
    ``rounds`` times; the root node's state is the embedding.

    Node features are the one-hot of the node's token (``vocab_size - 1`` columns; padding is the
    zero vector), mapped by ``Linear(F, hidden)`` to ``h0``. A round computes, for every node ``i``,
    ``h_i <- tanh(W_self x_i + sum over children j of W_rel(j) x_j + b)`` with ``x = cat(h, h0)``,
    where ``rel(j)`` is the child's edge type (``arg``, ``arg1``, ``arg2``): messages flow from the
    operands to their operator, up to the root. The readout is ``Linear(hidden, out_dim)`` of the root.

    Args:
        vocab_size: token ids (padding 0 included): :attr:`LTLVocabulary.size`.
        hidden: width of the convolution.
        rounds: applications of the shared convolution.
        out_dim: embedding size.
        num_relations: edge types, self included (4).
        impl: ``"scatter"`` (messages by ``index_add``) or ``"dense"`` (per-relation adjacency
            matrices and a batched matmul); the same function (``docs/ltl2action.md`` times both).

    Examples:
        >>> from torchrl_stl.ltl import FormulaTable, LTLVocabulary, parse
        >>> table = FormulaTable(LTLVocabulary(("a", "b")), max_nodes=8)
        >>> g = table.graph(table.intern_all([parse("!a U b"), parse("F a")]))
        >>> LTLGraphEncoder(table.vocab.size)(g["tokens"], g["parent"], g["edge"]).shape
        torch.Size([2, 32])
    """

    def __init__(self, vocab_size: int, *, hidden: int = 32, rounds: int = 8, out_dim: int = 32,
                 num_relations: int = 4, impl: Literal["scatter", "dense"] = "scatter"):
        super().__init__()
        if impl not in ("scatter", "dense"):
            raise ValueError(f"impl must be 'scatter' or 'dense', got {impl!r}")
        self.vocab_size, self.hidden, self.rounds, self.impl = int(vocab_size), int(hidden), int(rounds), impl
        self.num_relations = int(num_relations)
        self.embed = nn.Linear(self.vocab_size - 1, hidden)
        self.rel_weight = nn.Parameter(torch.empty(self.num_relations, 2 * hidden, hidden))
        nn.init.xavier_uniform_(self.rel_weight.view(-1, hidden))
        self.bias = nn.Parameter(torch.zeros(hidden))
        self.readout = nn.Linear(hidden, out_dim)
        self.out_dim = int(out_dim)

    def forward(self, tokens: torch.Tensor, parent: torch.Tensor, edge: torch.Tensor) -> torch.Tensor:
        tok, par, rel, inverse = unique_trees(tokens, parent, edge)
        return self.encode_trees(tok, par, rel)[inverse]

    def encode_trees(self, tokens: torch.Tensor, parent: torch.Tensor, edge: torch.Tensor) -> torch.Tensor:
        """Embeddings ``[U, out_dim]`` of ``U`` trees (no de-duplication)."""
        U, N = tokens.shape
        H, R = self.hidden, self.num_relations
        valid = (tokens > 0)[..., None].to(self.rel_weight.dtype)
        feat = nn.functional.one_hot((tokens - 1).clamp_min(0), self.vocab_size - 1).to(self.rel_weight.dtype)
        h0 = self.embed(feat) * valid
        h = h0
        w = self.rel_weight.permute(1, 0, 2).reshape(2 * H, R * H)  # [2H, R*H]
        has_parent = (parent >= 0) & (tokens > 0)
        if self.impl == "dense":
            adj = torch.zeros(U, R - 1, N, N, dtype=h.dtype, device=h.device)  # adj[u, r-1, parent, child]
            u, child = has_parent.nonzero(as_tuple=True)
            adj[u, edge[u, child] - 1, parent[u, child], child] = 1.0
        else:
            target = torch.where(has_parent, parent + N * torch.arange(U, device=h.device)[:, None], U * N).reshape(-1)
            pick = nn.functional.one_hot(edge, R)[..., 1:, None].to(h.dtype)  # [U, N, R-1, 1]: the child's relation
        for _ in range(self.rounds):
            m = (torch.cat([h, h0], -1) @ w).view(U, N, R, H)
            out = m[:, :, 0]  # self
            if self.impl == "dense":
                out = out + torch.einsum("urpc,ucrh->uph", adj, m[:, :, 1:])
            else:
                msg = (m[:, :, 1:] * pick).sum(2).reshape(U * N, H)
                agg = torch.zeros(U * N + 1, H, dtype=h.dtype, device=h.device).index_add_(0, target, msg)
                out = out + agg[: U * N].view(U, N, H)
            h = torch.tanh(out + self.bias) * valid
        return self.readout(h[:, 0])


class LTLGRUEncoder(nn.Module):
    """The ablation: a GRU over the prefix tokens (embedding 32, hidden 16, 2 layers,
    bidirectional); the embedding is the last layer's final states of both directions (32).

    Args:
        vocab_size: token ids (padding 0 included).
        embed: token embedding size.
        hidden: GRU hidden size per direction.
        layers: GRU layers.

    Examples:
        >>> LTLGRUEncoder(23)(torch.tensor([[5, 1, 10, 11, 0]]), None, None).shape
        torch.Size([1, 32])
    """

    def __init__(self, vocab_size: int, *, embed: int = 32, hidden: int = 16, layers: int = 2):
        super().__init__()
        self.embedding = nn.Embedding(vocab_size, embed, padding_idx=0)
        self.gru = nn.GRU(embed, hidden, num_layers=layers, batch_first=True, bidirectional=True)
        self.out_dim = 2 * hidden

    def forward(self, tokens: torch.Tensor, parent: torch.Tensor | None = None, edge: torch.Tensor | None = None):
        batch, N = tokens.shape[:-1], tokens.shape[-1]
        uniq, inverse = torch.unique(tokens.reshape(-1, N), dim=0, return_inverse=True)
        lengths = (uniq > 0).sum(-1).clamp_min(1).cpu()
        packed = nn.utils.rnn.pack_padded_sequence(self.embedding(uniq), lengths, batch_first=True,
                                                   enforce_sorted=False)
        _, h_n = self.gru(packed)  # [layers * 2, U, hidden]
        out = torch.cat([h_n[-2], h_n[-1]], -1)
        return out[inverse.reshape(-1)].reshape(*batch, self.out_dim)
