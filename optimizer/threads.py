"""The configured thread counts applied to torch and BLAS before the optimizer trains or plans.

rl/ and connectors/ are independent layers (.importlinter), so rl/ cannot read `Settings`; the optimizer
can, so it passes the counts down.
"""

from __future__ import annotations

from rlqopt.connectors.settings import get_settings
from rlqopt.rl import configure_blas_threads, configure_torch_threads


def configure_threads() -> None:
    settings = get_settings()
    configure_torch_threads(settings.torch_threads)
    configure_blas_threads(settings.blas_threads)
