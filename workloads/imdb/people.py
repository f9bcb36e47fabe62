"""The people: `name` (the famous ones on the most popular rows), `char_name` and `aka_name`."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rlqopt.workloads.imdb import vocab
from rlqopt.workloads.imdb.entities import CAP, People
from rlqopt.workloads.imdb.harvest import Filter
from rlqopt.workloads.imdb.literals import like, literals
from rlqopt.workloads.imdb.sampling import bounded_counts, choice, codes, hex32, ints, join, rank_of, strings, zipf


def _given_names(gender: np.ndarray, given: np.ndarray) -> pa.Array:
    female, male = vocab.GIVEN_FEMALE, vocab.GIVEN_MALE
    return pc.if_else(pa.array(gender == 1), strings(female, given % len(female)), strings(male, given % len(male)))


def name(
    rng: np.random.Generator, n: int, filters: list[Filter], facts: dict[int, vocab.TitleFact]
) -> tuple[pa.Table, People]:
    gender = choice(rng, [0.55, 0.32, 0.13], n)
    rank = rank_of(rng.random(n))
    weight = zipf(rank, 0.8)
    surname = rng.integers(0, len(vocab.SURNAMES), n)
    male, female = list(vocab.GIVEN_MALE), list(vocab.GIVEN_FEMALE)
    given = np.where(gender == 1, rng.integers(0, len(female), n), rng.integers(0, len(male), n))
    surnames = strings(vocab.SURNAMES, surname)
    given_names = _given_names(gender, given)
    names = join(surnames, ", ", given_names).to_pylist()
    # The famous people of `facts` are the most popular of their gender; other multi-word JOB patterns
    # ('%Downey%Robert%') name the next most popular men ("Downey, Robert").
    famous = dict.fromkeys((person, sex) for f in facts.values() for person, sex, *_ in f.cast)
    patterns = [f"%{w.replace(' ', '%')}%" for w in literals(filters, "name", "name") if " " in w]
    unmatched = [p for p in patterns if not any(like(p, person) for person, _ in famous)]
    wanted = [*famous, *((p.strip("%").replace("%", ", ", 1).replace("%", " "), "m") for p in unmatched)]
    by_rank = np.argsort(rank, kind="stable")
    named: dict[str, int] = {}
    for person, sex in wanted:
        free = by_rank[(gender[by_rank] == (1 if sex == "f" else 0)) & ~np.isin(by_rank, list(named.values()))]
        if len(free) == 0:
            break
        names[int(free[0])] = person
        named[person] = int(free[0])
    letters = np.array([ord(s[0]) - 65 for s in vocab.SURNAMES])[surname]
    table = pa.table(
        {
            "id": ints(np.arange(1, n + 1)),
            "name": pa.array(names, type=pa.string()),
            "imdb_index": strings(["I", "II", "III"], rng.integers(0, 3, n), rng.random(n) > 0.05),
            "imdb_id": ints(np.zeros(n), np.ones(n, dtype=bool)),
            "gender": strings(["m", "f", "m"], gender, gender == 2),
            "name_pcode_cf": codes(rng, n, letters),
            "name_pcode_nf": codes(rng, n),
            "surname_pcode": codes(rng, n, letters),
            "md5sum": hex32(rng, n),
        }
    )
    return table, People(gender, weight, surname, given, named)


def char_name(rng: np.random.Generator, n: int, filters: list[Filter], facts: dict[int, vocab.TitleFact]) -> pa.Table:
    """Character names, most popular first: the stock characters, then "Given Surname" combinations."""
    played = [c[4] for f in facts.values() for c in f.cast]
    stock = list(dict.fromkeys([*vocab.CHARACTERS, *literals(filters, "char_name", "name"), *played]))
    given = list(vocab.GIVEN_MALE + vocab.GIVEN_FEMALE)
    generated = join(
        strings(given, rng.integers(0, len(given), n)),
        " ",
        strings(vocab.SURNAMES, rng.integers(0, len(vocab.SURNAMES), n)),
    ).to_pylist()
    names = (stock + generated)[:n]
    return pa.table(
        {
            "id": ints(np.arange(1, n + 1)),
            "name": pa.array(names, type=pa.string()),
            "imdb_index": pa.nulls(n, pa.string()),
            "imdb_id": ints(np.zeros(n), np.ones(n, dtype=bool)),
            "name_pcode_nf": codes(rng, n),
            "surname_pcode": codes(rng, n),
            "md5sum": hex32(rng, n),
        }
    )


def aka_name(rng: np.random.Generator, n: int, p: People) -> pa.Table:
    person = np.repeat(np.arange(len(p.gender)), bounded_counts(p.weight, n, CAP["aka_name"], rng))
    m = len(person)
    given_idx = p.given[person]
    given = _given_names(p.gender[person], given_idx)
    surname = strings(vocab.SURNAMES, p.surname[person])
    initial = pc.utf8_slice_codeunits(given, 0, 1)
    name = pc.if_else(pa.array(rng.random(m) < 0.5), join(given, " ", surname), join(surname, ", ", initial, "."))
    return pa.table(
        {
            "id": ints(np.arange(1, m + 1)),
            "person_id": ints(person + 1),
            "name": name,
            "imdb_index": pa.nulls(m, pa.string()),
            "name_pcode_cf": codes(rng, m),
            "name_pcode_nf": codes(rng, m),
            "surname_pcode": codes(rng, m),
            "md5sum": hex32(rng, m),
        }
    )
