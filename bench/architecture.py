"""The packages and their import arrows, drawn from the code itself (grimp, the graph import-linter checks).

docs/architecture.md states the directions and `.importlinter` enforces them; this draws what the code does
today, with each arrow's weight the number of module-to-module imports behind it, so the picture cannot go
stale while the text says otherwise.

    .venv/bin/python -m rlqopt.bench.architecture     # docs/results/architecture.{md,csv,png}
"""

from __future__ import annotations

import argparse
import csv
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import grimp
from rich.console import Console
from rich.table import Table

from rlqopt.bench.results import RESULTS, save_figure, stamp

PACKAGES = ("bench", "server", "optimizer", "cleaning", "sim", "rl", "connectors", "workloads")
# Where each package sits in the picture: the layers of docs/architecture.md, top to bottom; the harness aside.
POSITION = {
    "bench": (2.2, 4.0), "server": (0.8, 3.0), "optimizer": (0.0, 2.0), "cleaning": (1.2, 2.0), "sim": (2.2, 2.0),
    "rl": (0.3, 1.0), "connectors": (1.9, 1.0), "workloads": (3.2, 2.0),
}  # fmt: skip


def package_imports(packages: Sequence[str] = PACKAGES) -> Counter[tuple[str, str]]:
    """Module-to-module imports between different packages, counted per (importer, imported) package."""
    graph = grimp.build_graph("rlqopt")  # the namespace; the packages are its children
    arrows: Counter[tuple[str, str]] = Counter()
    for module in graph.modules:
        for imported in graph.find_modules_directly_imported_by(module):
            a, b = (m.removeprefix("rlqopt.").split(".")[0] for m in (module, imported))
            if a != b and a in packages and b in packages:
                arrows[a, b] += 1
    return arrows


def draw(arrows: Counter[tuple[str, str]], path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 6))
    heaviest = max(arrows.values(), default=1)
    for (a, b), n in sorted(arrows.items()):
        (xa, ya), (xb, yb) = POSITION[a], POSITION[b]
        upward = yb >= ya
        ax.annotate(
            "", xy=(xb, yb), xytext=(xa, ya),
            arrowprops={"arrowstyle": "-|>", "lw": 0.5 + 3.5 * n / heaviest, "shrinkA": 22, "shrinkB": 22,
                        "color": "tab:red" if upward else "tab:blue", "connectionstyle": "arc3,rad=0.08"},
        )  # fmt: skip
        ax.text((xa + xb) / 2, (ya + yb) / 2, str(n), fontsize=7, color="dimgray", ha="center")
    for name, (x, y) in POSITION.items():
        ax.text(x, y, name, ha="center", va="center", fontsize=10,
                bbox={"boxstyle": "round", "facecolor": "white", "edgecolor": "black"})  # fmt: skip
    ax.set_xlim(-0.6, 3.6)
    ax.set_ylim(0.5, 4.5)
    ax.axis("off")
    ax.set_title("imports between packages (numbers: module imports; red: pointing up or sideways)", fontsize=9)
    save_figure(fig, path)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    arrows = package_imports()
    table = Table("importer", "imported", "module imports")
    rows = sorted(arrows.items())
    for (a, b), n in rows:
        table.add_row(a, b, str(n))
    Console().print(table)
    with (args.out / "architecture.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["importer", "imported", "module_imports"])
        writer.writerows([a, b, n] for (a, b), n in rows)
    draw(arrows, args.out / "architecture.png")
    lines = [
        "# Imports between packages", "", f"Measured: {stamp()}; `python -m rlqopt.bench.architecture`.", "",
        "![imports](architecture.png)", "", "| importer | imported | module imports |", "|---|---|---|",
        *(f"| {a} | {b} | {n} |" for (a, b), n in rows), "",
        "The harness arrows out of `server` (to `bench` and `workloads`) are the lazy front doors that",
        "`docs/architecture.md` names and `.importlinter` allows; every other arrow points down the layers.", "",
    ]  # fmt: skip
    (args.out / "architecture.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
