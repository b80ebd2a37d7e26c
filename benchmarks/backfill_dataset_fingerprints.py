"""Give records made before records carried it their dataset's content hash (`result.dataset.fingerprint`).

A record names the file it was made from; since 2026-12-18 it also names that file's content hash, so that a sweep
can tell a file replaced in place (a rebuilt `../shared/data` file) from the one a record was made from
(`experiments.sweep.stale_data`). Older records have no hash and are never judged stale that way. This fills it in
from the file the record names, where that file is on this machine, which is right only while the file is the one
the record was made from: `../shared/data` is read-only to the project and the cache's files are named by their
recipe, so run it before any file is replaced. Where a reward run of the sweep trained on that path, its config's
`dataset_fingerprint` must agree, or the record is left as it is. Records written by runners started from older
checkouts lack the hash too: run this again after them.

    python benchmarks/backfill_dataset_fingerprints.py docs/results/headroom-cpu docs/results/readout-cpu
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from prefmoe.atomic import read_json, write_json
from prefmoe.data.locate import load_dataset


def trained_on(folder: Path) -> dict[str, set[str]]:
    """dataset path -> the fingerprints the sweep's shared reward runs on it recorded."""
    out: dict[str, set[str]] = {}
    for path in folder.glob("rewards/*/reward/config.json"):
        config = read_json(path)
        out.setdefault(str(config.get("dataset")), set()).add(str(config.get("dataset_fingerprint")))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, help="sweep folders")
    args = parser.parse_args()
    hashes: dict[str, str] = {}
    for folder in args.folders:
        rewards = trained_on(folder)
        filled, kept = 0, 0
        for path in sorted((folder / "results").glob("*.json")):
            record = read_json(path)
            dataset = record.get("result", {}).get("dataset")
            file = dataset.get("path") if isinstance(dataset, dict) else None
            if not isinstance(file, str) or "fingerprint" in dataset or not Path(file).exists():
                kept += 1
                continue
            now = hashes.setdefault(file, load_dataset(file).fingerprint())
            if rewards.get(file, {now}) != {now}:
                print(f"{path}: the reward runs on {file} name {sorted(rewards[file])}, the file now {now}: kept")
                kept += 1
                continue
            record["result"]["dataset"] = {"path": file, "fingerprint": now,
                                           **{k: v for k, v in dataset.items() if k != "path"}}
            write_json(path, record)
            filled += 1
        print(json.dumps({"folder": str(folder), "filled": filled, "kept as they were": kept}))


if __name__ == "__main__":
    main()
