"""Seeded determinism and a polite thread count for a shared machine."""

from __future__ import annotations

import os

import numpy as np
import torch


def configure_torch_threads(n_threads: int | None = None) -> int:
    """Cap torch's intra-op threads (default: RLQOPT_TORCH_THREADS, else 1).

    The small MLPs here gain nothing from more threads, and on a shared machine
    OpenMP workers that wait on each other made one forward pass 10x slower.
    """
    if n_threads is None:
        env = os.environ.get("RLQOPT_TORCH_THREADS")
        n_threads = int(env) if env else 1
    if n_threads < 1:
        raise ValueError(f"torch thread count must be >= 1, got {n_threads}")
    if torch.get_num_threads() != n_threads:
        torch.set_num_threads(n_threads)
    return n_threads


def seeded(seed: int) -> np.random.Generator:
    """Seed torch's global generator and return a numpy generator with the same seed.

    Everything random in rl/ draws from one of these two, so one integer fixes a run.
    """
    torch.manual_seed(seed)
    return np.random.default_rng(seed)
