"""Are two sweeps' result files the same run for run, timings aside? (e.g. `--backend local` against `--backend ray`)

For every result in the second folder, compares it with the first folder's result of the same cell id after dropping
`timings`; prints the cells that differ and which top-level fields differ. Exit status 1 when any differs or is
absent from the first folder.

    .venv/bin/python benchmarks/compare_sweeps.py runs/table1-smoke runs/table1-smoke-ray
"""

from __future__ import annotations

import sys
from pathlib import Path

from prefmoe.experiments.sweep import RESULTS, load_records


def main() -> int:
    first, second = Path(sys.argv[1]), Path(sys.argv[2])
    reference = {r["cell_id"]: r for r in load_records(first, RESULTS)}
    same, differ = 0, 0
    for a in load_records(second, RESULTS):
        b = reference.get(a["cell_id"])
        if b is None:
            differ += 1
            print(f"only in {second}: {a['cell_id']}")
            continue
        a, b = {k: v for k, v in a.items() if k != "timings"}, {k: v for k, v in b.items() if k != "timings"}
        if a == b:
            same += 1
        else:
            differ += 1
            print(f"differs: {a['cell_id']}: {[k for k in a if a[k] != b.get(k)]}")
    print(f"{same} of {same + differ} results in {second} identical to {first}'s except timings")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
