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
    indexed_rights,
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
    """Q of contractions (left mask, right mask) of one query, from block products cached per query and vertex."""

    def __init__(self, featurizer: Featurizer, mlp: NumpyMLP, enc: QueryEncoding) -> None:
        lay = featurizer.layout
        s, a = featurizer.state_dim, lay.n_attributes
        w = mlp.weights[0]
        self.mlp, self.enc, self.n_slots = mlp, enc, lay.n_slots
        self._base = w[:, :s] @ enc.state + mlp.biases[0]
        self._w_left = w[:, s + lay.left : s + lay.left + a]
        self._w_right = w[:, s + lay.right : s + lay.right + a]
        width, n_edges = lay.slot_width, enc.edge_slots.shape[0]
        # [n_slots * E, H]: row (slot k, edge e) is W's slot-k columns times e's slot vector.
        slots = w[:, s + lay.cond : s + lay.cond + lay.n_slots * width].reshape(-1, lay.n_slots, width)
        per_slot = np.matmul(slots.transpose(1, 0, 2), enc.edge_slots.astype(np.float32).T)  # [n_slots, H, E]
        self._cond = np.ascontiguousarray(per_slot.transpose(0, 2, 1)).reshape(lay.n_slots * n_edges, -1)
        self._n_edges = n_edges
        self._physical = (
            None if lay.physical is None else w[:, s + lay.physical : s + lay.physical + len(PHYSICAL_OPS)].T.copy()
        )
        self._indexed = None if lay.indexed is None else enc.rel_indexed @ w[:, s + lay.indexed : s + lay.indexed + a].T
        n_card = len(CARDINALITY_FEATURES)
        self._cardinality = (
            None if lay.cardinality is None else w[:, s + lay.cardinality : s + lay.cardinality + n_card].T.copy()
        )
        self._sides: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _side(self, mask: int) -> tuple[np.ndarray, np.ndarray]:
        """(W_left · A_v, W_right · A_v) of a vertex, computed on first use."""
        hit = self._sides.get(mask)
        if hit is None:
            members = [i for i in range(self.enc.rel_attrs.shape[0]) if mask >> i & 1]
            vec = self.enc.rel_attrs[members].max(axis=0)  # = vertex_vectors: deltas are >= 0
            hit = self._sides[mask] = (self._w_left @ vec, self._w_right @ vec)
        return hit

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
        side = self._side
        first = np.stack([side(left)[0] + side(right)[1] for left, right in pairs])
        first += self._base
        lefts = np.fromiter((p[0] for p in pairs), dtype=np.int64, count=k)
        rights = np.fromiter((p[1] for p in pairs), dtype=np.int64, count=k)
        row, rank, edge = cond_slots(self.enc, lefts, rights, self.n_slots)
        if row.size:  # rows come sorted (np.nonzero is row-major), so each pair's slots are one run
            starts = np.flatnonzero(np.r_[True, row[1:] != row[:-1]])
            first[row[starts]] += np.add.reduceat(self._cond[rank * self._n_edges + edge], starts, axis=0)
        if self._physical is not None and physical is not None:
            first += self._physical[np.asarray(physical, dtype=np.int64)]
        if self._indexed is not None:
            usable, rel = indexed_rights(self.enc, rights)
            first[usable] += self._indexed[rel]
        if self._cardinality is not None and cardinalities is not None:
            first += (cardinality_values(cardinalities, k) @ self._cardinality).astype(np.float32)
        return self.mlp.rest(first)
