"""Seeded determinism and a polite thread count for a shared machine."""

from __future__ import annotations

import numpy as np
import torch
from threadpoolctl import threadpool_info, threadpool_limits


def configure_torch_threads(n_threads: int = 1) -> int:
    """Cap torch's intra-op threads (callers pass the configured count: ``Settings.torch_threads``).

    The small MLPs here gain nothing from more threads, and on a shared machine
    OpenMP workers that wait on each other made one forward pass 10x slower.
    """
    if n_threads < 1:
        raise ValueError(f"torch thread count must be >= 1, got {n_threads}")
    if torch.get_num_threads() != n_threads:
        torch.set_num_threads(n_threads)
    return n_threads


def configure_blas_threads(n_threads: int = 1) -> int:
    """Cap the BLAS library's threads numpy uses (``Settings.blas_threads``), for the whole process.

    The planner's numpy forward passes multiply [K, ~300] by [~300, 128] matrices. OpenBLAS splits
    even those over every core, and on a loaded 2-core machine its spinning workers made a
    17-relation plan 20x slower (80 ms instead of 4 ms). Checked first, so repeated calls are cheap.
    """
    if n_threads < 1:
        raise ValueError(f"BLAS thread count must be >= 1, got {n_threads}")
    if any(pool["user_api"] == "blas" and pool["num_threads"] != n_threads for pool in threadpool_info()):
        threadpool_limits(limits=n_threads, user_api="blas")
    return n_threads


def seeded(seed: int) -> np.random.Generator:
    """Seed torch's global generator and return a numpy generator with the same seed.

    Everything random in rl/ draws from one of these two, so one integer fixes a run.
    """
    torch.manual_seed(seed)
    return np.random.default_rng(seed)
