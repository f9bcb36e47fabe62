"""`cast_info` (roles by gender, notes by role, voice credits on animated titles) and `complete_cast`."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rlqopt.workloads.imdb import vocab
from rlqopt.workloads.imdb.entities import CAP, People, Titles, fan_out
from rlqopt.workloads.imdb.sampling import (
    append_rows,
    assortative,
    choice,
    foreign_keys,
    group_position,
    ints,
    strings,
    zipf,
)

_ROLE_BY_GENDER: tuple[dict[str, float], ...] = (
    # male
    {"actor": 62, "producer": 7, "writer": 8, "director": 6, "cinematographer": 3, "composer": 3, "editor": 3,
     "miscellaneous crew": 5, "production designer": 1, "guest": 2},
    # female
    {"actress": 62, "producer": 7, "writer": 7, "director": 3, "costume designer": 5, "editor": 3,
     "miscellaneous crew": 8, "composer": 1, "guest": 2, "production designer": 2},
    # unknown
    {"miscellaneous crew": 30, "producer": 15, "writer": 15, "director": 10, "cinematographer": 10,
     "composer": 10, "editor": 5, "costume designer": 3, "production designer": 2},
)  # fmt: skip
_CAST_NOTES: dict[str, dict[str | None, float]] = {
    "acting": {None: 60, "(uncredited)": 12, "(voice)": 5, "(voice: English version)": 2,
               "(voice: Japanese version)": 1.5, "(voice) (uncredited)": 1.5, "(archive footage)": 5,
               "(credit only)": 2, "(singing voice)": 2, "(as a child)": 2, "(producer)": 1},
    "producer": {"(producer)": 35, "(executive producer)": 30, "(co-producer)": 10, "(associate producer)": 10,
                 "(line producer)": 5, None: 10},
    "writer": {"(writer)": 25, "(written by)": 15, "(story)": 10, "(head writer)": 5, "(story editor)": 5,
               "(screenplay)": 10, "(novel)": 5, "(teleplay)": 5, "(characters)": 5, None: 15},
    "crew": {None: 70, "(uncredited)": 15, "(assistant)": 8, "(second unit)": 7},
    # actors of animated titles mostly lend their voice
    "voice": {"(voice)": 60, "(voice: English version)": 15, "(voice: Japanese version)": 10,
              "(voice) (uncredited)": 10, "(singing voice)": 5},
}  # fmt: skip


def cast_info(rng: np.random.Generator, n: int, t: Titles, p: People, characters: list[str]) -> pa.Table:
    n_chars = len(characters)
    movie = fan_out(rng, t, n, "cast_info")
    m = len(movie)
    person = assortative(movie, t.weight, foreign_keys(p.weight, m, CAP["person_cast"], rng), p.weight, 1.0, rng)
    gender = p.gender[person]
    role = np.zeros(m, dtype=np.int64)
    for g, table in enumerate(_ROLE_BY_GENDER):
        rows = np.flatnonzero(gender == g)
        role[rows] = np.array([vocab.ROLE_ID[r] for r in table])[choice(rng, table, len(rows))]
    acting = np.isin(role, [vocab.ROLE_ID["actor"], vocab.ROLE_ID["actress"]])
    group = np.where(
        acting,
        "acting",
        np.where(
            role == vocab.ROLE_ID["producer"], "producer", np.where(role == vocab.ROLE_ID["writer"], "writer", "crew")
        ),
    )
    animated = t.genre[movie] == vocab.GENRES.index("Animation")
    group = np.where(acting & animated & (rng.random(m) < 0.6), "voice", group)
    note = pa.nulls(m, pa.string())
    for name, notes in _CAST_NOTES.items():
        labels = [k or "" for k in notes]
        idx = choice(rng, list(notes.values()), m)
        values = strings(labels, idx, np.array([k is None for k in notes])[idx])
        note = pc.if_else(pa.array(group == name), values, note)
    char_weight = zipf(np.arange(n_chars), 0.9)
    character = foreign_keys(char_weight, m, CAP["char_cast"], rng) + 1
    order = group_position(movie) + 1
    table = pa.table(
        {
            "id": ints(np.arange(1, m + 1)),
            "person_id": ints(person + 1),
            "movie_id": ints(movie + 1),
            "person_role_id": ints(character, ~acting | (rng.random(m) < 0.25)),
            "note": note,
            "nr_order": ints(order, ~acting),
            "role_id": ints(role),
        }
    )
    char_id = {name: i + 1 for i, name in reversed(list(enumerate(characters)))}
    famous = [
        {
            "person_id": p.named[person] + 1,
            "movie_id": movie_idx + 1,
            "person_role_id": char_id.get(character),
            "note": note_text,
            "nr_order": 1,
            "role_id": vocab.ROLE_ID[role_name],
        }
        for movie_idx, fact in t.facts.items()
        for person, _, role_name, note_text, character in fact.cast
        if person in p.named
    ]
    return append_rows(table, famous)


def complete_cast(rng: np.random.Generator, n: int, t: Titles) -> pa.Table:
    """Cast (and often crew) completeness records for popular titles."""
    k = min(len(t.kind), max(1, round(n / 1.6)))
    movie = np.sort(rng.choice(len(t.kind), size=k, replace=False, p=t.weight / t.weight.sum()))
    crew = movie[rng.random(k) < 0.6]
    movies = np.concatenate([movie, crew])
    subject = np.concatenate([np.full(k, 1), np.full(len(crew), 2)])
    # The more popular the title, the likelier its cast list has been verified.
    percentile = 1.0 - t.rank[movies] / len(t.kind)
    status = np.where(rng.random(len(movies)) < 0.2 + 0.7 * percentile**4, 4, 3)
    order = np.argsort(movies, kind="stable")
    m = len(movies)
    return pa.table(
        {
            "id": ints(np.arange(1, m + 1)),
            "movie_id": ints(movies[order] + 1),
            "subject_id": ints(subject[order]),
            "status_id": ints(status[order]),
        }
    )
