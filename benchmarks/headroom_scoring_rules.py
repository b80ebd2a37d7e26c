"""Headroom under other scoring rules, from a headroom sweep's records alone (no run, no checkpoint).

The headroom report scores each policy by its final evaluation (50 episodes at the last update), as CORL does.
Issue 17's item 3 lists the checkpoint rule among the cheap changes that might open headroom. Two rules need
nothing but the periodic evaluations every record keeps (`result.eval.evaluations`: 10 episodes every 10k
updates at the cpu preset):

- `final`: the reported score (the last policy);
- `late`: the mean over the policies of the second half of training, each policy's evaluation counted once (at
  the cpu preset: 60k, 70k, 80k and 90k updates with 10 episodes each, and the final one). It averages over the
  late phase's policies instead of betting on the last one, and looks at no evaluation to choose;
- `best`: the best periodic evaluation, for reference only: it is chosen on the evaluation itself, so it is
  optimistic and is never a reported score.

One seed per task gives no interval across seeds, so this prints means only; compare the headroom columns with
the report's rule (oracle - max(zero, BC), threshold 10 points).

    .venv/bin/python benchmarks/headroom_scoring_rules.py docs/results/headroom-cpu [--json OUT]
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from prefmoe.atomic import write_json
from prefmoe.experiments.headroom import HEADROOM_THRESHOLD, METHODS
from prefmoe.experiments.pipeline import ORACLE
from prefmoe.experiments.sweep_data import Row, load_sweep

RULES = ("final", "late", "best")


def rule_score(row: Row, rule: str) -> float | None:
    """The row's policy score under `rule` (None for a cell without a finished policy)."""
    evaluation = row.evaluation
    if row.score is None or not evaluation:
        return None
    final = float(row.score)
    periodic = [e for e in evaluation.get("evaluations") or [] if e.get("score") is not None]
    if rule == "final":
        return final
    if rule == "best":
        return max([final, *(float(e["score"]) for e in periodic)])
    half = int(evaluation["step"]) / 2
    late = [float(e["score"]) for e in periodic if int(e["step"]) > half and int(e["step"]) < int(evaluation["step"])]
    return float(np.mean([*late, final]))


def table(folder: Path) -> list[dict[str, Any]]:
    """Per task: each method's mean score over seeds under every rule, and the headroom under every rule."""
    by_task: dict[str, dict[str, list[Row]]] = defaultdict(lambda: defaultdict(list))
    for row in load_sweep(folder).rows:
        if row.model in METHODS and row.score is not None:
            by_task[row.task][row.model].append(row)
    out = []
    for task, methods in by_task.items():
        entry: dict[str, Any] = {"task": task, "seeds": {m: len(rows) for m, rows in methods.items()}}
        for rule in RULES:
            means = {m: float(np.mean([rule_score(r, rule) for r in rows])) for m, rows in methods.items()}
            floor = [v for m, v in means.items() if m != ORACLE]
            entry[rule] = {"scores": means,
                           "headroom": means[ORACLE] - max(floor) if ORACLE in means and floor else None}
        out.append(entry)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a headroom sweep folder (results/ with oracle, zero, BC cells)")
    parser.add_argument("--json", type=Path, default=None, help="also write the table as JSON here")
    args = parser.parse_args()
    rows = table(args.folder)
    print(f"headroom threshold {HEADROOM_THRESHOLD:g} points; scores are means over seeds (seeds per method)")
    print(f"{'task':28s} {'rule':6s} {'oracle':>7s} {'zero':>7s} {'bc':>7s} {'headroom':>9s}  seeds")
    for entry in rows:
        for rule in RULES:
            s = entry[rule]["scores"]
            cells = " ".join(f"{s[m]:7.1f}" if m in s else f"{'-':>7s}" for m in METHODS)
            head = entry[rule]["headroom"]
            print(f"{entry['task']:28s} {rule:6s} {cells} {'-' if head is None else f'{head:+.1f}':>9s}  "
                  f"{entry['seeds']}")
    if args.json is not None:
        write_json(args.json, {"folder": args.folder.name, "rules": RULES, "tasks": rows})


if __name__ == "__main__":
    main()
