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

from rlqopt.optimizer.featurize import (
    CARDINALITY_FEATURES,
    PHYSICAL_OPS,
    Featurizer,
    QueryEncoding,
    cardinality_values,
    vertex_vectors,
)
from rlqopt.rl import QPolicy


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

    The per-pair blocks that are one-hot (V_cond slots, the index block of a base right input, the
    physical label) are sums of rows of W's products, stacked once per query: a pair's pre-activation
    gathers its few rows (one gather and sum for all pairs) instead of multiplying a mostly-zero
    [K, slots * E + n + 3] matrix. Which edges fill a pair's slots is found from per-relation edge lists,
    walking the smaller side's relations: a planning step's pairs are mostly (sub-plan, relation), so
    that is one relation's few edges, where a vectorised test of every edge against every pair costs
    more than the whole Python loop. The cardinality block is dense (three values) and stays a matmul.
    """

    def __init__(self, featurizer: Featurizer, mlp: NumpyMLP, enc: QueryEncoding) -> None:
        lay = featurizer.layout
        s, a, n = featurizer.state_dim, lay.n_attributes, enc.rel_attrs.shape[0]
        w = mlp.weights[0]
        self.mlp, self.enc, self.n_slots = mlp, enc, lay.n_slots
        # The attributes this query touches: a few dozen of the schema's ~1,300. Every other attribute
        # column is zero in each of its vectors (relations, edges, the state), so the products below
        # run over these columns only and equal the full ones (up to float32 summation order).
        used = enc.rel_attrs.any(axis=0) | enc.rel_indexed.any(axis=0) | (enc.state != 0)
        if enc.edge_slots.shape[0]:
            used |= enc.edge_slots[:, :a].any(axis=0)
        cols = np.flatnonzero(used)
        self._rel_attrs = np.ascontiguousarray(enc.rel_attrs[:, cols], dtype=np.float32)  # [n, |used|]
        self._base = w[:, :s][:, cols] @ enc.state[cols] + mlp.biases[0]
        # W_left over W_right: one matrix-vector product per vertex gives both of its rows.
        self._w_sides = np.ascontiguousarray(
            np.vstack([w[:, s + lay.left + cols], w[:, s + lay.right + cols]]), dtype=np.float32
        )
        self._hidden = w.shape[0]
        width, self._n_edges = lay.slot_width, enc.edge_slots.shape[0]
        # Row (slot k, edge e) of the cond part: W's slot-k columns times e's slot vector (its used columns:
        # the attributes, then the operator one-hots).
        slot_cols = np.concatenate([cols, np.arange(a, width)])
        slots = w[:, s + lay.cond : s + lay.cond + lay.n_slots * width].reshape(-1, lay.n_slots, width)
        per_slot = np.matmul(
            slots[:, :, slot_cols].transpose(1, 0, 2), enc.edge_slots[:, slot_cols].astype(np.float32).T
        )  # [n_slots, H, E]
        parts = [per_slot.transpose(0, 2, 1).reshape(lay.n_slots * self._n_edges, -1)]
        self._physical_at = -1
        indexed_at = offset = parts[0].shape[0]
        if lay.indexed is not None:  # row r: W's index columns times relation r's indexed attributes
            parts.append(enc.rel_indexed[:, cols] @ w[:, s + lay.indexed + cols].T)
            offset += n
        if lay.physical is not None:
            parts.append(w[:, s + lay.physical : s + lay.physical + len(PHYSICAL_OPS)].T)
            self._physical_at, offset = offset, offset + len(PHYSICAL_OPS)
        parts.append(np.zeros((1, w.shape[0]), dtype=np.float32))  # the padding of `_sparse_rows`
        self._zero_row = offset
        self._w_sparse = np.ascontiguousarray(np.vstack(parts), dtype=np.float32)
        self._w_cardinality = (
            np.ascontiguousarray(w[:, s + lay.cardinality : s + lay.cardinality + len(CARDINALITY_FEATURES)].T)
            if lay.cardinality is not None
            else None
        )
        # Per relation: (slot-order position, the other end's mask) of each edge it is an end of.
        self._edges_of: list[list[tuple[int, int]]] = [[] for _ in range(n)]
        for e, edge_mask in enumerate(enc.edge_masks.tolist()):
            for r in range(n):
                if edge_mask >> r & 1:
                    self._edges_of[r].append((e, edge_mask & ~(1 << r)))
        # W_left · A_v and W_right · A_v per vertex v: rows 0..n-1 are the relations, joined vertices follow.
        sides = self._rel_attrs @ self._w_sides.T  # [n, 2H]
        self._vertex_row: dict[int, int] = {1 << r: r for r in range(n)}
        self._left_h = np.empty((2 * n, w.shape[0]), dtype=np.float32)
        self._right_h = np.empty_like(self._left_h)
        self._left_h[:n], self._right_h[:n] = sides[:, : self._hidden], sides[:, self._hidden :]
        # Per vertex as a right input: the row of its index-block product (`indexed_rights`).
        self._index_row: dict[int, int] = (
            {1 << r: indexed_at + r for r in range(n) if enc.base[r]} if lay.indexed is not None else {}
        )

    def _add_vertices(self, masks: Sequence[int]) -> None:
        """Rows of W_left · A_v and W_right · A_v for vertices not seen yet, in one product for all of them."""
        first = len(self._vertex_row)
        while first + len(masks) > self._left_h.shape[0]:
            self._left_h = np.concatenate([self._left_h, np.empty_like(self._left_h)])
            self._right_h = np.concatenate([self._right_h, np.empty_like(self._right_h)])
        sides = vertex_vectors(self._rel_attrs, masks) @ self._w_sides.T  # [V, 2H]
        self._left_h[first : first + len(masks)] = sides[:, : self._hidden]
        self._right_h[first : first + len(masks)] = sides[:, self._hidden :]
        self._vertex_row.update(zip(masks, range(first, first + len(masks)), strict=True))

    def _sparse_rows(self, pairs: Sequence[tuple[int, int]], physical: Sequence[int] | None) -> tuple[list[int], int]:
        """The `_w_sparse` rows each pair sums, as a [K, width] row-major list padded with the zero row, and width.

        A pair's V_cond slots are its join predicates in slot order, the first ``n_slots`` of them
        (`featurize.cond_slots`): slot-order positions sorted, as that function's cumulative count ranks them.
        Padding to one width lets one gather and one sum over the middle axis add every pair's rows (a pair has
        a handful), where `np.add.reduceat` over ragged segments costs several times more per call.
        """
        per_pair: list[list[int]] = []
        edges_of, n_edges, n_slots, index_row = self._edges_of, self._n_edges, self.n_slots, self._index_row
        labels = physical if self._physical_at >= 0 else None
        width = 1
        for j, (left, right) in enumerate(pairs):
            side, other = (left, right) if left.bit_count() <= right.bit_count() else (right, left)
            between: list[int] = []
            while side:
                low = side & -side
                side ^= low
                between += [e for e, end in edges_of[low.bit_length() - 1] if end & other]
            between.sort()
            rows = [rank * n_edges + e for rank, e in enumerate(between[:n_slots])]
            hit = index_row.get(right)
            if hit is not None:
                rows.append(hit)
            if labels is not None:
                rows.append(self._physical_at + labels[j])
            width = max(width, len(rows))
            per_pair.append(rows)
        zero = [self._zero_row] * width
        flat: list[int] = []
        for rows in per_pair:
            flat += rows
            flat += zero[len(rows) :]
        return flat, width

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
        known = self._vertex_row
        new = [mask for mask in dict.fromkeys(mask for pair in pairs for mask in pair) if mask not in known]
        if new:
            self._add_vertices(new)
        left_rows = [known[left] for left, _ in pairs]
        right_rows = [known[right] for _, right in pairs]
        rows, width = self._sparse_rows(pairs, physical)
        first = self._left_h[left_rows] + self._right_h[right_rows]
        first += self._base
        first += self._w_sparse[np.array(rows, dtype=np.intp).reshape(k, width)].sum(axis=1)
        if self._w_cardinality is not None and cardinalities is not None:
            first += cardinality_values(cardinalities, k).astype(np.float32) @ self._w_cardinality
        return self.mlp.rest(first)
