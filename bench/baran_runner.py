"""Baran (PyPI ``raha``) on one dataset, run inside the Baran environment that `bench.cleaning_benchmarks` makes.

raha 1.26 needs pandas 2.1 and numpy 1.26, which rlqopt's environment does not have, so this file imports
nothing of rlqopt and is run by that environment's interpreter. It follows raha's README: Raha's detection,
then Baran's correction with ``--labels`` labelled tuples (taken from the clean file, the simulated user),
and writes the corrected cells as JSON ``[[row, column, value], ...]``.

    python bench/baran_runner.py NAME DIRTY.csv CLEAN.csv OUT.json --labels 20
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("name")
    parser.add_argument("dirty", type=Path)
    parser.add_argument("clean", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--labels", type=int, default=20)
    args = parser.parse_args()
    import raha

    with tempfile.TemporaryDirectory() as work:  # raha writes its strategy files beside the dataset
        dirty, clean = Path(work) / "dirty.csv", Path(work) / "clean.csv"
        shutil.copy(args.dirty, dirty)
        shutil.copy(args.clean, clean)
        dataset = {"name": args.name, "path": str(dirty), "clean_path": str(clean)}
        detection = raha.Detection()
        detection.LABELING_BUDGET = args.labels
        detection.VERBOSE = False
        detected = detection.run(dataset)
        data = raha.dataset.Dataset(dataset)
        data.detected_cells = dict(detected)
        correction = raha.Correction()
        correction.LABELING_BUDGET = args.labels
        correction.VERBOSE = False
        corrected = correction.run(data)
    args.out.write_text(json.dumps([[int(i), int(j), str(v)] for (i, j), v in corrected.items()]))


if __name__ == "__main__":
    main()
