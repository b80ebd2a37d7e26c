"""Give the policy stage of records made before the training clock its whole time, not its last session's.

A policy run cut by a machine's stop resumes from its checkpoint. Until 2026-12-18 its record's stage time
(`timings.stages.policy.seconds`) was the last session's alone, and its `metrics.csv` clock (`wall_s`) restarted
at 0 in each session, so the cost estimates of `prefmoe bench SPEC --list` took a cell that ran in two sessions for
a cheap one (hopper-medium-replay's oracle seed 1: 1,580 s recorded of about 4,660). Since then the checkpoint keeps
the clock and the stage counts the sessions before it (`earlier_sessions_s`).

This rebuilds the missing time from the cell's own `policy/metrics.csv`: a resumed session's rows start again
below the row before them, and each earlier session's last kept row is at the checkpoint it left (a resume cuts
the rows after it), so the time up to that checkpoint. The stage's time is the sum of each session's last clock
reading. A record whose clock never restarts is left as it is, so running this twice changes nothing. The record
in `results/` and the cell's own `stages.json` and `result.json` are rewritten together, atomically.

    python benchmarks/backfill_stage_times.py docs/results/headroom-cpu docs/results/readout-cpu
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

from prefmoe.atomic import read_json, write_json


def session_seconds(metrics: Path) -> list[float]:
    """The last clock reading of each session of a policy run's metrics.csv, in order."""
    with metrics.open(newline="") as f:
        walls = [float(row["wall_s"]) for row in csv.DictReader(f) if row.get("wall_s")]
    sessions, last = [], 0.0
    for wall in walls:
        if wall < last:
            sessions.append(last)
        last = wall
    return [*sessions, last] if walls else []


def corrected(stage: dict[str, Any], sessions: list[float]) -> dict[str, Any] | None:
    """The policy stage's entry with the earlier sessions counted; None where there is nothing to add."""
    if len(sessions) < 2 or "earlier_sessions_s" in stage:
        return None
    earlier = sum(sessions[:-1])
    return {**stage, "seconds": round(float(stage["seconds"]) + earlier, 2), "earlier_sessions_s": round(earlier, 2)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, help="sweep folders")
    args = parser.parse_args()
    for folder in args.folders:
        fixed, kept = [], 0
        for path in sorted((folder / "results").glob("*.json")):
            record = read_json(path)
            stages = (record.get("timings") or {}).get("stages") or {}
            cell = folder / "cells" / path.stem
            metrics = cell / "policy" / "metrics.csv"
            entry = corrected(stages["policy"], session_seconds(metrics)) if "policy" in stages and \
                metrics.exists() else None
            if entry is None:
                kept += 1
                continue
            record["timings"]["stages"]["policy"] = entry
            if "policy" in (record.get("result") or {}).get("stages", {}):
                record["result"]["stages"]["policy"] = entry
            for name in ("stages.json", "result.json"):
                own = cell / name
                if own.exists():
                    doc = read_json(own)
                    target = doc if name == "stages.json" else doc.get("stages")
                    if isinstance(target, dict) and "policy" in target:
                        target["policy"] = entry
                        write_json(own, doc)
            write_json(path, record)
            last = entry["seconds"] - entry["earlier_sessions_s"]
            fixed.append(f"{path.stem}: {last:.0f} -> {entry['seconds']:.0f} s")
        print(json.dumps({"folder": str(folder), "fixed": fixed, "kept as they were": kept}, indent=1))


if __name__ == "__main__":
    main()
