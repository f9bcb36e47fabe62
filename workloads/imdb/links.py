"""`movie_link`: links between popular titles of the same kind."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from rlqopt.workloads.imdb import vocab
from rlqopt.workloads.imdb.entities import Titles
from rlqopt.workloads.imdb.sampling import choice, ints

_LINK_SHARE = {
    "follows": 25, "followed by": 25, "features": 10, "featured in": 10, "references": 8, "referenced in": 8,
    "remake of": 3, "remade as": 3, "spoofs": 2, "spoofed in": 2, "version of": 2, "spin off from": 1,
    "spin off": 1,
}  # fmt: skip


def movie_link(rng: np.random.Generator, n: int, t: Titles) -> pa.Table:
    """Links between popular titles of the same kind (sequels of movies are movies)."""
    w = t.weight / t.weight.sum()
    source = rng.choice(len(t.kind), size=n, p=w)
    target = np.empty(n, dtype=np.int64)
    for kind in np.unique(t.kind[source]):
        rows = np.flatnonzero(t.kind[source] == kind)
        pool = np.flatnonzero(t.kind == kind)
        pw = t.weight[pool]
        target[rows] = pool[rng.choice(len(pool), size=len(rows), p=pw / pw.sum())]
    target = np.where(target == source, (source + 1) % len(t.kind), target)
    link = np.array([vocab.LINK_TYPE.index(k) + 1 for k in _LINK_SHARE])[choice(rng, _LINK_SHARE, n)]
    order = np.argsort(source, kind="stable")
    return pa.table(
        {
            "id": ints(np.arange(1, n + 1)),
            "movie_id": ints(source[order] + 1),
            "linked_movie_id": ints(target[order] + 1),
            "link_type_id": ints(link[order]),
        }
    )
