"""Fast Q inference for planning: the Q-network's weights in numpy, its first layer split along the feature blocks.

Why not the torch forward pass: a planning step scores a handful of new candidates, and
torch's per-call overhead (about 250 µs for a 3-layer MLP at K = 20) then dominates a
17-relation plan. Why not even a numpy matmul on the full candidate vectors: they are
~1,300 wide and almost all zeros. The first layer is linear, so W·x is the sum of
W restricted to each block times that block. Per query, each block's product is
precomputed once (the state A_G, each V_cond slot for each edge, each base relation's
indexed attributes), and per vertex once (A_L and A_R of a vertex are the same vector in
two places); a candidate's pre-activation is then a sum of a few cached rows. The later
layers are tiny dense matmuls.

The result equals the torch forward pass on `Featurizer.candidates` up to float32 rounding
(summation order differs); tests check the planner's choices are the same.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from optimizer.featurize import (
    CARDINALITY_FEATURES,
    PHYSICAL_OPS,
    Featurizer,
    QueryEncoding,
    cardinality_values,
    cond_slots,
)
from rl import QPolicy


def _elu(x: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))).astype(np.float32)
    return out


_ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "relu": lambda x: np.maximum(x, 0.0, out=x),
    "tanh": lambda x: np.tanh(x, out=x),
    "elu": _elu,
}


@dataclass(frozen=True)
class NumpyMLP:
    """The online Q-network's layers as float32 arrays (weights [out, in], biases [out])."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    activation: str

    @classmethod
    def from_policy(cls, policy: QPolicy) -> NumpyMLP:
        linear = [m for m in policy.q_net.body if isinstance(m, nn.Linear)]
        with torch.no_grad():
            weights = tuple(m.weight.detach().numpy().astype(np.float32, copy=True) for m in linear)
            biases = tuple(m.bias.detach().numpy().astype(np.float32, copy=True) for m in linear)
        return cls(weights, biases, policy.spec.mlp.activation)

    def rest(self, first: np.ndarray) -> np.ndarray:
        """[K, H1] first-layer pre-activations -> [K] Q values."""
        act = _ACTIVATIONS[self.activation]
        h = act(first)
        for w, b in zip(self.weights[1:-1], self.biases[1:-1], strict=True):
            h = act(h @ w.T + b)
        out: np.ndarray = (h @ self.weights[-1].T + self.biases[-1])[:, 0]
        return out


class QueryScorer:
    """Q of contractions (left mask, right mask) of one query, from block products cached per query and vertex.

    The per-pair blocks that are sparse (V_cond slots, the index block of a base right input, the
    physical one-hot, the three cardinalities) go through one small matmul: a [K, slots * E + n + 6]
    matrix of their non-zeros against the matching products of W, stacked once per query.
    """

    def __init__(self, featurizer: Featurizer, mlp: NumpyMLP, enc: QueryEncoding) -> None:
        lay = featurizer.layout
        s, a, n = featurizer.state_dim, lay.n_attributes, enc.rel_attrs.shape[0]
        w = mlp.weights[0]
        self.mlp, self.enc, self.n_slots = mlp, enc, lay.n_slots
        self._base = w[:, :s] @ enc.state + mlp.biases[0]
        # W_left over W_right: one matrix-vector product per vertex gives both of its rows.
        self._w_sides = np.ascontiguousarray(
            np.vstack([w[:, s + lay.left : s + lay.left + a], w[:, s + lay.right : s + lay.right + a]])
        )
        self._hidden = w.shape[0]
        width, self._n_edges = lay.slot_width, enc.edge_slots.shape[0]
        # Row (slot k, edge e) of the cond part: W's slot-k columns times e's slot vector.
        slots = w[:, s + lay.cond : s + lay.cond + lay.n_slots * width].reshape(-1, lay.n_slots, width)
        per_slot = np.matmul(slots.transpose(1, 0, 2), enc.edge_slots.astype(np.float32).T)  # [n_slots, H, E]
        parts = [per_slot.transpose(0, 2, 1).reshape(lay.n_slots * self._n_edges, -1)]
        self._indexed_at = self._physical_at = self._cardinality_at = -1
        offset = parts[0].shape[0]
        if lay.indexed is not None:  # row r: W's index columns times relation r's indexed attributes
            parts.append(enc.rel_indexed @ w[:, s + lay.indexed : s + lay.indexed + a].T)
            self._indexed_at, offset = offset, offset + n
        if lay.physical is not None:
            parts.append(w[:, s + lay.physical : s + lay.physical + len(PHYSICAL_OPS)].T)
            self._physical_at, offset = offset, offset + len(PHYSICAL_OPS)
        if lay.cardinality is not None:
            parts.append(w[:, s + lay.cardinality : s + lay.cardinality + len(CARDINALITY_FEATURES)].T)
            self._cardinality_at, offset = offset, offset + len(CARDINALITY_FEATURES)
        self._w_sparse = np.ascontiguousarray(np.vstack(parts), dtype=np.float32)
        # W_left · A_v and W_right · A_v per vertex v, rows in order of first use.
        self._vertex_row: dict[int, int] = {}
        self._left_h = np.empty((2 * n, w.shape[0]), dtype=np.float32)
        self._right_h = np.empty_like(self._left_h)
        # Per vertex as a right input: the x column of its index-block row (`indexed_rights`), or -1.
        self._index_column: dict[int, int] = {}
        if self._indexed_at >= 0:
            for r in range(n):
                if enc.base[r]:
                    self._index_column[1 << r] = self._indexed_at + r

    def _vertex(self, mask: int) -> int:
        row = self._vertex_row.get(mask)
        if row is None:
            row = self._vertex_row[mask] = len(self._vertex_row)
            if row == self._left_h.shape[0]:
                self._left_h = np.concatenate([self._left_h, np.empty_like(self._left_h)])
                self._right_h = np.concatenate([self._right_h, np.empty_like(self._right_h)])
            members = [i for i in range(self.enc.rel_attrs.shape[0]) if mask >> i & 1]
            vec = self.enc.rel_attrs[members].max(axis=0)  # = featurize.vertex_vectors: deltas are >= 0
            sides = self._w_sides @ vec
            self._left_h[row] = sides[: self._hidden]
            self._right_h[row] = sides[self._hidden :]
        return row

    def score(
        self,
        pairs: Sequence[tuple[int, int]],
        physical: Sequence[int] | None = None,
        cardinalities: Sequence[tuple[float, float, float]] | None = None,
    ) -> np.ndarray:
        """[K] Q values, the same (up to rounding) as the network on `Featurizer.candidates` of these arguments."""
        k = len(pairs)
        if k == 0:
            return np.zeros(0, dtype=np.float32)
        known, vertex = self._vertex_row, self._vertex
        left_rows = [known[left] if left in known else vertex(left) for left, _ in pairs]
        right_rows = [known[right] if right in known else vertex(right) for _, right in pairs]
        lefts = np.fromiter((p[0] for p in pairs), dtype=np.int64, count=k)
        rights = np.fromiter((p[1] for p in pairs), dtype=np.int64, count=k)
        x = np.zeros((k, self._w_sparse.shape[0]), dtype=np.float32)
        row, rank, edge = cond_slots(self.enc, lefts, rights, self.n_slots)
        x[row, rank * self._n_edges + edge] = 1.0
        # The index block (for a base right input) and the physical one-hot: their ones, set in one assignment.
        columns = self._index_column
        one_rows = [j for j, (_, right) in enumerate(pairs) if right in columns]
        one_columns = [columns[pairs[j][1]] for j in one_rows]
        if self._physical_at >= 0 and physical is not None:
            one_rows += range(k)
            one_columns += [self._physical_at + label for label in physical]
        if one_rows:
            x[one_rows, one_columns] = 1.0
        if self._cardinality_at >= 0 and cardinalities is not None:
            x[:, self._cardinality_at : self._cardinality_at + len(CARDINALITY_FEATURES)] = cardinality_values(
                cardinalities, k
            )
        first = self._left_h[left_rows] + self._right_h[right_rows]
        first += self._base
        first += x @ self._w_sparse
        return self.mlp.rest(first)
