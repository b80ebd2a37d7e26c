"""Do a relabel's rewards depend on where a step sits in its episode? The readout sweep's start-window check.

A sequence reward model is trained on segments of H real steps inside an episode, so the shorter windows that
the `last` and `window` readouts read in an episode's first H - 1 steps are inputs it never saw, and their
outputs carry position offsets the labels never pinned down. For each relabeled file (`relabeled.hdf5` of a
pipeline cell), this z-scores the rewards over the whole file and prints their mean at episode positions
0, 1, 2, 5, 10, 20 and 48, the mean over positions 0-4 and 0 to H - 2, the largest |z| before and from
position H - 1 on, the true reward's mean z over positions 0-4 (what the content of those steps gives: a start
state is often a poor one), the readout the file records and, where the cell's record is found beside it
(`../../results/<cell>.json` of a sweep folder), the cell's IQL score. A readout free of the effect has means
near 0 at every position (`tiled`, `window-full`, a Markovian model).

    .venv/bin/python benchmarks/readout_start_offsets.py docs/results/readout-cpu/cells/*/relabeled.hdf5
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from prefmoe.data.locate import load_dataset
from prefmoe.relabel.relabel import true_rewards

POSITIONS = (0, 1, 2, 5, 10, 20, 48)


def profile(path: Path, horizon: int) -> dict[str, object]:
    data = load_dataset(path)
    rewards = data.rewards.astype(np.float64)
    z = (rewards - rewards.mean()) / rewards.std()
    position = data.step_in_episode()
    early = position < horizon - 1
    true = true_rewards(data)  # the task's rewards a relabeled file keeps (None: constant, nothing to compare)
    true_z = np.zeros_like(rewards) if true is None else (true - true.mean()) / true.std()
    record = path.parent.parent.parent / "results" / f"{path.parent.name}.json"
    score = json.loads(record.read_text())["result"]["eval"]["score"] if record.exists() else None
    return {"cell": path.parent.name, "readout": data.metadata.get("relabel", {}).get("readout", "?"),
            "by_position": [float(z[position == p].mean()) for p in POSITIONS],
            "first5": float(z[position < 5].mean()), "early": float(z[early].mean()),
            "true_first5": float(true_z[position < 5].mean()),
            "max_early": float(np.abs(z[early]).max()), "max_late": float(np.abs(z[~early]).max()), "score": score}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", type=Path, help="relabeled HDF5 files")
    parser.add_argument("--horizon", type=int, default=50, help="the reward model's window H (cpu preset: 50)")
    args = parser.parse_args()
    print("| cell | readout | " + " | ".join(f"z at {p}" for p in POSITIONS)
          + " | z 0-4 | z 0-48 | max abs z 0-48 | max abs z 49+ | true z 0-4 | IQL score |")
    print("|---" * (len(POSITIONS) + 8) + "|")
    for path in args.files:
        row = profile(path, args.horizon)
        score = "-" if row["score"] is None else f"{row['score']:.1f}"
        print(f"| {row['cell']} | {row['readout']} | " + " | ".join(f"{v:+.1f}" for v in row["by_position"])
              + f" | {row['first5']:+.2f} | {row['early']:+.2f} | {row['max_early']:.1f} | {row['max_late']:.1f}"
              f" | {row['true_first5']:+.2f} | {score} |")


if __name__ == "__main__":
    main()
