"""Where the bench scripts write their results, and how each one saves a figure.

One definition keeps every script's CSV/PNG/Markdown in the same folder and every PNG at the same size.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.figure import Figure

RESULTS = Path(__file__).resolve().parent.parent / "docs" / "results"


def save_figure(fig: Figure, path: Path) -> None:
    """Lay out, write and close `fig`: a closed figure frees its memory in a script that draws several."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
