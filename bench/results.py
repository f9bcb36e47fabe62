"""Where the bench scripts write their results, and how each one saves a figure.

One definition keeps every script's CSV/PNG/Markdown in the same folder and every PNG at the same size.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from rlqopt.connectors.settings import checkout_root

if TYPE_CHECKING:
    from matplotlib.figure import Figure

# The checkout's reports; run from an installed wheel, the working directory's docs/results (never site-packages).
RESULTS = (checkout_root() or Path.cwd()) / "docs" / "results"


def save_figure(fig: Figure, path: Path) -> None:
    """Lay out, write and close `fig`: a closed figure frees its memory in a script that draws several."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def stamp() -> str:
    """Which code, which data and how busy the machine was: the commit (with "+changes" when the tree is dirty),
    the data generators' versions (a report measured on older data says so), the load."""
    import os
    import subprocess
    from datetime import datetime

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=RESULTS.parent.parent).stdout.strip()

    from rlqopt.workloads.generated.data import GENERATOR_VERSION as GENERATED
    from rlqopt.workloads.imdb.synth import GENERATOR_VERSION as IMDB

    commit = git("rev-parse", "--short", "HEAD") or "unknown"
    # the reports a run has already written (its CSV and PNG come before its Markdown) are not changes to the code
    dirty = "+changes" if git("status", "--porcelain", "--untracked-files=no", "--", ".", ":!docs/results") else ""
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    generators = f"data generators imdb-synth v{IMDB}, generated schemas v{GENERATED}"
    return f"commit {commit}{dirty}, {generators}, load average {load}, {datetime.now():%Y-%m-%d %H:%M}"
