"""Standard train/test splits of the 113 JOB queries: a random 90/23 split and 4-fold cross-validation.

Both are seeded and committed as lists of names in ``splits.json`` so every experiment, in every
session, trains and tests on the same queries; `rlqopt workload job-splits` rewrites the file.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from importlib.resources import files
from pathlib import Path

import numpy as np

from rlqopt.workloads.job.queries import load_queries, sort_key

# Read as package data, wherever the package is installed; `write_splits` rewrites the checkout's copy.
SPLITS_FILE = files("rlqopt.workloads.job") / "splits.json"
_CHECKOUT_FILE = Path(__file__).with_name("splits.json")
SEED = 0
N_TEST = 23
FOLDS = 4


@dataclass(frozen=True)
class Split:
    train: list[str]
    test: list[str]


def _ordered(names: list[str]) -> list[str]:
    return sorted(names, key=sort_key)


def random_split(names: list[str], n_test: int = N_TEST, seed: int = SEED) -> Split:
    """Hold out `n_test` queries drawn uniformly at random (both lists in natural order)."""
    if not 0 < n_test < len(names):
        raise ValueError(f"n_test must be between 1 and {len(names) - 1}, got {n_test}")
    shuffled = np.random.default_rng(seed).permutation(_ordered(names)).tolist()
    return Split(_ordered(shuffled[n_test:]), _ordered(shuffled[:n_test]))


def cross_validation(names: list[str], folds: int = FOLDS, seed: int = SEED) -> list[Split]:
    """`folds` disjoint test sets covering every query once, each with the rest as training set."""
    if not 1 < folds <= len(names):
        raise ValueError(f"folds must be between 2 and {len(names)}, got {folds}")
    shuffled = np.random.default_rng(seed).permutation(_ordered(names)).tolist()
    parts = [shuffled[i::folds] for i in range(folds)]
    return [Split(_ordered([n for n in shuffled if n not in set(p)]), _ordered(p)) for p in parts]


def compute(names: list[str]) -> dict[str, object]:
    return {
        "seed": SEED,
        "random": asdict(random_split(names)),
        "cv": [asdict(s) for s in cross_validation(names)],
    }


def standard_split() -> Split:
    """The committed random 90/23 split."""
    data = json.loads(SPLITS_FILE.read_text())
    return Split(**data["random"])


def standard_folds() -> list[Split]:
    """The committed 4-fold cross-validation."""
    return [Split(**s) for s in json.loads(SPLITS_FILE.read_text())["cv"]]


def write_splits(directory: Path | None = None, path: Path = _CHECKOUT_FILE) -> Path:
    """Recompute the splits from the query files in `directory` and save them to `path` (the checkout's file)."""
    path.write_text(json.dumps(compute(list(load_queries(directory))), indent=1) + "\n")
    return path
